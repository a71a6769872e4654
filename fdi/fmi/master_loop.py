"""The master's stepping loop: one job run in this process, in Python or compiled (:mod:`fdi.fmi.steploop`).

:func:`_execute` runs one job :meth:`fdi.fmi.master.CoSimulation.run` built (in an FMU host process or
in the caller's): instantiate, parameterise, initialise, step with :func:`step_loop`, terminate and free.
FMI 2.0 and 3.0 instances alike (:mod:`fdi.fmi.master_instances`): the loop calls each one's own FMI
functions with their own signatures on the signal buffers of the plan, one buffer per value type.
"""

import ctypes
import math
import signal
import threading
import time as _time
import warnings

import numpy as np
from fmpy.fmi2 import fmi2ValueReference

from . import steploop
from .master_instances import early_return, instance
from .master_result import _CALL_ID, CosimError, _Failed, _NonFinite

__all__ = ["step_loop"]

#: Macro steps per call of the compiled loop: between calls Python handles signals (one Ctrl-C stops the run).
_CHUNK = 4096
#: True: the compiled loop calls functions that do nothing instead of the FMUs' (its own cost alone; the FMUs stay
#: initialised and the record is meaningless) -- for benchmarks/bench_native_system.py only.
_STUB_FMI = False
_CALL_NAME = {v: k for k, v in _CALL_ID.items()}


def _execute(job, progress=None, sigint=True):
    """Run one job built by :meth:`CoSimulation.run` in this process: instantiate, parameterise, initialise,
    step, and terminate and free every instance.  Returns the raw record; raises CosimError, or
    KeyboardInterrupt for a Ctrl-C that a pythonfmu FMU swallowed (``sigint``: watch for them; a host,
    which never gets one, passes False, so that an FMU's own ``raise KeyboardInterrupt`` is its failure)."""
    prog = progress if progress is not None else memoryview(bytearray(16)).cast("q")
    got = _watch_sigint() if sigint else None
    t0, h, N = job["t0"], job["h"], job["N"]
    seq = [u.name for u in job["units"]]
    insts = {}
    t_start = _time.perf_counter()
    try:
        for ci, u in enumerate(job["units"]):
            insts[u.name] = instance(u, t0, t0 + N * h, job["logging_on"], prog, ci)
            insts[u.name].set_parameters(job["params"][u.name], t0)
        for name in seq:
            insts[name].enter_initialization()
        out = step_loop(insts, job["plan"], seq, t0, h, N, job["jacobi"], prog=prog,
                        check_finite=job["check_finite"], loop=job.get("loop", "auto"))
        init_time = _time.perf_counter() - t_start - out["wall"]
    except CosimError as exc:  # every component's log, not only the failing one's
        if got is not None and got.hit and any(i.interrupted() for i in insts.values()):
            raise KeyboardInterrupt from None
        exc.logs = {n: list(i.log) for n, i in insts.items()}
        raise
    finally:
        for inst in insts.values():
            inst.free(N)
        prog[0] = 0
        if got is not None:
            got.restore()
    return {**out, "init_time": init_time, "step_times": {n: insts[n].step_time for n in seq},
            "logs": {n: list(insts[n].log) for n in seq}}


class _SigintWatch:
    """Notes whether a SIGINT arrived while FMUs ran in this process, passing it on to the handler before."""

    def __init__(self):
        self.hit = False
        self.prev = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, self)

    def __call__(self, signum, frame):
        self.hit = True
        if callable(self.prev):
            self.prev(signum, frame)
        elif self.prev == signal.SIG_DFL:
            signal.default_int_handler(signum, frame)

    def restore(self):
        if signal.getsignal(signal.SIGINT) is self:
            signal.signal(signal.SIGINT, self.prev)


def _watch_sigint():
    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        return _SigintWatch()
    except (ValueError, TypeError, OSError):
        return None



def _vr_array(vrs):
    return (fmi2ValueReference * len(vrs))(*vrs)


