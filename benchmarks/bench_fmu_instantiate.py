"""What an FMU costs to instantiate, and what it loads: each pythonfmu FMU of one or two builds, in fresh processes.

Each sample is a new Python process (FMPy): extract is done once beforehand, then the process loads the FMU's
binary, instantiates it, sets up the experiment and leaves initialisation mode; the time from the process's
start to that point is measured inside it, with the third-party top-level modules the process then holds.
With ``--before DIR`` the two builds run interleaved in one run (the machine's noise hits both alike) and the
ratio before / after is printed per FMU.

    PYTHONPATH=. python benchmarks/bench_fmu_instantiate.py --after fmus [--before OLD_FMUS] [--repeat 7]

Build the "before" FMUs from an older checkout (``git worktree add /tmp/old REV`` then
``PYTHONPATH=/tmp/old python -c "from fdi.fmi.build import build_fmus; build_fmus('/tmp/old_fmus')"``).
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from fmpy import extract

NAMES = ["RobotPlant", "RobotPlantLinear", "RobotPlantHiFi", "FaultInjection", "SensorNoise", "Supervisor",
         "Diagnoser"]

CHILD = r"""
import sys, time
t0 = time.perf_counter()
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
before = set(m.split(".")[0] for m in sys.modules)
unzipdir = sys.argv[1]
md = read_model_description(unzipdir)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="bench")
t1 = time.perf_counter()
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
t2 = time.perf_counter()
heavy = sorted(m for m in ("numpy", "scipy", "numba", "llvmlite", "matplotlib", "control", "PIL")
               if m in sys.modules)
fmu.terminate()
fmu.freeInstance()
import json
print(json.dumps({"instantiate": t2 - t1, "total": t2 - t0, "loaded": heavy}))
"""


def sample(unzipdir):
    out = subprocess.run([sys.executable, "-c", CHILD, str(unzipdir)], capture_output=True, text=True, check=True,
                         timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--after", type=Path, default=Path("fmus"), help="folder of the FMUs to measure")
    ap.add_argument("--before", type=Path, help="folder of an older build to compare with, in the same run")
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args(argv)
    builds = {"after": a.after} if a.before is None else {"before": a.before, "after": a.after}
    with tempfile.TemporaryDirectory() as tmp:
        dirs = {(b, n): extract(str(d / f"{n}.fmu"), unzipdir=str(Path(tmp) / b / n))
                for b, d in builds.items() for n in NAMES}
        for d in dirs.values():  # warm the file cache and any compile cache once
            sample(d)
        times = {k: [] for k in dirs}
        loaded = {}
        for _ in range(a.repeat):
            for n in NAMES:
                for b in builds:
                    s = sample(dirs[b, n])
                    times[b, n].append(s["instantiate"])
                    loaded[b, n] = s["loaded"]
    print(f"{'FMU':<17}" + "".join(f"{b + ' (ms)':>13}" for b in builds) + ("   ratio" if len(builds) > 1 else "")
          + "   modules loaded (after" + (" / before" if len(builds) > 1 else "") + ")")
    for n in NAMES:
        med = {b: statistics.median(times[b, n]) for b in builds}
        row = f"{n:<17}" + "".join(f"{med[b] * 1e3:>13.0f}" for b in builds)
        if len(builds) > 1:
            row += f"{med['before'] / med['after']:>8.1f}"
        row += "   " + ",".join(loaded["after", n])
        if len(builds) > 1:
            row += " / " + ",".join(loaded["before", n])
        print(row)
    print(f"(median of {a.repeat} fresh processes each, instantiate + setup + initialisation; builds interleaved)")


if __name__ == "__main__":
    main()
