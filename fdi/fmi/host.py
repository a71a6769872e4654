"""The FMU host process: runs the co-simulation jobs of :mod:`fdi.fmi.master` away from the caller.

Started by :class:`fdi.fmi.master.CoSimulation` (``main()`` with ``CONN PROGRESS PARENT``), one per
thread of the caller, in a session of its own (a Ctrl-C at the terminal reaches only the caller, which
then kills this process group).  It

* answers ``("run", job)`` with ``("ok", record)`` or ``("error", CosimError state)`` over the socket
  ``CONN``, running the job with :func:`fdi.fmi.master_loop._execute`;
* writes the FMU call it is in (component, call, macro step) into the shared word ``PROGRESS`` before
  every call, which the caller watches to stop a call that does not return within its time-out and to
  name the call a crash happened in;
* dies with its parent (``PR_SET_PDEATHSIG`` on Linux, and a thread that watches the parent's id), so
  nothing is left running when the caller is killed;
* ends with ``os._exit`` after flushing its output, on ``("quit",)`` or when the socket closes: every
  instance was freed at the end of its run and every result has been sent, and skipping the
  interpreter's finalisation keeps the exit clear of third-party FMU code (a pythonfmu instance whose
  Python code raised is deliberately never freed; see :meth:`fdi.fmi.master_instances._Instance.status_failed`).
"""

import ctypes
import mmap
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection

__all__ = ["main"]


def _die_with_parent(parent):
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch():
        while True:
            if os.getppid() != parent:
                os._exit(3)
            time.sleep(0.5)

    if os.getppid() != parent:
        os._exit(3)
    threading.Thread(target=watch, name="fdi-host-parent-watch", daemon=True).start()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    conn_fd, prog_fd, parent = (int(a) for a in argv[:3])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the caller handles Ctrl-C and stops this process
    _die_with_parent(parent)
    conn = Connection(conn_fd)
    try:
        from .master_loop import CosimError, _execute  # lazy: an import failure is reported to the caller
        mm = mmap.mmap(prog_fd, 64)
        progress = memoryview(mm).cast("q")
    except BaseException as exc:  # noqa: BLE001 - reported to the caller, which raises it
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        _exit(1)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        if not msg or msg[0] != "run":
            break
        try:
            reply = ("ok", _execute(msg[1], progress, sigint=False))
        except CosimError as exc:
            reply = ("error", exc.state())
        except KeyboardInterrupt:
            reply = ("interrupted", None)
        except BaseException as exc:  # noqa: BLE001 - a failure of the master itself, reported, not a traceback
            reply = ("error", {"message": f"the FMU host failed: {type(exc).__name__}: {exc}"})
        try:
            conn.send(reply)
        except (OSError, EOFError):
            break
    _exit(0)


def _exit(code):
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError, AttributeError):
            pass
    os._exit(code)


if __name__ == "__main__":
    main()
