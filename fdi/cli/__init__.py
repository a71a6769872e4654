"""The ``fdi`` command line: one module per command, listed in :data:`COMMANDS`.

Each command module has ``register(subparsers)``, which adds its parser and
sets ``func`` (the function that runs it) on it.  Every error from bad input
exits with status 2 and one line ``fdi: error: ...``.  ``fdi COMMAND ...``
imports that command's module alone (the others pull in what it does not
need: scipy.signal, matplotlib, the FMU builder); ``fdi --help`` and an
unknown command import them all.

Nothing in the library imports this package: it sits on top of the math
(``fdi``), the FMI layer (``fdi.fmi``) and the studies (``fdi.studies``).
"""

import argparse
import sys
from importlib import import_module

from .._startup import caused_by_interrupt, started
from ..design import placement_cache, use_placement_cache
from ..exceptions import FDIError
from ._options import CLIError

__all__ = ["main", "build_parser", "COMMANDS", "CLIError"]

#: The commands (module names in fdi.cli), in the order ``fdi --help`` lists them.
COMMANDS = ("design", "simulate", "paper", "build", "cosim", "demo", "validate", "campaign", "codegen", "calibrate",
            "diagnose", "ros")


def build_parser(command=None):
    """The ``fdi`` parser: every command's, or only ``command``'s when it is one of :data:`COMMANDS`."""
    p = argparse.ArgumentParser(prog="fdi", description="Fault detection and isolation for a three-wheel "
                                "omnidirectional robot (Massoumnia residual generators).")
    sub = p.add_subparsers(dest="command", required=True)
    for name in (command,) if command in COMMANDS else COMMANDS:
        import_module(f".{name}", __name__).register(sub)

    def error(message):  # one line, as every command's own errors (fdi.cli._options.one_line_errors)
        p.exit(2, f"fdi: error: {message} (fdi --help lists the commands)\n")

    p.error = error
    return p


def _os_error(exc):
    """One line for a file-system error: what failed, on which path, and why."""
    what = exc.strerror or type(exc).__name__
    where = exc.filename if exc.filename is not None else ""
    other = f" -> {exc.filename2}" if getattr(exc, "filename2", None) else ""
    return f"{where}{other}: {what}" if where else str(exc)


def main(argv=None):
    """Run ``fdi`` with ``argv``; returns the exit status (0 success, 1 a failed check, 2 bad input, 130 Ctrl-C)."""
    started()  # from here a Ctrl-C is a KeyboardInterrupt, which each command handles
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser(argv[0] if argv else None).parse_args(argv)
    except KeyboardInterrupt:
        print("fdi: interrupted while starting; nothing was run", file=sys.stderr)
        return 130
    before = placement_cache()
    try:
        use_placement_cache()  # the command keeps its pole placements between runs (~/.cache/fdi/placements)
        return int(args.func(args) or 0)
    except ImportError as exc:  # a Ctrl-C inside an extension module's initialisation arrives as ImportError
        if not caused_by_interrupt(exc):
            raise
        print(f"fdi: {args.command} interrupted; what was written so far is kept", file=sys.stderr)
        return 130
    except (FDIError, ValueError) as exc:
        print(f"fdi: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an --out that is a file, a folder that cannot be written, a missing input file
        print(f"fdi: error: {_os_error(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"fdi: error: {args.command}: out of memory; shorten the run (--duration) or the window (--window)",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fdi: {args.command} interrupted; what was written so far is kept", file=sys.stderr)
        return 130
    finally:  # main() called from a program leaves the program's choice as it was
        use_placement_cache(False if before is None else before)


if __name__ == "__main__":
    sys.exit(main())