def _calls(insts, plan, seq):
    """Per component, in sequence order: ``(instance, doStep, c, doStep's further arguments, its output flags,
    sets, gets, progress code of doStep, (first, n) of its Float64 outputs in the Float64 buffer or None)``.

    A set is ``[function, name, arguments, values buffer, source buffer, source slots (None: the buffer is a
    view of the source), values last sent, progress code, source slots (int64), converted, value references,
    n, value type, source type]``, a get ``(function, name, arguments, progress code, value references, n, value
    type, first slot)``: the ctypes functions FMPy prepared, called with arguments built once."""
    S = plan["S"]
    steps = []
    for ci, comp in enumerate(seq):
        inst = insts[comp]
        p = plan["units"][comp]
        c = ctypes.c_void_p(inst.fmu.component)
        sets, gets = [], []
        for fmi, kind, src_kind, items in p["sets"]:
            fn, fname, P = inst.function("Set", fmi)
            Src = S[src_kind]
            slots = np.array([i for _, i in items], dtype=np.intp)
            n = len(items)
            if kind == src_kind and np.all(np.diff(slots) == 1):  # contiguous in the signal buffer: a pointer into it
                lo = int(slots[0])
                buf, src = Src[lo:lo + n], None
                ptr = ctypes.cast(Src.ctypes.data + lo * Src.itemsize, P)
            else:
                buf, src = np.zeros(n, dtype=kind), slots
                ptr = buf.ctypes.data_as(P)
            vr = _vr_array([vr for vr, _ in items])
            # [7]: the bytes last sent: an input is set again only when its value changed (FMI inputs keep their
            # values), which saves most calls into FMUs whose inputs are constant for long spans
            sets.append([fn, fname, inst.value_args(c, vr, n, ptr), buf, Src, src, kind != src_kind, None,
                         (ci << 8) | _CALL_ID[fname], slots.astype(np.int64), vr, n, kind, src_kind])
        for fmi, kind, first, items in p["gets"]:
            fn, fname, P = inst.function("Get", fmi)
            St = S[kind]
            ptr = ctypes.cast(St.ctypes.data + first * St.itemsize, P)
            vr = _vr_array([vr for _, vr in items])
            gets.append((fn, fname, inst.value_args(c, vr, len(items), ptr), (ci << 8) | _CALL_ID[fname], vr,
                         len(items), kind, first))
        rest, flags = inst.step_args()
        fin = p["fin"] if p["fin"][1] else None
        step_name = inst.fmi_name("DoStep")
        steps.append((inst, getattr(inst.fmu.dll, step_name), c, rest, flags, sets, gets,
                      (ci << 8) | _CALL_ID[step_name], fin))
    return steps


