"""Supervisor: the robot's controller, commanding the torques and stopping the robot after isolation.

Two modes, chosen by the String parameter `trajectory`:

Empty (the default): the operating-point torques.  do_step(t, dt) outputs tau_ref, or zero once
stop is true and t >= t_flag + stop_delay (within 1e-9 communication steps), t_flag being the
first time the input fault_detected was true (the rule of fdi.evaluation.Supervisor, on times
instead of sample indices).  The measured-state inputs X..Vphi are not used.

A trajectory (the JSON of a trajectory's as_dict() from fdi.trajectory, e.g. {"name": "figure8",
"size": 0.25, "speed": 0.03}; waypoints and recordings carry their points, or a "path" to a CSV
file in the FMU's resources folder): the tracking controller fdi.trajectory.TrackingController
(feedback linearisation through the torque map, error dynamics with natural frequency wn and
damping zeta, the whole torque vector scaled down to tau_max) computes the command at t from the
measured state X..Vphi (the SensorNoise outputs) and the reference at t - startTime, the
arithmetic of fdi.evaluation.TrackingSupervisor and fdi simulate.  The stop comes at the same
instant as above; from then on stop_mode "hold" drives the robot to rest at the pose measured at
the stop instant (fdi.trajectory.hold_command), "zero-torque" commands zero.  The trajectory is
refused at initialisation, with the reason in the log, if it is malformed or if its feedforward
torques exceed 80 % of tau_max over the experiment (startTime to stopTime); a master that gives
no stop time gets that check over one lap (or the whole path) as a warning instead.

A communication step n h takes the n samples t, t + h, ..., t + (n - 1) h with the inputs held at
their values at t (fault_detected seen from t on, the measurement of t) and outputs the command of
the last one.  The stop is latched; the extra output `stopped` tells whether it is in force.  Before the first
step the outputs are tau_ref, or the reference's feedforward torques at the start with a
trajectory.  tau_ref, stop and stop_delay are tunable; the trajectory and the controller's
parameters (stop_mode, tau_max, wn, zeta, Rw..K: the model it inverts) are fixed.

After the flag (fdi.accommodation, docs/theory.md §4.5), the String parameter on_fault says what the stop instant
becomes: "stop" (the default) stops as above; with a trajectory, "compensate" divides each flagged wheel's command
by 1 - rho (its size, the input rho_i from the Diagnoser) and scales the whole vector into tau_max, and "limp"
releases the flagged wheel and tracks X, Y with the two others (heading free).  At that instant (the switch) the
Supervisor reads the Diagnoser's fault1..3 (which wheels), sized1..3 and rho1..3 and decides as
fdi.accommodation.decide_action: a controlled stop instead, with the reason in the output reason, when a flagged
wheel is not sized, lost at least 90 % of its torque (compensate), or when two wheels are flagged (limp); a wheel
flagged after the switch stops the robot too (reason 3).  The output action is -1 before the switch, then 0 stop,
1 compensate, 2 limp.
"""

from typing import ClassVar

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status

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
    from fdi.accommodation import COMPENSABLE, COMPENSATE, LIMP, ON_FAULT, STOP, compensate_command, decide_action, \
        limp_command
    from fdi.evaluation import STEP_SLACK
    from fdi.exceptions import ScenarioError
    from fdi.fmi.slave import (
        DEFAULT_EXPERIMENT,
        ON_FAULT_PARAMETER,
        ROBOT_PARAM_NAMES,
        ROBOT_PARAMETERS,
        STATE_DESCRIPTIONS,
        SUPERVISOR_ACTION_INTEGERS,
        SUPERVISOR_FAULT_BOOLEANS,
        SUPERVISOR_FAULT_REALS,
        ReferenceSampler,
        StepError,
        boolean,
        finite_inputs,
        fmi_boundary,
        integer,
        log,
        parse_trajectory_parameter,
        reals,
        sample_time,
        sample_time_parameter,
        sample_times,
        string,
        torque_descriptions,
    )
    from fdi.model import INPUT_NAMES, PAPER_TORQUES, STATE_NAMES, OperatingPoint, RobotParams
    from fdi.trajectory import STOP_MODES, TrackingController, check_feasible, required_torques

REF_NAMES = tuple(n + "_ref" for n in INPUT_NAMES)
TUNABLE = Fmi2Variability.tunable
FIXED = Fmi2Variability.fixed
PARAM = Fmi2Causality.parameter


def _horizon(traj, start, stop):
    """Seconds over which the trajectory's torques are checked, and whether that is the experiment's length:
    startTime to stopTime when the master gives a stop time, else one lap or the whole path."""
    if stop is not None and stop > start:
        return stop - start, True
    for attr in ("period", "duration"):
        v = getattr(traj, attr, None)
        if v is not None and np.isfinite(v) and v > 0:
            return float(v), False
    return 1.0, False


