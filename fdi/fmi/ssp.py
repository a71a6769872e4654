"""SSP 1.0: the robot's system structure, its parameter sets, and reading and writing them.

The system (``ssp/SystemStructure.ssd``) has the five FMUs of the project's
interface table as components and connects them components to components::

    Supervisor.tau*      -> FaultInjection.tau*_cmd, Diagnoser.tau*
    FaultInjection.tau*  -> RobotPlant.tau*
    RobotPlant.X..Vphi   -> SensorNoise.X_true..Vphi_true
    SensorNoise.X..Vphi  -> Diagnoser.X..Vphi, Supervisor.X..Vphi (the tracking controller's measurement)
    Diagnoser.fault_detected -> Supervisor.fault_detected
    Diagnoser.fault*, sized*, rho* -> Supervisor.fault*, sized*, rho* (which wheels, how large: on_fault)

Conventions chosen so that FMPy's ``read_ssd``/``simulate_ssp``, libcosim and
:mod:`fdi.fmi.master` all accept the same files:

* the prefixes are exactly ``ssd:``, ``ssc:``, ``ssv:`` (libcosim reads the XML
  with literal prefixed names), every connector carries its type element
  (libcosim requires one), and there are no system-level connectors (libcosim
  rejects connections to them);
* each scenario's parameters are one ``.ssv`` file bound to the component it
  parameterises (``FaultInjection``), with names relative to that component
  (libcosim reads component bindings only; FMPy's ``simulate_ssp`` applies no
  binding at all and takes a ``parameter_set`` whose names are prefixed with the
  component name: :func:`fmpy_parameter_set` makes one);
* component sources, parameter files and FMUs live in ``resources/`` of the
  ``.ssp`` archive; the step size is in the ``DefaultExperiment`` as an Open
  Simulation Platform annotation (``osp:FixedStepAlgorithm``).

Reading (:func:`read_ssd`) accepts a ``.ssd`` file, a folder holding
``SystemStructure.ssd`` or a ``.ssp`` archive, and returns a
:class:`SystemStructure` with components, connectors, connections and the
parameter values of every binding; a malformed file raises :class:`SSPError`
naming the file, the element and the problem.
"""

import io
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlparse

import fmpy.ssp
from fmpy.ssp.ssd import Parameter
from fmpy.ssp.ssd import ParameterSet as FmpyParameterSet
from lxml import etree

from ..exceptions import FDIError
from ..simulation import paper_scenarios
from .archive import zip_reproducibly

__all__ = ["SSPError", "Connector", "Component", "Connection", "ParameterSet", "SystemStructure",
           "read_ssd", "read_ssv", "write_ssd", "write_ssv", "write_system", "pack_ssp", "robot_system",
           "paper_parameter_sets", "fault_parameter_set", "DIAGNOSER_FMUS", "scenario_file_name", "fmpy_parameter_set", "validate_xml", "COMPONENTS",
           "CONNECTIONS", "SSP_DIR"]

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
OSP_ANNOTATION = "com.opensimulationplatform"
TYPES = ("Real", "Integer", "Boolean", "String")
KINDS = ("input", "output", "parameter", "calculatedParameter", "inout")
SSD_NAME = "SystemStructure.ssd"
#: The committed system sources (``SystemStructure.ssd`` and the ``.ssv`` files), in the repository.
SSP_DIR = Path(__file__).resolve().parents[2] / "ssp"

_STATES = ("X", "Y", "phi", "VX", "VY", "Vphi")
_TAUS = ("tau1", "tau2", "tau3")
_AFTER_FLAG = (("fault", "Boolean"), ("sized", "Boolean"), ("rho", "Real"))  # Diagnoser -> Supervisor, per wheel

