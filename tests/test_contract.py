"""The plant contract check (fdi.fmi.contract) on FMUs really built by pythonfmu in tmp_path."""

import xml.etree.ElementTree as ET
import zipfile

import pytest
from _plantfmu import build_plant_fmu, contract_variables

from fdi.fmi.contract import (
    MappingError,
    PlantContractError,
    check_plant,
    load_mapping,
    parse_mapping,
    read_ssm_mapping,
    require_plant,
    same_unit,
)


def edit_model_description(fmu, out, edit):
    """Copy ``fmu`` to ``out`` with its modelDescription.xml changed by ``edit(root)`` (as another tool would
    write it: unit attributes, UnitDefinitions, TypeDefinitions)."""
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                root = ET.fromstring(data)
                edit(root)
                data = ET.tostring(root, encoding="utf-8", xml_declaration=True)
            zout.writestr(item, data)
    return out


@pytest.fixture(scope="module")
def good_fmu(tmp_path_factory):
    return build_plant_fmu(tmp_path_factory.mktemp("good"), "GoodPlant", contract_variables())


def test_a_plant_that_fits_has_no_problems(good_fmu):
    rep = check_plant(good_fmu)
    assert rep.ok and rep.problems == []
    # pythonfmu writes no InitialUnknowns: FMPy's complaint about it is a warning, not a problem
    assert any("InitialUnknowns" in w for w in rep.warnings)
    assert rep.mapping["tau1"] == "tau1" and rep.mapping["M"] == "M" and "Rw" not in rep.mapping
    assert require_plant(good_fmu) is not None


def test_missing_output_is_named(tmp_path):
    fmu = build_plant_fmu(tmp_path, "NoVphi", contract_variables(drop=("Vphi",)))
    rep = check_plant(fmu)
    assert rep.problems == ["output Vphi [rad/s] (true state Vphi) is missing"]


def test_output_declared_as_parameter_is_named(tmp_path):
    fmu = build_plant_fmu(tmp_path, "XParam", contract_variables(
        change={"X": ("X", "parameter", "fixed", "true X [m]", "Real")}))
    rep = check_plant(fmu)
    assert rep.problems == ["output X has causality 'parameter'; expected 'output'"]
    with pytest.raises(PlantContractError, match=r"1 problem:\n  - output X has causality 'parameter'"):
        rep.raise_for_problems()


def test_every_problem_is_collected(tmp_path):
    fmu = build_plant_fmu(tmp_path, "ManyWrong", contract_variables(drop=("tau3", "VY0"), change={
        "Y": ("Y", "output", None, "true Y [mm]", "Real"),
        "tau2": ("tau2", "input", "discrete", "torque on wheel 2 [N.m]", "Integer"),
        "M": ("M", "parameter", "fixed", "mass [g]", "Real")}))
    with pytest.raises(PlantContractError) as err:
        require_plant(fmu)
    assert err.value.problems == [
        "input tau2 has type 'Integer'; expected 'Real'",
        "input tau3 [N.m] (torque applied to wheel 3) is missing",
        "output Y has unit 'mm' (from its description); expected 'm'",
        "parameter VY0 [m/s] (initial VY) is missing",
        "parameter M has unit 'g' (from its description); expected 'kg'",
    ]
    assert "5 problems" in str(err.value)


def test_missing_units_are_warnings(tmp_path):
    fmu = build_plant_fmu(tmp_path, "NoUnits", contract_variables(
        change={"phi": ("phi", "output", None, "heading", "Real")}))
    rep = check_plant(fmu)
    assert rep.ok
    assert "output phi states no unit (expected rad); assumed to be rad" in rep.warnings


def test_units_of_other_tools_unit_attribute_and_declared_type(good_fmu, tmp_path):
    """FMUs from Modelica/Simulink carry units in the unit attribute or a declaredType: read both."""
    def edit(root):
        ud = ET.Element("UnitDefinitions")      # FMI 2.0: every unit used must be defined here
        for uname, base in (("Nm_custom", dict(kg="1", m="2", s="-2")), ("N.m", dict(kg="1", m="2", s="-2")),
                            ("m", dict(m="1")), ("mm", dict(m="1", factor="0.001")), ("m/s", dict(m="1", s="-1"))):
            ET.SubElement(ud, "Unit", name=uname).append(ET.Element("BaseUnit", **base))
        td = ET.Element("TypeDefinitions")
        st = ET.SubElement(td, "SimpleType", name="Modelica.Units.SI.Velocity")
        ET.SubElement(st, "Real", unit="m/s")
        st = ET.SubElement(td, "SimpleType", name="Modelica.Units.SI.Length")
        ET.SubElement(st, "Real", unit="mm")
        i = list(root).index(root.find("LogCategories"))
        root.insert(i, td)              # FMI 2.0 order: ..., UnitDefinitions, TypeDefinitions, LogCategories
        root.insert(i, ud)
        for sv in root.find("ModelVariables"):
            sv.attrib.pop("description", None)
            real = sv.find("Real")
            n = sv.get("name")
            if n == "tau1":
                real.set("unit", "Nm_custom")     # only known through its BaseUnit
            elif n in ("tau2", "tau3"):
                real.set("unit", "N.m")
            elif n in ("VX", "VY", "VX0", "VY0"):
                real.set("declaredType", "Modelica.Units.SI.Velocity")
            elif n == "X":
                real.set("declaredType", "Modelica.Units.SI.Length")
            elif n == "Y":
                real.set("unit", "m")
    fmu = edit_model_description(good_fmu, tmp_path / "Other.fmu", edit)
    rep = check_plant(fmu, validate=False)
    assert rep.problems == ["output X has unit 'mm' (from its declaredType 'Modelica.Units.SI.Length'); "
                            "expected 'm'"]
    unitless = {w.split(" states")[0] for w in rep.warnings if "states no unit" in w}
    assert unitless == {"output phi", "output Vphi", "parameter X0", "parameter Y0", "parameter phi0",
                        "parameter Vphi0", "parameter M"}


