"""A minimal FMI 2.0 and 3.0 co-simulation host in the standard library alone (ctypes), for Python without packages.

Two uses, both as a script (it imports nothing of ``fdi``, so it runs in a bare venv):

``python cthost.py probe UNZIPDIR [START_VALUES_JSON ...]``
    instantiates the extracted FMU once per set of start values (``{}``: the defaults),
    initialises it and takes three steps at its default step, then prints, as JSON, the
    third-party modules the process loaded for it: ``{"modules": {top-level name:
    [distribution, version]}, "unknown": [names without a distribution]}``, leaving out
    the standard library, what was loaded before the FMU, and whatever the FMU brings in
    its own folder (its bundled ``fdi`` and ``pythonfmu``).  :mod:`fdi.fmi.build` runs it
    to find what each FMU needs.
``python cthost.py run UNZIPDIR --stop T [--step H] [--set NAME=VALUE ...] [--logging]``
    runs the FMU from 0 to T and prints one JSON line per communication point with every
    output (``{"time": t, "name": value, ...}``), then ``{"status": "ok"}``; a failing call
    prints ``{"status": "error", "call": ..., "log": [...]}`` and exits 1.

Log messages (``[status] text``) go to stderr as they come.  The FMU's ``fmiVersion`` chooses the
FMI 2.0 calls (:class:`Fmu`) or the FMI 3.0 ones (:class:`Fmu3`, :func:`open_fmu`).
"""

import argparse
import ctypes
import importlib.metadata
import json
import os
import sys
import xml.etree.ElementTree as ET

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]

_LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
_ALLOC = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
_FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
_STEP_FINISHED = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)


class _Callbacks(ctypes.Structure):
    _fields_ = [("logger", _LOGGER), ("allocateMemory", _ALLOC), ("freeMemory", _FREE),
                ("stepFinished", _STEP_FINISHED), ("componentEnvironment", ctypes.c_void_p)]


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


class FmiCallError(RuntimeError):
    pass


class Fmu:
    """One instance of an extracted co-simulation FMU."""

    def __init__(self, unzipdir, instance="cthost", logging_on=False):
        self.dir = os.path.abspath(unzipdir)
        root = ET.parse(os.path.join(self.dir, "modelDescription.xml")).getroot()
        cs = root.find("CoSimulation")
        self.model = cs.get("modelIdentifier")
        self.guid = root.get("guid")
        ex = root.find("DefaultExperiment")
        self.default_step = float(ex.get("stepSize")) if ex is not None and ex.get("stepSize") else 1e-3
        self.vars = {}
        for sv in root.find("ModelVariables"):
            typ = next(c.tag for c in sv if c.tag in ("Real", "Integer", "Boolean", "String"))
            self.vars[sv.get("name")] = (int(sv.get("valueReference")), typ, sv.get("causality"))
        self.log = []
        self._callbacks = _Callbacks(_LOGGER(self._logger), _ALLOC(lambda n, s: _libc.calloc(n, s)),
                                     _FREE(lambda p: _libc.free(p)), _STEP_FINISHED(0), None)
        ext = {"linux": "so", "darwin": "dylib"}.get(sys.platform, "dll")
        plat = {"linux": "linux64", "darwin": "darwin64"}.get(sys.platform, "win64")
        self.lib = ctypes.CDLL(os.path.join(self.dir, "binaries", plat, f"{self.model}.{ext}"))
        self.lib.fmi2Instantiate.restype = ctypes.c_void_p
        self.lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                             ctypes.POINTER(_Callbacks), ctypes.c_int, ctypes.c_int]
        uri = "file://" + os.path.join(self.dir, "resources")
        self.c = self.lib.fmi2Instantiate(instance.encode(), 1, self.guid.encode(), uri.encode(),
                                          ctypes.byref(self._callbacks), 0, 1 if logging_on else 0)
        if not self.c:
            raise FmiCallError("fmi2Instantiate returned NULL")

    def _logger(self, env, name, status, category, message):
        text = (message or b"").decode("utf-8", "replace").replace("%%", "%")
        self.log.append((status, text))
        sys.stderr.write(f"[{STATUS[status] if 0 <= status < len(STATUS) else status}] {text}\n")

    def _call(self, fn, *args):
        f = getattr(self.lib, fn)
        status = f(ctypes.c_void_p(self.c), *args)
        if status != 0:
            raise FmiCallError(f"{fn} returned {STATUS[status] if 0 <= status < len(STATUS) else status}")

    def setup(self, start=0.0, stop=None):
        self._call("fmi2SetupExperiment", 0, ctypes.c_double(0.0), ctypes.c_double(start),
                   1 if stop is not None else 0, ctypes.c_double(stop or 0.0))

    def enter(self):
        self._call("fmi2EnterInitializationMode")

    def exit(self):
        self._call("fmi2ExitInitializationMode")

    def set(self, name, value):
        vr, typ, _ = self.vars[name]
        ref = (ctypes.c_uint * 1)(vr)
        if typ == "Real":
            self._call("fmi2SetReal", ref, ctypes.c_size_t(1), (ctypes.c_double * 1)(float(value)))
        elif typ in ("Integer", "Boolean"):
            self._call(f"fmi2Set{typ}", ref, ctypes.c_size_t(1), (ctypes.c_int * 1)(int(value)))
        else:
            self._call("fmi2SetString", ref, ctypes.c_size_t(1), (ctypes.c_char_p * 1)(str(value).encode()))

    def get(self, name):
        vr, typ, _ = self.vars[name]
        ref = (ctypes.c_uint * 1)(vr)
        if typ == "Real":
            out = (ctypes.c_double * 1)()
            self._call("fmi2GetReal", ref, ctypes.c_size_t(1), out)
            return out[0]
        if typ in ("Integer", "Boolean"):
            out = (ctypes.c_int * 1)()
            self._call(f"fmi2Get{typ}", ref, ctypes.c_size_t(1), out)
            return bool(out[0]) if typ == "Boolean" else out[0]
        out = (ctypes.c_char_p * 1)()
        self._call("fmi2GetString", ref, ctypes.c_size_t(1), out)
        return out[0].decode()

    def step(self, t, dt):
        self._call("fmi2DoStep", ctypes.c_double(t), ctypes.c_double(dt), 1)

    def outputs(self):
        return {n: self.get(n) for n, (_, _, c) in self.vars.items() if c == "output"}

    def free(self, terminate=True):
        if self.c:
            if terminate:
                self.lib.fmi2Terminate(ctypes.c_void_p(self.c))
            self.lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
            self.lib.fmi2FreeInstance(ctypes.c_void_p(self.c))
            self.c = None


