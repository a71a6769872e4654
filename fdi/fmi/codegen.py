"""The diagnoser as dependency-free C99 code, generated from a design.

The generated library (``fdi_diag.h`` / ``fdi_diag.c``) holds the bank's
discretised matrices as constants and steps exactly like
:class:`fdi.evaluation.OnlineDiagnoser`: the same arithmetic in the same order
(residual ``M w - H y``, ring-buffer moving average with a running sum, norm,
latch on ``> threshold``, filter advance ``Ad w + Bd [y; u; 1]``), in double
precision, so the two agree to rounding (residual norms to about 1e-12
relative, flags at the same samples).  It allocates nothing and calls nothing
but ``sqrt``.

Either scheme of :class:`fdi.simulation.Scenario` can be generated
(:attr:`NativeSpec.kind`): ``"fixed"``, the bank designed at an operating point
(above), or ``"body-frame"``, the decoupled bank of :mod:`fdi.decoupling`
(:class:`fdi.decoupling.MovingOnlineDiagnoser`): every sample the code maps
``y`` to ``z`` (``VX, VY`` replaced by ``Rot(-phi) [VX, VY]``, with ``cos`` and
``sin`` of libm) and the known input ``n``, then ``r = M w - H z`` and
``w <- Ad w + Bd [z; u; n]``; the filters start at ``P T(x0)``.  That code
calls ``sqrt``, ``cos`` and ``sin``, and still allocates nothing.

The native FMU around it is :mod:`fdi.fmi.native`; :mod:`fdi.fmi.replay` steps a
diagnoser FMU on recorded data.

Entry points: :func:`spec_from_design`, :func:`spec_from_options`,
:func:`spec_from_scenario`, :func:`load_design` (a ``fdi design --json`` export)
give a :class:`NativeSpec` (checked by :func:`check_spec`);
:func:`generate_library` / :func:`write_library` emit the C library.
"""

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from string import Template
from xml.sax.saxutils import escape as _escape

import numpy as np

from .. import __version__
from .._checks import _floats, _short, as_matrix, as_vector, finite_scalar
from ..decoupling import SIGNAL_ORDER, BodyFrameGenerator, MovingDesign, MovingOnlineDiagnoser, design_moving_bank
from ..design import DECOUPLING_RTOL, DiscreteGenerator, ResidualGenerator, design_bank, discretize, zoh
from ..evaluation import OnlineDiagnoser, window_samples
from ..exceptions import DesignError, DimensionError, FDIError, IsolabilityError
from ..model import INPUT_NAMES, STATE_NAMES, OperatingPoint, RobotParams, linearize
from ..severity import HORIZON, MAX_HALF_WIDTH, MIN_PRE, MODEL_FLOOR, SEARCH, SETTLE, _stationary, _unit_residual_power
from ..simulation import bank_arrays

__all__ = ["NativeSpec", "CodegenError", "spec_from_design", "spec_from_options", "spec_from_scenario",
           "load_design", "design_meta", "design_spec", "check_spec", "generate_library", "write_library",
           "design_comment", "NATIVE_MODEL_NAME",
           "TEMPLATE_DIR", "template_dir", "FMU_PREFIX", "PARAM_NAMES", "KINDS", "c_literal", "escape"]

#: Largest moving-average window of the generated C, in samples (its ring buffer is static storage:
#: 10^6 samples of a 4-vector for three generators is 96 MB).
MAX_WINDOW_SAMPLES = 1_000_000

#: Model name (and model identifier) of the native diagnoser FMU.
NATIVE_MODEL_NAME = "DiagnoserNative"

#: The C templates: the library (``diagnoser.h.in``, ``diagnoser.c.in``) and the native FMU's
#: hooks over the FMI layer of the native FMUs (``fdi_diag_fmu.h``, :mod:`fdi.fmi.native_fmi`), in ``fmu_src/native/``
#: of the source checkout (see :func:`template_dir`).
TEMPLATE_DIR = Path(__file__).resolve().parents[2] / "fmu_src" / "native"
_TEMPLATES = ("diagnoser.h.in", "diagnoser.c.in", "fdi_diag_fmu.h")


def template_dir():
    """The folder of the C templates: ``native/`` in the FMU sources (``$FDI_FMU_SRC`` or ``fmu_src/``).

    Raises
    ------
    CodegenError
        The templates are not there (fdi installed without its source checkout).
    """
    for cand in (os.environ.get("FDI_FMU_SRC"), TEMPLATE_DIR.parent):
        if cand and all((Path(cand) / "native" / t).is_file() for t in _TEMPLATES):
            return Path(cand) / "native"
    raise CodegenError(f"the C templates ({', '.join(_TEMPLATES)}) are not in {TEMPLATE_DIR}; run fdi from its "
                       "source checkout (scripts/setup_venv.sh installs it editable) or set FDI_FMU_SRC to its "
                       "fmu_src folder")

#: Prefix of the library's files and symbols inside the FMU (the wrapper is written against it).
FMU_PREFIX = "fdi_diag"

#: The Table I parameters, in the order of :class:`fdi.model.RobotParams`.
PARAM_NAMES = ("Rw", "M", "R", "Io", "IQ", "beta", "K")

#: The kinds of bank the code is generated for: the scheme ``"fixed"`` and the scheme ``"decoupled"``
#: (``"body-frame"``, the ``kind`` of :meth:`fdi.decoupling.MovingDesign.as_dict`).
KINDS = {"fixed": "fixed", "body-frame": "decoupled"}


