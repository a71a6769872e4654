"""The native diagnoser FMU: the C library of :mod:`fdi.fmi.codegen` over the FMI layer of :mod:`fdi.fmi.native_fmi`.

The FMU (model name ``DiagnoserNative``), FMI 2.0 or 3.0, has the variables of the pythonfmu
``Diagnoser`` (docs/theory.md §6); its binary is compiled with FMPy's CMake
tooling and its sources are shipped in ``sources/``.  No Python is needed to run it.
:func:`build_native_fmu` writes it, :func:`native_fmu_for` finds or builds the
one of a design.
"""

import hashlib
import html
import uuid
import zipfile
from dataclasses import replace
from pathlib import Path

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
from .native_fmi import (
    CMAKE_OPTIONS,
    api_file,
    build_description,
    check_version,
    compile_binary,
    elf_needed,
    for_version,
    layer_files,
    model_description,
    table_header,
    variable,
    write_fmu,
)
from .slave import ROBOT_PARAMETERS, SIZE_BOOLEANS, SIZE_REALS, STATE_DESCRIPTIONS, unit_of

#: The diagnoser's hooks over the FMI layer (fmu_src/native/), compiled in the layer's translation unit.
MODEL_HEADER = "fdi_diag_fmu.h"

__all__ = ["build_native_fmu", "native_fmu_for", "native_guid", "fmu_sources", "fmu_rows", "elf_needed",
           "documentation", "compile_binary", "CMAKE_OPTIONS", "MODEL_HEADER"]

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
    # the fault sizes after every earlier Real and Boolean, so that their value references stay
    v += [(name, "Real", "output", 1.0 if name.endswith("_high") else 0.0, desc) for name, desc in SIZE_REALS]
    reals = v
    bools = [("op_equilibrium", "Boolean", op_kind, equilibrium,
              "true: design torques from the equilibrium at op_phi, op_VX, op_VY instead of op_tau1..3 [-]")]
    bools += [(f"fault{i}", "Boolean", "output", False, f"actuator {i} fault isolated: ||rbar_{i}|| exceeded the "
               "threshold (latched) [-]") for i in (1, 2, 3)]
    bools.append(("fault_detected", "Boolean", "output", False, "any of fault1..fault3 [-]"))
    # last, so that the value references of the others stay those of the first native FMUs
    bools.append(("decoupled", "Boolean", "design", body, "true: the body-frame bank of fdi.decoupling, exact at "
                  "every heading and speed (op_* unused); false: the bank designed at the design point op_* [-]"))
    bools += [(name, "Boolean", "output", False, desc) for name, desc in SIZE_BOOLEANS]
    return reals, bools


_BOOL_VR0 = 100

# the model description's attributes of each kind (the pythonfmu Diagnoser's; outputs are sampled data: they change
# only at communication points)
_ATTRS = {"input": ("input", "continuous", None), "output": ("output", "discrete", "calculated"),
          "design": ("parameter", "fixed", "exact"), "free": ("parameter", "fixed", "exact"),
          "tunable": ("parameter", "tunable", "exact")}


def fmu_rows(spec):
    """The native diagnoser's variable table as rows of :func:`fdi.fmi.native_fmi.variable` (Reals from value
    reference 0, Booleans from 100)."""
    reals, bools = _fmu_variables(spec)
    rows = []
    for vr0, group in ((0, reals), (_BOOL_VR0, bools)):
        for j, (name, typ, kind, start, desc) in enumerate(group):
            causality, variability, initial = _ATTRS[kind]
            text = (c_literal(start) if typ == "Real" else "true" if start else "false") if kind != "output" else None
            rows.append(variable(vr0 + j, name, typ, "fixed" if kind == "free" else kind, start, desc,
                                 unit_of(desc) if typ == "Real" else None, causality, variability, initial, text))
    return rows


