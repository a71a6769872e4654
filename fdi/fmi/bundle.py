"""Run a pythonfmu FMU's bundled ``fdi``, whatever else the process runs (FMI plumbing; standard library only).

Every pythonfmu FMU of ``fmu_src/`` carries the ``fdi`` package it was built from in
``resources/fdi`` and a manifest ``resources/fdi_fmu.json`` (written by
:mod:`fdi.fmi.build`: the digest of that package, the FMU's content digest, the
third-party modules it needs).  What pythonfmu 0.7.0's binary does, measured here
(``tests/test_fmu_hygiene.py``), and what this module does about it:

* On every ``fmi2Instantiate`` the binary inserts the FMU's ``resources`` folder at
  ``sys.path[0]``, imports the slave script as the module ``<Name>`` (once per process:
  the module stays in ``sys.modules``) and executes the script's source once more in
  that module's namespace, with a fresh dictionary for the locals, before calling the
  class it finds there.  So (a) ``sys.path`` grows by one entry per instance, (b) a
  second copy of an FMU (another extraction, another build) runs its script in the
  first copy's namespace, where ``__file__`` names the first copy's file (which may be
  gone), (c) every ``import fdi`` after the first returns the first copy's package,
  whose folder may be gone: ``No module named 'fdi.fmi.plantslave'`` for the second FMU
  of a process, and (d) the binary keeps a copy of the ``__mro__`` of every class left
  in those locals (the class itself, with its methods: 33 kB per instantiation for the
  Diagnoser) and the strings it makes of it, never releases the ``sys.path`` string,
  and releases the module's namespace dictionary once too often per instantiation.
* :func:`bundled_fdi` (a ``with`` block around the script's imports) loads the bundled
  package under a name of its own, ``_fdi_<digest>``: FMUs built from the same sources
  share one copy, FMUs from other sources get theirs, and the process's own ``fdi`` (a
  master written with ``fdi``) is left alone.  Inside the block ``fdi`` and ``fdi.*``
  resolve to that copy; after it, ``sys.modules`` holds what it held before.  Before
  loading, it checks every third-party module the manifest lists and, if any is
  missing (or the package fails to import), lets the script run to its end on stand-ins
  so that the FMU can report *all* of it at instantiation (below).
* :func:`finish` (the script's last statement) leaves the class the binary must use:
  one class per FMU content digest, defined in a namespace of its own, where the known
  binary finds it with nothing to scan (flat memory over any number of instances); it
  takes the FMU's folder out of ``sys.path`` again, releases the previous instance's
  lost string and compensates the extra release of the namespace dictionary.
* An FMU that cannot run (a missing module, a Python too old, a failing import) gets a
  class whose constructor reports every problem at once, with status error, through the
  host's FMI logger whether or not logging is on, and then fails: ``fmi2Instantiate``
  returns NULL and the host carries on.

:class:`FmiLogger` is that direct line to the host's logger: pythonfmu 0.7.0 passes the
address of its C++ logger object to the slave's constructor (``logger=``) and forwards
messages only with debug logging on; for the binary the builder checked (its SHA-256 is
recorded in the manifest, ``"logger": "pythonfmu-0.7.0-linux64"``), the object's layout
is known: the debug flag at offset 8, the instance name (a ``std::string``) at 16, the
``fmi2CallbackFunctions*`` at 72.  The name is compared with the instance's before
anything is called.

FMI 3.0 (pythonfmu3 0.3.4, :mod:`fdi.fmi.slave3`): :func:`fmi3_entry` is the class the FMI 3.0
script defines, :class:`FmiLogger3` the host's logger behind pythonfmu3's; the end of this file
says what they mend.
"""

import atexit
import ctypes
import importlib.abc
import importlib.machinery
import importlib.metadata
import importlib.util
import json
import os
import re
import shlex
import sys
import threading
import types