class CodegenError(FDIError, RuntimeError):
    """Generating or compiling the native code failed."""


@dataclass
class NativeSpec:
    """Everything the native code is generated from.

    Attributes
    ----------
    generators : list of fdi.design.DiscreteGenerator
        The discretised bank (one sample time).
    window : float
        Moving-average window [s].
    threshold : float
        Threshold on ``||rbar_i||`` (the default of the generated code).
    x0 : ndarray
        Initial state estimate; the filters start at ``w_i = P_i x0``.
    point : dict or None
        Operating point (``phi``, ``vx``, ``vy``, ``tau``: None for equilibrium torques).
    u0 : list or None
        Torques at the operating point.
    params : dict or None
        Robot parameters the design was made with (Table I names).
    poles : list of list
        Requested poles of each generator.
    B : ndarray or None
        Input matrix of the linear model; its columns are the fault signatures
        (checked for isolability).
    source : str
        Where the design came from (for the comment block).
    kind : {"fixed", "body-frame"}
        ``"fixed"``: ``Bd`` multiplies ``[y; u; 1]``; ``"body-frame"`` (the
        decoupled scheme): ``Bd`` multiplies ``[z; u; n]`` and ``H`` multiplies
        ``z``, computed from ``y`` with ``signals`` and ``coef``.
    signals : ndarray of int64 or None
        Body-frame only: the signal map (positions in ``y`` of
        :data:`fdi.decoupling.SIGNAL_ORDER`, -1 for X or Y not measured).
    coef : ndarray or None
        Body-frame only: ``(a1, a2, a4, b1, b2)`` of the design model (the code
        uses ``a4 - 1``).
    """

    generators: list
    window: float
    threshold: float
    x0: np.ndarray
    point: dict = None
    u0: list = None
    params: dict = None
    poles: list = field(default_factory=list)
    B: np.ndarray = None
    source: str = "fdi.design.design_bank"
    kind: str = "fixed"
    signals: np.ndarray = None
    coef: np.ndarray = None

    @property
    def body_frame(self):
        """True for the decoupled (body-frame) bank."""
        return self.kind == "body-frame"

    @property
    def scheme(self):
        """The scheme of :class:`fdi.simulation.Scenario`: ``"fixed"`` or ``"decoupled"``."""
        return KINDS[self.kind]

    @property
    def nk(self):
        """Entries of the known input after ``u`` in the filters' input: 1 (fixed) or 6 (``n``, body-frame)."""
        return 6 if self.body_frame else 1

    @property
    def h(self):
        return self.generators[0].h

    @property
    def nw(self):
        return window_samples(self.window, self.h)

    @property
    def ng(self):
        return len(self.generators)

    @property
    def ny(self):
        return self.generators[0].H.shape[1]

    @property
    def nx(self):
        return self.generators[0].P.shape[1]

    @property
    def nu(self):
        return self.generators[0].Bd.shape[1] - self.ny - self.nk

    def input_names(self):
        """Names of ``[y; u]``: the state names when every state is measured, else ``y1..``."""
        ys = list(STATE_NAMES) if self.ny == len(STATE_NAMES) and self.nx == len(STATE_NAMES) else \
            [f"y{j + 1}" for j in range(self.ny)]
        us = list(INPUT_NAMES) if self.nu == 3 else [f"u{j + 1}" for j in range(self.nu)]
        return ys + us

    def diagnoser(self):
        """The reference :class:`fdi.evaluation.OnlineDiagnoser` for this spec
        (:class:`fdi.decoupling.MovingOnlineDiagnoser` for the body-frame bank)."""
        if self.body_frame:
            gens = [g if isinstance(g, BodyFrameGenerator) else
                    BodyFrameGenerator(g.fault, g.h, g.Ad, g.Bd, g.M, g.H, g.P, self.signals.copy(), self.coef.copy())
                    for g in self.generators]
            return MovingOnlineDiagnoser(gens, self.window, self.threshold, self.x0)
        return OnlineDiagnoser(self.generators, self.window, self.threshold, self.x0)


# --------------------------------------------------------------------------- checks

def _finite_matrix(where, name, a, shape):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape != shape:
        raise DimensionError(f"{where}: {name} has shape {a.shape}; expected {shape}")
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        i, j = bad[0]
        raise DesignError(f"{where}: {name}[{i}, {j}] = {a[i, j]} is not finite; expected finite numbers "
                          f"({len(bad)} non-finite entries)", condition="finite")
    return a


