"""The Python-free robot system: the plant, fault injection, sensor noise and supervisor as native C FMUs.

Four co-simulation FMUs (FMI 2.0, or 3.0 with ``fmi=3``: the same C over the one FMI layer of
:mod:`fdi.fmi.native_fmi`), ``RobotPlantNative``, ``FaultInjectionNative``, ``SensorNoiseNative`` and
``SupervisorNative``, built from the C sources in ``fmu_src/native_system/`` with FMPy's CMake tooling, with
the variables (names, value references, types, causalities, variabilities, units, start values,
descriptions, initial dependencies) of the pythonfmu FMUs they replace, read from those slaves when the
FMUs are generated.  With :mod:`fdi.fmi.native`'s ``DiagnoserNative`` they make the robot's SSP system of
:mod:`fdi.fmi.ssp` with no Python at run time (:func:`native_robot_system`, :func:`build_native_system`,
``fdi build --native``).  docs/native_system.md has the semantics, the noise stream and the measurements.

Entry points
------------
:func:`build_component` (one FMU), :func:`build_native_system` (the four, ``DiagnoserNative`` and the
``.ssp``), :func:`ensure_native_system` (only what is missing or stale), :func:`to_native` /
:func:`native_robot_system` (the SSP system with the native FMUs as component sources),
:func:`native_replacements` (``CoSimulation(replace=...)`` for a scenario), :func:`check_scenario` (what the
native system cannot run), :func:`numpy_normals` (the noise stream in pure Python, for checks).

The noise stream is numpy's ``default_rng(seed).normal`` bit for bit (SeedSequence, PCG64, the 256-layer
ziggurat).  The ziggurat's three tables are numpy's: they are read, when a SensorNoiseNative FMU is
generated, from the static library numpy installs for C extensions (``numpy/random/lib/libnpyrandom.a``,
an ELF archive on Linux), checked (sizes, the known entries, and a stream of draws against numpy's own),
and written into the FMU's sources (``fdi_ziggurat.h``); the FMU then needs no numpy.
"""

import hashlib
import html
import importlib.util
import math
import struct
import sys
import uuid
from dataclasses import replace as _replace
from pathlib import Path

import numpy as np
from pythonfmu import Boolean, Integer, Real, String

from .. import __version__
from ..exceptions import FDIError
from .build import ensure_fmus, find_fmu_src
from .codegen import NATIVE_MODEL_NAME, spec_from_options, spec_from_scenario
from .native import build_native_fmu, native_fmu_for
from .native_fmi import (
    CMAKE_OPTIONS,
    build_description,
    check_version,
    for_version,
    layer_dir,
    layer_files,
    model_description,
    table_header,
    variable,
    write_fmu,
)
from .slave import (
    ON_FAULT_PARAMETER,
    SUPERVISOR_ACTION_INTEGERS,
    SUPERVISOR_FAULT_BOOLEANS,
    SUPERVISOR_FAULT_REALS,
    unit_of,
)
from .ssp import Component, pack_ssp, robot_system

__all__ = ["NativeSystemError", "NATIVE_COMPONENTS", "SYSTEM_FMUS", "NATIVE_SSP", "SOURCE_DIR", "source_dir",
           "component_variables", "component_sources", "build_component", "build_native_system",
           "ensure_native_system", "to_native", "native_robot_system", "native_replacements", "check_scenario",
           "numpy_ziggurat_tables", "numpy_normals", "CMAKE_OPTIONS"]

#: System component -> model name of its native FMU (the Diagnoser's is fdi.fmi.codegen.NATIVE_MODEL_NAME).
NATIVE_COMPONENTS = {"RobotPlant": "RobotPlantNative", "FaultInjection": "FaultInjectionNative",
                     "SensorNoise": "SensorNoiseNative", "Supervisor": "SupervisorNative"}
