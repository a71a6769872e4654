"""Residual evaluation: moving average, thresholds, latched flags, supervisor, bookkeeping.

The online objects here (:class:`MovingAverage`, :class:`OnlineDiagnoser`,
:class:`Supervisor`, :class:`TrackingSupervisor`, :class:`FaultInjector`,
:class:`SensorNoise`) step one sample at a time.  They are the reference
implementation of the simulation engine's inner loop and the code the FMUs
wrap; the fast engine in :mod:`fdi.simulation` is tested against them.

Step semantics at sample ``k`` (time ``t_k = k h``), shared by every engine:

1. the diagnoser takes ``y_k`` and computes ``r_k = M w_k - H y_k``, its moving
   average and norm, and latches flag ``i`` if ``||rbar_i|| > threshold``;
2. the supervisor commands ``u_k``: the operating-point torques, or zero once
   ``t_k >= t_first_flag + stop_delay``;
3. the diagnoser's state advances with ``(y_k, u_k)``; the fault injector
   applies ``u_k`` scaled by ``1 - rho_i`` for actuators whose fault time has
   come, and the plant integrates one step with the applied torques.

A robot that moves (a scenario with a trajectory, docs/moving.md) keeps these
three steps with two substitutions:

* step 1 with the body-frame ("decoupled") generators of
  :mod:`fdi.decoupling`: ``y_k`` is first mapped to ``z_k`` (``VX, VY``
  replaced by the body velocities ``Rot(-phi) [VX, VY]``) and the known input
  ``n_k``; ``r_k = M w_k - H z_k``, and in step 3 the filters advance with
  ``[z_k; u_k; n_k]`` instead of ``[y_k; u_k; 1]``.  The three hooks of
  :class:`OnlineDiagnoser` (``_output``, ``_filter_input``, ``_initial``) are
  where the subclass :class:`fdi.decoupling.MovingOnlineDiagnoser` does that;
* step 2 with :class:`TrackingSupervisor`: ``u_k`` is the tracking
  controller's command computed from ``y_k`` and the reference at ``t_k``
  (:func:`fdi.trajectory.track_command`); from the stop sample ``k_s`` on it
  is either zero (``"zero-torque"``) or the controller's command toward rest at
  the pose measured at ``k_s``, ``y_{k_s}[X, Y, phi]`` (``"hold"``,
  :func:`fdi.trajectory.hold_command`).
"""

from dataclasses import dataclass
from math import ceil

import numpy as np

from ._checks import as_vector, finite_scalar
from ._jit import kernel
from .exceptions import ScenarioError
from .severity import window_covariance
from .trajectory import STOP_MODES

__all__ = ["EVALUATIONS", "MovingAverage", "WindowGLR", "glr_statistic", "glr_weights", "OnlineDiagnoser",
           "Supervisor", "TrackingSupervisor", "FaultInjector", "SensorNoise", "Fault", "calibrate_threshold", "summarize", "window_samples", "fault_step"]

#: The detection rules on the residuals: the moving average (the default) and the window-limited GLR
#: (docs/theory.md §3.12); the index is the kernel's code.
EVALUATIONS = ("ma", "glr")

#: Time comparisons ``t >= t_event`` are made on sample indices, with this much slack in samples.
STEP_SLACK = 1e-9


def window_samples(window, h):
    """Number of samples of a moving-average window of ``window`` seconds (at least 1)."""
    window = finite_scalar("window", window, low=0.0, low_open=True)
    return max(1, int(round(window / h)))


def fault_step(t_event, h):
    """First sample index ``k`` with ``k h >= t_event``."""
    return int(ceil(t_event / h - STEP_SLACK))


