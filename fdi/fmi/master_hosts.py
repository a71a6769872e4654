"""The caller's side of the FMU host processes (:mod:`fdi.fmi.host`), one per thread of the caller (:mod:`fdi.fmi.master`)."""

import atexit
import mmap
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time as _time
from multiprocessing.connection import Connection
from pathlib import Path

from .master_result import _CALLS, CosimError, _decode

__all__ = ["shutdown_hosts"]

_START_TIMEOUT = 120.0
_PROGRESS_BYTES = 64
_HOSTS = {}
_HOSTS_LOCK = threading.Lock()


class _Host:
    """The caller's side of one FMU host process."""

    def __init__(self):
        self.owner = os.getpid()
        self.proc = None
        ours, theirs = socket.socketpair()
        self._progfile = tempfile.TemporaryFile()  # unlinked at once: nothing stays in the temporary folder
        self._progfile.truncate(_PROGRESS_BYTES)
        self._mm = mmap.mmap(self._progfile.fileno(), _PROGRESS_BYTES)
        self.progress = memoryview(self._mm).cast("q")
        # the host imports this very fdi package: its folder first on sys.path, in place of the working directory
        # that -c would put there (and whose ./fdi, if any, would win over this one)
        code = (f"import sys; sys.path[0] = {str(Path(__file__).resolve().parents[2])!r}; "
                "from fdi.fmi.host import main; main()")
        pfd = self._progfile.fileno()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", code, str(theirs.fileno()), str(pfd), str(os.getpid())],
                pass_fds=(theirs.fileno(), pfd), stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            ours.close()
            raise CosimError(f"cannot start the FMU host process ({sys.executable} -m fdi.fmi.host): "
                             f"{exc.strerror or exc}") from None
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())
        try:
            msg = self._wait(_START_TIMEOUT, None)
        except BaseException:
            self.kill()
            raise
        if msg is None or msg[0] != "ready":
            self.kill()
            raise CosimError(f"the FMU host process did not start: {msg[1] if msg else 'no answer'}")

    def alive(self):
        return self.proc is not None and self.proc.poll() is None and self.owner == os.getpid()

    def _wait(self, limit, timeout, names=None, t0=0.0, h=1.0):
        """The host's next message; None if it died.  ``limit``: seconds for the whole wait (start-up);
        ``timeout``: seconds one FMU call (an unchanged progress word) may take."""
        begin = last_change = _time.monotonic()
        last = None
        while True:
            try:
                if self.conn.poll(0.1):
                    return self.conn.recv()
            except (EOFError, OSError):
                return None
            now = _time.monotonic()
            if self.proc.poll() is not None:
                try:
                    if self.conn.poll(0):
                        return self.conn.recv()
                except (EOFError, OSError):
                    pass
                return None
            code = self.progress[0]
            if code != last:
                last, last_change = code, now
            elif timeout is not None and now - last_change > timeout:
                self.kill()
                raise self.describe(code, names, t0, h, f"did not return within {timeout:g} s", timeout=True)
            if limit is not None and now - begin > limit:
                self.kill()
                raise CosimError(f"the FMU host process did not answer within {limit:g} s")

    def describe(self, code, names, t0, h, what, timeout=False):
        k, ci, call = _decode(code) if code else (-1, 0, 0)
        if not code or names is None or ci >= len(names):
            return CosimError(f"the FMU host process {what} outside any FMU call")
        comp, file = names[ci]
        when = (f"at set-up (t = {t0:.6g} s)" if k < 0 else
                f"after the run (t = {t0 + k * h:.6g} s)" if k >= names.steps else
                f"in macro step {k} (t = {t0 + k * h:.6g} s)")
        if timeout:
            return CosimError(f"component {comp!r} ({file}): {_CALLS[call]} {what} {when}; the FMU host process was "
                              "stopped (raise the limit with timeout= or --timeout)", comp)
        return CosimError(f"component {comp!r} ({file}): the FMU host process {what} during {_CALLS[call]} {when}; "
                          "the FMU's log is lost with it", comp)

    def run(self, job, timeout, names):
        if not self.alive():
            raise CosimError("the FMU host process is gone")
        self.progress[0] = 0
        try:
            try:
                self.conn.send(("run", job))
            except (OSError, EOFError):
                msg = None
            else:
                msg = self._wait(None, timeout, names, job["t0"], job["h"])
        except KeyboardInterrupt:
            self.kill()  # the host runs in a session of its own: a Ctrl-C stops it from here
            raise
        if msg is None:
            code = self.progress[0]
            try:
                rc = self.proc.wait(5)
            except subprocess.TimeoutExpired:
                rc = None
            self.kill()
            rc = self.proc.returncode if rc is None else rc
            how = (f"was killed by {signal.Signals(-rc).name}" if rc < 0 and -rc in signal.valid_signals()
                   else f"exited with status {rc}")
            raise self.describe(code, names, job["t0"], job["h"], how)
        kind, payload = msg
        if kind == "ok":
            return payload
        if kind == "interrupted":
            raise KeyboardInterrupt
        raise CosimError.from_state(payload)

    def kill(self):
        """Stop the host and everything it started (its process group)."""
        if self.proc is not None and self.owner == os.getpid():
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError, OSError):
                pass
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                pass
        self._close()

    def shutdown(self):
        """Ask the host to quit (it frees nothing more: every run freed its instances), then stop its group."""
        if self.alive():
            try:
                self.conn.send(("quit",))
                self.proc.wait(5)
            except (OSError, EOFError, subprocess.TimeoutExpired):
                pass
        self.kill()

    def _close(self):
        for f in (self.conn.close if hasattr(self, "conn") else None, self._progfile.close):
            if f is not None:
                try:
                    f()
                except (OSError, BufferError):
                    pass


class _Names(list):
    """``(component, FMU file)`` by component index, and the number of macro steps."""

    def __init__(self, items, steps):
        super().__init__(items)
        self.steps = steps


def _host():
    key = (os.getpid(), threading.get_ident())
    with _HOSTS_LOCK:
        host = _HOSTS.get(key)
        if host is not None and not host.alive():
            host.kill()
            host = None
        if host is None:
            host = _HOSTS[key] = _Host()
        return host


def shutdown_hosts():
    """Stop this process's FMU host processes (done at exit; the next run starts a new one)."""
    with _HOSTS_LOCK:
        hosts = [h for (pid, _), h in _HOSTS.items() if pid == os.getpid()]
        for key in [k for k in _HOSTS if k[0] == os.getpid()]:
            del _HOSTS[key]
    for h in hosts:
        h.shutdown()


atexit.register(shutdown_hosts)
