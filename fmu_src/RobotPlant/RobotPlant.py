"""RobotPlant: the nonlinear three-wheel omnidirectional robot, pure physics.

Each do_step(t, dt) integrates xdot = f(x, u) of docs/theory.md §1 (fdi.model.Robot) over one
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

from pythonfmu import Fmi2Slave  # noqa: E402

from fdi.fmi.plantslave import PlantPorts  # noqa: E402
from fdi.fmi.slave import DEFAULT_EXPERIMENT, fmi_boundary  # noqa: E402
from fdi.plants import NominalPlant  # noqa: E402


@fmi_boundary
class RobotPlant(Fmi2Slave):
    """Nonlinear robot plant: inputs tau1..3, outputs the true state X, Y, phi, VX, VY, Vphi."""

    author = "fdi"
    description = ("Nonlinear three-wheel omnidirectional robot (fdi.model.Robot, RK4 per communication step); "
                   "pure physics: applied wheel torques in, true state out")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # the plant contract's ports (fdi.fmi.plantslave), shared with RobotPlantLinear and RobotPlantHiFi
        self.ports = PlantPorts(self, NominalPlant)

    def exit_initialization_mode(self):
        self.ports.start()

    def do_step(self, current_time, step_size):
        return self.ports.step(current_time, step_size)
