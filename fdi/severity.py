"""How much torque a flagged wheel lost: the fault size ``rho`` with a confidence interval.

After generator ``i`` latches, its residual is (docs/theory.md §3.11)

    r_i[k] = rho * phi_i[k; k0] + r_noise[k],

where ``phi_i[k; k0]`` is the generator's own response to the commanded torque ``u_i`` from the onset ``k0`` on
(``eps[k+1] = Ad eps[k] + b_i u_i[k]``, ``eps[k0] = 0``, ``phi = M eps``; ``b_i`` the column of ``Bd`` that
multiplies ``u_i``): a wheel that delivers ``(1 - rho) u_i`` while the filter is fed ``u_i`` leaves exactly that
in a residual blind to everything else.  ``rho`` and ``k0`` are estimated together as in Willsky & Jones' GLR
(1976): for every candidate onset the least-squares size over the window, and the onset whose fit explains most
of the residual.  The interval is the estimate's own spread under the measurement noise: ``r_noise`` is the
generator's response to white output noise of covariance ``s^2 I``, so ``Var(phi' r_noise)`` follows exactly
from the filter (an adjoint recursion over the window plus the stationary covariance of the filter state at the
onset), and ``s^2`` is read off the residual before the onset (or the fit's remainder when there is too little
of it).  The onset's own uncertainty is not in the interval.

The estimate needs excitation: a wheel that carried little torque after the onset leaves a residual that cannot
tell a small fault from a large one; the estimate then says so (``excited`` False, with the reason) and the
interval shows it.

Dependencies: numpy; ``scipy.linalg.solve_discrete_lyapunov`` once a fault is sized, imported there (the Diagnoser
FMU imports this module and needs no scipy before a flag).
"""

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from .exceptions import ScenarioError

__all__ = ["SeverityEstimate", "estimate_severity", "severity_over_time", "OnlineSeverity", "residual_covariance",
           "autocovariances", "window_covariance"]

#: Relative model-error floor of the interval: the error left without noise (0.2-0.3 % of rho on a figure eight)
#: and its spread over random paths (95 % intervals from the noise alone covered rho in 81-93 % of 869 sized
#: wheels; with the floor 94-97 %).
MODEL_FLOOR = 0.005
#: An interval wider than +- this is "too little torque to tell".
MAX_HALF_WIDTH = 0.15
#: How far before the latch the onset is looked for [s].
SEARCH = 3.0
#: How much data after the latch the estimate uses at most [s].
HORIZON = 1.0
#: Fewest samples of residual before the onset for the noise level; with fewer, the fit's remainder is used.
MIN_PRE = 200
#: Samples at the start of a record left out of the noise level (the filters' start from x0).
SETTLE = 50


@dataclass
class SeverityEstimate:
    """The size of one wheel's fault: ``estimate`` of ``rho`` (the lost fraction of its torque), the interval
    ``[low, high]`` at ``level``, the estimated onset time, the window used, and whether the wheel carried enough
    torque for the interval to mean something (``excited``; ``reason`` says why not)."""

    wheel: int
    estimate: float
    low: float
    high: float
    level: float
    onset: float
    window: tuple
    excited: bool
    reason: str = ""

    def as_dict(self):
        out = {"estimate": self.estimate, "low": self.low, "high": self.high, "level": self.level,
               "onset": self.onset, "window": list(self.window), "excited": self.excited}
        if self.reason:
            out["reason"] = self.reason
        return out


def _stationary(Ad, Bz):
    """Covariance of the filter state driven by white noise of unit covariance through ``Bz``."""
    from scipy.linalg import solve_discrete_lyapunov  # lazy: scipy only where a fault is sized
    return solve_discrete_lyapunov(Ad, Bz @ Bz.T)


def _settle(g):
    """Samples for the filter's slowest mode to fall to 1e-12 (its start from a measured state forgotten)."""
    rad = float(np.max(np.abs(np.linalg.eigvals(g.Ad)))) if g.order else 0.0
    return 10 ** 9 if rad >= 1.0 else (0 if rad == 0.0 else int(np.ceil(np.log(1e-12) / np.log(rad))))