#: System component -> FMU file of the Python-free system.
SYSTEM_FMUS = {**{c: f"{m}.fmu" for c, m in NATIVE_COMPONENTS.items()}, "Diagnoser": "DiagnoserNative.fmu"}
#: The archive ``fdi build --native`` packs next to the FMUs.
NATIVE_SSP = "fdi-robot-native.ssp"

#: The C sources (``fmu_src/native_system/`` of the source checkout).
SOURCE_DIR = Path(__file__).resolve().parents[2] / "fmu_src" / "native_system"

#: Common sources of every component, and the extra ones each needs.
_COMMON = ("fdi_sys.h", "fdi_model.c")
_EXTRA = {"RobotPlant": (), "FaultInjection": (), "SensorNoise": ("fdi_rng.c",),
          "Supervisor": ("fdi_traj.c", "fdi_accom.c")}

def _names(pairs):
    return tuple(n for n, _ in pairs)


#: What the C code of each component uses: {type: names}; groups of names must be consecutive Reals.
_STATES = ("X", "Y", "phi", "VX", "VY", "Vphi")
_TAUS = ("tau1", "tau2", "tau3")
_PARAMS = ("Rw", "M", "R", "Io", "IQ", "beta", "K")
_EXPECTED = {
    "RobotPlant": {"Real": (_TAUS, _STATES, tuple(n + "0" for n in _STATES), _PARAMS)},
    "FaultInjection": {"Real": (tuple(n + "_cmd" for n in _TAUS), _TAUS, ("fault_time1", "fault_time2",
                                "fault_time3"), ("severity1", "severity2", "severity3"))},
    "SensorNoise": {"Real": (tuple(n + "_true" for n in _STATES), _STATES, ("variance",),
                             tuple(n + "_fault_time" for n in _STATES), tuple(n + "_fault_size" for n in _STATES)),
                    "Integer": (("seed",), tuple(n + "_fault" for n in _STATES))},
    "Supervisor": {"Real": (_STATES, _TAUS, tuple(n + "_ref" for n in _TAUS), ("stop_delay",), ("tau_max",),
                            ("wn",), ("zeta",), _PARAMS, _names(SUPERVISOR_FAULT_REALS)),
                   "Boolean": (("fault_detected",), ("stopped",), ("stop",), _names(SUPERVISOR_FAULT_BOOLEANS[:3]),
                               _names(SUPERVISOR_FAULT_BOOLEANS[3:])),
                   "Integer": (_names(SUPERVISOR_ACTION_INTEGERS),),
                   "String": (("trajectory",), ("stop_mode",), (ON_FAULT_PARAMETER[0],))},
}

#: Variables a component implements when its pythonfmu FMU has them (the FMI layer, fdi_fmu_core.h: the sample time
#: h, with doStep(t, n h) taking n samples, inputs held; without it one sample of the communication step).
_OPTIONAL = {("h", "Real")}



class NativeSystemError(FDIError, RuntimeError):
    """A native component cannot be generated or built, or a scenario the native system cannot run."""


def source_dir():
    """The C sources, ``fmu_src/native_system/`` (raises :class:`NativeSystemError` if absent)."""
    if not (SOURCE_DIR / "fdi_model.c").is_file():
        raise NativeSystemError(f"the native system's C sources are not in {SOURCE_DIR}; build from a source "
                                "checkout (scripts/setup_venv.sh installs it editable)")
    return SOURCE_DIR


# ---------------------------------------------------------------------------------------------------------
# the variables, from the pythonfmu slaves

