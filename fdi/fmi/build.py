"""Build the pythonfmu FMUs of ``fmu_src/`` and the robot's ``.ssp`` archives (``fdi build``, ``build_fmu.py``).

Every folder ``fmu_src/<Name>/`` holding a script ``<Name>.py`` that defines
``class <Name>(Fmi2Slave):`` is one FMU; it is built with pythonfmu's
``FmuBuilder`` into ``<out>/<Name>.fmu`` with

* the modules of the ``fdi`` package that is imported here which the FMU sources can
  import (:func:`bundled_modules`: their import closure, the same for every FMU of
  ``fmu_src/``) bundled in ``resources/fdi``, so the FMU runs the exact code that was
  tested, and
  ``resources/_fdi_fmu_loader.py``, which the script uses to run that copy under a
  name of its own (:mod:`fdi.fmi.bundle`);
* ``resources/fdi_fmu.json`` (the manifest: the digests of the bundled package and of
  the FMU, the modules it needs, the logger layout of the pythonfmu binary) and
  ``resources/requirements.txt`` (for ``pythonfmu deploy`` or ``pip install -r``);
* ``documentation/index.html``: what it computes (the script's docstring), its
  variables with units, the step convention, the errors and what it needs at run
  time: the third-party modules it really loads, found by running the FMU in a child
  Python (:mod:`fdi.fmi.cthost`), with the versions it was built and tested with;
* a post-processed ``modelDescription.xml``: ``unit`` attributes and
  ``UnitDefinitions`` taken from the ``[unit]`` ending every variable's
  description, ``ModelStructure/InitialUnknowns`` (pythonfmu 0.7 writes none;
  FMPy's validation asks for them) with the dependencies a slave declares in
  ``initial_dependencies``, start values written with full precision (pythonfmu
  rounds them to 16 digits), ``canGetAndSetFMUstate`` and ``canSerializeFMUstate``
  true (:mod:`fdi.fmi.slave` saves the whole state), a GUID derived from the content
  and no build time (``generationDateAndTime`` only from ``SOURCE_DATE_EPOCH``).

Builds are reproducible: the same sources and the same installed packages give
byte-identical FMUs (fixed zip timestamps, order and permissions).  A slave class may
set ``fmu_options`` (pythonfmu model options) and ``requirement_probes`` (start values
the requirement probe runs besides the defaults), and define ``build_resources()``:
``{name: bytes}`` of files computed at build time for its ``resources/``.
"""

import ast
import hashlib
import html
import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import uuid
import warnings
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pythonfmu
from pythonfmu import Boolean, FmuBuilder, Integer, Real, String

from .. import EXPORTS, __version__
from .._cache import cache_dir
from ..exceptions import FDIError
from . import cthost
from .archive import generation_time, zip_date, zip_reproducibly
from .build3 import BINARY as BINARY3
from .build3 import REAL_BINARY, documentation3, fix_model_description3, pythonfmu3_build
from .bundle import KNOWN_LOGGER_LAYOUT, KNOWN_LOGGER_LAYOUT3, MANIFEST
from .codegen import spec_from_options, template_dir
from .native import build_native_fmu
from .native_fmi import layer_dir
from .slave import UNITS, unit_of
from .ssp import pack_ssp, robot_system

__all__ = ["BuildError", "find_fmu_src", "discover", "build_fmus", "ensure_fmus", "NATIVE_NAME", "SYSTEM_SSP",
           "STEP_CONVENTION", "runtime_needs", "zip_reproducibly", "zip_date", "PYTHON_MIN"]

#: The rule pythonfmu's binary uses to find the slave class in the script.
SLAVE_RE = re.compile(r"^class (\w+)\(\s*Fmi2Slave\s*\)\s*:", re.MULTILINE)

STEP_CONVENTION = (
    "Every FMU has a sample time h (parameter h, 1 ms by default; the Diagnoser's filters are discretised at it) "
    "and every communication step must be a whole multiple n h of it. In do_step(t, h) every FMU reads its "
    "inputs, the values at t. RobotPlant integrates one RK4 step and outputs the state at t + h (before the first "
    "step its outputs are the initial state). The other FMUs are memoryless or discrete-time blocks that compute "
    "their outputs at t from their inputs at t inside do_step: SensorNoise y = x_true + v_k with one draw of 6 per "
    "sample; Diagnoser first completes the previous sample, OnlineDiagnoser.advance(y(t - h), u read now: the "
    "command computed from y(t - h) when it steps before the Supervisor), then evaluate(y(t)); Supervisor the "
    "command at t (the operating-point torques, or the tracking controller's from the measured state and the "
    "reference at t); FaultInjection the applied torques at t, a fault being active when t >= fault_time (within "
    "1e-9 samples). do_step(t, n h) takes the n samples t, t + h, ..., t + (n - 1) h with the inputs held at their "
    "values at t, and the outputs are those of the last sample (the plant's: the state at t + n h), i.e. what n "
    "steps of h with the same inputs would give. A Gauss-Seidel master stepping at h, per macro step k, RobotPlant "
    "outputs x_k -> SensorNoise -> Diagnoser (u from the previous macro step) -> Supervisor -> FaultInjection -> "
    "RobotPlant reproduces fdi simulate's latch times, commands, states and residuals.")

