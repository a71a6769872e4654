"""The Modelica Reference FMUs (github.com/modelica/Reference-FMUs, BSD-2), FMI 2.0 and 3.0 builds, for the tests.

No package on PyPI ships them prebuilt (fmpy's wheel has none; there is no reference-fmus distribution), and this
repository vendors none of their code.  So :func:`reference_fmus` takes

1. a cached build: ``$FDI_REFERENCE_FMUS`` (default ``~/.cache/fdi/reference-fmus``) with ``2.0/<Model>.fmu`` and
   ``3.0/<Model>.fmu``, made once by step 2;
2. else a build from the source tree that ``FDI_REFERENCE_FMUS_SRC`` names (a checkout of the repository above):
   ``cmake -S SRC -B BUILD -DFMI_VERSION=2`` (and 3), ``cmake --build BUILD``, its ``fmus/*.fmu`` into the cache;
3. else None with the reason, which the tests skip with.
"""

import fcntl
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(os.environ.get("FDI_REFERENCE_FMUS") or Path.home() / ".cache" / "fdi" / "reference-fmus")
VERSIONS = ("2.0", "3.0")


def _complete(root):
    return all((root / v / ".complete").exists() for v in VERSIONS)


def reference_fmus():
    """``(folder, None)`` with ``2.0/`` and ``3.0/`` of built Reference FMUs, or ``(None, why not)``."""
    if _complete(ROOT):
        return ROOT, None
    src = os.environ.get("FDI_REFERENCE_FMUS_SRC")
    if not src:
        return None, (f"the Modelica Reference FMUs are not built: no build in {ROOT} and FDI_REFERENCE_FMUS_SRC "
                      "does not name a checkout of github.com/modelica/Reference-FMUs to build them from")
    src = Path(src)
    cm = src / "CMakeLists.txt"
    if not cm.is_file() or "Reference-FMUs" not in cm.read_text(errors="replace"):
        return None, f"FDI_REFERENCE_FMUS_SRC={src} is not a checkout of the Reference FMUs (no CMakeLists.txt of theirs)"
    if shutil.which("cmake") is None:
        return None, "cmake is not installed: the Reference FMUs cannot be built"
    ROOT.mkdir(parents=True, exist_ok=True)
    with open(ROOT / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # pytest-xdist workers build once
        for v in VERSIONS:
            if (ROOT / v / ".complete").exists():
                continue
            with tempfile.TemporaryDirectory(prefix="fdi-reference-fmus-") as tmp:
                for cmd in (["cmake", "-S", str(src), "-B", tmp, f"-DFMI_VERSION={v[0]}"],
                            ["cmake", "--build", tmp, "-j", "2"]):
                    proc = subprocess.run(cmd, capture_output=True, text=True)
                    if proc.returncode != 0:
                        raise RuntimeError(f"{' '.join(cmd)} failed:\n{(proc.stdout + proc.stderr)[-3000:]}")
                out = ROOT / v
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir()
                for fmu in sorted((Path(tmp) / "fmus").glob("*.fmu")):
                    shutil.copy2(fmu, out / fmu.name)
                (out / ".complete").write_text(str(src))
    return ROOT, None