_LOGGER3 = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
_TYPES3 = {"Float64": ctypes.c_double, "Int32": ctypes.c_int32, "Boolean": ctypes.c_bool, "String": ctypes.c_char_p}


class Fmu3(Fmu):
    """One instance of an extracted FMI 3.0 co-simulation FMU (the calls of :class:`Fmu` in FMI 3.0)."""

    def __init__(self, unzipdir, instance="cthost", logging_on=False):
        self.dir = os.path.abspath(unzipdir)
        root = ET.parse(os.path.join(self.dir, "modelDescription.xml")).getroot()
        self.model = root.find("CoSimulation").get("modelIdentifier")
        self.guid = root.get("instantiationToken")
        ex = root.find("DefaultExperiment")
        self.default_step = float(ex.get("stepSize")) if ex is not None and ex.get("stepSize") else 1e-3
        self.vars = {v.get("name"): (int(v.get("valueReference")), v.tag, v.get("causality"))
                     for v in root.find("ModelVariables") if v.tag in _TYPES3}
        self.log = []
        self._logger_cb = _LOGGER3(self._logger3)
        ext = {"linux": "so", "darwin": "dylib"}.get(sys.platform, "dll")
        plat = {"linux": "x86_64-linux", "darwin": "x86_64-darwin"}.get(sys.platform, "x86_64-windows")
        self.lib = ctypes.CDLL(os.path.join(self.dir, "binaries", plat, f"{self.model}.{ext}"))
        self.lib.fmi3InstantiateCoSimulation.restype = ctypes.c_void_p
        self.lib.fmi3InstantiateCoSimulation.argtypes = [
            ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_bool, ctypes.c_bool, ctypes.c_bool,
            ctypes.c_bool, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, _LOGGER3, ctypes.c_void_p]
        path = os.path.join(self.dir, "resources") + os.sep
        self.c = self.lib.fmi3InstantiateCoSimulation(instance.encode(), self.guid.encode(), path.encode(), False,
                                                      logging_on, False, False, None, 0, None, self._logger_cb, None)
        self.start = None
        if not self.c:
            raise FmiCallError("fmi3InstantiateCoSimulation returned NULL")

    def _logger3(self, env, status, category, message):
        self._logger(env, None, status, category, (message or b"").replace(b"%", b"%%"))

    def setup(self, start=0.0, stop=None):
        self.start = (start, stop)  # FMI 3.0 passes them to fmi3EnterInitializationMode

    def enter(self):
        start, stop = self.start or (0.0, None)
        self._call("fmi3EnterInitializationMode", ctypes.c_bool(False), ctypes.c_double(0.0), ctypes.c_double(start),
                   ctypes.c_bool(stop is not None), ctypes.c_double(stop or 0.0))

    def exit(self):
        self._call("fmi3ExitInitializationMode")

    def set(self, name, value):
        vr, typ, _ = self.vars[name]
        value = str(value).encode() if typ == "String" else value
        self._call(f"fmi3Set{typ}", (ctypes.c_uint * 1)(vr), ctypes.c_size_t(1), (_TYPES3[typ] * 1)(value),
                   ctypes.c_size_t(1))

    def get(self, name):
        vr, typ, _ = self.vars[name]
        out = (_TYPES3[typ] * 1)()
        self._call(f"fmi3Get{typ}", (ctypes.c_uint * 1)(vr), ctypes.c_size_t(1), out, ctypes.c_size_t(1))
        return out[0].decode() if typ == "String" else out[0]

    def step(self, t, dt):
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        self._call("fmi3DoStep", ctypes.c_double(t), ctypes.c_double(dt), ctypes.c_bool(True),
                   *[ctypes.byref(f) for f in flags], ctypes.byref(last))

    def free(self, terminate=True):
        if self.c:
            if terminate:
                self.lib.fmi3Terminate(ctypes.c_void_p(self.c))
            self.lib.fmi3FreeInstance.argtypes = [ctypes.c_void_p]
            self.lib.fmi3FreeInstance(ctypes.c_void_p(self.c))
            self.c = None