def check_spec(spec):
    """Refuse a spec the native code cannot be generated from, naming the reason.

    Checks every matrix's shape and finiteness, one sample time, ``x0``, the
    window and threshold, the stability of each filter (``max |eig Ad| < 1``)
    and, when ``B`` is known, isolability: generator ``i`` must see fault ``i``
    (``||P_i L_i|| > 0``) and be blind to every other (``P_i L_j = 0``).

    Raises
    ------
    DimensionError, DesignError, IsolabilityError
    """
    gens = list(spec.generators)
    if not gens:
        raise DimensionError("the design has no generators; expected one per fault")
    if spec.kind not in KINDS:
        raise DesignError(f"design kind {spec.kind!r} is not known; expected one of {', '.join(KINDS)}",
                          condition="kind")
    g0 = gens[0]
    h = float(g0.h)
    if not (np.isfinite(h) and h > 0):
        raise DesignError(f"sample time h = {h} must be positive and finite", condition="finite")
    ny = np.asarray(g0.H).shape[1] if np.ndim(g0.H) == 2 else -1
    nx = np.asarray(g0.P).shape[1] if np.ndim(g0.P) == 2 else -1
    nz = np.asarray(g0.Bd).shape[1] if np.ndim(g0.Bd) == 2 else -1
    if ny < 1 or nx < 1 or nz < ny + 1 + spec.nk:
        raise DimensionError(f"generator 1: H, P and Bd must be matrices with at least one output, one state "
                             f"and one input; got H {np.shape(g0.H)}, P {np.shape(g0.P)}, Bd {np.shape(g0.Bd)}")
    if spec.body_frame:
        _check_body_frame(spec, ny, nx, nz)
    for i, g in enumerate(gens):
        where = f"generator {i + 1}"
        if abs(float(g.h) - h) > 1e-12 * h:
            raise DimensionError(f"{where}: sample time {g.h} differs from generator 1's {h}; expected one")
        q = np.shape(g.Ad)[0] if np.ndim(g.Ad) == 2 else 0
        if q < 1:
            raise DimensionError(f"{where}: Ad has shape {np.shape(g.Ad)}; expected a square matrix")
        r = np.shape(g.M)[0] if np.ndim(g.M) == 2 else 0
        g.Ad = _finite_matrix(where, "Ad", g.Ad, (q, q))
        g.Bd = _finite_matrix(where, "Bd", g.Bd, (q, nz))
        g.M = _finite_matrix(where, "M", g.M, (r, q))
        g.H = _finite_matrix(where, "H", g.H, (r, ny))
        g.P = _finite_matrix(where, "P", g.P, (q, nx))
        if r < 1:
            raise DimensionError(f"{where}: M has no rows; expected a residual of at least one component")
        rho = float(np.max(np.abs(np.linalg.eigvals(g.Ad))))
        if not rho < 1.0:
            raise DesignError(f"{where}: the discrete filter is unstable (spectral radius of Ad {rho:.6g}, "
                              "expected < 1); the poles must have negative real parts", condition="stability")
    x0 = np.asarray(spec.x0, dtype=float).ravel()
    if x0.size != nx:
        raise DimensionError(f"x0 has the wrong length; expected {nx} (the columns of P) instead of {x0.size}")
    if not np.all(np.isfinite(x0)):
        raise DesignError(f"x0 has non-finite entries: {x0.tolist()}", condition="finite")
    spec.x0 = x0
    thr = float(spec.threshold)
    if not (np.isfinite(thr) and thr > 0):
        raise DesignError(f"threshold must be a positive finite number; got {spec.threshold}", condition="threshold")
    nw = window_samples(spec.window, h)
    ring = nw * max(np.shape(g.M)[0] for g in spec.generators) * len(spec.generators) * 8
    if nw > MAX_WINDOW_SAMPLES:
        raise DesignError(f"moving-average window {spec.window} s at h = {h} s is {nw:,} samples, a ring buffer of "
                          f"{ring:,} bytes in the generated C (static storage); expected at most "
                          f"{MAX_WINDOW_SAMPLES:,} samples", condition="window")
    if spec.B is not None:
        B = np.asarray(spec.B, dtype=float)
        if B.ndim != 2 or B.shape[0] != nx:
            raise DimensionError(f"B has shape {B.shape}; expected {nx} rows (the columns of P)")
        if not np.all(np.isfinite(B)):
            raise DesignError("B has non-finite entries; expected finite numbers", condition="finite")
        if B.shape[1] < len(gens):
            raise DimensionError(f"B has {B.shape[1]} columns; expected at least one fault signature per "
                                 f"generator ({len(gens)})")
        S = np.array([[np.linalg.norm(g.P @ B[:, j]) for j in range(B.shape[1])] for g in gens])
        tol = DECOUPLING_RTOL * max(1.0, float(S.max()))
        for i in range(len(gens)):
            if S[i, i] <= tol:
                raise IsolabilityError(f"unisolable design: generator {i + 1} is blind to its own fault "
                                       f"(||P_{i + 1} L_{i + 1}|| = {S[i, i]:.3g}, expected > {tol:.3g})",
                                       i + 1, "isolability")
            for j in range(B.shape[1]):
                if j != i and S[i, j] > tol:
                    raise IsolabilityError(f"unisolable design: generator {i + 1} responds to fault {j + 1} "
                                           f"(||P_{i + 1} L_{j + 1}|| = {S[i, j]:.3g}, expected 0, below "
                                           f"{tol:.3g}); it cannot tell fault {i + 1} from fault {j + 1}",
                                           i + 1, "isolability")
    return spec


# ------------------------------------------------------------------- constructors

