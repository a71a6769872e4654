"""The body-frame (moving) diagnoser of fdi.decoupling.

Checked here: the body-frame equations against the nonlinear model (complex-step derivatives, exact to
round-off); the defining identities of every generator; that the design is today's at rest; that the
residuals are exact for the nonlinear plant (continuous integration) while it spins through a full turn;
the discrete diagnoser on the sampled, noisy plant (no false alarm in 60 s, every single and double
failure isolated), where today's fixed-point diagnoser false-alarms; partial measurements; the compiled
signal maps.
"""

import copy
import json

import numpy as np
import pytest
import scipy.linalg as la
import scipy.signal as sig
from numba import njit
from scipy.integrate import solve_ivp

import fdi
from fdi import decoupling as dc
from fdi._jit import compiled
from fdi._kernel import _rk4
from fdi.design import default_poles, design_bank
from fdi.evaluation import Fault, OnlineDiagnoser, SensorNoise, fault_step, summarize
from fdi.exceptions import DesignError
from fdi.model import SQRT3, STATE_NAMES, Coefficients, OperatingPoint, Robot, RobotParams, U_to_torques, linearize
from fdi.plants import LinearPlant

PARAMS = RobotParams()
COEF = PARAMS.coefficients()
H = 1e-3                    # sample time [s]
WINDOW = 0.1                # moving average [s]
THRESHOLD = 8e-4            # on ||rbar_i||
VARIANCE = 1e-6             # sensor noise
DECOUPLED = 1e-9            # ||P_i B_j|| (j != i) relative to ||B||: round-off only
EXACT = 1e-9                # continuous-time residual of a decoupled fault: integration error only
FAULT_SETS = [(1,), (2,), (3,), (1, 2), (1, 3), (2, 3)]
SPIN, BODY_V = 0.5, (0.1, 0.0)          # the turning motion: 0.5 rad/s, 0.1 m/s along the body x axis
X_SPIN = np.array([0.0, 0.0, 0.0, BODY_V[0], BODY_V[1], SPIN])

FULL = STATE_NAMES
PARTIAL = ("Vphi", "VY", "phi", "VX")              # no X, Y; rows deliberately out of state order
NO_Y = ("X", "phi", "VX", "VY", "Vphi")


def _C(names):
    return np.eye(6)[[STATE_NAMES.index(s) for s in names]]


def _T(x):
    """The transform, written out again (works on complex arguments, for the complex step)."""
    c, s = np.cos(x[2]), np.sin(x[2])
    return np.array([x[0], x[1], x[2], c * x[3] + s * x[4], -s * x[3] + c * x[4], x[5]])


def _directional(x, v):
    """``dT/dx(x) v`` by the complex step: exact to round-off (no subtraction)."""
    return np.imag(_T(x + 1e-30j * v)) / 1e-30


def steady_torques(spin, vb, k=COEF):
    """Torques holding the robot at spin rate ``spin`` and body velocity ``vb`` (from vbdot = 0, Vphidot = 0)."""
    vb = np.asarray(vb, float)
    a1w = -(k.a2 * vb + (k.a4 - 1.0) * spin * np.array([-vb[1], vb[0]]))      # a1 [-U1, sqrt3 U2]
    return U_to_torques([-a1w[0] / k.a1, a1w[1] / (SQRT3 * k.a1), k.b2 * spin / k.b1])


def torque_profile(kind, t):
    """``"constant"``: a steady 0.5 rad/s spin at 0.1 m/s; ``"sinusoidal"``: quasi-steady torques for a spin rate
    0.3 + 0.4 sin(0.5 t) rad/s and a body velocity (0.02 + 0.08 cos(0.3 t), 0.06 sin(0.7 t)) m/s."""
    if kind == "constant":
        return np.tile(steady_torques(SPIN, BODY_V), (t.size, 1))
    return np.array([steady_torques(0.3 + 0.4 * np.sin(0.5 * s),
                                    (0.02 + 0.08 * np.cos(0.3 * s), 0.06 * np.sin(0.7 * s))) for s in t])


