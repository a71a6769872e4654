"""One Ctrl-C while the ``fdi`` command is still loading its modules ends it with one line, not a traceback.

Python needs about two seconds to import numpy, scipy and the modules of the command line before
:func:`fdi.cli.main` can catch anything.  :func:`starting` wraps those imports (in ``fdi/__init__.py`` and
``fdi/cli/__init__.py``): when the process is the ``fdi`` command (its console script or ``python -m fdi``), a KeyboardInterrupt there prints ``fdi: interrupted while starting; nothing was
run`` and exits with status 130, the status of every interrupted ``fdi`` command.  In any other process (a
user's script or notebook importing ``fdi``) the interrupt propagates unchanged.  Standard library only.
"""

import contextlib
import os
import sys

__all__ = ["starting", "is_fdi_command"]


def is_fdi_command(argv=None, orig_argv=None):
    """Whether this process is the ``fdi`` command rather than a program that imports ``fdi``."""
    argv = sys.argv if argv is None else argv
    orig = list(getattr(sys, "orig_argv", ()) if orig_argv is None else orig_argv)
    if argv and os.path.splitext(os.path.basename(argv[0]))[0] == "fdi":  # the console script
        return True
    return any(a == "-m" and b == "fdi" for a, b in zip(orig, orig[1:]))


@contextlib.contextmanager
def starting():
    try:
        yield
    except KeyboardInterrupt:
        if not is_fdi_command():
            raise
        sys.stderr.write("fdi: interrupted while starting; nothing was run\n")
        sys.stderr.flush()
        raise SystemExit(130) from None