def _check_body_frame(spec, ny, nx, nz):
    """The body-frame parts of a spec: the signal map, the coefficients, the sizes they imply."""
    where = "body-frame design"
    given = None if spec.signals is None else np.asarray(spec.signals).tolist()
    sig = np.asarray(spec.signals if spec.signals is not None else [], dtype=float).ravel()
    if sig.size != len(SIGNAL_ORDER) or not np.all(np.isfinite(sig)) or np.any(sig != np.round(sig)):
        raise DimensionError(f"{where}: signal map {given} must be the {len(SIGNAL_ORDER)} positions in y of "
                             f"{', '.join(SIGNAL_ORDER)}")
    sig = sig.astype(np.int64)
    used = sig[sig >= 0]
    if np.any(sig[:4] < 0) or np.any(sig < -1) or np.any(sig >= ny) or np.unique(used).size != used.size:
        raise DimensionError(f"{where}: signal map {sig.tolist()} must give distinct positions 0..{ny - 1} in y of "
                             f"{', '.join(SIGNAL_ORDER)} (-1 for X or Y when not measured)")
    spec.signals = sig
    coef = np.asarray(spec.coef if spec.coef is not None else [], dtype=float).ravel()
    if coef.size != 5 or not np.all(np.isfinite(coef)):
        raise DesignError(f"{where}: coef must be the five finite coefficients (a1, a2, a4, b1, b2); got "
                          f"{coef.tolist()}", condition="finite")
    spec.coef = coef
    if nx != 6:
        raise DimensionError(f"{where}: P has {nx} columns; expected 6 (the body-frame state z = T(x))")
    if nz != ny + 3 + 6:
        raise DimensionError(f"{where}: Bd has {nz} columns; expected {ny + 9} ([z (p); u (3); n (6)])")


def spec_from_design(design, h=1e-3, window=0.1, threshold=8e-4, x0=None, source="fdi.design.design_bank"):
    """A checked :class:`NativeSpec` from a :class:`fdi.design.DiagnoserDesign` or a body-frame
    :class:`fdi.decoupling.MovingDesign` (the decoupled scheme).

    Parameters
    ----------
    design : DiagnoserDesign or MovingDesign
    h : float
        Sample time [s] the filters are discretised at.
    window : float
        Moving-average window [s].
    threshold : float
        Threshold on ``||rbar_i||``.
    x0 : array_like, optional
        Initial state estimate (default: the operating point's state; for a
        body-frame design, which has none, the paper's initial state).

    Examples
    --------
    >>> from fdi.design import design
    >>> spec = spec_from_design(design(), h=1e-3)
    >>> spec.nw, spec.ng
    (100, 3)
    """
    m = design.model
    body = isinstance(design, MovingDesign)
    x0 = (OperatingPoint.paper().state() if body else m.x0) if x0 is None else x0
    if x0 is None:
        x0 = np.zeros(m.n)
    spec = NativeSpec(generators=design.discretize(h), window=window, threshold=threshold, x0=np.asarray(x0),
                      point=None if m.point is None else m.point.as_dict(),
                      u0=None if m.u0 is None else [float(v) for v in m.u0],
                      params=None if m.params is None else m.params.as_dict(),
                      poles=[np.asarray(g.poles).tolist() for g in design.generators], B=m.B, source=source,
                      kind="body-frame" if body else "fixed",
                      signals=design.signals.copy() if body else None, coef=design.coef.copy() if body else None)
    return check_spec(spec)


def spec_from_options(phi=None, vx=None, vy=None, poles=None, h=1e-3, window=0.1, threshold=8e-4, params=None,
                      C=None, scheme="fixed"):
    """A checked :class:`NativeSpec` for the robot at an operating point, or for the body-frame bank.

    ``scheme="fixed"``: without ``phi``, ``vx`` and ``vy`` the point is the
    paper's (torques ``(-0.05, -0.05, 0.1)``); with any of them, the equilibrium
    torques there (the convention of ``fdi simulate``).  ``scheme="decoupled"``:
    the body-frame bank of :func:`fdi.decoupling.design_moving_bank`, which has no
    operating point (``phi``, ``vx``, ``vy`` are refused), with the paper's
    initial state as ``x0``.  ``C`` selects the measured outputs (every state by
    default).

    Raises
    ------
    IsolabilityError
        No generator bank exists for these measurements (the reason is in the message).
    DesignError
        An unknown scheme, a design point for the decoupled scheme, or (decoupled)
        a measurement without ``phi, VX, VY, Vphi``.
    """
    if scheme not in ("fixed", "decoupled"):
        raise DesignError(f"scheme must be fixed or decoupled; got {scheme!r}", condition="scheme")
    if scheme == "decoupled":
        given = [n for n, v in (("phi", phi), ("vx", vx), ("vy", vy)) if v is not None]
        if given:
            raise DesignError(f"the decoupled (body-frame) scheme holds at every heading and speed and has no design "
                              f"point; {', '.join(given)} = "
                              f"{', '.join(str(v) for v in (phi, vx, vy) if v is not None)} applies to the fixed "
                              "scheme only", condition="scheme")
        d = design_moving_bank(params or RobotParams(), C, poles=poles)
        return spec_from_design(d, h, window, threshold, source="fdi codegen --scheme decoupled")
    if phi is None and vx is None and vy is None:
        point = OperatingPoint.paper()
    else:
        point = OperatingPoint(phi or 0.0, 0.02 if vx is None else vx, vy or 0.0)
    d = design_bank(linearize(point, params or RobotParams(), C), poles=poles)
    return spec_from_design(d, h, window, threshold, source="fdi codegen design options")


def _poles_from_json(p):
    out = []
    for v in p:
        out.append(complex(v[0], v[1]) if isinstance(v, (list, tuple)) else float(v))
    return out


def _floats_named(name, value):
    return _floats(name, value, "a matrix of numbers")


