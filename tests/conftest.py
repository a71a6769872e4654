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
    """A folder with every FMU of fmu_src/ built once per session (``<Name>.fmu``)."""
    from fdi.fmi.build import build_fmus
    out = tmp_path_factory.mktemp("fmus")
    build_fmus(out)
    return out


#: What makes a test slow: building or running FMUs, other tools, subprocess loops.  Tests that use these fixtures,
#: or live in these modules, are marked ``slow``; ``-m "not slow"`` is the quick subset for the edit-test loop
#: (README, "Tests").
SLOW_FIXTURES = {"fmu_dir", "native_fmu", "packed", "plants", "fmus", "tool", "venvs", "native_system", "system_fmus"}
SLOW_MODULES = {"test_master_robustness", "test_external_tools", "test_fmu_hygiene", "test_steploop",
                "test_native_system", "test_fmus", "test_fmu_moving", "test_cosim", "test_build", "test_plantswap",
                "test_errors", "test_campaign", "test_calibrate", "test_contract", "test_native", "test_ros",
                "test_fmi3_build", "test_diagnose_sensors", "test_native_fmi3"}
#: Single tests of other modules that take seconds (subprocess loops, long simulations).
SLOW_TESTS = {"test_ctrl_c_while_the_fdi_command_starts_is_one_line_and_status_130",
              "test_moving_diagnoser_holds_while_turning", "test_reported_95_percent_intervals_cover_over_50_seeds",
              "test_paper_command_short", "test_exact_on_the_nonlinear_plant_turning_fast",
              "test_plant_loop_is_the_model", "test_hifi_plant_with_lag_and_coulomb_is_recovered",
              "test_placements_kept_between_processes_give_the_same_bank_without_scipy_signal", "test_study_table_and_cli",
              "test_on_your_robot_calibrate_from_a_bag_then_diagnose_bags_of_a_robot_that_moves"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        if module in SLOW_MODULES or SLOW_FIXTURES & set(getattr(item, "fixturenames", ())) or \
                getattr(item, "originalname", item.name) in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
