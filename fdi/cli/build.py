"""``fdi build``: build the FMUs of ``fmu_src/`` (and the native diagnoser FMU), or the Python-free system."""

import argparse
import time

from ..fmi.build import NATIVE_NAME, build_fmus
from ..fmi.native_system import build_native_system
from ._options import CLIError, add_fmi_option, fmu_folder, one_line_errors

__all__ = ["register"]


def run(a):
    t0 = time.perf_counter()
    out = fmu_folder(a, a.out)
    if a.native:
        if a.only or a.src:
            raise CLIError("--native builds the five native FMUs and their .ssp; it takes no --only or --src")
        built = build_native_system(out, fmi=a.fmi)
    else:
        names = None if not a.only else [s.strip() for s in a.only.split(",") if s.strip()]
        built = build_fmus(out, names, a.src, fmi=a.fmi)
    for name, path in built.items():
        print(f"{name:20s} {path}  ({path.stat().st_size / 1024:.0f} kB)")
    what = ("FMU(s)" if a.fmi == 2 else "FMI 3.0 FMU(s)") if not a.native else \
        f"files of the native system (FMI {a.fmi}.0, no Python at run time)"
    print(f"built {len(built)} {what} in {time.perf_counter() - t0:.2f} s")
    return 0


def register(subparsers):
    """Add ``fdi build [--out DIR] [--only NAMES] [--src DIR] [--native] [--fmi 2|3]``."""
    p = subparsers.add_parser("build", help="build the FMUs of fmu_src/ with pythonfmu (--native: the C system)",
                              description="Build every FMU of fmu_src/ (one folder per FMU) into DIR/<Name>.fmu, "
                              f"and {NATIVE_NAME}.fmu (the diagnoser as C, for the default design). With --native: "
                              "the Python-free system instead, RobotPlantNative, FaultInjectionNative, "
                              f"SensorNoiseNative, SupervisorNative and {NATIVE_NAME} (C99, compiled with CMake) and "
                              "the archive fdi-robot-native.ssp wiring them (docs/native_system.md).",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default=None, help="output folder (default fmus/, with --fmi 3 fmus3/)")
    p.add_argument("--only", default=None, help="comma-separated FMU names (default: all)")
    p.add_argument("--src", default=None, help="FMU source folder (default: fmu_src/ next to the fdi package)")
    p.add_argument("--native", action="store_true", help="build the native system (five C FMUs and their .ssp)")
    add_fmi_option(p, "to build (3: every FMU as FMI 3.0, the native ones included, and the .ssp archives of them)")
    p.set_defaults(func=run)
    return one_line_errors(p)