@njit(cache=False)
def _plant_run(coef, x0, U, h, fault_k, gain, X):
    """The nonlinear robot under RK4 (fdi's own step), torques ``U[k]`` scaled by ``gain`` from ``fault_k``."""
    x = x0.copy()
    ua = np.zeros(3)
    k1, k2, k3, k4, tmp = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    for k in range(U.shape[0]):
        X[k] = x
        for j in range(3):
            ua[j] = U[k, j] * gain[j] if k >= fault_k[j] else U[k, j]
        _rk4(coef, x, ua, h, k1, k2, k3, k4, tmp)


def plant_run(x0, U, faults=(), k_fault=0):
    fk = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    gain = np.ones(3)
    for a in faults:
        fk[a - 1], gain[a - 1] = k_fault, 0.0
    X = np.zeros((U.shape[0], 6))
    _plant_run(COEF.as_array(), np.asarray(x0, float), U, H, fk, gain, X)
    return X


def test_plant_loop_is_the_model():
    x, u = np.array([0.1, -0.2, 0.7, 0.05, -0.03, 0.4]), np.array([0.2, -0.1, 0.3])
    X = plant_run(x, np.tile(u, (2, 1)))
    np.testing.assert_allclose(X[1], Robot(PARAMS).rk4_step(x, u, H), rtol=0, atol=1e-15)


# --------------------------------------------------------------------------------- the body-frame equations

def test_body_frame_equations_along_the_nonlinear_model():
    robot = Robot(PARAMS)
    m = dc.body_frame_model(PARAMS)
    rng = np.random.default_rng(7)
    wrong = Coefficients(COEF.a1, COEF.a2, COEF.a4 + 2.0, COEF.b1, COEF.b2)   # (a4 + 1) instead of (a4 - 1)
    worst = worst_sig = 0.0
    worst_wrong = np.inf
    for _ in range(500):
        x = rng.uniform(-1, 1, 6) * [5.0, 5.0, 10.0, 1.0, 1.0, 5.0]
        u = rng.uniform(-2, 2, 3)
        z = dc.body_state(x)
        lhs = _directional(x, robot.f(x, u))                         # d/dt T(x(t)) along the model
        terms = [m.A @ z, m.B @ u, dc.known_input(x, STATE_NAMES, COEF)]
        scale = sum(np.linalg.norm(v) for v in terms)
        worst = max(worst, np.linalg.norm(lhs - sum(terms)) / scale)
        bad = m.A @ z + m.B @ u + dc.known_input(x, STATE_NAMES, wrong)
        if abs(x[5]) * np.linalg.norm(x[3:5]) > 0.1:                  # the product term matters here
            worst_wrong = min(worst_wrong, np.linalg.norm(lhs - bad) / scale)
        # the input matrix is constant in z: dT/dx B(x) = B_z at every state
        _, B = robot.jacobians(x, u)
        for i in range(3):
            worst_sig = max(worst_sig, np.linalg.norm(_directional(x, B[:, i]) - m.B[:, i]) / np.linalg.norm(m.B))
    assert worst < 1e-12
    assert worst_sig < 1e-12
    assert worst_wrong > 1e-3            # the check can fail: a wrong coefficient on Vphi J vb is caught


def test_body_frame_model_is_todays_model_at_rest():
    rest = linearize(OperatingPoint(0.0, 0.0, 0.0), PARAMS)
    m = dc.body_frame_model(PARAMS)
    np.testing.assert_allclose(m.A, rest.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.B, rest.B, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rest.c, 0.0, atol=1e-12)
    assert np.all(m.c == 0) and m.point is None and m.params == PARAMS


# ------------------------------------------------------------------------------------- the generators

