"""The FMI 3.0 side of ``fdi build --fmi 3``: each FMU of ``fmu_src/`` built with pythonfmu3 from its one script.

:func:`pythonfmu3_build` gives :func:`fdi.fmi.build.build_fmus` what pythonfmu3's
``FmuBuilder`` makes of an FMU, in the form the FMI 2.0 build has (the files, the FMI 2.0
slave, its module, the manifest), so the rest (requirements probe, manifest, documentation,
GUID, reproducible archive) is the same code.  The archive holds:

* ``resources/<Name>_fmi3.py``: the script pythonfmu3's binary imports, the same few lines for
  every FMU (:data:`ENTRY`): ``<Name> = bundle.fmi3_entry("<Name>")``; not ``<Name>.py``, the
  module name of the FMI 2.0 FMU's script, so that both versions run in one process (each binary
  imports its script once per process and keeps it in ``sys.modules`` under that name);
* ``resources/slave2/<Name>.py``: the FMU's script from ``fmu_src/``, unchanged, and
  ``resources/pythonfmu/``: pythonfmu 0.7's pure Python classes it is written with; the
  adapter :mod:`fdi.fmi.slave3` (in the bundled ``resources/fdi``) runs it;
* ``resources/pythonfmu3/``: pythonfmu3's Python files, bundled by its builder; the builder
  here mends ``np.reshape(newshape=)`` there (numpy 2.4 removed the keyword);
* ``binaries/x86_64-linux/<Name>.so``: :data:`SHIM` (``fdi/fmi/fmi3shim.c``, compiled with the
  machine's C compiler), which loads pythonfmu3's library from ``binaries/x86_64-linux/pythonfmu3/``
  and mends what that one does wrong in C (libpython, start and stop time, a reused state), with
  ``resources/fdi_libpython.txt`` naming the building Python's libpython; without a C compiler
  pythonfmu3's library is the binary itself (and those three stay as in pythonfmu3, with a warning);
* a model description post-processed as for FMI 2.0: units, start values in full
  precision, ``InitialUnknown`` dependencies, the capability flags (pythonfmu3 0.3.4 writes
  ``canHandleVariableCommunicationStepSize`` as the value of its last common option), an
  ``instantiationToken`` derived from the content and no build time.
"""

import re
import shutil
import subprocess
import sys
import sysconfig
import warnings
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pythonfmu
import pythonfmu3
from pythonfmu3 import FmuBuilder as FmuBuilder3

from .archive import generation_time

__all__ = ["pythonfmu3_build", "fix_model_description3", "ENTRY", "ENTRY_SCRIPT", "BINARY", "REAL_BINARY", "SHIM",
           "FMU_OPTIONS3", "compile_shim", "libpython"]

#: Where pythonfmu3 puts the Linux binary in the FMU.
BINARY = "binaries/x86_64-linux/{name}.so"

#: Where the build puts pythonfmu3's own library when the shim is in front of it.
REAL_BINARY = "binaries/x86_64-linux/pythonfmu3/{name}.so"

#: The C layer in front of pythonfmu3's Linux library (fdi/fmi/fmi3shim.c).
SHIM = Path(__file__).with_name("fmi3shim.c")

#: Model options of every fdi FMI 3.0 FMU.
FMU_OPTIONS3 = {"canHandleVariableCommunicationStepSize": False, "canGetAndSetFMUState": True,
                "canSerializeFMUState": True}

#: The script of an FMI 3.0 FMU, in resources/.
ENTRY_SCRIPT = "{name}_fmi3.py"

#: resources/<Name>_fmi3.py of every FMI 3.0 FMU.
ENTRY = '''"""{name}: FMI 3.0 co-simulation FMU of fdi, built by pythonfmu3 from fmu_src/{name}/{name}.py.

pythonfmu3's binary imports this module and calls {name} (below) at every instantiation: it runs the FMU's
FMI 2.0 script, slave2/{name}.py, through the bundled fdi's adapter fdi/fmi/slave3.py (docs/fmus.md, FMI 3.0).
"""

try:  # in an FMU: fdi/fmi/bundle.py of its resources/
    from _fdi_fmu_loader import load as _load_bundle
except ModuleNotFoundError:
    _load_bundle = None
bundle = _load_bundle() if _load_bundle else None
if bundle is None:  # the builder: the fdi that builds it
    from fdi.fmi import bundle

{name} = bundle.fmi3_entry("{name}")

# pythonfmu3 (its builder and its binary) finds the class to call by the pattern of this line:
_PATTERN = """
class {name}(Fmi3Slave):
"""
'''

_NEWSHAPE = re.compile(rb"np\.reshape\(v, newshape=")


def _python_files(package, dest):
    dest.mkdir(parents=True, exist_ok=True)
    for f in sorted(Path(package.__file__).parent.glob("*.py")):
        shutil.copyfile(f, dest / f.name)


