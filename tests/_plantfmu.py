"""Helpers for tests that build plant FMUs of their own with pythonfmu (in tmp_path)."""

import subprocess
import sys
import textwrap
from pathlib import Path

import fdi

STATES = [("X", "m"), ("Y", "m"), ("phi", "rad"), ("VX", "m/s"), ("VY", "m/s"), ("Vphi", "rad/s")]
FDI_DIR = Path(fdi.__file__).resolve().parent


def contract_variables(rename=None, drop=(), change=None):
    """(name, causality, variability, description, type) of a plant that fits the contract."""
    rename, change = rename or {}, change or {}
    out = [(f"tau{i}", "input", None, f"torque on wheel {i} [N.m]", "Real") for i in (1, 2, 3)]
    out += [(n, "output", None, f"true {n} [{u}]", "Real") for n, u in STATES]
    out += [(n + "0", "parameter", "fixed", f"initial {n} [{u}]", "Real") for n, u in STATES]
    out += [("M", "parameter", "tunable", "mass [kg]", "Real")]
    out = [change.get(v[0], v) for v in out if v[0] not in drop]
    return [(rename.get(v[0], v[0]),) + tuple(v[1:]) for v in out]


def build_plant_fmu(tmp_path, name, variables, step="pass", init="", methods="", bundle_fdi=False):
    """Build a pythonfmu FMU ``name`` with the given variables into ``tmp_path``.

    pythonfmu imports each FMU's slave module by its name into the one interpreter: two different
    FMUs with the same name cannot run in one process (the second gets the first's class), so
    every test FMU needs a name of its own across the whole suite (other test files build
    ``Renamed``, ``Int``, ...).

    ``step`` is the body of ``do_step(self, t, dt)``, ``init`` extra lines at the end of
    ``__init__``, ``methods`` further method definitions; with ``bundle_fdi`` the fdi package
    goes into the FMU's resources (as fdi build does).
    """
    lines = []
    for vname, caus, var, desc, typ in variables:
        lines.append(f"self.{vname} = {'0.5' if typ == 'Real' else '0'}")
        v = "" if var is None else f", variability=Fmi2Variability.{var}"
        lines.append(f"self.register_variable({typ}({vname!r}, causality=Fmi2Causality.{caus}{v}, "
                     f"description={desc!r}))")
    src = ("import sys\nfrom pathlib import Path\n"
           "sys.path.insert(0, str(Path(__file__).resolve().parent))\n"
           "from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real\n"
           "from pythonfmu.enums import Fmi2Status\n\n\n"
           f"class {name}(Fmi2Slave):\n"
           "    description = 'plant built by a test'\n\n"
           "    def __init__(self, **kwargs):\n"
           "        super().__init__(**kwargs)\n"
           + "".join(f"        {ln}\n" for ln in lines)
           + textwrap.indent(textwrap.dedent(init), " " * 8) + "\n"
           + textwrap.indent(textwrap.dedent(methods), " " * 4) + "\n"
           + "\n    def do_step(self, t, dt):\n"
           + textwrap.indent(textwrap.dedent(step), " " * 8) + "\n"
           "        return True\n")
    work = Path(tmp_path) / f"src_{name}"
    work.mkdir()
    (work / f"{name}.py").write_text(src)
    extra = [str(FDI_DIR)] if bundle_fdi else []
    proc = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(work / f"{name}.py"), "-d",
                           str(tmp_path)] + extra, capture_output=True, text=True, cwd=work)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return Path(tmp_path) / f"{name}.fmu"
