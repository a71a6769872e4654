"""Shared fixtures."""

import os
import sys

# One BLAS thread per process (tests/_env.py says why), set before numpy is imported here and inherited by every
# process a test starts.
from _env import ONE_BLAS_THREAD  # noqa: E402

for _var, _value in ONE_BLAS_THREAD.items():
    os.environ.setdefault(_var, _value)
assert "numpy" not in sys.modules, "numpy was imported before tests/conftest.py could limit BLAS threads"

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with every FMU of fmu_src/ built once per test run (``<Name>.fmu``): by the first worker that needs
    it, under a lock, for every worker of the run (pytest-xdist: the workers share the parent of their base
    temporary folders)."""
    import fcntl

    from fdi.fmi.build import build_fmus
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    root = tmp_path_factory.getbasetemp().parent if worker else tmp_path_factory.getbasetemp()
    out = root / "shared-fmus"
    with open(root / "shared-fmus.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (out / "done").is_file():
            build_fmus(out)
            (out / "done").write_text("")
    return out


@pytest.fixture(scope="session")
def venvs():
    """``make(requirements) -> python``: a venv holding exactly those (pip --no-deps, no pip inside), cached
    between runs (tests/_venvs.py)."""
    from _venvs import cached_venv
    return lambda reqs: cached_venv(reqs, no_deps=True) / "bin" / "python"


#: What makes a test slow: building or running FMUs, other tools, subprocess loops.  Tests that use these fixtures,
#: or live in these modules, are marked ``slow``; ``-m "not slow"`` is the quick subset for the edit-test loop
#: (README, "Tests").
SLOW_FIXTURES = {"fmu_dir", "native_fmu", "packed", "plants", "fmus", "tool", "venvs", "native_system", "system_fmus"}
SLOW_MODULES = {"test_master_robustness", "test_external_tools", "test_fmu_hygiene", "test_steploop",
                "test_native_system", "test_fmus", "test_fmu_moving", "test_cosim", "test_build", "test_plantswap",
                "test_errors", "test_campaign", "test_calibrate", "test_contract", "test_native", "test_ros",
                "test_fmi3_build", "test_diagnose_sensors", "test_native_fmi3", "test_native_after_flag",
                "test_fmu_after_flag"}
#: Single tests of other modules that take seconds (subprocess loops, long simulations).
SLOW_TESTS = {"test_ctrl_c_while_the_fdi_command_starts_is_one_line_and_status_130",
              "test_moving_diagnoser_holds_while_turning", "test_reported_95_percent_intervals_cover_over_50_seeds",
              "test_paper_command_short", "test_exact_on_the_nonlinear_plant_turning_fast",
              "test_plant_loop_is_the_model", "test_hifi_plant_with_lag_and_coulomb_is_recovered",
              "test_placements_kept_between_processes_give_the_same_bank_without_scipy_signal", "test_study_table_and_cli",
              "test_on_your_robot_calibrate_from_a_bag_then_diagnose_bags_of_a_robot_that_moves",
              "test_moving_diagnoser_isolates_while_turning", "test_a_moving_robots_log_is_diagnosed_as_the_engine_diagnoses_it",
              "test_the_interval_covers_the_true_size_at_its_level_over_seeds",
              "test_the_cache_follows_the_sources_contents_not_their_place_and_a_changed_callee_compiles_again",
              "test_the_estimate_over_time_uses_only_the_data_so_far_and_ends_at_the_summary",
              "test_online_estimates_are_the_recorded_runs_estimates",
              "test_with_sensor_isolation_a_failing_sensor_has_its_own_status_and_no_wheel_is_blamed",
              "test_compiled_engine_equals_reference", "test_window_covariance_is_the_noise_response_of_the_generator"}


#: Modules that run first (their tests' cost, heaviest first): what is left for the end are short tests, so both
#: workers (scripts/test.sh) finish together.
HEAVY_FIRST = ("test_master_robustness", "test_campaign", "test_calibrate", "test_fmi3_build", "test_fmu_after_flag",
               "test_identification", "test_fmu_hygiene", "test_logs", "test_cosim", "test_native_system",
               "test_decoupling", "test_native_fmi3", "test_native_after_flag", "test_cli", "test_severity",
               "test_errors", "test_external_tools", "test_plantswap", "test_accommodation", "test_sensors",
               "test_fmus", "test_moving", "test_fmu_moving", "test_bags", "test_layout", "test_native")


def pytest_collection_modifyitems(config, items):
    rank = {m: i for i, m in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda it: rank.get(it.module.__name__.rsplit(".", 1)[-1], len(rank)))  # stable: files keep order
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        if module in SLOW_MODULES or SLOW_FIXTURES & set(getattr(item, "fixturenames", ())) or \
                getattr(item, "originalname", item.name) in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
