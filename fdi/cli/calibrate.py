"""``fdi calibrate``: identify the robot from fault-free data, design on it, set the threshold from a false-alarm target."""

from ..fmi.contract import load_mapping
from ..identification import EXCITATIONS
from ..studies.calibrate import calibrate_fmu, calibrate_log, parse_far, write_calibration
from ..studies.plantswap import parse_plant_parameters
from ._options import (
    CLIError,
    add_point_options,
    add_scheme_option,
    finite,
    point_from_args,
    poles_from_args,
    scheme_from_args,
)
from .diagnose import add_log_options, log_from_args

__all__ = ["register"]


def _window(s):
    if s == "auto":
        return s
    v = finite("--window")(s)
    if v <= 0:
        raise CLIError(f"--window must be positive or 'auto'; got {s!r}")
    return v


def _print(cal):
    idn = cal.identification
    print(idn)
    f = cal.fit
    print(f"\nfit on the held-out data from {f['t0']:.1f} s: NRMSE " + ", ".join(
        f"{c} {e:.4f} (noise floor {fl:.4f})" for c, e, fl in zip(f["channels"], f["nrmse"], f["noise_floor"])))
    if cal.far:
        fr = cal.far
        print(f"threshold {cal.threshold:.4g}, window {cal.window:g} s: at most {fr['target_per_hour']:g} false alarms "
              f"per hour at {fr['confidence']:.0%} ({fr['method']}, {fr['hours']:.2g} h simulated on the identified "
              f"model: peak {fr['peak']:.3g}, rate < {fr['garwood']['upper']:.3g}/h by the exact Poisson bound)")
    else:
        print(f"threshold {cal.threshold:.4g} (given), window {cal.window:g} s")
    for label, dd in (("calibrated", cal.delays), ("paper 8e-4", cal.paper_delays)):
        if dd:
            print(f"median isolation delay, {label}: " + ", ".join(
                f"{'complete' if r == '1' else 'rho ' + r} {1e3 * d['isolation_median']:.0f} ms"
                if d["isolation_median"] is not None else f"rho {r} not isolated" for r, d in dd.items()))
    if cal.holdout:
        print(f"measured at the operating point: peak {cal.holdout['peak']:.3g} = {cal.holdout['margin']:.2f} of the "
              f"threshold, flags {cal.holdout['flags'] or 'none'}")


def run(a):
    if (a.log is None) == (a.plant is None):
        raise CLIError("give a fault-free log (LOG) or a plant FMU (--plant FMU), not both or neither")
    if a.window == "auto" and a.far is None:
        raise CLIError("--window auto needs a false-alarm target (--far)")
    if a.far is not None:
        parse_far(a.far)
    for name, v in (("--far-hours", a.far_hours), ("--tau-max", a.tau_max), ("--duration", a.duration)):
        if v <= 0:
            raise CLIError(f"{name} must be positive; got {v}")
    if not 0 < a.confidence < 1:
        raise CLIError(f"--confidence must be in (0, 1); got {a.confidence}")
    if not 0 <= a.holdout < 0.9:
        raise CLIError(f"--holdout must be in [0, 0.9); got {a.holdout}")
    kw = dict(point=point_from_args(a), far=a.far, window=a.window, threshold=a.threshold, confidence=a.confidence,
              far_hours=a.far_hours, far_method=a.far_method, holdout=a.holdout, delays=not a.no_delays,
              poles=poles_from_args(a), scheme=scheme_from_args(a)[0])
    if a.plant is not None:
        mapping = load_mapping(a.map, a.ssm) if (a.map or a.ssm) else None
        params = parse_plant_parameters(a.plant_param) if a.plant_param else None
        cal = calibrate_fmu(a.plant, duration=a.duration, h=a.step, tau_max=a.tau_max, excitation=a.excitation,
                            seed=a.seed, noise_variance=a.noise_variance, mapping=mapping, parameters=params,
                            hold=a.hold, **kw)
    else:
        cal = calibrate_log(log_from_args(a, "own"), **kw)  # each sample a measured one (docs/calibration.md)
    _print(cal)
    if a.out:
        out = write_calibration(cal, a.out)
        print(f"\nwritten to {out}/ (calibration.json, design.json, report.md, fit.png)")
    return 0


def register(sub):
    p = sub.add_parser("calibrate", help="identify the robot from fault-free data; design and threshold for it")
    p.add_argument("log", nargs="?", help="fault-free log: CSV or ROS 2 bag (see fdi diagnose); or use --plant")
    g = p.add_argument_group("plant FMU (fdi drives it with an excitation it designs)")
    g.add_argument("--plant", help="plant FMU that fits the plant contract (docs/theory.md §6.1)")
    g.add_argument("--map", help="contract=theirs,... names of a plant with other variable names")
    g.add_argument("--ssm", help="SSP parameter mapping file (.ssm) with the same")
    g.add_argument("--plant-param", help="NAME=VALUE,... the plant FMU's own parameters")
    g.add_argument("--excitation", choices=EXCITATIONS, default="multisine", help="torque excitation (multisine)")
    g.add_argument("--tau-max", type=finite("--tau-max"), default=0.5, help="torque limit per wheel [N m] (0.5)")
    g.add_argument("--duration", type=finite("--duration"), default=60.0, help="excitation length [s] (60)")
    g.add_argument("--hold", type=finite("--hold"), default=20.0,
                   help="seconds also recorded at the operating point to check the threshold (20; 0: none)")
    g.add_argument("--seed", type=int, default=0, help="excitation and noise seed (0)")
    g.add_argument("--noise-variance", type=finite("--noise-variance"), default=1e-6,
                   help="sensor noise added to the FMU's states (1e-6, as the system's SensorNoise)")
    g.add_argument("--step", type=finite("--step"), default=1e-3, help="communication step [s] (0.001)")
    t = p.add_argument_group("threshold")
    t.add_argument("--far", help="false-alarm target per hour, e.g. 0.1/h or 0.1 (without it: --threshold)")
    t.add_argument("--far-hours", type=finite("--far-hours"), default=1.0,
                   help="fault-free hours simulated on the identified model (1)")
    t.add_argument("--far-method", choices=("evt", "poisson"), default="evt",
                   help="evt: Gumbel fit of 10-s block maxima (default); poisson: exact bound alone (3/FAR hours)")
    t.add_argument("--confidence", type=finite("--confidence"), default=0.95, help="of the bound and intervals")
    t.add_argument("--window", type=_window, default=0.1, help="moving-average window [s] or 'auto' (0.1)")
    t.add_argument("--threshold", type=finite("--threshold"), default=8e-4, help="threshold without --far (8e-4)")
    t.add_argument("--no-delays", action="store_true", help="skip the simulated detection delays")
    add_point_options(p)
    add_scheme_option(p, "decoupled (the body-frame bank, for a robot that moves) unless --phi/--vx/--vy give a "
                         "design point")
    p.add_argument("--holdout", type=finite("--holdout"), default=0.3,
                   help="share of the record at its end kept out of the fit to measure it (0.3)")
    p.add_argument("--out", help="write calibration.json, design.json, report.md and fit.png here")
    add_log_options(p)
    p.set_defaults(func=run)
    return p