ERRORS = (
    "Bad input never produces garbage outputs. A non-finite input makes do_step log an error message naming the "
    "variable and its value and return fmi2Discard; the outputs keep their previous values. A communication step "
    "that is not a positive whole multiple of h is refused with an error message naming the step and h, and the "
    "status fmi2Fatal (pythonfmu 0.7's binary has no way to return fmi2Error from fmi2DoStep: a Python exception is "
    "fmi2Fatal, and fmi2Discard comes with a request to terminate that FMPy takes as a normal end); the outputs keep "
    "their previous values. Invalid parameters, or a design that is impossible, make fmi2ExitInitializationMode "
    "fail (fmi2Fatal) with the reason in the FMU log. Error messages reach the host's logger with or without debug "
    "logging (fmi2Instantiate's loggingOn); other messages only with it.")

#: The oldest Python the bundled fdi runs on (pyproject's requires-python).
PYTHON_MIN = (3, 10)

#: pythonfmu binaries whose C++ logger layout fdi.fmi.bundle.FmiLogger was checked against (SHA-256 -> layout).
_KNOWN_BINARIES = {"4be156a552c16f30eb4395805c59855d8d4086056d0f165442565f6c5fbac0c9": KNOWN_LOGGER_LAYOUT,
                   # pythonfmu3 0.3.4, x86_64-linux (fdi.fmi.bundle.FmiLogger3, fdi.fmi.slave3)
                   "53fd71ba834c18dea2df15d7e67b3a42441e7a607757cb5ac825ff98b505b580": KNOWN_LOGGER_LAYOUT3}

#: The FMI versions ``fdi build --fmi`` builds, and the default output folder of each.
FMI_VERSIONS = {2: "fmus", 3: "fmus3"}

#: The robot's SSP archives the build packs next to the FMUs, per diagnoser (fdi.fmi.ssp.DIAGNOSER_FMUS).
SYSTEM_SSP = {"python": "RobotSystem.ssp", "native": "RobotSystemNative.ssp"}

#: resources/_fdi_fmu_loader.py of every FMU (fdi.fmi.bundle explains why it exists and looks at sys.path[0]).
LOADER = '''"""Loads fdi/fmi/bundle.py from the resources folder of the fdi FMU being instantiated (standard library only).

pythonfmu's binary puts that folder first on sys.path before it runs the FMU's script.  This module may
have been imported by another FMU (it stays imported), so it looks there at every call, and returns None
when sys.path[0] is no FMU's resources folder (a script imported by the builder, in a process that ran FMUs).
"""
import hashlib
import importlib.util
import os
import sys


def load():
    path = os.path.join(sys.path[0], "fdi", "fmi", "bundle.py") if sys.path else ""
    if not (os.path.isfile(path) and os.path.isfile(os.path.join(sys.path[0], "slavemodule.txt"))):
        return None
    with open(path, "rb") as f:
        name = "_fdi_bundle_" + hashlib.sha256(f.read()).hexdigest()[:16]
    module = sys.modules.get(name)
    if module is None:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return module
'''


#: The native (C, no Python) diagnoser FMU that build_fmus also builds (fdi.fmi.codegen; not a pythonfmu folder).
NATIVE_NAME = "DiagnoserNative"


class BuildError(FDIError, RuntimeError):
    """An FMU source folder or build that is not as expected."""


def _checkout_fmu_src():
    return _fdi_package().parent / "fmu_src"


def find_fmu_src(src=None):
    """The ``fmu_src`` folder: ``src``, ``$FDI_FMU_SRC``, or the one next to the fdi package.

    Raises
    ------
    BuildError
        None of these exists.
    """
    tried = []
    for cand in (src, os.environ.get("FDI_FMU_SRC"), _checkout_fmu_src()):
        if cand is None:
            continue
        cand = Path(cand)
        tried.append(str(cand))
        if cand.is_dir():
            return cand.resolve()
    raise BuildError("fmu_src/ (the FMU sources) not found; looked in " + ", ".join(tried) +
                     ". Build from a source checkout (scripts/setup_venv.sh installs it editable), "
                     "pass --src DIR, or set FDI_FMU_SRC")


