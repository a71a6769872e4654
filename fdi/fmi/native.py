"""The native diagnoser FMU: the C library of :mod:`fdi.fmi.codegen` in an FMI 2.0 co-simulation wrapper.

The FMU (model name ``DiagnoserNative``) has the variables of the pythonfmu
``Diagnoser`` (docs/theory.md §6); its binary is compiled with FMPy's CMake
tooling and its sources are shipped in ``sources/``.  No Python is needed to run it.
:func:`build_native_fmu` writes it, :func:`native_fmu_for` finds or builds the
one of a design.
"""

import hashlib
import html
import json
import shutil
import struct
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import replace
from pathlib import Path

import fmpy
import numpy as np

from .. import __version__
from ..model import INPUT_NAMES, STATE_NAMES, OperatingPoint
from .archive import generation_time, zip_reproducibly
from .codegen import (
    FMU_PREFIX,
    NATIVE_MODEL_NAME,
    PARAM_NAMES,
    CodegenError,
    c_literal,
    design_comment,
    escape,
    generate_library,
    template_dir,
)
from .slave import ROBOT_PARAMETERS, STATE_DESCRIPTIONS, UNITS, unit_of

__all__ = ["build_native_fmu", "native_fmu_for", "native_guid", "fmu_sources", "elf_needed", "documentation",
           "compile_binary", "CMAKE_OPTIONS"]

# kinds of the FMU's variables, as in fdi_diag_fmu.h
_KINDS = {"input": 0, "output": 1, "design": 2, "free": 3, "tunable": 4}


def _fmu_variables(spec):
    """The FMU's variables: (name, type, kind, start, description), in value-reference order."""
    if (spec.ng, spec.ny, spec.nu, spec.nx) != (3, 6, 3, 6):
        raise CodegenError(f"the native FMU has the Diagnoser interface (3 generators, 6 measured states, 3 "
                           f"torques); this design has {spec.ng} generators, {spec.ny} outputs, {spec.nu} inputs "
                           f"and {spec.nx} states: use the C library (fdi codegen) instead")
    body = spec.body_frame
    if spec.params is None or (not body and (spec.point is None or spec.u0 is None)):
        raise CodegenError("the native FMU exposes the operating point and robot parameters; this design does "
                           "not record them (a design file without 'operating_point', 'u0' or 'params')")
    poles = [np.asarray(p, dtype=complex) for p in spec.poles]
    if len(poles) != 3 or any(p.size != 4 for p in poles) or any(np.any(p.imag != 0) for p in poles) or \
            any(not np.allclose(np.sort(p.real), np.sort(poles[0].real), rtol=1e-12, atol=0) for p in poles):
        raise CodegenError("the native FMU exposes one set of four real poles pole1..pole4 shared by the three "
                           f"generators; this design has {[np.round(p, 6).tolist() for p in poles]}")
    if body:  # no design point: op_* are unused, with the pythonfmu Diagnoser's defaults (the paper's point)
        paper = OperatingPoint.paper()
        pt, u0, equilibrium, op_kind = paper.as_dict(), list(paper.tau), False, "free"
    else:
        pt, u0 = spec.point, spec.u0
        equilibrium = pt.get("tau") is None
        op_kind = "design"
    x0 = dict(zip(STATE_NAMES, spec.x0))
    v = [(n, "Real", "input", x0[n], f"measured {STATE_DESCRIPTIONS[n]}") for n in STATE_NAMES]
    v += [(n, "Real", "input", u0[j], f"torque commanded to wheel {j + 1} [N.m]")
          for j, n in enumerate(INPUT_NAMES)]
    v += [(f"r{i}", "Real", "output", 0.0, f"norm ||rbar_{i}|| of the moving-averaged residual of generator {i} "
           "(mixed units of the measured outputs) [-]") for i in (1, 2, 3)]
    v += [("op_phi", "Real", op_kind, pt["phi"], "design point: heading [rad]"),
          ("op_VX", "Real", op_kind, pt["vx"], "design point: velocity along X [m/s]"),
          ("op_VY", "Real", op_kind, pt["vy"], "design point: velocity along Y [m/s]")]
    v += [(f"op_tau{j + 1}", "Real", "free" if equilibrium or body else "design", u0[j],
           f"design point: torque of wheel {j + 1} (unused if op_equilibrium) [N.m]") for j in range(3)]
    v += [(n, "Real", "design", spec.params[n], f"design model: {ROBOT_PARAMETERS[n]}") for n in PARAM_NAMES]
    v += [(f"pole{j + 1}", "Real", "design", float(p), f"eigenvalue {j + 1} of every generator's F [1/s]")
          for j, p in enumerate(poles[0].real)]
    v += [("window", "Real", "design", spec.window, f"moving-average window ({spec.nw} samples) [s]"),
          ("threshold", "Real", "tunable", spec.threshold, "threshold on ||rbar_i|| (tunable) [-]"),
          ("h", "Real", "design", spec.h, "sample time the filters are discretised at; must equal the "
           "communication step [s]")]
    v += [(f"{n}0", "Real", "free", x0[n], f"initial estimate of the {STATE_DESCRIPTIONS[n]}") for n in STATE_NAMES]
    reals = v
    bools = [("op_equilibrium", "Boolean", op_kind, equilibrium,
              "true: design torques from the equilibrium at op_phi, op_VX, op_VY instead of op_tau1..3 [-]")]
    bools += [(f"fault{i}", "Boolean", "output", False, f"actuator {i} fault isolated: ||rbar_{i}|| exceeded the "
               "threshold (latched) [-]") for i in (1, 2, 3)]
    bools.append(("fault_detected", "Boolean", "output", False, "any of fault1..fault3 [-]"))
    # last, so that the value references of the others stay those of the first native FMUs
    bools.append(("decoupled", "Boolean", "design", body, "true: the body-frame bank of fdi.decoupling, exact at "
                  "every heading and speed (op_* unused); false: the bank designed at the design point op_* [-]"))
    return reals, bools