#: The five components: name -> list of (connector, kind, type), from the interface table (docs/theory.md §6),
#: in the Gauss-Seidel step order along the signal flow, the plant (the stateful one) last (see fdi.fmi.master).
COMPONENTS = {
    "SensorNoise": [(n + "_true", "input", "Real") for n in _STATES] + [(n, "output", "Real") for n in _STATES],
    "Diagnoser": ([(n, "input", "Real") for n in _STATES] + [(n, "input", "Real") for n in _TAUS]
                  + [(f"r{i}", "output", "Real") for i in (1, 2, 3)]
                  + [(f"fault{i}", "output", "Boolean") for i in (1, 2, 3)] + [("fault_detected", "output", "Boolean")]
                  + [(f"rho{i}", "output", "Real") for i in (1, 2, 3)]
                  + [(f"sized{i}", "output", "Boolean") for i in (1, 2, 3)]),
    "Supervisor": ([("fault_detected", "input", "Boolean")] + [(n, "input", "Real") for n in _STATES]
                   + [(n, "output", "Real") for n in _TAUS]
                   + [(f"{n}{i}", "input", t) for n, t in _AFTER_FLAG for i in (1, 2, 3)]),
    "FaultInjection": [(n + "_cmd", "input", "Real") for n in _TAUS] + [(n, "output", "Real") for n in _TAUS],
    "RobotPlant": [(n, "input", "Real") for n in _TAUS] + [(n, "output", "Real") for n in _STATES],
}

#: The connections, (start element, start connector, end element, end connector).
CONNECTIONS = ([("Supervisor", n, "FaultInjection", n + "_cmd") for n in _TAUS]
               + [("Supervisor", n, "Diagnoser", n) for n in _TAUS]
               + [("FaultInjection", n, "RobotPlant", n) for n in _TAUS]
               + [("RobotPlant", n, "SensorNoise", n + "_true") for n in _STATES]
               + [("SensorNoise", n, "Diagnoser", n) for n in _STATES]
               + [("SensorNoise", n, "Supervisor", n) for n in _STATES]
               + [("Diagnoser", "fault_detected", "Supervisor", "fault_detected")]
               + [("Diagnoser", f"{n}{i}", "Supervisor", f"{n}{i}") for n, _ in _AFTER_FLAG for i in (1, 2, 3)])


class SSPError(FDIError, ValueError):
    """A malformed or inconsistent SSP file (SSD, SSV or archive)."""


@dataclass(frozen=True)
class Connector:
    """A component connector: ``kind`` is input, output, parameter, ...; ``type`` Real, Integer,
    Boolean, String, or None when the SSD gives no type (then the FMU's decides)."""

    name: str
    kind: str
    type: str = None


