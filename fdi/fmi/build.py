"""Build the pythonfmu FMUs of ``fmu_src/`` (``fdi build``, ``build_fmu.py``).

Every folder ``fmu_src/<Name>/`` holding a script ``<Name>.py`` that defines
``class <Name>(Fmi2Slave):`` is one FMU; it is built with pythonfmu's
``FmuBuilder`` into ``<out>/<Name>.fmu`` with

* the ``fdi`` package that is imported here (its ``.py`` files) bundled in
  ``resources/fdi``, so the FMU runs the exact code that was tested;
* ``documentation/index.html``: what it computes (the script's docstring), its
  variables with units, the step convention and what it needs at run time;
* a post-processed ``modelDescription.xml``: ``unit`` attributes and
  ``UnitDefinitions`` taken from the ``[unit]`` ending every variable's
  description, ``ModelStructure/InitialUnknowns`` (pythonfmu 0.7 writes none;
  FMPy's validation asks for them) with the dependencies a slave declares in
  ``initial_dependencies``, and start values written with full precision
  (pythonfmu rounds them to 16 digits).

A slave class may set ``fmu_options`` (a dict of pythonfmu model options such as
``{"canHandleVariableCommunicationStepSize": False}``).
"""

import html
import importlib.util
import os
import re
import shutil
import sys
import tempfile
import warnings
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from pythonfmu import Boolean, FmuBuilder, Integer, Real, String

from ..exceptions import FDIError
from .codegen import spec_from_options, template_dir
from .native import build_native_fmu
from .slave import UNITS, unit_of

__all__ = ["BuildError", "find_fmu_src", "discover", "build_fmus", "ensure_fmus", "NATIVE_NAME",
           "STEP_CONVENTION", "RUNTIME_NEEDS"]

#: The rule pythonfmu's binary uses to find the slave class in the script.
SLAVE_RE = re.compile(r"^class (\w+)\(\s*Fmi2Slave\s*\)\s*:", re.MULTILINE)

STEP_CONVENTION = (
    "In do_step(t, dt) every FMU reads its inputs, the values at t. RobotPlant integrates one RK4 step and "
    "outputs the state at t + dt (before the first step its outputs are the initial state). The other FMUs "
    "are memoryless or discrete-time blocks that compute their outputs at t from their inputs at t inside "
    "do_step: SensorNoise y = x_true + v_k with one draw of 6 per step; Diagnoser first completes the previous "
    "sample, OnlineDiagnoser.advance(y(t - dt), u read now: the command computed from y(t - dt) when it steps "
    "before the Supervisor), then evaluate(y(t)); Supervisor the command at t (the operating-point torques, or "
    "the tracking controller's from the measured state and the reference at t); FaultInjection the applied "
    "torques at t, a fault being active when t >= fault_time (within 1e-9 steps). A Gauss-Seidel master "
    "stepping, per macro step k, RobotPlant outputs x_k -> SensorNoise -> Diagnoser (u from the previous macro "
    "step) -> Supervisor -> FaultInjection -> RobotPlant reproduces fdi simulate's latch times, commands, states "
    "and residuals.")

RUNTIME_NEEDS = (
    "pythonfmu FMUs embed no Python interpreter: the FMU's binary runs the Python of the process that loads "
    "it (an FMPy master, for instance), which needs numpy, scipy, control and pythonfmu installed (the fdi "
    "package itself is bundled in resources/fdi and put first on sys.path). A C host must preload libpython "
    "(LD_PRELOAD) and set PYTHONHOME/PYTHONPATH. Every FMU loaded into one process shares that interpreter, so "
    "the first fdi imported is the one every FMU uses.")

ERRORS = (
    "Bad input never produces garbage outputs. A non-finite input, a step size that is not positive (or, for "
    "the Diagnoser, differs from h) makes do_step log an error message naming the variable and its value and "
    "return fmi2Discard (pythonfmu 0.7 has no way to return fmi2Error from do_step); the outputs keep their "
    "previous values. Invalid parameters, or a design that is impossible, make fmi2ExitInitializationMode fail "
    "(fmi2Fatal) with the reason in the FMU log. pythonfmu 0.7 passes log messages, errors included, to the "
    "host only when the instance was created with loggingOn = true (fmi2Instantiate; fmpy simulate "
    "--debug-logging).")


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


def _stage_fdi(stage):
    pkg = _fdi_package()
    dest = stage / "fdi"
    for f in pkg.rglob("*.py"):
        if "__pycache__" in f.parts:
            continue
        target = dest / f.relative_to(pkg)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, target)
    return dest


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


