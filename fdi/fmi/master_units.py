"""The master's FMUs as files: archive checks, extraction, model descriptions, variables by name and type
(:mod:`fdi.fmi.master`).

FMI 2.0 and 3.0 co-simulation FMUs.  Every variable type the master moves has a :class:`VarType`: the
name in its FMI functions (``fmi2GetReal``, ``fmi3GetFloat64``), the NumPy type of the signal buffer its
values live in between the calls, the type it is recorded as, and its SSP 1.0 connector type (``Real``,
``Integer``, ``Boolean``, ``String``).
"""

import math
import re
import shutil
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import platform as _PLATFORM
from fmpy import platform_tuple as _PLATFORM3
from fmpy import read_model_description
from fmpy import sharedLibraryExtension as _LIBEXT

from .master_result import CosimError, _one_line

__all__ = ["fmu_archive_problems", "VarType", "FMI_VERSIONS"]

#: The FMI versions the master runs.
FMI_VERSIONS = ("2.0", "3.0")
_DRIVE = re.compile(r"^[A-Za-z]:")


def fmu_archive_problems(path):
    """What is wrong with an FMU file as a ZIP archive, one line each (``[]``: nothing).

    Checks that it is a readable ZIP archive whose members all inflate and pass their CRC
    check, that every member path is relative, uses forward slashes and stays inside the
    archive (no ``..``), that nothing is encrypted, and that there is a
    ``modelDescription.xml``.  FMPy's own extraction refuses some of these with a bare
    ``Exception("Illegal path ...")`` after creating its temporary folder, and lets others
    through (``..``) to ``zipfile``, which rewrites them.
    """
    p = Path(path)
    if p.is_dir():
        return ["it is a folder; expected an FMU file (a ZIP archive)"]
    try:
        if not zipfile.is_zipfile(p):
            return ["it is not an FMU: it is not a ZIP archive"]
        with zipfile.ZipFile(p) as zf:
            infos = zf.infolist()
            out = []
            for info in infos:
                n = info.filename
                if n.startswith("/") or _DRIVE.match(n):
                    out.append(f"member {n!r} has an absolute path; the members of an FMU must be relative")
                elif "\\" in n:
                    out.append(f"member {n!r} has a backslash; FMU member paths use forward slashes")
                elif ".." in n.split("/"):
                    out.append(f"member {n!r} leaves the archive's folder ('..'); the members of an FMU must "
                               "stay inside it")
                elif info.flag_bits & 0x1:
                    out.append(f"member {n!r} is encrypted")
            if out:
                return out
            if "modelDescription.xml" not in {i.filename for i in infos}:
                return ["it has no modelDescription.xml at its top level; it is not an FMU"]
            for info in infos:
                try:
                    with zf.open(info) as f:
                        while f.read(1 << 20):
                            pass
                except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError) as exc:
                    return [f"member {info.filename!r} is corrupt: {_one_line(exc)}"]
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, RuntimeError, EOFError, ValueError,
            zlib.error, OSError) as exc:
        return [f"it is not a readable ZIP archive: {_one_line(exc)}"]
    return []