@dataclass(frozen=True)
class Connection:
    """A connection from an output connector to an input connector."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str

    def __str__(self):
        return f"{self.start_element}.{self.start_connector} -> {self.end_element}.{self.end_connector}"


@dataclass
class ParameterSet:
    """A named set of typed parameter values (an ``.ssv`` file or inline values).

    ``values`` maps a parameter name to ``(type, value)`` with ``value`` a
    Python ``float``, ``int``, ``bool`` or ``str``.
    """

    name: str
    values: dict = field(default_factory=dict)

    @classmethod
    def from_values(cls, name, values):
        """A set from plain Python values (the type follows the value: bool, int, float, str)."""
        return cls(name, {k: (_type_of(v), v) for k, v in values.items()})

    def plain(self):
        """``{name: value}`` without the types."""
        return {k: v for k, (_, v) in self.values.items()}


@dataclass
class Component:
    """An FMU component: its ``source`` (URI relative to the SSD), connectors, and
    parameter bindings (list of ``(source or None, ParameterSet)``; later ones win)."""

    name: str
    source: str
    connectors: list = field(default_factory=list)
    bindings: list = field(default_factory=list)
    type: str = "application/x-fmu-sharedlibrary"

    def connector(self, name):
        for c in self.connectors:
            if c.name == name:
                return c
        return None

    @property
    def parameters(self):
        """Parameter values of all bindings merged in order: ``{name: (type, value)}``."""
        out = {}
        for _, ps in self.bindings:
            out.update(ps.values)
        return out


@dataclass
class SystemStructure:
    """A flat SSP system of FMU components.

    Attributes
    ----------
    name : str
        Name of the system structure description.
    system : str
        Name of its system.
    components : dict
        ``name -> Component`` in document order.
    connections : list of Connection
    start_time, stop_time, step_size : float or None
        From ``DefaultExperiment`` (the step from its ``osp:FixedStepAlgorithm`` annotation).
    location : Path or None
        The ``.ssd`` file or ``.ssp`` archive it was read from.
    archive : Path or None
        The ``.ssp`` archive when read from one (sources are then members of it).
    """

    name: str
    system: str
    components: dict
    connections: list
    start_time: float = 0.0
    stop_time: float = None
    step_size: float = None
    description: str = None
    location: Path = None
    archive: Path = None
    #: ``.ssv`` files to write beside the SSD: relative path -> ParameterSet.
    ssv_files: dict = field(default_factory=dict)

    def source_path(self, component):
        """Where the FMU of ``component`` is: a path (read from a file) or an archive member."""
        src = self.components[component].source
        if src.startswith("file:"):
            return Path(unquote(urlparse(src).path))
        if self.archive is not None:
            return str(PurePosixPath(src))
        base = self.location.parent if self.location is not None else Path.cwd()
        return base / src


def _type_of(v):
    if isinstance(v, bool):
        return "Boolean"
    if isinstance(v, int):
        return "Integer"
    if isinstance(v, float):
        return "Real"
    if isinstance(v, str):
        return "String"
    raise SSPError(f"parameter value {v!r} has type {type(v).__name__}; expected bool, int, float or str")


def _fmt(type_, v):
    if type_ == "Boolean":
        return "true" if v else "false"
    if type_ == "Real":
        return repr(float(v))
    return str(int(v)) if type_ == "Integer" else str(v)


# ---------------------------------------------------------------------------------------------------------
# reading

def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _schema_dir():
    return Path(fmpy.ssp.__file__).parent / "schema"


def validate_xml(root, schema, where):
    """Check an XML tree against one of the SSP 1.0 schemas FMPy ships.

    Parameters
    ----------
    root : lxml.etree._Element
    schema : str
        ``"ssd"`` or ``"ssv"``.
    where : str
        File name for the message.

    Raises
    ------
    SSPError
        With every schema violation, one per line.
    """
    fname = {"ssd": "SystemStructureDescription.xsd", "ssv": "SystemStructureParameterValues.xsd"}[schema]
    xsd = etree.XMLSchema(file=str(_schema_dir() / fname))
    if not xsd.validate(root):
        errs = [f"line {e.line}: {e.message}" for e in xsd.error_log]
        raise SSPError(f"{where} does not validate against the SSP 1.0 schema {fname}:\n  " + "\n  ".join(errs))


class _Source:
    """Reads the SSD and the files it references from a folder or an .ssp archive."""

    def __init__(self, path):
        path = Path(path)
        self.archive = None
        if path.is_dir():
            path = path / SSD_NAME
        if not path.exists():
            raise SSPError(f"SSP system not found: {path} does not exist; expected a .ssd file, a folder with "
                           f"{SSD_NAME} or a .ssp archive")
        if path.suffix.lower() == ".ssp" or zipfile.is_zipfile(path) and path.suffix.lower() != ".ssd":
            self.archive = path
            self.location = path
            self.ssd_member = SSD_NAME
        else:
            self.location = path
        self.where = f"{path.name}" if self.archive is None else f"{path.name}!{SSD_NAME}"

    def read(self, rel=None):
        """Bytes of the SSD (rel None) or of a file it references."""
        if self.archive is not None:
            member = SSD_NAME if rel is None else str(PurePosixPath(rel))
            try:
                with zipfile.ZipFile(self.archive) as zf:
                    return zf.read(member)
            except KeyError:
                raise SSPError(f"{self.archive.name}: the archive has no member {member!r}") from None
            except zipfile.BadZipFile as exc:
                raise SSPError(f"{self.archive.name}: not a valid .ssp (zip) archive: {exc}") from None
        p = self.location if rel is None else self.location.parent / rel
        if not p.exists():
            raise SSPError(f"{self.where}: referenced file {rel!r} does not exist (looked for {p})")
        return p.read_bytes()


def _parse(data, where):
    try:
        return etree.parse(io.BytesIO(data)).getroot()
    except etree.XMLSyntaxError as exc:
        raise SSPError(f"{where} is not well-formed XML: {exc}") from None


def _attr(el, name, where, what):
    v = el.get(name)
    if v is None or v == "":
        raise SSPError(f"{where}: {what} has no '{name}' attribute; it is required")
    return v


def _parameter_set(el, where):
    name = el.get("name") or ""
    ps = ParameterSet(name)
    params = el.find("ssv:Parameters", NS)
    if params is None:
        raise SSPError(f"{where}: <ssv:ParameterSet name={name!r}> has no <ssv:Parameters> element")
    for i, p in enumerate(params.findall("ssv:Parameter", NS), 1):
        pname = _attr(p, "name", where, f"<ssv:Parameter> #{i}")
        for t in TYPES:
            v = p.find(f"ssv:{t}", NS)
            if v is not None:
                raw = _attr(v, "value", where, f"<ssv:{t}> of parameter {pname!r}")
                ps.values[pname] = (t, _convert(t, raw, f"{where}: parameter {pname!r}"))
                break
        else:
            raise SSPError(f"{where}: parameter {pname!r} has no value element; expected one of "
                           + ", ".join(f"<ssv:{t}>" for t in TYPES))
    return ps


def _convert(type_, raw, what):
    try:
        if type_ == "Real":
            return float(raw)
        if type_ == "Integer":
            return int(raw)
        if type_ == "Boolean":
            s = str(raw).strip().lower()
            if s not in ("true", "false", "1", "0"):
                raise ValueError
            return s in ("true", "1")
        return str(raw)
    except ValueError:
        raise SSPError(f"{what}: value {raw!r} is not a valid {type_}") from None


def read_ssv(path, validate=False):
    """Read an ``.ssv`` file into a :class:`ParameterSet` (``path`` may be ``archive.ssp!member``)."""
    path = str(path)
    if "!" in path:
        arch, member = path.split("!", 1)
        data = _Source(arch).read(member)
        where = f"{Path(arch).name}!{member}"
    else:
        if not Path(path).exists():
            raise SSPError(f"parameter file {path} does not exist")
        data = Path(path).read_bytes()
        where = Path(path).name
    root = _parse(data, where)
    if validate:
        validate_xml(root, "ssv", where)
    if root.tag != _q("ssv", "ParameterSet"):
        raise SSPError(f"{where}: root element is {root.tag}; expected <ssv:ParameterSet>")
    return _parameter_set(root, where)


def read_ssd(path, validate=False):
    """Read an SSP system structure.

    Parameters
    ----------
    path : str or Path
        A ``.ssd`` file, a folder holding ``SystemStructure.ssd``, or a ``.ssp`` archive.
    validate : bool
        Also check the SSD and each referenced ``.ssv`` against FMPy's SSP 1.0 schemas.

    Returns
    -------
    SystemStructure

    Raises
    ------
    SSPError
        Naming the file, the element and the problem.
    """
    src = _Source(path)
    where = src.where
    root = _parse(src.read(), where)
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise SSPError(f"{where}: root element is {root.tag}; expected <ssd:SystemStructureDescription>")
    if validate:
        validate_xml(root, "ssd", where)
    name = root.get("name") or ""
    system = root.find("ssd:System", NS)
    if system is None:
        raise SSPError(f"{where}: <ssd:SystemStructureDescription> has no <ssd:System> element")
    sysname = system.get("name") or ""
    if system.find("ssd:Connectors", NS) is not None and len(system.find("ssd:Connectors", NS)):
        pass  # system connectors are allowed, but no connection may use them (checked below)
    elements = system.find("ssd:Elements", NS)
    comps = {}
    if elements is not None:
        for j, el in enumerate(elements, 1):
            if not isinstance(el.tag, str):
                continue
            if el.tag == _q("ssd", "System"):
                raise SSPError(f"{where}: <ssd:System name={el.get('name')!r}> nested in system {sysname!r}; "
                               "sub-systems are not supported, expected a flat system of FMU components")
            if el.tag != _q("ssd", "Component"):
                continue
            cname = _attr(el, "name", where, f"<ssd:Component> #{j}")
            what = f"<ssd:Component name={cname!r}>"
            if cname in comps:
                raise SSPError(f"{where}: {what} appears twice; component names must be unique")
            source = _attr(el, "source", where, what)
            ctype = el.get("type") or "application/x-fmu-sharedlibrary"
            if ctype != "application/x-fmu-sharedlibrary":
                raise SSPError(f"{where}: {what} has type {ctype!r}; expected application/x-fmu-sharedlibrary")
            comp = Component(cname, source, type=ctype)
            for i, c in enumerate(el.findall("ssd:Connectors/ssd:Connector", NS), 1):
                n = _attr(c, "name", where, f"connector #{i} of {what}")
                kind = _attr(c, "kind", where, f"<ssd:Connector name={n!r}> of {what}")
                if kind not in KINDS:
                    raise SSPError(f"{where}: <ssd:Connector name={n!r}> of {what} has kind {kind!r}; "
                                   f"expected one of {', '.join(KINDS)}")
                t = next((t for t in TYPES if c.find(f"ssc:{t}", NS) is not None), None)
                if comp.connector(n) is not None:
                    raise SSPError(f"{where}: {what} has two connectors named {n!r}")
                comp.connectors.append(Connector(n, kind, t))
            for i, b in enumerate(el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS), 1):
                comp.bindings.append(_binding(src, b, f"parameter binding #{i} of {what}", validate))
            comps[cname] = comp
    conns = []
    for i, c in enumerate(system.findall("ssd:Connections/ssd:Connection", NS), 1):
        what = f"<ssd:Connection> #{i}"
        se, sc, ee, ec = (c.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector"))
        for k, v in (("startConnector", sc), ("endConnector", ec)):
            if not v:
                raise SSPError(f"{where}: {what} has no '{k}' attribute; it is required")
        label = f"{what} ({se or sysname}.{sc} -> {ee or sysname}.{ec})"
        if not se or not ee:
            raise SSPError(f"{where}: {label} uses a system-level connector; expected connections between "
                           "components only (libcosim rejects the others)")
        for role, e, cn in (("start", se, sc), ("end", ee, ec)):
            if e not in comps:
                raise SSPError(f"{where}: {label}: {role}Element {e!r} is not a component of system {sysname!r}; "
                               f"expected one of {', '.join(comps) or '(none)'}")
            con = comps[e].connector(cn)
            if con is None:
                raise SSPError(f"{where}: {label}: component {e!r} has no connector {cn!r}; its connectors are "
                               f"{', '.join(x.name for x in comps[e].connectors) or '(none)'}")
        s_con, e_con = comps[se].connector(sc), comps[ee].connector(ec)
        if s_con.kind not in ("output", "calculatedParameter", "inout"):
            raise SSPError(f"{where}: {label} starts at {se}.{sc} of kind {s_con.kind!r}; expected an output")
        if e_con.kind not in ("input", "parameter", "inout"):
            raise SSPError(f"{where}: {label} ends at {ee}.{ec} of kind {e_con.kind!r}; expected an input")
        if s_con.type and e_con.type and s_con.type != e_con.type:
            raise SSPError(f"{where}: {label} connects a {s_con.type} to a {e_con.type}; types must match")
        conn = Connection(se, sc, ee, ec)
        if any(x.end_element == ee and x.end_connector == ec for x in conns):
            raise SSPError(f"{where}: {label}: input {ee}.{ec} is already connected; an input takes one connection")
        conns.append(conn)
    start, stop, step = 0.0, None, None
    de = root.find("ssd:DefaultExperiment", NS)
    if de is not None:
        start = _convert("Real", de.get("startTime", "0"), f"{where}: <ssd:DefaultExperiment> startTime")
        if de.get("stopTime") is not None:
            stop = _convert("Real", de.get("stopTime"), f"{where}: <ssd:DefaultExperiment> stopTime")
        fsa = de.find(f"ssd:Annotations/ssc:Annotation[@type='{OSP_ANNOTATION}']/osp:Algorithm/"
                      "osp:FixedStepAlgorithm", NS)
        if fsa is not None:
            step = _convert("Real", fsa.get("baseStepSize"), f"{where}: <osp:FixedStepAlgorithm> baseStepSize")
    return SystemStructure(name, sysname, comps, conns, start, stop, step, system.get("description"),
                           location=src.location, archive=src.archive)


def _binding(src, b, what, validate):
    source = b.get("source")
    prefix = b.get("prefix") or ""
    if source is not None:
        where = f"{src.where} -> {source}"
        root = _parse(src.read(source), where)
        if validate:
            validate_xml(root, "ssv", where)
        if root.tag != _q("ssv", "ParameterSet"):
            raise SSPError(f"{where} ({what}): root element is {root.tag}; expected <ssv:ParameterSet>")
        ps = _parameter_set(root, where)
    else:
        inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
        if inline is None:
            raise SSPError(f"{src.where}: {what} has neither a 'source' nor inline <ssd:ParameterValues>")
        ps = _parameter_set(inline, f"{src.where} ({what})")
    if prefix:
        ps = ParameterSet(ps.name, {k[len(prefix):]: v for k, v in ps.values.items() if k.startswith(prefix)})
    return source, ps


# ---------------------------------------------------------------------------------------------------------
# writing

def _xml_bytes(root):
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _ssv_root(ps):
    root = etree.Element(_q("ssv", "ParameterSet"), nsmap={"ssv": NS["ssv"]}, version="1.0", name=ps.name)
    params = etree.SubElement(root, _q("ssv", "Parameters"))
    for name, (t, v) in ps.values.items():
        p = etree.SubElement(params, _q("ssv", "Parameter"), name=name)
        etree.SubElement(p, _q("ssv", t), value=_fmt(t, v))
    return root


def write_ssv(path, ps):
    """Write a :class:`ParameterSet` as an ``.ssv`` file."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_bytes(_xml_bytes(_ssv_root(ps)))
    return Path(path)