def discover(src=None):
    """The FMU sources: ``{Name: fmu_src/Name/Name.py}`` for each folder whose script defines the slave.

    Raises
    ------
    BuildError
        A script defines an ``Fmi2Slave`` subclass under another name than its folder.
    """
    src = find_fmu_src(src)
    out = {}
    for d in sorted(p for p in src.iterdir() if p.is_dir()):
        script = d / f"{d.name}.py"
        if not script.is_file():
            continue
        classes = SLAVE_RE.findall(script.read_text(encoding="utf-8"))
        if d.name in classes:
            out[d.name] = script
        elif classes:
            raise BuildError(f"{script} defines class {classes[0]}(Fmi2Slave); expected class {d.name}(Fmi2Slave) "
                             "(the FMU is named after its folder)")
    return out


def _newest_mtime(paths):
    newest = 0.0
    for p in paths:
        files = [p] if p.is_file() else [f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts]
        newest = max([newest] + [f.stat().st_mtime for f in files])
    return newest


def _fdi_package():
    return Path(__file__).resolve().parents[1]


def _module_files(pkg):
    """``{module name: file}`` of the package's ``.py`` files (``fdi``, ``fdi.fmi``, ``fdi.fmi.slave``, ...)."""
    out = {}
    for f in sorted(pkg.rglob("*.py")):
        if "__pycache__" in f.parts:
            continue
        parts = list(f.relative_to(pkg.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


def _imported_fdi_modules(path, name, modules):
    """The fdi modules a source file imports, anywhere in it (functions too): absolute and relative imports,
    ``from fdi import X`` of the package's lazily loaded names (``fdi.EXPORTS``), and each one's parent packages."""
    home = {n: m for m, names in EXPORTS.items() for n in names}
    tree = ast.parse(Path(path).read_text(encoding="utf-8"), str(path))
    package = name if Path(path).name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            for a in node.names:
                found.add(f"{mod}.{a.name}")
                if mod == "fdi" and a.name in home:
                    found.add(f"fdi.{home[a.name]}")
    out = set()
    for mod in found:
        parts = mod.split(".")
        out |= {".".join(parts[:i]) for i in range(1, len(parts) + 1)} & set(modules)
    return out


def bundled_modules(scripts, pkg=None):
    """The fdi modules an FMU built from ``scripts`` (``{Name: script}``) can import: the import closure of the
    scripts, with :mod:`fdi.fmi.bundle` and the FMI 3.0 adapter, through every import in every module reached
    (also those inside functions, which a run may never reach).  What is left out (the command line, the studies,
    the master, the builders) no FMU imports."""
    modules = _module_files(pkg or _fdi_package())
    todo = ["fdi", "fdi.fmi.bundle", "fdi.fmi.slave3"]
    for script in scripts.values():
        todo += _imported_fdi_modules(script, "__fmu__", modules)
    seen = set()
    while todo:
        mod = todo.pop()
        if mod in seen or mod not in modules:
            continue
        seen.add(mod)
        todo += _imported_fdi_modules(modules[mod], mod, modules)
    return {m: modules[m] for m in sorted(seen)}


def _stage_fdi(stage, scripts):
    """Copy the fdi modules of :func:`bundled_modules` to ``stage/fdi``; returns ``{path inside resources/:
    bytes}``."""
    pkg = _fdi_package()
    dest = stage / "fdi"
    files = {}
    for f in bundled_modules(scripts, pkg).values():
        rel = f.relative_to(pkg)
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, target)
        files[(Path("fdi") / rel).as_posix()] = f.read_bytes()
    return files


def _digest(files):
    """SHA-256 of ``{name: bytes}``, names and contents, in name order."""
    h = hashlib.sha256()
    for name in sorted(files):
        data = files[name]
        h.update(f"{name}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()


def _load_slave(name, script):
    """Import the script under a private name and instantiate its slave (as pythonfmu's builder does)."""
    spec = importlib.util.spec_from_file_location(f"_fdi_build_{name}", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cls = getattr(module, name)
    return module, cls(instance_name="fdi-build", resources=str(script.parent))


def _variables(slave):
    kinds = {Real: "Real", Integer: "Integer", Boolean: "Boolean", String: "String"}
    rows = []
    for vr, v in slave.vars.items():
        kind = next(k for t, k in kinds.items() if isinstance(v, t))
        start = v.getter() if v.causality is not None and v.causality.name in ("input", "parameter") else None
        rows.append({"vr": vr, "name": v.name, "type": kind, "causality": v.causality.name,
                     "variability": (v.variability.name if v.variability is not None else "continuous"),
                     "start": start, "unit": unit_of(v.description) if kind == "Real" else None,
                     "description": v.description})
    return rows


# ---------------------------------------------------------------------------------------------------------
# what an FMU needs at run time

#: CPython 3.11's parser is not safe to run in two threads at once ("AST constructor recursion depth mismatch",
#: seen when the FMUs' probes finish together): one parse at a time
_PARSE_LOCK = threading.Lock()


def _imported_tops(files):
    """Top-level names of the absolute imports in the Python files of ``{name: bytes}`` (what fdi imports itself)."""
    tops = set()
    for name, data in files.items():
        if not name.endswith(".py"):
            continue
        with _PARSE_LOCK:
            tree = ast.parse(data)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                tops.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                tops.add(node.module.split(".")[0])
    return tops


def _requires_closure(dist):
    """Distributions ``dist`` brings when pip installs it (its requirements, recursively; no extras)."""
    seen, todo = set(), [dist]
    while todo:
        d = todo.pop()
        try:
            reqs = importlib.metadata.requires(d) or []
        except importlib.metadata.PackageNotFoundError:
            continue
        for r in reqs:
            if "extra ==" in r:
                continue
            m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", r)
            n = m.group(1).lower().replace("_", "-") if m else None
            if n and n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def _environment_key():
    dists = sorted(f"{d.metadata['Name']}=={d.version}" for d in importlib.metadata.distributions()
                   if d.metadata["Name"])
    return hashlib.sha256("\n".join([sys.executable, sys.version] + dists).encode()).hexdigest()


def _probe(name, unzipdir, probes, key):
    """The third-party modules the FMU loads, from a child Python running it (:mod:`fdi.fmi.cthost`); cached."""
    cache = cache_dir("fmu-requirements") / f"{key}.json"
    try:
        return json.loads(cache.read_text())
    except (OSError, ValueError):
        pass
    # cthost.py run as a script, without its folder (fdi/fmi) or the working directory on sys.path
    cmd = [sys.executable, "-c", "import runpy, sys; sys.path.pop(0); sys.argv = sys.argv[1:]; "
           "runpy.run_path(sys.argv[0], run_name='__main__')", cthost.__file__, "probe", str(unzipdir)]
    cmd += [json.dumps(p) for p in probes]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=unzipdir, check=False, timeout=600)
    if res.returncode:
        raise BuildError(f"building {name}: running the FMU to find what it needs failed (exit {res.returncode}):\n"
                         + (res.stderr or res.stdout)[-3000:])
    found = json.loads(res.stdout.strip().splitlines()[-1])
    try:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_name(f".{cache.name}.{os.getpid()}")
        tmp.write_text(json.dumps(found))
        os.replace(tmp, cache)
    except OSError:
        pass
    return found


def declared_ranges():
    """``{distribution (lower case): version range}`` that fdi itself declares (its package metadata, the
    ``dependencies`` of pyproject.toml): the lower bounds are the ones the test suite installs and runs every
    FMU on, an upper bound is there only where a break is known."""
    try:
        reqs = importlib.metadata.requires("fdi") or []
    except importlib.metadata.PackageNotFoundError:
        reqs = []
    out = {}
    for r in reqs:
        if ";" in r:  # extras and environment markers: not what an FMU runs on
            continue
        m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[[^\]]*\])?\s*(.*)$", r)
        if m:
            out[m.group(1).lower().replace("_", "-")] = ",".join(sorted(x.strip() for x in m.group(2).split(",")
                                                                      if x.strip()))
    return out


