"""The FMUs and the packed systems in FMI tools nobody here wrote, each installed from the package index into a
venv of its own (they pin what they need; the venvs are cached between runs): fmu-manipulation-toolbox's checker and Vico/ECOS (``ecospy``).

libcosim (``libcosimpy``) is in the dev extra and runs in tests/test_cosim.py, test_native.py and
test_native_system.py; FMPy's command line runs every FMU in ``.ci/run``.
"""

import json
import subprocess
import sys
import zipfile

import pytest
from _env import clean_env  # tests/_env.py
from _venvs import FMUTOOL, cached_venv, fmutool_checks  # tests/_venvs.py

from fdi.fmi.build import SYSTEM_SSP
from fdi.fmi.master import CoSimulation
from fdi.fmi.native_system import ensure_native_system

H = 1e-3
#: What each tool's venv holds (tbb: Intel TBB's libtbb.so.12, which ecospy's libecosc.so links and Debian
#: ships as libtbb12; the wheel puts it in the venv's lib/).
TOOLS = {"fmutool": FMUTOOL, "ecos": ["ecospy==0.7.2", "tbb==2023.2.0"]}


@pytest.fixture(scope="module")
def tool():
    """``tool(name) -> venv folder`` with :data:`TOOLS` ``[name]`` installed (with their dependencies), cached
    between runs (tests/_venvs.py)."""
    def make(name):
        try:
            return cached_venv(TOOLS[name], pip=True)
        except RuntimeError as exc:
            pytest.fail(str(exc))
    return make


def test_fmu_manipulation_toolbox_finds_every_fmu_compliant(fmu_dir, tool, tmp_path):
    """Every FMU of a build (the seven pythonfmu ones and DiagnoserNative) and the four native system ones."""
    tool("fmutool")
    ensure_native_system(tmp_path)
    fmus = sorted(fmu_dir.glob("*.fmu")) + sorted(tmp_path.glob("*.fmu"))
    assert len(fmus) >= 12, [f.name for f in fmus]
    for fmu, (status, out) in fmutool_checks(fmus).items():
        assert status == 0, out
        assert "This FMU seems to be compliant with FMI-2.0" in out and "No semantic error" in out, out


def test_the_checker_does_fail_a_wrong_fmu(fmu_dir, tool, tmp_path):
    """The check above can fail: a parameter turned into an output is two errors and a non-zero status."""
    src, bad = fmu_dir / "FaultInjection.fmu", tmp_path / "FaultInjection.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'causality="parameter"', b'causality="output"', 1)
            zout.writestr(item, data)
    tool("fmutool")
    status, out = fmutool_checks([bad])[bad]
    assert status != 0 and "cannot be combined" in out, out


ECOS_RUN = """
import json, sys
from ecospy import EcosSimulation
with EcosSimulation(ssp_path=sys.argv[1], step_size={h}) as sim:
    sim.set_real("FaultInjection::fault_time1", 0.1)   # ECOS applies no parameter binding of its own
    sim.set_real("FaultInjection::severity1", 1.0)
    sim.init()
    latched = {{}}
    for k in range(300):
        sim.step()
        for i in (1, 2, 3):
            if i not in latched and sim.get_bool(f"Diagnoser::fault{{i}}"):
                latched[i] = k + 1
    print(json.dumps(latched))
"""


@pytest.mark.parametrize("diagnoser", sorted(SYSTEM_SSP))
def test_ecos_runs_the_packed_system_as_our_jacobi_master(fmu_dir, tool, tmp_path, diagnoser):
    """ECOS (a C++ master, Jacobi) runs fdi build's archive, the pythonfmu FMUs loaded into the Python that runs
    ecospy (ours: it has what the FMUs need), fault 1 at 0.1 s: the same latch step as our Jacobi order (measured:
    after the step to 0.133 s) and no other flag."""
    archive = fmu_dir / SYSTEM_SSP[diagnoser]
    if not archive.exists():
        pytest.skip(f"{archive.name} was not built")
    venv = tool("ecos")
    site = next((venv / "lib").glob("python3*/site-packages"))
    script = tmp_path / "ecos_run.py"
    script.write_text(ECOS_RUN.format(h=H))
    env = clean_env(tmp_path, PYTHONPATH=str(site), LD_LIBRARY_PATH=str(venv / "lib"))
    proc = subprocess.run([sys.executable, str(script), str(archive)], capture_output=True, text=True, env=env,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    latched = {int(k): v for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items()}
    with CoSimulation(archive) as cs:
        res = cs.run(0.3, H, parameters={"FaultInjection.fault_time1": 0.1, "FaultInjection.severity1": 1.0},
                     record=["Diagnoser.fault1", "Diagnoser.fault2", "Diagnoser.fault3"], order="jacobi")
    ours = next(k for k, v in enumerate(res.data["Diagnoser.fault1"]) if v)
    assert set(latched) == {1}, latched
    assert latched[1] == ours, (latched, ours)
    assert not any(res.data["Diagnoser.fault2"]) and not any(res.data["Diagnoser.fault3"])

