"""Residual-generator synthesis: decoupling, defining identities, poles, and every error path."""

import numpy as np
import pytest

import fdi
import fdi.geometry as geo
from fdi.model import STATE_NAMES

DECOUPLED = 1e-9     # ||P_i L_j|| for j != i, relative to ||L||: round-off only


def _check_generator(lm, g, Ls):
    A, B, C = lm.A, lm.B, lm.C
    scale = max(1.0, np.linalg.norm(A))
    for j, L in enumerate(Ls):
        n = np.linalg.norm(g.P @ L)
        if j + 1 == g.fault:
            assert n > 1e-3
        else:
            assert n < DECOUPLED * max(1.0, np.linalg.norm(L))
    np.testing.assert_allclose(g.F @ g.P, g.P @ A + g.E @ C, atol=1e-9 * scale)
    np.testing.assert_allclose(g.M @ g.P, g.H @ C, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(g.F)), np.sort_complex(np.asarray(g.poles, complex)),
                               rtol=1e-8)
    np.testing.assert_allclose(g.G, g.P @ B)
    np.testing.assert_allclose(g.Pc, g.P @ lm.c)
    # S* is exactly what the residual cannot see: the unobservable subspace of (H C, A + D C)
    assert geo.same_subspace(geo.unobservable_subspace(A + g.D @ C, g.H @ C), g.S, atol=1e-7)


def test_paper_design_basis_free_facts():
    d = fdi.design()
    lm = d.model
    Ls = fdi.fault_signatures(lm)
    for g in d.generators:
        assert g.order == 4 and geo.dim(g.S) == 2
        np.testing.assert_allclose(np.linalg.norm(g.P @ Ls[g.fault - 1]), 7.906001702, rtol=1e-9)
        np.testing.assert_allclose(g.P @ g.P.T, np.eye(4), atol=1e-12)
        _check_generator(lm, g, Ls)
    assert d.structure.tolist() == np.eye(3, dtype=bool).tolist()
    assert d.analysis.isolable


def test_default_poles_are_twice_the_model():
    k = fdi.RobotParams().coefficients()
    d = fdi.design()
    np.testing.assert_allclose(np.sort(d.generators[0].poles), np.sort([2 * k.a2, -2 * k.b2, -100, -120]))


@pytest.mark.parametrize("point", [fdi.OperatingPoint(0.5, 0.0, 0.02), fdi.OperatingPoint(-2.0, 0.03, 0.01),
                                   fdi.OperatingPoint(1.0, 0.0, 0.0)])
def test_design_at_other_points(point):
    d = fdi.design(point, poles=[-30, -40, -50, -60])
    for g in d.generators:
        _check_generator(d.model, g, fdi.fault_signatures(d.model))


def test_complex_poles():
    d = fdi.design(poles=[-50 + 20j, -50 - 20j, -100, -120])
    for g in d.generators:
        _check_generator(d.model, g, fdi.fault_signatures(d.model))


@pytest.mark.parametrize("measured", [("X", "Y", "phi"), ("X", "Y", "phi", "Vphi"), ("VX", "VY", "Vphi")])
def test_partial_measurements(measured):
    C = np.eye(6)[[STATE_NAMES.index(s) for s in measured]]
    lm = fdi.linearize(C=C)
    d = fdi.design_bank(lm)
    for g in d.generators:
        _check_generator(lm, g, fdi.fault_signatures(lm))


def test_unisolable_measurement_is_refused_with_reason():
    lm = fdi.linearize(C=np.eye(6)[[0, 1]])            # only X and Y
    rep = fdi.analyze_isolability(lm)
    assert not rep.isolable
    with pytest.raises(fdi.IsolabilityError, match=r"fault 1: S\* ∩ Im L_1 != 0.*dim 6") as ei:
        fdi.design_bank(lm)
    assert ei.value.fault == 1 and ei.value.condition == "isolability"


def test_dependent_signatures_are_refused():
    lm = fdi.linearize()
    L = fdi.fault_signatures(lm)
    with pytest.raises(fdi.IsolabilityError, match=r"dependent: rank \[L_1 \.\.\. L_3\] = 2, expected 3"):
        fdi.design_bank(lm, signatures=[L[0], L[1], L[0] + L[1]])


