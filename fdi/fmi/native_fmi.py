"""The FMI layer of fdi's native (C, no Python) FMUs, for FMI 2.0 and 3.0: one generated variable table, one C core.

Every native FMU -- ``DiagnoserNative`` (:mod:`fdi.fmi.native`) and the four components of the Python-free system
(:mod:`fdi.fmi.native_system`) -- is its model's C code over the same layer, ``fmu_src/native_fmi/``:

* ``fdi_component.h``: the variable table, generated here (:func:`table_header`) from one row format
  (:func:`variable`): names, value references, types, kinds (input, output, fixed, tunable, design), start values;
* ``fdi_fmu.h`` (what a model sees), ``fdi_fmu_core.h`` (instance, get/set and their checks, modes, FMU state) and
  one API file, ``fmi2Functions.c`` or ``fmi3Functions.c``, which compiles the core into its translation unit.

The model descriptions of both versions are written from the same rows (:func:`model_description`): FMI 2.0's
``ScalarVariable`` elements, or FMI 3.0's ``Float64``/``Int32``/``Boolean``/``String`` ones with an
``instantiationToken`` and ``sources/buildDescription.xml``.  :func:`write_fmu` compiles the binary with FMPy's CMake
project (``binaries/linux64`` or ``binaries/x86_64-linux``) and writes a reproducible archive.
"""

import hashlib
import json
import math
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path
from xml.sax.saxutils import escape as _escape

import fmpy

from .. import __version__
from .._cache import cache_dir
from .archive import generation_time, zip_reproducibly
from .slave import UNITS

__all__ = ["FMI_VERSIONS", "LAYER_DIR", "layer_dir", "layer_files", "variable", "table_header", "model_description",
           "build_description", "binary_path", "for_version", "write_fmu", "compile_binary", "elf_needed",
           "CMAKE_OPTIONS"]

#: The FMI versions of the native FMUs.
FMI_VERSIONS = (2, 3)

#: The C layer (``fmu_src/native_fmi/`` of the source checkout).
LAYER_DIR = Path(__file__).resolve().parents[2] / "fmu_src" / "native_fmi"
_HEADERS = ("fdi_fmu.h", "fdi_fmu_core.h")

_KIND_C = {"input": "FDI_INPUT", "output": "FDI_OUTPUT", "fixed": "FDI_FIXED", "tunable": "FDI_TUNABLE",
           "design": "FDI_DESIGN"}
_TYPE_C = {"Real": "FDI_REAL", "Integer": "FDI_INTEGER", "Boolean": "FDI_BOOLEAN", "String": "FDI_STRING"}
_PREFIX = {"Real": "R", "Integer": "I", "Boolean": "B", "String": "S"}
#: FMI 3.0's element of each FMI 2.0 type.
TYPE3 = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def check_version(fmi, error=ValueError):
    """``fmi`` as 2 or 3, or ``error`` naming it."""
    if isinstance(fmi, bool) or fmi not in FMI_VERSIONS:
        raise error(f"fmi = {fmi!r}; expected 2 or 3 (the FMI version of the native FMU)")
    return int(fmi)


def layer_dir(error=RuntimeError):
    """``fmu_src/native_fmi/`` (``$FDI_FMU_SRC/native_fmi`` first), or ``error`` when it is not there."""
    for cand in (os.environ.get("FDI_FMU_SRC"), LAYER_DIR.parent):
        if cand and all((Path(cand) / "native_fmi" / f).is_file() for f in _HEADERS + ("fmi2Functions.c",)):
            return Path(cand) / "native_fmi"
    raise error(f"the native FMUs' FMI layer ({', '.join(_HEADERS)}, fmi2Functions.c, fmi3Functions.c) is not in "
                f"{LAYER_DIR}; run fdi from its source checkout (scripts/setup_venv.sh installs it editable) or set "
                "FDI_FMU_SRC to its fmu_src folder")


