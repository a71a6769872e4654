"""Massoumnia's residual generators: analysis (can it be done?) and synthesis.

For a linear model ``xdot = A x + B u + c + sum_i L_i m_i``, ``y = C x`` and
fault signatures ``L_1 .. L_k``, the generator for fault ``i`` is the filter::

    wdot = F w - E y + G u + P c,      r = M w - H y

whose error ``e = w - P x`` obeys ``edot = F e - P L_i m_i``, ``r = M e``: it sees
fault ``i`` and is blind to every other ``L_j`` (docs/theory.md §3).  Synthesis
follows Massoumnia (1986): ``S*`` is the infimal unobservability subspace
containing ``sum_{j != i} Im L_j``; ``P`` projects onto ``X / S*``; ``D0`` makes
``S*`` invariant; ``H`` has ``ker HC = S* + ker C``; ``D1`` places the poles of
``A0 + D1 M``.

Dependencies: numpy; scipy only for what is not known already, imported where it is needed (``_place``:
``scipy.signal.place_poles``; ``zoh``: ``scipy.linalg.expm``): placements and discretisations are kept by the exact
bytes of their inputs (:func:`use_placement_cache`), so the Diagnoser FMU, which ships its default designs', runs
them on numpy alone.
"""

import hashlib
import json
import os
import tempfile
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import geometry as geo
from ._cache import cache_dir
from ._checks import as_matrix
from .exceptions import DesignError, DimensionError, IsolabilityError
from .model import LinearModel, OperatingPoint, RobotParams, linearize

__all__ = ["zoh", "ResidualGenerator", "DiagnoserDesign", "IsolabilityReport", "GeneratorAnalysis",
           "DiscreteGenerator", "fault_signatures", "analyze_isolability", "design_generator",
           "design_bank", "design", "default_poles", "discretize", "use_placement_cache",
           "placement_cache"]

#: Relative tolerance used to decide that a projected signature ``P_i L_j`` is zero.
DECOUPLING_RTOL = 1e-8


def fault_signatures(model, actuators=None):
    """Actuator fault signatures: column ``i`` of ``B`` for each actuator (1-based)."""
    actuators = range(1, model.m + 1) if actuators is None else actuators
    return [model.B[:, [i - 1]] for i in actuators]


def _check_signatures(model, signatures):
    if signatures is None:
        return fault_signatures(model)
    if len(signatures) < 1:
        raise DimensionError("at least one fault signature is needed; got none")
    return [as_matrix(f"L{i + 1}", L, rows=model.n) for i, L in enumerate(signatures)]


@dataclass
class GeneratorAnalysis:
    """What the geometric analysis says about isolating one fault.

    Attributes
    ----------
    fault : int
        1-based fault number.
    W, S : geometry.SubspaceIteration
        The infimal conditioned-invariant and unobservability subspaces
        containing the other faults' signatures, with their iteration history.
    isolable : bool
        ``S* ∩ Im L_i = 0``.
    gap : float
        Smallest singular value of ``L_i`` projected on the complement of
        ``S*`` (zero when not isolable; the distance of ``L_i`` from ``S*``
        for a one-column signature with orthonormal ``P``).
    """

    fault: int
    W: geo.SubspaceIteration
    S: geo.SubspaceIteration
    isolable: bool
    gap: float
    reason: str = ""


@dataclass
class IsolabilityReport:
    """Answer to "can each fault be isolated from the others?".

    Attributes
    ----------
    signature_rank : int
        Rank of ``[L_1 ... L_k]``.
    signature_columns : int
        Number of columns of ``[L_1 ... L_k]`` (rank must equal it).
    faults : list of GeneratorAnalysis
    """

    signature_rank: int
    signature_columns: int
    faults: list
    singular_values: np.ndarray = None

    @property
    def independent(self):
        return self.signature_rank == self.signature_columns

    @property
    def isolable(self):
        return self.independent and all(f.isolable for f in self.faults)

    def problems(self):
        """List of strings, one per failed condition (empty when isolable)."""
        out = []
        if not self.independent:
            out.append(f"the fault signatures are dependent: rank [L_1 ... L_{len(self.faults)}] = "
                       f"{self.signature_rank}, expected {self.signature_columns} "
                       f"(singular values {np.array2string(self.singular_values, precision=3)})")
        out.extend(f"fault {f.fault}: {f.reason}" for f in self.faults if not f.isolable)
        return out

    def __str__(self):
        lines = [f"signature rank {self.signature_rank} of {self.signature_columns} "
                 f"({'independent' if self.independent else 'DEPENDENT'})"]
        for f in self.faults:
            lines.append(f"fault {f.fault}: dim W* = {geo.dim(f.W.basis)}, dim S* = {geo.dim(f.S.basis)} "
                         f"(in {f.S.steps} steps), distance of L_{f.fault} from S* = {f.gap:.6g}: "
                         + ("isolable" if f.isolable else "NOT isolable"))
        return "\n".join(lines)