def test_model_exchange_only_and_not_an_fmu(good_fmu, tmp_path):
    def edit(root):
        cs = root.find("CoSimulation")
        root.remove(cs)
        root.insert(0, ET.Element("ModelExchange", modelIdentifier=cs.get("modelIdentifier")))
    me = edit_model_description(good_fmu, tmp_path / "ME.fmu", edit)
    assert check_plant(me, validate=False).problems == [
        "the FMU has no co-simulation interface (model exchange only); expected FMI 2.0 co-simulation"]
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    assert check_plant(junk).problems == [f"{junk} is not an FMU (not a ZIP archive)"]
    assert check_plant(tmp_path / "none.fmu").problems == [f"{tmp_path / 'none.fmu'} does not exist; "
                                                           "expected a plant FMU file"]


RENAME = {"tau1": "torque_1", "tau2": "torque_2", "tau3": "torque_3", "X": "pos_x", "phi": "heading"}


def test_renamed_plant_with_map_option(tmp_path):
    fmu = build_plant_fmu(tmp_path, "Renamed", contract_variables(rename=RENAME))
    bare = check_plant(fmu)
    assert "input tau1 [N.m] (torque applied to wheel 1) is missing" in bare.problems
    assert len(bare.problems) == 5
    spec = ",".join(f"{k}={v}" for k, v in RENAME.items())
    rep = check_plant(fmu, parse_mapping(spec))
    assert rep.ok, rep.problems
    assert rep.mapping["tau1"] == "torque_1" and rep.mapping["Y"] == "Y"
    wrong = check_plant(fmu, {**RENAME, "X": "heading"})
    assert "contract variables 'X' and 'phi' are both mapped to 'heading'" in wrong.problems
    assert "output X (mapped to 'heading') has unit 'rad' (from its description); expected 'm'" in wrong.problems
    assert check_plant(fmu, {"Z": "pos_x"}).problems[0].startswith("mapping names 'Z', which is not a contract")


def write_ssm(path, mapping):
    entries = "\n".join(f'  <ssm:MappingEntry source="{k}" target="{v}"/>' for k, v in mapping.items())
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                    '<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"'
                    f' version="1.0">\n{entries}\n</ssm:ParameterMapping>\n')
    return path


def test_renamed_plant_with_ssm_file(tmp_path):
    fmu = build_plant_fmu(tmp_path, "RenamedSsm", contract_variables(rename=RENAME))
    ssm = write_ssm(tmp_path / "plant.ssm", RENAME)
    assert read_ssm_mapping(ssm) == RENAME
    assert check_plant(fmu, load_mapping(ssm=ssm)).ok
    # --map entries win over the file's
    assert load_mapping("X=x2", ssm)["X"] == "x2"


def test_bad_mappings_are_rejected(tmp_path):
    with pytest.raises(MappingError, match="'tau1' is not of the form contract=theirs"):
        parse_mapping("tau1")
    with pytest.raises(MappingError, match="maps 'X' twice"):
        parse_mapping("X=a,X=b")
    bad = tmp_path / "bad.ssm"
    bad.write_text('<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"'
                   ' version="1.0"><ssm:MappingEntry source="X"/></ssm:ParameterMapping>')
    with pytest.raises(MappingError, match="is not a valid SSP 1.0 parameter mapping"):
        read_ssm_mapping(bad)
    with pytest.raises(MappingError, match="does not exist"):
        read_ssm_mapping(tmp_path / "missing.ssm")
    lin = tmp_path / "lin.ssm"
    lin.write_text('<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"'
                   ' xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0">'
                   '<ssm:MappingEntry source="X" target="x"><ssc:LinearTransformation factor="1000"/>'
                   '</ssm:MappingEntry></ssm:ParameterMapping>')
    with pytest.raises(MappingError, match="has a transformation"):
        read_ssm_mapping(lin)


@pytest.mark.parametrize("a,b,same", [("N.m", "Nm", True), ("N*m", "kg.m2.s-2", True), ("m/s", "m.s-1", True),
                                      ("kg.m2", "kg.m^2", True), ("N.m.s/rad", "kg.m2/s/rad", True),
                                      ("1", "-", True), ("rad/s", "1/s", False), ("mm", "m", False),
                                      ("deg", "rad", False), ("m/s", "km/h", False)])
def test_units_compare_by_dimension_and_scale(a, b, same):
    assert same_unit(a, b) is same


def test_unknown_unit_is_a_problem(tmp_path):
    fmu = build_plant_fmu(tmp_path, "Furlong", contract_variables(
        change={"X": ("X", "output", None, "true X [furlong]", "Real")}))
    assert check_plant(fmu).problems == ["output X has unit 'furlong' (from its description), which fdi cannot "
                                         "read; expected 'm'"]