@pytest.mark.parametrize("measured", [FULL, PARTIAL, NO_Y], ids=["all", "phi-V-Vphi", "no-Y"])
def test_generator_identities(measured):
    md = dc.design_moving_bank(PARAMS, _C(measured))
    m = md.model
    A, B, C = m.A, m.B, m.C
    for g in md.generators:
        for j in range(3):
            n = np.linalg.norm(g.P @ B[:, j])
            if j + 1 == g.fault:
                assert n > 1.0
            else:
                assert n < DECOUPLED * np.linalg.norm(B)
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(g.F).real), np.sort(default_poles(m, g.order)),
                                   rtol=1e-8)
        assert np.abs(np.linalg.eigvals(g.F).imag).max() < 1e-9
        np.testing.assert_allclose(g.F @ g.P, g.P @ A + g.E @ C, rtol=0, atol=1e-9 * np.linalg.norm(A))
        np.testing.assert_allclose(g.M @ g.P, g.H @ C, rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.G, g.P @ B, rtol=0, atol=1e-12)
        assert np.all(g.Pc == 0)
        for s in ("X", "Y"):
            if s not in measured:       # unobservable, so inside S*: P ignores it (and the n entry it carries)
                assert np.abs(g.P[:, STATE_NAMES.index(s)]).max() < 1e-12
    assert md.structure.tolist() == np.eye(3, dtype=bool).tolist()
    assert [g.order for g in md.generators] == [{6: 4, 4: 2, 5: 3}[len(measured)]] * 3


def test_reduces_to_todays_generators_at_rest():
    fixed = design_bank(linearize(OperatingPoint(0.0, 0.0, 0.0), PARAMS))
    moving = dc.design_moving_bank(PARAMS)
    for g, g0 in zip(moving.generators, fixed.generators):
        for name in ("F", "E", "G", "M", "H", "P", "poles"):
            np.testing.assert_allclose(getattr(g, name), getattr(g0, name), rtol=0, atol=1e-12, err_msg=name)


def _l1_gain(g, T=0.6, n=6000):
    """``int_0^T ||M exp(F t) P||_2 dt``: bounds ``sup ||r||`` by ``sup ||d||`` for ``edot = F e - P d``."""
    Phi = la.expm(g.F * (T / n))
    E, vals = np.eye(g.order), []
    for _ in range(n + 1):
        vals.append(np.linalg.norm(g.M @ E @ g.P, 2))
        E = E @ Phi
    return np.trapezoid(vals, dx=T / n)


def _compare_on_linear_plant(eps, faults=(), T=2.0, t_fault=1.0):
    """Fixed (designed at rest) and moving raw residuals on the plant linearised at rest, driven by ``eps``
    times the spinning motion; returns the largest difference and the largest model mismatch."""
    point = OperatingPoint(0.0, 0.0, 0.0)
    plant = LinearPlant(point, PARAMS, "zoh")
    fixed = design_bank(linearize(point, PARAMS)).discretize(H)
    moving = dc.design_moving_bank(PARAMS).discretize(H)
    bz = dc.body_frame_model(PARAMS)
    x0, tau = eps * X_SPIN, eps * steady_torques(SPIN, BODY_V)
    df, dm = OnlineDiagnoser(fixed, H, THRESHOLD, x0), dc.MovingOnlineDiagnoser(moving, H, THRESHOLD, x0)
    s, kf = plant.initial(x0), fault_step(t_fault, H)
    diff, mismatch, rmax = np.zeros(3), 0.0, np.zeros(3)
    for k in range(round(T / H)):
        y = plant.output(s)
        z = dc.to_body(y, STATE_NAMES)
        ua = np.where([k >= kf and a + 1 in faults for a in range(3)], 0.0, tau)
        for i in range(3):
            rf = fixed[i].M @ df.w[i] - fixed[i].H @ y
            rm = moving[i].M @ dm.w[i] - moving[i].H @ z
            diff[i] = max(diff[i], np.linalg.norm(rm - rf))
            rmax[i] = max(rmax[i], np.linalg.norm(rf))
        # what the body-frame model misses on this plant: d = dT/dx f_lin - (A_z z + B_z u + n)
        d = _directional(y, plant.f(y, ua)) - (bz.A @ z + bz.B @ ua + dc.known_input(y, STATE_NAMES, COEF))
        mismatch = max(mismatch, np.linalg.norm(d))
        df.advance(y, tau)
        dm.advance(y, tau)
        s = plant.step(s, ua, H)
    return diff, mismatch, rmax