def analyze_isolability(model, signatures=None, atol=None):
    """Check, before synthesis, whether each fault can be isolated from the others.

    Parameters
    ----------
    model : LinearModel
    signatures : list of array_like, optional
        Fault signatures ``L_i`` (``n x k_i``); the columns of ``B`` by default.
    atol : float, optional
        Absolute rank tolerance for the subspace computations (see
        :mod:`fdi.geometry`).

    Returns
    -------
    IsolabilityReport
    """
    Ls = _check_signatures(model, signatures)
    Lall = np.hstack(Ls)
    sv = np.linalg.svd(Lall, compute_uv=False)
    rank = geo.dim(geo.orth(Lall, atol))
    out = []
    for i, Li in enumerate(Ls):
        others = [L for j, L in enumerate(Ls) if j != i]
        Lo = np.hstack(others) if others else np.zeros((model.n, 0))
        W = geo.infimal_conditioned_invariant(model.A, model.C, Lo, atol)
        S = geo.infimal_unobservability_subspace(model.A, model.C, Lo, atol)
        Q = geo.complement(S.basis, model.n)
        PL = Q.T @ Li
        gap = float(np.linalg.svd(PL, compute_uv=False).min()) if PL.size else 0.0
        scale = max(1.0, float(np.linalg.norm(Li)))
        meets = geo.dim(geo.subspace_sum(S.basis, Li, atol=atol)) < geo.dim(S.basis) + geo.dim(geo.orth(Li, atol))
        ok = (not meets) and gap > DECOUPLING_RTOL * scale and S.converged
        reason = ""
        if not S.converged:
            reason = "the unobservability-subspace iteration did not converge"
        elif not ok:
            reason = (f"S* ∩ Im L_{i + 1} != 0: the subspace the other faults excite (dim {geo.dim(S.basis)}) "
                      f"contains part of L_{i + 1} (distance {gap:.3g}, expected > {DECOUPLING_RTOL * scale:.3g})")
        out.append(GeneratorAnalysis(i + 1, W, S, ok, gap, reason))
    return IsolabilityReport(rank, Lall.shape[1], out, sv)


@dataclass
class ResidualGenerator:
    """One residual generator ``wdot = F w - E y + G u + Pc``, ``r = M w - H y``.

    Attributes
    ----------
    fault : int
        1-based number of the fault it isolates (the actuator for actuator faults).
    F, E, G, M, H, P : ndarray
        Filter matrices; ``P`` is the projection ``X -> X/S*`` (orthonormal rows).
    Pc : ndarray
        Affine input ``P c`` of the filter.
    D : ndarray
        Output-injection gain, ``F = P (A + D C) P^T``.
    poles : ndarray
        Requested eigenvalues of ``F``.
    S : ndarray
        Orthonormal basis of ``S*``.
    """

    fault: int
    F: np.ndarray
    E: np.ndarray
    G: np.ndarray
    M: np.ndarray
    H: np.ndarray
    P: np.ndarray
    Pc: np.ndarray
    D: np.ndarray
    poles: np.ndarray
    S: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def order(self):
        return self.F.shape[0]

    def as_dict(self):
        def mat(a):
            a = np.asarray(a)
            if np.iscomplexobj(a):
                return [[z.real, z.imag] for z in a.ravel()]
            return a.tolist()
        return {"actuator": self.fault, "F": mat(self.F), "E": mat(self.E), "G": mat(self.G),
                "M": mat(self.M), "H": mat(self.H), "P": mat(self.P), "Pc": mat(self.Pc),
                "D": mat(self.D), "S": mat(self.S),
                "poles": [p.real if abs(p.imag) == 0 else [p.real, p.imag] for p in np.asarray(self.poles, complex)],
                "info": self.info}