_BOOL_VR0 = 100


def _fmu_header(spec, guid, reals, bools):
    names = [r[0] for r in reals]
    bnames = [b[0] for b in bools]
    kind_c = {k: f"FDI_FMU_{k.upper()}" for k in _KINDS}
    lines = ["/* fdi_diag_fmu.h -- variable table of the " + NATIVE_MODEL_NAME + " FMU, generated by fdi codegen "
             f"(fdi {__version__}); do not edit. */",
             "#ifndef FDI_DIAG_FMU_H", "#define FDI_DIAG_FMU_H", "",
             f'#define FDI_FMU_MODEL_NAME "{NATIVE_MODEL_NAME}"', f'#define FDI_FMU_GUID "{guid}"',
             f"#define FDI_FMU_NREAL {len(reals)}", f"#define FDI_FMU_NBOOL {len(bools)}",
             f"#define FDI_FMU_BOOL_VR0 {_BOOL_VR0}",
             f"#define FDI_FMU_VR_Y0 {names.index('X')}", f"#define FDI_FMU_VR_U0 {names.index('tau1')}",
             f"#define FDI_FMU_VR_R0 {names.index('r1')}", f"#define FDI_FMU_VR_THRESHOLD {names.index('threshold')}",
             f"#define FDI_FMU_VR_H {names.index('h')}", f"#define FDI_FMU_VR_X0 {names.index('X0')}",
             f"#define FDI_FMU_BI_FLAG0 {bnames.index('fault1')}",
             f"#define FDI_FMU_BI_DETECTED {bnames.index('fault_detected')}", "",
             "enum { " + ", ".join(f"{kind_c[k]} = {n}" for k, n in _KINDS.items()) + " };", "",
             "static const char *const fdi_fmu_real_name[FDI_FMU_NREAL] = {"
             + ", ".join(json.dumps(r[0]) for r in reals) + "};",
             "static const int fdi_fmu_real_kind[FDI_FMU_NREAL] = {" + ", ".join(kind_c[r[2]] for r in reals) + "};",
             "static const double fdi_fmu_real_start[FDI_FMU_NREAL] = {" + ", ".join(c_literal(r[3]) for r in reals) + "};",
             "static const char *const fdi_fmu_bool_name[FDI_FMU_NBOOL] = {"
             + ", ".join(json.dumps(b[0]) for b in bools) + "};",
             "static const int fdi_fmu_bool_kind[FDI_FMU_NBOOL] = {" + ", ".join(kind_c[b[2]] for b in bools) + "};",
             "static const fmi2Boolean fdi_fmu_bool_start[FDI_FMU_NBOOL] = {"
             + ", ".join("fmi2True" if b[3] else "fmi2False" for b in bools) + "};", "", "#endif", ""]
    return "\n".join(lines)