class MovingAverage:
    """Causal, zero-initialised moving average of a vector signal over ``n`` samples.

    ``out_k = (1/n) sum_{j = k-n+1}^{k} x_j`` with ``x_j = 0`` for ``j < 0``.
    Kept as a ring buffer with a running sum (the same arithmetic, in the same
    order, as the compiled engine and the generated C code).
    """

    def __init__(self, size, n):
        self.size, self.n = int(size), int(n)
        if self.n < 1:
            raise ScenarioError(f"moving-average length must be at least 1 sample; got {n}")
        self.reset()

    def reset(self):
        self.buf = np.zeros((self.n, self.size))
        self.sum = np.zeros(self.size)
        self.idx = 0

    def update(self, x):
        self.sum += x - self.buf[self.idx]
        self.buf[self.idx] = x
        self.idx = (self.idx + 1) % self.n
        return self.sum / self.n


@kernel
def glr_statistic(U, r, buf, idx, s):
    """One sample of the window-limited GLR for a change in the mean of the residual (docs/theory.md §3.12).

    ``r`` (m,) goes into row ``idx`` of the ring buffer ``buf`` (L x m: the last L residuals, zero before the
    first); returns ``g = max over n = 1..L of ||U[n-1] s_n||^2`` with ``s_n`` the sum of the last ``n`` residuals
    and ``U[n-1]`` (lower triangular) the inverse Cholesky factor of its noise covariance, so that each term is
    ``s_n' Var(s_n)^-1 s_n = n m_n' (Var(s_n) / n)^-1 m_n`` (``m_n`` the mean of the last ``n``).  ``s`` (m,) is
    work space.  O(L m^2) per sample with the running sums.
    """
    L = buf.shape[0]
    m = buf.shape[1]
    for a in range(m):
        buf[idx, a] = r[a]
        s[a] = 0.0
    best = 0.0
    j = idx
    for n in range(L):
        for a in range(m):
            s[a] += buf[j, a]
        t = 0.0
        for a in range(m):
            acc = 0.0
            for b in range(a + 1):
                acc += U[n, a, b] * s[b]
            t += acc * acc
        if t > best:
            best = t
        j -= 1
        if j < 0:
            j = L - 1
    return best


def glr_weights(generators, noise_variance, n, size=None):
    """``U`` of each generator (stacked, zero-padded to ``size``: (ng, n, size, size)): ``U[i, j] = chol(s^2
    V_i[j])^-1`` with ``V_i`` the covariance of the sums of the last ``1 .. n`` residuals of generator ``i`` per unit
    noise variance (:func:`fdi.severity.window_covariance`) and ``s^2`` the noise variance on every output."""
    s2 = finite_scalar("noise variance", noise_variance, low=0.0)
    if s2 <= 0.0:
        raise ScenarioError(f"evaluation 'glr' weighs the residual by its noise covariance, which needs a positive "
                            f"noise variance; got {s2:g}")
    m = max(g.M.shape[0] for g in generators) if size is None else size
    out = np.zeros((len(generators), int(n), m, m))
    for i, g in enumerate(generators):
        k = g.M.shape[0]
        out[i, :, :k, :k] = np.linalg.inv(np.linalg.cholesky(s2 * window_covariance(g, n)))
    return out


class WindowGLR:
    """The window-limited GLR of :func:`glr_statistic` on one residual, sample by sample (the reference engine's;
    the compiled engine runs the same kernel).  ``U`` (L, m, m) from :func:`glr_weights`."""

    def __init__(self, U):
        self.U = np.ascontiguousarray(U, dtype=float)
        self.n = self.U.shape[0]
        self.reset()

    def reset(self):
        self.buf = np.zeros((self.n, self.U.shape[1]))
        self.work = np.zeros(self.U.shape[1])
        self.idx = 0

    def update(self, r):
        g = glr_statistic(self.U, np.asarray(r, dtype=float), self.buf, self.idx, self.work)
        self.idx = (self.idx + 1) % self.n
        return g