def step_loop(insts, plan, seq, t0, h, N, jacobi, prog=None, check_finite=True, loop="auto"):
    """The stepping loop.  Calls the FMI functions of each FMU's library directly (the ctypes functions
    FMPy's ``FMU2Slave``/``FMU3Slave`` prepared, with their argtypes) on value-reference arrays and
    buffers built once, and checks each status itself: no per-step Python objects.

    Before each FMU call it writes the call's progress word into ``prog`` (what a host's caller watches
    for its time-out), and after each FMU's outputs are read it checks the Float64 ones to be finite with
    one dot product on their slots of the Float64 signal buffer (``NaN * 0`` and ``inf * 0`` are NaN),
    before any other FMU sees them.  An FMU that ends the simulation ends the run after the macro step it
    ended in (the others complete it; its row is the last).

    Returns ``{"data": {value type: record rows}, "wall": seconds, "loop": "compiled" or "python",
    "ended": (component, time it reached) or None}``."""
    S = plan["S"]
    SR = S["f8"]
    pv = prog if prog is not None else memoryview(bytearray(16)).cast("q")
    steps = _calls(insts, plan, seq)
    checks = []
    for inst, *_, fin in steps:
        if check_finite and fin is not None:
            lo, n = fin
            checks.append((SR[lo:lo + n].dot, np.zeros(n), lo, n))
        else:
            checks.append(None)
    steps = [s[:-1] + (f,) for s, f in zip(steps, checks)]
    REC = {kind: np.zeros((N + 1, len(cols)), dtype=kind) for kind, cols in plan["rec_cols"].items()}
    recs = [(S[kind], cols, REC[kind]) for kind, cols in plan["rec_cols"].items() if len(cols)]
    perf = _time.perf_counter
    take = np.take
    k, tnow, cur = -1, t0, None
    kb = 1 << 24  # progress word of macro step k: (k + 2) << 24
    at = [-1]  # the macro step the compiled loop stopped in
    ended = None  # the first instance that ended the simulation
    rows = N + 1

    def get_all(inst, gets, kb):
        for fn, fname, args, cc, *_ in gets:
            pv[0] = kb | cc
            st = fn(*args)
            if st > 1:
                raise _Failed(inst, fname, st)

    def set_all(inst, sets, kb):
        for entry in sets:
            fn, fname, args, buf, Src, src, conv, last, cc = entry[:9]
            if src is not None:
                if conv:  # another value type than its source: reals round, integers widen, booleans are 0 or 1
                    np.copyto(buf, Src.take(src) != 0 if buf.dtype == bool else Src.take(src), casting="unsafe")
                else:
                    take(Src, src, out=buf)
            now = buf.tobytes()
            if now == last:
                continue
            pv[0] = kb | cc
            st = fn(*args)
            if st > 1:
                raise _Failed(inst, fname, st)
            entry[7] = now

    def step(cur, do_step, c, rest, flags, cc, tnow, kb, k):
        pv[0] = kb | cc
        a = perf()
        st = do_step(c, tnow, h, *rest)
        cur.step_time += perf() - a
        if (st > 1 or flags is not None and (flags[0].value or flags[1].value)) and cur.stepped(st, tnow, h, k):
            return cur
        return None

    try:
        # Initialisation: read what every FMU outputs in initialisation mode, then, along the sequence
        # starting with its last FMU (the one closing the loop), give each its inputs from the outputs
        # known so far, exit initialisation mode and read its outputs: every input starts consistent.
        for cur, _, _, _, _, _, gets, _, _ in steps:
            get_all(cur, gets, kb)
        for cur, _, _, _, _, sets, gets, _, fin in steps[-1:] + steps[:-1]:
            set_all(cur, sets, kb)
            cur.exit_initialization()
            get_all(cur, gets, kb)
            if fin is not None and fin[0](fin[1]) != 0.0:
                raise _NonFinite(cur, cur.name)
        for St, cols, R in recs:
            take(St, cols, out=R[0])
        compiled = steploop.load() if N and loop != "python" else None  # built once, before the clock starts
        if compiled is not None and not _c_functions(steps):  # e.g. a profiler's Python wrappers: theirs
            compiled = None
            steploop.reason = "an FMI function of the loop is not a C function (wrapped in Python)"
        if loop == "compiled" and compiled is None:
            raise CosimError(f"the compiled stepping loop cannot be used: {steploop.reason}")
        w0 = perf()
        if compiled is not None:  # the same calls in C (fdi/fmi/steploop.c); k: the macro step reached
            k, ended = _compiled_steps(compiled, steps, S, t0, h, N, jacobi, plan["rec_cols"], REC, pv, at)
        for k in range(N if compiled is None else 0):
            tnow = t0 + k * h
            kb = (k + 2) << 24
            if jacobi:
                for cur, _, _, _, _, sets, _, _, _ in steps:
                    set_all(cur, sets, kb)
                for cur, do_step, c, rest, flags, _, _, cc, _ in steps:
                    e = step(cur, do_step, c, rest, flags, cc, tnow, kb, k)
                    ended = ended or e
                for cur, _, _, _, _, _, gets, _, _ in steps:
                    get_all(cur, gets, kb)
                for cur, *_, fin in steps:
                    if fin is not None and fin[0](fin[1]) != 0.0:
                        raise _NonFinite(cur, cur.name)
            else:
                for cur, do_step, c, rest, flags, sets, gets, cc, fin in steps:
                    set_all(cur, sets, kb)
                    e = step(cur, do_step, c, rest, flags, cc, tnow, kb, k)
                    ended = ended or e
                    get_all(cur, gets, kb)
                    if fin is not None and fin[0](fin[1]) != 0.0:
                        raise _NonFinite(cur, cur.name)
            for St, cols, R in recs:
                take(St, cols, out=R[k + 1])
            if ended is not None:
                break
        if ended is not None:
            rows = k + 2 if compiled is None else k + 1
        wall = perf() - w0
    except _Failed as exc:
        if at[0] >= 0:
            k, tnow = at[0], t0 + at[0] * h
        exc.inst.status_failed(exc.status)
        where = "in initialisation" if k < 0 else f"in macro step {k}"
        raise exc.inst.error(f"{exc.problem} {where}", tnow) from None
    except _NonFinite as exc:
        if at[0] >= 0:
            k, tnow = at[0], t0 + at[0] * h
        vars_ = plan["units"][exc.comp]["fin_vars"]
        lo = plan["units"][exc.comp]["fin"][0]
        vals = SR[lo:lo + len(vars_)]
        bad = [(var, float(x)) for var, x in zip(vars_, vals) if not math.isfinite(x)]
        names = ", ".join(f"{var} = {x}" for var, x in bad)
        if k < 0:
            when = f"after initialisation (t = {t0:.6g} s)"
        else:
            when = (f"at t = {tnow + h:.6g} s, after {exc.inst.fmi_name('DoStep')} in macro step {k} "
                    f"(t = {tnow:.6g} s)")
        raise CosimError(f"component {exc.comp!r} ({exc.inst.file}): output {names} {when}; the first "
                         "non-finite output stops the run before another FMU reads it"
                         + _largest_input(plan, exc.comp, SR), exc.comp, exc.inst.log) from None
    return {"data": {kind: R[:rows] for kind, R in REC.items()}, "wall": wall,
            "loop": "compiled" if compiled is not None else "python",
            "ended": None if ended is None else (ended.name, ended.ended_at)}


