"""The plant contract of docs/theory.md §6, checked on an FMU before anything runs.

A plant FMU fits the contract when it is an FMI 2.0 co-simulation FMU with

========================  ===========  =========================  ======================
variables                 causality    type / variability         unit
========================  ===========  =========================  ======================
``tau1 tau2 tau3``        input        Real, continuous/discrete  ``N.m``
``X Y``                   output       Real, continuous/discrete  ``m``
``phi``                   output       Real, continuous/discrete  ``rad``
``VX VY``                 output       Real, continuous/discrete  ``m/s``
``Vphi``                  output       Real, continuous/discrete  ``rad/s``
``X0 Y0 phi0 VX0 ...``    parameter    Real, fixed/tunable        as the state
``Rw M R Io IQ beta K``   parameter    Real, fixed/tunable        optional; if present:
                                                                  ``m kg m kg.m2 kg.m2
                                                                  N.m.s/rad 1``
========================  ===========  =========================  ======================

A variable's unit is its ``unit`` attribute, else its ``declaredType``'s unit
(FMUs from Modelica, Simulink, ...), else the last ``[...]`` in its description
(pythonfmu FMUs, which have no unit attribute).  Units are compared by
dimension and scale (``N.m``, ``N*m``, ``Nm``, ``kg.m2.s-2`` are the same;
``mm`` is not ``m``); a variable with no unit at all is a warning, a unit that
disagrees is a problem.

Name mapping
------------
A plant whose variables are named differently is mapped onto the contract with
``{contract name: FMU name}``: from the option ``--map tau1=torque_1,X=x`` or
from an SSP 1.0 parameter mapping file (``.ssm``) whose ``MappingEntry``
elements have ``source`` = the contract name and ``target`` = the FMU's
variable (the SSP direction: from the parameter source to the component)::

    <ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
                          version="1.0">
      <ssm:MappingEntry source="tau1" target="torque_1"/>
    </ssm:ParameterMapping>

Every problem is collected and they are raised together
(:class:`PlantContractError`), in the style of ``fmpy.validation``.
"""

import re
import zipfile
from dataclasses import dataclass, field
from math import pi
from pathlib import Path

import fmpy
from fmpy.ssp.ssd import read_ssm
from fmpy.validation import validate_fmu

from ..exceptions import FDIError
from ..model import STATE_NAMES, STATE_UNITS
from .master import fmu_archive_problems

__all__ = ["ContractVariable", "PLANT_CONTRACT", "ContractReport", "PlantContractError", "MappingError",
           "check_plant", "require_plant", "parse_mapping", "read_ssm_mapping", "load_mapping", "declared_unit",
           "same_unit"]


class PlantContractError(FDIError, ValueError):
    """A plant FMU does not fit the plant contract; ``problems`` lists every reason."""

    def __init__(self, message, problems=(), report=None):
        super().__init__(message)
        self.problems = list(problems)
        self.report = report


class MappingError(FDIError, ValueError):
    """A name mapping (``--map`` or ``.ssm``) is malformed."""


@dataclass(frozen=True)
class ContractVariable:
    """One variable of the plant contract."""

    name: str
    causality: str
    unit: str
    description: str
    required: bool = True

    @property
    def variabilities(self):
        return ("fixed", "tunable") if self.causality == "parameter" else ("continuous", "discrete")


def _contract():
    out = [ContractVariable(f"tau{i}", "input", "N.m", f"torque applied to wheel {i}") for i in (1, 2, 3)]
    out += [ContractVariable(n, "output", u, f"true state {n}") for n, u in zip(STATE_NAMES, STATE_UNITS)]
    out += [ContractVariable(n + "0", "parameter", u, f"initial {n}") for n, u in zip(STATE_NAMES, STATE_UNITS)]
    robot = (("Rw", "m", "wheel radius"), ("M", "kg", "mass"), ("R", "m", "distance from Q to each wheel"),
             ("Io", "kg.m2", "wheel inertia"), ("IQ", "kg.m2", "body inertia about Q"),
             ("beta", "N.m.s/rad", "viscous wheel friction"), ("K", "1", "torque gain"))
    out += [ContractVariable(n, "parameter", u, d, required=False) for n, u, d in robot]
    return tuple(out)