class OnlineDiagnoser:
    """A bank of discretised residual generators with evaluation and latched flags.

    Parameters
    ----------
    generators : list of fdi.design.DiscreteGenerator
        One per fault, all at the same sample time.
    window : float
        Moving-average window [s].
    threshold : float
        Threshold on ``||rbar_i||``.
    x0 : array_like, optional
        Initial state estimate; the filters start at ``w_i = P_i x0`` (zero if not given).
    elevated : float, optional
        A lower threshold: ``elevated_steps[i]`` is the first sample ``||rbar_i||`` exceeded it (None: never);
        the structured bank's verdict uses it (:func:`fdi.structured.decide`).  Default: ``threshold``.
    evaluation : {"ma", "glr"}
        The statistic the threshold is on: ``"ma"`` the norm of the moving average ``||rbar_i||``, ``"glr"`` the
        window-limited GLR of :func:`glr_statistic` over ``glr_window`` seconds of candidate onsets, the residual
        weighed by its noise covariance at ``noise_variance`` (docs/theory.md §3.12).  ``rnorm`` holds the
        statistic either way.

    Notes
    -----
    Three hooks say what the generators' matrices multiply, so that a bank in
    other coordinates (:class:`fdi.decoupling.MovingOnlineDiagnoser`) changes
    only them: :meth:`_output` (what ``H`` multiplies, default ``y``),
    :meth:`_filter_input` (what ``Bd`` multiplies, default ``[y; u; 1]``) and
    :meth:`_initial` (what ``P`` multiplies in :meth:`reset`, default ``x0``).
    """

    def __init__(self, generators, window=0.1, threshold=8e-4, x0=None, elevated=None, evaluation="ma",
                 glr_window=0.1, noise_variance=None):
        self.generators = list(generators)
        self.h = self.generators[0].h
        self.window = window
        self.threshold = finite_scalar("threshold", threshold, low=0.0, low_open=True)
        self.elevated = self.threshold if elevated is None else finite_scalar("elevated threshold", elevated,
                                                                               low=0.0, low_open=True)
        if evaluation not in EVALUATIONS:
            raise ScenarioError(f"evaluation must be one of {', '.join(EVALUATIONS)}; got {evaluation!r}")
        self.evaluation = evaluation
        self.nw = window_samples(window, self.h)
        if evaluation == "glr":
            U = glr_weights(self.generators, 0.0 if noise_variance is None else noise_variance,
                            window_samples(glr_window, self.h))
            self.mas = [WindowGLR(U[i, :, :g.M.shape[0], :g.M.shape[0]]) for i, g in enumerate(self.generators)]
        else:
            self.mas = [MovingAverage(g.M.shape[0], self.nw) for g in self.generators]
        self.x0 = None if x0 is None else as_vector("x0", x0)
        self.reset()

    @property
    def nfaults(self):
        return len(self.generators)

    def _output(self, y):
        """What ``H`` multiplies in the residual ``r = M w - H (.)``: the measurement ``y`` itself."""
        return y

    def _filter_input(self, y, u):
        """What ``Bd`` multiplies in ``w[k+1] = Ad w[k] + Bd (.)``: ``[y; u; 1]``."""
        return np.concatenate([y, u, [1.0]])

    def _initial(self, x0):
        """What ``P`` multiplies for the initial filter state ``w(0) = P (.)``: the state ``x0``."""
        return x0

    def filter_rows(self, Y, U):
        """:meth:`_output` and :meth:`_filter_input` of every row of ``Y`` (N x p) and ``U`` (N x 3) at once:
        ``(Z, V)``, what ``H`` and ``Bd`` multiply at each sample."""
        Y = np.asarray(Y, dtype=float)
        return Y, np.hstack([Y, np.asarray(U, dtype=float), np.ones((Y.shape[0], 1))])

    def reset(self, x0=None):
        """Restart: filters at ``P_i x0``, averages at zero, flags cleared."""
        if x0 is not None:
            self.x0 = as_vector("x0", x0)
        v0 = None if self.x0 is None else self._initial(self.x0)
        self.w = [g.P @ v0 if v0 is not None else np.zeros(g.order) for g in self.generators]
        for ma in self.mas:
            ma.reset()
        self.flags = np.zeros(self.nfaults, dtype=bool)
        self.latch_steps = [None] * self.nfaults
        self.elevated_steps = [None] * self.nfaults
        self.k = 0
        self.rnorm = np.zeros(self.nfaults)
        self.residuals = [np.zeros(g.M.shape[0]) for g in self.generators]  # r_i of the last evaluate

    def evaluate(self, y):
        """Residual norms ``||rbar_i||`` at the current sample; latches flags.

        Returns
        -------
        rnorm : ndarray
        flags : ndarray of bool
        """
        y = np.asarray(y, dtype=float)
        if not np.all(np.isfinite(y)):
            raise ScenarioError(f"measured output y at sample {self.k} is not finite: {y.tolist()}")
        yo = self._output(y)
        for i, (g, ma) in enumerate(zip(self.generators, self.mas)):
            r = g.M @ self.w[i] - g.H @ yo
            self.residuals[i] = r
            if self.evaluation == "glr":
                self.rnorm[i] = ma.update(r)
            else:
                rbar = ma.update(r)
                self.rnorm[i] = np.sqrt(rbar @ rbar)
            if not self.flags[i] and self.rnorm[i] > self.threshold:
                self.flags[i] = True
                self.latch_steps[i] = self.k
            if self.elevated_steps[i] is None and self.rnorm[i] > self.elevated:
                self.elevated_steps[i] = self.k
        return self.rnorm.copy(), self.flags.copy()

    def advance(self, y, u):
        """Advance every filter one sample with ``(y_k, u_k)``."""
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)):
            raise ScenarioError(f"commanded input u at sample {self.k} is not finite: {u.tolist()}")
        v = self._filter_input(np.asarray(y, float), u)
        for i, g in enumerate(self.generators):
            self.w[i] = g.Ad @ self.w[i] + g.Bd @ v
        self.k += 1

    def step(self, y, u):
        """:meth:`evaluate` then :meth:`advance`; returns ``(rnorm, flags)``."""
        out = self.evaluate(y)
        self.advance(y, u)
        return out


