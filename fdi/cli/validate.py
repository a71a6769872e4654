"""``fdi validate``: plant-swap validation, and with ``--sweep`` the mismatch study."""

import argparse
import time

from .._checks import check_fits
from ..fmi.contract import PlantContractError, load_mapping
from ..simulation import Scenario
from ..studies.calibrate import validate_calibrated
from ..studies.mismatch import (
    AXES,
    DEFAULT_VALUES,
    limits_table,
    mismatch_limits,
    mismatch_study,
    mismatch_table,
    plot_mismatch,
)
from ..studies.plantswap import (
    DEFAULT_SEVERITIES,
    PlantSwapError,
    parse_plant_parameters,
    settings,
    standard_campaign,
    validate_plant,
)
from ..studies.report import write_json, write_text
from ._options import (
    CLIError,
    add_diagnoser_options,
    add_point_options,
    add_timeout_option,
    calibration_from_args,
    check_disk,
    check_fault_time,
    check_run_options,
    csv_bytes,
    finite,
    one_line_errors,
    order_arg,
    parse_float_list,
    poles_from_args,
    positive_int,
    prepare_out,
)

__all__ = ["register"]


def _floats(name, low=0.0, high=1.0):
    """An argparse type: comma-separated numbers, each in the open interval (low, high); 'none': none."""
    def conv(s):
        if s.strip().lower() in ("none", ""):
            return ()
        try:
            values = tuple(float(v) for v in parse_float_list(name, s))
        except (CLIError, TypeError) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        bad = [v for v in values if not low < v < high]
        if bad:
            raise argparse.ArgumentTypeError(f"{name}: {bad[0]:g} is not in ({low:g}, {high:g}); partial failures "
                                             "have a severity between none and complete")
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"{name} lists a value twice: {s!r}")
        return values
    return conv


def _ints(s):
    try:
        seeds = tuple(int(v) for v in s.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds must be comma-separated integers; got {s!r}") from None
    if not seeds or any(v < 0 for v in seeds):
        raise argparse.ArgumentTypeError(f"--seeds must be non-negative integers, at least one; got {s!r}")
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"--seeds lists a seed twice: {s!r}; each seed is one run of every "
                                         "scenario")
    return seeds


def register(sub):
    """Add ``fdi validate``."""
    p = sub.add_parser(
        "validate", help="plant-swap validation: check a plant FMU against the contract and run the standard "
                         "campaign with it in place of RobotPlant (exit 0 only if every scenario passes)",
        description="Check PLANT.fmu against the plant contract (docs/theory.md §6), swap it into the SSP system in "
                    "place of RobotPlant and co-simulate the standard campaign: fault-free, each single and each "
                    "concurrent complete failure, each single partial failure at the --severities. Writes "
                    "report.json and report.md into --out. With --sweep: the mismatch study on the engines instead.")
    p.add_argument("--plant", help="plant FMU (default: the reference RobotPlant); RobotPlantLinear or "
                                   "RobotPlantHiFi: the shipped plants, built if needed")
    p.add_argument("--map", dest="map_spec", help="name mapping contract=theirs,..., e.g. tau1=torque_1,X=x")
    p.add_argument("--ssm", help="name mapping as an SSP 1.0 parameter mapping file (.ssm): source = contract "
                                 "name, target = the FMU's")
    p.add_argument("--plant-param", action="append", default=[],
                   help="set plant FMU parameters NAME=VALUE[,NAME=VALUE] (repeatable), e.g. coulomb=0.002")
    p.add_argument("--out", default="out/validate", help="report folder (out/validate)")
    p.add_argument("--fmus", default="fmus", help="folder with the system's FMUs (fmus/, built if needed)")
    add_point_options(p)
    p.add_argument("--fault-time", type=finite("--fault-time"), default=2.0, help="fault time [s] (2)")
    p.add_argument("--duration", type=finite("--duration"), default=4.0, help="run length [s] (4)")
    p.add_argument("--seeds", type=_ints, default=(0,), help="noise seeds, comma-separated (0)")
    p.add_argument("--severities", type=_floats("--severities"), default=DEFAULT_SEVERITIES,
                   help="partial-failure severities in (0, 1), comma-separated (0.5,0.25); 'none': no partial "
                        "failures")
    add_diagnoser_options(p)
    p.add_argument("--order", type=order_arg, default="gauss-seidel",
                   help="step order of the master: gauss-seidel (default), jacobi or a component sequence")
    add_timeout_option(p)
    p.add_argument("--plots", choices=("failed", "all"), default="failed",
                   help="scenarios that get their own residuals.png (failed); the overview shows all")
    p.add_argument("--only", help="run only these scenarios of the campaign, comma-separated "
                                  "(e.g. 'fault-free,fault 1+2')")
    p.add_argument("--sweep", action="store_true",
                   help="run the mismatch study (fdi.studies.mismatch) instead: margin and pass rate against mass, "
                        "inertia, friction, actuator lag and Coulomb friction mismatch")
    p.add_argument("--calibrate", action="store_true",
                   help="when the nominal diagnoser fails on the plant: calibrate on the plant's fault-free runs "
                        "(fdi calibrate --plant), re-design, validate again; the report shows both side by side "
                        "(nominal/, calibration/, calibrated/ under --out)")
    p.add_argument("--calibrate-duration", type=finite("--calibrate-duration"), default=30.0,
                   help="with --calibrate: length of the excitation run [s] (30)")
    p.add_argument("--far", default=None,
                   help="with --calibrate: false-alarm target, e.g. 0.1/h, for the threshold (default: --threshold)")
    p.add_argument("--axes", help="with --sweep: the mismatch kinds, comma-separated (default: all)")
    p.add_argument("--workers", type=positive_int, default=2, help="with --sweep: processes (2)")
    p.set_defaults(func=run)
    return one_line_errors(p)


