"""``fdi cosim``: one scenario by FMI co-simulation of the robot system's FMUs."""

import json
from pathlib import Path

from ..studies.cosim import cosim_scenario, ensure_system_fmus, write_cosim_run
from ..studies.interrupt import interrupt_guard
from ..studies.report import SUMMARY_KEYS
from ._options import (
    add_fmi_option,
    add_scenario_options,
    add_timeout_option,
    check_disk,
    csv_bytes,
    fmu_folder,
    one_line_errors,
    order_arg,
    prepare_out,
    scenario_files,
    scenario_from_args,
)

__all__ = ["register"]


def run(a):
    sc = scenario_from_args(a)
    sc.check_size(True, "cosim")
    out = prepare_out(a.out or "out/cosim")
    check_disk(out, csv_bytes(sc), "run.csv")
    fmu_dir = fmu_folder(a, a.fmus)
    if a.system == "native":
        pass  # cosim_scenario builds the native FMUs into --fmus where missing (no pythonfmu FMU runs)
    elif a.fmi == 3 or a.ssp is None or Path(a.ssp).suffix.lower() != ".ssp" or a.fmus is not None:
        prepare_out(fmu_dir, "--fmus")  # with --fmi 3 the FMI 3.0 FMUs of --fmus, whatever an .ssp holds
        ensure_system_fmus(fmu_dir, fmi=a.fmi)
    else:
        fmu_dir = None  # the FMUs packed in the .ssp
    with interrupt_guard():   # one Ctrl-C stops the run, even where an FMU catches it
        res = cosim_scenario(sc, fmu_dir=fmu_dir, plant=a.plant, ssp=a.ssp, order=a.order, diagnoser=a.diagnoser,
                             system=a.system, timeout=a.timeout, fmi=a.fmi)
    moving = "" if sc.trajectory is None else f"{sc.trajectory.describe()}, {sc.scheme} diagnoser, "
    write_cosim_run(res, out, title=f"co-simulation{', FMI 3.0' if a.fmi == 3 else ''}, {moving}faults "
                    f"{a.faults or 'none'}"
                    + (", native system" if a.system == "native" else
                       ", native diagnoser" if a.diagnoser == "native" else ""),
                    extra={"diagnoser": "native" if a.system == "native" else a.diagnoser, "system": a.system,
                           "fmi": a.fmi},
                    plot=not a.no_plot)
    print(json.dumps({k: res.summary[k] for k in SUMMARY_KEYS}, indent=1))
    c = res.cosim
    print(f"{c.steps} macro steps in {c.wall_time:.2f} s ({c.steps / c.wall_time:.0f} steps/s, "
          f"overhead {c.overhead:.2f} x the FMUs' do_step time)")
    print(f"written to {out}/ ({scenario_files(sc, a)})")
    return 0


def register(sub):
    """Add ``fdi cosim``."""
    p = sub.add_parser("cosim", help="co-simulate one scenario with the FMUs (FMPy master, SSP system)")
    add_scenario_options(p)
    p.add_argument("--fmus", default=None, help="folder with the five FMUs (default fmus/, with --fmi 3 fmus3/; "
                                                "built if needed)")
    p.add_argument("--ssp", default=None, help="system: .ssd, its folder or .ssp archive (default: the repository's "
                                               "ssp/)")
    p.add_argument("--plant", default=None, help="run this plant FMU as RobotPlant")
    p.add_argument("--order", type=order_arg, default="gauss-seidel",
                   help="gauss-seidel (default), jacobi, or a comma-separated Gauss-Seidel sequence")
    p.add_argument("--diagnoser", choices=("python", "native"), default="python",
                   help="the pythonfmu Diagnoser (default) or the native C one (DiagnoserNative, generated for the "
                        "scenario's design and built into --fmus if not there yet)")
    p.add_argument("--system", choices=("python", "native"), default="python",
                   help="python: the pythonfmu FMUs (default); native: the Python-free system, all five components "
                        "native C FMUs built into --fmus if not there yet (docs/native_system.md)")
    add_fmi_option(p, "to run")
    add_timeout_option(p)
    p.set_defaults(func=run)
    return one_line_errors(p)