def _model_description(spec, guid, reals, bools, source_files):
    attrs = {"input": 'causality="input" variability="continuous"',
             # sampled data: the residuals change only at communication points (FMI 2.0 convention)
             "output": 'causality="output" variability="discrete" initial="calculated"',
             "design": 'causality="parameter" variability="fixed" initial="exact"',
             "free": 'causality="parameter" variability="fixed" initial="exact"',
             "tunable": 'causality="parameter" variability="tunable" initial="exact"'}
    battrs = {"design": 'causality="parameter" variability="fixed" initial="exact"',
              "free": 'causality="parameter" variability="fixed" initial="exact"',
              "output": 'causality="output" variability="discrete" initial="calculated"'}
    sv, outputs, units = [], [], []
    rows = [(vr, v, attrs, c_literal(v[3])) for vr, v in enumerate(reals)] + \
        [(_BOOL_VR0 + j, v, battrs, "true" if v[3] else "false") for j, v in enumerate(bools)]
    for vr, (name, typ, kind, _start, desc), table, start in rows:
        st = "" if kind == "output" else f' start="{start}"'
        unit = unit_of(desc) if typ == "Real" else None
        if unit:
            st += f' unit="{unit}"'
            units += [unit] if unit not in units else []
        sv.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" description="{escape(desc)}" '
                  f'{table[kind]}>\n      <{typ}{st}/>\n    </ScalarVariable>')
        if kind == "output":
            outputs.append(len(sv))
    desc = (f"Native (C, no Python) residual-generator bank ({spec.scheme} scheme): {spec.source}; h = {spec.h:g} s, "
            f"window {spec.window:g} s, threshold {spec.threshold:g}. Design parameters are fixed at generation time.")
    return model_description_xml(
        NATIVE_MODEL_NAME, guid, desc, "codegen", sv, outputs,
        [f'<Unknown index="{i}" dependencies=""/>' for i in outputs],
        units, source_files, [("logStatusError", "errors: refused values, non-finite inputs, wrong step"),
                              ("logAll", "calls")], c_literal(spec.h), variable_step=False)


def model_description_xml(model, guid, description, tool, variables, outputs, initial, units, sources, categories,
                          step_size, variable_step):
    """The ``modelDescription.xml`` of a native (C) co-simulation FMU of fdi: ``variables`` the ScalarVariable
    elements in value-reference order, ``outputs`` their 1-based indices, ``initial`` the InitialUnknowns'
    ``<Unknown .../>`` elements, ``units`` the unit names used, ``sources`` the C files, ``categories``
    ``(name, description)`` of the log categories, ``step_size`` the DefaultExperiment's, ``variable_step``
    whether any whole multiple of it is a communication step.  Get/set/serialize of the state are declared."""
    unit_defs = "\n".join(f'    <Unit name="{u}"><BaseUnit' + "".join(f' {k}="{e}"' for k, e in UNITS[u].items())
                          + "/></Unit>" for u in units)
    gen_time = f'\n  generationDateAndTime="{generation_time()}"' if generation_time() else ""
    nl = "\n"
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="{model}"
  guid="{guid}"
  description="{escape(description)}"
  author="fdi"
  generationTool="fdi {__version__} {tool}"{gen_time}
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="{model}"
    needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="{'true' if variable_step else 'false'}"
    canInterpolateInputs="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
{nl.join(f'      <File name="{f}"/>' for f in sources)}
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
{unit_defs}
  </UnitDefinitions>
  <LogCategories>
{nl.join(f'    <Category name="{n}" description="{escape(d)}"/>' for n, d in categories)}
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="{step_size}"/>
  <ModelVariables>
{nl.join(variables)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{nl.join(f'      <Unknown index="{i}"/>' for i in outputs)}
    </Outputs>
    <InitialUnknowns>
{nl.join('      ' + u for u in initial)}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def native_guid(spec):
    """The GUID of the native FMU for ``spec``: a hash of what it computes (matrices, variables, wrapper),
    not of where the design came from, so equal designs give equal GUIDs."""
    reals, bools = _fmu_variables(spec)
    lib = generate_library(replace(spec, source="-"), FMU_PREFIX)
    wrapper = (template_dir() / "fmi2Functions.c").read_text()
    digest = hashlib.sha256("".join(lib.values()).encode() + wrapper.encode()
                            + repr([(r[0], r[2], c_literal(r[3])) for r in reals + bools]).encode()).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "fdi-native-diagnoser:" + digest)) + "}"