def _requirements(found, direct_tops):
    """What the FMU needs, from a probe's ``modules``: ``(requires, optional)``, each a sorted list of
    ``{module, distribution, version, range, direct, brought_by}`` (``version``: the one it was built with;
    ``range``: what it accepts, from :func:`declared_ranges`, empty where fdi declares none).  Needed: what the
    FMU's own code imports (direct) and what those distributions require (brought_by); optional: the rest it
    loaded, which some package imports only when it is installed (numba and PyYAML, say)."""
    ranges = declared_ranges()
    rows = [{"module": m, "distribution": d, "version": v, "direct": m in direct_tops,
             "range": ranges.get(d.lower().replace("_", "-"), "")}
            for m, (d, v) in sorted(found["modules"].items())]
    direct = sorted({r["distribution"] for r in rows if r["direct"]}, key=str.lower)
    closure = {d: _requires_closure(d) for d in direct}
    requires, optional = [], []
    for r in rows:
        key = r["distribution"].lower().replace("_", "-")
        r["brought_by"] = [] if r["direct"] else [d for d in direct if key in closure[d]]
        (requires if r["direct"] or r["brought_by"] else optional).append(r)
    return requires, optional


def runtime_needs(requires, python_min=PYTHON_MIN):
    """The text parts of the documentation's run-time section: ``(lines, direct, brought)``; ``lines`` are the
    requirement specifiers of requirements.txt (``numpy>=1.24``; a name alone where fdi declares no range)."""
    dists = {}
    for r in requires:
        dists.setdefault(r["distribution"], r)
    lines = [d + r.get("range", "") for d, r in sorted(dists.items(), key=lambda kv: kv[0].lower())]
    direct = [d for d, r in dists.items() if r["direct"]]
    return lines, sorted(direct, key=str.lower), {d: r["brought_by"] for d, r in dists.items() if not r["direct"]}


