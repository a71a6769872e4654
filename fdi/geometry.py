"""Subspace computations of the geometric approach (Basile-Marro, Wonham, Massoumnia).

A subspace of R^n is represented by a matrix whose columns are an orthonormal
basis of it (shape ``n x k``, ``k = 0`` for the zero subspace).  Ranks are
decided by singular values: a singular value ``s`` counts when ``s > tol``,
with ``tol = RTOL * s_max`` by default (``RTOL = 1e-10``) or the absolute
``atol`` given by the caller.  The default is deliberately looser than NumPy's
``matrix_rank`` rule (``max(shape) * eps * s_max``): the fixed-point algorithms
chain sums, intersections and preimages, and the round-off they accumulate
(1e-14 relative and more) must not be mistaken for an extra dimension.

The two fixed-point algorithms return the subspace together with the iteration
history (the dimension and basis at every step), so that a user can check
convergence.
"""

from dataclasses import dataclass, field

import numpy as np

from ._checks import as_matrix
from .exceptions import DimensionError

__all__ = ["orth", "kernel", "image", "subspace_sum", "intersection", "preimage",
           "complement", "dim", "contains", "same_subspace", "SubspaceIteration",
           "infimal_conditioned_invariant", "infimal_unobservability_subspace",
           "unobservable_subspace"]


#: Default relative rank tolerance (see the module docstring).
RTOL = 1e-10


def _tol(s, shape, atol):
    if atol is not None:
        return float(atol)
    if s.size == 0:
        return 0.0
    return max(RTOL * s[0], max(shape) * np.finfo(float).eps * s[0])


def orth(M, atol=None):
    """Orthonormal basis of the column space of ``M`` (``n x r``)."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    n = M.shape[0]
    if M.shape[1] == 0:
        return np.zeros((n, 0))
    U, s, _ = np.linalg.svd(M, full_matrices=False)
    r = int(np.sum(s > _tol(s, M.shape, atol)))
    return U[:, :r]


def kernel(M, atol=None):
    """Orthonormal basis of the kernel (null space) of ``M``."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    n = M.shape[1]
    if M.shape[0] == 0:
        return np.eye(n)
    _, s, Vh = np.linalg.svd(M, full_matrices=True)
    r = int(np.sum(s > _tol(s, M.shape, atol)))
    return Vh[r:].T.copy()


def image(A, V, atol=None):
    """Image ``A V`` of subspace ``V`` under the map ``A``."""
    return orth(np.asarray(A, dtype=float) @ V, atol)


def subspace_sum(*Vs, atol=None):
    """Sum ``V1 + V2 + ...`` of subspaces."""
    return orth(np.hstack(Vs), atol)


def intersection(V, W, atol=None):
    """Intersection ``V ∩ W`` of two subspaces (given by any bases)."""
    V, W = orth(V, atol), orth(W, atol)
    if V.shape[1] == 0 or W.shape[1] == 0:
        return np.zeros((V.shape[0], 0))
    N = kernel(np.hstack([V, -W]), atol)
    return orth(V @ N[:V.shape[1]], atol)


def complement(V, n=None, atol=None):
    """Orthogonal complement of ``V`` in R^n."""
    V = np.asarray(V, dtype=float)
    if V.shape[1] == 0:
        return np.eye(V.shape[0] if n is None else n)
    return kernel(V.T, atol)


def preimage(A, V, atol=None):
    """Preimage ``A^{-1} V = {x : A x in V}`` of subspace ``V`` under ``A``."""
    A = np.asarray(A, dtype=float)
    V = orth(V, atol)
    Q = complement(V, A.shape[0], atol)          # V = ker Q^T
    if Q.shape[1] == 0:
        return np.eye(A.shape[1])
    return kernel(Q.T @ A, atol)


def dim(V):
    """Dimension of subspace ``V`` (its number of basis columns)."""
    return int(np.asarray(V).shape[1])