def _residuals(g, Z, V, w0, k1):
    """``r[k] = M w[k] - H z[k]`` for ``k < k1`` from ``w[0] = w0`` (``w[k+1] = Ad w[k] + Bd v[k]``)."""
    Ad, Bd, M, H = g.Ad, g.Bd, g.M, g.H
    BV = V[:k1] @ Bd.T
    W = np.empty((k1, Ad.shape[0]))
    w = w0.copy()
    for k in range(k1):
        W[k] = w
        w = Ad @ w + BV[k]
    return W @ M.T - Z[:k1] @ H.T


def _size(g, wheel, r, u, ka, kl, kb):
    """GLR over onsets ``ka..kl`` of the fit ``r[k] ~ rho phi[k; k0]`` on ``k0..kb-1`` for ``wheel`` (0-based: the
    column of ``Bd`` its torque enters by); returns the pieces."""
    Ad, M, H = g.Ad, g.M, g.H
    p = H.shape[1]
    q = Ad.shape[0]
    L = kb - ka
    # the signature from ka with zero state, its states, and each onset's correction by the free response
    eps = np.zeros((L + 1, q))
    b = g.Bd[:, p + wheel]
    for j in range(L):
        eps[j + 1] = Ad @ eps[j] + b * u[ka + j]
    phi_a = eps[:L] @ M.T                                  # (L, m)
    R = r[ka:kb]
    # backward sums over k >= k0 (index j = k0 - ka): S_pr, S_pp, T_r = sum Q' r, T_p = sum Q' phi_a, G = sum Q'Q
    S_pr = np.cumsum(np.einsum("km,km->k", phi_a, R)[::-1])[::-1]
    S_pp = np.cumsum(np.einsum("km,km->k", phi_a, phi_a)[::-1])[::-1]
    T_r = np.zeros((L + 1, q))
    T_p = np.zeros((L + 1, q))
    G = np.zeros((L + 1, q, q))
    MtM = M.T @ M
    for j in range(L - 1, -1, -1):
        T_r[j] = M.T @ R[j] + Ad.T @ T_r[j + 1]
        T_p[j] = M.T @ phi_a[j] + Ad.T @ T_p[j + 1]
        G[j] = MtM + Ad.T @ G[j + 1] @ Ad
    n = kl - ka + 1                                        # candidate onsets ka..kl
    e0 = eps[:n]
    num = S_pr[:n] - np.einsum("jq,jq->j", e0, T_r[:n])
    den = S_pp[:n] - 2.0 * np.einsum("jq,jq->j", e0, T_p[:n]) + np.einsum("jq,jqs,js->j", e0, G[:n], e0)
    good = den > 1e-300
    stat = np.where(good, num ** 2 / np.where(good, den, 1.0), -np.inf)
    j0 = int(np.argmax(stat))
    k0 = ka + j0
    onsets = (num, den, stat, j0)
    # the chosen onset's signature, recomputed from zero (no cancellation) for the estimate and its variance
    phi = np.zeros((kb - k0, M.shape[0]))
    e = np.zeros(q)
    for k in range(k0, kb):
        phi[k - k0] = M @ e
        e = Ad @ e + b * u[k]
    den = float(np.einsum("km,km->", phi, phi))
    if den <= 0.0:
        return k0, None, None, phi, onsets
    rho = float(np.einsum("km,km->", phi, r[k0:kb])) / den
    # Var(phi' r_noise) for unit noise: adjoint lambda_k = M' phi_k + Ad' lambda_{k+1}, c_k = Bz' lambda_{k+1} - H' phi_k
    Bz = g.Bd[:, :p]
    lam = np.zeros(q)
    var = 0.0
    for k in range(kb - 1, k0 - 1, -1):
        c = Bz.T @ lam - H.T @ phi[k - k0]
        var += float(c @ c)
        lam = M.T @ phi[k - k0] + Ad.T @ lam
    var += float(lam @ _stationary(Ad, Bz) @ lam)
    return k0, rho, var / den ** 2, phi, onsets


