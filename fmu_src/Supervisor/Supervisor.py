"""Supervisor: commands the operating-point torques and stops the robot after isolation.

do_step(t, dt) outputs the command at t: tau_ref, or zero once stop is true and
t >= t_flag + stop_delay (within 1e-9 communication steps), t_flag being the first time the input
fault_detected was true (the rule of fdi.evaluation.Supervisor, on times instead of sample
indices).  The stop is latched.  Before the first step the outputs are tau_ref.  The references,
stop and stop_delay are tunable; the extra output `stopped` tells whether the stop is in force.
"""

import sys
from pathlib import Path

_RESOURCES = str(Path(__file__).resolve().parent)
if sys.path[:1] != [_RESOURCES]:  # run the fdi bundled in resources/, the code that was tested
    sys.path.insert(0, _RESOURCES)

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability  # noqa: E402

from fdi._checks import finite_scalar  # noqa: E402
from fdi.evaluation import STEP_SLACK  # noqa: E402
from fdi.fmi.slave import (  # noqa: E402
    DEFAULT_EXPERIMENT,
    StepError,
    boolean,
    check_step,
    finite_inputs,
    fmi_boundary,
    reals,
    torque_descriptions,
)
from fdi.model import INPUT_NAMES, PAPER_TORQUES  # noqa: E402

REF_NAMES = tuple(n + "_ref" for n in INPUT_NAMES)
TUNABLE = Fmi2Variability.tunable


@fmi_boundary
class Supervisor(Fmi2Slave):
    """Operating-point command with a stop after isolation: fault_detected in, commanded torques out."""

    author = "fdi"
    description = ("Supervisor (fdi.evaluation.Supervisor semantics): commands tau_ref, zero from stop_delay "
                   "after the first fault_detected")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        boolean(self, "fault_detected", "a fault has been isolated (the Diagnoser's fault_detected) [-]",
                Fmi2Causality.input, start=False)
        self.tau = reals(self, INPUT_NAMES, torque_descriptions("commanded to"),
                         Fmi2Causality.output, start=PAPER_TORQUES, variability=Fmi2Variability.discrete)
        boolean(self, "stopped", "the stop is in force (torques zero) [-]", Fmi2Causality.output)
        self.ref = reals(self, REF_NAMES, [f"operating-point torque of wheel {i} [N.m]" for i in (1, 2, 3)],
                         Fmi2Causality.parameter, start=PAPER_TORQUES, variability=TUNABLE)
        boolean(self, "stop", "stop the robot after isolation [-]", Fmi2Causality.parameter, start=True,
                variability=TUNABLE)
        self.delay = reals(self, ("stop_delay",), ["delay from the first fault_detected to the stop [s]"],
                           Fmi2Causality.parameter, start=(0.2,), variability=TUNABLE)
        #: ModelStructure/InitialUnknowns: tau_i starts at tau_i_ref, stopped at false.
        self.initial_dependencies = dict(zip(INPUT_NAMES, ([r] for r in REF_NAMES)), stopped=[])
        self.t_flag = None

    def exit_initialization_mode(self):
        finite_inputs(REF_NAMES, self.ref, 0.0, what="parameter")
        finite_scalar("stop_delay", self.delay[0], low=0.0)
        self.t_flag = None
        self.stopped = False
        self.tau[:] = self.ref

    def do_step(self, current_time, step_size):
        check_step(current_time, step_size)
        finite_inputs(REF_NAMES, self.ref, current_time, what="parameter")
        try:
            delay = finite_scalar("stop_delay", self.delay[0], low=0.0)
        except ValueError as exc:
            raise StepError(str(exc)) from None
        if self.fault_detected and self.t_flag is None:
            self.t_flag = current_time
        if not self.stopped and self.stop and self.t_flag is not None:
            self.stopped = current_time - self.t_flag >= delay - STEP_SLACK * step_size
        self.tau[:] = 0.0 if self.stopped else self.ref
        return True
