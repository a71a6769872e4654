"""After the flag: the robot carrying on (``on_fault``), with the same arithmetic in both engines.

At the moment the supervisor would stop the robot (``stop_delay`` after the first flag), the fault of every
flagged wheel is sized from the history of its own residual (:func:`size_fault`, the GLR of
:mod:`fdi.severity` on the samples so far), and the supervisor does what ``on_fault`` asks (docs/theory.md
§4.5):

``stop``
    as before: hold or zero torque.
``compensate``
    a partial fault's command is divided by ``1 - rho`` (:func:`compensate_command`), the whole vector scaled
    down if a wheel then exceeds the torque limit, and the path goes on; a wheel sized at ``rho >=``
    :data:`COMPENSABLE` cannot be compensated: controlled stop, with the reason.
``limp``
    the flagged wheel is released (commanded zero) and the two others track ``X, Y`` with the heading left free
    (:func:`limp_command`): two wheels 120 degrees apart span the plane at every heading.  Two or more wheels
    flagged: controlled stop, with the reason.

A wheel flagged after the switch stops the robot (with the reason).  Functions marked :func:`fdi._jit.kernel`
run as plain Python in the reference engine and compiled in the kernel (:mod:`fdi._kernel`).
"""

import numpy as np

from ._jit import kernel
from .evaluation import TrackingSupervisor, fault_step
from .trajectory import SQRT3

__all__ = ["ON_FAULT", "COMPENSABLE", "SEARCH", "REASONS", "size_fault", "limp_command", "compensate_command",
           "decide_action", "reason_text", "FaultTolerantSupervisor"]

#: What the supervisor does after the flag; the index is the kernel's code.
ON_FAULT = ("stop", "compensate", "limp")
#: A wheel sized at or above this lost fraction is not compensated.
COMPENSABLE = 0.9
#: How far before a wheel's latch its onset is looked for at the switch [s].
SEARCH = 1.0
#: Why the supervisor stopped instead (the kernel's reason code is the index; 0: it did not).
REASONS = ("",
           "wheel {w} lost {rho:.0%} of its torque (at least {limit:.0%}): a command cannot make up for it "
           "(--on-fault limp releases it)",
           "{n} wheels flagged: the remaining wheel cannot steer the robot",
           "wheel {w} was flagged after the accommodation",
           "wheel {w} could not be sized: it carried no torque before the switch")

#: Action codes.
STOP, COMPENSATE, LIMP = 0, 1, 2


@kernel
def size_fault(Ad, b, M, R, Uw, n_on):
    """GLR size of a fault from a residual history: ``R`` (L, m) the residual, ``Uw`` (L,) the wheel's commanded
    torque, onsets ``0 .. n_on - 1``; returns ``rho`` of the onset that explains most (``nan``: no torque).

    The fit is ``R[k] ~ rho phi[k; k0]``, ``phi = M eps``, ``eps[k+1] = Ad eps[k] + b Uw[k]`` from zero at ``k0``
    (:mod:`fdi.severity`); every onset's sums come from backward recursions over the window.
    """
    L = R.shape[0]
    q = Ad.shape[0]
    m = M.shape[0]
    eps = np.zeros((L + 1, q))
    phi = np.zeros((L, m))
    for j in range(L):
        for a in range(m):
            acc = 0.0
            for c in range(q):
                acc += M[a, c] * eps[j, c]
            phi[j, a] = acc
        for a in range(q):
            acc = b[a] * Uw[j]
            for c in range(q):
                acc += Ad[a, c] * eps[j, c]
            eps[j + 1, a] = acc
    s_pr = 0.0
    s_pp = 0.0
    t_r = np.zeros(q)
    t_p = np.zeros(q)
    G = np.zeros((q, q))
    nt_r = np.zeros(q)
    nt_p = np.zeros(q)
    nG = np.zeros((q, q))
    best = -1.0
    rho = np.nan
    for j in range(L - 1, -1, -1):
        for a in range(m):
            s_pr += phi[j, a] * R[j, a]
            s_pp += phi[j, a] * phi[j, a]
        # t = M' v_j + Ad' t ; G = M'M + Ad' G Ad
        for a in range(q):
            acc_r = 0.0
            acc_p = 0.0
            for c in range(m):
                acc_r += M[c, a] * R[j, c]
                acc_p += M[c, a] * phi[j, c]
            for c in range(q):
                acc_r += Ad[c, a] * t_r[c]
                acc_p += Ad[c, a] * t_p[c]
            nt_r[a] = acc_r
            nt_p[a] = acc_p
        for a in range(q):
            for c in range(q):
                acc = 0.0
                for d in range(m):
                    acc += M[d, a] * M[d, c]
                for d in range(q):
                    for e in range(q):
                        acc += Ad[d, a] * G[d, e] * Ad[e, c]
                nG[a, c] = acc
        for a in range(q):
            t_r[a] = nt_r[a]
            t_p[a] = nt_p[a]
            for c in range(q):
                G[a, c] = nG[a, c]
        if j < n_on:
            num = s_pr
            den = s_pp
            for a in range(q):
                num -= eps[j, a] * t_r[a]
                den -= 2.0 * eps[j, a] * t_p[a]
                for c in range(q):
                    den += eps[j, a] * G[a, c] * eps[j, c]
            if den > 1e-300:
                stat = num * num / den
                if stat > best:
                    best = stat
                    rho = num / den
    return rho