def _ssd_root(s):
    nsmap = {k: NS[k] for k in ("ssd", "ssc", "ssv", "osp")}
    root = etree.Element(_q("ssd", "SystemStructureDescription"), nsmap=nsmap, version="1.0", name=s.name,
                         generationTool="fdi")
    system = etree.SubElement(root, _q("ssd", "System"), name=s.system)
    if s.description:
        system.set("description", s.description)
    elements = etree.SubElement(system, _q("ssd", "Elements"))
    for c in s.components.values():
        el = etree.SubElement(elements, _q("ssd", "Component"), name=c.name, type=c.type, source=c.source)
        cons = etree.SubElement(el, _q("ssd", "Connectors"))
        for con in c.connectors:
            ce = etree.SubElement(cons, _q("ssd", "Connector"), name=con.name, kind=con.kind)
            if con.type:
                etree.SubElement(ce, _q("ssc", con.type))
        if c.bindings:
            pbs = etree.SubElement(el, _q("ssd", "ParameterBindings"))
            for source, ps in c.bindings:
                pb = etree.SubElement(pbs, _q("ssd", "ParameterBinding"))
                if source is not None:
                    pb.set("source", source)
                else:
                    pv = etree.SubElement(pb, _q("ssd", "ParameterValues"))
                    pv.append(_ssv_root(ps))
    conns = etree.SubElement(system, _q("ssd", "Connections"))
    for c in s.connections:
        etree.SubElement(conns, _q("ssd", "Connection"), startElement=c.start_element,
                         startConnector=c.start_connector, endElement=c.end_element, endConnector=c.end_connector)
    de = etree.SubElement(root, _q("ssd", "DefaultExperiment"), startTime=repr(float(s.start_time)))
    if s.stop_time is not None:
        de.set("stopTime", repr(float(s.stop_time)))
    if s.step_size is not None:
        ann = etree.SubElement(etree.SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                               type=OSP_ANNOTATION)
        alg = etree.SubElement(ann, _q("osp", "Algorithm"))
        etree.SubElement(alg, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(float(s.step_size)))
    return root