def contains(V, W, atol=1e-9):
    """True if subspace ``W`` lies in subspace ``V`` (residual of projection below ``atol``)."""
    V, W = orth(V), np.asarray(W, dtype=float)
    if W.shape[1] == 0:
        return True
    if V.shape[1] == 0:
        return bool(np.linalg.norm(W) <= atol)
    return bool(np.linalg.norm(W - V @ (V.T @ W)) <= atol * max(1.0, np.linalg.norm(W)))


def same_subspace(V, W, atol=1e-9):
    """True if ``V`` and ``W`` span the same subspace."""
    return dim(orth(V)) == dim(orth(W)) and contains(V, W, atol) and contains(W, V, atol)


@dataclass
class SubspaceIteration:
    """Result of a subspace fixed-point iteration.

    Attributes
    ----------
    basis : ndarray
        Orthonormal basis of the limit subspace.
    history : list of ndarray
        Basis at every step, the initial subspace first.
    converged : bool
        True when two consecutive steps had the same dimension (the sequence is
        monotone, so equal dimensions mean equal subspaces).
    """

    basis: np.ndarray
    history: list = field(default_factory=list)
    converged: bool = False

    @property
    def dims(self):
        return [dim(V) for V in self.history]

    @property
    def steps(self):
        return len(self.history) - 1


def _check_pair(A, C):
    A = as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise DimensionError(f"A must be square; got shape {A.shape}")
    C = as_matrix("C", C, cols=n)
    return A, C


def infimal_conditioned_invariant(A, C, L, atol=None):
    """Infimal (C, A)-invariant subspace ``W*`` containing ``Im L``.

    ``W_0 = 0``, ``W_{k+1} = Im L + A (W_k ∩ ker C)``: a non-decreasing
    sequence that stops within ``n`` steps.  ``W*`` satisfies
    ``A (W* ∩ ker C) ⊆ W*`` (conditioned invariance) and ``Im L ⊆ W*``.

    Returns
    -------
    SubspaceIteration
    """
    A, C = _check_pair(A, C)
    n = A.shape[0]
    L = as_matrix("L", L, rows=n)
    kerC = kernel(C, atol)
    W = np.zeros((n, 0))
    hist = [W]
    for _ in range(n + 1):
        Wn = subspace_sum(L, image(A, intersection(W, kerC, atol), atol), atol=atol)
        hist.append(Wn)
        if dim(Wn) == dim(W):
            return SubspaceIteration(Wn, hist, True)
        W = Wn
    return SubspaceIteration(W, hist, False)


def infimal_unobservability_subspace(A, C, L, atol=None):
    """Infimal unobservability subspace ``S*`` containing ``Im L``.

    ``S_0 = R^n``, ``S_{k+1} = W* + (A^{-1} S_k ∩ ker C)``, with ``W*`` from
    :func:`infimal_conditioned_invariant`: a non-increasing sequence.

    Returns
    -------
    SubspaceIteration
        Its ``history`` is that of the S iteration; ``W`` holds the W* result.
    """
    A, C = _check_pair(A, C)
    n = A.shape[0]
    Wres = infimal_conditioned_invariant(A, C, L, atol)
    kerC = kernel(C, atol)
    S = np.eye(n)
    hist = [S]
    res = None
    for _ in range(n + 1):
        Sn = subspace_sum(Wres.basis, intersection(preimage(A, S, atol), kerC, atol), atol=atol)
        hist.append(Sn)
        if dim(Sn) == dim(S):
            res = SubspaceIteration(Sn, hist, True)
            break
        S = Sn
    if res is None:
        res = SubspaceIteration(S, hist, False)
    res.W = Wres
    return res


def unobservable_subspace(A, C, atol=None):
    """Unobservable subspace of ``(C, A)``: the kernel of the observability matrix."""
    A, C = _check_pair(A, C)
    n = A.shape[0]
    blocks, Ak = [], np.eye(n)
    for _ in range(n):
        blocks.append(C @ Ak)
        Ak = A @ Ak
    return kernel(np.vstack(blocks), atol)
