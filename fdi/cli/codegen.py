"""``fdi codegen``: the diagnoser of one design as a C99 library and, with ``--fmu``, the native FMU."""

from pathlib import Path

from ..fmi.codegen import (
    NATIVE_MODEL_NAME,
    design_comment,
    load_design,
    spec_from_options,
    write_library,
)
from ..fmi.native import build_native_fmu
from ._options import (
    CLIError,
    add_point_options,
    add_scheme_option,
    finite,
    fmi_arg,
    measure_matrix,
    parse_float_list,
    scheme_from_args,
)

__all__ = ["register"]


def _spec_from_args(a):
    if a.design:
        if any(v is not None for v in (a.phi, a.vx, a.vy, a.poles, a.measure)):
            raise CLIError("--design FILE replaces --phi/--vx/--vy/--poles/--measure; give one or the other")
        spec = load_design(a.design, h=a.step, window=a.window, threshold=a.threshold)
        if a.scheme is not None and spec.scheme != a.scheme:
            raise CLIError(f"--scheme {a.scheme} contradicts --design {a.design}, a {spec.scheme} design (kind "
                           f"{spec.kind!r}); leave --scheme out or give a {a.scheme} design")
        return spec
    scheme, _ = scheme_from_args(a, measure_matrix(a.measure))
    poles = None if a.poles is None else parse_float_list("--poles", a.poles)
    return spec_from_options(a.phi, a.vx, a.vy, poles, h=a.step or 1e-3, window=a.window, threshold=a.threshold,
                             C=measure_matrix(a.measure), scheme=scheme)


def run(a):
    if a.fmi != 2 and not a.fmu:
        raise CLIError(f"--fmi {a.fmi} is the FMI version of the native FMU; give it with --fmu")
    spec = _spec_from_args(a)
    out = Path(a.out)
    paths = write_library(spec, out, a.prefix)
    print(design_comment(spec, "  "))
    print("wrote " + ", ".join(str(p) for p in paths))
    if a.fmu:
        fmu = build_native_fmu(spec, out, compile=not a.no_compile, fmi=a.fmi)
        print(f"wrote {fmu}" + (" (sources only)" if a.no_compile else ""))
    return 0


def register(subparsers):
    """Add ``fdi codegen`` to the command line."""
    p = subparsers.add_parser("codegen", help="generate the diagnoser as a C99 library (and a native FMU)",
                              description="Generate a dependency-free C99 library (header and source) for one "
                              "diagnoser design, and optionally the native co-simulation FMU "
                              f"{NATIVE_MODEL_NAME}.fmu around it (FMI 2.0, or 3.0 with --fmi 3).")
    add_point_options(p)
    p.add_argument("--measure", help="measured states, e.g. X,Y,phi (default: all six; the FMU needs all six)")
    add_scheme_option(p, "the design file's; else decoupled where phi, VX, VY and Vphi are measured and no "
                         "design point --phi/--vx/--vy is given, fixed otherwise")
    p.add_argument("--design", help="a design export (fdi design --json FILE [--step h], or the JSON of "
                   "fdi.decoupling.MovingDesign.as_dict()) instead of the design options")
    p.add_argument("--step", type=finite("--step"), default=None,
                   help="sample time [s] (default: the design file's discretisation, else 0.001)")
    p.add_argument("--window", type=finite("--window"), default=0.1, help="moving-average window [s] (0.1)")
    p.add_argument("--threshold", type=finite("--threshold"), default=8e-4, help="threshold on ||r_i|| (8e-4)")
    p.add_argument("--prefix", default="fdi_diag", help="file and symbol prefix of the library (fdi_diag)")
    p.add_argument("--fmu", action="store_true", help=f"also build {NATIVE_MODEL_NAME}.fmu into --out")
    p.add_argument("--no-compile", action="store_true", help="with --fmu: sources only, no platform binary")
    p.add_argument("--fmi", type=fmi_arg, default=2, help="with --fmu: the FMI version of the FMU, 2 (default) or 3")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)
    return p