from pythonfmu import Fmi2Slave  # standard library only, and bundled in every FMU

__all__ = ["bundled_fdi", "finish", "fmu_resources", "read_manifest", "missing_requirements", "FmiLogger",
           "report_error", "MANIFEST", "KNOWN_LOGGER_LAYOUT", "private_name", "FmiLogger3", "KNOWN_LOGGER_LAYOUT3",
           "fmi3_entry"]

#: The manifest pythonfmu FMUs of fdi carry in resources/ (fdi.fmi.build writes it).
MANIFEST = "fdi_fmu.json"

#: The layout of pythonfmu's C++ logger object this module knows (the manifest's ``"logger"``).
KNOWN_LOGGER_LAYOUT = "pythonfmu-0.7.0-linux64"

#: The same for pythonfmu3 0.3.4's binary (FMI 3.0 FMUs, :mod:`fdi.fmi.slave3`).
KNOWN_LOGGER_LAYOUT3 = "pythonfmu3-0.3.4-x86_64-linux"

#: Where each known binary lies in its FMU (relative to the FMU's root; ``{model}``: the model identifier).
_BINARY = {KNOWN_LOGGER_LAYOUT: "binaries/linux64/{model}.so", KNOWN_LOGGER_LAYOUT3: "binaries/x86_64-linux/{model}.so"}

_SHARED = "_fdi_fmu_shared"  # a module in sys.modules: what every copy of this file shares in a process


def _shared():
    m = sys.modules.get(_SHARED)
    if m is None:
        m = types.ModuleType(_SHARED, "state shared by every fdi pythonfmu FMU in this process (fdi/fmi/bundle.py)")
        m.classes = {}       # FMU content digest -> the slave class pythonfmu instantiates
        m.failures = {}      # FMU content digest -> the reason it cannot run (the stand-in class reports it)
        m.unavailable = {}   # FMU content digest -> the class that reports it
        m.exit_guards = set()  # binaries whose exit-time state is released at Python's exit
        m.versions = {}      # distribution -> installed version (None: no metadata), read once per process
        sys.modules[_SHARED] = m
    return m


def fmu_resources():
    """This FMU's ``resources`` folder while pythonfmu's binary runs its script (``sys.path[0]`` holding
    ``slavemodule.txt`` and the manifest), else None (the builder importing the script from ``fmu_src``)."""
    first = sys.path[0] if sys.path else ""
    if first and os.path.isfile(os.path.join(first, "slavemodule.txt")) and \
            os.path.isfile(os.path.join(first, MANIFEST)):
        return first
    return None


def read_manifest(resources):
    with open(os.path.join(resources, MANIFEST), encoding="utf-8") as f:
        return json.load(f)


def private_name(manifest):
    """The module name of the bundled package: ``_fdi_<first 16 hex digits of its digest>``."""
    return "_fdi_" + manifest["fdi"][:16]


def _release(version):
    """The leading release numbers of a version string (``"2.4.6"`` -> ``(2, 4, 6)``, ``"1.26.0rc1"`` -> ``(1, 26, 0)``)."""
    nums = []
    for part in version.split("."):
        m = re.match(r"\d+", part)
        if not m:
            break
        nums.append(int(m.group()))
        if m.end() < len(part):
            break
    return tuple(nums)


def out_of_range(version, spec):
    """The clause of ``spec`` (``">=1.24,<3"``) that ``version`` breaks, or None; ``>=, >, <=, <, ==, !=`` on
    release numbers (what fdi's own ranges use)."""
    have = _release(version)
    for clause in filter(None, (c.strip() for c in spec.split(","))):
        m = re.match(r"(>=|<=|==|!=|>|<)\s*([0-9][0-9.]*)", clause)
        if not m:
            continue
        want = _release(m.group(2))
        n = max(len(have), len(want))
        a, b = have + (0,) * (n - len(have)), want + (0,) * (n - len(want))
        ok = {">=": a >= b, "<=": a <= b, ">": a > b, "<": a < b, "==": a == b, "!=": a != b}[m.group(1)]
        if not ok:
            return clause
    return None