def write_ssd(path, system):
    """Write a :class:`SystemStructure` as ``SystemStructure.ssd`` (or ``path`` if it names a file)."""
    path = Path(path)
    if path.is_dir() or not path.suffix:
        path = path / SSD_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(_xml_bytes(_ssd_root(system)))
    return path


def write_system(directory=SSP_DIR, system=None):
    """Write ``SystemStructure.ssd`` and the ``.ssv`` files of ``system`` (default: :func:`robot_system`)
    into ``directory``; returns the paths written."""
    system = robot_system() if system is None else system
    directory = Path(directory)
    out = [write_ssd(directory / SSD_NAME, system)]
    for rel, ps in system.ssv_files.items():
        out.append(write_ssv(directory / rel, ps))
    return out


def pack_ssp(path, fmu_dir, system=None, binding=None):
    """Pack a self-contained ``.ssp`` archive: the SSD, its ``.ssv`` files and the FMUs in ``resources/``.

    Parameters
    ----------
    path : str or Path
        The archive to write.
    fmu_dir : str or Path
        Folder with ``<Component>.fmu`` for every component.
    system : SystemStructure, optional
        Default :func:`robot_system` (bound to ``binding``).
    binding : str, optional
        Name of the paper parameter set the archive's SSD binds (default ``"fault-free"``).

    Returns
    -------
    Path
    """
    if system is None:
        system = robot_system(binding or "fault-free")
    fmu_dir = Path(fmu_dir)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    files = {}
    for c in system.components.values():
        fmu = fmu_dir / PurePosixPath(c.source).name
        if not fmu.is_file():
            raise SSPError(f"cannot pack {path.name}: the FMU of component {c.name!r} is missing; "
                           f"expected {fmu} (build it with `fdi build --out {fmu_dir}`)")
        files[str(PurePosixPath(c.source))] = fmu
    members = {SSD_NAME: _xml_bytes(_ssd_root(system))}
    for rel, ps in system.ssv_files.items():
        members[str(PurePosixPath(rel))] = _xml_bytes(_ssv_root(ps))
    for member, fmu in files.items():
        members[member] = fmu.read_bytes()
    zip_reproducibly(path, members, stored=set(files))  # the same FMUs and system give the same bytes
    return path


