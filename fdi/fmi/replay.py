"""Step a diagnoser FMU (native or pythonfmu) through FMPy on recorded inputs: :func:`replay_fmu`."""

import shutil
import tempfile
import time

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2Boolean, fmi2Real, fmi2ValueReference

from ..model import INPUT_NAMES, STATE_NAMES
from .codegen import CodegenError
from .log import logging_callbacks, release_callbacks

__all__ = ["replay_fmu", "diagnoser_inputs", "DIAGNOSER_INPUTS", "DIAGNOSER_OUTPUTS", "DIAGNOSER_FLAGS"]

#: Inputs and outputs of a diagnoser FMU (docs/theory.md §6), in the order :func:`replay_fmu` uses.
DIAGNOSER_INPUTS = tuple(STATE_NAMES) + INPUT_NAMES
DIAGNOSER_OUTPUTS = ("r1", "r2", "r3")
DIAGNOSER_FLAGS = ("fault1", "fault2", "fault3", "fault_detected")


def diagnoser_inputs(y, u):
    """The inputs a diagnoser FMU reads at each communication point for a recorded run: ``[y_k; u_{k-1}]``.

    A diagnoser FMU's ``doStep(t_k, h)`` evaluates ``y_k`` and first completes
    sample ``k - 1`` with the torque input it reads then, which in the robot's
    loop (the Diagnoser stepped before the Supervisor) is ``u_{k-1}``, the
    command computed from ``y_{k-1}``.  Row 0 takes ``u_0`` (it is not used).

    Parameters
    ----------
    y, u : array_like, shape (N, 6) and (N, 3)
        Measured outputs and commanded torques, sample by sample.

    Returns
    -------
    ndarray, shape (N, 9)
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.ndim != 2 or u.ndim != 2 or len(y) != len(u):
        raise CodegenError(f"recorded y and u must be (N, p) and (N, 3) arrays of the same length; got shapes "
                           f"{y.shape} and {u.shape}")
    held = np.vstack([u[:1], u[:-1]]) if len(u) else u
    return np.column_stack([y, held])


def replay_fmu(fmu, y, u, h, start_values=None, log=None, instance_name="diagnoser"):
    """Step a diagnoser FMU (native or pythonfmu) through FMPy on recorded inputs.

    Sample ``k``: set ``y_k`` and ``u_{k-1}`` (:func:`diagnoser_inputs`: the FMU
    completes sample ``k - 1`` with the command of that sample before it
    evaluates ``y_k``), ``doStep(k h, h)``, read ``r1..r3`` and the flags, i.e.
    the outputs at ``t_k`` (the FMUs' step convention), which is what
    :meth:`fdi.evaluation.OnlineDiagnoser.step` returns for ``(y_k, u_k)``.

    Parameters
    ----------
    fmu : path-like
        A diagnoser FMU with the interface of docs/theory.md §6.
    y, u : array_like, shape (N, 6) and (N, 3)
        Measured outputs and commanded torques.
    h : float
        Communication step [s] (the diagnoser's sample time).
    start_values : dict, optional
        Parameter values set before initialization (``name: value``).
    log : list, optional
        Receives ``(status, message)`` of every message the FMU logs (default: printed, as FMPy does).

    Returns
    -------
    dict
        ``rnorm`` (N, 3), ``flags`` (N, 3) bool, ``detected`` (N,) bool,
        ``seconds`` (wall time of the stepping loop only).

    Raises
    ------
    fmpy.fmi1.FMICallException
        An FMI call returned an error status (its log went to ``log``).
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    md = read_model_description(str(fmu))
    vr = {v.name: v for v in md.modelVariables}
    missing = [n for n in DIAGNOSER_INPUTS + DIAGNOSER_OUTPUTS + DIAGNOSER_FLAGS if n not in vr]
    if missing:
        raise CodegenError(f"{fmu}: not a diagnoser FMU; it lacks {', '.join(missing)}")
    callbacks = logging_callbacks(log)
    tmp = tempfile.mkdtemp(prefix="fdi-replay-")
    slave = None
    try:
        unzip = extract(str(fmu), unzipdir=tmp)
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=instance_name)
        slave.instantiate(callbacks=callbacks)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        for name, value in (start_values or {}).items():
            v = vr[name]
            if v.type == "Boolean":
                slave.setBoolean([v.valueReference], [bool(value)])
            else:
                slave.setReal([v.valueReference], [float(value)])
        slave.exitInitializationMode()
        n = len(y)
        vin = (fmi2ValueReference * 9)(*[vr[k].valueReference for k in DIAGNOSER_INPUTS])
        vout = (fmi2ValueReference * 3)(*[vr[k].valueReference for k in DIAGNOSER_OUTPUTS])
        vflag = (fmi2ValueReference * 4)(*[vr[k].valueReference for k in DIAGNOSER_FLAGS])
        zin = (fmi2Real * 9)()
        rout = (fmi2Real * 3)()
        fout = (fmi2Boolean * 4)()
        z = diagnoser_inputs(y, u)
        R = np.zeros((n, 3))
        F = np.zeros((n, 4), dtype=bool)
        c = slave.component
        set_real, do_step, get_real, get_bool = slave.fmi2SetReal, slave.fmi2DoStep, slave.fmi2GetReal, \
            slave.fmi2GetBoolean
        t0 = time.perf_counter()
        for k in range(n):
            zin[:] = z[k].tolist()
            set_real(c, vin, 9, zin)
            do_step(c, k * h, h, 1)
            get_real(c, vout, 3, rout)
            get_bool(c, vflag, 4, fout)
            R[k] = rout[:]
            F[k] = fout[:]
        seconds = time.perf_counter() - t0
        slave.terminate()
    finally:
        if slave is not None:
            try:
                slave.freeInstance()
            except OSError:  # unloading the library failed: keep the original error, if any
                pass
        shutil.rmtree(tmp, ignore_errors=True)
        release_callbacks(callbacks)
    return {"rnorm": R, "flags": F[:, :3], "detected": F[:, 3], "seconds": seconds}