def _entries(data, name, path):
    """``data[name]``: a list of JSON objects (absent: empty), or a one-line error naming the entry."""
    items = data.get(name) or []
    if not isinstance(items, list):
        raise DesignError(f"design file {path}: {name!r} is {type(items).__name__} {_short(items)}; expected a list "
                          "of objects")
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise DesignError(f"design file {path}: {name}[{k}] is {type(item).__name__} {_short(item)}; expected "
                              "an object (one generator's matrices)")
    return items


def _actuator(entry, k, where):
    a = entry.get("actuator", k + 1)
    if isinstance(a, bool) or not isinstance(a, (int, float)) or a != int(a) or not 1 <= a <= 64:
        raise DesignError(f"{where}: actuator {_short(a)} is not a wheel number; expected 1, 2, 3, ...")
    return int(a)


def _body_frame_parts(data, path):
    """Signal map and coefficients of a body-frame design export (:meth:`fdi.decoupling.MovingDesign.as_dict`)."""
    where = f"design file {path}"
    smap = data.get("signal_map")
    if not isinstance(smap, dict) or any(n not in smap for n in SIGNAL_ORDER):
        raise DesignError(f"{where}: kind 'body-frame' without a 'signal_map' naming {', '.join(SIGNAL_ORDER)}; "
                          "expected the export of fdi.decoupling.MovingDesign.as_dict()")
    try:
        signals = np.array([int(smap[n]) for n in SIGNAL_ORDER], dtype=np.int64)
    except (TypeError, ValueError):
        raise DimensionError(f"{where}: signal_map {smap} must give integer positions in y") from None
    params = data.get("params")
    if not isinstance(params, dict):
        raise DesignError(f"{where}: kind 'body-frame' without 'params' (the robot parameters of the design); "
                          "expected the export of fdi.decoupling.MovingDesign.as_dict()")
    try:
        coef = RobotParams(**{n: float(params[n]) for n in PARAM_NAMES}).coefficients().as_array()
    except (KeyError, TypeError, ValueError) as exc:
        raise DesignError(f"{where}: 'params' {params} are not the robot parameters {', '.join(PARAM_NAMES)} ({exc})") \
            from None
    a4m1 = data.get("a4_minus_1")
    if a4m1 is not None and abs(float(a4m1) - (coef[2] - 1.0)) > 1e-12 * max(1.0, abs(coef[2] - 1.0)):
        raise DesignError(f"{where}: a4_minus_1 = {a4m1} does not match its params (a4 - 1 = {coef[2] - 1.0!r}); "
                          "expected one design")
    return signals, coef