# ---------------------------------------------------------------------------------------------------------
# the robot's system

def scenario_file_name(name):
    """File stem of a scenario: ``"fault 1+2"`` -> ``"fault_1-2"`` (as ``fdi paper`` names folders)."""
    return name.replace(" ", "_").replace("+", "-")


def paper_parameter_sets(fault_time=25.0, severity=1.0):
    """The paper's seven scenarios as FaultInjection parameter sets.

    Returns
    -------
    list of (name, ParameterSet)
        ``fault_time1..3`` [s] (1e9: never) and ``severity1..3`` (0: healthy) for
        fault-free, 1, 2, 3, 1+2, 1+3, 2+3.
    """
    out = []
    for name, sc in paper_scenarios(fault_time=fault_time, duration=max(35.0, fault_time + 1.0)):
        out.append((name, fault_parameter_set(name, sc.faults, severity)))
    return out


def fault_parameter_set(name, faults, severity=None):
    """FaultInjection parameters for a list of :class:`fdi.evaluation.Fault`."""
    vals = {}
    by = {f.actuator: f for f in faults}
    for i in (1, 2, 3):
        f = by.get(i)
        vals[f"fault_time{i}"] = float(f.time) if f else 1e9
    for i in (1, 2, 3):
        f = by.get(i)
        vals[f"severity{i}"] = (float(f.severity if severity is None else severity) if f else 0.0)
    return ParameterSet.from_values(name, vals)