def api_file(fmi):
    return f"fmi{check_version(fmi)}Functions.c"


def layer_files(fmi, error=RuntimeError):
    """``{file name: text}`` of the layer for FMI ``fmi``: the two headers and the version's API file."""
    d = layer_dir(error)
    return {n: (d / n).read_text(encoding="utf-8") for n in _HEADERS + (api_file(fmi),)}


# ---------------------------------------------------------------------------------------------------------
# the variable table

def variable(vr, name, type_, kind, start, description, unit=None, causality=None, variability=None, initial=None,
             start_text=None):
    """One row of a native FMU's table (the format every native FMU's table is generated from).

    ``kind``: input, output, fixed, tunable or design (a fixed parameter that takes its start value only);
    ``start``: the value the FMU holds before initialisation (outputs too); ``start_text``: as written in the model
    description (None: no start attribute, as for outputs); ``causality``, ``variability``, ``initial``: the model
    description's attributes (``variability`` None: not written, FMI's default).
    """
    return {"vr": int(vr), "name": name, "type": type_, "kind": kind, "value": start, "description": description,
            "unit": unit, "causality": causality or ("parameter" if kind in ("fixed", "tunable", "design") else kind),
            "variability": variability, "initial": initial, "start": None if kind == "output" else start,
            "start_text": start_text}


def _c_string(s):
    return json.dumps(s)  # a JSON string is a valid C string literal for these (ASCII, escaped quotes)


def _c_real(v):
    v = float(v)
    return repr(v) if math.isfinite(v) else ("(1e308 * 10)" if v > 0 else "(-1e308 * 10)")