#: The plant contract of docs/theory.md §6, in order: inputs, outputs, initial-state parameters, robot parameters.
PLANT_CONTRACT = _contract()

# --- units --------------------------------------------------------------------------------------------------------

# symbol -> (exponents of kg, m, s, rad; scale to SI)
_SYMBOLS = {"kg": ((1, 0, 0, 0), 1.0), "g": ((1, 0, 0, 0), 1e-3), "m": ((0, 1, 0, 0), 1.0),
            "mm": ((0, 1, 0, 0), 1e-3), "cm": ((0, 1, 0, 0), 1e-2), "km": ((0, 1, 0, 0), 1e3),
            "s": ((0, 0, 1, 0), 1.0), "ms": ((0, 0, 1, 0), 1e-3), "min": ((0, 0, 1, 0), 60.0),
            "h": ((0, 0, 1, 0), 3600.0), "rad": ((0, 0, 0, 1), 1.0), "deg": ((0, 0, 0, 1), pi / 180),
            "N": ((1, 1, -2, 0), 1.0), "Nm": ((1, 2, -2, 0), 1.0), "1": ((0, 0, 0, 0), 1.0),
            "-": ((0, 0, 0, 0), 1.0), "rpm": ((0, 0, -1, 1), 2 * pi / 60)}
_TOKEN = re.compile(r"^([A-Za-z]+|1|-)\^?(-?\d+)?$")


def _parse_unit(u):
    """``(exponents, scale)`` of a unit string such as ``N.m``, ``kg.m2``, ``m/s``, ``rad.s-1``; None if unknown."""
    s = u.strip().replace("·", ".").replace("*", ".").replace(" ", ".")
    if s in ("", "1", "-"):
        return (0, 0, 0, 0), 1.0
    num, _, den = s.partition("/")
    dims, scale = [0, 0, 0, 0], 1.0
    for part, sign in ((num, 1), *((d, -1) for d in den.split("/") if d)):
        for tok in filter(None, part.strip("()").split(".")):
            m = _TOKEN.match(tok)
            if not m or m.group(1) not in _SYMBOLS:
                return None
            e = sign * int(m.group(2) or 1)
            d, f = _SYMBOLS[m.group(1)]
            dims = [a + e * b for a, b in zip(dims, d)]
            scale *= f ** e
    return tuple(dims), scale


def same_unit(a, b):
    """True if unit strings ``a`` and ``b`` have the same dimension and scale (None if either is unknown)."""
    pa, pb = _parse_unit(a), _parse_unit(b)
    if pa is None or pb is None:
        return None
    return pa[0] == pb[0] and abs(pa[1] - pb[1]) <= 1e-12 * max(abs(pa[1]), abs(pb[1]))


def declared_unit(var):
    """The unit of a model variable and where it came from: ``(unit, source)`` or ``(None, None)``.

    Looks at the ``unit`` attribute, then the ``declaredType``'s unit, then the
    last ``[...]`` in the description (pythonfmu puts units there).
    """
    if getattr(var, "unit", None):
        return var.unit, "unit attribute"
    dt = getattr(var, "declaredType", None)
    if dt is not None and getattr(dt, "unit", None):
        return dt.unit, f"declaredType {dt.name!r}"
    found = re.findall(r"\[([^\[\]]*)\]", var.description or "")
    if found:
        return found[-1].strip(), "description"
    return None, None


def _unit_via_definitions(unit, unit_definitions):
    """A unit's SI form from the modelDescription's ``UnitDefinitions`` (``BaseUnit``), if it has one."""
    for ud in unit_definitions or ():
        if ud.name == unit and ud.baseUnit is not None and ud.baseUnit.offset == 0:
            b = ud.baseUnit
            if any((b.A, b.K, b.mol, b.cd)):
                return None
            return (b.kg, b.m, b.s, b.rad), b.factor
    return None


# --- mapping ------------------------------------------------------------------------------------------------------

