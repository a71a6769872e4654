"""The plant side of the FMUs: ports of the plant contract over a plant of :mod:`fdi.plants` (FMI only).

Every plant FMU in ``fmu_src/`` (``RobotPlant``, ``RobotPlantLinear``, ``RobotPlantHiFi``)
is the same adapter: inputs ``tau1..3`` [N.m], outputs the true state ``X .. Vphi``,
parameters ``X0 .. Vphi0`` and the Table I parameters ``Rw .. K`` (docs/theory.md
§6), plus its own parameters and, last, the integration step ``h``;
``do_step(t, n h)`` takes ``n`` steps of ``h`` of a plant object (``initial``,
``step``, ``output``, see :mod:`fdi.plants`) with the torques at ``t`` held, and
outputs the state at ``t + n h``; before the first step the outputs are the initial
state.  :class:`PlantPorts` does that; a slave registers its own parameters, says
how to build its plant, calls :meth:`PlantPorts.register_step` last, and forwards
``exit_initialization_mode`` and ``do_step`` to it.

Errors follow :mod:`fdi.fmi.slave`: a non-finite input or a state that becomes
non-finite is a :class:`fdi.fmi.slave.StepError` (``fmi2Discard``, message in the
FMU log, outputs unchanged); a step that is not a whole multiple of ``h`` is a
:class:`fdi.fmi.slave.StepSizeError`; invalid parameters fail the initialisation.
"""

import weakref

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Variability

from ..model import INPUT_NAMES, STATE_NAMES, OperatingPoint, RobotParams
from .slave import (
    ROBOT_PARAM_NAMES,
    ROBOT_PARAMETERS,
    STATE_DESCRIPTIONS,
    StepError,
    _WeakCall,
    boolean,
    check_step,
    finite_inputs,
    reals,
    sample_time,
    sample_time_parameter,
    torque_descriptions,
)

__all__ = ["PlantPorts", "point_parameters", "X0_NAMES", "OP_NAMES", "OP_TAU_NAMES"]

X0_NAMES = tuple(n + "0" for n in STATE_NAMES)
OP_NAMES = ("op_phi", "op_VX", "op_VY")
OP_TAU_NAMES = ("op_tau1", "op_tau2", "op_tau3")


class PlantPorts:
    """The plant contract's variables on a pythonfmu slave, stepping a plant of :mod:`fdi.plants`.

    Parameters
    ----------
    slave : pythonfmu.Fmi2Slave
    make_plant : callable
        ``make_plant(params) -> plant`` with ``params`` the :class:`fdi.model.RobotParams`
        of the slave's ``Rw .. K``; called at initialisation and again after a
        tunable parameter changes (the plant's internal state carries over).
    params_description : str, optional
        What the Table I parameters mean for this plant (prefix of their descriptions).
    """

    #: fdi.fmi.slave.set_state restores this object's attributes in place (the setters hold its methods)
    fmi_state_in_place = True

    def __init__(self, slave, make_plant, params_description=None):
        self._slave = weakref.ref(slave)  # the slave owns this object: no reference back that keeps it alive
        self.make_plant = _WeakCall(make_plant)
        x0 = OperatingPoint.paper().state()
        self.u = reals(slave, INPUT_NAMES, torque_descriptions("applied to"), Fmi2Causality.input)
        self.x = reals(slave, STATE_NAMES, [f"true {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                       Fmi2Causality.output, start=x0)
        self.x0 = reals(slave, X0_NAMES, [f"initial {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                        Fmi2Causality.parameter, start=x0, variability=Fmi2Variability.fixed)
        defaults = RobotParams().as_dict()
        pre = "" if params_description is None else f"{params_description}: "
        self.p = reals(slave, ROBOT_PARAM_NAMES, {n: pre + d for n, d in ROBOT_PARAMETERS.items()},
                       Fmi2Causality.parameter, start=[defaults[n] for n in ROBOT_PARAM_NAMES],
                       variability=Fmi2Variability.tunable, on_set=self.invalidate)
        #: ModelStructure/InitialUnknowns: each output starts at its initial-state parameter.
        slave.initial_dependencies = {n: [n0] for n, n0 in zip(STATE_NAMES, X0_NAMES)}
        self.plant = None
        self.s = None
        self.h = None

    @property
    def slave(self):
        return self._slave()

    def register_step(self):
        """Register the integration step ``h`` [s] (call it last in the slave's ``__init__``)."""
        self.h = sample_time_parameter(self.slave, "integration step: each communication step n h is n steps of h "
                                       "with the torques held [s]")

    def invalidate(self):
        """Rebuild the plant at the next step (a parameter changed)."""
        self.plant = None

    def robot_params(self):
        return RobotParams(**dict(zip(ROBOT_PARAM_NAMES, self.p.tolist())))

    def _plant(self):
        if self.plant is None:
            self.plant = self.make_plant(self.robot_params())
        return self.plant

    def start(self):
        """``exit_initialization_mode``: check the parameters, build the plant, outputs = initial state."""
        sample_time(self.h[0])
        finite_inputs(X0_NAMES, self.x0, 0.0, what="parameter")
        self._plant()
        self.x[:] = self.x0
        self.s = None

    def step(self, t, dt):
        """``do_step``: ``n = dt / h`` plant steps of ``h`` with the torques at ``t``; the outputs become the
        state at ``t + dt``."""
        h = float(self.h[0])
        n = check_step(t, dt, h)
        finite_inputs(INPUT_NAMES, self.u, t)
        try:
            plant = self._plant()
        except ValueError as exc:
            raise StepError(f"robot parameters changed to invalid values: {exc}") from None
        s0 = self.s if self.s is not None else plant.initial(self.x0, self.u)  # starts at x0 with the first torques
        s, u = s0, self.u.copy()
        with np.errstate(over="ignore", invalid="ignore"):  # a state that blows up is refused just below
            for _ in range(n):
                s = plant.step(s, u, h)
        x = plant.output(s)
        if not np.isfinite(x).all():
            raise StepError(f"the state became non-finite over the step from t = {t:.9g} s: {x.tolist()} "
                            f"(from {self.x.tolist()} with torques {self.u.tolist()})")
        self.s = s
        self.x[:] = x
        return True


def point_parameters(slave, what="design point"):
    """Register ``op_phi op_VX op_VY``, ``op_tau1..3`` and Boolean ``op_equilibrium`` (the Diagnoser's
    design-point parameters); returns a function giving the :class:`fdi.model.OperatingPoint`."""
    point = OperatingPoint.paper()
    op = reals(slave, OP_NAMES, [f"{what}: heading [rad]", f"{what}: velocity along X [m/s]",
                                 f"{what}: velocity along Y [m/s]"], Fmi2Causality.parameter,
               start=(point.phi, point.vx, point.vy), variability=Fmi2Variability.fixed)
    op_tau = reals(slave, OP_TAU_NAMES, [f"{what}: torque of wheel {i} (unused if op_equilibrium) [N.m]"
                                         for i in (1, 2, 3)], Fmi2Causality.parameter, start=point.tau,
                   variability=Fmi2Variability.fixed)
    boolean(slave, "op_equilibrium", f"true: {what} torques from the equilibrium at op_phi, op_VX, op_VY "
            "instead of op_tau1..3 [-]", Fmi2Causality.parameter, start=False, variability=Fmi2Variability.fixed)

    ref = weakref.ref(slave)

    def current():
        tau = None if ref().op_equilibrium else tuple(op_tau.tolist())
        return OperatingPoint(*op.tolist(), tau=tau)
    return current
