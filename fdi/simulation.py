"""Closed-loop simulation: nonlinear plant, faults, sensor noise, diagnoser, supervisor.

Two engines run the same step semantics (see :mod:`fdi.evaluation`):

``"fast"`` (default)
    one compiled loop (Numba) over the whole run: RK4 plant, ZOH filters,
    moving averages, latches, the supervisor and the tracking controller, a few
    microseconds a step;
``"reference"``
    the online objects of :mod:`fdi.evaluation`, :mod:`fdi.decoupling` and
    :mod:`fdi.trajectory` and :class:`fdi.model.Robot` stepped from Python:
    slow, simple, and what the FMUs wrap.

A scenario chooses three things (:class:`Scenario`, docs/moving.md):

* the diagnoser scheme: ``"fixed"``, the generators designed at the operating
  point (:func:`fdi.design.design_bank`), or ``"decoupled"``, the body-frame
  generators of :func:`fdi.decoupling.design_moving_bank` that hold at every
  heading and speed;
* the torque source: the operating-point torques (no trajectory), or the
  tracking controller (:func:`fdi.trajectory.track_command`) on the measured
  state, with the reference sampled up front (:func:`fdi.trajectory.sample_reference`);
* the stop after isolation: ``"zero-torque"`` (the paper's), or ``"hold"``
  (rest at the pose measured at the stop sample, :func:`fdi.trajectory.hold_command`).

The noise is ``default_rng(seed).normal(0, sigma)`` drawn sample by sample (the
compiled engine draws it inside its loop and keeps it only with the traces; the
reference engine draws ``(N, p)`` up front, the same values), the stream the
sensor-noise object and FMU draw, so every engine sees the same noise for the
same seed.
"""

from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from ._checks import as_matrix, check_fits, finite_scalar, fmt_bytes
from .accommodation import ON_FAULT, SEARCH, FaultTolerantSupervisor, reason_text
from .decoupling import MovingOnlineDiagnoser, body_state, design_moving_bank, measured_names, signal_map
from .design import design_bank
from .evaluation import (
    EVALUATIONS,
    Fault,
    FaultInjector,
    OnlineDiagnoser,
    SensorNoise,
    Supervisor,
    TrackingSupervisor,
    fault_step,
    glr_weights,
    summarize,
    window_samples,
)
from .exceptions import ScenarioError
from .model import STATE_NAMES, OperatingPoint, RobotParams, linearize
from .plants import NominalPlant
from .sensors import SensorFaults, parse_sensor_faults, sensor_fault_arrays
from .severity import estimate_severity, severity_over_time
from .structured import ELEVATED, SENSOR_CONFIRM, decide, design_structured_bank
from .trajectory import (
    STOP_MODES,
    TrackingController,
    check_feasible,
    make_trajectory,
    required_torques,
    sample_reference,
)

#: The diagnoser schemes (see :class:`Scenario`).
SCHEMES = ("decoupled", "fixed")
#: Most samples a run or a moving-average window can have (the kernel counts them in 64-bit integers; long
#: before this the memory check refuses the run).
MAX_STEPS = 1e18
#: Default threshold on the GLR statistic (``Scenario.glr_threshold``): the one calibrated at 2 false alarms per
#: hour on random paths with the body-frame bank (docs/theory.md §3.12; the moving average's 8e-4 has fewer).
GLR_THRESHOLD = 160.0
#: Signals the co-simulation of :mod:`fdi.studies.cosim` records per step (for :meth:`Scenario.footprint`).
COSIM_RECORD_SIGNALS = 25
#: Bytes per sample of a recorded run besides the outputs: the kernel's traces (x, u_cmd, u_applied, rnorm),
#: time and flags, the CSV matrix (19 columns + the outputs) and the plots' copies.
_TRACE_BYTES = 8 * 15 + 8 + 3 + 8 * 19 + 96
#: Bytes per sample of a trajectory's reference (position, velocity, acceleration, and their construction).
_REFERENCE_BYTES = 2 * 9 * 8

__all__ = ["SCHEMES", "GLR_THRESHOLD", "COSIM_RECORD_SIGNALS", "Scenario", "SimulationResult", "simulate", "bank_arrays",
           "parse_faults", "paper_scenarios", "run_kernel", "run_summary", "footprint", "severity_of",
           "tracking_of", "tracking_from_traces", "accommodation_summary", "sensor_summary"]