def load_design(path, h=None, window=0.1, threshold=8e-4):
    """A checked :class:`NativeSpec` from a design export (``fdi design --json FILE [--step h]``), or from the
    export of a body-frame bank (:meth:`fdi.decoupling.MovingDesign.as_dict`, ``"kind": "body-frame"``).

    The discretised matrices come from the file's ``discrete`` section when it
    has one at the requested sample time (or ``h`` is None); otherwise the
    continuous generators (``F, E, G, Pc``; body-frame: ``F, E, G, P``) are
    discretised at ``h``.

    Raises
    ------
    DesignError, DimensionError, IsolabilityError
        The file is not a design export, or its design cannot be used (see :func:`check_spec`).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except RecursionError:
        raise DesignError(f"design file {path}: nested too deeply to be a design; expected the export of "
                          "`fdi design --json`") from None
    except (OSError, ValueError) as exc:
        raise DesignError(f"design file {path}: cannot be read as JSON ({exc}); expected the export of "
                          "`fdi design --json`") from None
    if not isinstance(data, dict) or not isinstance(data.get("generators"), list) or not data["generators"]:
        raise DesignError(f"design file {path}: no 'generators' list; expected the export of `fdi design --json`")
    if "B" not in data:
        raise DesignError(f"design file {path}: no 'B' (the fault signatures); expected the export of "
                          "`fdi design --json`")
    kind = data.get("kind", "fixed")
    if not isinstance(kind, str) or kind not in KINDS:
        raise DesignError(f"design file {path}: kind {kind!r} is not known; expected one of {', '.join(KINDS)} "
                          "(the export of `fdi design --json` or of fdi.decoupling.MovingDesign.as_dict())",
                          condition="kind")
    body = kind == "body-frame"
    signals, coef = _body_frame_parts(data, path) if body else (None, None)
    gens = _entries(data, "generators", path)
    disc = {}
    for k, d in enumerate(_entries(data, "discrete", path)):
        disc[_actuator(d, k, f"design file {path}: discrete[{k}]")] = d
        finite_scalar(f"design file {path}: discrete[{k}] h", d.get("h"), low=0.0, low_open=True, error=DesignError)
    use_disc = bool(disc) and (h is None or all(abs(float(d["h"]) - float(h)) <= 1e-12 * float(h)
                                                for d in disc.values()))
    if not use_disc and h is None:
        raise DesignError(f"design file {path}: no 'discrete' section; give the sample time (--step) or export "
                          "with `fdi design --json FILE --step h`")
    out = []
    for k, g in enumerate(gens):
        act = _actuator(g, k, f"design file {path}: generators[{k}]")
        where = f"design file {path}: generator {act}"

        def field(entry, name, of=where, check=None):
            """``entry[name]`` as numbers (``check``: as_matrix/as_vector's shape and finiteness checks; else
            check_spec checks them, naming the entry that is not finite)."""
            if name not in entry:
                raise DesignError(f"{of}: no {name!r}; expected the export of `fdi design --json`")
            return (check or _floats_named)(f"{of} {name}", entry[name])

        mats = {n: field(g, n) for n in ("M", "H", "P")}
        if use_disc:
            if act not in disc:
                raise DesignError(f"{where}: no entry in 'discrete'")
            d = disc[act]
            out.append(DiscreteGenerator(act, float(d["h"]), field(d, "Ad", f"{where} discrete"),
                                         field(d, "Bd", f"{where} discrete"), mats["M"], mats["H"], mats["P"]))
            continue
        F, E, G = (field(g, n, check=as_matrix) for n in ("F", "E", "G"))
        mats["P"] = field(g, "P", check=as_matrix)
        if body:
            q = F.shape[0]
            for n, a, cols in (("E", E, mats["H"].shape[1]), ("G", G, 3), ("P", mats["P"], 6)):
                if a.shape != (q, cols):
                    raise DimensionError(f"{where}: {n} has shape {a.shape}; expected {(q, cols)}")
            Ad, Bd = zoh(F, np.hstack([-E, G, mats["P"]]), float(h))
            out.append(DiscreteGenerator(act, float(h), Ad, Bd, mats["M"], mats["H"], mats["P"]))
            continue
        Pc = field(g, "Pc", check=as_vector) if "Pc" in g else np.zeros(F.shape[0])
        try:
            rg = ResidualGenerator(act, F, E, G, mats["M"], mats["H"], mats["P"], Pc, np.zeros((0, 0)),
                                   np.array(_poles_from_json(g.get("poles", []))), np.zeros((0, 0)))
            out.append(discretize(rg, float(h)))
        except ValueError as exc:  # shapes that do not fit together (numpy's words, named here)
            if isinstance(exc, FDIError):
                raise
            raise DimensionError(f"{where}: F, E, G, Pc do not fit together ({exc})") from None
    x0 = data.get("x0")
    nx = np.shape(out[0].P)[1] if np.ndim(out[0].P) == 2 else 0
    if x0 is None:
        x0 = OperatingPoint.paper().state() if body and nx == 6 else np.zeros(nx)
    x0 = as_vector(f"design file {path}: x0", x0)
    poles = []
    for g in gens:
        try:
            poles.append(_poles_from_json(g.get("poles", [])))
        except (TypeError, ValueError, IndexError):
            raise DesignError(f"design file {path}: generator poles {_short(g.get('poles'))} are not numbers or "
                              "[real, imaginary] pairs") from None
    spec = NativeSpec(generators=out, window=window, threshold=threshold, x0=x0,
                      point=data.get("operating_point"), u0=data.get("u0"), params=data.get("params"),
                      poles=poles, B=_floats_named(f"design file {path}: B", data["B"]),
                      source=f"design file {path.name}", kind=kind, signals=signals, coef=coef)
    try:
        return check_spec(spec)
    except DesignError as exc:  # the file named in front of what check_spec found
        raise type(exc)(f"design file {path}: {exc}", exc.fault, exc.condition) from None
    except DimensionError as exc:
        raise DimensionError(f"design file {path}: {exc}") from None


def design_meta(path):
    """What a design file says besides its generators: ``threshold`` and ``window`` (``fdi calibrate`` writes them)
    and ``step``, its ``discrete`` section's (the rate its threshold was set for); only the keys it has (none for a
    file that cannot be read: :func:`load_design` then says why)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError):
        return {}
    if not isinstance(data, dict):
        return {}
    out = {k: data[k] for k in ("threshold", "window") if k in data}
    try:
        out["step"] = float(data["discrete"][0]["h"])
    except (KeyError, IndexError, TypeError, ValueError):
        pass
    return out


def design_spec(design=None, h=1e-3, window=None, threshold=None, scheme=None, error=None):
    """The checked :class:`NativeSpec` the data path runs (``fdi diagnose``, ``fdi ros``):
    ``(spec, source)``.

    ``design``: a design export of either scheme, discretised at ``h`` (``scheme``, if given, checked against the
    file's), or None for the default design of ``scheme`` (decoupled: the body-frame bank, which holds while the
    robot moves).  ``window``, ``threshold``: default the file's, else 0.1 s and 8e-4.  Refusals are ``error``
    (default :class:`fdi.exceptions.DesignError`), one line each.
    """
    error = error or DesignError
    meta = design_meta(design) if design is not None else {}
    window = float(meta.get("window", 0.1) if window is None else window)
    threshold = float(meta.get("threshold", 8e-4) if threshold is None else threshold)
    if scheme not in (None, "decoupled", "fixed"):
        raise error(f"scheme must be decoupled or fixed; got {scheme!r}")
    if design is not None:
        spec = load_design(design, h=h, window=window, threshold=threshold)
        source = str(design)
        if scheme is not None and spec.scheme != scheme:
            raise error(f"scheme {scheme} contradicts the design {design}, a {spec.scheme} design; leave the "
                        f"scheme out or give a {scheme} design")
    else:
        scheme = scheme or "decoupled"
        spec = spec_from_options(h=h, window=window, threshold=threshold, scheme=scheme)
        source = ("default design (body frame, Table I)" if scheme == "decoupled"
                  else "default design (paper's point, Table I)")
    if spec.ny != 6:
        raise error(f"design {source} measures {spec.ny} outputs; odometry gives the six states (expected a design "
                    "with every state measured)")
    return spec, source