def _extract(path, where):
    """Extract an (already checked) FMU into a fresh temporary folder; nothing is left behind on failure."""
    tmp = Path(tempfile.mkdtemp(prefix="fdi-fmu-"))
    try:
        with zipfile.ZipFile(path) as zf:
            need = sum(i.file_size for i in zf.infolist())
            free = shutil.disk_usage(tmp).free
            if need > free:
                raise CosimError(f"{where}: it unpacks to {need / 1e6:.0f} MB but only {free / 1e6:.0f} MB are "
                                 f"free in {tmp.parent}")
            zf.extractall(tmp)
    except CosimError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise CosimError(f"{where}: cannot be extracted into {tmp.parent}: "
                         f"{getattr(exc, 'strerror', None) or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return str(tmp)


@dataclass(frozen=True)
class VarType:
    """How the master moves one FMI variable type.

    ``fmi``: the type in the names of the FMI functions (``fmi2GetReal``, ``fmi3SetInt64``); ``store``:
    the NumPy type of the signal buffer holding its values between calls (``None``: the master sets it as
    a parameter only); ``record``: the NumPy type of its column in a result; ``ssp``: its SSP 1.0
    connector type."""

    fmi: str
    store: str
    record: str
    ssp: str

    @property
    def bits(self):
        return np.dtype(self.store).itemsize * 8


_VT2 = {"Real": VarType("Real", "f8", "f8", "Real"), "Integer": VarType("Integer", "i4", "i4", "Integer"),
        "Enumeration": VarType("Integer", "i4", "i4", "Integer"), "Boolean": VarType("Boolean", "i4", "?", "Boolean"),
        "String": VarType("String", None, None, "String")}
_VT3 = {"Float64": VarType("Float64", "f8", "f8", "Real"), "Float32": VarType("Float32", "f4", "f4", "Real"),
        **{f"{u}Int{b}": VarType(f"{u}Int{b}", f"{'u' if u else 'i'}{b // 8}", f"{'u' if u else 'i'}{b // 8}",
                                 "Integer") for u in ("", "U") for b in (8, 16, 32, 64)},
        "Enumeration": VarType("Int64", "i8", "i8", "Integer"), "Boolean": VarType("Boolean", "?", "?", "Boolean"),
        "String": VarType("String", None, None, "String")}
#: SSP 1.0 connector type -> the type class it is checked as (an Enumeration connector is an integer).
SSP_CLASS = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
             "String": "String"}


def var_type(version, v):
    """The :class:`VarType` of model variable ``v`` of an FMI ``version`` FMU, or None (Binary, Clock)."""
    return (_VT2 if version == "2.0" else _VT3).get(v.type)


def can_connect(a, b):
    """Why an output of :class:`VarType` ``a`` cannot feed an input of type ``b`` (None: it can).  Reals
    convert (Float64 to Float32 rounds), Booleans convert between FMI 2 and 3, an integer only to an
    integer type that holds all of its values."""
    if a.ssp != b.ssp:
        return "type mismatch"
    if a.ssp == "Integer" and not np.can_cast(a.store, b.store, "safe"):
        return "narrowing"
    return None


@dataclass(frozen=True)
class _UnitSpec:
    """What it takes to load one component's FMU in any process: its extracted folder and identity."""

    name: str
    path: str
    unzipdir: str
    guid: str
    model_identifier: str
    fmi_version: str = "2.0"

    @property
    def file(self):
        return Path(self.path).name