def _load_slave(component):
    """Instantiate the pythonfmu slave of ``component`` (as pythonfmu's builder does); sys.path restored."""
    script = find_fmu_src() / component / f"{component}.py"
    if not script.is_file():
        raise NativeSystemError(f"the pythonfmu source of {component} ({script}) is missing; the native FMU takes "
                                "its variables from it")
    modname = f"_fdi_native_{component}"
    saved = list(sys.path)
    try:
        spec = importlib.util.spec_from_file_location(modname, script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        slave = getattr(module, component)(instance_name="fdi-native", resources=str(script.parent))
        return module, slave, script
    finally:
        sys.path[:] = saved
        sys.modules.pop(modname, None)


def component_variables(component):
    """The variables of ``component``'s pythonfmu FMU, the native FMU's table.

    Returns
    -------
    variables : list of dict
        In value-reference order: ``vr, name, type, causality, variability`` (None: continuous),
        ``kind`` (input, output, fixed, tunable), ``start`` (None for outputs), ``value`` (what the FMU holds
        before initialisation, outputs included), ``unit``, ``description``.
    dependencies : dict
        ``{output: [variables]}``, the slave's ``initial_dependencies``.
    doc : str
        The slave script's docstring.
    """
    if component not in NATIVE_COMPONENTS:
        raise NativeSystemError(f"no native component {component!r}; expected one of {', '.join(NATIVE_COMPONENTS)}")
    module, slave, script = _load_slave(component)
    kinds = {Real: "Real", Integer: "Integer", Boolean: "Boolean", String: "String"}
    rows = []
    for vr, v in sorted(slave.vars.items()):
        typ = next(k for t, k in kinds.items() if isinstance(v, t))
        causality = v.causality.name
        variability = None if v.variability is None else v.variability.name
        if causality in ("input", "output"):
            kind = causality
        elif causality == "parameter" and variability in ("fixed", "tunable"):
            kind = variability
        else:
            raise NativeSystemError(f"{script}: variable {v.name!r} has causality {causality} and variability "
                                    f"{variability}; the native FMUs have inputs, outputs and fixed or tunable "
                                    "parameters only")
        value = v.getter()
        rows.append({"vr": int(vr), "name": v.name, "type": typ, "causality": causality, "variability": variability,
                     "kind": kind, "start": value if kind != "output" else None, "value": value,
                     "unit": unit_of(v.description) if typ == "Real" else None, "description": v.description})
    deps = dict(getattr(slave, "initial_dependencies", {}))
    _check_variables(component, rows, script)
    return rows, deps, (module.__doc__ or "").strip()


def _check_variables(component, rows, script):
    expected = _EXPECTED[component]
    want = {(n, t) for t, groups in expected.items() for g in groups for n in g}
    have = {(r["name"], r["type"]) for r in rows} - _OPTIONAL
    native = NATIVE_COMPONENTS[component]
    if have != want:
        extra = sorted(have - want)
        missing = sorted(want - have)
        raise NativeSystemError(f"{script} has the variables {', '.join(f'{n} ({t})' for n, t in extra) or '(none)'} "
                                f"that {native} does not implement and lacks "
                                f"{', '.join(f'{n} ({t})' for n, t in missing) or '(none)'} that it needs; update "
                                f"fmu_src/native_system/{native}.c and fdi/fmi/native_system.py together with it")
    for typ, groups in expected.items():
        index = {r["name"]: i for i, r in enumerate(x for x in rows if x["type"] == typ)}
        for g in groups:
            if [index[n] for n in g] != list(range(index[g[0]], index[g[0]] + len(g))):
                raise NativeSystemError(f"{script}: the {typ} variables {', '.join(g)} are not consecutive; "
                                        f"{native}.c reads them as one block")


# ---------------------------------------------------------------------------------------------------------
# numpy's ziggurat tables

#: numpy's ziggurat_nor_r and ziggurat_nor_inv_r (distributions.c).
ZIGGURAT_R = 3.6541528853610087963519472518
ZIGGURAT_INV_R = 0.27366123732975827203338247596


def _ar_members(data):
    if data[:8] != b"!<arch>\n":
        raise ValueError("not an ar archive")
    pos = 8
    while pos + 60 <= len(data):
        header = data[pos:pos + 60]
        size = int(header[48:58].decode().strip())
        yield data[pos + 60:pos + 60 + size]
        pos += 60 + size + (size & 1)


def _elf_symbols(obj, wanted):
    """``{name: bytes}`` of the symbols in ``wanted`` defined in an ELF relocatable object."""
    if obj[:4] != b"\x7fELF" or obj[4] != 2:
        return {}
    end = "<" if obj[5] == 1 else ">"
    shoff, = struct.unpack_from(end + "Q", obj, 0x28)
    shentsize, shnum = struct.unpack_from(end + "HH", obj, 0x3A)
    sections = [struct.unpack_from(end + "IIQQQQIIQQ", obj, shoff + i * shentsize) for i in range(shnum)]
    out = {}
    for sh in sections:
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        strtab = sections[sh[6]]
        names = obj[strtab[4]:strtab[4] + strtab[5]]
        for k in range(sh[5] // 24):
            st_name, _info, _other, shndx, value, size = struct.unpack_from(end + "IBBHQQ", obj, sh[4] + 24 * k)
            name = names[st_name:names.index(b"\0", st_name)].decode("ascii", "replace")
            if name in wanted and 0 < shndx < len(sections) and sections[shndx][1] != 8:  # not SHT_NOBITS
                off = sections[shndx][4] + value
                out[name] = obj[off:off + size]
    return out


def numpy_ziggurat_tables():
    """numpy's ziggurat tables ``ki`` (uint64), ``wi``, ``fi`` (float64), 256 entries each, from the static library
    numpy ships for C extensions (``numpy/random/lib/libnpyrandom.a``), checked against numpy's own stream.

    Raises
    ------
    NativeSystemError
        The library is missing, is not an ELF archive (this reader knows Linux's format), or its tables do not
        reproduce numpy's normal draws.
    """
    lib = Path(np.__file__).parent / "random" / "lib" / "libnpyrandom.a"
    why = None
    tables = {}
    try:
        for member in _ar_members(lib.read_bytes()):
            tables.update(_elf_symbols(member, {"ki_double", "wi_double", "fi_double"}))
    except (OSError, ValueError, struct.error, IndexError) as exc:
        why = f"{type(exc).__name__}: {exc}"
    if why is None and set(tables) != {"ki_double", "wi_double", "fi_double"}:
        why = f"found {sorted(tables) or 'none'} of ki_double, wi_double, fi_double"
    if why is None and any(len(v) != 2048 for v in tables.values()):
        why = "the tables do not have 256 entries of 8 bytes"
    if why is not None:
        raise NativeSystemError(f"cannot read numpy's ziggurat tables from {lib} ({why}); SensorNoiseNative needs "
                                f"them to draw numpy's normal stream in C (numpy {np.__version__}; the reader "
                                "knows ELF archives, i.e. Linux)")
    ki = np.frombuffer(tables["ki_double"], dtype="<u8").copy()
    wi = np.frombuffer(tables["wi_double"], dtype="<f8").copy()
    fi = np.frombuffer(tables["fi_double"], dtype="<f8").copy()
    if not (fi[0] == 1.0 and ki[1] == 0 and wi[255] * 2.0 ** 52 == ZIGGURAT_R and np.all(np.diff(fi) < 0)):
        raise NativeSystemError(f"numpy's ziggurat tables in {lib} are not the 256-layer normal ziggurat this "
                                "generator knows (fi[0] = 1, ki[1] = 0, wi[255] = r / 2^52, fi decreasing)")
    for seed in (0, 7):
        ref = np.random.default_rng(seed).normal(0.0, 1.0, 4000)
        if not np.array_equal(numpy_normals(seed, 4000, (ki, wi, fi)), ref):
            raise NativeSystemError(f"numpy {np.__version__}'s normal stream is not SeedSequence + PCG64 + the "
                                    "ziggurat this generator reproduces; SensorNoiseNative cannot be generated")
    return ki, wi, fi


_M32, _M64, _M128 = (1 << 32) - 1, (1 << 64) - 1, (1 << 128) - 1
_PCG_MULT = (2549297995355413924 << 64) + 4865540595714422341


def _seed_state(seed):
    """numpy.random.SeedSequence(seed).generate_state(4, uint64) for 0 <= seed < 2^32."""
    hc = 0x43B0D7E5

    def hashmix(v):
        nonlocal hc
        v = (v ^ hc) & _M32
        hc = (hc * 0x931E8875) & _M32
        v = (v * hc) & _M32
        return v ^ (v >> 16)

    def mix(x, y):
        r = (0xCA01F9DD * x - 0x4973F715 * y) & _M32
        return r ^ (r >> 16)

    pool = [hashmix(seed if i == 0 else 0) for i in range(4)]
    for i in range(4):
        for j in range(4):
            if i != j:
                pool[j] = mix(pool[j], hashmix(pool[i]))
    hb, words = 0x8B51F9DD, []
    for i in range(8):
        d = (pool[i % 4] ^ hb) & _M32
        hb = (hb * 0x58F38DED) & _M32
        d = (d * hb) & _M32
        words.append(d ^ (d >> 16))
    return [words[2 * i] | (words[2 * i + 1] << 32) for i in range(4)]


def numpy_normals(seed, n, tables=None):
    """The first ``n`` draws of ``numpy.random.default_rng(seed).normal(0, 1)`` computed in pure Python with the
    algorithm of ``fdi_rng.c`` (SeedSequence, PCG64 XSL-RR, numpy's ziggurat): the reference of the C code."""
    ki, wi, fi = numpy_ziggurat_tables() if tables is None else tables
    ki, wi, fi = [int(v) for v in ki], [float(v) for v in wi], [float(v) for v in fi]
    if not 0 <= int(seed) < 2 ** 32:
        raise NativeSystemError(f"seed must be in [0, 2^32); got {seed}")
    v = _seed_state(int(seed))
    inc = (((v[2] << 64) | v[3]) << 1 | 1) & _M128
    state = (inc) & _M128  # state = 0, then one step: 0 * mult + inc
    state = (state + ((v[0] << 64) | v[1])) & _M128
    state = (state * _PCG_MULT + inc) & _M128

    def next64():
        nonlocal state
        state = (state * _PCG_MULT + inc) & _M128
        hi, lo = state >> 64, state & _M64
        x, rot = hi ^ lo, hi >> 58
        return ((x >> rot) | (x << ((64 - rot) & 63))) & _M64

    def uniform():
        return (next64() >> 11) * (1.0 / 9007199254740992.0)

    out = np.empty(int(n))
    for k in range(int(n)):
        while True:
            r = next64()
            idx = r & 0xFF
            r >>= 8
            rabs = (r >> 1) & 0x000FFFFFFFFFFFFF
            x = rabs * wi[idx]
            if r & 1:
                x = -x
            if rabs < ki[idx]:
                break
            if idx == 0:
                while True:
                    xx = -ZIGGURAT_INV_R * math.log1p(-uniform())
                    yy = -math.log1p(-uniform())
                    if yy + yy > xx * xx:
                        x = -(ZIGGURAT_R + xx) if (rabs >> 8) & 1 else ZIGGURAT_R + xx
                        break
                break
            if (fi[idx - 1] - fi[idx]) * uniform() + fi[idx] < math.exp(-0.5 * x * x):
                break
        out[k] = x
    return out


def _ziggurat_header():
    ki, wi, fi = numpy_ziggurat_tables()

    def rows(vals, fmt):
        items = [fmt(v) for v in vals]
        return ",\n".join("    " + ", ".join(items[i:i + 4]) for i in range(0, len(items), 4))
    return "\n".join([
        f"/* fdi_ziggurat.h -- numpy {np.__version__}'s 256-layer ziggurat for the standard normal (numpy/random,",
        " * distributions.c: ki_double, wi_double, fi_double), read from the numpy this FMU was generated with.",
        " * numpy is Copyright (c) 2005-2025, NumPy Developers, under the BSD 3-Clause license. Do not edit. */",
        "#ifndef FDI_ZIGGURAT_H", "#define FDI_ZIGGURAT_H", "", "#include <stdint.h>", "",
        f"#define FDI_ZIG_R {ZIGGURAT_R!r}", f"#define FDI_ZIG_INV_R {ZIGGURAT_INV_R!r}", "",
        "static const uint64_t fdi_zig_ki[256] = {", rows(ki, lambda v: f"0x{int(v):016X}ULL"), "};", "",
        "static const double fdi_zig_wi[256] = {", rows(wi, lambda v: repr(float(v))), "};", "",
        "static const double fdi_zig_fi[256] = {", rows(fi, lambda v: repr(float(v))), "};", "", "#endif", ""])


# ---------------------------------------------------------------------------------------------------------
# the FMU's files

def _start_xml(r):
    v = r["start"]
    if r["type"] == "Real":
        return repr(float(v))
    if r["type"] == "Boolean":
        return "true" if v else "false"
    return str(int(v)) if r["type"] == "Integer" else str(v)


def _rows(rows):
    """The component's variables as rows of the native FMUs' table (:func:`fdi.fmi.native_fmi.variable`)."""
    return [variable(r["vr"], r["name"], r["type"], r["kind"], r["value"], r["description"], r["unit"],
                     r["causality"], r["variability"], None, None if r["start"] is None else _start_xml(r))
            for r in rows]


def _model_description(component, rows, deps, guid, sources, doc, fmi):
    title = doc.splitlines()[0] if doc else component
    desc = (f"Native (C99, no Python) {component}: {title.split(':', 1)[-1].strip()} "
            f"Same variables and semantics as the pythonfmu {component} FMU (fdi {__version__}).")
    return model_description(
        fmi, NATIVE_COMPONENTS[component], guid, desc, "native_system", rows, deps, sources,
        [("logStatusWarning", "warnings (a trajectory checked without a stop time)"),
         ("logStatusDiscard", "steps not taken: non-finite inputs, bad step sizes, invalid tunable parameters"),
         ("logStatusError", "errors: invalid parameters at initialisation, refused calls"),
         ("logStatusFatal", "not used"), ("logAll", "not used")], "0.001", variable_step=True)


def _documentation(component, rows, doc, c_text, fmi):
    model = NATIVE_COMPONENTS[component]
    head = c_text.split("*/", 1)[0].lstrip("/* \n")
    head = "\n".join(line.lstrip(" *") for line in head.splitlines())
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in (
        r["name"], r["causality"], r["variability"] or "continuous", r["type"], r["unit"] or "",
        "" if r["start"] is None else _start_xml(r), r["description"])) + "</tr>\n" for r in rows)
    return for_version(f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{model} (fdi native FMU)</title></head><body>
<h1>{model}</h1>
<p>The {component} FMU of fdi's robot system as plain C99: the same variables and semantics as the pythonfmu
{component} FMU, with no Python at run time (the binary needs only libc and libm). Built by fdi {__version__}
(fdi/fmi/native_system.py) with FMPy's CMake tooling; the C sources are in sources/ (compile every .c file listed
in modelDescription.xml as a shared library named {model}, the FMI 2.0 headers on the include path, link -lm).</p>
<pre>{html.escape(head)}</pre>
<h2>The pythonfmu FMU it replaces</h2>
<pre>{html.escape(doc)}</pre>
<h2>Variables</h2>
<table border="1"><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th>
<th>description</th></tr>
{body}</table>
</body></html>
""", fmi)


def component_sources(component, fmi=2):
    """The files of ``component``'s native FMU (FMI ``fmi``) except its binary: ``{path inside the FMU: text}``."""
    fmi = check_version(fmi, NativeSystemError)
    rows, deps, doc = component_variables(component)
    src = source_dir()
    model = NATIVE_COMPONENTS[component]
    files = {f"sources/{n}": (src / n).read_text() for n in _COMMON + _EXTRA[component] + (f"{model}.c",)}
    files.update({f"sources/{n}": t for n, t in layer_files(fmi, NativeSystemError).items()})
    if component == "SensorNoise":
        files["sources/fdi_ziggurat.h"] = _ziggurat_header()
    digest = hashlib.sha256(repr(sorted(files.items())).encode() + repr(rows).encode()
                            + repr(sorted(deps.items())).encode()).hexdigest()
    tag = f"fdi-native-system:{model}:" if fmi == 2 else f"fdi-native-system-fmi3:{model}:"
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, tag + digest)) + "}"
    table = _rows(rows)
    files["sources/fdi_component.h"] = table_header(model, table, guid, source=" (fdi/fmi/native_system.py) from the "
                                                    f"pythonfmu {component} FMU's variables")
    c_files = sorted(n[len("sources/"):] for n in files if n.endswith(".c"))
    files["modelDescription.xml"] = _model_description(component, table, deps, guid, c_files, doc, fmi)
    if fmi == 3:
        files["sources/buildDescription.xml"] = build_description(model, c_files)
    files["documentation/index.html"] = _documentation(component, rows, doc, files[f"sources/{model}.c"], fmi)
    return files