def test_wrong_number_of_poles():
    with pytest.raises(fdi.DesignError, match="fault 1: 3 poles given, expected 4"):
        fdi.design(poles=[-1, -2, -3])


def test_placement_failure_is_reported():
    # a single-output generator cannot get a repeated pole of multiplicity 2 with distinct eigenvectors;
    # python-control/scipy refuse it and the error names the fault and the poles
    lm = fdi.linearize(C=np.eye(6)[[STATE_NAMES.index(s) for s in ("X", "Y", "phi")]])
    with pytest.raises(fdi.DesignError, match=r"fault 1: pole placement failed for poles \[-5\.0, -5\.0\]"):
        fdi.design_bank(lm, poles=[-5.0, -5.0])


@pytest.mark.parametrize("poles,bad", [([1, 2, 3, 4], r"\[1\.0, 2\.0, 3\.0, 4\.0\]"), ([-1, -2, 0, -4], r"\[0\.0\]"),
                                       ([0.5 + 1j, 0.5 - 1j, -3, -4], r"\[\(0\.5\+1j\), \(0\.5-1j\)\]")])
def test_unstable_poles_are_refused(poles, bad):
    with pytest.raises(fdi.DesignError, match=rf"fault 1: poles {bad} are not in the open left half-plane"):
        fdi.design(poles=poles)


def test_nonconjugate_poles():
    with pytest.raises(fdi.DesignError, match="conjugate pairs"):
        fdi.design(poles=[-1 + 1j, -1 + 1j, -3, -4])


def test_unseen_direction_is_not_isolable():
    # A = 0, C measures x1 and x3, signatures e1 and e2: x2 is never seen, so S* for fault 2 (blind to e1)
    # is span{e1, e2} and contains L_2
    model = fdi.LinearModel(A=np.zeros((3, 3)), B=np.eye(3)[:, :2], C=np.array([[1.0, 0, 0], [0, 0, 1]]),
                            c=np.zeros(3))
    with pytest.raises(fdi.IsolabilityError, match=r"fault 2: S\* ∩ Im L_2 != 0.*\(dim 2\)"):
        fdi.design_bank(model)


def test_discretization_is_exact_zoh():
    d = fdi.design()
    g = d.generators[0]
    dg = fdi.discretize(g, 1e-3)
    import scipy.signal as sig
    Bw = np.hstack([-g.E, g.G, g.Pc.reshape(-1, 1)])
    Ad, Bd, *_ = sig.cont2discrete((g.F, Bw, np.eye(4), 0 * Bw[:4]), 1e-3, method="zoh")
    np.testing.assert_allclose(dg.Ad, Ad, atol=1e-13)
    np.testing.assert_allclose(dg.Bd, Bd, atol=1e-13)
    with pytest.raises(fdi.DimensionError, match="sample time h must be positive"):
        fdi.discretize(g, 0.0)


def test_design_export_contract():
    d = fdi.design()
    out = d.as_dict()
    for key in ("A", "B", "C", "c", "generators"):
        assert key in out
    g = out["generators"][0]
    for key in ("actuator", "F", "E", "G", "M", "H", "P", "poles"):
        assert key in g
    assert np.array(g["F"]).shape == (4, 4) and np.array(g["E"]).shape == (4, 6)
    assert "Residual generator 3" in str(d)


@pytest.mark.parametrize("poles", [None, [-30, -40, -50, -60], [-50 + 20j, -50 - 20j, -100, -120]],
                         ids=["default", "real", "complex"])
def test_placement_is_python_controls_place(poles, monkeypatch):
    """The bank's output injection is python-control's ``place`` on the dual pair (which wraps scipy's Tits-Yang
    placement): the same bank bit for bit, without importing python-control (the Diagnoser FMU does not have it)."""
    control = pytest.importorskip("control")
    import importlib
    design_module = importlib.import_module("fdi.design")  # (fdi.design is the function)
    ours = fdi.design(poles=poles)
    monkeypatch.setattr(design_module, "_place", lambda A0, M, p, fault: -np.asarray(control.place(A0.T, M.T, p)).T)
    theirs = fdi.design(poles=poles)
    for a, b in zip(ours.generators, theirs.generators):
        for name in ("F", "E", "G", "D"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(a.F)), np.sort_complex(a.poles), rtol=1e-9)