def estimate_severity(diagnoser, y, u, latch_steps, h, x0=None, level=0.95, noise_variance=None,
                      search=SEARCH, horizon=HORIZON, t0=0.0):
    """Estimate the fault size of every flagged wheel from a record.

    Parameters
    ----------
    diagnoser : fdi.evaluation.OnlineDiagnoser or fdi.decoupling.MovingOnlineDiagnoser
        The diagnoser that flagged (its generators and how it feeds them; it is not advanced).
    y : array_like, shape (N, p)
        The measured outputs, one row per sample.
    u : array_like, shape (N, 3)
        The commanded torques (what the diagnoser was fed).
    latch_steps : sequence of int or None
        The sample at which each wheel's flag latched (None: not flagged).
    h : float
        Sample time [s].
    x0 : array_like, optional
        Initial state for the filters (as the diagnoser's ``x0``); default the diagnoser's.
    level : float
        Confidence level of the interval.
    noise_variance : float, optional
        Variance of the measurement noise on every channel; default: read off the residual before the onset.
    search, horizon : float
        How far before the latch the onset is looked for, and how much data after it is used [s].
    t0 : float
        Time of sample 0 (for the reported onset and window).

    Returns
    -------
    dict
        ``{wheel: SeverityEstimate}`` for every flagged wheel.
    """
    return {w: ests[-1] for w, ests in _estimates(diagnoser, y, u, latch_steps, h, x0, level, noise_variance, search,
                                                  horizon, t0, 1).items()}


def severity_over_time(diagnoser, y, u, latch_steps, h, points=10, x0=None, level=0.95, noise_variance=None,
                       search=SEARCH, horizon=HORIZON, t0=0.0):
    """The estimate of :func:`estimate_severity` as the data after the latch come in: ``{wheel: [SeverityEstimate,
    ...]}`` with the window ending at ``points`` times spread evenly from just after the latch to ``horizon`` after
    it (each estimate uses only the data up to its window's end; the residuals are replayed once)."""
    return _estimates(diagnoser, y, u, latch_steps, h, x0, level, noise_variance, search, horizon, t0, points)


def _estimates(diagnoser, y, u, latch_steps, h, x0, level, noise_variance, search, horizon, t0, points):
    Y = np.asarray(y, dtype=float)
    U = np.asarray(u, dtype=float)
    if Y.ndim != 2 or U.ndim != 2 or U.shape != (Y.shape[0], 3):
        raise ScenarioError(f"severity: y must be (N, p) and u (N, 3) with the same N; got {Y.shape} and {U.shape}")
    if not (0.0 < level < 1.0):
        raise ScenarioError(f"severity: level must be in (0, 1); got {level}")
    N = Y.shape[0]
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    Z, V = diagnoser.filter_rows(Y, U)
    start = diagnoser.x0 if x0 is None else np.asarray(x0, dtype=float)
    out = {}
    for i, kl in enumerate(latch_steps):
        if kl is None:
            continue
        g = diagnoser.generators[i]
        kb = min(N, kl + max(1, round(horizon / h)))
        ka = max(0, kl - round(search / h))
        if Y.shape[1] == 6 and ka > 0:   # every state measured: start the filter late, from the measured state
            k_from = max(0, ka - _settle(g))
            w0 = g.P @ diagnoser._initial(Y[k_from])
        else:
            k_from = 0
            w0 = g.P @ diagnoser._initial(start) if start is not None else np.zeros(g.order)
        r = np.zeros((kb, g.M.shape[0]))
        r[k_from:] = _residuals(g, Z[k_from:], V[k_from:], w0, kb - k_from)
        ends = _ends(kl, kb, points)
        out[i + 1] = [_one(g, i, r, U[:, i], ka, kl, e, k_from, h, t0, z, level, noise_variance, search)
                      for e in ends]
    return out


def _ends(kl, kb, points):
    """The window ends of :func:`severity_over_time`: ``points`` samples spread evenly from ``kl + 1`` to ``kb``."""
    return [kb] if points <= 1 else sorted({int(e) for e in np.linspace(kl + 1, kb, points).round()})


