"""Identification from fault-free data (fdi.identification): estimator, intervals, what is not determined."""

import numpy as np
import pytest

from fdi.design import design_bank
from fdi.evaluation import SensorNoise
from fdi.identification import (
    COEFFICIENTS,
    PARAMETERS,
    CalibrationFaultError,
    IdentificationError,
    check_fault_free,
    design_excitation,
    equivalent_params,
    fit_quality,
    identify,
    lagged_torques,
    linearize_coefficients,
    physical_parameters,
    regression,
)
from fdi.model import OperatingPoint, RobotParams, linearize
from fdi.plants import HiFi, HiFiPlant, NominalPlant

H = 1e-3


def record(plant, u, x0=(0.0, 0.0, 0.0, 0.02, 0.0, 0.0), applied=None):
    """The true states of ``plant`` driven by ``applied`` (default ``u``), one row per sample."""
    ua = u if applied is None else applied
    s = plant.initial(np.array(x0, float), ua[0])
    X = np.zeros((u.shape[0], 6))
    for k in range(u.shape[0]):
        X[k] = plant.output(s)
        s = plant.step(s, ua[k], H)
    return X


def noisy(x, seed, variance=1e-6):
    return x + SensorNoise(variance, seed, 6).block(x.shape[0])


@pytest.fixture(scope="module")
def excitation():
    return design_excitation("multisine", 40.0, H, 0.5, seed=0)


@pytest.fixture(scope="module")
def nominal_record(excitation):
    return record(NominalPlant(), excitation)


def truth(params, extra=None):
    t = dict(zip(COEFFICIENTS, params.coefficients().as_array()))
    t.update(k1=1.0, k2=1.0, k3=1.0, e1=0.0, e2=0.0, e3=0.0, c1=0.0, c2=0.0, c3=0.0, T=0.0)
    t.update(extra or {})
    return t


def test_excitations_stay_within_the_torque_limit():
    for kind in ("multisine", "prbs", "steps"):
        u = design_excitation(kind, 10.0, H, 0.3, seed=2)
        assert u.shape == (10000, 3)
        assert np.max(np.abs(u)) <= 0.3 + 1e-12
        assert np.min(np.std(u, axis=0)) > 0.05          # every wheel excited
    with pytest.raises(IdentificationError, match="excitation must be one of"):
        design_excitation("chirp")


def test_noise_free_nominal_record_gives_table_i(excitation, nominal_record):
    idn = identify(nominal_record, excitation, H)
    t = truth(RobotParams())
    for n in ("a1", "a2", "b1", "b2"):
        assert idn.values[n] == pytest.approx(t[n], rel=2e-5)
    assert idn.values["a4"] == pytest.approx(t["a4"], rel=0.02)
    assert idn.values["T"] == pytest.approx(0.0, abs=1e-6)


def test_lagged_torques_are_the_exact_first_order_lag():
    u = np.zeros((50, 3))
    u[10:] = 1.0
    ua = lagged_torques(u, H, 0.003)
    k = np.arange(11, 50)
    assert np.allclose(ua[k, 0], 1.0 - np.exp(-(k - 10) * H / 0.003))
    assert np.allclose(lagged_torques(u, H, 0.0)[1:], u[:-1])


def test_reported_95_percent_intervals_cover_over_50_seeds(excitation, nominal_record):
    """Noise gives intervals, not bias: the 95 % intervals of every determined parameter cover the truth
    in 85-100 % of 50 seeds, and the estimates' mean error is small against their spread."""
    t = truth(RobotParams())
    hits = {n: [] for n in PARAMETERS}
    z = {n: [] for n in PARAMETERS}
    for seed in range(50):
        idn = identify(noisy(nominal_record, seed), excitation, H)
        for n in PARAMETERS:
            if idn.determined[n]:
                lo, hi = idn.ci[n]
                hits[n].append(lo <= t[n] <= hi)
                z[n].append((idn.values[n] - t[n]) / idn.se[n])
    for n in ("a1", "a2", "b1", "b2", "k1", "k2", "k3", "T"):
        assert len(hits[n]) == 50, n
        cover = np.mean(hits[n])
        assert 0.85 <= cover <= 1.0, (n, cover)
        assert abs(np.mean(z[n])) < 0.5, (n, np.mean(z[n]))