def default_poles(model, order):
    """Default poles: "about twice as fast" as the model (docs/theory.md §3).

    For the robot with ``C = I`` (order 4) this gives ``2 a2, -2 b2, -100, -120``;
    other orders take as many of ``2 a2, -2 b2, -100, -120, -140, ...`` as needed.
    """
    k = model.params.coefficients() if model.params is not None else None
    base = [2.0 * k.a2, -2.0 * k.b2] if k is not None else []
    extra = [-100.0 - 20.0 * j for j in range(order)]
    return np.array((base + extra)[:order])


#: Pole placements already computed: the exact bytes of ``(A0, M, poles)`` -> the gain ``K``.  A placement is a
#: pure function of those, so a hit gives what placing again would, bit for bit; the Diagnoser FMU ships the
#: placements of its default designs (``resources/placements.json``, :func:`placement_record`) and so designs
#: them without importing scipy.signal (about 1 s).
_PLACEMENTS = {}
_RECORDING = []
#: The folder of the placements kept between processes (:func:`use_placement_cache`); None: this process only.
_PLACEMENT_DIR = None


def use_placement_cache(folder=None):
    """Keep pole placements (and zero-order-hold discretisations, :func:`zoh`) between processes, one small JSON
    file per placement in ``folder`` (default ``~/.cache/fdi/placements``, see :func:`fdi._cache.cache_dir`;
    ``folder=False`` turns it off again).

    A placement is a pure function of the exact bytes of its inputs, so a file gives what placing again would,
    bit for bit, and a process that finds all it needs there never imports scipy.signal (1-2 s of start-up
    per process: every ``fdi`` command and campaign worker that designs), nor scipy.linalg for a discretisation.  The ``fdi`` command turns it on;
    a library user chooses.  A file that cannot be read, or does not hold a finite gain of the expected
    shape, is ignored (and written again); a folder that cannot be written to costs only the saving.  The
    placed eigenvalues are checked against the request whatever the gain's source."""
    global _PLACEMENT_DIR
    if folder is False:
        _PLACEMENT_DIR = None
        return None
    _PLACEMENT_DIR = Path(folder) if folder is not None else cache_dir("placements")
    return _PLACEMENT_DIR


def placement_cache():
    """The folder :func:`use_placement_cache` keeps placements in, or None."""
    return _PLACEMENT_DIR


def _stored_placement(key, shape):
    if _PLACEMENT_DIR is None:
        return None
    try:
        with open(_PLACEMENT_DIR / f"{key}.json", encoding="utf-8") as f:
            entry = json.load(f)
        K = np.array(entry["K"], dtype=float)
    except (OSError, ValueError, TypeError, KeyError):
        return None
    return K if entry.get("key") == key and K.shape == shape and np.all(np.isfinite(K)) else None


def _store_placement(key, K):
    if _PLACEMENT_DIR is None:
        return
    try:
        _PLACEMENT_DIR.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=_PLACEMENT_DIR, prefix=f".{key}.", suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({"key": key, "K": K.tolist()}, f)
        os.replace(tmp, _PLACEMENT_DIR / f"{key}.json")  # whole or not at all, whoever else writes it
    except OSError:
        pass


def _placement_key(A0, Mm, poles):
    parts = []
    for a in (A0, Mm, poles):
        a = np.ascontiguousarray(a)
        parts += [a.dtype.str.encode(), repr(a.shape).encode(), a.tobytes()]
    return hashlib.sha256(b"\0".join(parts)).hexdigest()


@contextmanager
def placement_record():
    """Collect the pole placements computed or reused inside the block: yields a list that fills with entries
    ``{"key", "K"}`` for :func:`add_placements` (``K`` as nested lists of floats; JSON keeps them exactly)."""
    out = []
    _RECORDING.append(out)
    try:
        yield out
    finally:
        _RECORDING.remove(out)