def _installed_version(dist):
    """The installed version of ``dist``, or None when it has no metadata (a vendored copy: trusted); read once per
    process (importlib.metadata parses the METADATA file: 2 ms a call, at every instantiation otherwise)."""
    versions = getattr(_shared(), "versions", None)
    if versions is None:  # the shared state of an older fdi FMU in this process
        versions = _shared().versions = {}
    if dist not in versions:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = None
    return versions[dist]


def missing_requirements(manifest):
    """What this process lacks to run the FMU: ``(problems, modules)``: one line per missing distribution
    (``"numpy>=1.24 (module numpy)"``), one per distribution outside its range (``"numpy>=1.24 (module numpy;
    1.21.0 is installed)"``), one for a Python too old, and the module names concerned."""
    out, modules, dists = [], [], {}
    need = tuple(manifest.get("python_min", (3, 10)))
    if sys.version_info[:len(need)] < need:
        out.append(f"Python {'.'.join(map(str, need))} or newer (this process runs "
                   f"{'.'.join(map(str, sys.version_info[:3]))})")
    for req in manifest.get("requires", ()):
        try:
            found = importlib.util.find_spec(req["module"]) is not None
        except (ImportError, ValueError):
            found = False
        spec = req.get("range", f"=={req['version']}")
        have = None
        if found and spec:
            have = _installed_version(req["distribution"])
            if have is not None and out_of_range(have, spec) is None:
                have = None
            found = have is None
        if not found:
            modules.append(req["module"])
            entry = dists.setdefault(req["distribution"] + spec, [[], have])
            entry[0].append(req["module"])
    for line, (mods, have) in sorted(dists.items(), key=lambda kv: kv[0].lower()):
        out.append(f"{line} (module{'s' if len(mods) > 1 else ''} {', '.join(mods)}"
                   + (f"; {have} is installed)" if have else ")"))
    return out, modules


# ---------------------------------------------------------------------------------------------------------
# the bundled package under its private name

def _load_package(resources, manifest):
    name = private_name(manifest)
    folder = os.path.join(resources, "fdi")
    pkg = sys.modules.get(name)
    if pkg is None:
        spec = importlib.util.spec_from_file_location(name, os.path.join(folder, "__init__.py"),
                                                      submodule_search_locations=[folder])
        pkg = importlib.util.module_from_spec(spec)
        sys.modules[name] = pkg
        try:
            spec.loader.exec_module(pkg)
        except BaseException:
            for k in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
                del sys.modules[k]
            raise
    else:  # loaded by another copy of these sources: look for modules not loaded yet in folders that still exist
        for mod_name, mod in list(sys.modules.items()):
            if mod_name != name and not mod_name.startswith(name + "."):
                continue
            path = getattr(mod, "__path__", None)
            if path is None:
                continue
            rel = mod_name[len(name):].lstrip(".").split(".") if mod_name != name else []
            mine = os.path.join(folder, *rel)
            keep = [p for p in path if p != mine and os.path.isdir(p)]
            for gone in set(path) - set(keep) - {mine}:
                sys.path_importer_cache.pop(gone, None)
            path[:] = [mine] + keep
    importlib.import_module(name + ".fmi.slave")  # what every slave imports first: fails here, or not at all
    return name


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``fdi`` and ``fdi.*`` -> the private copy (or stand-ins) while a script's imports run."""

    def __init__(self, private, standins):
        self.private = private
        self.standins = standins  # module names to replace by stand-ins (a copy that cannot run), or None

    def _target(self, fullname):
        if fullname == "fdi" or fullname.startswith("fdi."):
            return self.private + fullname[3:] if self.private else None
        return None

    def find_spec(self, fullname, path=None, target=None):
        top = fullname.split(".")[0]
        if self.standins is not None and (top == "fdi" or top in self.standins):
            return importlib.machinery.ModuleSpec(fullname, self, is_package=True)
        if self._target(fullname) is not None:
            return importlib.machinery.ModuleSpec(fullname, self, is_package=True)
        return None

    def create_module(self, spec):
        if self.standins is not None:
            return _StandIn(spec.name)
        module = importlib.import_module(self._target(spec.name))
        self.spec = module.__spec__  # the import system replaces it with the alias's spec: put it back
        return module

    def exec_module(self, module):
        if not isinstance(module, _StandIn):
            module.__spec__ = self.spec


