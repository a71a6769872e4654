"""Benchmark: the start-up of a designing ``fdi`` command with its pole placements kept, against placing anew.

``fdi design`` and ``fdi simulate --duration 1 --no-plot`` (the body-frame bank) as processes, timed alternately in
the same invocation so that a busy machine slows all alike: each with an empty placement folder (``FDI_CACHE_DIR``
a fresh temporary folder: scipy.signal is imported and the poles placed) and with the folder the first run filled
(the gains read back; scipy.signal never imported).  Each time is the best of ``--repeat``, wall clock and CPU of
the process.

    python benchmarks/bench_startup.py [--repeat 5]
"""

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

COMMANDS = {"fdi design": ["design"], "fdi simulate": ["simulate", "--duration", "1", "--no-plot"]}


def timed(argv, cache, out):
    env = {**os.environ, "FDI_CACHE_DIR": cache}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fdi", *argv, *(["--out", out] if argv[0] != "design" else [])],
                   check=True, capture_output=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        kept = os.path.join(tmp, "kept")
        for argv in COMMANDS.values():  # fill the kept folder (and Numba's cache) once
            timed(argv, kept, os.path.join(tmp, "out"))
        best = {}
        for k in range(a.repeat):
            for name, argv in COMMANDS.items():
                for mode in ("placed anew", "kept"):
                    cache = kept if mode == "kept" else os.path.join(tmp, f"empty{k}")
                    wall, cpu = timed(argv, cache, os.path.join(tmp, "out"))
                    w, c = best.get((name, mode), (float("inf"), float("inf")))
                    best[(name, mode)] = (min(w, wall), min(c, cpu))
    print(f"{'command':<14} {'placements':<12} {'wall [s]':>9} {'CPU [s]':>8}")
    for (name, mode), (w, c) in best.items():
        print(f"{name:<14} {mode:<12} {w:9.2f} {c:8.2f}")
    for name in COMMANDS:
        (w0, c0), (w1, c1) = best[(name, "placed anew")], best[(name, "kept")]
        print(f"{name}: kept placements {w0 / w1:.2f}x faster (wall), {c0 / c1:.2f}x less CPU")


if __name__ == "__main__":
    main()