def add_placements(entries):
    """Make the placements of :func:`placement_record` known (what an FMU reads from its resources)."""
    for e in entries:
        _PLACEMENTS[str(e["key"])] = np.array(e["K"], dtype=float)


def _kept(key, shape, compute):
    """The array ``compute()`` gives for ``key`` (a digest of its inputs' exact bytes): the one this process
    already has, else the one kept on disk (:func:`use_placement_cache`), else computed, kept and stored; recorded
    by every open :func:`placement_record`."""
    K = _PLACEMENTS.get(key)
    if K is None:
        K = _stored_placement(key, shape)
        if K is not None:
            _PLACEMENTS[key] = K
    if K is None:
        _PLACEMENTS[key] = K = np.array(compute(), dtype=float)
        _store_placement(key, K)
    for rec in _RECORDING:
        rec.append({"key": key, "K": K.tolist()})
    return K


def _place(A0, Mm, poles, fault):
    """``D1`` with ``eig(A0 + D1 M) = poles`` (dual of state-feedback placement).

    SciPy's Tits-Yang placement (``scipy.signal.place_poles(method="YT")``), which is what
    python-control's ``place`` wraps: the same gain, without python-control's import (and the
    plotting stack it brings) in the Diagnoser FMU.  Each placement is remembered (``_PLACEMENTS``).
    """
    At = np.asarray(A0.T, dtype=float)
    Mt = np.asarray(Mm.T, dtype=float)
    p = np.atleast_1d(np.squeeze(np.asarray(poles)))

    def place():
        from scipy.signal import place_poles  # lazy: scipy.signal costs ~1 s to import; only a new placement needs it
        try:
            with warnings.catch_warnings():
                # scipy's YT iteration warns when it stops short of its robustness goal; the placed
                # eigenvalues are checked against the request by the caller, which is what matters here
                warnings.filterwarnings("ignore", message="Convergence was not reached")
                return place_poles(At, Mt, p, method="YT").gain_matrix
        except Exception as exc:  # scipy raises ValueError and others
            raise DesignError(f"fault {fault}: pole placement failed for poles {np.round(poles, 6).tolist()}: "
                              f"{exc}", fault, "placement") from exc

    K = _kept(_placement_key(At, Mt, p), (Mt.shape[1], At.shape[0]), place)
    return -np.asarray(K).T