class _Unit:
    """One component's FMU: checked and extracted once, its variables by name (through the mapping)."""

    def __init__(self, name, path, mapping=None):
        self.name = name
        self.path = Path(path)
        self.unzipdir = None
        if not self.path.exists():
            raise CosimError(f"component {name!r}: FMU file {self.path} does not exist; expected a built FMU "
                             f"(run `fdi build` or give its folder with --fmus)", name)
        problems = fmu_archive_problems(self.path)
        if problems:
            raise CosimError(f"component {name!r}: FMU file {self.path}: {problems[0]}", name)
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for broken archives
            raise CosimError(f"component {name!r}: cannot read the model description of {self.path}: "
                             f"{_one_line(exc)}", name) from None
        if md.fmiVersion not in FMI_VERSIONS or md.coSimulation is None:
            raise CosimError(f"component {name!r}: {self.path.name} is FMI {md.fmiVersion} "
                             f"{'without' if md.coSimulation is None else 'with'} co-simulation; expected an FMI 2.0 "
                             "or 3.0 co-simulation FMU", name)
        self.version = md.fmiVersion
        platform = _PLATFORM if self.version == "2.0" else _PLATFORM3
        binary = f"binaries/{platform}/{md.coSimulation.modelIdentifier}{_LIBEXT}"
        with zipfile.ZipFile(self.path) as zf:
            names = zf.namelist()
        if binary not in names:
            have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
            raise CosimError(f"component {name!r}: FMU file {self.path} has no binary for this platform ({binary}); "
                             f"it has binaries for {', '.join(have) or 'no platform'}", name)
        self.md = md
        self.mapping = dict(mapping or {})
        self.vars = {v.name: v for v in md.modelVariables}
        self.unzipdir = _extract(self.path, f"component {name!r}: FMU file {self.path}")
        self.spec = _UnitSpec(name, str(self.path), self.unzipdir, md.guid, md.coSimulation.modelIdentifier,
                              self.version)

    def fmu_name(self, name):
        return self.mapping.get(name, name)

    def has(self, name):
        return self.fmu_name(name) in self.vars

    def var(self, name, what="variable"):
        n = self.fmu_name(name)
        v = self.vars.get(n)
        shown = f"{name!r}" + (f" (mapped to {n!r})" if n != name else "")
        if v is None:
            ins = [x.name for x in self.md.modelVariables if x.causality == "input"]
            outs = [x.name for x in self.md.modelVariables if x.causality == "output"]
            raise CosimError(f"component {self.name!r} ({self.path.name}): {what} {shown} does not exist in the FMU; "
                             f"its inputs are {', '.join(ins) or '(none)'} and its outputs "
                             f"{', '.join(outs) or '(none)'}", self.name)
        if getattr(v, "dimensions", None):
            raise CosimError(f"component {self.name!r} ({self.path.name}): {what} {shown} is an array "
                             f"({v.type} with {len(v.dimensions)} dimension(s)); the master moves scalar variables "
                             "only", self.name)
        return v

    def vtype(self, v):
        """The :class:`VarType` of variable ``v`` (None: a type the master does not move)."""
        return var_type(self.version, v)

    def typed(self, name, value, given=None, where=None):
        """``(FMI type, value reference, value)`` to set parameter ``name`` to ``value`` (``fmi2Set<type>`` or
        ``fmi3Set<type>``), checked against the FMU's variable (``given``: the type a parameter file
        declares); raises CosimError naming what is wrong."""
        head = f"{where}: " if where else ""
        try:
            v = self.var(name, "parameter")
        except CosimError as exc:
            raise CosimError(head + str(exc), self.name) from None
        if v.variability == "constant" or v.causality not in ("parameter", "input"):
            raise CosimError(f"{head}component {self.name!r}: {v.name!r} has causality {v.causality!r} and "
                             f"variability {v.variability!r}; only parameters and inputs can be set", self.name)
        vt = self.vtype(v)
        accepts = {"Real": ("Real", "Integer"), "Integer": ("Integer",), "Boolean": ("Boolean",),
                   "String": ("String",)}.get(vt.ssp if vt else None, ())
        what = "" if given is None else f"{given} "
        bad = CosimError(f"{head}component {self.name!r}: parameter {name!r} is a {v.type}; got {what}{value!r}",
                         self.name)
        if vt is None or given is not None and given not in accepts:
            raise bad
        vr = v.valueReference
        flag = isinstance(value, (bool, np.bool_))
        try:
            if vt.ssp == "Real":
                if flag or isinstance(value, (str, bytes)):
                    raise TypeError
                val = float(value)
                if not math.isfinite(val):
                    raise CosimError(f"{head}component {self.name!r}: parameter {name!r} is a {v.type}; got "
                                     f"{what}{value!r}, expected a finite number", self.name)
                return vt.fmi, vr, val
            if vt.ssp == "Integer":
                if flag or isinstance(value, (str, bytes)) or int(value) != value:
                    raise TypeError
                val = int(value)
                info = np.iinfo(vt.store)
                if not info.min <= val <= info.max:
                    label = f"{vt.bits}-bit {v.type}" if self.version == "2.0" else f"{v.type} ({vt.bits}-bit)"
                    raise CosimError(f"{head}component {self.name!r}: parameter {name!r} is a {label}; got "
                                     f"{value!r}, outside [{info.min}, {info.max}]", self.name)
                return vt.fmi, vr, val
            if vt.ssp == "Boolean":
                if not flag and (isinstance(value, (str, bytes, float)) or value not in (0, 1)):
                    raise TypeError
                return vt.fmi, vr, bool(value)
            val = value if isinstance(value, str) else str(value)
            if "\x00" in val:
                raise CosimError(f"{head}component {self.name!r}: parameter {name!r} is a String with a NUL "
                                 "character, which FMI strings cannot hold", self.name)
            val.encode("utf-8")
            return vt.fmi, vr, val
        except (TypeError, ValueError, OverflowError):
            raise bad from None

    def close(self):
        if self.unzipdir is not None:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None


#: FMI causalities an SSD connector kind stands for.
_KIND_CAUSALITY = {"input": ("input",), "output": ("output",), "parameter": ("parameter",),
                   "calculatedParameter": ("calculatedParameter",), "inout": ("input", "output")}


def _kind_ok(kind, causality):
    return causality in _KIND_CAUSALITY[kind]


