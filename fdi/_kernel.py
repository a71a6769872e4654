"""The compiled closed-loop kernel (Numba).

One function runs a whole scenario with the step semantics documented in
:mod:`fdi.evaluation`; :func:`fdi.simulation._reference` is the same loop in
plain Python, and the tests hold the two equal.  Small matrix products are
written as loops: for 4x6 matrices that is faster than BLAS calls.

Two switches select what the loop runs (one compiled function serves all):

``mode``
    0: the fixed-point generators, ``r = M w - H y``, ``w+ = Ad w + Bd [y; u; 1]``;
    1: the body-frame generators of :mod:`fdi.decoupling`:
    :func:`fdi.decoupling.body_signals` maps ``y`` to ``z`` and the known
    input ``n`` once per sample, ``r = M w - H z``, ``w+ = Ad w + Bd [z; u; n]``.
``track``
    False: the operating-point torques ``tau`` (zero after the stop);
    True: :func:`fdi.trajectory.track_command` on ``y`` and the reference row
    ``k``, and after the stop either zero (``hold`` False) or
    :func:`fdi.trajectory.hold_command` toward the pose ``y[:3]`` measured at
    the stop sample.

The compiled functions are cached on disk keyed by the contents of this file and
of every kernel module they call (:func:`fdi._jit.njit_cached`): an edit to
``body_signals`` or ``size_fault`` compiles the loop again.
"""

import numpy as np

from . import accommodation, decoupling, evaluation, sensors, trajectory
from ._jit import compiled, njit_cached

body_signals = compiled(decoupling.body_signals)
apply_sensor_faults = compiled(sensors.apply_sensor_faults)
_track = compiled(trajectory._track)
hold_command = compiled(trajectory.hold_command)
size_fault = compiled(accommodation.size_fault)
decide_action = compiled(accommodation.decide_action)
compensate_command = compiled(accommodation.compensate_command)
limp_command = compiled(accommodation.limp_command)
glr_statistic = compiled(evaluation.glr_statistic)
COMPENSABLE = accommodation.COMPENSABLE

SQRT3 = np.sqrt(3.0)


@njit_cached(inline="always")
def _f(coef, x, u, out):
    a1, a2, a4, b1, b2 = coef[0], coef[1], coef[2], coef[3], coef[4]
    phi, vx, vy, vp = x[2], x[3], x[4], x[5]
    U1 = u[0] + u[1] - 2.0 * u[2]
    U2 = u[0] - u[1]
    U3 = u[0] + u[1] + u[2]
    c = np.cos(phi)
    s = np.sin(phi)
    out[0] = vx
    out[1] = vy
    out[2] = vp
    out[3] = a2 * vx - a4 * vy * vp - a1 * c * U1 - SQRT3 * a1 * s * U2
    out[4] = a4 * vx * vp + a2 * vy - a1 * s * U1 + SQRT3 * a1 * c * U2
    out[5] = -b2 * vp + b1 * U3