def pythonfmu3_build(name, script, stage):
    """pythonfmu3's build of one FMU from its FMI 2.0 ``script``: ``{path in the archive: bytes}``."""
    work = stage / f"fmi3-{name}"
    work.mkdir()
    entry = work / ENTRY_SCRIPT.format(name=name)
    entry.write_text(ENTRY.format(name=name), encoding="utf-8")
    (work / "slave2").mkdir()
    shutil.copyfile(script, work / "slave2" / f"{name}.py")
    _python_files(pythonfmu, work / "pythonfmu")
    saved_path = list(sys.path)
    try:
        built = Path(FmuBuilder3.build_FMU(entry, dest=work / "out", project_files=[
            stage / "fdi", work / "slave2", work / "pythonfmu"], **FMU_OPTIONS3))
    finally:
        sys.path[:] = saved_path
    with zipfile.ZipFile(built) as z:
        files = {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}
    for n in [n for n in files if n.startswith("resources/pythonfmu3/")]:
        files[n] = _NEWSHAPE.sub(b"np.reshape(v, ", files[n])
    shim = compile_shim(stage)
    if shim is not None:
        files[REAL_BINARY.format(name=name)] = files.pop(BINARY.format(name=name))
        files[BINARY.format(name=name)] = shim
        files["sources/fdi/fmi3shim.c"] = SHIM.read_bytes()
        files["resources/fdi_libpython.txt"] = ("\n".join(libpython()) + "\n").encode()
    return files


def libpython():
    """``(soname, path)`` of the building Python's shared libpython (empty strings for a static build)."""
    soname = sysconfig.get_config_var("INSTSONAME") or ""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not soname:
        return "", ""
    return soname, str(Path(sysconfig.get_config_var("LIBDIR") or "") / soname)


def compile_shim(stage):
    """:data:`SHIM` compiled (once per build, in ``stage``) for x86_64 Linux: its bytes, or None without a C
    compiler (with a warning)."""
    out = stage / "fmi3shim.so"
    if out.is_file():
        return out.read_bytes()
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None or sys.platform != "linux":
        warnings.warn("no C compiler: the FMI 3.0 FMUs run pythonfmu3's library alone (a C host must load libpython, "
                      "the stop time is unknown, a reused FMU state is leaked; docs/fmus.md)", RuntimeWarning,
                      stacklevel=3)
        return None
    proc = subprocess.run([cc, "-O2", "-fPIC", "-shared", "-o", str(out), str(SHIM), "-ldl"], capture_output=True,
                          text=True, check=False)
    if proc.returncode:
        raise RuntimeError(f"compiling {SHIM.name} failed: {proc.stderr.strip()}")
    return out.read_bytes()


def _index(root):
    return {v.get("name"): v for v in root.find("ModelVariables")}


def fix_model_description3(xml_bytes, rows, deps, unit_element, token=""):
    """pythonfmu3's model description made complete (see the module docstring); ``rows``: fdi.fmi.build's
    ``_variables`` of the FMI 2.0 slave, ``deps``: its ``initial_dependencies``."""
    root = ET.fromstring(xml_bytes)
    root.set("instantiationToken", token)
    root.set("variableNamingConvention", "flat")
    root.attrib.pop("generationDateAndTime", None)
    if generation_time():
        root.set("generationDateAndTime", generation_time())
    cs = root.find("CoSimulation")
    for k, v in FMU_OPTIONS3.items():
        cs.set(k, str(v).lower())
    variables = _index(root)
    units = []
    for r in rows:
        el = variables[r["name"]]
        if r["type"] != "Real":
            continue
        if r["unit"]:
            el.set("unit", r["unit"])
            if r["unit"] not in units:
                units.append(r["unit"])
        if el.get("start") is not None:
            el.set("start", repr(float(r["start"])))
    for el in variables.values():
        if el.get("causality") == "independent":
            el.set("unit", "s")
            if "s" not in units:
                units.append("s")
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    if units:
        ud = ET.Element("UnitDefinitions")
        for u in units:
            ud.append(unit_element(u))
        root.insert(list(root).index(cs) + 1, ud)
    structure = root.find("ModelStructure")
    for old in structure.findall("InitialUnknown"):
        structure.remove(old)
    vr = {n: el.get("valueReference") for n, el in variables.items()}
    for r in rows:
        if r["causality"] != "output":
            continue
        attrib = {"valueReference": str(r["vr"])}
        if r["name"] in deps:
            attrib["dependencies"] = " ".join(sorted((vr[d] for d in deps[r["name"]]), key=int))
        ET.SubElement(structure, "InitialUnknown", attrib)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def documentation3(text, name):
    """The FMI 2.0 documentation page of ``name`` (fdi.fmi.build) said of its FMI 3.0 build."""
    text = re.sub(r"fmi2([A-Z])", r"fmi3\1", text)
    for old, new in (("fmi3Instantiate", "fmi3InstantiateCoSimulation"), ("FMUstate", "FMUState"),
                     ("binaries/linux64</code>, <code>binaries/win64", "binaries/x86_64-linux</code>, <code>"
                      "binaries/x86_64-windows"),
                     (f"from pythonfmu {pythonfmu.__version__})", f"from pythonfmu3 {pythonfmu3.__version__})"),
                     ("pythonfmu 0.7's binary has no way", "the binary has no way"),
                     ("FMI 2.0 co-simulation.</p>", f"FMI 3.0 co-simulation, built by pythonfmu3 "
                      f"{pythonfmu3.__version__} from the FMI 2.0 script <code>resources/slave2/{name}.py</code> "
                      "(fdi/fmi/slave3.py runs it; docs/fmus.md, FMI 3.0). pythonfmu3 passes no start or stop time "
                      "to Python: the start time is taken from the first fmi3DoStep, the stop time is unknown.</p>")):
        text = text.replace(old, new)
    return text


def versions():
    """``(pythonfmu3 version, pythonfmu version)`` the FMI 3.0 FMUs are built with."""
    return pythonfmu3.__version__, pythonfmu.__version__