def _fmu_header(guid, rows):
    names = [r["name"] for r in rows if r["type"] == "Real"]
    block = names[names.index("X"):names.index("X") + 9]
    if block != list(STATE_NAMES) + list(INPUT_NAMES):
        raise CodegenError(f"the native FMU reads [y; u] as one block of Reals; its table has {block}")
    return table_header(NATIVE_MODEL_NAME, rows, guid, model_header=MODEL_HEADER, set_check=True,
                        source=" (fdi codegen)")


def _model_description(spec, guid, rows, source_files, fmi):
    desc = (f"Native (C, no Python) residual-generator bank ({spec.scheme} scheme): {spec.source}; h = {spec.h:g} s, "
            f"window {spec.window:g} s, threshold {spec.threshold:g}. Design parameters are fixed at generation time.")
    deps = {r["name"]: [] for r in rows if r["kind"] == "output"}
    return model_description(
        fmi, NATIVE_MODEL_NAME, guid, desc, "codegen", rows, deps, source_files,
        [("logStatusError", "errors: refused values, non-finite inputs, wrong step"),
         ("logAll", "calls")] + ([("logStatusDiscard", "steps not taken: non-finite inputs")] if fmi == 3 else []),
        c_literal(spec.h), variable_step=False)


def _layer(fmi):
    """The C files of the native diagnoser besides the library: the layer of :mod:`fdi.fmi.native_fmi` for FMI
    ``fmi`` and the diagnoser's hooks."""
    files = layer_files(fmi, CodegenError)
    files[MODEL_HEADER] = (template_dir() / MODEL_HEADER).read_text()
    return files


def native_guid(spec, fmi=2):
    """The GUID (FMI 3.0: instantiation token) of the native FMU for ``spec``: a hash of what it computes (matrices,
    variables, the C layer of FMI ``fmi``), not of where the design came from, so equal designs give equal GUIDs."""
    fmi = check_version(fmi, CodegenError)
    reals, bools = _fmu_variables(spec)
    lib = generate_library(replace(spec, source="-"), FMU_PREFIX)
    layer = "".join(t for _, t in sorted(_layer(fmi).items()))
    digest = hashlib.sha256("".join(lib.values()).encode() + layer.encode()
                            + repr([(r[0], r[2], c_literal(r[3])) for r in reals + bools]).encode()).hexdigest()
    tag = "fdi-native-diagnoser:" if fmi == 2 else "fdi-native-diagnoser-fmi3:"
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, tag + digest)) + "}"


def native_fmu_for(spec, folder, fmi=2):
    """A native FMU (FMI ``fmi``) for ``spec`` in ``folder``: ``DiagnoserNative.fmu`` or a
    ``DiagnoserNative-<id>.fmu`` built earlier when one has this design's GUID, else a new
    ``DiagnoserNative-<id>.fmu``."""
    guid = native_guid(spec, fmi)
    attr = "guid" if fmi == 2 else "instantiationToken"
    folder = Path(folder)
    for cand in [folder / f"{NATIVE_MODEL_NAME}.fmu", *sorted(folder.glob(f"{NATIVE_MODEL_NAME}-*.fmu"))]:
        try:
            with zipfile.ZipFile(cand) as z:
                if f'{attr}="{guid}"' in z.read("modelDescription.xml").decode("utf-8", "replace"):
                    return cand
        except (OSError, KeyError, zipfile.BadZipFile):
            continue
    return build_native_fmu(spec, folder / f"{NATIVE_MODEL_NAME}-{guid[1:9]}.fmu", fmi=fmi)


def fmu_sources(spec, fmi=2):
    """The files of the native FMU (FMI ``fmi``) except its binary: ``{path inside the FMU: text}``."""
    fmi = check_version(fmi, CodegenError)
    rows = fmu_rows(spec)
    lib = generate_library(spec, FMU_PREFIX)
    guid = native_guid(spec, fmi)
    c_files = [f"{FMU_PREFIX}.c", api_file(fmi)]
    files = {f"sources/{n}": t for n, t in lib.items()}
    files.update({f"sources/{n}": t for n, t in _layer(fmi).items()})
    files["sources/fdi_component.h"] = _fmu_header(guid, rows)
    files["modelDescription.xml"] = _model_description(spec, guid, rows, c_files, fmi)
    if fmi == 3:
        files["sources/buildDescription.xml"] = build_description(NATIVE_MODEL_NAME, c_files)
    files["documentation/index.html"] = documentation(spec, fmi=fmi)
    return files