def test_public_names_are_the_modules_own():
    """``fdi.X`` is loaded on first use from the module that defines it: the table in fdi/__init__.py is each
    module's ``__all__``, and ``fdi.design`` stays the function though ``fdi/design.py`` is a module."""
    import importlib
    import subprocess
    import sys
    for module, names in fdi.EXPORTS.items():
        assert importlib.import_module(f"fdi.{module}").__all__ == names, module
    assert callable(fdi.design) and fdi.design().generators
    assert fdi.Scenario is importlib.import_module("fdi.simulation").Scenario
    code = ("import sys, fdi; a = set(sys.modules); import fdi.plants; from fdi import design; "
            "print(sorted({m.split('.')[0] for m in a} & {'numpy', 'scipy', 'numba', 'matplotlib', 'control'}), "
            "callable(design), 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["[]", "True", "False"], out  # import fdi: no numpy, scipy, numba; design: no Numba


PLACE_IN_A_PROCESS = """
import json, sys
import fdi
fdi.use_placement_cache(sys.argv[1])
d = fdi.design(poles=[-31.0, -41.0, -51.0, -61.0])
print(json.dumps({"signal": "scipy.signal" in sys.modules, "F": [g.F.tolist() for g in d.generators],
                  "D": [g.D.tolist() for g in d.generators]}))
"""


def test_placements_kept_between_processes_give_the_same_bank_without_scipy_signal(tmp_path):
    """The first process places and keeps each gain in a file; the next designs the same bank bit for bit without
    importing scipy.signal; a file that is not JSON, has the wrong shape or a NaN is ignored and written again;
    a folder that cannot be made costs only the saving."""
    import json
    import subprocess
    import sys

    def run(folder):
        p = subprocess.run([sys.executable, "-c", PLACE_IN_A_PROCESS, str(folder)], capture_output=True, text=True,
                           timeout=300)
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout)

    folder = tmp_path / "placements"
    first = run(folder)
    files = sorted(folder.glob("*.json"))
    assert first["signal"] and 1 <= len(files) <= 3 and not list(folder.glob("*.tmp"))
    second = run(folder)
    assert not second["signal"] and second["F"] == first["F"] and second["D"] == first["D"]
    K = np.array(json.loads(files[0].read_text())["K"])
    bad = ["not json", json.dumps({"key": files[0].stem, "K": K[:, :1].tolist()}),
           json.dumps({"key": files[0].stem, "K": np.where(K == K.flat[0], np.nan, K).tolist()}),
           json.dumps({"key": "another", "K": K.tolist()})]
    for text in bad:
        files[0].write_text(text)
        again = run(folder)
        assert again["signal"] and again["F"] == first["F"], text
        assert np.array_equal(np.array(json.loads(files[0].read_text())["K"]), K)  # written again
    blocked = tmp_path / "a file"
    blocked.write_text("")
    assert run(blocked)["F"] == first["F"]


def test_the_fdi_command_keeps_placements_and_leaves_the_programs_choice(tmp_path, monkeypatch, capsys):
    import importlib

    from fdi.cli import main
    design_module = importlib.import_module("fdi.design")
    monkeypatch.setenv("FDI_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(design_module, "_PLACEMENTS", {})
    assert fdi.placement_cache() is None
    assert main(["design", "--poles=-32,-42,-52,-62"]) == 0
    assert fdi.placement_cache() is None and list((tmp_path / "placements").glob("*.json"))
    mine = tmp_path / "mine"
    fdi.use_placement_cache(mine)
    try:
        assert main(["design", "--poles=-33,-43,-53,-63"]) == 0
        assert fdi.placement_cache() == mine
    finally:
        fdi.use_placement_cache(False)
