"""Co-simulation speed: one 35 s scenario (faults 1+3 at 25 s) at 1 ms with the five pythonfmu FMUs.

Prints macro steps per second and the master's overhead, measured in the same run:

    overhead = wall time of the stepping loop / sum of the FMUs' fmi2DoStep times   (target <= 1.3)

and, to show where the rest goes, the time spent inside the FMUs' fmi2Get*/fmi2Set* calls
(measured in a second, instrumented run of the same scenario: one pythonfmu get or set costs
several microseconds, inside the FMU).

    PYTHONPATH=. python benchmarks/bench_cosim.py [--fmus DIR] [--duration 35] [--order gauss-seidel] [--moving]

``--moving`` runs the moving robot instead: a figure-eight (size 0.5 m, peak speed 0.05 m/s) followed by the
tracking controller in the Supervisor, with the decoupled (body-frame) Diagnoser and the hold stop.
"""

import argparse
import time
from pathlib import Path

from fdi.fmi.master import CoSimulation
from fdi.simulation import Scenario, parse_faults
from fdi.studies.cosim import cosim_scenario, ensure_system_fmus
from fdi.trajectory import FigureEight


def _io_time(cs, sc, order):
    """Seconds spent in get/set calls, by wrapping every FMI get/set function of the libraries."""
    import fdi.fmi.master_instances as C
    import fdi.fmi.master_loop as L
    spent = [0.0]
    orig = C._Instance.__init__

    def init(self, *a, **kw):
        orig(self, *a, **kw)
        dll = self.fmu.dll
        for name in ("fmi2GetReal", "fmi2SetReal", "fmi2GetBoolean", "fmi2SetBoolean", "fmi2GetInteger",
                     "fmi2SetInteger"):
            fn = getattr(dll, name)

            def timed(*args, _fn=fn):
                a = time.perf_counter()
                r = _fn(*args)
                spent[0] += time.perf_counter() - a
                return r
            timed.argtypes = fn.argtypes
            self._wrapped = getattr(self, "_wrapped", {})
            self._wrapped[name] = timed

    class _Dll:  # a view of the library that returns the timed functions
        def __init__(self, dll, wrapped):
            self._dll, self._w = dll, wrapped

        def __getattr__(self, n):
            return self._w.get(n) or getattr(self._dll, n)

    orig_loop = L.step_loop

    def loop(insts, *a, **kw):
        for inst in insts.values():
            inst.fmu.dll = _Dll(inst.fmu.dll, inst._wrapped)
        return orig_loop(insts, *a, **kw)

    C._Instance.__init__, L.step_loop = init, loop
    try:
        res = cosim_scenario(sc, cosim=cs, order=order, loop="python")  # the timed functions are Python ones
    finally:
        C._Instance.__init__, L.step_loop = orig, orig_loop
    return res.cosim, spent[0]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fmus", default="fmus")
    p.add_argument("--duration", type=float, default=35.0)
    p.add_argument("--order", default="gauss-seidel")
    p.add_argument("--moving", action="store_true", help="a figure-eight with the tracking controller and the "
                                                         "decoupled diagnoser")
    a = p.parse_args(argv)
    ensure_system_fmus(a.fmus)
    ssp = Path(__file__).resolve().parents[1] / "ssp"
    faults = parse_faults("1,3", min(25.0, a.duration - 1.0))
    sc = Scenario(faults=faults, duration=a.duration, trajectory=FigureEight(0.5, 0.05)) if a.moving else \
        Scenario(faults=faults, duration=a.duration)
    with CoSimulation(ssp, fmus=a.fmus, isolate=False) as cs:  # in-process: _io_time instruments the libraries
        res = cosim_scenario(sc, cosim=cs, order=a.order)
        c = res.cosim
        do_step = sum(c.step_times.values())
        what = f"{sc.trajectory.describe()}, {sc.scheme} diagnoser, " if a.moving else ""
        print(f"scenario: {what}faults 1+3 at {sc.faults[0].time:g} s, {a.duration:g} s at 1 ms, order {a.order}")
        print(f"macro steps:            {c.steps}   ({c.loop} stepping loop)")
        print(f"wall time (loop):       {c.wall_time:.2f} s   ({c.steps / c.wall_time:.0f} macro steps/s, "
              f"{1e6 * c.wall_time / c.steps:.0f} us per macro step)")
        print(f"sum of do_step times:   {do_step:.2f} s")
        for n, t in c.step_times.items():
            print(f"    {n:15s} {1e6 * t / c.steps:7.1f} us per step")
        print(f"overhead = wall / sum(do_step) = {c.overhead:.3f}   (target <= 1.3)")
        print(f"initialisation:         {c.init_time:.2f} s (instantiate, parameters, initialise)")
        c2, io = _io_time(cs, sc, a.order)
        rest = c2.wall_time - sum(c2.step_times.values()) - io
        print(f"instrumented run (Python loop): do_step {sum(c2.step_times.values()):.2f} s, inside FMU get/set {io:.2f} s, "
              f"master's own Python {rest:.2f} s of {c2.wall_time:.2f} s "
              f"-> wall / (all FMU calls) = {c2.wall_time / (sum(c2.step_times.values()) + io):.3f}")


if __name__ == "__main__":
    main()