def test_moving_and_fixed_residuals_agree_near_rest():
    """On the plant linearised at rest the fixed bank is exact and the moving one sees the model mismatch
    d = a1 (Rot(-phi) - I) [-U1, sqrt3 U2] - a4 Vphi J vb (second order: heading x torque, spin x speed).
    With identical (F, M, P) the residual difference obeys sup ||r_m - r_f|| <= L1-gain * sup ||d||; the
    sampling of y adds a further O(h) fraction, hence the 10 % slack.  Halving the motion quarters it."""
    gain = max(_l1_gain(g) for g in dc.design_moving_bank(PARAMS).generators)
    d2, m2, _ = _compare_on_linear_plant(0.02)
    d1, m1, _ = _compare_on_linear_plant(0.01)
    assert d2.max() <= 1.1 * gain * m2 and d1.max() <= 1.1 * gain * m1
    assert 0.2 < d1.max() / d2.max() < 0.3 and 0.2 < m1 / m2 < 0.3          # second order
    df, mf, rf = _compare_on_linear_plant(0.02, faults=(1,))
    assert rf[0] > 10 * df[0]                       # the fault response is far larger than the difference
    assert df.max() <= 1.1 * gain * mf


# ----------------------------------------------------------------------- exactness in continuous time

def _joint_rhs(md, C, tau, gain):
    gens = md.generators
    robot = Robot(PARAMS)

    def rhs(t, s):
        x = s[:6]
        out = np.empty_like(s)
        out[:6] = robot.f(x, tau * gain)
        z, n = md.body(C @ x)
        o = 6
        for g in gens:
            w = s[o:o + g.order]
            out[o:o + g.order] = g.F @ w - g.E @ z + g.G @ tau + g.P @ n
            o += g.order
        return out
    return rhs


def _residuals(md, C, S):
    out = []
    for s in S.T:
        z = dc.to_body(C @ s[:6], md.signals)
        o, r = 6, []
        for g in md.generators:
            r.append(np.linalg.norm(g.M @ s[o:o + g.order] - g.H @ z))
            o += g.order
        out.append(r)
    return np.array(out)


@pytest.mark.parametrize("measured", [FULL, PARTIAL, NO_Y], ids=["all", "phi-V-Vphi", "no-Y"])
def test_exact_on_the_nonlinear_plant_turning_fast(measured):
    """Noise-free nonlinear robot and continuous filters integrated together (rtol 1e-10): the robot spins at
    0.5 rad/s while moving at 0.1 m/s, its heading going through a full turn and more."""
    C = _C(measured)
    md = dc.design_moving_bank(PARAMS, C)
    tau = steady_torques(SPIN, BODY_V)
    s0 = np.concatenate([X_SPIN] + md.initial_states(X_SPIN))
    opts = {"method": "Radau", "rtol": 1e-10, "atol": 1e-12}     # implicit: the failures start fast transients
    sol = solve_ivp(_joint_rhs(md, C, tau, np.ones(3)), (0.0, 2 * np.pi / SPIN + 0.5), s0, dense_output=True, **opts)
    assert sol.success and sol.y[2, -1] > 2 * np.pi
    assert _residuals(md, C, sol.y).max() < EXACT
    for j, faults in enumerate(FAULT_SETS):
        t_f = 1.5 + 2.0 * j                     # headings 0.75 .. 5.75 rad
        gain = np.ones(3)
        gain[[a - 1 for a in faults]] = 0.0     # complete failure: m_i = -u_i
        part = solve_ivp(_joint_rhs(md, C, tau, gain), (t_f, t_f + 1.0), sol.sol(t_f),
                         t_eval=np.linspace(t_f, t_f + 1.0, 201), **opts)
        R = _residuals(md, C, part.y)
        for i in range(3):
            if i + 1 in faults:
                assert R[0, i] < EXACT and R[40, i] > 1e-3, (faults, i + 1)        # grows from zero by 0.2 s
            else:
                assert R[:, i].max() < EXACT, (faults, i + 1)