def design_generator(model, fault, signatures=None, poles=None, atol=None, analysis=None):
    """Synthesise the residual generator for one fault.

    Parameters
    ----------
    model : LinearModel
    fault : int
        1-based number of the fault to isolate.
    signatures : list of array_like, optional
        Fault signatures (columns of ``B`` by default).
    poles : array_like, optional
        Eigenvalues of ``F`` (``n - dim S*`` of them); :func:`default_poles` by default.
    atol : float, optional
        Rank tolerance for the subspace computations.
    analysis : IsolabilityReport, optional
        A report already computed for the same model and signatures.

    Returns
    -------
    ResidualGenerator

    Raises
    ------
    IsolabilityError
        The signatures are dependent or ``S* ∩ Im L_i != 0``.
    DesignError
        ``(M, A0)`` is unobservable, ``D0`` does not exist, or placement fails.
    """
    Ls = _check_signatures(model, signatures)
    if not 1 <= int(fault) <= len(Ls):
        raise DimensionError(f"fault must be between 1 and {len(Ls)}; got {fault}")
    i = int(fault) - 1
    rep = analysis or analyze_isolability(model, Ls, atol)
    if not rep.independent:
        raise IsolabilityError(f"fault {fault}: no residual generator exists: " + rep.problems()[0],
                               fault, "rank")
    fa = rep.faults[i]
    if not fa.isolable:
        raise IsolabilityError(f"fault {fault}: no residual generator exists: {fa.reason}", fault, "isolability")
    A, B, C, c = model.A, model.B, model.C, model.c
    n = model.n
    S = fa.S.basis
    P = geo.complement(S, n).T                # orthonormal rows, kernel S*
    Pr = P.T                                  # right inverse
    q = P.shape[0]
    # D0: P (A + D0 C) S = 0  <=>  (P D0) (C S) = -P A S
    CS, PAS = C @ S, P @ A @ S
    if S.shape[1]:
        X = -PAS @ np.linalg.pinv(CS)
        err = np.linalg.norm(X @ CS + PAS)
        if err > 1e-8 * max(1.0, np.linalg.norm(A)):
            raise DesignError(f"fault {fault}: no D0 makes S* (A + D0 C)-invariant (residual {err:.3g}); "
                              "S* is not conditioned invariant", fault, "invariance")
    else:
        X = np.zeros((q, C.shape[0]))
    D0 = Pr @ X
    # H: rows spanning the part of Im C orthogonal to C S*, so ker(H C) = S* + ker C
    imC = geo.orth(C, atol)
    CSb = geo.orth(CS, atol) if S.shape[1] else np.zeros((C.shape[0], 0))
    Hb = geo.intersection(imC, geo.complement(CSb, C.shape[0], atol), atol) if CSb.shape[1] else imC
    H = Hb.T
    Mm = H @ C @ Pr
    A0 = P @ (A + D0 @ C) @ Pr
    # observability of (M, A0)
    unobs = geo.unobservable_subspace(A0, Mm, atol)
    if unobs.shape[1]:
        raise DesignError(f"fault {fault}: (M, A0) is not observable: unobservable subspace of dimension "
                          f"{unobs.shape[1]} of {q}; the poles cannot all be placed", fault, "observability")
    poles = default_poles(model, q) if poles is None else np.asarray(poles).ravel()
    if not np.iscomplexobj(poles):
        poles = poles.astype(float)
    if poles.size != q:
        raise DesignError(f"fault {fault}: {poles.size} poles given, expected {q} (the order of X/S*)",
                          fault, "placement")
    if not np.all(np.isfinite(poles)):
        raise DesignError(f"fault {fault}: poles must be finite; got {poles.tolist()}", fault, "placement")
    if np.iscomplexobj(poles):
        if not np.allclose(np.sort_complex(poles), np.sort_complex(poles.conj())):
            raise DesignError(f"fault {fault}: complex poles must come in conjugate pairs; got {poles.tolist()}",
                              fault, "placement")
        if np.all(poles.imag == 0):
            poles = poles.real
    unstable = [v for v in poles.tolist() if np.real(v) >= 0]
    if unstable:
        raise DesignError(f"fault {fault}: poles {unstable} are not in the open left half-plane; the residual "
                          "generator must be stable (its error obeys edot = F e), so every pole needs a negative "
                          "real part", fault, "placement")
    D1 = _place(A0, Mm, poles, fault) if Mm.shape[0] else np.zeros((q, 0))
    D = D0 + Pr @ D1 @ H
    F = P @ (A + D @ C) @ Pr
    E = P @ D
    G = P @ B
    eig = np.linalg.eigvals(F)
    place_err = _match_error(eig, poles)
    if place_err > 1e-6 * max(1.0, np.max(np.abs(poles))):
        raise DesignError(f"fault {fault}: placed eigenvalues {np.round(eig, 6).tolist()} miss the requested "
                          f"{np.round(poles, 6).tolist()} by {place_err:.3g}", fault, "placement")
    proj = [float(np.linalg.norm(P @ L)) for L in Ls]
    info = {"dim_W": geo.dim(fa.W.basis), "dim_S": geo.dim(S), "order": q,
            "W_steps": fa.W.steps, "S_steps": fa.S.steps,
            "projected_signature_norms": proj, "distance_from_S": fa.gap,
            "gain_norm": float(np.linalg.norm(D, 2)), "cond_F_eigvecs": float(np.linalg.cond(np.linalg.eig(F)[1])),
            "placement_error": place_err}
    if info["cond_F_eigvecs"] > 1e8:
        warnings.warn(f"fault {fault}: F is ill-conditioned (eigenvector condition {info['cond_F_eigvecs']:.3g}); "
                      "consider other poles", RuntimeWarning, stacklevel=2)
    return ResidualGenerator(fault=fault, F=F, E=E, G=G, M=Mm, H=H, P=P, Pc=P @ c, D=D,
                             poles=np.asarray(poles), S=S, info=info)


