"""One Ctrl-C while the ``fdi`` command is still loading its modules ends it with one line, not a traceback.

Python needs one to two seconds to import numpy, scipy and the modules of the command line before
:func:`fdi.cli.main` can catch anything, and a KeyboardInterrupt raised inside an extension module's
initialisation does not even arrive as one (``ImportError: initialization failed``, the interrupt only its
context), or is swallowed by a library that treats the failed import as optional.  So when the process is
the ``fdi`` command (its console script or ``python -m fdi``), :func:`begin` (the first thing
``fdi/__init__.py`` does) makes SIGINT print ``fdi: interrupted while starting; nothing was run`` and exit at
once with status 130, the status of every interrupted ``fdi`` command, wherever the imports are; and
:func:`started` (the first thing :func:`fdi.cli.main` does) gives SIGINT back to Python's KeyboardInterrupt,
which every command handles (what it wrote is kept).  :func:`caused_by_interrupt` recognises an ImportError
that a Ctrl-C caused, for the imports a command makes later.  In any other process (a user's script or
notebook importing ``fdi``) nothing changes.  Standard library only.
"""

import os
import signal
import sys
import threading

__all__ = ["begin", "started", "is_fdi_command", "caused_by_interrupt"]

_MESSAGE = "fdi: interrupted while starting; nothing was run\n"


def is_fdi_command(argv=None, orig_argv=None):
    """Whether this process is the ``fdi`` command rather than a program that imports ``fdi``."""
    argv = sys.argv if argv is None else argv
    orig = list(getattr(sys, "orig_argv", ()) if orig_argv is None else orig_argv)
    if argv and os.path.splitext(os.path.basename(argv[0]))[0] == "fdi":  # the console script
        return True
    return any(a == "-m" and b == "fdi" for a, b in zip(orig, orig[1:]))


def _exit_with(message):
    # at once, without the interpreter's clean-up: an import cut in the middle can leave an extension module half
    # initialised, and cleaning that up at a normal exit aborted once in 20 runs ("free(): double free detected
    # in tcache 2", status -6)
    try:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        os.write(2, message.encode())
    finally:
        os._exit(130)


def _exit_now(signum, frame):
    _exit_with(_MESSAGE)  # nothing was run, so there is nothing else to close or write


def begin():
    """In the ``fdi`` command's main thread, before the heavy imports: a SIGINT exits at once with one line."""
    if is_fdi_command() and threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _exit_now)


def _in_import(frame):
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _interrupt_running(signum, frame):
    # a command imports what it needs as it goes (scipy.signal for a design, matplotlib for a plot): a
    # KeyboardInterrupt raised inside the import machinery comes out as "Exception ignored in ..." lines or an
    # ImportError, so there the command ends at once with its one line (every file fdi writes is written to a
    # temporary name and renamed, so nothing is left half written); anywhere else it is a KeyboardInterrupt
    if _in_import(frame):
        _exit_with(_RUNNING)
    raise KeyboardInterrupt


_RUNNING = "fdi: interrupted; what was written so far is kept\n"


def started():
    """The command runs from here: SIGINT is a KeyboardInterrupt again (when :func:`begin` had changed it), except
    inside an import, where it ends the process at once with one line."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is _exit_now:
        signal.signal(signal.SIGINT, _interrupt_running)


def caused_by_interrupt(exc):
    """Whether ``exc`` is a KeyboardInterrupt or was raised while one was handled (its cause or context)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False