def _runtime_html(name, requires, optional):
    lines, direct, brought = runtime_needs(requires)
    rows = []
    everything = requires + optional
    for d, r in sorted({r["distribution"]: r for r in everything}.items(), key=lambda kv: kv[0].lower()):
        mods = ", ".join(sorted(x["module"] for x in everything if x["distribution"] == d))
        why = ("imported by fdi" if r["direct"] else "required by " + ", ".join(r["brought_by"]) if r["brought_by"]
               else "optional: imported when installed, not needed")
        rows.append(f"<tr><td>{html.escape(d)}</td><td>{html.escape(r.get('range') or 'any')}</td>"
                    f"<td>{html.escape(r['version'])}</td><td>{html.escape(mods)}</td>"
                    f"<td>{html.escape(why)}</td></tr>")
    items = "".join(f"<li><code>{html.escape(p)}</code></li>" for p in lines)
    py = ".".join(map(str, PYTHON_MIN))
    built = ".".join(map(str, sys.version_info[:3]))
    return f"""<h2>What it needs at run time</h2>
<p>The FMU embeds no Python interpreter: its binary (<code>binaries/linux64</code>, <code>binaries/win64</code>, 64-bit,
from pythonfmu {html.escape(pythonfmu.__version__)}) runs in the Python of the process that loads it:
<b>CPython {py} or newer</b>, 64-bit (built and tested with CPython {built}). FMPy and libcosim's Python binding load it
directly; a C host must preload libpython (<code>LD_PRELOAD</code>) and set <code>PYTHONHOME</code>/<code>PYTHONPATH</code>.</p>
<p>Bundled, nothing to install: the <code>fdi</code> package it was built from (<code>resources/fdi</code>, run under a
name of its own, so other FMUs and the host's own <code>fdi</code> do not interfere) and pythonfmu
{html.escape(pythonfmu.__version__)} (<code>resources/pythonfmu</code>, pure Python).</p>
<p>That Python needs exactly these packages, which are what running the FMU loads ({html.escape(", ".join(direct))}
directly, the others because those import them), in these version ranges: each lower bound is tested (the FMU
run on exactly that version), an upper bound is given only where a break is known
(<code>resources/requirements.txt</code>; <code>pip install -r requirements.txt</code> or
<code>pythonfmu deploy -f {html.escape(name)}.fmu</code>):</p>
<ul id="requirements">{items}</ul>
<table><tr><th>distribution</th><th>accepts</th><th>built with</th><th>modules</th><th>why</th></tr>
{chr(10).join(rows)}
</table>
<p>If any is missing, fmi2Instantiate fails (returns NULL) and logs, with status error and whether or not logging is
on, every missing module at once and the command that installs them.</p>"""


def _documentation(name, module, slave, requires, optional):
    doc = (module.__doc__ or "").strip()
    paras = [p.strip() for p in doc.split("\n\n") if p.strip()]
    title = paras[0].splitlines()[0] if paras else name
    rows = _variables(slave)
    order = {"input": 0, "output": 1, "parameter": 2}
    body = []
    for r in sorted(rows, key=lambda r: (order.get(r["causality"], 3), r["vr"])):
        start = "" if r["start"] is None else (repr(r["start"]) if r["type"] == "Real" else str(r["start"]))
        body.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in (
            r["name"], r["causality"], r["variability"], r["type"], r["unit"] or "", start, r["description"]))
            + "</tr>")
    text = "\n".join(f"<p>{html.escape(' '.join(p.split()))}</p>" for p in paras[1:])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(name)} (fdi FMU)</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left;vertical-align:top}}</style></head><body>
