"""Subspace algorithms: defining properties on seeded random systems and hand-worked examples."""

import numpy as np
import pytest

import fdi.geometry as geo
from fdi.design import analyze_isolability, design_bank
from fdi.model import LinearModel

TOL = 1e-9


def rand_system(rng, n=6, p=4, k=1):
    A = rng.normal(size=(n, n))
    C = rng.normal(size=(p, n))
    L = rng.normal(size=(n, k))
    return A, C, L


def test_basic_operations():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(5, 2)) @ rng.normal(size=(2, 4))   # rank 2
    V = geo.orth(M)
    assert V.shape == (5, 2)
    np.testing.assert_allclose(V.T @ V, np.eye(2), atol=1e-12)
    K = geo.kernel(M)
    assert K.shape == (4, 2)
    np.testing.assert_allclose(M @ K, 0, atol=1e-12)
    e = np.eye(4)
    V1, V2 = e[:, [0, 1]], e[:, [1, 2]]
    assert geo.same_subspace(geo.intersection(V1, V2), e[:, [1]])
    assert geo.dim(geo.subspace_sum(V1, V2)) == 3
    A = np.diag([1.0, 2.0, 0.0, 0.0])
    assert geo.same_subspace(geo.preimage(A, e[:, [0]]), e[:, [0, 2, 3]])
    assert geo.same_subspace(geo.image(A, e[:, [0, 2]]), e[:, [0]])
    assert geo.dim(geo.complement(V1)) == 2


@pytest.mark.parametrize("seed", range(8))
def test_conditioned_invariant_properties(seed):
    rng = np.random.default_rng(seed)
    n, p = 6, int(rng.integers(2, 5))
    A, C, L = rand_system(rng, n, p, int(rng.integers(1, 3)))
    res = geo.infimal_conditioned_invariant(A, C, L)
    W = res.basis
    assert res.converged
    assert geo.contains(W, L)
    # conditioned invariance: A (W ∩ ker C) ⊆ W
    assert geo.contains(W, A @ geo.intersection(W, geo.kernel(C)))
    # monotone non-decreasing history
    assert res.dims == sorted(res.dims)
    assert all(geo.contains(res.history[i + 1], res.history[i]) for i in range(len(res.history) - 1))
    np.testing.assert_allclose(C @ geo.kernel(C), 0, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_unobservability_subspace_properties(seed):
    """S* contains L and is the unobservable subspace of (H C, A + D C) for the designed D, H."""
    rng = np.random.default_rng(100 + seed)
    n = 6
    p = int(rng.integers(3, 6))
    A = rng.normal(size=(n, n))
    C = rng.normal(size=(p, n))
    Ls = [rng.normal(size=(n, 1)) for _ in range(2)]
    res = geo.infimal_unobservability_subspace(A, C, Ls[1])
    S = res.basis
    assert res.converged
    assert geo.contains(S, Ls[1])
    assert geo.contains(S, res.W.basis)
    assert res.dims == sorted(res.dims, reverse=True)
    model = LinearModel(A=A, B=np.hstack(Ls), C=C, c=np.zeros(n))
    rep = analyze_isolability(model)
    assert rep.faults[0].isolable   # generic: a random L_1 is not in a random S* of dim < n
    q = n - geo.dim(S)
    d = design_bank(model, poles=[[-1.0 - j for j in range(q)], None])
    g = d.generators[0]
    unobs = geo.unobservable_subspace(A + g.D @ C, g.H @ C)
    assert geo.same_subspace(unobs, S, atol=1e-7)
    # (A + D C) S* ⊆ S*
    assert geo.contains(S, (A + g.D @ C) @ S, atol=1e-7)


def test_hand_worked_example_with_partial_measurement():
    """x1dot = x2, x2dot = 0 (+ fault), x3dot = -x3; measure x1 and x3; L = e2.

    W_1 = span{e2}; W_1 ∩ ker C = span{e2}, A e2 = e1, so W* = span{e1, e2}.
    S_1 = W* + ker C = span{e1, e2}; A^{-1} S_1 = {x : x3 = 0} = span{e1, e2},
    ∩ ker C = span{e2}, so S* = span{e1, e2}.  H selects y2 = x3.
    """
    A = np.array([[0.0, 1, 0], [0, 0, 0], [0, 0, -1]])
    C = np.array([[1.0, 0, 0], [0, 0, 1]])
    e = np.eye(3)
    W = geo.infimal_conditioned_invariant(A, C, e[:, [1]])
    assert W.dims == [0, 1, 2, 2]
    assert geo.same_subspace(W.basis, e[:, [0, 1]])
    S = geo.infimal_unobservability_subspace(A, C, e[:, [1]])
    assert geo.same_subspace(S.basis, e[:, [0, 1]])
    model = LinearModel(A=A, B=e[:, [2, 1]], C=C, c=np.zeros(3))
    d = design_bank(model, poles=[[-5.0], [-5.0, -6.0]])
    g = d.generators[0]   # blind to e2, sees e3
    assert g.order == 1
    np.testing.assert_allclose(np.abs(g.H), [[0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(np.linalg.eigvals(g.F), [-5.0])


def test_hand_worked_example_unobservable_direction():
    """A = 0, measure x1, L = e1: W* = span{e1} but x2 is never seen, so S* = R^2."""
    A = np.zeros((2, 2))
    C = np.array([[1.0, 0.0]])
    L = np.array([[1.0], [0.0]])
    W = geo.infimal_conditioned_invariant(A, C, L)
    S = geo.infimal_unobservability_subspace(A, C, L)
    assert geo.same_subspace(W.basis, L)
    assert geo.dim(S.basis) == 2
    assert geo.same_subspace(geo.unobservable_subspace(A, C), np.array([[0.0], [1.0]]))
