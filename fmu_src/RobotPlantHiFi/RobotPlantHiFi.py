"""RobotPlantHiFi: the robot with actuator dynamics, Coulomb wheel friction and off-nominal parameters.

The nonlinear robot of docs/theory.md §1 (fdi.plants.HiFiPlant) with the Table I parameters Rw..K
scaled by M_factor, Io_factor, IQ_factor and beta_factor; first-order motor-current dynamics
T dtau_a/dt = tau - tau_a with T = actuator_lag (0: torques act at once; the currents start in
steady state with the first applied torques); and Coulomb friction Fc tanh(w_i / w_s) on each
wheel (Fc = coulomb, w_s = coulomb_speed), with the wheel speeds w_i = (-sin(theta_i + phi) VX +
cos(theta_i + phi) VY + R Vphi) / Rw, theta_i = 30, 150, 270 degrees (fdi.plants.wheel_jacobian).
Each do_step(t, n h) integrates over the communication step with n steps of h, each `substeps` RK4
steps, the applied torques held at their values at t; the outputs are the true state at t + n h
(before the first step X0..Vphi0).  The defaults model a plausible real robot (20 % heavier, 10 % more body inertia,
5 % more viscous friction, 3 ms motor lag, 1 mN.m Coulomb friction); every effect is settable, and
with lag 0, Coulomb 0 and factors 1 this is RobotPlant.  Pure physics: no faults, no noise inside.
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
    from fdi.fmi.plantslave import PlantPorts
    from fdi.fmi.slave import DEFAULT_EXPERIMENT, fmi_boundary, integer, reals
    from fdi.plants import HiFi, HiFiPlant

#: The defaults of this FMU (a plausible real robot); fdi.plants.HiFi() is the nominal robot.
DEFAULTS = HiFi(M_factor=1.2, IQ_factor=1.1, beta_factor=1.05, actuator_lag=0.003, coulomb=0.001)
HIFI_PARAMETERS = {
    "M_factor": "factor on the mass M [1]",
    "Io_factor": "factor on the wheel inertia Io [1]",
    "IQ_factor": "factor on the body inertia IQ [1]",
    "beta_factor": "factor on the viscous wheel friction beta [1]",
    "actuator_lag": "time constant of the first-order motor-current dynamics (0: none) [s]",
    "coulomb": "Coulomb friction torque on each wheel (0: none) [N.m]",
    "coulomb_speed": "wheel speed of the tanh smoothing of the Coulomb friction [rad/s]",
}


@fmi_boundary
class RobotPlantHiFi(Fmi2Slave):
    """Higher-fidelity robot plant: inputs tau1..3, outputs the true state X, Y, phi, VX, VY, Vphi."""

    author = "fdi"
    description = ("Three-wheel omnidirectional robot with first-order actuator dynamics, Coulomb wheel friction "
                   "and off-nominal mass, inertia and friction (fdi.plants.HiFiPlant); pure physics")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.ports = PlantPorts(self, self._make_plant, "nominal value, scaled by the *_factor parameters")
        d = DEFAULTS.as_dict()
        self.hifi = reals(self, tuple(HIFI_PARAMETERS), HIFI_PARAMETERS, Fmi2Causality.parameter,
                          start=[d[n] for n in HIFI_PARAMETERS], variability=Fmi2Variability.tunable,
                          on_set=self.ports.invalidate)
        integer(self, "substeps", "RK4 steps per communication step (raise for actuator_lag below 2 steps) [1]",
                Fmi2Causality.parameter, start=DEFAULTS.substeps, variability=Fmi2Variability.fixed)
        self.ports.register_step()

    def _make_plant(self, params):
        hifi = HiFi(**dict(zip(HIFI_PARAMETERS, self.hifi.tolist())), substeps=self.substeps)
        return HiFiPlant(params, hifi)

    def exit_initialization_mode(self):
        self.ports.start()

    def do_step(self, current_time, step_size):
        return self.ports.step(current_time, step_size)


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