def open_fmu(unzipdir, instance="cthost", logging_on=False):
    """An :class:`Fmu` or :class:`Fmu3` instance of the extracted FMU, by its model description's ``fmiVersion``."""
    root = ET.parse(os.path.join(os.path.abspath(unzipdir), "modelDescription.xml")).getroot()
    cls = Fmu3 if root.get("fmiVersion", "").startswith("3") else Fmu
    return cls(unzipdir, instance=instance, logging_on=logging_on)


def _value(text):
    try:
        return json.loads(text)
    except ValueError:
        return text


def run(unzipdir, stop, step=None, values=(), logging_on=False, out=sys.stdout):
    fmu = open_fmu(unzipdir, logging_on=logging_on)
    call = "fmi2SetupExperiment"
    try:
        fmu.setup(0.0, stop)
        call = "fmi2EnterInitializationMode"
        fmu.enter()
        for name, v in values:
            call = f"set {name}"
            fmu.set(name, v)
        call = "fmi2ExitInitializationMode"
        fmu.exit()
        h = step or fmu.default_step
        n = int(round(stop / h))
        out.write(json.dumps({"time": 0.0, **fmu.outputs()}) + "\n")
        for k in range(n):
            call = f"fmi2DoStep at t = {k * h!r}"
            fmu.step(k * h, h)
            out.write(json.dumps({"time": (k + 1) * h, **fmu.outputs()}) + "\n")
    except FmiCallError as exc:
        out.write(json.dumps({"status": "error", "call": call, "error": str(exc), "log": fmu.log}) + "\n")
        fmu.free(terminate=False)
        return 1
    fmu.free()
    out.write(json.dumps({"status": "ok"}) + "\n")
    return 0


def probe(unzipdir, start_sets):
    """The third-party modules the FMU loads into this process (see the module docstring)."""
    before = set(sys.modules)
    here = os.path.abspath(unzipdir)
    for values in start_sets or [{}]:
        fmu = open_fmu(unzipdir)
        try:
            fmu.setup(0.0, 1.0)
            fmu.enter()
            for name, v in values.items():
                fmu.set(name, v)
            fmu.exit()
            for k in range(3):
                fmu.step(k * fmu.default_step, fmu.default_step)
        finally:
            fmu.free()
    dists = importlib.metadata.packages_distributions()
    found, unknown, bundled = {}, [], set()
    resources = os.path.join(here, "resources") + os.sep
    for m in set(sys.modules) - before:
        file = os.path.abspath(getattr(sys.modules.get(m), "__file__", None) or os.sep)
        if file.startswith(resources):
            bundled.add(file[len(resources):].replace(os.sep, "/"))
    for name in sorted({m.split(".")[0] for m in set(sys.modules) - before}):
        mod = sys.modules.get(name)
        file = getattr(mod, "__file__", None) or ""
        if name in sys.stdlib_module_names or (file and os.path.abspath(file).startswith(here + os.sep)):
            continue
        if name.startswith("_fdi_") or name.startswith("_fmu_") or name == fmu.model:
            continue
        dist = (dists.get(name) or [None])[0]
        if dist is None:
            unknown.append(name)
            continue
        found[name] = [dist, importlib.metadata.version(dist)]
    return {"modules": found, "unknown": unknown, "bundled": sorted(bundled)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    pp = sub.add_parser("probe")
    pp.add_argument("unzipdir")
    pp.add_argument("start_values", nargs="*")
    pr = sub.add_parser("run")
    pr.add_argument("unzipdir")
    pr.add_argument("--stop", type=float, required=True)
    pr.add_argument("--step", type=float, default=None)
    pr.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    pr.add_argument("--logging", action="store_true")
    a = p.parse_args(argv)
    if a.cmd == "probe":
        print(json.dumps(probe(a.unzipdir, [json.loads(s) for s in a.start_values])))
        return 0
    values = [(kv.split("=", 1)[0], _value(kv.split("=", 1)[1])) for kv in a.set]
    return run(a.unzipdir, a.stop, a.step, values, a.logging)


if __name__ == "__main__":
    sys.exit(main())
