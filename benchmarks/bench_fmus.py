"""Benchmark: cost of one do_step of each pythonfmu FMU under FMPy, against the fdi object it wraps.

Builds the FMUs into a temporary folder, then for each FMU times, in the same run, (a) ``doStep``
alone, (b) a full set-inputs / doStep / get-outputs round through FMPy's FMU2Slave, and (c) the
fdi call the FMU wraps, stepped in-process (RobotPlant: ``Robot.rk4_step``; Diagnoser:
``OnlineDiagnoser.evaluate`` + ``advance``; SensorNoise: ``SensorNoise.sample``; Supervisor:
``Supervisor.command``; FaultInjection: ``FaultInjector.apply``).  Two more rows run the moving
robot's variants: the Diagnoser with ``decoupled = true`` (``MovingOnlineDiagnoser``) and the
Supervisor following a figure-eight (``TrackingController.command`` on a precomputed reference;
the FMU also samples the reference, in chunks).  Prints microseconds per step and the ratio
(b) / (c): what the FMI layer costs on top of the math.  The three take turns in seven rounds and
the best round counts, so that a busy machine slows them alike.

    python benchmarks/bench_fmus.py [--steps 5000]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fdi.decoupling import MovingOnlineDiagnoser, design_moving_bank
from fdi.design import design
from fdi.evaluation import (
    Fault,
    FaultInjector,
    OnlineDiagnoser,
    SensorNoise,
    Supervisor,
)
from fdi.fmi.build import build_fmus
from fdi.fmi.slave import trajectory_parameter
from fdi.model import INPUT_NAMES, PAPER_TORQUES, STATE_NAMES, OperatingPoint, Robot
from fdi.trajectory import FigureEight, TrackingController, sample_reference

X0 = OperatingPoint.paper().state()
U0 = np.array(PAPER_TORQUES)
PORTS = {  # inputs with values, Real outputs, Boolean outputs
    "RobotPlant": (dict(zip(INPUT_NAMES, U0)), STATE_NAMES, ()),
    "Diagnoser": (dict(zip(STATE_NAMES + INPUT_NAMES, np.concatenate([X0, U0]))), ("r1", "r2", "r3"),
                  ("fault1", "fault2", "fault3", "fault_detected")),
    "SensorNoise": (dict(zip([n + "_true" for n in STATE_NAMES], X0)), STATE_NAMES, ()),
    "Supervisor": ({}, INPUT_NAMES, ("stopped",)),
    "FaultInjection": (dict(zip(("tau1_cmd", "tau2_cmd", "tau3_cmd"), U0)), INPUT_NAMES, ()),
}
FIGURE8 = FigureEight(0.25, 0.05)
#: Rows for the moving robot: label -> (FMU, its parameters)
VARIANTS = {"Diagnoser dec.": ("Diagnoser", {"decoupled": True}),
            "Supervisor f8": ("Supervisor", {"trajectory": trajectory_parameter(FIGURE8)})}


def wrapped(name, h):
    """The in-process fdi step each FMU wraps."""
    if name == "RobotPlant":
        robot = Robot()
        return lambda k: robot.rk4_step(X0, U0, h)
    if name == "Diagnoser":
        od = OnlineDiagnoser(design().discretize(h), 0.1, 8e-4, X0)
        return lambda k: (od.evaluate(X0), od.advance(X0, U0))
    if name == "SensorNoise":
        noise = SensorNoise(1e-6, 0)
        return lambda k: X0 + noise.sample()
    if name == "Diagnoser dec.":
        od = MovingOnlineDiagnoser(design_moving_bank().discretize(h), 0.1, 8e-4, X0)
        return lambda k: (od.evaluate(X0), od.advance(X0, U0))
    if name == "Supervisor":
        sup = Supervisor(PAPER_TORQUES, h)
        return lambda k: sup.command(k, False)
    if name == "Supervisor f8":
        ctl = TrackingController()
        P, V, A = sample_reference(FIGURE8, 200_000, h)
        y = FIGURE8.initial_state()
        return lambda k: ctl.command(y, P[k], V[k], A[k])
    inj = FaultInjector([Fault(1, 1e9, 1.0)], h)
    return lambda k: inj.apply(k, U0)


def per_step(fn, n, k0=0):
    t0 = time.perf_counter()
    for k in range(k0, k0 + n):
        fn(k)
    return (time.perf_counter() - t0) / n * 1e6


def interleaved(fns, n, rounds=7):
    """Microseconds per call of each function: the best of ``rounds`` rounds that take turns
    (so that a busy machine slows all of them alike)."""
    best = [float("inf")] * len(fns)
    m = max(1, n // rounds)
    for r in range(rounds):
        for j, fn in enumerate(fns):
            best[j] = min(best[j], per_step(fn, m, k0=r * m))
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    a = ap.parse_args(argv)
    h, n = 1e-3, a.steps
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        paths = build_fmus(Path(tmp) / "fmus", names=list(PORTS))
        print(f"built {len(paths)} FMUs in {time.perf_counter() - t0:.2f} s")
        print(f"{'FMU':15s} {'doStep':>9s} {'set+step+get':>13s} {'fdi object':>11s} {'FMI / fdi':>10s}  (us/step)")
        rows = [(n, n, {}) for n in PORTS] + [(label, n, p) for label, (n, p) in VARIANTS.items()]
        for label, name, params in rows:
            inputs, reals, bools = PORTS[name]
            if name == "Supervisor" and params:
                inputs = dict(zip(STATE_NAMES, FIGURE8.initial_state()))
            md = read_model_description(str(paths[name]))
            vr = {v.name: v.valueReference for v in md.modelVariables}
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(paths[name]), str(Path(tmp) / label)),
                            modelIdentifier=name, instanceName=name)
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            for k, v in params.items():
                if isinstance(v, bool):
                    fmu.setBoolean([vr[k]], [v])
                else:
                    fmu.setString([vr[k]], [v])
            fmu.exitInitializationMode()
            ivr, ival = [vr[k] for k in inputs], list(inputs.values())
            rvr, bvr = [vr[k] for k in reals], [vr[k] for k in bools]
            try:
                clock = [0]

                def step(k, fmu=fmu, clock=clock):
                    fmu.doStep(clock[0] * h, h)
                    clock[0] += 1

                def rnd(k, fmu=fmu, ivr=ivr, ival=ival, rvr=rvr, bvr=bvr, clock=clock):
                    if ivr:
                        fmu.setReal(ivr, ival)
                    fmu.doStep(clock[0] * h, h)
                    clock[0] += 1
                    fmu.getReal(rvr)
                    if bvr:
                        fmu.getBoolean(bvr)
                step, full, ref = interleaved([step, rnd, wrapped(label, h)], n)
            finally:
                fmu.terminate()
                fmu.freeInstance()
            print(f"{label:15s} {step:9.1f} {full:13.1f} {ref:11.1f} {full / ref:10.2f}")


if __name__ == "__main__":
    main()