# ----------------------------------------------------------- the discrete diagnoser on the sampled plant

RUN_T = 60.0
FAULT_TIMES = [2.0 + 2.1 * j for j in range(len(FAULT_SETS))]     # headings about 1 .. 6.3 rad (constant set)


@pytest.fixture(scope="module", params=["constant", "sinusoidal"])
def fault_free_run(request):
    """60 s of the sampled nonlinear robot under a turning torque profile, noisy outputs, and the moving
    diagnoser run over them; the diagnoser is saved just before each fault time."""
    N = round(RUN_T / H)
    U = torque_profile(request.param, np.arange(N) * H)
    X = plant_run(X_SPIN, U)
    Y = X + SensorNoise(VARIANCE, 0, 6).block(N)
    diag = dc.MovingOnlineDiagnoser.from_design(dc.design_moving_bank(PARAMS), H, WINDOW, THRESHOLD, X_SPIN)
    saves = {fault_step(t, H): None for t in FAULT_TIMES}
    RN = np.zeros((N, 3))
    for k in range(N):
        if k in saves:
            saves[k] = copy.deepcopy(diag)
        RN[k] = diag.step(Y[k], U[k])[0]
    return {"kind": request.param, "U": U, "X": X, "Y": Y, "RN": RN, "diag": diag, "saves": saves}


def test_moving_diagnoser_holds_while_turning(fault_free_run):
    run = fault_free_run
    X, RN = run["X"], run["RN"]
    assert np.ptp(X[:, 2]) > 2 * np.pi and np.abs(X[:, 5]).max() > 0.45 and np.hypot(X[:, 3], X[:, 4]).max() > 0.09
    assert run["diag"].latch_steps == [None, None, None]
    peak = RN.max(axis=0)
    assert peak.max() < 0.75 * THRESHOLD                        # with a margin
    print(f"\n{run['kind']}: fault-free peak ||rbar_i|| over {RUN_T:.0f} s: {peak.round(6).tolist()}")


def test_moving_diagnoser_isolates_while_turning(fault_free_run):
    run = fault_free_run
    n_after = round(1.0 / H)
    delays = {}
    for faults, t_f in zip(FAULT_SETS, FAULT_TIMES):
        kf = fault_step(t_f, H)
        diag = copy.deepcopy(run["saves"][kf])
        U = run["U"][kf:kf + n_after]
        X = plant_run(run["X"][kf], U, faults, 0)
        Y = X + (run["Y"][kf:kf + n_after] - run["X"][kf:kf + n_after])          # the same noise samples
        for k in range(n_after):
            diag.step(Y[k], U[k])
        s = summarize([None if k is None else k * H for k in diag.latch_steps], [Fault(a, t_f) for a in faults],
                      False, wrong_flag_horizon=1.0)
        assert s["isolated"] and not s["wrong_flags"] and not s["false_alarms"], (faults, s)
        assert s["isolation_delay"] < 1.0
        delays[faults] = (round(float(X[0, 2]) % (2 * np.pi), 2), round(s["isolation_delay"], 3))
    print(f"\n{run['kind']}: (heading at the fault, isolation delay [s]): {delays}")