class Supervisor:
    """Commands the operating-point torques, and stops the robot after isolation.

    The torques go to zero at the first sample with ``t >= t_flag + delay``,
    where ``t_flag`` is the time the first flag latched.
    """

    def __init__(self, torques, h, stop=True, delay=0.2):
        self.torques = as_vector("torques", torques, 3)
        self.h = h
        self.stop = bool(stop)
        self.delay = finite_scalar("stop delay", delay, low=0.0)
        self.delay_steps = fault_step(self.delay, h)
        self.reset()

    def reset(self):
        self.first_flag = None
        self.stopped_at = None

    def _stopped(self, k, any_flag):
        """Bookkeeping of step 2: whether the robot is stopped at sample ``k``."""
        if any_flag and self.first_flag is None:
            self.first_flag = k
        if self.stop and self.first_flag is not None and k >= self.first_flag + self.delay_steps:
            if self.stopped_at is None:
                self.stopped_at = k
            return True
        return False

    def command(self, k, any_flag, y=None):
        """Torques commanded at sample ``k`` given whether any flag is latched now (``y`` unused)."""
        if self._stopped(k, any_flag):
            return np.zeros(3)
        return self.torques.copy()


class TrackingSupervisor(Supervisor):
    """The supervisor of a moving robot: the tracking controller's torques, and the stop after isolation.

    Step 2 of the module's step semantics with a trajectory: at sample ``k`` the
    command is ``controller.command(y_k, pos[k], vel[k], acc[k])``; the stop
    comes as in :class:`Supervisor`, and at the stop sample the controller is
    switched to ``stop_mode`` with the measurement of that sample
    (:meth:`fdi.trajectory.TrackingController.stop`): ``"hold"`` drives it to
    rest at the measured pose, ``"zero-torque"`` commands zero.

    Parameters
    ----------
    controller : fdi.trajectory.TrackingController
        Computes the torques from the measured state (it is reset here).
    reference : tuple of ndarray
        ``(pos, vel, acc)``, each ``(N, 3)``: the reference at ``t = k h``
        (:func:`fdi.trajectory.sample_reference`).
    h : float
        Sample time [s].
    stop : bool
        Stop the robot after isolation.
    delay : float
        Seconds from the first flag to the stop.
    stop_mode : {"hold", "zero-torque"}
        What the stop does.
    """

    def __init__(self, controller, reference, h, stop=True, delay=0.2, stop_mode="hold"):
        if stop_mode not in STOP_MODES:
            raise ScenarioError(f"stop mode must be one of {', '.join(STOP_MODES)}; got {stop_mode!r}")
        pos, vel, acc = (np.ascontiguousarray(a, dtype=float) for a in reference)
        if pos.ndim != 2 or pos.shape[1] != 3 or vel.shape != pos.shape or acc.shape != pos.shape:
            raise ScenarioError(f"reference must be three (N, 3) arrays (pos, vel, acc); got shapes "
                                f"{pos.shape}, {vel.shape}, {acc.shape}")
        self.controller = controller
        self.reference = (pos, vel, acc)
        self.stop_mode = stop_mode
        super().__init__(np.zeros(3), h, stop, delay)

    def reset(self):
        super().reset()
        self.controller.resume()

    def command(self, k, any_flag, y=None):
        """Torques commanded at sample ``k`` from the measurement ``y`` (6,) and the reference at ``t_k``."""
        if y is None:
            raise ScenarioError("TrackingSupervisor.command needs the measurement y of the sample")
        pos, vel, acc = self.reference
        if not 0 <= k < pos.shape[0]:
            raise ScenarioError(f"sample {k} is outside the reference (samples 0 .. {pos.shape[0] - 1})")
        if self._stopped(k, any_flag) and k == self.stopped_at:
            self.controller.stop(y, self.stop_mode)
        return self.controller.command(y, pos[k], vel[k], acc[k])


