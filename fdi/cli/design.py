"""``fdi design``: linearize, check isolability, design the generators, export the design."""

from ..decoupling import design_moving_bank
from ..design import design_bank
from ..model import linearize
from ..structured import design_structured_bank
from ..studies.report import write_json
from ._options import (
    CLIError,
    add_point_options,
    add_scheme_option,
    finite,
    measure_matrix,
    one_line_errors,
    parse_float_list,
    point_from_args,
    prepare_out_file,
    scheme_from_args,
)

__all__ = ["register"]


def run(a):
    C = measure_matrix(a.measure)
    poles = None if a.poles is None else parse_float_list("--poles", a.poles)
    if a.step is not None and a.step <= 0:
        raise CLIError(f"--step must be positive; got {a.step}")
    if a.step is not None and not a.json:
        raise CLIError("--step exports the discretisation into the --json file; expected --json FILE with it")
    if a.json:
        prepare_out_file(a.json, "--json")
    scheme, why = scheme_from_args(a, C)
    if a.sensor_isolation:
        if a.json:
            raise CLIError("--sensor-isolation prints the structured bank; its design export is not written yet "
                           "(the data path runs the wheel bank): drop --json or --sensor-isolation")
        d = design_structured_bank(C=C, scheme=scheme, point=point_from_args(a) if scheme == "fixed" else None,
                                   poles=poles)
    elif scheme == "decoupled":
        d = design_moving_bank(C=C, poles=poles)
    else:
        d = design_bank(linearize(point_from_args(a), C=C), poles=poles)
    print(f"scheme: {scheme} ({why})")
    print(d)
    if a.json:
        write_json(a.json, d.export(a.step))
        print(f"\ndesign written to {a.json}")
    return 0


def register(sub):
    d = sub.add_parser("design", help="linearize, check isolability, design the generators")
    add_point_options(d)
    d.add_argument("--measure", help="measured states, e.g. X,Y,phi (default: all six)")
    add_scheme_option(d)
    d.add_argument("--json", help="write the design export to this file")
    d.add_argument("--step", type=finite("--step"), help="also export the ZOH discretisation at this step [s]")
    d.add_argument("--sensor-isolation", action="store_true",
                   help="the structured bank that tells wheel from sensor faults: its generators, which residual "
                        "each fault lights, and the faults the measurement cannot tell apart")
    d.set_defaults(func=run)
    return one_line_errors(d)