@pytest.mark.parametrize("design", ["paper", "rest"])
def test_fixed_point_diagnoser_false_alarms_on_the_same_run(fault_free_run, design):
    run = fault_free_run
    d = fdi.design() if design == "paper" else design_bank(linearize(OperatingPoint(0.0, 0.0, 0.0), PARAMS))
    diag = OnlineDiagnoser(d.discretize(H), WINDOW, THRESHOLD, X_SPIN)
    peak = np.zeros(3)
    for k in range(run["Y"].shape[0]):
        rn, flags = diag.step(run["Y"][k], run["U"][k])
        peak = np.maximum(peak, rn)
        if flags.all():
            break
    assert any(k is not None for k in diag.latch_steps)
    print(f"\n{run['kind']}: fixed ({design}) latch times {[None if k is None else k * H for k in diag.latch_steps]}, "
          f"peak {peak.round(4).tolist()}")


# ---------------------------------------------------------------------------------- partial measurement

def test_partial_measurement_discrete_run():
    C = _C(PARTIAL)
    md = dc.design_moving_bank(PARAMS, C)
    assert md.analysis.isolable and [g.order for g in md.generators] == [2, 2, 2]
    assert md.measured == PARTIAL and md.signals.tolist() == [2, 3, 1, 0, -1, -1]
    N, kf = 10000, 8000
    U = torque_profile("constant", np.arange(N) * H)
    Y = plant_run(X_SPIN, U, (2, 3), kf) @ C.T + SensorNoise(VARIANCE, 1, 4).block(N)
    diag = dc.MovingOnlineDiagnoser.from_design(md, H, WINDOW, THRESHOLD, X_SPIN)
    for k in range(N):
        diag.step(Y[k], U[k])
    lt = [None if k is None else k * H for k in diag.latch_steps]
    s = summarize(lt, [Fault(2, kf * H), Fault(3, kf * H)], False)
    assert s["isolated"] and not s["wrong_flags"] and not s["false_alarms"] and s["isolation_delay"] < 1.0


@pytest.mark.parametrize("measured, missing", [(("X", "Y", "phi"), "VX, VY, Vphi are not"),
                                                (("X", "Y", "phi", "Vphi"), "VX, VY are not"),
                                                (("X", "Y", "VX", "VY", "Vphi"), "phi is not")])
def test_missing_measurements_are_refused(measured, missing):
    with pytest.raises(DesignError, match=missing + r".*must be known signals.*scheme=\"fixed\"") as ei:
        dc.design_moving_bank(PARAMS, _C(measured))
    assert ei.value.condition == "measurement" and "\n" not in str(ei.value)
    if "phi" in measured:
        fdi.design(C=_C(measured))         # the fixed-point design exists: the refusal is about the transform


def test_non_selection_outputs_are_refused():
    C = np.eye(6)
    C[0, 1] = 1.0                                        # y_1 = X + Y
    with pytest.raises(DesignError, match=r"C row 1 .* not a row of the identity"):
        dc.design_moving_bank(PARAMS, C)
    with pytest.raises(DesignError, match="measures VX twice"):
        dc.design_moving_bank(PARAMS, _C(("phi", "VX", "VX", "VY", "Vphi")))


# ------------------------------------------------------------------------------- signal maps, ZOH, export