@dataclass(frozen=True)
class Fault:
    """An actuator fault: from ``time`` on, actuator ``actuator`` delivers
    ``(1 - severity)`` of its commanded torque (``severity = 1``: complete failure).
    In the model's terms ``m_i = -severity * u_i``."""

    actuator: int
    time: float = 25.0
    severity: float = 1.0

    def __post_init__(self):
        if isinstance(self.actuator, bool) or int(self.actuator) != self.actuator or not 1 <= self.actuator <= 3:
            raise ScenarioError(f"fault actuator must be 1, 2 or 3; got {self.actuator!r}")
        object.__setattr__(self, "actuator", int(self.actuator))
        object.__setattr__(self, "time", finite_scalar(f"fault time of actuator {self.actuator}", self.time, low=0.0))
        object.__setattr__(self, "severity", finite_scalar(f"severity of actuator {self.actuator}", self.severity,
                                                           low=0.0, high=1.0, low_open=True))


class FaultInjector:
    """Applies actuator faults between the command and the plant."""

    def __init__(self, faults, h):
        self.h = h
        self.gain_after = np.ones(3)
        self.steps = np.full(3, np.iinfo(np.int64).max)
        for f in faults:
            self.steps[f.actuator - 1] = fault_step(f.time, h)
            self.gain_after[f.actuator - 1] = 1.0 - f.severity

    def apply(self, k, u):
        """Applied torques at sample ``k`` for commanded torques ``u``."""
        return np.where(k >= self.steps, self.gain_after * u, u)


class SensorNoise:
    """Seeded Gaussian measurement noise, one draw of ``p`` values per sample.

    Draws come from ``numpy.random.default_rng(seed).normal(0, sqrt(variance), p)``
    sample after sample, which is the same stream as one draw of shape ``(N, p)``.
    """

    def __init__(self, variance=1e-6, seed=0, p=6):
        self.variance = finite_scalar("noise variance", variance, low=0.0)
        self.sigma = np.sqrt(self.variance)
        self.seed = int(seed)
        self.p = int(p)
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng(self.seed)

    def sample(self):
        return self.rng.normal(0.0, self.sigma, self.p)

    def block(self, n):
        """The next ``n`` samples at once, shape ``(n, p)``."""
        return self.rng.normal(0.0, self.sigma, (int(n), self.p))


