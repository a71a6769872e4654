"""FaultInjection: actuator faults between the commanded and the applied torques.

Each actuator i has a fault time fault_time_i and a severity rho_i in [0, 1] (0: healthy, the
default; 1: complete failure).  From t >= fault_time_i on (within 1e-9 communication steps, the
rule of fdi.evaluation.FaultInjector) actuator i delivers (1 - rho_i) of its commanded torque,
tau_i = (1 - rho_i) tau_i_cmd, i.e. the fault mode m_i = -rho_i u_i of docs/theory.md §3; several
actuators may fail at once.  Memoryless: do_step(t, h) outputs the applied torques at t from
the commands at t; a communication step n h outputs those of its last sample, t + (n - 1) h,
from the commands at t.  Before the first step the outputs are those of the start time.  The
fault times and severities are tunable.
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
    import numpy as np

    from fdi._checks import finite_scalar
    from fdi.evaluation import STEP_SLACK, Fault
    from fdi.fmi.slave import (
        DEFAULT_EXPERIMENT,
        StepError,
        finite_inputs,
        fmi_boundary,
        reals,
        sample_time,
        sample_time_parameter,
        sample_times,
        torque_descriptions,
    )
    from fdi.model import INPUT_NAMES

CMD_NAMES = tuple(n + "_cmd" for n in INPUT_NAMES)
TIME_NAMES = ("fault_time1", "fault_time2", "fault_time3")
SEVERITY_NAMES = ("severity1", "severity2", "severity3")
NEVER = 1e9


@fmi_boundary
class FaultInjection(Fmi2Slave):
    """Per-actuator loss of effectiveness: commanded torques in, applied torques out."""

    author = "fdi"
    description = ("Actuator faults (fdi.evaluation.FaultInjector semantics): from fault_time_i on, actuator i "
                   "delivers (1 - severity_i) of its commanded torque")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.cmd = reals(self, CMD_NAMES, torque_descriptions("commanded to"),
                         Fmi2Causality.input)
        self.tau = reals(self, INPUT_NAMES, torque_descriptions("applied to"),
                         Fmi2Causality.output, variability=Fmi2Variability.discrete)
        self.fault_time = reals(self, TIME_NAMES, [f"time actuator {i} fails (1e9: never) [s]" for i in (1, 2, 3)],
                                Fmi2Causality.parameter, start=[NEVER] * 3, variability=Fmi2Variability.tunable,
                                on_set=self._changed)
        self.severity = reals(self, SEVERITY_NAMES, [f"loss of effectiveness rho of actuator {i} in [0, 1] "
                                                     "(0: healthy, 1: complete failure) [1]" for i in (1, 2, 3)],
                              Fmi2Causality.parameter, start=[0.0] * 3, variability=Fmi2Variability.tunable,
                              on_set=self._changed)
        #: ModelStructure/InitialUnknowns: tau_i from tau_i_cmd, fault_time_i and severity_i.
        self.initial_dependencies = {n: [c, tn, sn] for n, c, tn, sn in
                                     zip(INPUT_NAMES, CMD_NAMES, TIME_NAMES, SEVERITY_NAMES)}
        self.gain = None
        self.start_time = 0.0
        self.h = sample_time_parameter(self)

    def _changed(self):
        self.gain = None

    def _gain_after(self):
        """(1 - rho_i) per actuator, checked as fdi.evaluation.Fault does."""
        if self.gain is None:
            gain = np.ones(3)
            for i in range(3):
                t = finite_scalar(f"fault time of actuator {i + 1}", self.fault_time[i])
                rho = finite_scalar(f"severity of actuator {i + 1}", self.severity[i], low=0.0, high=1.0)
                if rho > 0.0:
                    gain[i] = 1.0 - Fault(i + 1, max(t, 0.0), rho).severity
            self.gain = gain
        return self.gain

    def _apply(self, t, slack):
        active = t >= self.fault_time - STEP_SLACK * slack
        self.tau[:] = np.where(active, self._gain_after() * self.cmd, self.cmd)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.start_time = start_time

    def exit_initialization_mode(self):
        sample_time(self.h[0])
        self._gain_after()
        finite_inputs(CMD_NAMES, self.cmd, self.start_time)
        self._apply(self.start_time, 0.0)

    def do_step(self, current_time, step_size):
        h = float(self.h[0])
        last = sample_times(current_time, step_size, h)[-1]
        finite_inputs(CMD_NAMES, self.cmd, current_time)
        try:
            self._apply(last, h)
        except ValueError as exc:
            raise StepError(f"fault parameters changed to invalid values: {exc}") from None
        return True


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