@fmi_boundary
class Supervisor(Fmi2Slave):
    """The robot's controller: fault_detected and the measured state in, commanded torques out."""

    author = "fdi"
    description = ("Supervisor: operating-point torques (fdi.evaluation.Supervisor) or, with a trajectory, the "
                   "tracking controller (fdi.trajectory.TrackingController, fdi.evaluation.TrackingSupervisor); "
                   "stops the robot stop_delay after the first fault_detected")
    default_experiment = DEFAULT_EXPERIMENT
    #: what fdi.fmi.build runs to find the modules the FMU needs (start values): constant torques, a trajectory,
    #: a recording (its cubic spline is scipy's)
    requirement_probes: ClassVar[list] = [
        {}, {"trajectory": '{"name": "circle", "radius": 0.2, "speed": 0.02}'},
        {"trajectory": '{"name": "recorded", "t": [0, 1, 2, 3], "X": [0, 0.01, 0.02, 0.03], "Y": [0, 0, 0, 0], '
                       '"phi": [0, 0, 0, 0]}'}]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        point = OperatingPoint.paper()
        params = RobotParams()
        boolean(self, "fault_detected", "a fault has been isolated (the Diagnoser's fault_detected) [-]",
                Fmi2Causality.input, start=False)
        self.y = reals(self, STATE_NAMES, [f"tracking controller's measurement: {STATE_DESCRIPTIONS[n]}"
                                           for n in STATE_NAMES], Fmi2Causality.input, start=point.state())
        self.tau = reals(self, INPUT_NAMES, torque_descriptions("commanded to"),
                         Fmi2Causality.output, start=PAPER_TORQUES, variability=Fmi2Variability.discrete)
        boolean(self, "stopped", "the stop is in force (torques zero, or holding the pose) [-]", Fmi2Causality.output)
        self.ref = reals(self, REF_NAMES, [f"operating-point torque of wheel {i} (without a trajectory) [N.m]"
                                           for i in (1, 2, 3)], PARAM, start=PAPER_TORQUES, variability=TUNABLE)
        boolean(self, "stop", "stop the robot after isolation [-]", PARAM, start=True, variability=TUNABLE)
        self.delay = reals(self, ("stop_delay",), ["delay from the first fault_detected to the stop [s]"],
                           PARAM, start=(0.2,), variability=TUNABLE)
        string(self, "trajectory", "reference path: JSON of a trajectory's as_dict() (fdi.trajectory), e.g. "
               '{"name": "figure8", "size": 0.25, "speed": 0.03}; empty: the operating-point torques tau_ref [-]',
               PARAM, start="", variability=FIXED)
        string(self, "stop_mode", "what the stop does: hold (rest at the pose measured at the stop, needs a "
               "trajectory) or zero-torque; empty: hold with a trajectory, zero-torque without [-]",
               PARAM, start="", variability=FIXED)
        self.ctl_par = reals(self, ("tau_max", "wn", "zeta"),
                             ["torque limit per wheel of the tracking controller [N.m]",
                              "natural frequency of the tracking error dynamics [1/s]",
                              "damping ratio of the tracking error dynamics [1]"],
                             PARAM, start=(0.5, 4.0, 1.0), variability=FIXED)
        self.p = reals(self, ROBOT_PARAM_NAMES, {n: f"controller model: {d}" for n, d in ROBOT_PARAMETERS.items()},
                       PARAM, start=[params.as_dict()[n] for n in ROBOT_PARAM_NAMES], variability=FIXED)
        self.h = sample_time_parameter(self)
        # after every earlier variable, so that their value references stay
        for name, desc in SUPERVISOR_FAULT_BOOLEANS:
            boolean(self, name, desc, Fmi2Causality.input, start=False)
        self.rho = reals(self, [n for n, _ in SUPERVISOR_FAULT_REALS], [d for _, d in SUPERVISOR_FAULT_REALS],
                         Fmi2Causality.input)
        string(self, ON_FAULT_PARAMETER[0], ON_FAULT_PARAMETER[1], PARAM, start="stop", variability=FIXED)
        for name, desc in SUPERVISOR_ACTION_INTEGERS:
            integer(self, name, desc, Fmi2Causality.output, start=-1 if name == "action" else 0,
                    variability=Fmi2Variability.discrete)
        #: ModelStructure/InitialUnknowns: tau_i starts at tau_i_ref (or the trajectory's feedforward), stopped false.
        self.initial_dependencies = dict(zip(INPUT_NAMES, ([r, "trajectory"] + list(ROBOT_PARAM_NAMES)
                                                           for r in REF_NAMES)), stopped=[], action=[], reason=[])
        self.flagged = np.zeros(3, dtype=bool)
        self.sizes = np.full(3, np.nan)
        self.dead = -1
        self.t_flag = None
        self.t_start = 0.0
        self.t_stop = None
        self.ctl = None
        self.reference = None
        self.mode = "zero-torque"

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.t_start = float(start_time or 0.0)
        self.t_stop = None if stop_time is None else float(stop_time)

    def exit_initialization_mode(self):
        sample_time(self.h[0])
        finite_inputs(REF_NAMES, self.ref, 0.0, what="parameter")
        finite_scalar("stop_delay", self.delay[0], low=0.0)
        traj = parse_trajectory_parameter(self.trajectory, self.resources)
        mode = self.stop_mode.strip() or ("hold" if traj is not None else "zero-torque")
        if mode not in STOP_MODES:
            raise ScenarioError(f"stop_mode = {self.stop_mode!r}; expected one of {', '.join(STOP_MODES)} "
                                "(or empty for the default)")
        if mode == "hold" and traj is None:
            raise ScenarioError("stop_mode = 'hold' needs the tracking controller, i.e. a trajectory; without one "
                                "the stop is 'zero-torque'")
        self.mode = mode
        on_fault = self.on_fault.strip()
        if on_fault not in ON_FAULT:
            raise ScenarioError(f"on_fault = {self.on_fault!r}; expected one of {', '.join(ON_FAULT)}")
        if on_fault != "stop" and traj is None:
            raise ScenarioError(f"on_fault = {on_fault!r} carries the robot on along its path after the flag: it "
                                "needs a trajectory")
        self.on_fault_code = ON_FAULT.index(on_fault)
        self.action, self.reason, self.dead = -1, 0, -1
        self.flagged[:] = False
        self.sizes[:] = np.nan
        self.t_flag = None
        self.stopped = False
        self.ctl = self.reference = None
        if traj is None:
            self.tau[:] = self.ref
            return
        tau_max, wn, zeta = self.ctl_par.tolist()
        params = RobotParams(**dict(zip(ROBOT_PARAM_NAMES, self.p.tolist())))
        self.ctl = TrackingController(params, wn=wn, zeta=zeta, tau_max=tau_max)
        horizon, known = _horizon(traj, self.t_start, self.t_stop)
        try:
            check_feasible(traj, horizon, self.ctl.tau_max, params)
        except ScenarioError as exc:
            if known:
                raise
            log(self, f"{self.modelName} '{self.instance_name}': {exc}; the master gave no stop time, so this was "
                f"checked over {horizon:.3g} s (one lap, or the whole path): where the torques exceed tau_max the "
                "controller scales them down and the robot falls behind its reference", Fmi2Status.warning)
        self.reference = ReferenceSampler(traj)
        u0 = required_torques(traj, [0.0], params)[0]
        self.tau[:] = u0 * min(1.0, self.ctl.tau_max / max(np.abs(u0).max(), 1e-300))

    def do_step(self, current_time, step_size):
        h = float(self.h[0])
        times = sample_times(current_time, step_size, h)
        finite_inputs(REF_NAMES, self.ref, current_time, what="parameter")
        try:
            delay = finite_scalar("stop_delay", self.delay[0], low=0.0)
        except ValueError as exc:
            raise StepError(str(exc)) from None
        if self.ctl is not None:
            finite_inputs(STATE_NAMES, self.y, current_time)
        for t in times:  # the samples of this step, inputs held
            self._sample(t, h, delay)
        return True

    def _sample(self, t, h, delay):
        if self.fault_detected and self.t_flag is None:
            self.t_flag = t
        due = self.stop and self.t_flag is not None and t - self.t_flag >= delay - STEP_SLACK * h
        if due and self.action < 0:
            self._switch()
        if self.action > STOP:   # carrying on: a wheel flagged since stops the robot (fdi.accommodation)
            late = [i for i in range(3) if getattr(self, f"fault{i + 1}") and not self.flagged[i]]
            if late:
                self.action, self.reason = STOP, 3
        if not self.stopped and due and self.action == STOP:
            self.stopped = True
            if self.ctl is not None:
                self.ctl.stop(self.y, self.mode)
        if self.ctl is None:
            self.tau[:] = 0.0 if self.stopped else self.ref
            return
        pos, vel, acc = self.reference.at(t - self.t_start, h)
        u = self.ctl.command(self.y, pos, vel, acc)
        if not self.stopped and self.action == COMPENSATE:
            compensate_command(self.flagged, self.sizes, self.ctl.tau_max, u)
        elif not self.stopped and self.action == LIMP:
            c = self.ctl
            limp_command(c.coef, np.ascontiguousarray(self.y, dtype=float), pos[0], pos[1], vel[0], vel[1], acc[0],
                         acc[1], c.kp, c.kd, c.tau_max, self.dead, u)
        self.tau[:] = u

    def _switch(self):
        """The stop instant: which wheels are flagged and how large their faults are (the Diagnoser's), and what
        fdi.accommodation.decide_action makes of them."""
        for i in range(3):
            self.flagged[i] = bool(getattr(self, f"fault{i + 1}"))
            sized = bool(getattr(self, f"sized{i + 1}"))
            self.sizes[i] = float(self.rho[i]) if self.flagged[i] and sized else np.nan
            if self.flagged[i]:
                self.dead = i
        action, reason, _ = decide_action(self.on_fault_code, self.flagged, self.sizes, COMPENSABLE)
        self.action, self.reason = int(action), int(reason)


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
