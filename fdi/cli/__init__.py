"""The ``fdi`` command line: one module per command, listed in :data:`COMMANDS`.

Each command module has ``register(subparsers)``, which adds its parser and
sets ``func`` (the function that runs it) on it.  Every error from bad input
exits with status 2 and one line ``fdi: error: ...``.

Nothing in the library imports this package: it sits on top of the math
(``fdi``), the FMI layer (``fdi.fmi``) and the studies (``fdi.studies``).
"""

import argparse
import sys

from ..exceptions import FDIError
from . import build, campaign, codegen, cosim, demo, design, paper, simulate, validate
from ._options import CLIError

__all__ = ["main", "build_parser", "COMMANDS", "CLIError"]

#: The commands, in the order ``fdi --help`` lists them.
COMMANDS = (design, simulate, paper, build, cosim, demo, validate, campaign, codegen)


def build_parser():
    p = argparse.ArgumentParser(prog="fdi", description="Fault detection and isolation for a three-wheel "
                                "omnidirectional robot (Massoumnia residual generators).")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.register(sub)
    return p


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FDIError, ValueError, FileNotFoundError) as exc:
        print(f"fdi: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