class _Missing:
    """Whatever a script does at module level with a name it could not import: nothing, quietly."""

    def __call__(self, *a, **k):
        return self

    def __getattr__(self, name):
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)
        return self

    def __iter__(self):
        return iter(())

    def __getitem__(self, key):
        return self

    def __bool__(self):
        return False

    def __len__(self):
        return 0

    __add__ = __radd__ = __sub__ = __rsub__ = __mul__ = __rmul__ = __truediv__ = __neg__ = __call__


class _StandIn(types.ModuleType):
    def __init__(self, name):
        super().__init__(name)
        self.__path__ = []

    def __getattr__(self, name):
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)
        return _Missing()


class bundled_fdi:
    """``with bundled_fdi():`` around a slave script's imports: ``fdi`` is the copy in the FMU's resources.

    Outside an FMU (:func:`fmu_resources` is None: the builder importing the script
    from ``fmu_src``) it does nothing: the script imports the ``fdi`` that builds it.
    """

    def __init__(self):
        self.resources = fmu_resources()
        self.finder = None
        self.saved = {}
        self.failure = None
        self.key = None

    def __enter__(self):
        if self.resources is None:
            return self
        manifest = read_manifest(self.resources)
        self.key = manifest["fmu"]
        problems, missing = missing_requirements(manifest)
        private = None
        if not problems:
            try:
                private = _load_package(self.resources, manifest)
            except Exception as exc:  # e.g. an installed numpy too old for the bundled code
                problems = [f"a bundled fdi that imports (it failed: {type(exc).__name__}: {exc})"]
        shared = _shared()
        if problems:
            shared.failures[self.key] = problems
        else:
            shared.failures.pop(self.key, None)
        self.failure = problems or None
        self.saved = {k: sys.modules.pop(k) for k in list(sys.modules) if k == "fdi" or k.startswith("fdi.")}
        if private is not None:  # what is loaded already: no import machinery needed
            sys.modules.update({"fdi" + k[len(private):]: m for k, m in list(sys.modules.items())
                                if k == private or k.startswith(private + ".")})
        self.finder = _Alias(private, set(missing) if problems else None)
        sys.meta_path.insert(0, self.finder)
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.finder is None:
            return False
        sys.meta_path.remove(self.finder)
        for k in [k for k in sys.modules if k == "fdi" or k.startswith("fdi.") or
                  (self.finder.standins is not None and k.split(".")[0] in self.finder.standins)]:
            del sys.modules[k]
        sys.modules.update(self.saved)
        self.saved = {}
        if exc_type is not None and self.failure is not None:
            return True  # the stand-in class reports the reason at instantiation
        return False


# ---------------------------------------------------------------------------------------------------------
# the class pythonfmu instantiates