def _c_functions(steps):
    """Whether every FMI function the loop calls is a ctypes function pointer (what the compiled loop can call)."""
    fns = [f for _, do_step, _, _, _, sets, gets, _, _ in steps
           for f in [do_step] + [e[0] for e in sets] + [g[0] for g in gets]]
    return all(isinstance(f, ctypes._CFuncPtr) for f in fns)


def _address(fn):
    return ctypes.cast(fn, ctypes.c_void_p).value


def _compiled_steps(fn, steps, S, t0, h, N, jacobi, rec_cols, REC, pv, at):
    """Run macro steps 0 .. N-1 in the compiled loop (``fn`` from :func:`fdi.fmi.steploop.load`) on the calls
    the Python loop would make (``steps`` of :func:`step_loop`); returns ``(macro steps done, the instance that
    ended the simulation or None)``, or raises _Failed or _NonFinite as the Python loop does, with ``at[0]`` the
    macro step it stopped in."""
    K = steploop.KINDS
    calls, units, keep = [], [], []
    for cur, do_step, c, _, _, sets, gets, cc, fin in steps:
        fmi3 = int(cur.version == "3.0")
        u = steploop.FdiUnit(component=c.value, do_step=_address(do_step), fmi3=fmi3, step_code=cc,
                             set0=len(calls), nset=len(sets), every=1)
        if not fmi3:
            dll = cur.fmu.dll
            u.bool_status, u.real_status = _address(dll.fmi2GetBooleanStatus), _address(dll.fmi2GetRealStatus)
            u.bool_status_code = (cc & ~0xFF) | _CALL_ID["fmi2GetBooleanStatus"]
            u.real_status_code = (cc & ~0xFF) | _CALL_ID["fmi2GetRealStatus"]
        for entry in sets:
            fn_, _, _, buf, Src, _, _, last, code, slots, vr, n, kind, src_kind = entry
            mine, prev = np.zeros(n, dtype=kind), np.zeros(n, dtype=kind)
            if last is not None:
                prev[:] = np.frombuffer(last, dtype=buf.dtype)
            keep += [vr, slots, mine, prev]
            calls.append(steploop.FdiCall(fn=_address(fn_), vr=ctypes.addressof(vr), n=n, fmi3=fmi3, kind=K[kind],
                                          src_kind=K[src_kind], src=slots.ctypes.data, store=Src.ctypes.data,
                                          first=0, code=code, buf=mine.ctypes.data, last=prev.ctypes.data,
                                          have_last=int(last is not None)))
        u.get0, u.nget = len(calls), len(gets)
        for fn_, _, _, code, vr, n, kind, first in gets:
            keep.append(vr)
            calls.append(steploop.FdiCall(fn=_address(fn_), vr=ctypes.addressof(vr), n=n, fmi3=fmi3, kind=K[kind],
                                          src=None, store=S[kind].ctypes.data, first=first, code=code))
        if fin is not None:
            u.fin_first, u.fin_n = fin[2], fin[3]
        units.append(u)
    U = (steploop.FdiUnit * len(units))(*units)
    C = (steploop.FdiCall * max(1, len(calls)))(*calls)
    slots = {kind: np.ascontiguousarray(cols, dtype=np.int64) for kind, cols in rec_cols.items() if len(cols)}
    R = [steploop.FdiRec(store=S[kind].ctypes.data, size=S[kind].itemsize, slots=sl.ctypes.data, n=len(sl),
                         rec=REC[kind].ctypes.data) for kind, sl in slots.items()]
    RA = (steploop.FdiRec * max(1, len(R)))(*R)
    if _STUB_FMI:
        steploop.use_stubs(U, len(units), C)
    fail = np.zeros(4, dtype=np.int64)
    word = ctypes.c_int64.from_buffer(pv)
    k = 0
    ended = None
    try:
        while k < N:
            end = min(N, k + _CHUNK)
            got = fn(U, len(units), C, S["f8"].ctypes.data, t0, h, k, end, int(jacobi), RA, len(R),
                     ctypes.addressof(word), fail.ctypes.data)
            if fail[1] == steploop.TERMINATED:
                cur = steps[int(fail[0])][0]
                cur.ended_at = U[int(fail[0])].ended_at
                at[0] = int(got) - 1
                cur.end(int(U[int(fail[0])].ended_status))
                at[0] = -1
                k, ended = int(got), cur
                break
            if got < end:
                at[0] = int(got)
                cur = steps[int(fail[0])][0]
                if fail[1] == steploop.NONFINITE:
                    raise _NonFinite(cur, cur.name)
                if fail[1] == steploop.EARLY:
                    cur.ended_at = U[int(fail[0])].ended_at
                    raise _Failed(cur, "fmi3DoStep", int(fail[2]), early_return(cur.ended_at))
                raise _Failed(cur, _CALL_NAME[int(fail[3]) & 0xFF], int(fail[2]))
            k = end
    finally:
        for (cur, *_), u in zip(steps, U):
            cur.step_time += steploop.unit_step_time(u)
        del word  # releases the progress word's buffer (an mmap cannot close while it is exported)
    return k, ended


def _largest_input(plan, comp, SR):
    """``"; its Float64 inputs were finite, the largest SensorNoise.X = 1e+200"``: where a non-finite output of
    ``comp`` came from when its inputs were all finite (an overflow on a huge state, say)."""
    src = {}
    for c, p in plan["units"].items():
        lo = p["fin"][0]
        for j, var in enumerate(p["fin_vars"]):
            src[lo + j] = f"{c}.{var}"
    ins = plan["units"][comp]["real_ins"]
    if not ins or not all(math.isfinite(SR[i]) for i in ins):
        return ""
    i = max(ins, key=lambda i: abs(SR[i]))
    return f"; its Real inputs were finite, the largest {src.get(i, '?')} = {SR[i]:.6g}"


# the finiteness check is a dot product with zeros (NaN * 0 and inf * 0 are NaN): its one warning, on the value
# that stops the run, is not news
warnings.filterwarnings("ignore", message="invalid value encountered in dot", category=RuntimeWarning,
                        module=r"fdi\.fmi\.master_loop")