def test_short_noisy_logs_give_wider_intervals_not_wrong_ones(excitation, nominal_record):
    t = truth(RobotParams())
    long_ = identify(noisy(nominal_record, 3), excitation, H)
    short = identify(noisy(nominal_record[:10001], 3, 4e-6), excitation[:10001], H)
    for n in ("a1", "a2", "b1", "b2"):
        assert short.se[n] > 2 * long_.se[n]
        assert abs(short.values[n] - t[n]) < 3.5 * short.se[n], n


@pytest.mark.parametrize("change", [{"M": 0.7}, {"M": 1.3}, {"IQ": 0.7}, {"IQ": 1.3}, {"Io": 0.7}, {"Io": 1.3},
                                    {"beta": 0.7}, {"beta": 1.3}, {"K": 0.7}, {"K": 1.3}])
def test_off_nominal_plants_are_recovered_within_the_reported_uncertainty(excitation, change):
    params = RobotParams().scaled(**change)
    x = record(NominalPlant(params), excitation)
    idn = identify(noisy(x, 7), excitation, H)
    t = truth(params)
    for n in ("a1", "a2", "b1", "b2"):
        assert abs(idn.values[n] - t[n]) < 3.5 * idn.se[n], (n, idn.values[n], t[n], idn.se[n])
    assert not idn.determined["a4"] and "a4" in idn.undetermined[0]


def test_hifi_plant_with_lag_and_coulomb_is_recovered(excitation):
    hf = HiFi(M_factor=1.2, IQ_factor=1.1, beta_factor=1.05, actuator_lag=0.003, coulomb=0.001)
    x = record(HiFiPlant(hifi=hf), excitation)
    idn = identify(noisy(x, 11), excitation, H)
    t = truth(hf.robot_params(), {"c1": 1e-3, "c2": 1e-3, "c3": 1e-3, "T": 3e-3})
    for n in ("a1", "a2", "b1", "b2", "c1", "c2", "c3", "T", "k1", "k2", "k3"):
        assert abs(idn.values[n] - t[n]) < 3.5 * idn.se[n], (n, idn.values[n], t[n], idn.se[n])


def test_what_the_data_do_not_determine_is_named_and_fixed(excitation):
    """Torques with zero sum never turn the robot: b1, b2 (and a4) are not determined; no noise is returned."""
    u = excitation - excitation.mean(axis=1, keepdims=True)
    x = record(NominalPlant(), u)
    idn = identify(noisy(x, 1), u, H)
    assert not idn.determined["b1"] and not idn.determined["b2"] and not idn.determined["a4"]
    assert {"b1", "b2"} <= set(idn.undetermined)
    assert idn.values["b1"] == pytest.approx(RobotParams().coefficients().b1)
    assert idn.se["b1"] == 0.0
    assert idn.determined["a1"] and idn.determined["k2"]
    assert "not determined" in str(idn)
    with pytest.raises(IdentificationError, match="does not excite"):
        identify(noisy(record(NominalPlant(), np.zeros_like(u), x0=np.zeros(6)), 1), np.zeros_like(u), H)


def test_bad_records_are_refused_with_the_reason():
    with pytest.raises(IdentificationError, match="at least 20 windows"):
        identify(np.zeros((200, 6)), np.zeros((200, 3)), H)
    with pytest.raises(Exception, match="wrong number of columns"):
        identify(np.zeros((2000, 5)), np.zeros((2000, 3)), H)
    with pytest.raises(IdentificationError, match="unknown identification term"):
        identify(np.zeros((2000, 6)), np.zeros((2000, 3)), H, terms=("gains", "wobble"))