def finish(g, l):
    """Make the script's namespace hold the slave class pythonfmu must use: the script's last statement,
    ``bundle.finish(globals(), locals())``; returns that class (None outside an FMU: nothing to do there).

    ``g`` and ``l`` are the script's globals and locals: the same dictionary when the
    script is imported (the first instance in a process), two when pythonfmu's binary
    runs it again in the module's namespace (every instance).  The class is the one
    named after the FMU (the manifest's ``model``).
    """
    resources = fmu_resources()
    if resources is None:
        return None
    manifest = read_manifest(resources)
    name, key = manifest["model"], manifest["fmu"]
    shared = _shared()
    if key in shared.failures:
        cls = _unavailable(name, key, shared.failures[key], manifest)
    elif g is l:  # imported: this namespace is the module's own
        cls = shared.classes.setdefault(key, l[name])
    else:
        cls = shared.classes.get(key)
        if cls is None:  # the module in sys.modules is another copy's: define this one's in a module of its own
            cls = _define(resources, name, key)
    _guard_exit(resources, manifest)
    g[name] = cls
    if g is l:
        return cls
    # pythonfmu's second run: the binary scans these locals for a class with Fmi2Slave in its __mro__ and takes
    # the module's attribute of that class's name, or the attribute named "" when it finds none.  For each class
    # there it leaks a list copy of its __mro__, the repr of each entry and UTF-8 copies of them and of the name
    # (0.8 kB per instantiation); so the known binary gets empty locals and the class under "".
    known = manifest.get("logger") == KNOWN_LOGGER_LAYOUT
    l.clear()
    if known:
        _release_leaked(shared)
        g[""] = cls
    else:
        l[name] = cls
    # it releases this dictionary once too often (an extra reference is harmless if a binary does not)
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(g))
    first = sys.path[0]
    while resources in sys.path:  # it inserted the folder for this instance only
        sys.path.remove(resources)
    sys.path_importer_cache.pop(resources, None)
    if known and first is resources:  # the string it inserted, which it never releases: released at the next one
        shared.leaked.append(first)
    return cls


def _release_leaked(shared):
    """Release what the known binary allocated at the previous instantiation and never released (the string it
    inserted in ``sys.path``), only when nothing but that lost reference still holds it (the reference count
    says so): a binary that does release it is never released once too often."""
    leaked = getattr(shared, "leaked", None)
    if leaked is None:
        shared.leaked = []
        return
    while leaked:
        obj = leaked.pop()
        if sys.getrefcount(obj) == 3:  # this name, the lost reference, the argument
            ctypes.pythonapi.Py_DecRef(ctypes.py_object(obj))
        del obj


def _guard_exit(resources, manifest):
    """Release the binary's static interpreter state when Python exits, before the C exit handlers run.

    pythonfmu 0.7.0's library (and pythonfmu3 0.3.4's, built from the same code) holds a static ``std::shared_ptr<PyState>`` whose destructor the C++ runtime
    registers with ``__cxa_atexit``, and clears it again from an ``__attribute__((destructor))`` that runs later
    (``_dl_fini``): a write into freed heap memory that makes some exits abort ("corrupted double-linked list";
    docs/cosim.md, Robustness).  Calling its ``finalizePythonInterpreter()`` from a Python ``atexit`` handler
    empties the pointer while that is still safe, so both exit-time passes find nothing to do.  Only for the
    binary the builder checked, only when this Python is the host's (not one pythonfmu started and finalises
    from its own thread), and only while the library is still loaded.
    """
    if manifest.get("logger") not in _BINARY or sys.platform != "linux":
        return
    path = os.path.normpath(os.path.join(resources, "..", _BINARY[manifest["logger"]].format(model=manifest["model"])))
    shared = _shared()
    if path in shared.exit_guards or not os.path.isfile(path):
        return
    shared.exit_guards.add(path)
    atexit.register(_release_pystate, (path, os.path.realpath(path)))


def _release_pystate(paths):
    if threading.get_native_id() != os.getpid():  # Python finalised by pythonfmu's thread (a C host): leave it
        return
    for path in paths:  # the name the host loaded it by (the file may be gone: FMPy deletes its extraction)
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)  # still loaded? (never loads it again)
            break
        except OSError:
            continue
    else:
        return
    fn = getattr(lib, "finalizePythonInterpreter", None)
    if fn is not None:
        fn.restype = None
        fn.argtypes = []
        fn()