def parse_faults(spec, time=25.0, severity=1.0):
    """Faults from a string such as ``"1,3"`` (``""``, ``"none"`` or None: fault-free).

    ``"0"`` is not fault-free: it is refused like any other actuator number outside 1, 2, 3.
    """
    if spec is None:
        return ()
    if isinstance(spec, str):
        s = spec.strip().lower()
        if s in ("", "none", "-"):
            return ()
        parts = [p.strip() for p in s.replace("+", ",").split(",") if p.strip()]
        out = []
        for p in parts:
            try:
                a = int(p)
            except ValueError:
                raise ScenarioError(f"--faults: {p!r} is not an actuator number; expected a list such as 1,3") from None
            out.append(a)
        spec = out
    acts = list(spec)
    for a in acts:
        if isinstance(a, bool) or not isinstance(a, (int, np.integer)) or not 1 <= a <= 3:
            raise ScenarioError(f"--faults: {a!r} is not an actuator; expected actuators among 1, 2, 3 "
                                "(or none for fault-free)")
    if len(set(acts)) != len(acts):
        raise ScenarioError(f"--faults lists an actuator twice: {acts}")
    return tuple(Fault(a, time, severity) for a in acts)


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run.

    Parameters
    ----------
    point : OperatingPoint, optional
        Design point of the fixed-point diagnoser, and without a trajectory the
        initial state of the plant and the torques the supervisor commands.
        Default: the paper's point; with a trajectory, the trajectory's start
        (its heading and velocity at ``t = 0``, equilibrium torques), so that
        the fixed scheme is designed where the robot starts.
    faults : tuple of Fault
        Actuator faults (empty: fault-free).
    sensor_faults : tuple of fdi.sensors.SensorFault
        Sensor faults on measured channels (bias, drift, stuck, more noise;
        :mod:`fdi.sensors`), at most one per channel; the diagnoser and the
        tracking controller both see the faulty measurement.  Also accepted as
        text (``"VX:bias:10:0.005"``) or dicts.  A channel ``C`` does not measure
        is refused.
    sensor_isolation : bool
        Run the structured bank of :mod:`fdi.structured` (wheel generators on
        ``phi, VX, VY, Vphi``, the kinematic and yaw generators) and declare wheel
        and sensor faults from its latches (:func:`fdi.structured.decide`)
        instead of the wheel bank alone.  Needs ``phi, VX, VY, Vphi`` measured.
    duration : float
        Run length [s].
    h : float
        Sample time of plant, filters and noise [s].
    noise_variance : float
        Variance of the Gaussian noise on each output.
    seed : int
        Noise seed.
    window : float
        Moving-average window [s].
    threshold : float
        Threshold on ``||rbar_i||``.
    stop : bool
        Stop the robot after isolation.
    stop_delay : float
        Seconds from the first flag to the stop.
    poles : tuple, optional
        Poles of every generator (default: :func:`fdi.design.default_poles`).
    plant_params : RobotParams
        Parameters of the simulated plant.
    design_params : RobotParams, optional
        Parameters the diagnoser is designed with (default: ``plant_params``).
    C : tuple of tuples, optional
        Measured outputs ``y = C x`` (default: every state).
    x0 : tuple, optional
        Initial plant state (default: the trajectory's initial state, else ``point.state()``).
    trajectory : trajectory of :mod:`fdi.trajectory`, optional
        Reference path (a ``Line``, ``Circle``, ``FigureEight``, ``Spin``,
        ``Waypoints`` or ``Recorded``, or its ``as_dict()``).  The torques then
        come from a :class:`fdi.trajectory.TrackingController` acting on the
        measured state; without it they are the operating-point torques.  Refused
        before anything runs if the torque limit cannot deliver it.
    scheme : {"decoupled", "fixed"}, optional
        The diagnoser: ``"decoupled"``, the body-frame generators of
        :mod:`fdi.decoupling` (exact at every heading and speed, needs phi, VX, VY
        and Vphi measured), or ``"fixed"``, the generators designed at ``point``.
        Default: ``"decoupled"`` with a trajectory, ``"fixed"`` without.
    stop_mode : {"hold", "zero-torque"}, optional
        What the stop after isolation does: ``"hold"`` brings the robot to rest
        under control at the pose measured when the stop began, ``"zero-torque"``
        commands zero torques.  Default: ``"hold"`` with a trajectory, else
        ``"zero-torque"`` (the paper's stop).
    tau_max : float
        Torque limit of the tracking controller per wheel [N m] (0.5).
    control_wn, control_zeta : float
        Natural frequency [rad/s] and damping requested of the tracking error dynamics (4, 1); the per-axis
        gains that give them (or the nearest the plant's friction allows) come from
        :func:`fdi.trajectory.tracking_gains`.
    on_fault : {"stop", "compensate", "limp"}
        What the supervisor does at the stop moment (``stop_delay`` after the first flag;
        :mod:`fdi.accommodation`): stop as before; ``"compensate"``: size each flagged wheel's fault and divide its
        command by ``1 - rho``; ``"limp"``: release the flagged wheel, the two others track X and Y.  Needs a
        trajectory and the stop; where it cannot carry on, a controlled stop with the reason.
    evaluation : {"ma", "glr"}
        The detection rule on the residuals (docs/theory.md §3.12): ``"ma"`` (the default) latches where the norm of
        the moving average over ``window`` exceeds ``threshold``; ``"glr"`` where the window-limited GLR for a
        change in the residual's mean, over onsets up to ``glr_window`` seconds back and with the residual weighed
        by its noise covariance at ``noise_variance``, exceeds ``glr_threshold``.
    glr_window : float
        Seconds of candidate onsets of the GLR (0.1).
    glr_threshold : float
        Threshold on the GLR statistic (:data:`GLR_THRESHOLD`).
    """

    point: OperatingPoint = None
    faults: tuple = ()
    sensor_faults: tuple = ()
    sensor_isolation: bool = False
    duration: float = 35.0
    h: float = 1e-3
    noise_variance: float = 1e-6
    seed: int = 0
    window: float = 0.1
    threshold: float = 8e-4
    stop: bool = True
    stop_delay: float = 0.2
    poles: tuple = None
    plant_params: RobotParams = field(default_factory=RobotParams)
    design_params: RobotParams = None
    C: tuple = None
    x0: tuple = None
    trajectory: object = None
    scheme: str = None
    stop_mode: str = None
    tau_max: float = 0.5
    control_wn: float = 4.0
    control_zeta: float = 1.0
    on_fault: str = "stop"
    evaluation: str = "ma"
    glr_window: float = 0.1
    glr_threshold: float = None

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("tau_max", finite_scalar("torque limit tau_max", self.tau_max, low=0.0, low_open=True))
        set_("control_wn", finite_scalar("controller natural frequency", self.control_wn, low=0.0, low_open=True))
        set_("control_zeta", finite_scalar("controller damping", self.control_zeta, low=0.0, low_open=True))
        traj = self.trajectory
        if isinstance(traj, dict):
            traj = make_trajectory(**traj)
        elif traj is not None and not hasattr(traj, "sample"):
            raise ScenarioError(f"trajectory must be a trajectory of fdi.trajectory or its as_dict(); got {traj!r}")
        set_("trajectory", traj)
        if self.point is None:
            if traj is None:
                set_("point", OperatingPoint.paper())
            else:
                s0 = traj.initial_state()
                set_("point", OperatingPoint(float(s0[2]), float(s0[3]), float(s0[4])))
        elif not isinstance(self.point, OperatingPoint):
            raise ScenarioError(f"point must be an fdi.model.OperatingPoint; got {self.point!r}")
        scheme = self.scheme if self.scheme is not None else ("decoupled" if traj is not None else "fixed")
        if scheme not in SCHEMES:
            raise ScenarioError(f"diagnoser scheme must be one of {', '.join(SCHEMES)}; got {scheme!r}")
        set_("scheme", scheme)
        mode = self.stop_mode if self.stop_mode is not None else ("hold" if traj is not None else "zero-torque")
        if mode not in STOP_MODES:
            raise ScenarioError(f"stop mode must be one of {', '.join(STOP_MODES)}; got {mode!r}")
        if mode == "hold" and traj is None:
            raise ScenarioError("stop mode 'hold' needs the tracking controller, i.e. a trajectory; without one the "
                                "stop is 'zero-torque'")
        set_("stop_mode", mode)
        set_("duration", finite_scalar("duration", self.duration, low=0.0, low_open=True))
        set_("h", finite_scalar("step h", self.h, low=0.0, low_open=True))
        if self.h > self.duration:
            raise ScenarioError(f"step h {self.h} s is longer than the duration {self.duration} s; expected a run of "
                                "at least one step")
        set_("noise_variance", finite_scalar("noise variance", self.noise_variance, low=0.0))
        set_("window", finite_scalar("window", self.window, low=0.0, low_open=True))
        for name, length in (("duration", self.duration), ("window", self.window)):
            if not np.isfinite(length / self.h) or length / self.h > MAX_STEPS:
                raise ScenarioError(f"{name} {length:g} s at step h {self.h:g} s is {length / self.h:.3g} steps, more "
                                    f"than a run can count ({MAX_STEPS:.0e}); expected a longer step or a shorter "
                                    f"{name}")
        if self.window < self.h * (1 - 1e-9):
            raise ScenarioError(f"window {self.window} s is shorter than the step h {self.h} s: the moving average "
                                "would hold less than one sample; expected a window of at least one step")
        set_("threshold", finite_scalar("threshold", self.threshold, low=0.0, low_open=True))
        set_("stop_delay", finite_scalar("stop delay", self.stop_delay, low=0.0))
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ScenarioError(f"seed must be a non-negative integer; got {self.seed!r}")
        set_("seed", int(self.seed))
        faults = tuple(self.faults)
        for f in faults:
            if not isinstance(f, Fault):
                raise ScenarioError(f"faults must be Fault objects; got {f!r}")
            if f.time >= self.duration:
                raise ScenarioError(f"fault time of actuator {f.actuator} is {f.time} s, beyond the duration "
                                    f"{self.duration} s; expected a time before the end of the run")
            if fault_step(f.time, self.h) >= self.steps:
                raise ScenarioError(f"fault time of actuator {f.actuator} is {f.time} s, after the last sample of "
                                    f"the run ({(self.steps - 1) * self.h:g} s at step h {self.h:g} s): the fault "
                                    "would never act; expected a time at or before the last sample")
        acts = [f.actuator for f in faults]
        if len(set(acts)) != len(acts):
            raise ScenarioError(f"an actuator has more than one fault: {acts}")
        set_("faults", tuple(sorted(faults, key=lambda f: f.actuator)))
        sensor = parse_sensor_faults(self.sensor_faults)
        for f in sensor:
            if fault_step(f.time, self.h) >= self.steps:
                raise ScenarioError(f"onset of the sensor fault on {f.channel} is {f.time:g} s, after the last sample "
                                    f"of the run ({(self.steps - 1) * self.h:g} s at step h {self.h:g} s); expected "
                                    "a time at or before the last sample")
        set_("sensor_faults", tuple(sorted(sensor, key=lambda f: STATE_NAMES.index(f.channel))))
        if self.poles is not None:
            set_("poles", tuple(np.asarray(self.poles).ravel().tolist()))
        if self.C is not None:
            set_("C", tuple(map(tuple, as_matrix("C", self.C, cols=6).tolist())))
        if self.x0 is not None:
            set_("x0", tuple(float(v) for v in np.asarray(self.x0, float).ravel()))
            if len(self.x0) != 6 or not np.all(np.isfinite(self.x0)):
                raise ScenarioError(f"x0 must be 6 finite numbers; got {self.x0}")
        if self.scheme == "decoupled":
            signal_map(np.eye(6) if self.C is None else np.array(self.C))   # refuses what it cannot transform
        if traj is not None and self.C is not None and measured_names(self.C) != STATE_NAMES:
            raise ScenarioError(
                f"the tracking controller needs every state measured in order ({', '.join(STATE_NAMES)}: C = I); "
                f"C measures {', '.join(_measured(self.C))}: drop the trajectory (constant torques) or measure all six")
        set_("sensor_isolation", bool(self.sensor_isolation))
        if self.on_fault not in ON_FAULT:
            raise ScenarioError(f"on_fault must be one of {', '.join(ON_FAULT)}; got {self.on_fault!r}")
        if self.on_fault != "stop" and (traj is None or not self.stop):
            raise ScenarioError(f"on_fault {self.on_fault!r} carries a robot on along its path from the moment it "
                                "would stop: it needs a trajectory" + ("" if self.stop else " and the stop (not --no-stop)"))
        if self.on_fault != "stop" and self.sensor_isolation:
            raise ScenarioError(f"on_fault {self.on_fault!r} with sensor isolation is not supported yet; run one or "
                                "the other")
        if self.sensor_isolation:
            missing = [n for n in ("phi", "VX", "VY", "Vphi") if n not in self.measured()]
            if missing:
                raise ScenarioError(f"sensor isolation needs phi, VX, VY and Vphi measured; {', '.join(missing)} "
                                    f"{'is' if len(missing) == 1 else 'are'} not")
        if self.sensor_faults:
            self.sensor_fault_model()   # refuses a channel that is not measured, or noise to multiply without noise
        self._check_evaluation()
        if traj is not None:
            check_feasible(traj, self.duration, self.tau_max, self.plant_params)

    def _check_evaluation(self):
        """``evaluation``, ``glr_window`` and ``glr_threshold``, each refused in one line."""
        if self.evaluation not in EVALUATIONS:
            raise ScenarioError(f"evaluation must be one of {', '.join(EVALUATIONS)}; got {self.evaluation!r}")
        glr_threshold = GLR_THRESHOLD if self.glr_threshold is None else self.glr_threshold
        object.__setattr__(self, "glr_threshold", finite_scalar("glr_threshold", glr_threshold, low=0.0,
                                                                low_open=True))
        object.__setattr__(self, "glr_window", finite_scalar("glr_window", self.glr_window, low=0.0, low_open=True))
        if self.evaluation == "glr":
            if self.glr_window < self.h * (1 - 1e-9) or self.glr_window > self.duration:
                raise ScenarioError(f"glr_window {self.glr_window:g} s is outside [step h {self.h:g} s, duration "
                                    f"{self.duration:g} s]; expected onsets from one step back to at most the run")
            if self.noise_variance <= 0.0:
                raise ScenarioError(f"evaluation 'glr' weighs the residual by its noise covariance, which needs a "
                                    f"positive noise variance; got {self.noise_variance:g}")
            if self.sensor_isolation:
                raise ScenarioError("evaluation 'glr' with sensor isolation is not supported yet (the structured "
                                    "bank's verdict is tuned on the moving average); expected evaluation 'ma'")

    @property
    def detection_threshold(self):
        """The threshold of the scenario's rule: ``threshold`` (moving average) or ``glr_threshold`` (GLR)."""
        return self.glr_threshold if self.evaluation == "glr" else self.threshold

    def measured(self):
        """Names of the measured states in the order of ``y`` (``C`` must select states one by one)."""
        if self.C is None:
            return STATE_NAMES
        names = _measured(self.C)   # (measured_names' refusal points to the fixed scheme, no help here)
        odd = [n for n in names if n not in STATE_NAMES]
        if odd:
            raise ScenarioError(f"C row {odd[0]} is not a row of the identity: the outputs are not states one by "
                                "one, so no channel can be named (sensor faults need C to select measured states)")
        return tuple(names)

    def sensor_fault_model(self):
        """The scenario's sensor faults as a :class:`fdi.sensors.SensorFaults` on its measurement."""
        return SensorFaults(self.sensor_faults, self.measured(), self.h, self.noise_variance)

    @property
    def steps(self):
        return int(round(self.duration / self.h))

    def footprint(self, record=True, engine="fast"):
        """The bytes a run of this scenario allocates, worked out before anything is.

        Parameters
        ----------
        record : bool
            With the traces (``fdi simulate``: :class:`SimulationResult`, the CSV
            matrix, the plots) or without (campaigns: only latches and peaks).
        engine : {"fast", "reference", "cosim"}
            ``"cosim"`` adds the co-simulation master's record of
            :data:`COSIM_RECORD_SIGNALS` signals (always kept).

        Returns
        -------
        dict
            ``steps``, ``per_step`` (bytes per sample: the reference samples of a
            trajectory, the traces with the noise drawn), ``buffers`` (the
            moving averages' ring buffers: 3 x window samples x outputs) and
            ``total``.  A run of the compiled engine without traces (campaigns)
            draws its noise sample by sample and needs per sample only the
            reference of a trajectory, 0 bytes without one: any duration fits.
        """
        glr = self.evaluation == "glr"
        return footprint(self.steps, 6 if self.C is None else len(self.C),
                         window_samples(self.glr_window if glr else self.window, self.h), self.trajectory is not None,
                         record, engine, glr)

    def check_size(self, record=True, engine="fast", what="the run"):
        """Refuse, in one line, a run whose :meth:`footprint` exceeds :func:`fdi._checks.memory_limit`.

        The message gives the bytes it would need, where they go and the limit
        (half the machine's memory unless ``FDI_MEMORY_LIMIT`` says otherwise).

        Raises
        ------
        ScenarioError
        """
        f = self.footprint(record, engine)
        steps = f"{f['steps']:,}" if f["steps"] < 1e15 else f"{f['steps']:.3g}"
        detail = (f"{steps} steps x {f['per_step']} B for duration {self.duration:g} s at step {self.h:g} s, and "
                  f"{fmt_bytes(f['buffers'])} of moving-average buffers for window {self.window:g} s")
        fix = "shorten the window" if f["buffers"] > f["total"] / 2 else "shorten the duration or lengthen the step"
        return check_fits(f["total"], what, detail, fix)

    @property
    def diagnoser_params(self):
        return self.design_params or self.plant_params

    def initial_state(self):
        if self.x0 is not None:
            return np.array(self.x0)
        return self.trajectory.initial_state() if self.trajectory is not None else self.point.state()

    def torques(self):
        """The supervisor's operating-point torques (from the diagnoser's model)."""
        return self.point.torques(self.diagnoser_params)

    def with_(self, **kw):
        return replace(self, **kw)

    @classmethod
    def from_options(cls, faults=None, fault_time=25.0, severity=1.0, duration=35.0, seed=0, phi=None,
                     vx=None, vy=None, window=0.1, threshold=8e-4, stop=True, **kw):
        """A scenario from the command-line options of docs/theory.md §6.

        Without ``phi``, ``vx`` or ``vy`` the point is the paper's (torques
        ``(-0.05, -0.05, 0.1)``); with any of them, the equilibrium torques at
        ``(phi, vx, vy)`` (unset ones default to ``0, 0.02, 0``).  With a
        ``trajectory`` (in ``kw``) and none of them, the point is the
        trajectory's start (see :class:`Scenario`).
        """
        if phi is None and vx is None and vy is None:
            point = None
        else:
            point = OperatingPoint(0.0 if phi is None else phi, 0.02 if vx is None else vx, 0.0 if vy is None else vy)
        fault_time = finite_scalar("fault time", fault_time, low=0.0)
        return cls(point=point, faults=parse_faults(faults, fault_time, severity), duration=duration, seed=seed,
                   window=window, threshold=threshold, stop=stop, **kw)

    def as_dict(self):
        return {"point": self.point.as_dict(),
                "faults": [{"actuator": f.actuator, "time": f.time, "severity": f.severity} for f in self.faults],
                "sensor_faults": [f.as_dict() for f in self.sensor_faults],
                "sensor_isolation": self.sensor_isolation,
                "duration": self.duration, "h": self.h, "noise_variance": self.noise_variance, "seed": self.seed,
                "window": self.window, "threshold": self.threshold, "stop": self.stop,
                "stop_delay": self.stop_delay, "poles": None if self.poles is None else list(self.poles),
                "plant_params": self.plant_params.as_dict(),
                "design_params": self.diagnoser_params.as_dict(),
                "C": None if self.C is None else [list(r) for r in self.C],
                "x0": self.initial_state().tolist(),
                "trajectory": None if self.trajectory is None else self.trajectory.as_dict(),
                "scheme": self.scheme, "stop_mode": self.stop_mode, "tau_max": self.tau_max,
                "control_wn": self.control_wn, "control_zeta": self.control_zeta, "on_fault": self.on_fault,
                "evaluation": self.evaluation, "glr_window": self.glr_window, "glr_threshold": self.glr_threshold}


def footprint(steps, outputs=6, window=100, trajectory=False, record=True, engine="fast", glr=False):
    """The bytes of a run of ``steps`` samples (see :meth:`Scenario.footprint`), from its sizes alone.

    ``outputs`` measured outputs, ``window`` samples in each moving average (with ``glr``, candidate onsets of the
    GLR, whose weights and their covariances add ``outputs x outputs`` values per sample of it, twice),
    ``trajectory`` whether a reference is sampled, ``record`` whether the traces
    are kept, ``engine`` ``"fast"``, ``"reference"`` or ``"cosim"``.
    """
    if engine not in ("fast", "reference", "cosim"):
        raise ScenarioError(f"engine must be 'fast', 'reference' or 'cosim'; got {engine!r}")
    per = _REFERENCE_BYTES if trajectory else 0  # a run without traces: the reference only (the noise is streamed)
    if record or engine != "fast":
        per += _TRACE_BYTES + 24 * outputs  # with the noise drawn (up front for the reference engine)
    if engine == "cosim":
        per += 16 * (COSIM_RECORD_SIGNALS + 1)
    buffers = 3 * window * outputs * 8 * ((1 if engine == "fast" else 2) + (2 * outputs if glr else 0))
    return {"steps": int(steps), "per_step": per, "buffers": buffers, "total": int(steps) * per + buffers}


def _measured(C):
    """Names of what each row of ``C`` measures (a state name, or the row itself)."""
    out = []
    for row in np.asarray(C, dtype=float):
        nz = np.flatnonzero(row)
        out.append(STATE_NAMES[nz[0]] if nz.size == 1 and row[nz[0]] == 1.0 else str(row.tolist()))
    return out


def paper_scenarios(**kw):
    """The paper's seven scenarios: fault-free, each single and each pair of complete failures at 25 s."""
    sets = [(), (1,), (2,), (3,), (1, 2), (1, 3), (2, 3)]
    t = kw.pop("fault_time", 25.0)
    names = ["fault-free" if not s else "fault " + "+".join(map(str, s)) for s in sets]
    return [(name, Scenario(faults=parse_faults(list(s), t), **kw)) for name, s in zip(names, sets)]


@lru_cache(maxsize=64)
def _design_cached(point, params, C, poles, h):
    lm = linearize(point, params, None if C is None else np.array(C))
    d = design_bank(lm, poles=None if poles is None else np.array(poles))
    return d, d.discretize(h)


@lru_cache(maxsize=64)
def _structured_cached(scheme, point, params, C, poles, h, window):
    d = design_structured_bank(params, None if C is None else np.array(C), scheme=scheme, point=point,
                               poles=None if poles is None else np.array(poles), h=h, window=window)
    return d, d.discretize(h)


@lru_cache(maxsize=64)
def _moving_cached(params, C, poles, h):
    d = design_moving_bank(params, None if C is None else np.array(C), poles=None if poles is None else np.array(poles))
    return d, d.discretize(h)


#: Kernel codes of the schemes (``arrays["mode_code"]``).
MODE_CODES = {"fixed": 0, "decoupled": 1}


def bank_arrays(scenario):
    """The diagnoser of a scenario's scheme: its design, discretisation, and padded arrays for the kernel.

    Returns
    -------
    design : DiagnoserDesign or fdi.decoupling.MovingDesign
        ``"fixed"``: the bank designed at ``scenario.point``; ``"decoupled"``:
        the body-frame bank.
    discrete : list of DiscreteGenerator (BodyFrameGenerator for ``"decoupled"``)
    arrays : dict
        ``Ad (ng, q, q)``, ``Bd (ng, q, p + 4)`` (fixed: multiplies ``[y; u; 1]``)
        or ``(ng, q, p + 9)`` (decoupled: ``[z; u; n]``), ``M (ng, r, q)``,
        ``H (ng, r, p)``, ``P (ng, q, 6)``, zero-padded to the largest order
        ``q`` and residual size ``r``; ``mode`` (the scheme) and ``mode_code``
        (its kernel code), ``signals`` (the signal map of the measurement,
        :func:`fdi.decoupling.signal_map`; all -1 for the fixed scheme) and
        ``coef`` (the diagnoser's ``(a1, a2, a4, b1, b2)``).  ``P`` multiplies
        the state ``x0`` (fixed) or its body-frame transform ``T(x0)``
        (decoupled) for the initial filter state.
    """
    params = scenario.diagnoser_params
    if scenario.sensor_isolation:
        d, disc = _structured_cached(scenario.scheme, scenario.point if scenario.scheme == "fixed" else None, params,
                                     scenario.C, scenario.poles, scenario.h, scenario.window)
        signals = d.signals.copy() if scenario.scheme == "decoupled" else np.full(6, -1, dtype=np.int64)
    elif scenario.scheme == "decoupled":
        d, disc = _moving_cached(params, scenario.C, scenario.poles, scenario.h)
        signals = d.signals.copy()
    else:
        d, disc = _design_cached(scenario.point, params, scenario.C, scenario.poles, scenario.h)
        signals = np.full(6, -1, dtype=np.int64)
    ng = len(disc)
    q = max(g.order for g in disc)
    r = max(g.M.shape[0] for g in disc)
    p = disc[0].H.shape[1]
    nin = disc[0].Bd.shape[1]
    Ad = np.zeros((ng, q, q))
    Bd = np.zeros((ng, q, nin))
    M = np.zeros((ng, r, q))
    H = np.zeros((ng, r, p))
    P = np.zeros((ng, q, 6))
    for i, g in enumerate(disc):
        qi, ri = g.order, g.M.shape[0]
        Ad[i, :qi, :qi] = g.Ad
        Bd[i, :qi] = g.Bd
        M[i, :ri, :qi] = g.M
        H[i, :ri] = g.H
        P[i, :qi] = g.P
    stops = d.stops if scenario.sensor_isolation else np.ones(ng, dtype=bool)
    return d, disc, {"Ad": Ad, "Bd": Bd, "M": M, "H": H, "P": P, "stops": stops, "mode": scenario.scheme,
                     "mode_code": MODE_CODES[scenario.scheme], "signals": signals,
                     "coef": params.coefficients().as_array()}


@dataclass
class SimulationResult:
    """The record of one run.

    Arrays have one row per sample ``k = 0 .. N-1`` (time ``t = k h``):
    ``x`` true state, ``y`` measured output, ``u_cmd`` commanded and ``u_applied``
    applied torques, ``rnorm`` the evaluated residuals ``||rbar_i||`` (with
    sensor isolation, every residual of the structured bank), ``flags`` the
    latched wheel flags (with sensor isolation, the wheels declared) and
    ``sensor_flags`` the sensors declared (with sensor isolation, else None).  ``summary`` is the dict of :func:`fdi.evaluation.summarize`
    plus peaks; ``peak_pre_fault`` is the largest ``||rbar_i||`` before the first
    fault (the whole run when fault-free).  ``ref`` is the reference pose
    ``(X, Y, phi)`` at every sample (N, 3) when the robot follows a trajectory,
    else None.
    """

    scenario: Scenario
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u_cmd: np.ndarray
    u_applied: np.ndarray
    rnorm: np.ndarray
    flags: np.ndarray
    latch_steps: list
    stop_step: int
    summary: dict
    design: object = None
    ref: np.ndarray = None
    sensor_flags: np.ndarray = None

    @property
    def residual_names(self):
        """``r1, r2, r3`` (the wheel generators), then the structured bank's sensor residuals (``r_KX``, ...)."""
        names = ["r1", "r2", "r3"]
        if self.rnorm.shape[1] > 3:
            names += [f"r_{n}" for n in self.design.names[3:]]
        return names

    @property
    def latch_times(self):
        return [None if k is None else k * self.scenario.h for k in self.latch_steps]

    def columns(self):
        """Column names and the matrix of the CSV record."""
        names = (["time"] + list(STATE_NAMES) + [f"y_{n}" for n in range(1, self.y.shape[1] + 1)]
                 + ["tau1_cmd", "tau2_cmd", "tau3_cmd", "tau1", "tau2", "tau3"] + self.residual_names
                 + ["fault1", "fault2", "fault3"])
        cols = [self.t, self.x, self.y, self.u_cmd, self.u_applied, self.rnorm, self.flags.astype(float)]
        if self.sensor_flags is not None:
            names += [f"sensor_{c}" for c in self.scenario.measured()]
            cols.append(self.sensor_flags.astype(float))
        return names, np.column_stack(cols)


def _scenario_inputs(scenario):
    d, disc, arr = bank_arrays(scenario)
    p = arr["H"].shape[2]
    C = np.eye(6) if scenario.C is None else np.array(scenario.C)
    noise = SensorNoise(scenario.noise_variance, scenario.seed, p)  # the stream; the engines draw from it
    fk = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    fg = np.ones(3)
    for f in scenario.faults:
        fk[f.actuator - 1] = fault_step(f.time, scenario.h)
        fg[f.actuator - 1] = 1.0 - f.severity
    x0 = scenario.initial_state()
    measured = scenario.measured() if scenario.sensor_faults else ("",) * p   # names matter only with faults
    arr["sensor"] = sensor_fault_arrays(scenario.sensor_faults, measured, scenario.h)
    w0 = np.einsum("iqn,n->iq", arr["P"], body_state(x0) if arr["mode"] == "decoupled" else x0)
    return d, disc, arr, C, noise, fk, fg, x0, w0


def _controller(scenario):
    """The tracking controller of a scenario (None without a trajectory), on the diagnoser's model."""
    if scenario.trajectory is None:
        return None
    return TrackingController(scenario.diagnoser_params, scenario.control_wn, scenario.control_zeta, scenario.tau_max)


def _reference_samples(scenario):
    """The reference ``(pos, vel, acc)`` at every sample, each ``(N, 3)`` (empty ``(0, 3)`` without a trajectory)."""
    if scenario.trajectory is None:
        return tuple(np.zeros((0, 3)) for _ in range(3))
    return sample_reference(scenario.trajectory, scenario.steps, scenario.h)


def run_kernel(scenario, record=True, grid=None):
    """Run the compiled loop for ``scenario``.

    Parameters
    ----------
    record : bool
        Keep full traces (otherwise only latches and peaks, for campaigns).
    grid : array_like, optional
        Increasing thresholds; ``cross[i, g]`` is the first sample at which
        ``||rbar_i||`` exceeded ``grid[g]`` (-1: never).  Lets a campaign find the
        latch time for any threshold without rerunning (exact while the run is
        not stopped earlier than that latch).

    Returns
    -------
    dict with ``latch`` (3,), ``stop_step``, ``peak_pre`` (3,), ``peak_post`` (3,),
    ``cross`` (3, G) and, if ``record``, ``x, u_cmd, u_applied, rnorm``, ``noise``
    and ``ref`` (the reference pose (N, 3), or None without a trajectory).
    """
    from ._kernel import closed_loop  # lazy: loading the compiled kernel costs ~0.4 s
    scenario.check_size(record)
    d, disc, arr, C, noise, fk, fg, x0, w0 = _scenario_inputs(scenario)
    N = scenario.steps
    coef = scenario.plant_params.coefficients().as_array()
    nrec = N if record else 0
    X = np.zeros((nrec, 6))
    ng = arr["Ad"].shape[0]
    U = np.zeros((nrec, 3))
    UA = np.zeros((nrec, 3))
    RN = np.zeros((nrec, ng))
    grid = np.zeros(0) if grid is None else np.asarray(grid, dtype=float)
    if grid.size > 1 and np.any(np.diff(grid) <= 0):
        raise ScenarioError("threshold grid must be strictly increasing")
    cross = np.full((ng, grid.size), -1, dtype=np.int64)
    latch = np.full(ng, -1, dtype=np.int64)
    latch_low = np.full(ng, -1, dtype=np.int64)
    peaks = np.zeros((2, ng))
    kf_min = int(fk.min())
    ctl = _controller(scenario)
    rpos, rvel, racc = _reference_samples(scenario)
    kp = ctl.kp if ctl is not None else np.zeros(3)
    kd = ctl.kd if ctl is not None else np.zeros(3)
    kept = np.zeros((N if record else 0, C.shape[0]))  # the noise drawn, kept with the traces only
    on_fault = ON_FAULT.index(scenario.on_fault)
    search = fault_step(SEARCH, scenario.h)
    Lh = search + fault_step(scenario.stop_delay, scenario.h) + 2 if on_fault else 1
    hist_r = np.zeros((3, Lh, arr["M"].shape[1]))
    hist_u = np.zeros((Lh, 3))
    accom = np.zeros(7)
    trk = np.zeros(2)
    glr, Ug, gbuf = _glr_arrays(scenario, disc, arr["M"].shape[1])
    threshold = scenario.detection_threshold
    stop_step = closed_loop(coef, scenario.h, C, x0, scenario.torques(), fk, fg, N, noise.rng, noise.sigma, kept,
                            *arr["sensor"], arr["Ad"], arr["Bd"], arr["M"],
                            arr["H"], w0, window_samples(scenario.window, scenario.h), threshold,
                            ELEVATED * threshold, latch_low, arr["stops"], bool(scenario.stop), fault_step(scenario.stop_delay, scenario.h), kf_min, record,
                            grid, X, U, UA, RN, latch, peaks, cross, arr["mode_code"], arr["signals"], arr["coef"],
                            ctl is not None, scenario.stop_mode == "hold", rpos, rvel, racc, kp, kd,
                            float(scenario.tau_max), on_fault, search, hist_r, hist_u, accom, trk, glr, Ug, gbuf)
    out = {"latch": [None if k < 0 else int(k) for k in latch],
           "elevated": [None if k < 0 else int(k) for k in latch_low], "stop_step": None if stop_step < 0 else int(stop_step),
           "peak_pre": peaks[0].copy(), "peak_post": peaks[1].copy(), "cross": cross, "design": d,
           "accommodation": accommodation_summary(scenario, accom),
           "tracking": None if ctl is None else tracking_of(scenario, trk[0], trk[1], stop_step >= 0)}
    if record:
        out.update(x=X, u_cmd=U, u_applied=UA, rnorm=RN, noise=kept, C=C, ref=rpos if ctl is not None else None)
    return out


def _glr_arrays(scenario, disc, r):
    """The kernel's ``glr`` code, weights ``Ug`` (ng, L, r, r) and ring buffers ``gbuf`` (ng, L, r) of a scenario
    (one zero row of each with the moving average)."""
    ng = len(disc)
    if scenario.evaluation != "glr":
        return 0, np.zeros((ng, 1, r, r)), np.zeros((ng, 1, r))
    n = window_samples(scenario.glr_window, scenario.h)
    key = (id(disc), scenario.noise_variance, n, r)
    hit = _GLR_WEIGHTS.get(key)
    if hit is None or hit[0] is not disc:          # the discretisations are cached (bank_arrays): so are the weights
        if len(_GLR_WEIGHTS) >= 64:
            _GLR_WEIGHTS.clear()
        hit = _GLR_WEIGHTS[key] = (disc, glr_weights(disc, scenario.noise_variance, n, r))
    return EVALUATIONS.index("glr"), hit[1], np.zeros((ng, n, r))


#: The GLR weights of the discretisations of :func:`bank_arrays`: ``(id(disc), noise variance, L, r) -> (disc, U)``.
_GLR_WEIGHTS = {}


def _diagnoser(scenario, disc, arr, x0, elevated=None):
    """The online diagnoser of a scenario's scheme and detection rule over the generators ``disc``."""
    cls = MovingOnlineDiagnoser if arr["mode"] == "decoupled" else OnlineDiagnoser
    return cls(disc, scenario.window, scenario.detection_threshold, x0, elevated=elevated,
               evaluation=scenario.evaluation, glr_window=scenario.glr_window,
               noise_variance=scenario.noise_variance)


def accommodation_summary(scenario, accom):
    """``summary["accommodation"]`` from the kernel's ``accom`` (7,): the mode, when it switched, what it did, the
    sizes it used, and why it stopped instead (None with ``on_fault="stop"``)."""
    if scenario.on_fault == "stop":
        return None
    out = {"mode": scenario.on_fault, "switch_time": None, "action": None, "rho": {}, "reason": ""}
    if accom[0] < 0:
        return out
    rho = accom[3:6]
    out["switch_time"] = float(accom[6]) * scenario.h
    out["rho"] = {str(i + 1): float(rho[i]) for i in range(3) if rho[i] == rho[i]}
    out["action"] = ON_FAULT[int(accom[0])]
    out["reason"] = reason_text(int(accom[1]), int(accom[2]), rho, len(out["rho"]))
    return out


def _reference(scenario, plant=None):
    scenario.check_size(True, "reference")
    d, disc, arr, C, noise, fk, fg, x0, w0 = _scenario_inputs(scenario)
    N = scenario.steps
    noise = noise.block(N)
    plant = NominalPlant(scenario.plant_params) if plant is None else plant
    diag = _diagnoser(scenario, disc, arr, x0, ELEVATED * scenario.detection_threshold)
    ctl = _controller(scenario)
    if ctl is None:
        sup = Supervisor(scenario.torques(), scenario.h, scenario.stop, scenario.stop_delay)
        u0 = scenario.torques()
    else:
        ref = _reference_samples(scenario)
        if scenario.on_fault == "stop":
            sup = TrackingSupervisor(ctl, ref, scenario.h, scenario.stop, scenario.stop_delay, scenario.stop_mode)
        else:
            sup = FaultTolerantSupervisor(ctl, ref, scenario.h, scenario.stop_delay, scenario.stop_mode,
                                          scenario.on_fault, arr, C.shape[0])
        u0 = required_torques(scenario.trajectory, [0.0], scenario.diagnoser_params)[0]
    inj = FaultInjector(scenario.faults, scenario.h)
    sensors = scenario.sensor_fault_model() if scenario.sensor_faults else None
    ng = len(disc)
    X, U, UA, RN = (np.zeros((N, k)) for k in (6, 3, 3, ng))
    s = plant.initial(x0, inj.apply(0, u0))
    kf_min = int(fk.min())
    peaks = np.zeros((2, ng))
    for k in range(N):
        x = plant.output(s)
        y = C @ x + noise[k]
        if sensors is not None:
            y = sensors.apply(k, y, noise[k])
        rn, flags = diag.evaluate(y)
        if isinstance(sup, FaultTolerantSupervisor):
            sup.observe(k, diag.residuals, diag.latch_steps)
        u = sup.command(k, bool((flags & arr["stops"]).any()), y)
        ua = inj.apply(k, u)
        diag.advance(y, u)
        X[k], U[k], UA[k], RN[k] = x, u, ua, rn
        row = 0 if k < kf_min else 1
        peaks[row] = np.maximum(peaks[row], rn)
        s = plant.step(s, ua, scenario.h)
    return {"latch": list(diag.latch_steps), "elevated": list(diag.elevated_steps), "stop_step": sup.stopped_at, "peak_pre": peaks[0],
            "peak_post": peaks[1], "x": X, "u_cmd": U, "u_applied": UA, "rnorm": RN, "noise": noise, "C": C,
            "design": d, "ref": None if ctl is None else sup.reference[0],
            "accommodation": accommodation_summary(scenario, getattr(sup, "accom", None)),
            "tracking": None if ctl is None else tracking_from_traces(scenario, X, sup.reference[0], sup.stopped_at)}


def _verdict(scenario, out):
    """The structured bank's verdict on a run (:func:`fdi.structured.decide`), worked out once per run's output."""
    if "verdict" not in out:
        out["verdict"] = decide(out["latch"], out["design"].names, fault_step(SENSOR_CONFIRM, scenario.h),
                                out["elevated"])
    return out["verdict"]


def run_summary(scenario, out):
    """The summary of one run from the kernel's output (:func:`run_kernel` or the reference loop).

    :func:`fdi.evaluation.summarize` (wrong flags within 1 s listed apart) plus
    ``peak_pre_fault``, ``peak_post_fault``, ``stop_time``, ``scheme``,
    ``stop_mode`` and ``trajectory`` (its ``as_dict()``, or None), and with
    sensor faults ``injected_sensor_faults`` (their ``as_dict()``).
    """
    h = scenario.h
    verdict = None
    if scenario.sensor_isolation:
        verdict = _verdict(scenario, out)
        wheel_latch = [verdict["wheels"].get(i) for i in (1, 2, 3)]
    else:
        wheel_latch = out["latch"]
    summary = summarize([None if k is None else k * h for k in wheel_latch], scenario.faults,
                        out["stop_step"] is not None, wrong_flag_horizon=1.0)
    summary["peak_pre_fault"] = [float(v) for v in out["peak_pre"]]
    summary["peak_post_fault"] = [float(v) for v in out["peak_post"]]
    summary["stop_time"] = None if out["stop_step"] is None else out["stop_step"] * h
    summary["scheme"] = scenario.scheme
    summary["stop_mode"] = scenario.stop_mode
    summary["trajectory"] = None if scenario.trajectory is None else scenario.trajectory.as_dict()
    if scenario.sensor_faults:
        summary["injected_sensor_faults"] = [f.as_dict() for f in scenario.sensor_faults]
    if scenario.on_fault != "stop":
        summary["accommodation"] = out["accommodation"]
    if out.get("tracking") is not None:
        summary["tracking"] = out["tracking"]
    if verdict is not None:
        summary["peak_pre_fault"] = [float(v) for v in out["peak_pre"][:3]]
        summary["peak_post_fault"] = [float(v) for v in out["peak_post"][:3]]
        summary.update(sensor_summary(verdict, out["design"].names, out["latch"],
                                      np.maximum(out["peak_pre"], out["peak_post"]), h))
    return summary


def sensor_summary(verdict, names, latch, peaks, h, t0=0.0):
    """The summary keys of a structured verdict (:func:`fdi.structured.decide`): ``sensor_faults`` (channel: time),
    ``sensor_detected``, ``unexplained``, every residual's ``residual_latch_times`` and ``residual_peaks``."""
    at = lambda k: None if k is None else t0 + k * h  # noqa: E731
    return {"sensor_faults": {c: at(k) for c, k in verdict["sensors"].items()},
            "sensor_detected": at(verdict["sensor_detected"]), "unexplained": at(verdict["unexplained"]),
            "residual_latch_times": {n: at(k) for n, k in zip(names, latch)},
            "residual_peaks": {n: float(v) for n, v in zip(names, peaks)}}


#: A path is completed when the robot ends within this distance of its end [m] without having been stopped.
TRACK_TOL = 0.05


def tracking_of(scenario, max_after, final, stopped):
    """``summary["tracking"]``: the position error to the reference at the path's end (the last sample) [m], the
    largest from the first fault on (None fault-free) [m], and ``completed`` (not stopped, and within
    :data:`TRACK_TOL` at the end)."""
    return {"final_error": float(final), "max_error_after_fault": float(max_after) if scenario.faults else None,
            "completed": bool(not stopped and final <= TRACK_TOL)}


def tracking_from_traces(scenario, x, ref, stop_step):
    """:func:`tracking_of` from the true states ``x`` (N, 6) and the reference positions ``ref`` (N, 3) of a run."""
    err = np.sqrt((x[:, 0] - ref[:, 0]) ** 2 + (x[:, 1] - ref[:, 1]) ** 2)
    kf = min((fault_step(f.time, scenario.h) for f in scenario.faults), default=err.size)
    return tracking_of(scenario, err[kf:].max() if kf < err.size else 0.0, err[-1], stop_step is not None)


def _wheel_diagnoser(scenario):
    """The wheel generators of the scenario's scheme as an online diagnoser (for sizing faults from a record)."""
    _, disc, arr = bank_arrays(scenario)
    cls = MovingOnlineDiagnoser if arr["mode"] == "decoupled" else OnlineDiagnoser
    return cls(disc[:3], scenario.window, scenario.threshold, scenario.initial_state())


def severity_of(scenario, y, u_cmd, latch, over_time=False):
    """``{"wheel": SeverityEstimate.as_dict()}`` of every flagged wheel of a run (:mod:`fdi.severity`), sized by the
    wheel generators of the scenario's scheme from the measured ``y`` and the commanded ``u_cmd``; with
    ``over_time``, ``{wheel: [SeverityEstimate, ...]}`` as the data after the latch come in
    (:func:`fdi.severity.severity_over_time`)."""
    if all(k is None for k in latch):
        return {}
    diag = _wheel_diagnoser(scenario)
    if over_time:
        return severity_over_time(diag, y, u_cmd, latch, scenario.h, points=10)
    return {str(w): e.as_dict() for w, e in estimate_severity(diag, y, u_cmd, latch, scenario.h).items()}


def simulate(scenario, engine="fast", plant=None):
    """Run one scenario and return a :class:`SimulationResult`.

    Parameters
    ----------
    scenario : Scenario
    engine : {"fast", "reference"}
    plant : object, optional
        A plant of :mod:`fdi.plants` (``initial``, ``step``, ``output``) to run
        instead of the nominal robot with ``scenario.plant_params``; needs the
        reference engine.

    Raises
    ------
    ScenarioError
        Before anything is allocated, a run whose traces, noise and moving-average
        buffers (:meth:`Scenario.footprint`) exceed the memory limit
        (:func:`fdi._checks.memory_limit`: half the machine's, or ``FDI_MEMORY_LIMIT``).

    Examples
    --------
    >>> res = simulate(Scenario(faults=parse_faults("1"), duration=26.0))
    >>> res.summary["faulty"], res.summary["isolated"]
    ([1], True)
    """
    if plant is not None and engine != "reference":
        raise ScenarioError(f"a plant object runs only on the reference engine; got engine {engine!r}")
    if engine not in ("fast", "reference"):
        raise ScenarioError(f"engine must be 'fast' or 'reference'; got {engine!r}")
    scenario.check_size(True, engine)
    out = run_kernel(scenario, record=True) if engine == "fast" else _reference(scenario, plant)
    h = scenario.h
    N = scenario.steps
    summary = run_summary(scenario, out)
    latch = out["latch"]
    sensor_flags = None
    if scenario.sensor_isolation:  # the flags are the verdict's: wheels declared, sensors declared
        verdict = _verdict(scenario, out)
        latch = [verdict["wheels"].get(i) for i in (1, 2, 3)]
        sensor_flags = np.zeros((N, len(scenario.measured())), dtype=bool)
        for c, k in verdict["sensors"].items():
            sensor_flags[k:, scenario.measured().index(c)] = True
    t = np.arange(N) * h
    flags = np.zeros((N, 3), dtype=bool)
    for i, k in enumerate(latch):
        if k is not None:
            flags[k:, i] = True
    x = out["x"]
    y = x @ out["C"].T + out["noise"]
    if scenario.sensor_faults:
        y = scenario.sensor_fault_model().apply_rows(y, out["noise"])
    summary["severity"] = severity_of(scenario, y, out["u_cmd"], latch)
    return SimulationResult(scenario, t, x, y, out["u_cmd"], out["u_applied"], out["rnorm"], flags,
                            latch, out["stop_step"], summary, out["design"], out.get("ref"), sensor_flags)
