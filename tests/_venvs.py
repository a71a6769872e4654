"""Venvs for the tests, cached between runs: a venv is made once per (Python, what it holds) and kept under
``$FDI_TEST_VENVS`` (default ``~/.cache/fdi/test-venvs``), so a second run of the suite installs nothing.

A venv is marked complete only once everything is installed (one a killed run left half made is made again);
a lock file serialises workers (pytest-xdist) asking for the same one.
"""

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(os.environ.get("FDI_TEST_VENVS") or Path.home() / ".cache" / "fdi" / "test-venvs")


def cached_venv(packages, pip=False, no_deps=False):
    """The folder of a venv holding ``packages`` (pip requirement specifiers), made on first use.

    ``pip``: keep pip inside the venv (else ``--without-pip``: the venv holds exactly what was installed);
    ``no_deps``: install with ``--no-deps`` (only what is named)."""
    spec = {"python": sys.version, "executable": os.path.realpath(sys.executable), "packages": sorted(packages),
            "pip": pip, "no_deps": no_deps}
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]
    ROOT.mkdir(parents=True, exist_ok=True)
    final = ROOT / key
    with open(ROOT / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (final / ".complete").exists():
            return final
        shutil.rmtree(final, ignore_errors=True)  # a venv a killed run left half made
        subprocess.run([sys.executable, "-m", "venv", *([] if pip else ["--without-pip"]), str(final)], check=True)
        if packages:
            cmd = ([str(final / "bin" / "python"), "-m", "pip"] if pip
                   else [sys.executable, "-m", "pip", "--python", str(final / "bin" / "python")])
            proc = subprocess.run([*cmd, "install", "-q", "--disable-pip-version-check",
                                   *(["--no-deps"] if no_deps else []), *packages], capture_output=True, text=True)
            if proc.returncode:
                shutil.rmtree(final, ignore_errors=True)
                raise RuntimeError(f"pip install {' '.join(packages)}: {proc.stderr[-2000:]}")
        (final / "spec.json").write_text(json.dumps(spec, indent=1))
        (final / ".complete").write_text("")
        return final


#: fmu-manipulation-toolbox, the FMI checker the tests run (FMI 2.0 and 3.0).
FMUTOOL = ["fmu-manipulation-toolbox==2.0"]

# its command line `fmutool -input FMU -check`, run on each FMU in one process of its venv (the tool's own entry
# point, as the command runs it; a process per FMU would cost its start-up each time)
_FMUTOOL_CHECKS = r"""
import contextlib, io, json, sys
from fmu_manipulation_toolbox.cli.fmutool import fmutool
out = {}
for path in sys.argv[1:]:
    buf = io.StringIO()
    sys.argv = ["fmutool", "-input", path, "-check"]
    code = 0
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            fmutool()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out[path] = [code, buf.getvalue()]
print(json.dumps(out))
"""


def fmutool_checks(paths):
    """``{path: (exit status, what it printed)}`` of ``fmutool -input <path> -check`` for each FMU of ``paths``."""
    venv = cached_venv(FMUTOOL, pip=True)
    paths = [str(p) for p in paths]
    proc = subprocess.run([str(venv / "bin" / "python"), "-c", _FMUTOOL_CHECKS, *paths], capture_output=True,
                          text=True, timeout=900)
    if proc.returncode != 0 or not proc.stdout.strip():
        raise RuntimeError(f"fmutool checks failed to run (status {proc.returncode}): {proc.stderr[-2000:]}")
    found = json.loads(proc.stdout.strip().splitlines()[-1])
    return {Path(p): (found[p][0], found[p][1]) for p in paths}