def _documentation(name, module, slave):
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
<h2>Errors</h2>
<p>{html.escape(ERRORS)}</p>
<h2>What it needs at run time</h2>
<p>{html.escape(RUNTIME_NEEDS)}</p>
<p>Built by fdi (fdi/fmi/build.py) with pythonfmu; FMI 2.0 co-simulation.</p>
</body></html>
"""


def _unit_element(name):
    unit = ET.Element("Unit", {"name": name})
    ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
    return unit


def _fix_model_description(xml_bytes, slave):
    root = ET.fromstring(xml_bytes)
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
    unknown = [index[r["name"]] for r in rows.values() if r["causality"] == "output"]
    if unknown:
        iu = ET.Element("InitialUnknowns")
        for i in sorted(unknown):
            name = svs[i - 1].get("name")
            attrib = {"index": str(i)}
            if name in deps:
                missing = [d for d in deps[name] if d not in index]
                if missing:
                    raise BuildError(f"{slave.modelName}: initial dependency {missing[0]!r} of {name} is not a variable")
                attrib["dependencies"] = " ".join(str(k) for k in sorted(index[d] for d in deps[name]))
            ET.SubElement(iu, "Unknown", attrib)
        outputs = structure.find("Outputs")
        pos = list(structure).index(outputs) + 1 if outputs is not None else 0
        structure.insert(pos, iu)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _rewrite_zip(tmp_fmu, final, md_bytes):
    with zipfile.ZipFile(tmp_fmu) as zin, zipfile.ZipFile(final, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = md_bytes if item.filename == "modelDescription.xml" else zin.read(item.filename)
            zout.writestr(item.filename, data)


def _build_one(name, script, out_dir, stage):
    saved_path = list(sys.path)
    for mod in (name, f"_fdi_build_{name}"):
        sys.modules.pop(mod, None)
    try:
        module, slave = _load_slave(name, script)
        docdir = stage / f"doc-{name}"
        docdir.mkdir()
        (docdir / "index.html").write_text(_documentation(name, module, slave), encoding="utf-8")
        options = dict(getattr(type(slave), "fmu_options", {}))
        tmp = out_dir / f".{name}-{os.getpid()}.fmu"
        built = Path(FmuBuilder.build_FMU(script, dest=tmp, project_files=[stage / "fdi"],
                                          documentation_folder=docdir, **options))
        with zipfile.ZipFile(built) as z:
            md = _fix_model_description(z.read("modelDescription.xml"), slave)
        final_tmp = out_dir / f".{name}-{os.getpid()}.final.fmu"
        _rewrite_zip(built, final_tmp, md)
        built.unlink()
        final = out_dir / f"{name}.fmu"
        os.replace(final_tmp, final)
        return final
    except BuildError:
        raise
    except Exception as exc:
        raise BuildError(f"building {name} from {script} failed: {type(exc).__name__}: {exc}") from exc
    finally:
        sys.path[:] = saved_path
        for mod in (name, f"_fdi_build_{name}"):
            sys.modules.pop(mod, None)


def build_fmus(out_dir="fmus", names=None, src=None):
    """Build the FMUs of ``fmu_src/`` into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Destination folder (created if needed); each FMU is ``out_dir/<Name>.fmu``.
    names : iterable of str, optional
        Only these FMUs (all that :func:`discover` finds by default).
    src : str or Path, optional
        The ``fmu_src`` folder (see :func:`find_fmu_src`).

    Returns
    -------
    dict
        ``{Name: Path}`` of the FMUs built.

    Raises
    ------
    BuildError
        An unknown name, no FMU source, or a failing build (the message names the FMU).
    """
    scripts = discover(src)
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
        _stage_fdi(stage)
        for name, script in scripts.items():
            built[name] = _build_one(name, script, out_dir, stage)
    if native:
        path = _build_native(out_dir, required=names is not None)
        if path is not None:
            built[NATIVE_NAME] = path
    return built


def _build_native(out_dir, required):
    """``DiagnoserNative.fmu``: the C diagnoser of :mod:`fdi.fmi.codegen` for the default design (the interface
    table's defaults).  Needs cmake and a C compiler; without them it is skipped with a warning unless
    ``required``."""
    if not (shutil.which("cmake") and (shutil.which("cc") or shutil.which("gcc"))):
        if required:
            raise BuildError(f"{NATIVE_NAME} needs cmake and a C compiler on PATH (FMPy compiles it with CMake)")
        warnings.warn(f"{NATIVE_NAME} not built: no cmake or C compiler on PATH", RuntimeWarning, stacklevel=3)
        return None
    return build_native_fmu(spec_from_options(), out_dir)


def ensure_fmus(out_dir="fmus", names=None, src=None):
    """Build the FMUs whose ``.fmu`` is missing or older than their sources or the fdi package.

    Returns
    -------
    dict
        ``{Name: Path}`` of every requested FMU (built now or already up to date).
    """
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
        newest = max(newest_fdi, _newest_mtime([folder]))
        if not fmu.is_file() or fmu.stat().st_mtime < newest:
            stale.append(n)
    if stale:
        build_fmus(out_dir, stale, src)
    return {n: out_dir / f"{n}.fmu" for n in wanted}