def _match_error(eig, poles):
    """Largest distance between two multisets of eigenvalues after greedy matching."""
    left = list(np.asarray(poles, complex))
    worst = 0.0
    for z in np.asarray(eig, complex):
        d = [abs(z - p) for p in left]
        k = int(np.argmin(d))
        worst = max(worst, d[k])
        left.pop(k)
    return worst


@dataclass
class DiagnoserDesign:
    """A bank of residual generators for one linear model.

    Attributes
    ----------
    model : LinearModel
    generators : list of ResidualGenerator
    analysis : IsolabilityReport
    """

    model: LinearModel
    generators: list
    analysis: IsolabilityReport

    @property
    def structure_matrix(self):
        """``S[i, j] = ||P_i L_j||``: row i is generator i, column j fault j."""
        return np.array([g.info["projected_signature_norms"] for g in self.generators])

    @property
    def structure(self):
        """Boolean structure matrix: generator i responds to fault j."""
        S = self.structure_matrix
        return S > DECOUPLING_RTOL * max(1.0, S.max())

    def discretize(self, h):
        """Exact ZOH discretisation of every generator at sample time ``h``."""
        return [discretize(g, h) for g in self.generators]

    def as_dict(self):
        """The design export of docs/theory.md §6 (plain lists, JSON-ready)."""
        m = self.model
        out = {"A": m.A.tolist(), "B": m.B.tolist(), "C": m.C.tolist(), "c": m.c.tolist(),
               "x0": None if m.x0 is None else m.x0.tolist(),
               "u0": None if m.u0 is None else m.u0.tolist(),
               "operating_point": None if m.point is None else m.point.as_dict(),
               "params": None if m.params is None else m.params.as_dict(),
               "structure_matrix": self.structure_matrix.tolist(),
               "generators": [g.as_dict() for g in self.generators]}
        return out

    def export(self, h=None):
        """The design file (``fdi design --json``): :meth:`as_dict` with ``"scheme": "fixed"`` and, for a sample
        time ``h``, the exact ZOH of every generator (``discrete``: ``Ad``, ``Bd`` on ``[y; u; 1]``)."""
        out = {"scheme": "fixed", **self.as_dict()}
        if h is not None:
            out["discrete"] = discrete_export(self.discretize(h), "y (p), u (3), 1")
        return out

    def __str__(self):
        return format_design(self)


def discrete_export(generators, input_order):
    """The ``discrete`` section of a design file: one entry per discretised generator."""
    return [{"actuator": g.fault, "h": g.h, "Ad": g.Ad.tolist(), "Bd": g.Bd.tolist(), "M": g.M.tolist(),
             "H": g.H.tolist(), "P": g.P.tolist(), "input_order": input_order} for g in generators]


def design_bank(model, signatures=None, poles=None, atol=None):
    """Design one residual generator per fault.

    Parameters
    ----------
    model : LinearModel
    signatures : list of array_like, optional
        Fault signatures (columns of ``B`` by default).
    poles : array_like or list of array_like, optional
        One pole list for every generator, or one list per generator.

    Returns
    -------
    DiagnoserDesign

    Raises
    ------
    IsolabilityError
        Names the first fault that cannot be isolated and why, after checking all.
    """
    Ls = _check_signatures(model, signatures)
    rep = analyze_isolability(model, Ls, atol)
    if not rep.isolable:
        first = next((f.fault for f in rep.faults if not f.isolable), None)
        raise IsolabilityError("no residual-generator bank exists: " + "; ".join(rep.problems()),
                               first, "rank" if not rep.independent else "isolability")
    if poles is None or all(np.isscalar(p) for p in poles):
        per = [poles] * len(Ls)
    else:
        per = list(poles)
        if len(per) != len(Ls):
            raise DesignError(f"poles: {len(per)} pole lists given for {len(Ls)} generators; give one list for "
                              "all or one per generator", None, "placement")
    gens = [design_generator(model, i + 1, Ls, per[i], atol, rep) for i in range(len(Ls))]
    return DiagnoserDesign(model, gens, rep)


