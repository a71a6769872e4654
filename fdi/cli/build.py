"""``fdi build``: build the FMUs of ``fmu_src/`` (and the native diagnoser FMU)."""

import argparse
import time

from ..fmi.build import NATIVE_NAME, build_fmus

__all__ = ["register"]


def run(a):
    t0 = time.perf_counter()
    names = None if not a.only else [s.strip() for s in a.only.split(",") if s.strip()]
    built = build_fmus(a.out, names, a.src)
    for name, path in built.items():
        print(f"{name:16s} {path}  ({path.stat().st_size / 1024:.0f} kB)")
    print(f"built {len(built)} FMU(s) in {time.perf_counter() - t0:.2f} s")
    return 0


def register(subparsers):
    """Add ``fdi build [--out DIR] [--only NAMES] [--src DIR]``."""
    p = subparsers.add_parser("build", help="build the FMUs of fmu_src/ with pythonfmu",
                              description="Build every FMU of fmu_src/ (one folder per FMU) into DIR/<Name>.fmu, "
                              f"and {NATIVE_NAME}.fmu (the diagnoser as C, for the default design).",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default="fmus", help="output folder")
    p.add_argument("--only", default=None, help="comma-separated FMU names (default: all)")
    p.add_argument("--src", default=None, help="FMU source folder (default: fmu_src/ next to the fdi package)")
    p.set_defaults(func=run)
    return p