def _define(resources, name, key):
    path = os.path.join(resources, f"{name}.py")
    module = types.ModuleType(f"_fmu_{name}_{key[:16]}")
    module.__file__ = path
    sys.modules[module.__name__] = module
    with open(path, encoding="utf-8") as f:
        code = compile(f.read(), path, "exec")
    exec(code, module.__dict__)  # the FMU's own script, run as pythonfmu imports it; its finish() registers the class
    return getattr(module, name)


def _unavailable(name, key, problems, manifest):
    shared = _shared()
    cls = shared.unavailable.get(key)
    if cls is not None:
        return cls
    layout = (manifest or {}).get("logger")
    text = _unavailable_text(name, problems, f", or pythonfmu deploy -f {name}.fmu")

    def __init__(self, **kwargs):
        Fmi2Slave.__init__(self, **kwargs)
        report_error(kwargs.get("logger"), kwargs.get("instance_name", ""), layout, text)
        raise ImportError(text)

    def do_step(self, current_time, step_size):
        return False

    cls = type(name, (Fmi2Slave,), {"__init__": __init__, "do_step": do_step, "__doc__": text,
                                    "__module__": f"_fmu_{name}_{key[:16]}"})
    shared.unavailable[key] = cls
    return cls


# ---------------------------------------------------------------------------------------------------------
# the host's FMI logger, reached directly

_LOGGER_PROTO = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                                 ctypes.c_char_p)


class FmiLogger:
    """The host's ``fmi2CallbackLogger`` behind pythonfmu 0.7.0's logger object at ``address``.

    Raises ValueError when the object does not hold ``instance_name`` where the known
    layout puts it (then nothing is called).
    """

    def __init__(self, address, instance_name, layout):
        if layout != KNOWN_LOGGER_LAYOUT or not address or sys.platform != "linux" or ctypes.sizeof(ctypes.c_void_p) != 8:
            raise ValueError("unknown logger layout")
        self.address = int(address)
        ptr = ctypes.c_void_p.from_address(self.address + 16).value
        size = ctypes.c_size_t.from_address(self.address + 24).value
        name = instance_name.encode("utf-8")
        if not ptr or size != len(name) or ctypes.string_at(ptr, size) != name:
            raise ValueError("the logger object does not hold this instance's name")
        callbacks = ctypes.c_void_p.from_address(self.address + 72).value
        if not callbacks:
            raise ValueError("no callback functions")
        fn = ctypes.c_void_p.from_address(callbacks).value
        if not fn:
            raise ValueError("no logger callback")
        self.env = ctypes.c_void_p.from_address(callbacks + 32).value
        self.fn = _LOGGER_PROTO(fn)
        self.name = name

    @property
    def debug_logging(self):
        """Whether pythonfmu forwards messages itself (fmi2Instantiate's loggingOn, fmi2SetDebugLogging)."""
        return bool(ctypes.c_bool.from_address(self.address + 8).value)

    def __call__(self, status, category, message):
        """Call the host's logger; ``message`` is a printf format, so its ``%`` must already be doubled."""
        self.fn(self.env, self.name, int(status), category.encode("utf-8"), message.encode("utf-8", "replace"))


def report_error(address, instance_name, layout, message):
    """``message`` (plain text) to the host's logger with status error; to stderr if it cannot be reached."""
    try:
        FmiLogger(address, instance_name, layout)(3, "logStatusError", message.replace("%", "%%"))
    except (ValueError, OSError):
        sys.stderr.write(f"[ERROR] {instance_name}: {message}\n")


# ---------------------------------------------------------------------------------------------------------
# FMI 3.0: the class pythonfmu3's binary calls, and the host's logger behind it

_LOGGER3_PROTO = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)