def parse_mapping(spec):
    """``"tau1=torque_1,X=x"`` -> ``{"tau1": "torque_1", "X": "x"}`` (contract name = the FMU's name)."""
    out = {}
    for part in (spec or "").split(","):
        part = part.strip()
        if not part:
            continue
        if part.count("=") != 1:
            raise MappingError(f"--map entry {part!r} is not of the form contract=theirs (e.g. tau1=torque_1)")
        k, v = (s.strip() for s in part.split("="))
        if not k or not v:
            raise MappingError(f"--map entry {part!r} has an empty name; expected contract=theirs")
        if k in out:
            raise MappingError(f"--map maps {k!r} twice ({out[k]!r} and {v!r})")
        out[k] = v
    return out


def read_ssm_mapping(path):
    """``{source: target}`` from an SSP 1.0 parameter mapping file (checked against the SSP schema)."""
    path = Path(path)
    if not path.is_file():
        raise MappingError(f"mapping file {path} does not exist; expected an SSP 1.0 .ssm file")
    try:
        pm = read_ssm(str(path), validate=True)
    except Exception as exc:  # lxml parse errors and fmpy's schema Exception
        raise MappingError(f"mapping file {path} is not a valid SSP 1.0 parameter mapping: {exc}") from exc
    out = {}
    for e in pm.mappingEntries:
        if e.transformation is not None:
            raise MappingError(f"mapping file {path}: entry {e.source!r} -> {e.target!r} has a transformation "
                               f"({type(e.transformation).__name__}); only renaming is supported")
        if e.source in out:
            raise MappingError(f"mapping file {path} maps {e.source!r} twice")
        out[e.source] = e.target
    return out


def load_mapping(map_spec=None, ssm=None):
    """The mapping from ``--map`` and/or ``--ssm`` (``--map`` entries win)."""
    out = read_ssm_mapping(ssm) if ssm else {}
    out.update(parse_mapping(map_spec))
    return out


# --- the check ----------------------------------------------------------------------------------------------------

@dataclass
class ContractReport:
    """What :func:`check_plant` found.

    Attributes
    ----------
    path : Path
    problems : list of str
        Every reason the FMU does not fit (empty: it fits).
    warnings : list of str
        Things that do not stop a run (no unit stated, extra inputs, FMPy warnings).
    mapping : dict
        Contract name -> FMU variable name for every contract variable the FMU has.
    model_description : fmpy.model_description.ModelDescription or None
    """

    path: Path
    problems: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    mapping: dict = field(default_factory=dict)
    model_description: object = None

    @property
    def ok(self):
        return not self.problems

    def as_dict(self):
        return {"fmu": str(self.path), "ok": self.ok, "problems": list(self.problems),
                "warnings": list(self.warnings), "mapping": dict(self.mapping)}

    def raise_for_problems(self):
        """Raise :class:`PlantContractError` listing every problem, if there is any."""
        if self.problems:
            n = len(self.problems)
            msg = (f"plant FMU {self.path} does not fit the plant contract (docs/theory.md §6): "
                   f"{n} problem{'s' if n > 1 else ''}:\n" + "\n".join(f"  - {p}" for p in self.problems))
            raise PlantContractError(msg, self.problems, self)
        return self


def _label(cv, fmu_name):
    where = "" if fmu_name == cv.name else f" (mapped to {fmu_name!r})"
    return f"{cv.causality} {cv.name}{where}"


def _check_variable(cv, var, fmu_name, unit_definitions, rep):
    label = _label(cv, fmu_name)
    if var.causality != cv.causality:
        rep.problems.append(f"{label} has causality {var.causality!r}; expected {cv.causality!r}")
    if var.type not in ("Real", "Float64"):
        rep.problems.append(f"{label} has type {var.type!r}; expected 'Real'")
    if var.causality == cv.causality and var.variability not in cv.variabilities:
        rep.problems.append(f"{label} has variability {var.variability!r}; expected "
                            + " or ".join(repr(v) for v in cv.variabilities))
    unit, source = declared_unit(var)
    if unit is None:
        rep.warnings.append(f"{label} states no unit (expected {cv.unit}); assumed to be {cv.unit}")
        return
    ok = same_unit(unit, cv.unit)
    if ok is None:
        si = _unit_via_definitions(unit, unit_definitions)
        if si is not None:
            want = _parse_unit(cv.unit)
            ok = si[0] == want[0] and abs(si[1] - want[1]) <= 1e-12
    if ok is None:
        rep.problems.append(f"{label} has unit {unit!r} (from its {source}), which fdi cannot read; "
                            f"expected {cv.unit!r}")
    elif not ok:
        rep.problems.append(f"{label} has unit {unit!r} (from its {source}); expected {cv.unit!r}")