def _run_calibrated(a, out, base, mapping, params, progress, only):
    if a.calibrate_duration <= 0:
        raise CLIError(f"--calibrate-duration must be positive; got {a.calibrate_duration}")
    res = validate_calibrated(a.plant, out, base=base, fmu_dir=a.fmus, fault_time=a.fault_time, seeds=a.seeds,
                              severities=a.severities, mapping=mapping, plant_parameters=params, order=a.order,
                              plots=a.plots, progress=progress, build="stale", timeout=a.timeout, only=only,
                              calibrate={"duration": a.calibrate_duration, "far": a.far})
    nominal, calibrated = res["nominal"], res["calibrated"]
    print(f"\nnominal: {nominal.verdict}, {nominal.passed} of {len(nominal.planned)} scenarios pass")
    if calibrated is None:
        print("calibrated: not needed (the nominal diagnoser passes)" if nominal.ok else
              "calibrated: not run (the plant does not fit the contract)")
    else:
        cal = res["calibration"]
        print(f"calibrated (threshold {cal.threshold:.3g}, window {cal.window:g} s): {calibrated.verdict}, "
              f"{calibrated.passed} of {len(calibrated.planned)} scenarios pass")
    print(f"report written to {out}/ (report.md, report.json; nominal/, calibration/, calibrated/)")
    return 0 if res["ok"] else 1


def _base_from_args(a):
    calibrated = calibration_from_args(a)
    check_run_options(a)
    check_fault_time(a)
    poles = poles_from_args(a)
    return Scenario.from_options(duration=a.duration, phi=a.phi, vx=a.vx, vy=a.vy, window=a.window,
                                 threshold=a.threshold, stop=not a.no_stop, poles=poles,
                                 noise_variance=a.noise_variance, h=a.step, **calibrated)


def run(a):
    base = _base_from_args(a)
    scenarios = standard_campaign(base, a.fault_time, a.seeds, a.severities)   # refuses bad seeds, severities
    only = None if a.only is None else [n.strip() for n in a.only.split(",") if n.strip()]
    names = [n for n, _ in scenarios]
    if only is not None and (not only or any(n not in names for n in only)):
        what = "names no scenario" if not only else f"{next(n for n in only if n not in names)!r} is not a scenario"
        raise CLIError(f"--only {a.only!r}: {what}; expected some of {', '.join(names)}")
    if a.sweep:
        base.check_size(True, "reference")
        need = base.footprint(True, "reference")["total"] * len(scenarios) * max(1, a.workers)
        check_fits(need, f"the sweep ({len(scenarios)} runs kept per mismatch point, {a.workers} workers)",
                   fix="shorten --duration or use fewer --workers")
    else:
        base.check_size(True, "cosim", what="each scenario's co-simulation")
    out = prepare_out(a.out)
    if a.sweep:
        return _cmd_sweep(a, base, out)
    check_disk(out, len(scenarios) * csv_bytes(base), f"the {len(scenarios)} run.csv files")
    prepare_out(a.fmus, "--fmus")
    mapping = load_mapping(a.map_spec, a.ssm)
    params = {}
    for spec in a.plant_param:
        params.update(parse_plant_parameters(spec))

    def progress(i, n, e):
        extra = "" if e["pass"] else f"  ({e['reason']})"
        print(f"[{i:2d}/{n}] {e['name']:<22s} {e['status'].upper()}{extra}", flush=True)

    if a.calibrate:
        return _run_calibrated(a, out, base, mapping, params, progress, only)
    try:
        rep = validate_plant(a.plant, out, base=base, fault_time=a.fault_time, seeds=a.seeds,
                             severities=a.severities, mapping=mapping, plant_parameters=params, fmu_dir=a.fmus,
                             order=a.order, plots=a.plots, progress=progress, build="stale", timeout=a.timeout,
                             only=only)
    except PlantContractError:
        print(f"report written to {out}/ (report.json, report.md)")
        raise
    print(f"\n{rep.verdict}: {rep.passed} of {len(rep.planned)} scenarios pass; report written to {out}/ "
          "(report.json, report.md)")
    return 0 if rep.ok else 1


def _cmd_sweep(a, base, out):
    axes = list(DEFAULT_VALUES) if not a.axes else [s.strip() for s in a.axes.split(",") if s.strip()]
    bad = [x for x in axes if x not in AXES]
    if bad:
        raise PlantSwapError(f"--axes: unknown mismatch {bad[0]!r}; expected some of {', '.join(AXES)}")
    scenarios = standard_campaign(base, a.fault_time, a.seeds, a.severities)
    t = time.perf_counter()
    rows = mismatch_study(scenarios, {x: DEFAULT_VALUES[x] for x in axes}, workers=a.workers)
    out.mkdir(parents=True, exist_ok=True)
    table = mismatch_table(rows)
    limits = mismatch_limits(rows)
    write_json(out / "mismatch.json", {"settings": settings(base, a.fault_time, a.seeds, a.severities),
                                       "rows": [r.as_dict() for r in rows], "limits": limits})
    plot_mismatch(rows, out / "mismatch.png")
    write_text(out / "mismatch.md", "# Mismatch study\n\n" + table + "\n\n## Where the nominal design starts to "
               "fail\n\n" + limits_table(limits) + "\n\n![margin against mismatch](mismatch.png)\n")
    print(table)
    print()
    print(limits_table(limits))
    print(f"\n{len(rows)} mismatch points x {len(scenarios)} scenarios in {time.perf_counter() - t:.0f} s; "
          f"written to {out}/ (mismatch.json, mismatch.md, mismatch.png)")
    return 0