class FmiLogger3:
    """The host's ``fmi3LogMessageCallback`` behind pythonfmu3 0.3.4's logger object at ``address``.

    pythonfmu3 passes the address of its ``cppfmu::Logger`` to the slave (``logger=``): the
    instance environment at offset 0, the callback at 8, a ``std::shared_ptr`` to the settings at
    16 (``bool debugLoggingEnabled`` at 0, the ``std::vector<std::string>`` of logged categories at
    8).  Only for the binary the builder checked (``layout``); raises ValueError otherwise, or
    when a pointer is null (a host that gave no callback), and then nothing is called.  Messages
    reach the host without pythonfmu3's log queue, which leaks four references per message.
    """

    def __init__(self, address, layout):
        if layout != KNOWN_LOGGER_LAYOUT3 or not address or sys.platform != "linux" or \
                ctypes.sizeof(ctypes.c_void_p) != 8:
            raise ValueError("unknown logger layout")
        self.address = int(address)
        self.env = ctypes.c_void_p.from_address(self.address).value
        fn = ctypes.c_void_p.from_address(self.address + 8).value
        self.settings = ctypes.c_void_p.from_address(self.address + 16).value
        if not fn or not self.settings:
            raise ValueError("no logger callback")
        self.fn = _LOGGER3_PROTO(fn)

    @property
    def debug_logging(self):
        """fmi3Instantiate's loggingOn, or fmi3SetDebugLogging's."""
        return bool(ctypes.c_bool.from_address(self.settings).value)

    def categories(self):
        """The categories fmi3SetDebugLogging chose (empty: all)."""
        begin = ctypes.c_void_p.from_address(self.settings + 8).value or 0
        end = ctypes.c_void_p.from_address(self.settings + 16).value or 0
        out = []
        for p in range(begin, end, 32):  # std::string: data pointer, size, then the buffer
            data, size = ctypes.c_void_p.from_address(p).value, ctypes.c_size_t.from_address(p + 8).value
            out.append(ctypes.string_at(data, size).decode("utf-8", "replace") if data else "")
        return out

    def __call__(self, status, category, message):
        """Call the host's logger (FMI 3.0 passes the message as text: a ``%%`` of FMI 2.0 is one ``%``)."""
        cats = self.categories()
        if cats and category not in cats and "logAll" not in cats:
            return
        self.fn(self.env, int(status), category.encode("utf-8"),
                message.replace("%%", "%").encode("utf-8", "replace"))


def _unpath(resources, manifest):
    """Take out the folder pythonfmu3 0.3.4 put first on ``sys.path`` for this instantiation, and release the
    reference it leaked to that string (only when the reference count shows nothing else holds it)."""
    if manifest.get("logger") != KNOWN_LOGGER_LAYOUT3 or not sys.path or sys.path[0] != resources:
        return
    obj = sys.path.pop(0)
    sys.path_importer_cache.pop(obj, None)
    if type(obj) is str and sys.getrefcount(obj) == 3:  # this name, the lost reference, the argument
        ctypes.pythonapi.Py_DecRef(ctypes.py_object(obj))
    del obj


def _fmi3_class(name, resources, key, manifest):
    """The FMI 3.0 slave class of the FMU in ``resources``: its FMI 2.0 script (``slave2/<Name>.py``) run in a module
    of its own, wrapped by the bundled fdi's :mod:`fdi.fmi.slave3` (the building fdi's outside an FMU)."""
    path = os.path.join(resources, "slave2", f"{name}.py")
    module = types.ModuleType(f"_fmu3_{name}_{(key or 'build')[:16]}")
    module.__file__ = path
    with open(path, encoding="utf-8") as f:
        code = compile(f.read(), path, "exec")
    if key is None:  # the builder: the fdi that builds it
        exec(code, module.__dict__)
        from .slave3 import fmi3_class  # lazy: only the builder's fdi; this file stays standard library only
        return fmi3_class(getattr(module, name))
    sys.modules[module.__name__] = module
    exec(code, module.__dict__)  # its bundled_fdi() loads the bundled package, its finish() registers the class
    failure = _shared().failures.get(key)
    if failure is not None:
        return failure
    slave3 = importlib.import_module(private_name(manifest) + ".fmi.slave3")
    return slave3.fmi3_class(getattr(module, name))


