"""The FMU builder: discovery of fmu_src/ folders, ensure_fmus, errors, the CLI."""

import os
import shutil
import time

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fdi.cli import main
from fdi.fmi.build import BuildError, build_fmus, discover, ensure_fmus, find_fmu_src


@pytest.fixture()
def src(tmp_path):
    """A private copy of fmu_src/ with a drop-in FMU folder whose script nobody told the builder about."""
    dst = tmp_path / "fmu_src"
    shutil.copytree(find_fmu_src(), dst, ignore=shutil.ignore_patterns("__pycache__"))
    plant = (dst / "RobotPlant" / "RobotPlant.py").read_text()
    (dst / "PlantCopy").mkdir()
    (dst / "PlantCopy" / "PlantCopy.py").write_text(plant.replace("class RobotPlant(", "class PlantCopy("))
    (dst / "notes").mkdir()  # a folder without a script is not an FMU
    return dst


def test_discover_finds_every_slave_folder(src):
    found = discover(src)
    assert {"RobotPlant", "Diagnoser", "FaultInjection", "SensorNoise", "Supervisor", "PlantCopy"} <= set(found)
    assert "notes" not in found
    assert all(p.name == f"{n}.py" for n, p in found.items())


def test_a_dropped_in_folder_is_built_without_editing_the_builder(src, tmp_path):
    built = build_fmus(tmp_path / "out", names=["PlantCopy"], src=src)
    assert list(built) == ["PlantCopy"]
    assert validate_fmu(str(built["PlantCopy"])) == []
    md = read_model_description(str(built["PlantCopy"]))
    assert md.coSimulation.modelIdentifier == "PlantCopy"


def test_ensure_fmus_builds_only_what_is_stale(src, tmp_path):
    out = tmp_path / "out"
    paths = ensure_fmus(out, names=["RobotPlant", "Supervisor"], src=src)
    first = {n: p.stat().st_mtime_ns for n, p in paths.items()}
    ensure_fmus(out, names=["RobotPlant", "Supervisor"], src=src)
    assert {n: p.stat().st_mtime_ns for n, p in paths.items()} == first  # up to date: nothing rebuilt
    script = src / "Supervisor" / "Supervisor.py"
    later = time.time() + 5
    os.utime(script, (later, later))
    ensure_fmus(out, names=["RobotPlant", "Supervisor"], src=src)
    assert paths["RobotPlant"].stat().st_mtime_ns == first["RobotPlant"]
    assert paths["Supervisor"].stat().st_mtime_ns != first["Supervisor"]
    assert not list(out.glob(".*"))  # no temporary files left


def test_a_class_named_otherwise_than_its_folder_is_an_error(src):
    (src / "Odd").mkdir()
    (src / "Odd" / "Odd.py").write_text("from pythonfmu import Fmi2Slave\n\n\nclass Even(Fmi2Slave):\n    pass\n")
    with pytest.raises(BuildError, match=r"defines class Even\(Fmi2Slave\); expected class Odd\(Fmi2Slave\)"):
        discover(src)


def test_unknown_names_and_missing_sources_are_errors(src, tmp_path, monkeypatch):
    with pytest.raises(BuildError, match="no FMU source named 'Nope'; fmu_src has .*RobotPlant"):
        build_fmus(tmp_path / "out", names=["Nope"], src=src)
    import fdi.fmi.build
    monkeypatch.delenv("FDI_FMU_SRC", raising=False)
    monkeypatch.setattr(fdi.fmi.build, "_checkout_fmu_src", lambda: tmp_path / "site-packages" / "fmu_src")
    with pytest.raises(BuildError, match="fmu_src/ .* not found; looked in .*site-packages/fmu_src"):
        find_fmu_src()
    monkeypatch.setenv("FDI_FMU_SRC", str(src))
    assert find_fmu_src() == src.resolve()


def test_a_failing_build_names_the_fmu(src, tmp_path):
    (src / "Broken").mkdir()
    (src / "Broken" / "Broken.py").write_text("from pythonfmu import Fmi2Slave\n\n\nclass Broken(Fmi2Slave):\n"
                                              "    def __init__(self, **kw):\n        raise RuntimeError('boom')\n\n"
                                              "    def do_step(self, t, dt):\n        return True\n")
    with pytest.raises(BuildError, match="building Broken from .*Broken.py failed: RuntimeError: boom"):
        build_fmus(tmp_path / "out", names=["Broken"], src=src)


def test_fdi_build_command(src, tmp_path, capsys):
    assert main(["build", "--out", str(tmp_path / "cli"), "--only", "Supervisor,FaultInjection",
                 "--src", str(src)]) == 0
    out = capsys.readouterr().out
    assert "Supervisor" in out and "built 2 FMU(s)" in out
    assert sorted(p.name for p in (tmp_path / "cli").glob("*.fmu")) == ["FaultInjection.fmu", "Supervisor.fmu"]
    assert not list((tmp_path / "cli").glob("*.ssp"))  # a system is packed only when all its FMUs are there
    assert main(["build", "--out", str(tmp_path / "cli"), "--only", "Nope", "--src", str(src)]) == 2
    assert "no FMU source named 'Nope'" in capsys.readouterr().err


def test_a_full_build_packs_both_systems(fmu_dir):
    """conftest's build: the FMUs, DiagnoserNative and RobotSystem.ssp / RobotSystemNative.ssp with them inside."""
    import zipfile

    from fdi.fmi.build import SYSTEM_SSP
    from fdi.fmi.ssp import read_ssd
    for diagnoser, name in SYSTEM_SSP.items():
        if diagnoser == "native" and not (fmu_dir / "DiagnoserNative.fmu").exists():
            continue
        system = read_ssd(fmu_dir / name, validate=True)
        with zipfile.ZipFile(fmu_dir / name) as z:
            for c in system.components.values():
                assert z.read(c.source) == (fmu_dir / c.source.split("/")[-1]).read_bytes()
        assert system.components["Diagnoser"].source.endswith("DiagnoserNative.fmu" if diagnoser == "native"
                                                              else "/Diagnoser.fmu")