def test_a_fault_in_the_calibration_record_is_found_with_wheel_and_time(excitation, nominal_record):
    applied = excitation.copy()
    applied[25000:, 1] *= 0.5
    y = noisy(record(NominalPlant(), excitation, applied=applied), 0)
    reg = regression(y, excitation, H)
    found = check_fault_free(reg, identify(y, excitation, H))
    assert len(found) == 1 and found[0].wheel == 2 and found[0].kind == "gain"
    assert found[0].t_start == pytest.approx(25.0, abs=0.2)
    assert found[0].value == pytest.approx(0.5, abs=0.05)
    assert "wheel 2" in found[0].message
    clean = noisy(nominal_record, 0)
    assert check_fault_free(regression(clean, excitation, H), identify(clean, excitation, H)) == []
    assert issubclass(CalibrationFaultError, Exception)


def test_equivalent_params_reproduce_the_coefficients_and_the_linearization():
    coef = RobotParams().scaled(M=1.2, beta=0.9).coefficients()
    eq = equivalent_params(coef)
    assert np.allclose(eq.coefficients().as_array(), coef.as_array(), rtol=1e-12)
    assert eq.R == pytest.approx(RobotParams().R, rel=1e-12)          # Table I's structure: the real R
    for point in (OperatingPoint.paper(), OperatingPoint(0.5, 0.0, 0.02)):
        a = linearize_coefficients(coef, point)
        b = linearize(point, eq)
        for m in ("A", "B", "c"):
            assert np.allclose(getattr(a, m), getattr(b, m), rtol=1e-12, atol=1e-14), m
    # coefficients off Table I's structure (b2 / b1 != -R a2 / a1) still have an exact equivalent
    odd = np.array([2.5, -40.0, 0.05, 30.0, 70.0])
    eq2 = equivalent_params(odd)
    assert np.allclose(eq2.coefficients().as_array(), odd, rtol=1e-12)
    d = design_bank(linearize_coefficients(odd))
    assert d.structure_matrix.shape == (3, 3)
    with pytest.raises(IdentificationError, match="not those of a robot"):
        equivalent_params([2.5, 40.0, 0.05, 30.0, 70.0])


def test_gains_scale_the_fault_signatures():
    lm = linearize_coefficients(RobotParams().coefficients(), gains=[1.0, 0.8, 1.2])
    ref = linearize()
    assert np.allclose(lm.B, ref.B * [1.0, 0.8, 1.2])


def test_physical_parameters_follow_table_i(excitation, nominal_record):
    idn = identify(noisy(nominal_record, 5), excitation, H)
    ph = physical_parameters(idn)
    p = RobotParams()
    for n in ("beta", "beta_rot", "IQ"):
        assert abs(ph[n]["value"] - getattr(p, "beta" if n == "beta_rot" else n)) < 4 * ph[n]["se"], n
    assert ph["K"]["value"] == 1.0 and ph["assumed"]["fixed"] == "K"
    assert not ph["Io"]["determined"]                 # a4 is not determined, nor is the wheel inertia
    assert ph["M"]["determined"] and abs(ph["M"]["value"] - p.M) < 4 * ph["M"]["se"]    # with Table I's Io
    by_mass = physical_parameters(idn, fix="M")
    assert by_mass["K"]["value"] == pytest.approx(1.0, abs=4 * by_mass["K"]["se"] + 0.01)


def test_fit_on_held_out_data_reaches_the_noise_floor(excitation, nominal_record):
    y = noisy(nominal_record, 2)
    n = int(0.7 * y.shape[0])
    reg = regression(y, excitation, H)
    idn = identify(y, excitation, H, mask=reg.start < n)
    fq = fit_quality(idn, y[n:], excitation[n:], H)
    for e, floor in zip(fq["nrmse"], fq["noise_floor"]):
        assert e < 1.1 * floor + 0.005