def native_fmu_for(spec, folder):
    """A native FMU for ``spec`` in ``folder``: ``DiagnoserNative.fmu`` or a ``DiagnoserNative-<id>.fmu``
    built earlier when one has this design's GUID, else a new ``DiagnoserNative-<id>.fmu``."""
    guid = native_guid(spec)
    folder = Path(folder)
    for cand in [folder / f"{NATIVE_MODEL_NAME}.fmu", *sorted(folder.glob(f"{NATIVE_MODEL_NAME}-*.fmu"))]:
        try:
            with zipfile.ZipFile(cand) as z:
                if f'guid="{guid}"' in z.read("modelDescription.xml").decode("utf-8", "replace"):
                    return cand
        except (OSError, KeyError, zipfile.BadZipFile):
            continue
    return build_native_fmu(spec, folder / f"{NATIVE_MODEL_NAME}-{guid[1:9]}.fmu")


def fmu_sources(spec):
    """The files of the native FMU except its binary: ``{path inside the FMU: text}``."""
    reals, bools = _fmu_variables(spec)
    lib = generate_library(spec, FMU_PREFIX)
    wrapper = (template_dir() / "fmi2Functions.c").read_text()
    guid = native_guid(spec)
    header = _fmu_header(spec, guid, reals, bools)
    c_files = [f"{FMU_PREFIX}.c", "fmi2Functions.c"]
    files = {f"sources/{n}": t for n, t in lib.items()}
    files["sources/fmi2Functions.c"] = wrapper
    files["sources/fdi_diag_fmu.h"] = header
    files["modelDescription.xml"] = _model_description(spec, guid, reals, bools, c_files)
    files["documentation/index.html"] = documentation(spec, reals, bools)
    return files


_KIND_TEXT = {"input": ("input", "continuous"), "output": ("output", "discrete"),
              "design": ("parameter", "fixed: the design's value only"), "free": ("parameter", "fixed"),
              "tunable": ("parameter", "tunable")}


def documentation(spec, reals=None, bools=None, needed=None):
    """``documentation/index.html``: the design, the variables, the step convention, the FMU state and what the
    FMU needs at run time (``needed``: the binary's DT_NEEDED libraries, :func:`elf_needed`)."""
    if reals is None:
        reals, bools = _fmu_variables(spec)
    rows = []
    for name, typ, kind, start, desc in reals + bools:
        causality, variability = _KIND_TEXT[kind]
        unit = (unit_of(desc) or "") if typ == "Real" else ""
        st = "" if kind == "output" else (c_literal(start) if typ == "Real" else str(bool(start)).lower())
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in (
            name, causality, variability, typ, unit, st, desc)) + "</tr>")
    libm = "sqrt, cos and sin" if spec.body_frame else "sqrt"
    libs = ", ".join(f"<code>{html.escape(n)}</code>" for n in needed) if needed else \
        "<code>libm.so.6</code> and <code>libc.so.6</code> on Linux"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{NATIVE_MODEL_NAME} (fdi native FMU)</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left;vertical-align:top}}</style></head><body>