def design(point=None, params=None, C=None, poles=None, atol=None):
    """Linearize the robot at ``point`` and design the bank for its three actuators.

    Examples
    --------
    >>> d = design()
    >>> [round(g.info["distance_from_S"], 6) for g in d.generators]
    [7.906002, 7.906002, 7.906002]
    """
    return design_bank(linearize(point or OperatingPoint.paper(), params or RobotParams(), C), poles=poles,
                       atol=atol)


@dataclass
class DiscreteGenerator:
    """Exact zero-order-hold discretisation of a generator at sample time ``h``.

    ``w[k+1] = Ad w[k] + Bd [y[k]; u[k]; 1]``, ``r[k] = M w[k] - H y[k]``.
    """

    fault: int
    h: float
    Ad: np.ndarray
    Bd: np.ndarray
    M: np.ndarray
    H: np.ndarray
    P: np.ndarray

    @property
    def order(self):
        return self.Ad.shape[0]


def discretize(gen, h):
    """Discretise a :class:`ResidualGenerator` exactly (matrix exponential of the
    augmented system ``[[F, Bw], [0, 0]]`` with ``Bw = [-E, G, Pc]``)."""
    Ad, Bd = zoh(gen.F, np.hstack([-gen.E, gen.G, gen.Pc.reshape(-1, 1)]), h)
    return DiscreteGenerator(gen.fault, float(h), Ad, Bd, gen.M.copy(), gen.H.copy(), gen.P.copy())


def zoh(F, Bw, h):
    """Exact zero-order-hold discretisation of ``wdot = F w + Bw v`` with ``v`` held over ``[kh, (k+1)h)``.

    Returns ``(Ad, Bd)`` with ``w[k+1] = Ad w[k] + Bd v[k]``: the blocks of the
    matrix exponential of the augmented system ``[[F, Bw], [0, 0]] h``.
    """
    if not (np.isfinite(h) and h > 0):
        raise DimensionError(f"sample time h must be positive and finite; got {h}")
    q, k = F.shape[0], Bw.shape[1]
    Z = np.zeros((q + k, q + k))
    Z[:q, :q] = F
    Z[:q, q:] = Bw

    def exponential():
        from scipy.linalg import expm  # lazy: numpy alone for a design not discretised, or discretised before
        return expm(Z * h)

    # kept like a pole placement (same bytes in, same bytes out): the Diagnoser FMU ships its default designs'
    Phi = _kept("zoh-" + _placement_key(Z, np.array([float(h)]), np.zeros(0)), Z.shape, exponential)
    return Phi[:q, :q].copy(), Phi[:q, q:].copy()


def format_design(d, precision=4):
    """Text report of a design: the linear model, each generator's matrices, poles and the analysis."""
    fmt = {"float_kind": lambda v: f"{v: .{precision}g}"}
    m = d.model

    def block(name, a):
        return f"{name} =\n" + np.array2string(np.atleast_2d(a), formatter=fmt, max_line_width=150)

    out = []
    if m.point is not None:
        out.append(f"Operating point: phi = {m.point.phi} rad, VX = {m.point.vx} m/s, VY = {m.point.vy} m/s, "
                   f"tau* = {np.round(m.u0, 7).tolist()} N m")
    out += [block("A", m.A), block("B", m.B), block("C", m.C), block("c", m.c.reshape(1, -1)), "",
            "Isolability analysis:", str(d.analysis), "",
            "Structure matrix ||P_i L_j|| (row: generator, column: fault):",
            np.array2string(d.structure_matrix, formatter=fmt)]
    for g in d.generators:
        out += ["", f"Residual generator {g.fault} (order {g.order}, blind to the other faults)",
                block("F", g.F), block("E", g.E), block("G", g.G), block("M", g.M), block("H", g.H),
                block("P c", g.Pc.reshape(1, -1)),
                "poles = " + np.array2string(np.sort_complex(np.asarray(g.poles, complex)).real
                                             if np.all(np.imag(g.poles) == 0) else np.asarray(g.poles),
                                             formatter=fmt)]
    return "\n".join(out)