@kernel
def decide_action(on_fault, flagged, rho, limit):
    """The action at the switch and the reason code (:data:`REASONS`) for the flagged wheels (``flagged`` bool
    (3,), ``rho`` (3,) their sizes): ``(action, reason, wheel)``."""
    n = 0
    for i in range(3):
        if flagged[i]:
            n += 1
    if on_fault == COMPENSATE:
        for i in range(3):
            if flagged[i]:
                if not rho[i] == rho[i]:
                    return STOP, 4, i
                if rho[i] >= limit:
                    return STOP, 1, i
        return COMPENSATE, 0, -1
    if on_fault == LIMP:
        if n > 1:
            return STOP, 2, -1
        return LIMP, 0, -1
    return STOP, 0, -1


@kernel
def compensate_command(flagged, rho, tau_max, u):
    """Divide each flagged wheel's command by ``1 - rho``, then scale the vector into the torque limit."""
    for i in range(3):
        if flagged[i]:
            u[i] = u[i] / (1.0 - max(rho[i], 0.0))
    peak = max(abs(u[0]), abs(u[1]), abs(u[2]))
    if peak > tau_max:
        g = tau_max / peak
        for j in range(3):
            u[j] *= g


@kernel
def limp_command(coef, y, px, py, vx, vy, ax, ay, kp, kd, tau_max, dead, out):
    """Two wheels track ``(X, Y)`` with wheel ``dead`` released and the heading free; written into ``out``.

    ``a_d = acc_ref + kd (vel_ref - v) + kp (pos_ref - pos)`` on ``X, Y`` as the tracking law does, the drift at the
    reference velocity and the measured yaw rate, and the 2 x 2 system of the two remaining wheels' torques at the
    measured heading solved exactly (its determinant is ``2 sqrt(3) a1^2`` at every heading).
    """
    a1, a2, a4 = coef[0], coef[1], coef[2]
    vp = y[5]
    rx = ax + kd[0] * (vx - y[3]) + kp[0] * (px - y[0]) - (a2 * vx - a4 * vy * vp)
    ry = ay + kd[1] * (vy - y[4]) + kp[1] * (py - y[1]) - (a4 * vx * vp + a2 * vy)
    c = np.cos(y[2])
    s = np.sin(y[2])
    # d(ax)/du_j and d(ay)/du_j with U1 = u0 + u1 - 2 u2, U2 = u0 - u1
    jx = np.zeros(3)
    jy = np.zeros(3)
    d1 = (1.0, 1.0, -2.0)
    d2 = (1.0, -1.0, 0.0)
    for j in range(3):
        jx[j] = -a1 * c * d1[j] - SQRT3 * a1 * s * d2[j]
        jy[j] = -a1 * s * d1[j] + SQRT3 * a1 * c * d2[j]
    ia = 1 if dead == 0 else 0
    ib = 1 if dead == 2 else 2
    det = jx[ia] * jy[ib] - jx[ib] * jy[ia]
    out[dead] = 0.0
    out[ia] = (rx * jy[ib] - ry * jx[ib]) / det
    out[ib] = (jx[ia] * ry - jy[ia] * rx) / det
    peak = max(abs(out[ia]), abs(out[ib]))
    if peak > tau_max:
        g = tau_max / peak
        out[ia] *= g
        out[ib] *= g