def escape(s):
    """XML-escape text for an attribute value."""
    return _escape(str(s), {'"': "&quot;"})


# ------------------------------------------------------------------ C library

def c_literal(v):
    """A double as a C literal with 17 significant digits (round-trips exactly)."""
    s = format(float(v), ".17g")
    if not any(ch in s for ch in ".en"):
        s += ".0"
    return s


def _c_array(a, indent="    "):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        return "{" + ", ".join(c_literal(v) for v in a) + "}"
    inner = (",\n" + indent).join(_c_array(x, indent + "    ") for x in a)
    return "{\n" + indent + inner + "\n" + indent[:-4] + "}"


def _padded(mats, shape):
    out = np.zeros((len(mats),) + shape)
    for i, m in enumerate(mats):
        out[i, :m.shape[0], :m.shape[1]] = m
    return out


def _fmt_poles(p):
    return "(" + ", ".join(_r(complex(v).real) if complex(v).imag == 0 else str(complex(v)) for v in p) + ")"


def _r(v):
    return repr(float(v))


def design_comment(spec, prefix=" * "):
    """The comment block naming the design the code is generated from (shortest round-trip numbers)."""
    lines = [f"Design: {spec.source}."]
    if spec.body_frame:
        smap = ", ".join(f"{n} = y[{int(i)}]" if i >= 0 else f"{n} not measured"
                         for n, i in zip(SIGNAL_ORDER, spec.signals))
        lines += ["Scheme: decoupled (body-frame bank of fdi.decoupling; holds at every heading and speed).",
                  "  z = y with VX, VY replaced by vb = Rot(-phi) [VX, VY];",
                  "  n = [VX - vb_x, VY - vb_y, 0, -(a4 - 1) Vphi vb_y, (a4 - 1) Vphi vb_x, 0],"
                  f" a4 - 1 = {_r(spec.coef[2] - 1.0)};",
                  f"  signal map: {smap}.",
                  "  r = M w - H z, w <- Ad w + Bd [z; u; n], w(0) = P T(x0)."]
    else:
        lines.append("Scheme: fixed (generators designed at the operating point).")
    if spec.point is not None:
        pt = spec.point
        tau = spec.u0 if spec.u0 is not None else pt.get("tau")
        how = "given" if pt.get("tau") is not None else "equilibrium"
        lines.append(f"Operating point: phi = {_r(pt['phi'])} rad, VX = {_r(pt['vx'])} m/s, VY = {_r(pt['vy'])} m/s,")
        if tau is not None:
            lines.append(f"  torques tau* = ({', '.join(_r(v) for v in tau)}) N m ({how}).")
    if spec.params:
        lines.append("Robot parameters: " + ", ".join(f"{k} = {_r(v)}" for k, v in spec.params.items()) + ".")
    for i, p in enumerate(spec.poles):
        g = spec.generators[i]
        lines.append(f"Generator {i + 1} (actuator {g.fault}): order {g.order}, residual size {g.M.shape[0]}, "
                     f"poles {_fmt_poles(p)} 1/s.")
    lines += [f"Sample time h = {_r(spec.h)} s (exact zero-order-hold discretisation).",
              f"Moving-average window {_r(spec.window)} s = {spec.nw} samples; threshold {_r(spec.threshold)} "
              "on ||rbar_i||.",
              f"Initial state estimate x0 = ({', '.join(_r(v) for v in spec.x0)}).",
              f"Inputs [y; u] = [{', '.join(spec.input_names())}]."]
    if spec.body_frame:
        lines.append("Calls sqrt, cos and sin of libm (link with -lm).")
    return "\n".join((prefix + ln).rstrip() for ln in lines)


def _template(name):
    return Template((template_dir() / name).read_text())


def _coordinates_c(spec, prefix):
    """C of ``coordinates(y, yo, n)`` (what ``H`` and ``Bd`` multiply) and ``initial(x0, v)`` (what ``P``
    multiplies), for the spec's scheme; the arithmetic of :class:`fdi.decoupling.MovingOnlineDiagnoser`
    and :func:`fdi.decoupling.body_state` in the same order."""
    if not spec.body_frame:
        return """/* Fixed scheme: H multiplies y itself, Bd [y; u; 1], P the state x0. */
static void coordinates(const double *y, double *yo, double *n)
{
    int j;
    for (j = 0; j < NY; ++j) {
        yo[j] = y[j];
    }
    n[0] = 1.0;
}

static void initial(const double *x0, double *v)
{
    int j;
    for (j = 0; j < NX; ++j) {
        v[j] = x0[j];
    }
}"""
    i = [int(v) for v in spec.signals]
    return f"""/* Body-frame scheme (fdi.decoupling): z = y with VX, VY replaced by vb = Rot(-phi) [VX, VY], and the
   known input n = [VX - vb_x, VY - vb_y, 0, -(a4 - 1) Vphi vb_y, (a4 - 1) Vphi vb_x, 0].
   Signal map: phi = y[{i[0]}], VX = y[{i[1]}], VY = y[{i[2]}], Vphi = y[{i[3]}]. */
static const double A4M1 = {c_literal(spec.coef[2] - 1.0)};  /* a4 - 1 */

static void coordinates(const double *y, double *yo, double *n)
{{
    int j;
    const double phi = y[{i[0]}], vx = y[{i[1]}], vy = y[{i[2]}], vp = y[{i[3]}];
    const double c = cos(phi), s = sin(phi);
    const double bx = c * vx + s * vy;
    const double by = c * vy - s * vx;
    for (j = 0; j < NY; ++j) {{
        yo[j] = y[j];
    }}
    yo[{i[1]}] = bx;
    yo[{i[2]}] = by;
    n[0] = vx - bx;
    n[1] = vy - by;
    n[2] = 0.0;
    n[3] = -(A4M1 * (vp * by));
    n[4] = A4M1 * (vp * bx);
    n[5] = 0.0;
}}

/* T(x0) = [X, Y, phi, Rot(-phi) [VX, VY], Vphi] of the full initial state. */
static void initial(const double *x0, double *v)
{{
    int j;
    const double c = cos(x0[2]), s = sin(x0[2]);
    for (j = 0; j < NX; ++j) {{
        v[j] = x0[j];
    }}
    v[3] = c * x0[3] + s * x0[4];
    v[4] = c * x0[4] - s * x0[3];
}}"""