def build_component(component, out, compile=True, fmi=2):
    """Build the native FMU of ``component`` (``RobotPlant``, ``FaultInjection``, ``SensorNoise``, ``Supervisor``).

    Parameters
    ----------
    component : str
    out : path-like
        Folder to write ``<Model>.fmu`` into, or the ``.fmu`` path.
    compile : bool
        Compile the binary (C99, all warnings as errors, ``-ffp-contract=off``, ``-lm``); otherwise a
        source-only FMU (``fmpy compile`` builds it elsewhere).
    fmi : {2, 3}
        The FMI version (the same C code over the layer of :mod:`fdi.fmi.native_fmi`).

    Returns
    -------
    pathlib.Path
    """
    model = NATIVE_COMPONENTS.get(component)
    if model is None:
        raise NativeSystemError(f"no native component {component!r}; expected one of {', '.join(NATIVE_COMPONENTS)}")
    out = Path(out)
    fmu = out if out.suffix == ".fmu" else out / f"{model}.fmu"
    return write_fmu(fmu, model, component_sources(component, fmi), fmi, compile, NativeSystemError)


# ---------------------------------------------------------------------------------------------------------
# the system

def _stale_inputs(component):
    paths = [source_dir(), layer_dir(NativeSystemError), Path(__file__), Path(__file__).with_name("slave.py"),
             Path(__file__).with_name("native_fmi.py"),
             Path(__file__).with_name("plantslave.py"), find_fmu_src() / component]
    newest = 0.0
    for p in paths:
        files = [p] if p.is_file() else [f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts]
        newest = max([newest] + [f.stat().st_mtime for f in files])
    return newest