def reason_text(code, wheel, rho, n):
    """The sentence of a reason code (:data:`REASONS`); ``wheel`` 0-based (-1: none)."""
    if code == 0:
        return ""
    w = wheel + 1
    r = float(rho[wheel]) if wheel >= 0 else float("nan")
    return REASONS[code].format(w=w, rho=r, limit=COMPENSABLE, n=n)


class FaultTolerantSupervisor(TrackingSupervisor):
    """The reference engine's supervisor with ``on_fault``: :class:`fdi.evaluation.TrackingSupervisor` whose stop
    moment becomes the switch of :mod:`fdi.accommodation`, step for step as the compiled kernel does it.

    Call :meth:`observe` with each sample's wheel-generator residuals and latches before :meth:`command`.
    ``arrays`` are the scenario's padded bank (:func:`fdi.simulation.bank_arrays`), ``p`` the number of outputs.
    """

    def __init__(self, controller, reference, h, delay, stop_mode, on_fault, arrays, p):
        super().__init__(controller, reference, h, True, delay, stop_mode)
        self.on_fault = ON_FAULT.index(on_fault)
        self.search = fault_step(SEARCH, h)
        self.Lh = self.search + self.delay_steps + 2
        self.Ad, self.Bd, self.M = arrays["Ad"], arrays["Bd"], arrays["M"]
        self.stops = arrays["stops"]
        self.p = p
        self.hist_r = np.zeros((3, self.Lh, self.M.shape[1]))
        self.hist_u = np.zeros((self.Lh, 3))
        self.action = -1
        self.dead = -1
        self.flagged = np.zeros(3, dtype=bool)
        self.rho = np.full(3, np.nan)
        self.accom = np.zeros(7)
        self.accom[0] = -1.0
        self.latch = [None] * 3

    def observe(self, k, residuals, latch):
        """The residual vector of each wheel generator at sample ``k`` and every generator's latch so far."""
        for i in range(3):
            r = residuals[i]
            self.hist_r[i, k % self.Lh, :r.shape[0]] = r
        self.latch = list(latch)

    def _latched(self, i):
        return self.latch[i] is not None and bool(self.stops[i])

    def _stopped(self, k, any_flag):
        if any_flag and self.first_flag is None:
            self.first_flag = k
        due = self.first_flag is not None and k >= self.first_flag + self.delay_steps
        if self.action < 0 and due:   # the first sample it is due: the switch
            self._switch(k)
        if self.action > 0:
            for i in range(3):
                if self._latched(i) and not self.flagged[i]:
                    self.action = STOP
                    self.accom[0], self.accom[1], self.accom[2] = STOP, 3, i
        if due and self.action == STOP:
            if self.stopped_at is None:
                self.stopped_at = k
            return True
        return False

    def _switch(self, k):
        Lh = self.Lh
        for i in range(3):
            self.flagged[i] = self._latched(i)
            if self.flagged[i]:
                ka = max(0, self.latch[i] - self.search, k - Lh + 1)
                rows = [(ka + j) % Lh for j in range(k - ka)]
                self.rho[i] = size_fault(self.Ad[i], self.Bd[i, :, self.p + i], self.M[i], self.hist_r[i][rows],
                                         self.hist_u[rows, i], self.latch[i] - ka + 1)
                self.dead = i
        self.action, reason, wheel = decide_action(self.on_fault, self.flagged, self.rho, COMPENSABLE)
        self.accom[:3] = (self.action, reason, wheel)
        self.accom[3:6] = self.rho
        self.accom[6] = k

    def command(self, k, any_flag, y=None):
        u = super().command(k, any_flag, y)
        if self.stopped_at is None or k < self.stopped_at:
            c = self.controller
            if self.action == COMPENSATE:
                compensate_command(self.flagged, self.rho, c.tau_max, u)
            elif self.action == LIMP:
                pos, vel, acc = self.reference
                limp_command(c.coef, np.ascontiguousarray(y, dtype=float), pos[k, 0], pos[k, 1], vel[k, 0],
                             vel[k, 1], acc[k, 0], acc[k, 1], c.kp, c.kd, c.tau_max, self.dead, u)
        self.hist_u[k % self.Lh] = u
        return u