def fmi3_entry(name):
    """What the FMI 3.0 script ``<Name>.py`` of an fdi FMU defines as ``<Name>``: the class pythonfmu3's binary calls.

    pythonfmu3 0.3.4 imports the script once per process (the module stays in ``sys.modules``), so every
    instantiation of any copy of the FMU, whichever build or extraction, calls the class of the first copy
    imported.  This one looks at the ``resources`` it is given, and returns an instance of that FMU's own class
    (one per FMU content digest); it also takes the folder out of ``sys.path`` again.  Its static methods
    serialise the FMU state (pythonfmu3 calls them on this class).
    """

    def __new__(cls, **kwargs):
        resources = kwargs.get("resources") or ""
        inside = os.path.isfile(os.path.join(resources, "slavemodule.txt")) and \
            os.path.isfile(os.path.join(resources, MANIFEST))  # an FMU's folder, not the builder's (fmi3Reset too)
        manifest = read_manifest(resources) if inside else {}
        try:
            shared = _shared()
            classes = shared.__dict__.setdefault("classes3", {})
            key = manifest.get("fmu")
            impl = classes.get(key) if key else None
            if impl is None:
                impl = _fmi3_class(name, resources, key, manifest or None)
                if key:
                    classes[key] = impl
            if isinstance(impl, list):  # what this Python lacks: reported at once, and fmi3Instantiate fails
                text = _unavailable_text(name, impl)
                try:
                    FmiLogger3(kwargs.get("logger"), manifest.get("logger"))(3, "logStatusError", text)
                except (ValueError, OSError):
                    sys.stderr.write(f"[ERROR] {kwargs.get('instance_name', '')}: {text}\n")
                raise ImportError(text)
            return impl(entry=cls, **kwargs)
        finally:
            _unpath(resources, manifest)

    def to_bytes(state):
        return _state_io()[0](state)

    def from_bytes(data):
        try:
            return _state_io()[1](data)
        except Exception as exc:  # never raise into pythonfmu3 here (it would release the instance once too often)
            return _BadState(f"fmi3DeserializeFMUState: {type(exc).__name__}: {exc}")

    return type(name, (), {"__new__": __new__, "_fmu_state_to_bytes": staticmethod(to_bytes),
                           "_fmu_state_from_bytes": staticmethod(from_bytes), "__module__": f"{name}_fmi3",
                           "__doc__": f"{name}: the class pythonfmu3 calls (fdi.fmi.bundle.fmi3_entry)"})


class _BadState:
    """A serialised state that could not be read: restoring it fails with this reason."""

    def __init__(self, reason):
        self.reason = reason


def _state_io():
    """``(state_to_bytes, state_from_bytes)`` of the first FMI 3.0 adapter loaded in this process."""
    io = getattr(_shared(), "state_io3", None)
    if io is None:
        from .slave import state_from_bytes, state_to_bytes  # lazy: outside an FMU only (the builder)
        io = (state_to_bytes, state_from_bytes)
    return io


def _unavailable_text(name, problems, deploy=""):
    """The one message of an FMU that cannot run here: everything this Python lacks, and how to install it."""
    pins = [shlex.quote(p.split(" ")[0]) for p in problems if not p.startswith("Python ")]
    return (f"{name} cannot run in this Python ({sys.executable}, {'.'.join(map(str, sys.version_info[:3]))}); it "
            f"is missing: " + "; ".join(problems) + "." +
            (f" Install them with: pip install {' '.join(pins)} (everything it needs: pip install -r "
             f"resources/requirements.txt{deploy}; documentation/index.html lists it)" if pins else ""))