def build_native_system(out_dir="fmus", components=None, ssp=True, compile=True, fmi=2):
    """Build the Python-free system into ``out_dir``: the four native FMUs, ``DiagnoserNative.fmu`` (the default
    design) and, with ``ssp``, the archive ``fdi-robot-native.ssp`` (the paper's parameter sets, bound fault-free),
    as FMI ``fmi`` (2 or 3: the archive is SSP 1.0 either way, its Real connectors on the FMI 3.0 FMUs' Float64).

    Returns
    -------
    dict
        ``{name: Path}`` of what was written (model names, and ``"ssp"``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    built = {}
    for comp in (components or NATIVE_COMPONENTS):
        built[NATIVE_COMPONENTS[comp]] = build_component(comp, out_dir, compile=compile, fmi=fmi)
    if components is None:
        built[NATIVE_MODEL_NAME] = build_native_fmu(spec_from_options(), out_dir, compile=compile, fmi=fmi)
        if ssp:
            built["ssp"] = pack_ssp(out_dir / NATIVE_SSP, out_dir, system=native_robot_system())
    return built


def ensure_native_system(out_dir="fmus", fmi=2):
    """The Python-free system's five FMUs (FMI ``fmi``) in ``out_dir``, building those missing or older than their
    sources; returns ``{component: Path}``."""
    out_dir = Path(out_dir)
    stale = [c for c, m in NATIVE_COMPONENTS.items()
             if not (out_dir / f"{m}.fmu").is_file() or (out_dir / f"{m}.fmu").stat().st_mtime < _stale_inputs(c)]
    if stale:
        build_native_system(out_dir, components=stale, ssp=False, fmi=fmi)
    ensure_fmus(out_dir, ["DiagnoserNative"], fmi=fmi)
    return {c: out_dir / f for c, f in SYSTEM_FMUS.items()}


def to_native(system, diagnoser=None):
    """A copy of an SSP :class:`fdi.fmi.ssp.SystemStructure` of the robot whose components' sources are the native
    FMUs (``resources/RobotPlantNative.fmu``, ..., ``resources/DiagnoserNative.fmu``).

    ``diagnoser``: the native diagnoser FMU of another design (a path or file name, e.g.
    ``native_replacements(scenario, fmu_dir)["Diagnoser"]``, a ``DiagnoserNative-<id>.fmu``) as the Diagnoser's source;
    default ``DiagnoserNative.fmu``, the default design's.  For a scenario bound to every component::

        fmus = native_replacements(scenario, "fmus")
        pack_ssp("run.ssp", "fmus", system=to_native(scenario_system(scenario, "run"), fmus["Diagnoser"]))
    """
    sources = dict(SYSTEM_FMUS)
    if diagnoser is not None:
        sources["Diagnoser"] = Path(diagnoser).name
    comps = {}
    for name, c in system.components.items():
        src = f"resources/{sources[name]}" if name in sources else c.source
        comps[name] = Component(c.name, src, list(c.connectors), list(c.bindings), c.type)
    return _replace(system, components=comps, ssv_files=dict(system.ssv_files),
                    description=(system.description or "") + " (native C FMUs, no Python at run time)")


def native_robot_system(binding="fault-free", parameter_sets=None, stop_time=35.0, step_size=1e-3):
    """:func:`fdi.fmi.ssp.robot_system` with the native FMUs (``pack_ssp(path, fmu_dir, system=...)`` packs it)."""
    return to_native(robot_system(binding, parameter_sets, stop_time, step_size))


def check_scenario(scenario):
    """Raise :class:`NativeSystemError` for a scenario the native system cannot run (a waypoints or recorded
    trajectory: SupervisorNative computes the analytic kinds only)."""
    traj = scenario.trajectory
    if traj is not None and traj.name not in ("line", "circle", "figure8", "spin"):
        raise NativeSystemError(f"trajectory {traj.name} is not supported by the native system: SupervisorNative "
                                "computes the analytic kinds line, circle, figure8 and spin in C; run this scenario "
                                "with the pythonfmu system")


def native_replacements(scenario, fmu_dir="fmus", fmi=2):
    """``{component: FMU path}`` running ``scenario`` on the Python-free system (for ``CoSimulation(replace=...)``):
    the four native FMUs of ``fmu_dir`` (built if missing or stale) and the native diagnoser of the scenario's
    design (as :func:`fdi.studies.cosim.native_diagnoser` finds or builds it)."""
    check_scenario(scenario)
    fmus = ensure_native_system(fmu_dir, fmi)
    out = {c: p for c, p in fmus.items() if c != "Diagnoser"}
    # the diagnoser's design is fixed in its FMU (not its threshold and initial estimate, which are parameters):
    # DiagnoserNative.fmu for the default design, else a DiagnoserNative-<id>.fmu (fdi.studies.cosim.native_diagnoser)
    design = scenario.with_(threshold=type(scenario)().threshold, x0=None)
    out["Diagnoser"] = native_fmu_for(spec_from_scenario(design), Path(fmu_dir), fmi)
    return out