<h1>{html.escape(name)}</h1>
<p><b>{html.escape(title)}</b></p>
{text}
<h2>Variables</h2>
<table><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th>
<th>description</th></tr>
{chr(10).join(body)}
</table>
<h2>Step convention</h2>
<p>{html.escape(STEP_CONVENTION)}</p>
<h2>FMU state</h2>
<p>fmi2GetFMUstate, fmi2SetFMUstate and their serialisation save and restore the whole internal state (filters,
moving-average buffers, latches, the noise generator, the plant's state, the controller and its reference), not only
the variables: a run restored to a saved state and replayed gives the same outputs bit for bit. A serialised state is
read back only by this FMU (the same content digest).</p>
<h2>Errors</h2>
<p>{html.escape(ERRORS)}</p>
{_runtime_html(name, requires, optional)}
<p>Built by fdi {html.escape(__version__)} (fdi/fmi/build.py) with pythonfmu {html.escape(pythonfmu.__version__)};
FMI 2.0 co-simulation.</p>
</body></html>
"""


# ---------------------------------------------------------------------------------------------------------
# modelDescription.xml and the archive

def _unit_element(name):
    unit = ET.Element("Unit", {"name": name})
    ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
    return unit


def _fix_model_description(xml_bytes, slave, guid=""):
    root = ET.fromstring(xml_bytes)
    root.set("guid", guid)
    root.attrib.pop("generationDateAndTime", None)  # the build's time: only SOURCE_DATE_EPOCH's
    if generation_time():
        root.set("generationDateAndTime", generation_time())
    rows = {r["vr"]: r for r in _variables(slave)}
    svs = root.find("ModelVariables").findall("ScalarVariable")
    units = []
    index = {}
    for i, sv in enumerate(svs, start=1):
        vr = int(sv.get("valueReference"))
        r = rows[vr]
        index[r["name"]] = i
        real = sv.find("Real")
        if real is None:
            continue
        if r["unit"]:
            real.set("unit", r["unit"])
            if r["unit"] not in units:
                units.append(r["unit"])
        if real.get("start") is not None:
            real.set("start", repr(float(r["start"])))
    if units:
        ud = ET.Element("UnitDefinitions")
        for u in units:
            ud.append(_unit_element(u))
        pos = list(root).index(root.find("CoSimulation")) + 1
        root.insert(pos, ud)
    structure = root.find("ModelStructure")
    for old in structure.findall("InitialUnknowns"):
        structure.remove(old)
    deps = getattr(slave, "initial_dependencies", {})
    _check_dependencies(slave)
    unknown = [index[r["name"]] for r in rows.values() if r["causality"] == "output"]
    if unknown:
        iu = ET.Element("InitialUnknowns")
        for i in sorted(unknown):
            name = svs[i - 1].get("name")
            attrib = {"index": str(i)}
            if name in deps:
                attrib["dependencies"] = " ".join(str(k) for k in sorted(index[d] for d in deps[name]))
            ET.SubElement(iu, "Unknown", attrib)
        outputs = structure.find("Outputs")
        pos = list(structure).index(outputs) + 1 if outputs is not None else 0
        structure.insert(pos, iu)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _guid(digest):
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "fdi-pythonfmu-fmu:" + digest)) + "}"


# ---------------------------------------------------------------------------------------------------------
# one FMU

#: Model options of every fdi pythonfmu FMU (a slave's fmu_options may add to them).
FMU_OPTIONS = {"canHandleVariableCommunicationStepSize": False, "canGetAndSetFMUstate": True,
               "canSerializeFMUstate": True}


def _pythonfmu_build(name, script, out_dir, stage, fdi_files, fmi=2):
    """pythonfmu's (``fmi=3``: pythonfmu3's) build of one FMU, and what the rest of the build needs: ``(files,
    slave, module, manifest)``, ``slave`` and ``module`` those of the FMI 2.0 script."""
    saved_path = list(sys.path)
    for mod in (name, f"_fdi_build_{name}"):
        sys.modules.pop(mod, None)
    try:
        module, slave = _load_slave(name, script)
        if fmi == 3:
            files = pythonfmu3_build(name, script, stage)
        else:
            options = {**FMU_OPTIONS, **dict(getattr(type(slave), "fmu_options", {}))}
            tmp = stage / f"{name}.fmu"
            built = Path(FmuBuilder.build_FMU(script, dest=tmp, project_files=[stage / "fdi"], **options))
            with zipfile.ZipFile(built) as z:
                files = {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}
            built.unlink()
    except BuildError:
        raise
    except Exception as exc:
        raise BuildError(f"building {name} from {script} failed: {type(exc).__name__}: {exc}") from exc
    finally:
        sys.path[:] = saved_path
        for mod in (name, f"_fdi_build_{name}"):
            sys.modules.pop(mod, None)
    files = {n: d for n, d in files.items() if "__pycache__" not in n and not n.startswith("documentation/")}
    files["resources/_fdi_fmu_loader.py"] = LOADER.encode()
    extra = getattr(slave, "build_resources", None)
    if callable(extra):  # files the slave computes at build time (the Diagnoser's default pole placements)
        try:
            made = extra()
        except Exception as exc:
            raise BuildError(f"building {name}: its build_resources() failed: {type(exc).__name__}: {exc}") from exc
        for rel, data in sorted(made.items()):
            files[f"resources/{rel}"] = data
    binary = files.get(f"binaries/linux64/{name}.so", b"") if fmi == 2 else \
        files.get(REAL_BINARY.format(name=name)) or files.get(BINARY3.format(name=name), b"")
    manifest = {"model": name, "fdi": _digest(fdi_files), "python_min": list(PYTHON_MIN),
                "logger": _KNOWN_BINARIES.get(hashlib.sha256(binary).hexdigest())}
    if fmi == 3:
        _check_dependencies(slave)
        manifest["fmi"] = 3
        manifest["shim"] = REAL_BINARY.format(name=name) in files  # fdi/fmi/fmi3shim.c in front of pythonfmu3's
        files["modelDescription.xml"] = fix_model_description3(
            files["modelDescription.xml"], _variables(slave), getattr(slave, "initial_dependencies", {}), _unit_element)
    else:
        files["modelDescription.xml"] = _fix_model_description(files["modelDescription.xml"], slave)
    return files, slave, module, manifest


def _check_dependencies(slave):
    names = {r["name"] for r in _variables(slave)}
    for out, deps in getattr(slave, "initial_dependencies", {}).items():
        missing = [d for d in deps if d not in names]
        if missing:
            raise BuildError(f"{slave.modelName}: initial dependency {missing[0]!r} of {out} is not a variable")


def _write_tree(root, files):
    for n, data in files.items():
        p = root / n
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)


def _finish(name, out_dir, files, slave, module, manifest, needs):
    """The FMU's last files (manifest, requirements, documentation, GUID) and the archive."""
    requires, optional = needs
    files = dict(files)
    manifest = {**manifest, "requires": requires}
    lines, _, _ = runtime_needs(requires)
    files["resources/requirements.txt"] = ("".join(f"{p}\n" for p in lines)).encode()
    page = _documentation(name, module, slave, requires, optional)
    files["documentation/index.html"] = (documentation3(page, name) if manifest.get("fmi") == 3 else page).encode()
    md_blank = files.pop("modelDescription.xml")
    digest = _digest({**files, "modelDescription.xml": md_blank, MANIFEST: json.dumps(manifest, sort_keys=True).encode()})
    guid = _guid(digest)
    root = ET.fromstring(md_blank)
    root.set("instantiationToken" if manifest.get("fmi") == 3 else "guid", guid)
    files["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    files[f"resources/{MANIFEST}"] = (json.dumps({**manifest, "fmu": digest}, indent=1, sort_keys=True) + "\n").encode()
    return zip_reproducibly(out_dir / f"{name}.fmu", files)


def build_fmus(out_dir="fmus", names=None, src=None, ssp=True, fmi=2):
    """Build the FMUs of ``fmu_src/`` into ``out_dir``, and the robot's ``.ssp`` archives.

    Parameters
    ----------
    out_dir : str or Path
        Destination folder (created if needed); each FMU is ``out_dir/<Name>.fmu``.
    names : iterable of str, optional
        Only these FMUs (all that :func:`discover` finds by default).
    src : str or Path, optional
        The ``fmu_src`` folder (see :func:`find_fmu_src`).
    ssp : bool
        Also pack ``RobotSystem.ssp`` and ``RobotSystemNative.ssp`` (:data:`SYSTEM_SSP`:
        the robot's system with the pythonfmu or the native Diagnoser, every FMU inside)
        when ``out_dir`` then holds every FMU of that system.
    fmi : {2, 3}
        The FMI version: 2 (pythonfmu 0.7, the default) or 3 (pythonfmu3, :mod:`fdi.fmi.build3`,
        from the same scripts) and ``DiagnoserNative`` on the FMI 3.0 API of the native layer
        (:mod:`fdi.fmi.native_fmi`); the archives are the same SSP 1.0 (Real connectors on Float64 variables).

    Returns
    -------
    dict
        ``{Name: Path}`` of the FMUs built (and of the archives packed, by their stem).

    Raises
    ------
    BuildError
        An unknown name, no FMU source, or a failing build (the message names the FMU).
    """
    fmi = _fmi_version(fmi)
    scripts = discover(src)
    every_script = dict(scripts)   # the bundled fdi is the closure of all of them: one copy for every FMU of a build
    native = names is None or NATIVE_NAME in names
    if names is not None:
        names = [n for n in names if n != NATIVE_NAME]
        unknown = [n for n in names if n not in scripts]
        if unknown:
            raise BuildError(f"no FMU source named {unknown[0]!r}; fmu_src has {', '.join(scripts) or 'none'} "
                             f"(and {NATIVE_NAME}, the native diagnoser)")
        scripts = {n: scripts[n] for n in names}
    if not scripts and not native:
        raise BuildError(f"no FMU sources (fmu_src/<Name>/<Name>.py) in {find_fmu_src(src)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    built = {}
    with tempfile.TemporaryDirectory(prefix="fdi-build-") as tmp:
        stage = Path(tmp)
        fdi_files = _stage_fdi(stage, every_script)
        parts = {n: _pythonfmu_build(n, script, out_dir, stage, fdi_files, fmi) for n, script in scripts.items()}
        env_key = _environment_key() if parts else ""

        def probe(name):
            files, slave, module, manifest = parts[name]
            probe_files = {**files, f"resources/{MANIFEST}": json.dumps({**manifest, "requires": [],
                                                                         "fmu": "probe-" + _digest(files)}).encode()}
            unzipdir = stage / f"probe-{name}"
            _write_tree(unzipdir, probe_files)
            probes = [dict(p) for p in getattr(type(slave), "requirement_probes", [{}])]
            key = hashlib.sha256(f"{_digest(probe_files)}\0{json.dumps(probes, sort_keys=True)}\0{env_key}".encode())
            found = _probe(name, unzipdir, probes, key.hexdigest())
            loaded = {f"resources/{f}" for f in found["bundled"]}  # the FMU's own Python files it ran
            return _requirements(found, _imported_tops({n: d for n, d in files.items() if n in loaded}))

        with ThreadPoolExecutor(max_workers=max(1, min(len(parts), os.cpu_count() or 1))) as pool:
            requires = dict(zip(parts, pool.map(probe, parts)))
        for n in parts:
            built[n] = _finish(n, out_dir, *parts[n], requires[n])
    if native:
        path = _build_native(out_dir, required=names is not None, fmi=fmi)
        if path is not None:
            built[NATIVE_NAME] = path
    if ssp:
        built.update(_pack_systems(out_dir, tuple(SYSTEM_SSP)))
    return built


def _pack_systems(out_dir, diagnosers):
    """``RobotSystem.ssp`` / ``RobotSystemNative.ssp`` in ``out_dir`` for each of ``diagnosers`` whose system's FMUs
    are all there; ``{stem: path}``."""
    out = {}
    for diagnoser, archive in SYSTEM_SSP.items():
        if diagnoser not in diagnosers:
            continue
        system = robot_system(diagnoser=diagnoser)
        if all((out_dir / Path(c.source).name).is_file() for c in system.components.values()):
            out[Path(archive).stem] = pack_ssp(out_dir / archive, out_dir, system=system)
    return out


def _build_native(out_dir, required, fmi=2):
    """``DiagnoserNative.fmu``: the C diagnoser of :mod:`fdi.fmi.codegen` for the default design (the interface
    table's defaults).  Needs cmake and a C compiler; without them it is skipped with a warning unless
    ``required``."""
    if not (shutil.which("cmake") and (shutil.which("cc") or shutil.which("gcc"))):
        if required:
            raise BuildError(f"{NATIVE_NAME} needs cmake and a C compiler on PATH (FMPy compiles it with CMake)")
        warnings.warn(f"{NATIVE_NAME} not built: no cmake or C compiler on PATH", RuntimeWarning, stacklevel=3)
        return None
    return build_native_fmu(spec_from_options(), out_dir, fmi=fmi)


def _fmi_version(fmi):
    if isinstance(fmi, bool) or fmi not in FMI_VERSIONS:
        raise BuildError(f"fmi = {fmi!r}; expected 2 or 3 (the FMI version of the FMUs)")
    return int(fmi)


def ensure_fmus(out_dir="fmus", names=None, src=None, fmi=2):
    """Build the FMUs whose ``.fmu`` is missing or older than their sources or the fdi package (``fmi``: the FMI
    version, see :func:`build_fmus`).

    Returns
    -------
    dict
        ``{Name: Path}`` of every requested FMU (built now or already up to date).
    """
    fmi = _fmi_version(fmi)
    scripts = discover(src)
    wanted = list(scripts) if names is None else list(names)
    out_dir = Path(out_dir)
    newest_fdi = _newest_mtime([_fdi_package()])
    stale = []
    for n in wanted:
        if n == NATIVE_NAME:
            folder = template_dir()
        elif n not in scripts:
            raise BuildError(f"no FMU source named {n!r}; fmu_src has {', '.join(scripts) or 'none'}")
        else:
            folder = scripts[n].parent
        fmu = out_dir / f"{n}.fmu"
        newest = max(newest_fdi, _newest_mtime([folder] + ([layer_dir(BuildError)] if n == NATIVE_NAME else [])))
        if not fmu.is_file() or fmu.stat().st_mtime < newest:
            stale.append(n)
    if stale:
        build_fmus(out_dir, stale, src, fmi=fmi)
    return {n: out_dir / f"{n}.fmu" for n in wanted}