@njit_cached
def _rk4(coef, x, u, h, k1, k2, k3, k4, tmp):
    _f(coef, x, u, k1)
    for j in range(6):
        tmp[j] = x[j] + 0.5 * h * k1[j]
    _f(coef, tmp, u, k2)
    for j in range(6):
        tmp[j] = x[j] + 0.5 * h * k2[j]
    _f(coef, tmp, u, k3)
    for j in range(6):
        tmp[j] = x[j] + h * k3[j]
    _f(coef, tmp, u, k4)
    for j in range(6):
        x[j] = x[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit_cached
def closed_loop(coef, h, C, x0, tau, fault_k, fault_gain, N, rng, sigma, noise, sf_kind, sf_k, sf_t, sf_size, Ad, Bd,
                Mm, H, w0, nw, threshold, low, latch_low, stops, stop, stop_delay_steps, kf_min, record, grid, X, U, UA, RN, latch, peaks, cross, mode, sig, coefd, track,
                hold, rpos, rvel, racc, kp, kd, tau_max, on_fault, search_steps, hist_r, hist_u, accom, trk, glr, Ug,
                gbuf):
    """Run one scenario; fills the output arrays, returns the stop step (-1: never).

    ``N`` samples; the noise is drawn here, sample by sample, from the
    generator ``rng`` (``rng.normal(0, sigma)``: numpy's own stream, so the same
    values as ``rng.normal(0, sigma, (N, p))``), and kept in ``noise`` (N, p) when
    ``record`` (else ``noise`` is empty: a run without traces holds no per-sample
    array but the reference).  ``sf_kind, sf_k, sf_t, sf_size`` (p each) are the
    sensor faults of :func:`fdi.sensors.sensor_fault_arrays`, applied to ``y``
    after the noise (:func:`fdi.sensors.apply_sensor_faults`).  ``coef`` are the plant's coefficients, ``coefd`` the diagnoser's and
    controller's (``(a1, a2, a4, b1, b2)``); ``sig`` the signal map of the
    measurement (mode 1); ``latch_low`` gets the first sample above the
    lower threshold ``low`` (:data:`fdi.structured.ELEVATED` times ``threshold``); ``stops[i]``
    says whether generator ``i``'s latch stops the robot; ``rpos, rvel, racc`` the reference ``(N, 3)`` (when
    ``track``), ``kp, kd`` (3,) the controller's gains, ``tau_max`` its limit.  ``on_fault`` (the index in
    :data:`fdi.accommodation.ON_FAULT`) says what the supervisor does at the stop moment; with it not 0 the last
    ``hist_r.shape[1]`` residuals of the wheel generators and commands are kept (``hist_r`` (3, Lh, r), ``hist_u``
    (Lh, 3)), the flagged wheels sized from ``search_steps`` before their latch, and ``accom`` (7,) gets
    ``(action, reason, wheel, rho1, rho2, rho3, switch step)`` (action -1: no switch).  ``trk`` (2,) gets the
    largest position error to the reference from the first fault on, and the error at the last sample (when
    ``track``).  ``glr`` (the index in :data:`fdi.evaluation.EVALUATIONS`) says what ``threshold`` is on: 0 the
    norm of the moving average over ``nw`` samples, 1 the window-limited GLR of
    :func:`fdi.evaluation.glr_statistic` with the weights ``Ug`` (ng, L, r, r) over the ring buffers ``gbuf``
    (ng, L, r).
    """
    p = C.shape[0]
    ng, q, nin = Bd.shape
    r = Mm.shape[1]
    x = x0.copy()
    w = w0.copy()
    wn = np.zeros(q)
    y = np.zeros(p)
    v = np.zeros(p)
    sf_last = np.zeros(p)
    sensor_faulty = False
    for a in range(p):
        if sf_kind[a] != 0:
            sensor_faulty = True
    yo = np.zeros(p)
    nb = np.zeros(6)
    z = np.zeros(nin)
    u = np.zeros(3)
    ua = np.zeros(3)
    hold_pos = np.zeros(3)
    buf = np.zeros((ng, nw, r))
    ssum = np.zeros((ng, r))
    rv = np.zeros(r)
    gwork = np.zeros(r)
    gidx = 0
    Lg = gbuf.shape[1]
    k1 = np.zeros(6)
    k2 = np.zeros(6)
    k3 = np.zeros(6)
    k4 = np.zeros(6)
    tmp = np.zeros(6)
    G = grid.shape[0]
    cursor = np.zeros(ng, dtype=np.int64)
    first_flag = -1
    stop_step = -1
    idx = 0
    Lh = hist_u.shape[0]
    action = -1
    dead = -1
    flagged = np.zeros(3, dtype=np.bool_)
    rho = np.full(3, np.nan)
    accom[0] = -1.0
    for k in range(N):
        # measurement
        for a in range(p):
            acc = rng.normal(0.0, sigma)
            if record:
                noise[k, a] = acc
            v[a] = acc
            for b in range(6):
                acc += C[a, b] * x[b]
            y[a] = acc
        if sensor_faulty:
            apply_sensor_faults(k, h, y, v, sf_kind, sf_k, sf_t, sf_size, sf_last)
        # what H multiplies: y, or z and the known input n
        if mode == 1:
            body_signals(y, sig, coefd, yo, nb)
        else:
            for a in range(p):
                yo[a] = y[a]
        # evaluation and latches
        anyflag = False
        for i in range(ng):
            nrm2 = 0.0
            for a in range(r):
                acc = 0.0
                for b in range(q):
                    acc += Mm[i, a, b] * w[i, b]
                for b in range(p):
                    acc -= H[i, a, b] * yo[b]
                if on_fault != 0 and i < 3:
                    hist_r[i, k % Lh, a] = acc
                if glr == 0:
                    ssum[i, a] += acc - buf[i, idx, a]
                    buf[i, idx, a] = acc
                    m = ssum[i, a] / nw
                    nrm2 += m * m
                else:
                    rv[a] = acc
            if glr == 0:
                rn = np.sqrt(nrm2)
            else:
                rn = glr_statistic(Ug[i], rv, gbuf[i], gidx, gwork)
            if latch[i] < 0 and rn > threshold:
                latch[i] = k
            if latch_low[i] < 0 and rn > low:
                latch_low[i] = k
            if latch[i] >= 0 and stops[i]:
                anyflag = True
            row = 0 if k < kf_min else 1
            if rn > peaks[row, i]:
                peaks[row, i] = rn
            while cursor[i] < G and rn > grid[cursor[i]]:
                cross[i, cursor[i]] = k
                cursor[i] += 1
            if record:
                RN[k, i] = rn
        idx += 1
        if idx == nw:
            idx = 0
        gidx += 1
        if gidx == Lg:
            gidx = 0
        # supervisor (and controller)
        if anyflag and first_flag < 0:
            first_flag = k
        if on_fault != 0 and action < 0 and stop and first_flag >= 0 and k == first_flag + stop_delay_steps:
            # the switch: size every flagged wheel from its residual history, then decide
            for i in range(3):
                flagged[i] = latch[i] >= 0 and stops[i]
                if flagged[i]:
                    ka = max(0, latch[i] - search_steps, k - Lh + 1)
                    R = np.empty((k - ka, r))
                    Uw = np.empty(k - ka)
                    for j in range(k - ka):
                        for a in range(r):
                            R[j, a] = hist_r[i, (ka + j) % Lh, a]
                        Uw[j] = hist_u[(ka + j) % Lh, i]
                    rho[i] = size_fault(Ad[i], Bd[i, :, p + i], Mm[i], R, Uw, latch[i] - ka + 1)
                    dead = i
            action, reason, rw = decide_action(on_fault, flagged, rho, COMPENSABLE)
            accom[0] = action
            accom[1] = reason
            accom[2] = rw
            for i in range(3):
                accom[3 + i] = rho[i]
            accom[6] = k
        if action > 0:
            for i in range(3):
                if latch[i] >= 0 and stops[i] and not flagged[i]:
                    action = 0
                    accom[0] = 0
                    accom[1] = 3
                    accom[2] = i
        stopped = stop and first_flag >= 0 and k >= first_flag + stop_delay_steps and (on_fault == 0 or action == 0)
        if stopped and stop_step < 0:
            stop_step = k
            for j in range(3):
                hold_pos[j] = y[j]
        if track:
            e = np.sqrt((x[0] - rpos[k, 0]) ** 2 + (x[1] - rpos[k, 1]) ** 2)
            trk[1] = e
            if k >= kf_min and e > trk[0]:
                trk[0] = e
            if not stopped:
                # track_command on row k of the reference, without making views of the rows
                _track(coefd, y, rpos[k, 0], rpos[k, 1], rpos[k, 2], rvel[k, 0], rvel[k, 1], rvel[k, 2],
                       racc[k, 0], racc[k, 1], racc[k, 2], kp, kd, tau_max, u)
                if action == 1:
                    compensate_command(flagged, rho, tau_max, u)
                elif action == 2:
                    limp_command(coefd, y, rpos[k, 0], rpos[k, 1], rvel[k, 0], rvel[k, 1], racc[k, 0], racc[k, 1],
                                 kp, kd, tau_max, dead, u)
            elif hold:
                hold_command(coefd, y, hold_pos, kp, kd, tau_max, u)
            else:
                for j in range(3):
                    u[j] = 0.0
        else:
            for j in range(3):
                u[j] = 0.0 if stopped else tau[j]
        for j in range(3):
            ua[j] = u[j] * fault_gain[j] if k >= fault_k[j] else u[j]
            if on_fault != 0:
                hist_u[k % Lh, j] = u[j]
        if record:
            for j in range(6):
                X[k, j] = x[j]
            for j in range(3):
                U[k, j] = u[j]
                UA[k, j] = ua[j]
        # filters advance with (y_k, u_k): [y; u; 1] or [z; u; n]
        for a in range(p):
            z[a] = yo[a]
        for j in range(3):
            z[p + j] = u[j]
        if mode == 1:
            for j in range(6):
                z[p + 3 + j] = nb[j]
        else:
            z[p + 3] = 1.0
        for i in range(ng):
            for a in range(q):
                acc = 0.0
                for b in range(q):
                    acc += Ad[i, a, b] * w[i, b]
                for b in range(nin):
                    acc += Bd[i, a, b] * z[b]
                wn[a] = acc
            for a in range(q):
                w[i, a] = wn[a]
        # plant
        _rk4(coef, x, ua, h, k1, k2, k3, k4, tmp)
    return stop_step
