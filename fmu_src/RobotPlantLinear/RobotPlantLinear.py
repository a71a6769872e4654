"""RobotPlantLinear: the robot linearised at a design point, xdot = A x + B u + c (docs/theory.md §2).

At initialisation the robot (Rw..K) is linearised with fdi.model.linearize at the design point
(op_phi, op_VX, op_VY with the torques op_tau1..3, or the equilibrium torques there when
op_equilibrium is true): the same parameters, with the same defaults, as the Diagnoser's, so that
on this plant the residual generators are exact.  Each do_step(t, n h) advances the affine model
over the communication step in n steps of h with the applied torques held at their values at t
(fdi.plants.LinearPlant): exactly (zero-order hold, matrix exponential) when zoh is true, else with
classical RK4 steps like RobotPlant.  The outputs are the state at t + n h; before the first step
they are X0..Vphi0.
Pure physics: no faults, no noise inside.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability

try:  # in an FMU: fdi/fmi/bundle.py of its resources/ runs the fdi bundled there (docs/fmus.md)
    from _fdi_fmu_loader import load as _load_bundle
except ModuleNotFoundError:
    _load_bundle = None
bundle = _load_bundle() if _load_bundle else None
if bundle is None:  # building from fmu_src/: the fdi that builds it
    from fdi.fmi import bundle

with bundle.bundled_fdi():
    from fdi.fmi.plantslave import PlantPorts, point_parameters
    from fdi.fmi.slave import DEFAULT_EXPERIMENT, boolean, fmi_boundary
    from fdi.plants import LinearPlant


@fmi_boundary
class RobotPlantLinear(Fmi2Slave):
    """Linearised robot plant: inputs tau1..3, outputs the state X, Y, phi, VX, VY, Vphi of xdot = A x + B u + c."""

    author = "fdi"
    description = ("Three-wheel omnidirectional robot linearised at a design point (fdi.model.linearize, "
                   "xdot = A x + B u + c); the plant on which the residual generators are exact")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.ports = PlantPorts(self, self._make_plant, "linearised model")
        self.point = point_parameters(self, "linearisation point")
        boolean(self, "zoh", "true: exact zero-order-hold step (matrix exponential); false: one RK4 step [-]",
                Fmi2Causality.parameter, start=True, variability=Fmi2Variability.fixed)
        self.ports.register_step()

    def _make_plant(self, params):
        return LinearPlant(self.point(), params, "zoh" if self.zoh else "rk4")

    def exit_initialization_mode(self):
        self.ports.start()

    def do_step(self, current_time, step_size):
        return self.ports.step(current_time, step_size)


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
