"""The master's stepping loop compiled: ``steploop.c``, built once per source and compiler, loaded with ctypes.

The master (:mod:`fdi.fmi.master`) runs the macro steps of a co-simulation through
:func:`load` when it can, and its own Python loop otherwise; both make the same FMI
calls in the same order on the same buffers, so their records are identical bit for
bit (``tests/test_steploop.py``).  In C, the time between the FMUs' calls is a few
nanoseconds instead of the microseconds of a Python loop (``benchmarks/bench_native_system.py``).

The library is compiled with the C compiler of ``$CC`` (else ``cc`` or ``gcc``) into
``$FDI_CACHE_DIR/steploop`` (default ``~/.cache/fdi/steploop``), one file per digest
of the source and the compiler.  Without a compiler, or with ``FDI_STEP_LOOP=python``,
the Python loop runs (:func:`load` returns None and :data:`reason` says why).
"""

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from .._cache import cache_dir

__all__ = ["load", "use_stubs", "FdiCall", "FdiUnit", "FdiRec", "KINDS", "reason", "FAILED", "NONFINITE",
           "TERMINATED", "EARLY", "TIME_EVERY", "unit_step_time"]

SOURCE = Path(__file__).with_name("steploop.c")
#: How the loop stopped (``fail[1]``): a call failed, a Float64 output is not finite, an FMU ended the simulation,
#: an FMI 3 FMU returned early from fmi3DoStep.
FAILED, NONFINITE, TERMINATED, EARLY = 1, 2, 3, 4
#: NumPy type of a signal buffer or a call's values -> its code in steploop.c (``K_*``)
KINDS = {"f8": 0, "f4": 1, "i1": 2, "i2": 3, "i4": 4, "i8": 5, "u1": 6, "u2": 7, "u4": 8, "u8": 9, "?": 10}
#: The compiled loop times every doStep of an FMU, or, once its first 64 steps averaged under 2 us, one macro step
#: in every TIME_EVERY (steploop.c's FDI_TIME_EVERY); :func:`unit_step_time` scales what it sampled.
TIME_EVERY = 16
#: Why the compiled loop is not used (None while it is, or before the first :func:`load`).
reason = None


_P, _I, _D = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double


class FdiCall(ctypes.Structure):
    _fields_ = [("fn", _P), ("vr", _P), ("n", _I), ("fmi3", _I), ("kind", _I), ("src_kind", _I), ("src", _P),
                ("store", _P), ("first", _I), ("code", _I), ("buf", _P), ("last", _P), ("have_last", _I)]


class FdiUnit(ctypes.Structure):
    _fields_ = [("component", _P), ("do_step", _P), ("bool_status", _P), ("real_status", _P), ("fmi3", _I),
                ("step_code", _I), ("bool_status_code", _I), ("real_status_code", _I), ("set0", _I), ("nset", _I),
                ("get0", _I), ("nget", _I), ("fin_first", _I), ("fin_n", _I), ("step_time", _D), ("ended", _I),
                ("ended_status", _I), ("ended_at", _D), ("every", _I), ("n_every", _I), ("sampled_time", _D),
                ("n_sampled", _I), ("n_sampling", _I)]


def unit_step_time(u):
    """Seconds a unit of the compiled loop spent in doStep: the steps timed one by one, and the sampled ones scaled
    by the steps run while sampling."""
    return u.step_time + (u.sampled_time * u.n_sampling / u.n_sampled if u.n_sampled else 0.0)


class FdiRec(ctypes.Structure):
    _fields_ = [("store", _P), ("size", _I), ("slots", _P), ("n", _I), ("rec", _P)]


_lib = None


def _compiler():
    for cc in (os.environ.get("CC"), "cc", "gcc"):
        if cc and shutil.which(cc):
            return shutil.which(cc)
    return None


def load():
    """The compiled loop's ``fdi_step_loop`` function, or None (then :data:`reason` says why)."""
    global _lib, _stubs, reason
    if os.environ.get("FDI_STEP_LOOP", "").lower() == "python":
        reason = "FDI_STEP_LOOP=python"
        return None
    if _lib is not None:
        return _lib
    cc = _compiler()
    if cc is None:
        reason = "no C compiler (set CC, or install cc or gcc)"
        return None
    src = SOURCE.read_bytes()
    digest = hashlib.sha256(src + b"\0" + cc.encode() + b"\0" + str(os.path.getmtime(cc)).encode()).hexdigest()[:20]
    target = cache_dir("steploop") / f"libfdi_steploop_{digest}.so"
    if not target.is_file():
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
                out = Path(tmp) / target.name
                proc = subprocess.run([cc, "-O2", "-std=c99", "-D_POSIX_C_SOURCE=199309L", "-shared", "-fPIC",
                                       str(SOURCE), "-o", str(out), "-lm"], capture_output=True, text=True, timeout=120)
                if proc.returncode != 0:
                    reason = f"{cc} failed on {SOURCE.name}: {proc.stderr.strip()[-300:]}"
                    return None
                os.replace(out, target)  # atomic: a concurrent build writes the same bytes
        except (OSError, subprocess.SubprocessError) as exc:
            reason = f"could not build {SOURCE.name} into {target.parent}: {exc}"
            return None
    try:
        lib = ctypes.CDLL(str(target))
    except OSError as exc:
        reason = f"could not load {target}: {exc}"
        return None
    fn = lib.fdi_step_loop
    P = ctypes.c_void_p
    fn.argtypes = [ctypes.POINTER(FdiUnit), ctypes.c_int64, ctypes.POINTER(FdiCall), P, ctypes.c_double,
                   ctypes.c_double, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64, ctypes.POINTER(FdiRec),
                   ctypes.c_int64, P, P]
    fn.restype = ctypes.c_int64
    stubs = lib.fdi_use_stubs
    stubs.argtypes = [ctypes.POINTER(FdiUnit), ctypes.c_int64, ctypes.POINTER(FdiCall)]
    stubs.restype = None
    _lib, _stubs, reason = fn, stubs, None
    return fn


_stubs = None


def use_stubs(units, n, calls):
    """Point every FMI function of a plan at a function that does nothing (for measuring the loop's own cost)."""
    _stubs(units, n, calls)