class OnlineSeverity:
    """The estimate of :func:`severity_over_time` sample by sample, for a diagnoser that runs online (an FMU, the
    live node): each sample's residuals and commanded torques go into ring buffers long enough for the estimator's
    window (``2 search + horizon``), and at each of the ``points`` window ends after a wheel's latch its fault is
    sized from what is buffered then, with the arithmetic of :func:`estimate_severity`.

    The residuals are those the running diagnoser computed (its filters started at its ``x0``), where
    :func:`estimate_severity` replays them from the record; they agree once the filters' start is forgotten
    (tested to 1e-9 on runs whose faults come after it).

    Parameters
    ----------
    diagnoser : fdi.evaluation.OnlineDiagnoser or fdi.decoupling.MovingOnlineDiagnoser
        The diagnoser that runs; :meth:`record` reads its ``residuals`` and ``latch_steps``.
    level, noise_variance, search, horizon, points
        As for :func:`severity_over_time`.
    """

    def __init__(self, diagnoser, level=0.95, noise_variance=None, search=SEARCH, horizon=HORIZON, points=10):
        if not (0.0 < level < 1.0):
            raise ScenarioError(f"severity: level must be in (0, 1); got {level}")
        self.diagnoser = diagnoser
        self.h = diagnoser.h
        self.level = level
        self.noise_variance = noise_variance
        self.search = search
        self.n_search = round(search / self.h)
        self.n_horizon = max(1, round(horizon / self.h))
        self.points = points
        self.z = NormalDist().inv_cdf(0.5 + level / 2.0)
        self.L = 2 * self.n_search + self.n_horizon + 2   # the noise window reaches `search` before the earliest onset
        gens = diagnoser.generators[:3]
        self.r = [np.zeros((self.L, g.M.shape[0])) for g in gens]
        self.u = np.zeros((self.L, 3))
        self.k = 0
        self.ends = [None] * len(gens)
        #: ``{wheel: SeverityEstimate}``: the latest estimate of every wheel sized so far (1-based wheels).
        self.estimates = {}

    def record(self, u_before):
        """After the diagnoser evaluated sample ``k``: buffer its residuals and ``u_before``, the command of sample
        ``k - 1`` (what the diagnoser advanced with), and size every latched wheel whose next window end is due.
        Returns the wheels (1-based) whose estimate changed."""
        k = self.k
        j = k % self.L
        for i, buf in enumerate(self.r):
            buf[j] = self.diagnoser.residuals[i]
        if k > 0:
            self.u[(k - 1) % self.L] = u_before
        self.k = k + 1
        changed = []
        for i, kl in enumerate(self.diagnoser.latch_steps[:len(self.r)]):
            if kl is None:
                continue
            if self.ends[i] is None:
                self.ends[i] = _ends(kl, kl + self.n_horizon, self.points)
            if self.ends[i] and self.ends[i][0] == k + 1:   # the window r[.. k] is complete
                self.ends[i].pop(0)
                self.estimates[i + 1] = self._size(i, kl, k + 1)
                changed.append(i + 1)
        return changed

    def _size(self, i, kl, kb):
        k_lo = max(0, kl - 2 * self.n_search, kb - self.L + 1)
        rows = np.arange(k_lo, kb) % self.L
        r = self.r[i][rows]
        u = self.u[rows, i]
        ka = max(0, kl - self.n_search)
        return _one(self.diagnoser.generators[i], i, r, u, ka - k_lo, kl - k_lo, kb - k_lo, -k_lo, self.h,
                    k_lo * self.h, self.z, self.level, self.noise_variance, self.search)


def _one(g, i, r, u, ka, kl, kb, k_from, h, t0, z, level, noise_variance, search):
    """One wheel's estimate from its residual ``r`` on the window ending before ``kb``."""
    k0, rho, var1, phi, onsets = _size(g, i, r, u, ka, kl, kb)
    window = (t0 + k0 * h, t0 + (kb - 1) * h)
    if rho is None:
        return SeverityEstimate(i + 1, float("nan"), 0.0, 1.0, level, t0 + k0 * h, window, False,
                                f"wheel {i + 1} carried no torque after the onset: its fault cannot be sized")
    if noise_variance is not None:
        s2 = float(noise_variance)
    else:
        pre = r[max(0, k_from + SETTLE, k0 - round(search / h)):k0]
        if pre.shape[0] >= MIN_PRE:
            s2 = float(np.mean(np.einsum("km,km->k", pre, pre))) / _unit_residual_power(g)
        else:
            rem = r[k0:kb] - rho * phi
            s2 = float(np.mean(np.einsum("km,km->k", rem, rem))) / _unit_residual_power(g)
    sd = np.sqrt(var1 * s2)
    low, high = _onset_union(onsets, rho, sd, z)
    # what the noise does not account for (the sampled known input, the hold of the torque over a sample): a
    # relative floor, added in quadrature to each side's distance from the estimate
    floor = MODEL_FLOOR * abs(rho)
    low = rho - np.hypot(rho - low, floor)
    high = rho + np.hypot(high - rho, floor)
    half = (high - low) / 2.0
    excited = bool(half <= MAX_HALF_WIDTH)
    reason = "" if excited else (
        f"wheel {i + 1} carried too little torque in the {window[1] - window[0]:.2f} s after the onset to size "
        f"its fault (interval +-{half:.2f}, wider than +-{MAX_HALF_WIDTH})")
    return SeverityEstimate(i + 1, rho, low, high, level, t0 + k0 * h, window, excited, reason)


