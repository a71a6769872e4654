"""RobotPlant: the nonlinear three-wheel omnidirectional robot, pure physics.

Each do_step(t, n h) integrates xdot = f(x, u) of docs/theory.md §1 (fdi.model.Robot) over the
communication step with n classical Runge-Kutta steps of h (fdi.model.Robot.rk4_step), the applied
torques held at their values at t.  The outputs are the true state at t + n h; before the first
step they are the initial state X0..Vphi0.  A step that is not a whole multiple of h is an error.  No faults and no noise inside: actuator faults live
in FaultInjection and measurement noise in SensorNoise, so any other plant with the same
interface can be dropped in.  The Table I parameters are tunable: a change takes effect at the
next step.
"""

from pythonfmu import Fmi2Slave

try:  # in an FMU: fdi/fmi/bundle.py of its resources/ runs the fdi bundled there (docs/fmus.md)
    from _fdi_fmu_loader import load as _load_bundle
except ModuleNotFoundError:
    _load_bundle = None
bundle = _load_bundle() if _load_bundle else None
if bundle is None:  # building from fmu_src/: the fdi that builds it
    from fdi.fmi import bundle

with bundle.bundled_fdi():
    from fdi.fmi.plantslave import PlantPorts
    from fdi.fmi.slave import DEFAULT_EXPERIMENT, fmi_boundary
    from fdi.plants import NominalPlant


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
        self.ports.register_step()

    def exit_initialization_mode(self):
        self.ports.start()

    def do_step(self, current_time, step_size):
        return self.ports.step(current_time, step_size)


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
