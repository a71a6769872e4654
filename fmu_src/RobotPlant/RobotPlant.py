"""RobotPlant: the nonlinear three-wheel omnidirectional robot, pure physics.

Each do_step(t, dt) integrates xdot = f(x, u) of SPEC section 1 (fdi.model.Robot) over one
communication step with one classical Runge-Kutta step (fdi.model.Robot.rk4_step), the applied
torques held at their values at t.  The outputs are the true state at t + dt; before the first
step they are the initial state X0..Vphi0.  No faults and no noise inside: actuator faults live
in FaultInjection and measurement noise in SensorNoise, so any other plant with the same
interface can be dropped in.  The Table I parameters are tunable: a change takes effect at the
next step.
"""

import sys
from pathlib import Path

_RESOURCES = str(Path(__file__).resolve().parent)
if sys.path[:1] != [_RESOURCES]:  # run the fdi bundled in resources/, the code that was tested
    sys.path.insert(0, _RESOURCES)

import numpy as np  # noqa: E402
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability  # noqa: E402

from fdi.fmuslave import (DEFAULT_EXPERIMENT, ROBOT_PARAM_NAMES, ROBOT_PARAMETERS, STATE_DESCRIPTIONS,  # noqa: E402
                          StepError, check_step, finite_inputs, fmi_boundary, reals, torque_descriptions)
from fdi.model import INPUT_NAMES, STATE_NAMES, OperatingPoint, Robot, RobotParams  # noqa: E402

X0_NAMES = tuple(n + "0" for n in STATE_NAMES)


@fmi_boundary
class RobotPlant(Fmi2Slave):
    """Nonlinear robot plant: inputs tau1..3, outputs the true state X, Y, phi, VX, VY, Vphi."""

    author = "fdi"
    description = ("Nonlinear three-wheel omnidirectional robot (fdi.model.Robot, RK4 per communication step); "
                   "pure physics: applied wheel torques in, true state out")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = reals(self, INPUT_NAMES, torque_descriptions("applied to"),
                       Fmi2Causality.input)
        x0 = OperatingPoint.paper().state()
        self.x = reals(self, STATE_NAMES, [f"true {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                       Fmi2Causality.output, start=x0)
        self.x0 = reals(self, X0_NAMES, [f"initial {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                        Fmi2Causality.parameter, start=x0, variability=Fmi2Variability.fixed)
        defaults = RobotParams().as_dict()
        self.p = reals(self, ROBOT_PARAM_NAMES, ROBOT_PARAMETERS, Fmi2Causality.parameter,
                       start=[defaults[n] for n in ROBOT_PARAM_NAMES], variability=Fmi2Variability.tunable,
                       on_set=self._parameters_changed)
        #: ModelStructure/InitialUnknowns: each output starts at its initial-state parameter.
        self.initial_dependencies = {n: [n0] for n, n0 in zip(STATE_NAMES, X0_NAMES)}
        self.robot = None

    def _parameters_changed(self):
        self.robot = None

    def _robot(self):
        if self.robot is None:
            self.robot = Robot(RobotParams(**dict(zip(ROBOT_PARAM_NAMES, self.p.tolist()))))
        return self.robot

    def exit_initialization_mode(self):
        finite_inputs(X0_NAMES, self.x0, 0.0, what="parameter")
        self._robot()
        self.x[:] = self.x0

    def do_step(self, current_time, step_size):
        check_step(current_time, step_size)
        finite_inputs(INPUT_NAMES, self.u, current_time)
        try:
            robot = self._robot()
        except ValueError as exc:
            raise StepError(f"robot parameters changed to invalid values: {exc}") from None
        x = robot.rk4_step(self.x, self.u, step_size)
        if not np.isfinite(x).all():
            raise StepError(f"the state became non-finite over the step from t = {current_time:.9g} s: "
                            f"{x.tolist()} (from {self.x.tolist()} with torques {self.u.tolist()})")
        self.x[:] = x
        return True
