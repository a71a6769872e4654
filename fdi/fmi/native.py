"""The native diagnoser FMU: the C library of :mod:`fdi.fmi.codegen` in an FMI 2.0 co-simulation wrapper.

The FMU (model name ``DiagnoserNative``) has the variables of the pythonfmu
``Diagnoser`` (docs/theory.md §6); its binary is compiled with FMPy's CMake
tooling and its sources are shipped in ``sources/``.  No Python is needed to run it.
:func:`build_native_fmu` writes it, :func:`native_fmu_for` finds or builds the
one of a design.
"""

import hashlib
import json
import shutil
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

__all__ = ["build_native_fmu", "native_fmu_for", "native_guid", "fmu_sources"]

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
    files = "\n".join(f'      <File name="{f}"/>' for f in source_files)
    unit_defs = "\n".join(f'    <Unit name="{u}"><BaseUnit' + "".join(f' {k}="{e}"' for k, e in UNITS[u].items())
                          + "/></Unit>" for u in units)
    unknowns = "\n".join(f'      <Unknown index="{i}"/>' for i in outputs)
    initial = "\n".join(f'      <Unknown index="{i}" dependencies=""/>' for i in outputs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="{NATIVE_MODEL_NAME}"
  guid="{guid}"
  description="{escape(desc)}"
  generationTool="fdi {__version__} codegen"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="{NATIVE_MODEL_NAME}"
    canHandleVariableCommunicationStepSize="false"
    canInterpolateInputs="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="false"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
{files}
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
{unit_defs}
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="errors: refused values, non-finite inputs, wrong step"/>
    <Category name="logAll" description="calls"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="{c_literal(spec.h)}"/>
  <ModelVariables>
{chr(10).join(sv)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{unknowns}
    </Outputs>
    <InitialUnknowns>
{initial}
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
    files["documentation/index.html"] = (
        "<html><body><h1>" + NATIVE_MODEL_NAME + "</h1><pre>" + escape(design_comment(spec, "")) +
        "</pre><p>Generated by fdi codegen. Build from sources/: compile fdi_diag.c and fmi2Functions.c "
        "as a shared library named " + NATIVE_MODEL_NAME + " with the FMI 2.0 headers on the include path, "
        "link with -lm.</p></body></html>\n")
    return files


def _cmake_options():
    opts = {"CMAKE_C_STANDARD:STRING": "99", "CMAKE_COMPILE_WARNING_AS_ERROR:BOOL": "ON"}
    if fmpy.system != "windows":
        # no FMA contraction: the same rounding as numpy's separate multiply and add
        opts["CMAKE_C_FLAGS:STRING"] = "-ffp-contract=off"
        opts["CMAKE_C_STANDARD_LIBRARIES:STRING"] = "-lm"
    return opts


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
            _compile(root, Path(keep_build) if keep_build else Path(tmp) / "build")
        fmu.parent.mkdir(parents=True, exist_ok=True)
        part = fmu.with_suffix(".fmu.part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(root.rglob("*")):
                if p.is_file():
                    z.write(p, p.relative_to(root).as_posix())
        part.replace(fmu)
    return fmu


_BUILD_SCRIPT = """
import json, sys
from fmpy.build import build_platform_binary
build_platform_binary(unzipdir=sys.argv[1], build_dir=sys.argv[2], all_warnings=True,
                      cmake_options=json.loads(sys.argv[3]))
"""


def _compile(unzipdir, build_dir):
    """Compile the platform binary with FMPy's CMake project (its bundled FMI 2.0 headers).

    FMPy's build runs in a child interpreter so that CMake's output is captured
    (and shown only when the build fails).
    """
    if shutil.which("cmake") is None:
        raise CodegenError("compiling the native FMU needs cmake (FMPy's build uses it); none on PATH")
    build_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-c", _BUILD_SCRIPT, str(unzipdir), str(build_dir), json.dumps(_cmake_options())]
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False)
    if res.returncode:
        raise CodegenError(f"compiling {NATIVE_MODEL_NAME} with fmpy.build.build_platform_binary failed (exit "
                           f"{res.returncode}):\n{res.stdout[-4000:]}")