def _onset_union(onsets, rho, sd, z):
    """The interval with the onset's uncertainty: the union of ``rho(k0) +- z sd(k0)`` over the onsets the data do
    not reject against the best one (``t_best^2 - t(k0)^2 <= z^2``, ``t = num / sd(num)``), with ``sd(num)`` scaled
    from the best onset's by ``sqrt(den)``."""
    num, den, stat, j0 = onsets
    if not np.isfinite(sd) or sd <= 0.0:
        return rho - np.inf, rho + np.inf
    sd_num = sd * den[j0]                      # sd of num at the best onset (rho = num / den)
    scale = sd_num ** 2 / den[j0]              # Var(num) ~ scale * den
    ok = den > 1e-300
    t2 = np.where(ok, num ** 2 / np.where(ok, scale * den, 1.0), -np.inf)
    keep = ok & (t2 >= t2[j0] - z * z)
    r_k = num[keep] / den[keep]
    s_k = np.sqrt(scale / den[keep])
    return float(min(rho - z * sd, np.min(r_k - z * s_k))), float(max(rho + z * sd, np.max(r_k + z * s_k)))


def autocovariances(g, n):
    """``R[l] = E r_noise[k + l] r_noise[k]'`` for ``l = 0 .. n - 1`` (n, m, m), for white output noise of unit
    variance entering through the columns ``Bz`` of ``Bd`` that multiply the measurement, and ``-H``
    (docs/theory.md §3.12): ``R[0] = M P M' + H H'`` with ``P`` the stationary covariance of the filter state, and
    ``R[l] = M Ad^(l-1) (Ad P M' - Bz H')``."""
    p = g.H.shape[1]
    Bz = g.Bd[:, :p]
    P = _stationary(g.Ad, Bz)
    out = np.empty((int(n), g.M.shape[0], g.M.shape[0]))
    out[0] = g.M @ P @ g.M.T + g.H @ g.H.T
    X = g.Ad @ P @ g.M.T - Bz @ g.H.T
    for j in range(1, int(n)):
        out[j] = g.M @ X
        X = g.Ad @ X
    return out


def window_covariance(g, n):
    """``V[j - 1] = Var(r_noise[k] + ... + r_noise[k - j + 1])`` for ``j = 1 .. n`` (n, m, m), per unit noise
    variance: ``V[j] = V[j - 1] + R[0] + C_j + C_j'`` with ``C_j = R[1] + ... + R[j]`` (:func:`autocovariances`)."""
    R = autocovariances(g, n)
    C = np.cumsum(R[1:], axis=0)
    out = np.empty_like(R)
    out[0] = R[0]
    for j in range(1, int(n)):
        out[j] = out[j - 1] + R[0] + C[j - 1] + C[j - 1].T
    return out


def residual_covariance(g):
    """The covariance of one sample of ``r_noise`` for white output noise of unit variance: ``M P M' + H H'``
    (:func:`window_covariance` of one sample)."""
    return window_covariance(g, 1)[0]


def _unit_residual_power(g):
    """``E ||r_noise||^2`` for white output noise of unit variance: ``tr(M P M') + tr(H H')`` (the trace of
    :func:`residual_covariance`, summed as before it existed, to the last bit)."""
    p = g.H.shape[1]
    P = _stationary(g.Ad, g.Bd[:, :p])
    return float(np.trace(g.M @ P @ g.M.T) + np.trace(g.H @ g.H.T))