def table_header(model, rows, guid, model_header=None, set_check=False, source=""):
    """``fdi_component.h``: the variable table of a native FMU (``rows`` of :func:`variable`).

    ``model_header``: the header holding the model's hooks when it has no translation unit of its own
    (``FDI_MODEL_HEADER``); ``set_check``: the model checks values when they are set (``fdi_comp_check``)."""
    by = {t: [r for r in rows if r["type"] == t] for t in ("Real", "Integer", "Boolean", "String")}
    nvr = max(r["vr"] for r in rows) + 1
    vr_type = ["-1"] * nvr
    vr_index = ["0"] * nvr
    lines = [f"/* fdi_component.h -- variable table of {model}, generated by fdi {__version__}{source}; do not edit. */",
             "#ifndef FDI_COMPONENT_H", "#define FDI_COMPONENT_H", "",
             f"#define FDI_MODEL_NAME {_c_string(model)}", f"#define FDI_GUID {_c_string(guid)}",
             f"#define FDI_NVR {nvr}", f"#define FDI_VR_TIME {nvr}  /* FMI 3.0: the independent variable time */"]
    if model_header:
        lines.append(f"#define FDI_MODEL_HEADER {_c_string(model_header)}")
    if set_check:
        lines.append("#define FDI_SET_CHECK 1")
    for typ, vs in by.items():
        lines.append(f"#define FDI_N{ {'Real': 'REAL', 'Integer': 'INT', 'Boolean': 'BOOL', 'String': 'STR'}[typ]} "
                     f"{len(vs)}")
    lines.append("")
    for typ, vs in by.items():
        for i, r in enumerate(vs):
            lines.append(f"#define FDI_{_PREFIX[typ]}_{r['name']} {i}")
            vr_type[r["vr"]] = _TYPE_C[typ]
            vr_index[r["vr"]] = str(i)
    lines += ["", "#ifdef FDI_DEFINE_TABLES"]
    start_c = {"Real": _c_real, "Integer": lambda v: str(int(v)), "Boolean": lambda v: "1" if v else "0",
               "String": lambda v: _c_string(str(v))}
    ctype = {"Real": "double", "Integer": "int", "Boolean": "int", "String": "char *const"}
    pad = {"Real": "0.0", "Integer": "0", "Boolean": "0", "String": '""'}
    short = {"Real": "real", "Integer": "int", "Boolean": "bool", "String": "str"}
    for typ, vs in by.items():
        s = short[typ]
        names = [_c_string(r["name"]) for r in vs] + ['""']
        kinds = [_KIND_C[r["kind"]] for r in vs] + ["FDI_OUTPUT"]
        starts = [start_c[typ](r["value"]) for r in vs] + [pad[typ]]
        lines += [f"static const char *const fdi_{s}_name[] = {{{', '.join(names)}}};",
                  f"static const int fdi_{s}_kind[] = {{{', '.join(kinds)}}};",
                  f"static const {ctype[typ]} fdi_{s}_start[] = {{{', '.join(starts)}}};"]
    lines += [f"static const signed char fdi_vr_type[FDI_NVR] = {{{', '.join(vr_type)}}};",
              f"static const int fdi_vr_index[FDI_NVR] = {{{', '.join(vr_index)}}};", "#endif", "", "#endif", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------
# model descriptions

def _xml(s):
    return _escape(str(s), {'"': "&quot;"})


def _attrs(r, fmi):
    a = f'name="{_xml(r["name"])}" valueReference="{r["vr"]}" description="{_xml(r["description"])}" ' \
        f'causality="{r["causality"]}"'
    variability = r["variability"]
    if fmi == 3 and variability is None and r["type"] != "Real":
        variability = "discrete"  # FMI 3.0: only Float64 may be continuous (FMI 2.0 says the same of Real)
    if variability is not None:
        a += f' variability="{variability}"'
    if r["initial"] is not None:
        a += f' initial="{r["initial"]}"'
    return a


def _variables(rows, fmi, units):
    out = []
    for r in rows:
        start = "" if r["start_text"] is None else f' start="{_xml(r["start_text"])}"'
        unit = f' unit="{r["unit"]}"' if r["unit"] else ""
        if r["unit"] and r["unit"] not in units:
            units.append(r["unit"])
        if fmi == 2:
            out.append(f'    <ScalarVariable {_attrs(r, 2)}>\n      <{r["type"]}{start}{unit}/>\n    </ScalarVariable>')
        elif r["type"] == "String" and start:
            out.append(f'    <String {_attrs(r, 3)}>\n      <Start value="{_xml(r["start_text"])}"/>\n    </String>')
        else:
            out.append(f'    <{TYPE3[r["type"]]} {_attrs(r, 3)}{start}{unit}/>')
    return out


def _structure(rows, deps, fmi):
    """ModelStructure: the outputs and their initial dependencies (``deps[name]``: names; absent: all)."""
    index = {r["name"]: i + 1 for i, r in enumerate(rows)}
    vr = {r["name"]: r["vr"] for r in rows}
    outputs = [r for r in rows if r["kind"] == "output"]
    ref = index if fmi == 2 else vr
    lines = []
    for r in outputs:
        d = deps.get(r["name"])
        dep = "" if d is None else f' dependencies="{" ".join(str(k) for k in sorted(ref[n] for n in d))}"'
        lines.append((f'<Unknown index="{index[r["name"]]}"/>', f'<Unknown index="{index[r["name"]]}"{dep}/>')
                     if fmi == 2 else (f'<Output valueReference="{r["vr"]}"/>',
                                       f'<InitialUnknown valueReference="{r["vr"]}"{dep}/>'))
    nl = "\n"
    if fmi == 2:
        return f"""  <ModelStructure>
    <Outputs>
{nl.join('      ' + a for a, _ in lines)}
    </Outputs>
    <InitialUnknowns>
{nl.join('      ' + b for _, b in lines)}
    </InitialUnknowns>
  </ModelStructure>"""
    return "  <ModelStructure>\n" + nl.join(f"    {a}" for a, _ in lines) + nl + nl.join(f"    {b}" for _, b in lines) \
        + "\n  </ModelStructure>"


def model_description(fmi, model, guid, description, tool, rows, deps, sources, categories, step_size, variable_step):
    """``modelDescription.xml`` of a native co-simulation FMU for FMI ``fmi`` (2 or 3).

    ``rows``: :func:`variable` rows in value-reference order; ``deps``: ``{output: [names]}`` of the initial
    dependencies (an output not in it depends on every variable); ``sources``: the C files (FMI 2.0 lists them
    here, FMI 3.0 in ``sources/buildDescription.xml``); ``categories``: ``(name, description)`` of the log
    categories; ``step_size``: the DefaultExperiment's; ``variable_step``: whether any step the model accepts may
    vary.  Get/set/serialise of the state are declared; FMI 3.0: no event mode, no early return, no intermediate
    update."""
    fmi = check_version(fmi)
    units = []
    if fmi == 3:  # FMI 3.0 wants its independent variable declared: time, after the others (as pythonfmu3's FMUs)
        rows = list(rows) + [variable(max(r["vr"] for r in rows) + 1, "time", "Real", "independent", 0.0,
                                      "simulation time", "s", "independent", "continuous")]
    svs = _variables(rows, fmi, units)
    unit_defs = "\n".join(f'    <Unit name="{u}"><BaseUnit' + "".join(f' {k}="{e}"' for k, e in UNITS[u].items())
                          + "/></Unit>" for u in units)
    nl = "\n"
    vstep = "true" if variable_step else "false"
    common = {"modelIdentifier": model, "needsExecutionTool": "false"}
    if fmi == 2:
        root = {"fmiVersion": "2.0", "modelName": model, "guid": guid}
        cs = {**common, "canHandleVariableCommunicationStepSize": vstep, "canInterpolateInputs": "false",
              "canBeInstantiatedOnlyOncePerProcess": "false", "canNotUseMemoryManagementFunctions": "false", "canGetAndSetFMUstate": "true",
              "canSerializeFMUstate": "true", "providesDirectionalDerivative": "false"}
        files = nl.join(f'      <File name="{f}"/>' for f in sources)
        cs_body = f">\n    <SourceFiles>\n{files}\n    </SourceFiles>\n  </CoSimulation>"
        tail = {"variableNamingConvention": "flat", "numberOfEventIndicators": "0"}
    else:
        root = {"fmiVersion": "3.0", "modelName": model, "instantiationToken": guid}
        cs = {**common, "canBeInstantiatedOnlyOncePerProcess": "false", "canGetAndSetFMUState": "true", "canSerializeFMUState": "true",
              "providesDirectionalDerivatives": "false", "providesAdjointDerivatives": "false",
              "providesPerElementDependencies": "false", "canHandleVariableCommunicationStepSize": vstep,
              "maxOutputDerivativeOrder": "0", "providesIntermediateUpdate": "false",
              "mightReturnEarlyFromDoStep": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
              "hasEventMode": "false", "providesEvaluateDiscreteStates": "false"}
        cs_body = "/>"
        tail = {"variableNamingConvention": "flat"}
    root.update({"description": _xml(description), "author": "fdi", "generationTool": f"fdi {__version__} {tool}"})
    if generation_time():
        root["generationDateAndTime"] = generation_time()
    root.update(tail)
    head = nl.join(f'  {k}="{v}"' for k, v in root.items()) + ">"
    cs_xml = "  <CoSimulation\n" + nl.join(f'    {k}="{v}"' for k, v in cs.items()) + cs_body
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
{head}
{cs_xml}
  <UnitDefinitions>
{unit_defs}
  </UnitDefinitions>
  <LogCategories>
{nl.join(f'    <Category name="{n}" description="{_xml(d)}"/>' for n, d in categories)}
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="{step_size}"/>
  <ModelVariables>
{nl.join(svs)}
  </ModelVariables>
{_structure(rows, deps, fmi)}
</fmiModelDescription>
"""


def build_description(model, sources):
    """``sources/buildDescription.xml`` of an FMI 3.0 FMU: one C99 configuration of ``sources``, libm linked."""
    nl = "\n"
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{model}" description="fdi native FMU: ISO C99, link with -lm">
    <SourceFileSet language="C99">
{nl.join(f'      <SourceFile name="{f}"/>' for f in sources)}
    </SourceFileSet>
    <Library name="m"/>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def binary_path(model, fmi):
    """Where the Linux binary of ``model`` is in its FMU: ``binaries/linux64`` (FMI 2.0) or ``binaries/x86_64-linux``
    (FMI 3.0)."""
    return f"binaries/{'linux64' if check_version(fmi) == 2 else 'x86_64-linux'}/{model}.so"


def for_version(text, fmi):
    """A native FMU's FMI 2.0 documentation said of its FMI 3.0 build (function names, folders, versions)."""
    if check_version(fmi) == 2:
        return text
    for old, new in (("fmi2Functions.c", "fmi3Functions.c"), ("FMUstate", "FMUState"), ("FMI 2.0", "FMI 3.0"),
                     ("binaries/linux64", "binaries/x86_64-linux"), ("fmi2Instantiate", "fmi3InstantiateCoSimulation"),
                     ("fmi2SetReal", "fmi3SetFloat64"), ("allocateMemory", "calloc")):
        text = text.replace(old, new)
    return re.sub(r"fmi2([A-Z])", r"fmi3\1", text)


# ---------------------------------------------------------------------------------------------------------
# building

def elf_needed(path):
    """The ``DT_NEEDED`` libraries of a 64-bit little-endian ELF shared object (what it links at run time)."""
    data = Path(path).read_bytes()
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError(f"{path} is not a 64-bit little-endian ELF file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    out = []
    for sh in sections:
        if sh[1] != 6:  # SHT_DYNAMIC
            continue
        strtab = sections[sh[6]]
        for off in range(sh[4], sh[4] + sh[5], 16):
            tag, val = struct.unpack_from("<qQ", data, off)
            if tag == 0:
                break
            if tag == 1:  # DT_NEEDED
                start = strtab[4] + val
                out.append(data[start:data.index(b"\0", start)].decode())
    return out


#: CMake options of every native FMU's build (DiagnoserNative and the native system's components): ISO C99 (no GNU
#: extensions), FMPy's all warnings (-Wall -Wextra -Wpedantic) as errors, no floating-point contraction (the
#: rounding of numpy's separate multiply and add), libm only.
CMAKE_OPTIONS = {"CMAKE_C_STANDARD:STRING": "99", "CMAKE_C_STANDARD_REQUIRED:BOOL": "ON",
                 "CMAKE_C_EXTENSIONS:BOOL": "OFF", "CMAKE_COMPILE_WARNING_AS_ERROR:BOOL": "ON"}
if fmpy.system != "windows":
    CMAKE_OPTIONS["CMAKE_C_FLAGS:STRING"] = "-ffp-contract=off"
    CMAKE_OPTIONS["CMAKE_C_STANDARD_LIBRARIES:STRING"] = "-lm"

_BUILD_SCRIPT = """
import json, sys
from fmpy.build import build_platform_binary
build_platform_binary(unzipdir=sys.argv[1], build_dir=sys.argv[2], all_warnings=True,
                      cmake_options=json.loads(sys.argv[3]))
"""


def compile_binary(model, unzipdir, build_dir, error=RuntimeError):
    """Compile the platform binary of the native FMU ``model`` extracted in ``unzipdir`` with FMPy's CMake project
    (its bundled FMI 2.0 and 3.0 headers, :data:`CMAKE_OPTIONS`); raises ``error`` with CMake's output when it fails.

    FMPy's build runs in a child interpreter so that CMake's output is captured
    (and shown only when the build fails).  The binaries are kept in ``cache_dir("native")``
    (``~/.cache/fdi/native``) under a digest of everything the compile reads (:func:`build_key`): the same
    sources compiled once per machine, not once per folder or design export (a CMake configuration and compile
    costs about 2 s a binary).  ``FDI_BUILD_CACHE=0`` compiles every time.
    """
    if shutil.which("cmake") is None:
        raise error(f"compiling {model} needs cmake (FMPy's build uses it); none on PATH")
    unzipdir = Path(unzipdir)
    key = build_key(unzipdir) if os.environ.get("FDI_BUILD_CACHE", "1").strip() != "0" else None
    kept = cache_dir("native") / key if key else None
    if kept is not None and (kept / "complete").is_file():
        for f in sorted((kept / "binaries").rglob("*")):
            if f.is_file():
                target = unzipdir / f.relative_to(kept)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f, target)
        return
    build_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-c", _BUILD_SCRIPT, str(unzipdir), str(build_dir), json.dumps(CMAKE_OPTIONS)]
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False)
    if res.returncode:
        raise error(f"compiling {model} with fmpy.build.build_platform_binary failed (exit "
                    f"{res.returncode}):\n{res.stdout[-4000:]}")
    if kept is not None:
        _keep_binaries(unzipdir, kept)