_KIND_TEXT = {"input": ("input", "continuous"), "output": ("output", "discrete"),
              "design": ("parameter", "fixed: the design's value only"), "free": ("parameter", "fixed"),
              "tunable": ("parameter", "tunable")}


def documentation(spec, reals=None, bools=None, needed=None, fmi=2):
    """``documentation/index.html``: the design, the variables, the step convention, the FMU state and what the
    FMU needs at run time (``needed``: the binary's DT_NEEDED libraries, :func:`elf_needed`), for FMI ``fmi``."""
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
    return for_version(f"""<!DOCTYPE html>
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
<h2>Fault sizes</h2>
<p>After each sample's evaluation the raw residuals and the command of the sample before go into ring buffers (3 s
of onset search before the latch, twice, and the 1 s after it); at each of 10 window ends spread over the 1 s after
a wheel's latch its fault is sized from what is buffered then, as fdi.severity.OnlineSeverity does: rho_i (the lost
fraction of its torque), rho_i_low and rho_i_high (the 95 % interval) hold the latest estimate, sized_i whether the
wheel carried enough torque for it (interval within +-0.15). Before the first estimate, and when the estimate has
no value (no torque after the onset, or no noise to scale the interval), they are 0, 0, 1 and false.</p>
<h2>FMU state</h2>
<p>fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate and the serialisation functions save and restore the whole
instance (the filters, moving-average buffers, latches, the fault sizes' buffers and estimates, the previous
measurement, every variable); a serialised state
is read back only by an FMU with this GUID.</p>
<h2>Errors</h2>
<p>{_NAN_TEXT[fmi]} Errors are logged through the FMI logger whether or not logging is on.</p>
<h2>What it needs at run time</h2>
<p>Nothing but the C library and the math library: no Python, no other library. The binary
(<code>binaries/linux64/{NATIVE_MODEL_NAME}.so</code>) needs {libs}, calls {libm}, floor and fmod of libm
and <code>memcpy</code>, <code>memcmp</code>, <code>memset</code>, <code>strcmp</code>, <code>strncpy</code>,
<code>strcpy</code>, <code>strcat</code>, <code>strpbrk</code>, <code>snprintf</code>, <code>vsnprintf</code> and
<code>strtod</code> of libc, and allocates memory only through the host's <code>allocateMemory</code>. For another
platform, compile <code>sources/</code> (fdi_diag.c and fmi2Functions.c, which compiles the FMI layer's
headers and fdi_diag_fmu.h with it) as a shared library named
{NATIVE_MODEL_NAME} with the FMI 2.0 headers on the include path and link with -lm, or run
<code>fmpy compile {NATIVE_MODEL_NAME}.fmu</code>.</p>
</body></html>
""", fmi)


_NAN_TEXT = {2: "A NaN or Inf input is refused by fmi2SetReal (fmi2Error); the instance then stays in its error state "
                "until fmi2Reset.",
             3: "A NaN or Inf input makes fmi3DoStep return fmi3Discard with the input, its value and the time in the "
                "log; the step is not taken and the outputs keep their values (a parameter that is not finite is "
                "refused when it is set)."}


def build_native_fmu(spec, out, compile=True, keep_build=None, fmi=2):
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
    fmi : {2, 3}
        The FMI version (the same C library and layer, :mod:`fdi.fmi.native_fmi`).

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
    fmi = check_version(fmi, CodegenError)
    out = Path(out)
    fmu = out if out.suffix == ".fmu" else out / f"{NATIVE_MODEL_NAME}.fmu"
    return write_fmu(fmu, NATIVE_MODEL_NAME, fmu_sources(spec, fmi), fmi, compile, CodegenError, keep_build,
                     lambda needed: documentation(spec, needed=needed, fmi=fmi))