def check_plant(path, mapping=None, validate=True):
    """Check a plant FMU against the plant contract without running it.

    Parameters
    ----------
    path : str or Path
        The FMU.
    mapping : dict, optional
        Contract name -> FMU variable name, for FMUs named differently.
    validate : bool
        Also run ``fmpy.validation.validate_fmu`` (its complaint about missing
        ``InitialUnknowns``, which every pythonfmu FMU has, is a warning).

    Returns
    -------
    ContractReport
        Every problem and warning; call :meth:`ContractReport.raise_for_problems`
        to turn problems into a :class:`PlantContractError`.

    Examples
    --------
    >>> rep = check_plant("fmus/RobotPlant.fmu")          # doctest: +SKIP
    >>> rep.ok, rep.problems
    (True, [])
    """
    path = Path(path)
    rep = ContractReport(path)
    mapping = dict(mapping or {})
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "is not a regular file" if path.exists() else "does not exist"
        rep.problems.append(f"{path} {what}; expected a plant FMU file")
        return rep
    if path.is_dir() or not zipfile.is_zipfile(path):
        rep.problems.append(f"{path} is not an FMU (not a ZIP archive)")
        return rep
    archive = fmu_archive_problems(path)  # absolute or '..' member paths, corrupt members, no modelDescription.xml
    if archive:
        rep.problems.extend(f"{path.name}: {p}" for p in archive)
        return rep
    known = {cv.name for cv in PLANT_CONTRACT}
    for k in mapping:
        if k not in known:
            rep.problems.append(f"mapping names {k!r}, which is not a contract variable; expected one of "
                                + ", ".join(sorted(known)))
    try:
        md = fmpy.read_model_description(str(path), validate=True)
    except Exception as exc:  # fmpy raises plain Exception for schema and consistency errors
        rep.problems.append(f"modelDescription.xml cannot be read: {exc}")
        return rep
    rep.model_description = md
    if md.fmiVersion != "2.0":
        rep.problems.append(f"FMI version is {md.fmiVersion}; expected 2.0")
    if md.coSimulation is None:
        rep.problems.append("the FMU has no co-simulation interface (model exchange only); expected FMI 2.0 "
                            "co-simulation")
    else:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
        plat = fmpy.platform
        if not any(n.startswith(f"binaries/{plat}/{md.coSimulation.modelIdentifier}.") for n in names):
            have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
            rep.problems.append(f"the FMU has no binary {md.coSimulation.modelIdentifier} for this platform "
                                f"({plat}); it has {', '.join(have) or 'none'}")
    by_name = {v.name: v for v in md.modelVariables}
    used = {}
    for cv in PLANT_CONTRACT:
        fmu_name = mapping.get(cv.name, cv.name)
        var = by_name.get(fmu_name)
        if var is None:
            if cv.required:
                rep.problems.append(f"{_label(cv, fmu_name)} [{cv.unit}] ({cv.description}) is missing")
            continue
        if fmu_name in used:
            rep.problems.append(f"contract variables {used[fmu_name]!r} and {cv.name!r} are both mapped to "
                                f"{fmu_name!r}")
        used[fmu_name] = cv.name
        rep.mapping[cv.name] = fmu_name
        _check_variable(cv, var, fmu_name, md.unitDefinitions, rep)
    extra = [v.name for v in md.modelVariables if v.causality == "input" and v.name not in used]
    if extra:
        rep.warnings.append(f"inputs not in the contract stay at their start values: {', '.join(extra)}")
    if validate and not rep.problems:
        for msg in validate_fmu(str(path)):
            (rep.warnings if "InitialUnknowns" in msg else rep.problems).append(f"FMPy validation: {msg}")
    return rep


def require_plant(path, mapping=None, validate=True):
    """:func:`check_plant`, raising :class:`PlantContractError` with every problem if there is any."""
    return check_plant(path, mapping, validate).raise_for_problems()