<h1>{NATIVE_MODEL_NAME}</h1>
<p><b>The residual-generator bank of fdi in C ({html.escape(spec.scheme)} scheme): measured state and commanded torques
in, residual norms and latched flags out.</b> Generated by fdi {html.escape(__version__)} (fdi codegen).</p>
<pre>{escape(design_comment(spec, ""))}</pre>
<h2>Variables</h2>
<table><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th>
<th>description</th></tr>
{chr(10).join(rows)}
</table>
<p>The design parameters are fixed when the FMU is generated: setting one to another value than its start value is
refused (fmi2Error, with the reason in the log); the threshold is tunable, the initial estimate X0..Vphi0 free.</p>
<h2>Step convention</h2>
<p>fmi2DoStep(t, h) reads the inputs (the values at t), completes the previous sample (the filters advance with the
measurement evaluated at t - h and the torques read now: in the robot's loop, where the Diagnoser steps before the
Supervisor, the command computed from that measurement), then evaluates y(t) and outputs the residual norms and flags
at t; the first step advances nothing. fmi2DoStep(t, n h) takes the n samples t, t + h, ..., t + (n - 1) h that way
with the inputs held, and outputs those of the last. Any other step size is fmi2Error with the reason in the log
(h = {c_literal(spec.h)} s).</p>
<h2>FMU state</h2>
<p>fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate and the serialisation functions save and restore the whole
instance (the filters, moving-average buffers, latches, the previous measurement, every variable); a serialised state
is read back only by an FMU with this GUID.</p>
<h2>Errors</h2>
<p>A NaN or Inf input is refused by fmi2SetReal (fmi2Error); the instance then stays in its error state until
fmi2Reset. Errors are logged through the FMI logger whether or not logging is on.</p>
<h2>What it needs at run time</h2>
<p>Nothing but the C library and the math library: no Python, no other library. The binary
(<code>binaries/linux64/{NATIVE_MODEL_NAME}.so</code>) needs {libs}, calls {libm} of libm and
<code>memcpy</code>, <code>memcmp</code>, <code>memset</code>, <code>strcmp</code>, <code>strncpy</code>,
<code>snprintf</code>, <code>vsnprintf</code> and <code>strtod</code> of libc, and allocates memory only through the host's <code>allocateMemory</code>. For another
platform, compile <code>sources/</code> (fdi_diag.c, fmi2Functions.c) as a shared library named
{NATIVE_MODEL_NAME} with the FMI 2.0 headers on the include path and link with -lm, or run
<code>fmpy compile {NATIVE_MODEL_NAME}.fmu</code>.</p>
</body></html>
"""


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


def build_native_fmu(spec, out, compile=True, keep_build=None):
    """Build the native diagnoser FMU ``DiagnoserNative.fmu`` for ``spec``.

    Parameters
    ----------
    spec : NativeSpec
    out : path-like
        Folder to write ``DiagnoserNative.fmu`` into, or the ``.fmu`` path itself.
    compile : bool
        Compile the platform binary (with FMPy's CMake project and its FMI
        headers, all warnings on, warnings as errors); otherwise a source-only FMU.
    keep_build : path-like, optional
        Keep the CMake build folder here (default: a temporary folder).

    Returns
    -------
    pathlib.Path
        The written FMU.

    Raises
    ------
    CodegenError
        The design does not fit the Diagnoser interface, or compiling failed
        (the message carries the compiler output).
    """
    out = Path(out)
    fmu = out if out.suffix == ".fmu" else out / f"{NATIVE_MODEL_NAME}.fmu"
    files = fmu_sources(spec)
    with tempfile.TemporaryDirectory(prefix="fdi-native-") as tmp:
        root = Path(tmp) / "fmu"
        for name, text in files.items():
            p = root / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        if compile:
            compile_binary(NATIVE_MODEL_NAME, root, Path(keep_build) if keep_build else Path(tmp) / "build")
            binary = root / "binaries" / "linux64" / f"{NATIVE_MODEL_NAME}.so"
            if binary.is_file():
                (root / "documentation" / "index.html").write_text(documentation(spec, needed=elf_needed(binary)))
        zip_reproducibly(fmu, {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
                               if p.is_file()})
    return fmu


_BUILD_SCRIPT = """
import json, sys
from fmpy.build import build_platform_binary
build_platform_binary(unzipdir=sys.argv[1], build_dir=sys.argv[2], all_warnings=True,
                      cmake_options=json.loads(sys.argv[3]))
"""


def compile_binary(model, unzipdir, build_dir, error=CodegenError):
    """Compile the platform binary of the native FMU ``model`` extracted in ``unzipdir`` with FMPy's CMake project
    (its bundled FMI 2.0 headers, :data:`CMAKE_OPTIONS`); raises ``error`` with CMake's output when it fails.

    FMPy's build runs in a child interpreter so that CMake's output is captured
    (and shown only when the build fails).
    """
    if shutil.which("cmake") is None:
        raise error(f"compiling {model} needs cmake (FMPy's build uses it); none on PATH")
    build_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-c", _BUILD_SCRIPT, str(unzipdir), str(build_dir), json.dumps(CMAKE_OPTIONS)]
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False)
    if res.returncode:
        raise error(f"compiling {model} with fmpy.build.build_platform_binary failed (exit "
                    f"{res.returncode}):\n{res.stdout[-4000:]}")