@pytest.mark.parametrize("measured", [FULL, PARTIAL, NO_Y], ids=["all", "phi-V-Vphi", "no-Y"])
def test_compiled_signals_equal_numpy(measured):
    rng = np.random.default_rng(3)
    Y = rng.normal(0.0, 1.0, (2000, len(measured))) * 3.0
    idx = dc.signal_map(measured)
    coef = COEF.as_array()
    Z, Nn = np.full_like(Y, np.nan), np.full((Y.shape[0], 6), np.nan)
    compiled(dc.body_signals_rows)(Y, idx, coef, Z, Nn)
    np.testing.assert_array_equal(Z, dc.to_body(Y, _C(measured)))
    np.testing.assert_array_equal(Nn, dc.known_input(Y, measured, PARAMS))
    Zp, Np = np.full_like(Y, np.nan), np.full((Y.shape[0], 6), np.nan)
    dc.body_signals_rows(Y, idx, coef, Zp, Np)                 # the same kernel run as plain Python
    np.testing.assert_array_equal(Zp, Z)
    np.testing.assert_array_equal(Np, Nn)
    z, n = np.zeros(len(measured)), np.zeros(6)
    dc.body_signals(Y[5], idx, coef, z, n)
    np.testing.assert_array_equal(z, Z[5])
    np.testing.assert_array_equal(n, Nn[5])
    diag = dc.MovingOnlineDiagnoser.from_design(dc.design_moving_bank(PARAMS, _C(measured)), H)
    for row in range(0, Y.shape[0], 7):             # the online diagnoser's per-sample map, too
        z, n = diag.body(Y[row])
        np.testing.assert_array_equal(z, Z[row])
        np.testing.assert_array_equal(n, Nn[row])
    # and the maps are the transform: full states through the map equal T(x)
    X = rng.normal(0.0, 1.0, (50, 6))
    np.testing.assert_allclose(dc.body_state(X), np.array([_T(x) for x in X]), rtol=0, atol=1e-15)


def test_discretisation_and_export():
    md = dc.design_moving_bank(PARAMS, _C(NO_Y))
    disc = md.discretize(H)
    for g, dg in zip(md.generators, disc):
        Bw = np.hstack([-g.E, g.G, g.P])
        Ad, Bd, *_ = sig.cont2discrete((g.F, Bw, np.eye(g.order), np.zeros((g.order, Bw.shape[1]))), H, method="zoh")
        assert dg.Bd.shape == (g.order, 5 + 3 + 6)
        np.testing.assert_allclose(dg.Ad, Ad, rtol=0, atol=1e-13)
        np.testing.assert_allclose(dg.Bd, Bd, rtol=0, atol=1e-13)
        assert isinstance(dg, fdi.DiscreteGenerator) and dg.signals.tolist() == md.signals.tolist()
    out = json.loads(json.dumps(md.as_dict()))
    assert out["kind"] == "body-frame" and out["signal_map"] == {"phi": 1, "VX": 2, "VY": 3, "Vphi": 4, "X": 0,
                                                                 "Y": -1}
    assert out["measured"] == list(NO_Y) and len(out["generators"]) == 3 and "Body-frame design" in str(md)
    with pytest.raises(fdi.ScenarioError, match="needs body-frame generators"):
        dc.MovingOnlineDiagnoser(fdi.design().discretize(H))


def test_online_semantics_reset_and_initial_state():
    md = dc.design_moving_bank(PARAMS)
    x0 = np.array([0.3, -0.2, 2.0, 0.05, -0.04, 0.3])
    diag = dc.MovingOnlineDiagnoser.from_design(md, H, WINDOW, THRESHOLD, x0)
    for w, g in zip(diag.w, md.generators):
        np.testing.assert_allclose(w, g.P @ _T(x0), rtol=0, atol=1e-15)
    U = np.tile([0.3, -0.2, 0.5], (400, 1))
    Y = plant_run(x0, U) + SensorNoise(VARIANCE, 2, 6).block(400)
    first = np.array([diag.step(Y[k], U[k])[0] for k in range(400)])
    assert diag.latch_steps == [None, None, None]
    diag.reset(x0)
    again = np.array([diag.step(Y[k], U[k])[0] for k in range(400)])
    np.testing.assert_array_equal(first, again)
    # a threshold below the noise latches, once, at the first crossing
    low = dc.MovingOnlineDiagnoser.from_design(md, H, WINDOW, first[:, 0].max() / 2, x0)
    for k in range(400):
        low.step(Y[k], U[k])
    assert low.latch_steps[0] == int(np.argmax(first[:, 0] > first[:, 0].max() / 2)) and low.flags[0]
    with pytest.raises(fdi.ScenarioError, match="is not finite"):
        low.evaluate(np.full(6, np.nan))