def _tool_stamp(name):
    path = shutil.which(name)
    return f"{path}:{os.path.getmtime(path)}" if path else ""


def build_key(unzipdir):
    """The digest of what compiling a native FMU reads: its ``modelDescription.xml`` and ``sources/``, the CMake
    options, FMPy's version (its CMake project and FMI headers), and the compiler and CMake found (path and
    modification time)."""
    h = hashlib.sha256()
    unzipdir = Path(unzipdir)
    files = [unzipdir / "modelDescription.xml"] + sorted(p for p in (unzipdir / "sources").rglob("*") if p.is_file())
    for f in files:
        data = f.read_bytes()
        h.update(f"{f.relative_to(unzipdir).as_posix()}\0{len(data)}\0".encode() + data)
    h.update(json.dumps([CMAKE_OPTIONS, fmpy.__version__, sys.platform, _tool_stamp("cc"), _tool_stamp("gcc"),
                         _tool_stamp("cmake"), os.environ.get("CC", "")], sort_keys=True).encode())
    return h.hexdigest()[:32]


def _keep_binaries(unzipdir, kept):
    """Copy ``unzipdir/binaries`` to ``kept`` whole or not at all (a folder renamed into place)."""
    try:
        kept.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=kept.parent, prefix=f".{kept.name}."))
        shutil.copytree(unzipdir / "binaries", tmp / "binaries")
        (tmp / "complete").write_text("")
        try:
            os.replace(tmp, kept)
        except OSError:   # another process kept it first
            shutil.rmtree(tmp, ignore_errors=True)
    except OSError:
        pass


def write_fmu(fmu, model, files, fmi, compile=True, error=RuntimeError, keep_build=None, documentation=None):
    """Write the native FMU ``fmu`` of ``model`` from ``files`` (``{path in the FMU: text}``), compiling its binary
    unless not ``compile``; ``documentation(needed)``, if given, rewrites ``documentation/index.html`` with the
    binary's ``DT_NEEDED`` libraries.  The archive is reproducible (fixed order, times, permissions)."""
    with tempfile.TemporaryDirectory(prefix="fdi-native-") as tmp:
        root = Path(tmp) / "fmu"
        for name, text in files.items():
            p = root / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text, encoding="utf-8")
        if compile:
            compile_binary(model, root, Path(keep_build) if keep_build else Path(tmp) / "build", error)
            binary = root / binary_path(model, fmi)
            if documentation is not None and binary.is_file():
                (root / "documentation" / "index.html").write_text(documentation(elf_needed(binary)), encoding="utf-8")
        return zip_reproducibly(fmu, {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
                                      if p.is_file()})