#: The FMU of the ``Diagnoser`` component for each diagnoser variant (the same interface either way):
#: the pythonfmu one, or the native C one of :mod:`fdi.fmi.codegen` (needs no Python).
DIAGNOSER_FMUS = {"python": "Diagnoser.fmu", "native": "DiagnoserNative.fmu"}


def robot_system(binding="fault-free", parameter_sets=None, stop_time=35.0, step_size=1e-3, diagnoser="python"):
    """The project's system structure: five components, their connections, the scenario parameter sets.

    Parameters
    ----------
    binding : str
        Name of the parameter set that ``FaultInjection`` is bound to.
    parameter_sets : list of (name, ParameterSet), optional
        FaultInjection parameter sets, one ``.ssv`` each (default: :func:`paper_parameter_sets`).
    stop_time, step_size : float
        ``DefaultExperiment`` stop time and fixed step.
    diagnoser : {"python", "native"}
        Which FMU the ``Diagnoser`` component is (:data:`DIAGNOSER_FMUS`).

    Returns
    -------
    SystemStructure
        With ``ssv_files`` holding every set under ``resources/``.
    """
    sets = paper_parameter_sets() if parameter_sets is None else list(parameter_sets)
    ssv = {f"resources/{scenario_file_name(n)}.ssv": ps for n, ps in sets}
    names = [n for n, _ in sets]
    if binding not in names:
        raise SSPError(f"parameter set {binding!r} is not defined; expected one of {', '.join(names)}")
    comps = {}
    for cname, cons in COMPONENTS.items():
        comps[cname] = Component(cname, f"resources/{cname}.fmu", [Connector(*c) for c in cons])
    if diagnoser not in DIAGNOSER_FMUS:
        raise SSPError(f"diagnoser {diagnoser!r} is not a variant; expected one of {', '.join(DIAGNOSER_FMUS)}")
    comps["Diagnoser"].source = f"resources/{DIAGNOSER_FMUS[diagnoser]}"
    rel = f"resources/{scenario_file_name(binding)}.ssv"
    comps["FaultInjection"].bindings.append((rel, ssv[rel]))
    return SystemStructure("fdi-robot", "RobotFDI", comps, [Connection(*c) for c in CONNECTIONS], 0.0,
                           float(stop_time), float(step_size),
                           description="Three-wheel omnidirectional robot with fault injection, sensor noise, "
                                       "Massoumnia diagnoser and supervisor / tracking controller (fdi)",
                           ssv_files=ssv)


def fmpy_parameter_set(system):
    """The bound parameters of ``system`` as the ``parameter_set`` that ``fmpy.ssp.simulation.simulate_ssp``
    takes (FMPy applies no SSD binding itself; it wants names prefixed ``Component.``)."""
    out = FmpyParameterSet(name="bindings")
    for c in system.components.values():
        for n, (t, v) in c.parameters.items():
            out.parameters.append(Parameter(name=f"{c.name}.{n}", type=t, value=v))
    return out


if __name__ == "__main__":  # regenerate the committed sources: python -m fdi.fmi.ssp
    for p in write_system():
        print(p)
