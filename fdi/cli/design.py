"""``fdi design``: linearize, check isolability, design the generators, export the design."""

from ..design import design_bank
from ..model import linearize
from ..studies.report import write_json
from ._options import (
    CLIError,
    add_point_options,
    finite,
    measure_matrix,
    one_line_errors,
    parse_float_list,
    point_from_args,
    prepare_out_file,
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
    d = design_bank(linearize(point_from_args(a), C=C), poles=poles)
    print(d)
    if a.json:
        out = d.as_dict()
        if a.step is not None:
            out["discrete"] = [{"actuator": g.fault, "h": g.h, "Ad": g.Ad.tolist(), "Bd": g.Bd.tolist(),
                                "M": g.M.tolist(), "H": g.H.tolist(), "P": g.P.tolist(),
                                "input_order": "y (p), u (3), 1"} for g in d.discretize(a.step)]
        write_json(a.json, out)
        print(f"\ndesign written to {a.json}")
    return 0


def register(sub):
    d = sub.add_parser("design", help="linearize, check isolability, design the generators")
    add_point_options(d)
    d.add_argument("--measure", help="measured states, e.g. X,Y,phi (default: all six)")
    d.add_argument("--json", help="write the design export to this file")
    d.add_argument("--step", type=finite("--step"), help="also export the ZOH discretisation at this step [s]")
    d.set_defaults(func=run)
    return one_line_errors(d)