def calibrate_threshold(rnorm, k_rms=4.0, margin=1.5, skip=0.0, h=None):
    """Thresholds derived from fault-free evaluated residuals.

    Parameters
    ----------
    rnorm : array_like, shape (N, nfaults)
        ``||rbar_i||`` over a fault-free run.
    k_rms : float
        Multiplier for the RMS rule ``threshold = k_rms * RMS``.
    margin : float
        Multiplier for the peak rule ``threshold = margin * peak``.
    skip : float
        Seconds at the start to leave out (the moving average's start-up); needs ``h``.

    Returns
    -------
    dict
        ``rms``, ``peak`` (per generator and overall), ``k_rms``, ``margin``,
        ``threshold_rms`` and ``threshold_peak`` (the overall value of each rule,
        the largest over the generators), and ``threshold`` (the larger of the two).
    """
    R = np.atleast_2d(np.asarray(rnorm, dtype=float))
    if R.shape[0] == 1 and R.shape[1] > 1 and np.ndim(rnorm) == 1:
        R = R.T
    if skip and h:
        R = R[int(round(skip / h)):]
    if R.size == 0 or not np.all(np.isfinite(R)):
        raise ScenarioError("fault-free residuals for calibration must be a non-empty array of finite numbers")
    rms = np.sqrt(np.mean(R ** 2, axis=0))
    peak = R.max(axis=0)
    t_rms = float(k_rms * rms.max())
    t_peak = float(margin * peak.max())
    return {"rms": rms.tolist(), "peak": peak.tolist(), "k_rms": k_rms, "margin": margin,
            "threshold_rms": t_rms, "threshold_peak": t_peak, "threshold": max(t_rms, t_peak)}


def summarize(latch_times, faults, stopped, nfaults=3, wrong_flag_horizon=None):
    """The scenario summary of docs/theory.md §6.

    Parameters
    ----------
    latch_times : sequence of float or None
        Absolute latch time of each flag (None: never latched).
    faults : sequence of Fault
    stopped : bool
        Whether the supervisor stopped the robot.
    wrong_flag_horizon : float, optional
        If given, ``wrong_flags_within`` lists the wrong flags that latched within
        this many seconds after the fault.

    Returns
    -------
    dict
        ``faulty``, ``fault_time``, ``latch_times``, ``detection_delay``
        (first flag after the fault), ``isolation_delay`` (until every faulty
        flag latched), ``isolated``, ``missed``, ``false_alarms``, ``wrong_flags``,
        ``stopped``.
    """
    faulty = sorted({f.actuator for f in faults})
    t_f = min((f.time for f in faults), default=None)
    lt = {str(i + 1): (None if latch_times[i] is None else float(latch_times[i])) for i in range(nfaults)}
    if t_f is None:
        false_alarms = [i for i in range(1, nfaults + 1) if lt[str(i)] is not None]
    else:
        false_alarms = [i for i in range(1, nfaults + 1) if lt[str(i)] is not None and lt[str(i)] < t_f]
    wrong = {}
    if t_f is not None:
        wrong = {str(i): lt[str(i)] for i in range(1, nfaults + 1)
                 if i not in faulty and lt[str(i)] is not None and lt[str(i)] >= t_f}
    post = [lt[str(i)] for i in range(1, nfaults + 1) if lt[str(i)] is not None and t_f is not None
            and lt[str(i)] >= t_f]
    detection = (min(post) - t_f) if post else None
    missed = [i for i in faulty if lt[str(i)] is None or (t_f is not None and lt[str(i)] < t_f)]
    isolated = bool(faulty) and not missed
    isolation = (max(lt[str(i)] for i in faulty) - t_f) if isolated else None
    out = {"faulty": faulty, "fault_time": t_f, "latch_times": lt, "detection_delay": detection,
           "isolation_delay": isolation, "isolated": isolated, "missed": missed,
           "false_alarms": false_alarms, "wrong_flags": wrong, "stopped": bool(stopped)}
    if wrong_flag_horizon is not None and t_f is not None:
        out["wrong_flags_within"] = {k: v for k, v in wrong.items() if v - t_f <= wrong_flag_horizon}
    return out