def generate_library(spec, prefix="fdi_diag"):
    """The C library for ``spec`` as ``{file name: text}`` (``PREFIX.h``, ``PREFIX.c``).

    Parameters
    ----------
    spec : NativeSpec
    prefix : str
        Prefix of the file names and every exported symbol (a C identifier).
    """
    if not prefix.isidentifier() or not prefix.isascii():
        raise CodegenError(f"prefix {prefix!r} is not a C identifier; expected letters, digits and underscores")
    check_spec(spec)
    gens = spec.generators
    qmax = max(g.order for g in gens)
    rmax = max(g.M.shape[0] for g in gens)
    ny, nu, nx = spec.ny, spec.nu, spec.nx
    names = "{" + ", ".join(json.dumps(n) for n in spec.input_names()) + "}"
    nk = spec.nk
    body = spec.body_frame
    sub = dict(prefix=prefix, PREFIX=prefix.upper(), version=__version__, design_comment=design_comment(spec),
               ng=spec.ng, ny=ny, nu=nu, nx=nx, nk=nk, qmax=qmax, rmax=rmax, nw=spec.nw, h=c_literal(spec.h),
               window=c_literal(spec.window), threshold=c_literal(spec.threshold),
               body_frame=int(body), coordinates=_coordinates_c(spec, prefix),
               scheme="body-frame (decoupled)" if body else "fixed",
               filter_input="[z; u; n]" if body else "[y; u; 1]", h_input="z" if body else "y",
               libm="sqrt, cos and sin" if body else "sqrt",
               Ad=_c_array(_padded([g.Ad for g in gens], (qmax, qmax))),
               Bd=_c_array(_padded([g.Bd for g in gens], (qmax, ny + nu + nk))),
               M=_c_array(_padded([g.M for g in gens], (rmax, qmax))),
               H=_c_array(_padded([g.H for g in gens], (rmax, ny))),
               P=_c_array(_padded([g.P for g in gens], (qmax, nx))),
               x0=_c_array(spec.x0), order="{" + ", ".join(str(g.order) for g in gens) + "}",
               nres="{" + ", ".join(str(g.M.shape[0]) for g in gens) + "}", names=names)
    sub.update(_sizing(spec, qmax))
    return {f"{prefix}.h": _template("diagnoser.h.in").substitute(sub),
            f"{prefix}.c": _template("diagnoser.c.in").substitute(sub)}


#: The sizes of the generated C are fdi.severity.OnlineSeverity's with its defaults: the level and the window ends.
SIZE_LEVEL = 0.95
SIZE_POINTS = 10


def _sizing(spec, qmax):
    """The template values of the fault sizes (fdi.severity): the windows in samples, the constants, and what
    depends on the design only, computed here: each sized generator's stationary covariance under unit output noise
    and the residual power it gives."""
    h = spec.h
    ns = min(spec.ng, spec.nu, 3)
    n_search, n_horizon = round(SEARCH / h), max(1, round(HORIZON / h))
    gens = spec.generators[:ns]
    return dict(ns=ns, n_search=n_search, n_horizon=n_horizon, size_l=2 * n_search + n_horizon + 2,
                points=SIZE_POINTS, level=c_literal(SIZE_LEVEL), search=_r(SEARCH), horizon=_r(HORIZON),
                z=c_literal(NormalDist().inv_cdf(0.5 + SIZE_LEVEL / 2.0)), model_floor=c_literal(MODEL_FLOOR),
                max_half_width=c_literal(MAX_HALF_WIDTH), settle=SETTLE, min_pre=MIN_PRE,
                Pst=_c_array(_padded([_stationary(g.Ad, g.Bd[:, :spec.ny]) for g in gens], (qmax, qmax))),
                upow=_c_array([_unit_residual_power(g) for g in gens]))


def write_library(spec, out, prefix="fdi_diag"):
    """Write the C library into folder ``out``; returns the written paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in generate_library(spec, prefix).items():
        (out / name).write_text(text)
        paths.append(out / name)
    return paths



def spec_from_scenario(scenario):
    """The :class:`NativeSpec` of the diagnoser of a :class:`fdi.simulation.Scenario`: its design point,
    design parameters, measured outputs, poles, sample time, window, threshold and initial state."""
    design = bank_arrays(scenario)[0]
    return spec_from_design(design, scenario.h, scenario.window, scenario.threshold, scenario.initial_state(),
                            source="fdi.simulation.Scenario")


