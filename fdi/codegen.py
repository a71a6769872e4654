"""Native diagnoser: C99 code and an FMI 2.0 co-simulation FMU generated from a design.

The generated library (``fdi_diag.h`` / ``fdi_diag.c``) holds the bank's
discretised matrices as constants and steps exactly like
:class:`fdi.evaluation.OnlineDiagnoser`: the same arithmetic in the same order
(residual ``M w - H y``, ring-buffer moving average with a running sum, norm,
latch on ``> threshold``, filter advance ``Ad w + Bd [y; u; 1]``), in double
precision, so the two agree to rounding (residual norms to about 1e-12
relative, flags at the same samples).  It allocates nothing and calls nothing
but ``sqrt``.

The native FMU (model name ``DiagnoserNative``) wraps that library in an FMI 2.0
co-simulation interface with the variables of the pythonfmu ``Diagnoser``
(SPEC section 6); its binary is compiled with FMPy's CMake tooling and its
sources are shipped in ``sources/``.  No Python is needed to run it.

Entry points: :func:`spec_from_design`, :func:`spec_from_options`,
:func:`load_design` (a ``fdi design --json`` export) give a :class:`NativeSpec`;
:func:`generate_library` / :func:`write_library` emit the C library,
:func:`build_native_fmu` the FMU; ``fdi codegen`` is the command line.
"""

import hashlib
import json
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from string import Template
from xml.sax.saxutils import escape as _escape

import numpy as np

from . import __version__
from .design import DECOUPLING_RTOL, ResidualGenerator, discretize
from .evaluation import window_samples
from .exceptions import DesignError, DimensionError, FDIError, IsolabilityError
from .fmilog import logging_callbacks, release_callbacks
from .model import STATE_NAMES, OperatingPoint, RobotParams, linearize

__all__ = ["NativeSpec", "CodegenError", "spec_from_design", "spec_from_options", "spec_from_scenario",
           "load_design", "check_spec", "generate_library", "write_library", "fmu_sources", "native_guid",
           "build_native_fmu", "native_fmu_for", "replay_fmu", "NATIVE_MODEL_NAME", "TEMPLATE_DIR",
           "template_dir", "DIAGNOSER_INPUTS", "DIAGNOSER_OUTPUTS", "DIAGNOSER_FLAGS", "logging_callbacks", "register"]

#: Model name (and model identifier) of the native diagnoser FMU.
NATIVE_MODEL_NAME = "DiagnoserNative"

#: The C templates: the library (``diagnoser.h.in``, ``diagnoser.c.in``) and the FMI 2.0 wrapper
#: (``fmi2Functions.c``), in ``fmu_src/native/`` of the source checkout (see :func:`template_dir`).
TEMPLATE_DIR = Path(__file__).resolve().parent.parent / "fmu_src" / "native"
_TEMPLATES = ("diagnoser.h.in", "diagnoser.c.in", "fmi2Functions.c")


def template_dir():
    """The folder of the C templates: ``native/`` in the FMU sources (``$FDI_FMU_SRC`` or ``fmu_src/``).

    Raises
    ------
    CodegenError
        The templates are not there (fdi installed without its source checkout).
    """
    import os
    for cand in (os.environ.get("FDI_FMU_SRC"), TEMPLATE_DIR.parent):
        if cand and all((Path(cand) / "native" / t).is_file() for t in _TEMPLATES):
            return Path(cand) / "native"
    raise CodegenError(f"the C templates ({', '.join(_TEMPLATES)}) are not in {TEMPLATE_DIR}; run fdi from its "
                       "source checkout (scripts/setup_venv.sh installs it editable) or set FDI_FMU_SRC to its "
                       "fmu_src folder")

#: Prefix of the library's files and symbols inside the FMU (the wrapper is written against it).
FMU_PREFIX = "fdi_diag"

_INPUT_NAMES = ("tau1", "tau2", "tau3")
_PARAM_NAMES = ("Rw", "M", "R", "Io", "IQ", "beta", "K")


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
        return self.generators[0].Bd.shape[1] - self.ny - 1

    def input_names(self):
        """Names of ``[y; u]``: the state names when every state is measured, else ``y1..``."""
        ys = list(STATE_NAMES) if self.ny == len(STATE_NAMES) and self.nx == len(STATE_NAMES) else \
            [f"y{j + 1}" for j in range(self.ny)]
        us = list(_INPUT_NAMES) if self.nu == 3 else [f"u{j + 1}" for j in range(self.nu)]
        return ys + us

    def diagnoser(self):
        """The reference :class:`fdi.evaluation.OnlineDiagnoser` for this spec."""
        from .evaluation import OnlineDiagnoser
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
    g0 = gens[0]
    h = float(g0.h)
    if not (np.isfinite(h) and h > 0):
        raise DesignError(f"sample time h = {h} must be positive and finite", condition="finite")
    ny = np.asarray(g0.H).shape[1] if np.ndim(g0.H) == 2 else -1
    nx = np.asarray(g0.P).shape[1] if np.ndim(g0.P) == 2 else -1
    nz = np.asarray(g0.Bd).shape[1] if np.ndim(g0.Bd) == 2 else -1
    if ny < 1 or nx < 1 or nz < ny + 2:
        raise DimensionError(f"generator 1: H, P and Bd must be matrices with at least one output, one state "
                             f"and one input; got H {np.shape(g0.H)}, P {np.shape(g0.P)}, Bd {np.shape(g0.Bd)}")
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
    window_samples(spec.window, h)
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

def spec_from_design(design, h=1e-3, window=0.1, threshold=8e-4, x0=None, source="fdi.design.design_bank"):
    """A checked :class:`NativeSpec` from a :class:`fdi.design.DiagnoserDesign`.

    Parameters
    ----------
    design : DiagnoserDesign
    h : float
        Sample time [s] the filters are discretised at.
    window : float
        Moving-average window [s].
    threshold : float
        Threshold on ``||rbar_i||``.
    x0 : array_like, optional
        Initial state estimate (default: the operating point's state).

    Examples
    --------
    >>> from fdi.design import design
    >>> spec = spec_from_design(design(), h=1e-3)
    >>> spec.nw, spec.ng
    (100, 3)
    """
    m = design.model
    x0 = m.x0 if x0 is None else x0
    if x0 is None:
        x0 = np.zeros(m.n)
    spec = NativeSpec(generators=design.discretize(h), window=window, threshold=threshold, x0=np.asarray(x0),
                      point=None if m.point is None else m.point.as_dict(),
                      u0=None if m.u0 is None else [float(v) for v in m.u0],
                      params=None if m.params is None else m.params.as_dict(),
                      poles=[np.asarray(g.poles).tolist() for g in design.generators], B=m.B, source=source)
    return check_spec(spec)


def spec_from_options(phi=None, vx=None, vy=None, poles=None, h=1e-3, window=0.1, threshold=8e-4, params=None,
                      C=None):
    """A checked :class:`NativeSpec` for the robot at an operating point.

    Without ``phi``, ``vx`` and ``vy`` the point is the paper's (torques
    ``(-0.05, -0.05, 0.1)``); with any of them, the equilibrium torques there
    (the convention of ``fdi simulate``).  ``C`` selects the measured outputs
    (every state by default).

    Raises
    ------
    IsolabilityError
        No generator bank exists for these measurements (the reason is in the message).
    """
    from .design import design_bank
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


def load_design(path, h=None, window=0.1, threshold=8e-4):
    """A checked :class:`NativeSpec` from a design export (``fdi design --json FILE [--step h]``).

    The discretised matrices come from the file's ``discrete`` section when it
    has one at the requested sample time (or ``h`` is None); otherwise the
    continuous generators (``F, E, G, Pc``) are discretised at ``h``.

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
    except (OSError, ValueError) as exc:
        raise DesignError(f"design file {path}: cannot be read as JSON ({exc}); expected the export of "
                          "`fdi design --json`") from None
    if not isinstance(data, dict) or not isinstance(data.get("generators"), list) or not data["generators"]:
        raise DesignError(f"design file {path}: no 'generators' list; expected the export of `fdi design --json`")
    if "B" not in data:
        raise DesignError(f"design file {path}: no 'B' (the fault signatures); expected the export of "
                          "`fdi design --json`")
    gens = data["generators"]
    disc = {int(d.get("actuator", k + 1)): d for k, d in enumerate(data.get("discrete") or [])}
    use_disc = bool(disc) and (h is None or all(abs(float(d["h"]) - float(h)) <= 1e-12 * float(h)
                                                for d in disc.values()))
    if not use_disc and h is None:
        raise DesignError(f"design file {path}: no 'discrete' section; give the sample time (--step) or export "
                          "with `fdi design --json FILE --step h`")
    out = []
    try:
        for k, g in enumerate(gens):
            act = int(g.get("actuator", k + 1))
            where = f"design file {path}: generator {act}"
            mats = {n: np.array(g[n], dtype=float) for n in ("M", "H", "P")}
            if use_disc:
                if act not in disc:
                    raise DesignError(f"{where}: no entry in 'discrete'")
                d = disc[act]
                from .design import DiscreteGenerator
                out.append(DiscreteGenerator(act, float(d["h"]), np.array(d["Ad"], dtype=float),
                                             np.array(d["Bd"], dtype=float), mats["M"], mats["H"], mats["P"]))
            else:
                F, E, G = (np.array(g[n], dtype=float) for n in ("F", "E", "G"))
                Pc = np.array(g.get("Pc", np.zeros(F.shape[0])), dtype=float).ravel()
                for n, a in (("F", F), ("E", E), ("G", G), ("Pc", Pc)):
                    if not np.all(np.isfinite(a)):
                        raise DesignError(f"{where}: {n} has non-finite entries; expected finite numbers",
                                          act, "finite")
                rg = ResidualGenerator(act, F, E, G, mats["M"], mats["H"], mats["P"], Pc, np.zeros((0, 0)),
                                       np.array(_poles_from_json(g.get("poles", []))), np.zeros((0, 0)))
                out.append(discretize(rg, float(h)))
    except KeyError as exc:
        raise DesignError(f"design file {path}: missing {exc} in a generator; expected the export of "
                          "`fdi design --json`") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, FDIError):
            raise
        raise DimensionError(f"design file {path}: a matrix is not a rectangular list of numbers ({exc})") from None
    x0 = data.get("x0")
    nx = np.shape(out[0].P)[1] if np.ndim(out[0].P) == 2 else 0
    spec = NativeSpec(generators=out, window=window, threshold=threshold,
                      x0=np.zeros(nx) if x0 is None else np.asarray(x0, dtype=float),
                      point=data.get("operating_point"), u0=data.get("u0"), params=data.get("params"),
                      poles=[_poles_from_json(g.get("poles", [])) for g in gens],
                      B=np.array(data["B"], dtype=float), source=f"design file {path.name}")
    return check_spec(spec)


def escape(s):
    """XML-escape text for an attribute value."""
    return _escape(str(s), {'"': "&quot;"})


# ------------------------------------------------------------------ C library

def _c(v):
    """A double as a C literal with 17 significant digits (round-trips exactly)."""
    s = format(float(v), ".17g")
    if not any(ch in s for ch in ".en"):
        s += ".0"
    return s


def _c_array(a, indent="    "):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        return "{" + ", ".join(_c(v) for v in a) + "}"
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
    return "\n".join((prefix + ln).rstrip() for ln in lines)


def _template(name):
    return Template((template_dir() / name).read_text())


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
    sub = dict(prefix=prefix, PREFIX=prefix.upper(), version=__version__, design_comment=design_comment(spec),
               ng=spec.ng, ny=ny, nu=nu, nx=nx, qmax=qmax, rmax=rmax, nw=spec.nw, h=_c(spec.h),
               window=_c(spec.window), threshold=_c(spec.threshold),
               Ad=_c_array(_padded([g.Ad for g in gens], (qmax, qmax))),
               Bd=_c_array(_padded([g.Bd for g in gens], (qmax, ny + nu + 1))),
               M=_c_array(_padded([g.M for g in gens], (rmax, qmax))),
               H=_c_array(_padded([g.H for g in gens], (rmax, ny))),
               P=_c_array(_padded([g.P for g in gens], (qmax, nx))),
               x0=_c_array(spec.x0), order="{" + ", ".join(str(g.order) for g in gens) + "}",
               nres="{" + ", ".join(str(g.M.shape[0]) for g in gens) + "}", names=names)
    return {f"{prefix}.h": _template("diagnoser.h.in").substitute(sub),
            f"{prefix}.c": _template("diagnoser.c.in").substitute(sub)}


def write_library(spec, out, prefix="fdi_diag"):
    """Write the C library into folder ``out``; returns the written paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in generate_library(spec, prefix).items():
        (out / name).write_text(text)
        paths.append(out / name)
    return paths


# ------------------------------------------------------------------ native FMU

# kinds of the FMU's variables, as in fdi_diag_fmu.h
_KINDS = {"input": 0, "output": 1, "design": 2, "free": 3, "tunable": 4}


def _fmu_variables(spec):
    """The FMU's variables: (name, type, kind, start, description), in value-reference order."""
    if (spec.ng, spec.ny, spec.nu, spec.nx) != (3, 6, 3, 6):
        raise CodegenError(f"the native FMU has the Diagnoser interface (3 generators, 6 measured states, 3 "
                           f"torques); this design has {spec.ng} generators, {spec.ny} outputs, {spec.nu} inputs "
                           f"and {spec.nx} states: use the C library (fdi codegen) instead")
    if spec.point is None or spec.params is None or spec.u0 is None:
        raise CodegenError("the native FMU exposes the operating point and robot parameters; this design does "
                           "not record them (a design file without 'operating_point', 'u0' or 'params')")
    poles = [np.asarray(p, dtype=complex) for p in spec.poles]
    if len(poles) != 3 or any(p.size != 4 for p in poles) or any(np.any(p.imag != 0) for p in poles) or \
            any(not np.allclose(np.sort(p.real), np.sort(poles[0].real), rtol=1e-12, atol=0) for p in poles):
        raise CodegenError("the native FMU exposes one set of four real poles pole1..pole4 shared by the three "
                           f"generators; this design has {[np.round(p, 6).tolist() for p in poles]}")
    from .fmuslave import ROBOT_PARAMETERS, STATE_DESCRIPTIONS
    pt = spec.point
    equilibrium = pt.get("tau") is None
    x0 = dict(zip(STATE_NAMES, spec.x0))
    v = [(n, "Real", "input", x0[n], f"measured {STATE_DESCRIPTIONS[n]}") for n in STATE_NAMES]
    v += [(n, "Real", "input", spec.u0[j], f"torque commanded to wheel {j + 1} [N.m]")
          for j, n in enumerate(_INPUT_NAMES)]
    v += [(f"r{i}", "Real", "output", 0.0, f"norm ||rbar_{i}|| of the moving-averaged residual of generator {i} "
           "(mixed units of the measured outputs) [-]") for i in (1, 2, 3)]
    v += [("op_phi", "Real", "design", pt["phi"], "design point: heading [rad]"),
          ("op_VX", "Real", "design", pt["vx"], "design point: velocity along X [m/s]"),
          ("op_VY", "Real", "design", pt["vy"], "design point: velocity along Y [m/s]")]
    v += [(f"op_tau{j + 1}", "Real", "free" if equilibrium else "design", spec.u0[j],
           f"design point: torque of wheel {j + 1} (unused if op_equilibrium) [N.m]") for j in range(3)]
    v += [(n, "Real", "design", spec.params[n], f"design model: {ROBOT_PARAMETERS[n]}") for n in _PARAM_NAMES]
    v += [(f"pole{j + 1}", "Real", "design", float(p), f"eigenvalue {j + 1} of every generator's F [1/s]")
          for j, p in enumerate(poles[0].real)]
    v += [("window", "Real", "design", spec.window, f"moving-average window ({spec.nw} samples) [s]"),
          ("threshold", "Real", "tunable", spec.threshold, "threshold on ||rbar_i|| (tunable) [-]"),
          ("h", "Real", "design", spec.h, "sample time the filters are discretised at; must equal the "
           "communication step [s]")]
    v += [(f"{n}0", "Real", "free", x0[n], f"initial estimate of the {STATE_DESCRIPTIONS[n]}") for n in STATE_NAMES]
    reals = v
    bools = [("op_equilibrium", "Boolean", "design", equilibrium,
              "true: design torques from the equilibrium at op_phi, op_VX, op_VY instead of op_tau1..3 [-]")]
    bools += [(f"fault{i}", "Boolean", "output", False, f"actuator {i} fault isolated: ||rbar_{i}|| exceeded the "
               "threshold (latched) [-]") for i in (1, 2, 3)]
    bools.append(("fault_detected", "Boolean", "output", False, "any of fault1..fault3 [-]"))
    return reals, bools


_BOOL_VR0 = 100


def _fmu_header(spec, guid, reals, bools):
    names = [r[0] for r in reals]
    bnames = [b[0] for b in bools]
    kind_c = {k: f"FDI_FMU_{k.upper()}" for k in _KINDS}
    lines = ["/* fdi_diag_fmu.h -- variable table of the " + NATIVE_MODEL_NAME + " FMU, generated by fdi codegen "
             f"(fdi {__version__}); do not edit. */",
             "#ifndef FDI_DIAG_FMU_H", "#define FDI_DIAG_FMU_H", "",
             f'#define FDI_FMU_MODEL_NAME "{NATIVE_MODEL_NAME}"', f'#define FDI_FMU_GUID "{guid}"',
             f"#define FDI_FMU_NREAL {len(reals)}", f"#define FDI_FMU_NBOOL {len(bools)}",
             f"#define FDI_FMU_BOOL_VR0 {_BOOL_VR0}",
             f"#define FDI_FMU_VR_Y0 {names.index('X')}", f"#define FDI_FMU_VR_U0 {names.index('tau1')}",
             f"#define FDI_FMU_VR_R0 {names.index('r1')}", f"#define FDI_FMU_VR_THRESHOLD {names.index('threshold')}",
             f"#define FDI_FMU_VR_H {names.index('h')}", f"#define FDI_FMU_VR_X0 {names.index('X0')}",
             f"#define FDI_FMU_BI_FLAG0 {bnames.index('fault1')}",
             f"#define FDI_FMU_BI_DETECTED {bnames.index('fault_detected')}", "",
             "enum { " + ", ".join(f"{kind_c[k]} = {n}" for k, n in _KINDS.items()) + " };", "",
             "static const char *const fdi_fmu_real_name[FDI_FMU_NREAL] = {"
             + ", ".join(json.dumps(r[0]) for r in reals) + "};",
             "static const int fdi_fmu_real_kind[FDI_FMU_NREAL] = {" + ", ".join(kind_c[r[2]] for r in reals) + "};",
             "static const double fdi_fmu_real_start[FDI_FMU_NREAL] = {" + ", ".join(_c(r[3]) for r in reals) + "};",
             "static const char *const fdi_fmu_bool_name[FDI_FMU_NBOOL] = {"
             + ", ".join(json.dumps(b[0]) for b in bools) + "};",
             "static const int fdi_fmu_bool_kind[FDI_FMU_NBOOL] = {" + ", ".join(kind_c[b[2]] for b in bools) + "};",
             "static const fmi2Boolean fdi_fmu_bool_start[FDI_FMU_NBOOL] = {"
             + ", ".join("fmi2True" if b[3] else "fmi2False" for b in bools) + "};", "", "#endif", ""]
    return "\n".join(lines)


def _model_description(spec, guid, reals, bools, source_files):
    attrs = {"input": 'causality="input" variability="continuous"',
             # sampled data: the residuals change only at communication points (FMI 2.0 convention)
             "output": 'causality="output" variability="discrete" initial="calculated"',
             "design": 'causality="parameter" variability="fixed" initial="exact"',
             "free": 'causality="parameter" variability="fixed" initial="exact"',
             "tunable": 'causality="parameter" variability="tunable" initial="exact"'}
    battrs = {"design": 'causality="parameter" variability="fixed" initial="exact"',
              "output": 'causality="output" variability="discrete" initial="calculated"'}
    from .fmuslave import UNITS, unit_of
    sv, outputs, units = [], [], []
    rows = [(vr, v, attrs, _c(v[3])) for vr, v in enumerate(reals)] + \
        [(_BOOL_VR0 + j, v, battrs, "true" if v[3] else "false") for j, v in enumerate(bools)]
    for vr, (name, typ, kind, _start, desc), table, start in rows:
        st = "" if kind == "output" else f' start="{start}"'
        unit = unit_of(desc) if typ == "Real" else None
        if unit:
            st += f' unit="{unit}"'
            units += [unit] if unit not in units else []
        sv.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" description="{escape(desc)}" '
                  f'{table[kind]}>\n      <{typ}{st}/>\n    </ScalarVariable>')
        if kind == "output":
            outputs.append(len(sv))
    desc = (f"Native (C, no Python) residual-generator bank: {spec.source}; h = {spec.h:g} s, window "
            f"{spec.window:g} s, threshold {spec.threshold:g}. Design parameters are fixed at generation time.")
    files = "\n".join(f'      <File name="{f}"/>' for f in source_files)
    unit_defs = "\n".join(f'    <Unit name="{u}"><BaseUnit' + "".join(f' {k}="{e}"' for k, e in UNITS[u].items())
                          + "/></Unit>" for u in units)
    unknowns = "\n".join(f'      <Unknown index="{i}"/>' for i in outputs)
    initial = "\n".join(f'      <Unknown index="{i}" dependencies=""/>' for i in outputs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="{NATIVE_MODEL_NAME}"
  guid="{guid}"
  description="{escape(desc)}"
  generationTool="fdi {__version__} codegen"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="{NATIVE_MODEL_NAME}"
    canHandleVariableCommunicationStepSize="false"
    canInterpolateInputs="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="false"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
{files}
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
{unit_defs}
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="errors: refused values, non-finite inputs, wrong step"/>
    <Category name="logAll" description="calls"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="{_c(spec.h)}"/>
  <ModelVariables>
{chr(10).join(sv)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{unknowns}
    </Outputs>
    <InitialUnknowns>
{initial}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def native_guid(spec):
    """The GUID of the native FMU for ``spec``: a hash of what it computes (matrices, variables, wrapper),
    not of where the design came from, so equal designs give equal GUIDs."""
    reals, bools = _fmu_variables(spec)
    lib = generate_library(replace(spec, source="-"), FMU_PREFIX)
    wrapper = (template_dir() / "fmi2Functions.c").read_text()
    digest = hashlib.sha256("".join(lib.values()).encode() + wrapper.encode()
                            + repr([(r[0], r[2], _c(r[3])) for r in reals + bools]).encode()).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "fdi-native-diagnoser:" + digest)) + "}"


def native_fmu_for(spec, folder):
    """A native FMU for ``spec`` in ``folder``: ``DiagnoserNative.fmu`` or a ``DiagnoserNative-<id>.fmu``
    built earlier when one has this design's GUID, else a new ``DiagnoserNative-<id>.fmu``."""
    guid = native_guid(spec)
    folder = Path(folder)
    for cand in [folder / f"{NATIVE_MODEL_NAME}.fmu", *sorted(folder.glob(f"{NATIVE_MODEL_NAME}-*.fmu"))]:
        try:
            with zipfile.ZipFile(cand) as z:
                if f'guid="{guid}"' in z.read("modelDescription.xml").decode("utf-8", "replace"):
                    return cand
        except (OSError, KeyError, zipfile.BadZipFile):
            continue
    return build_native_fmu(spec, folder / f"{NATIVE_MODEL_NAME}-{guid[1:9]}.fmu")


def spec_from_scenario(scenario):
    """The :class:`NativeSpec` of the diagnoser of a :class:`fdi.simulation.Scenario`: its design point,
    design parameters, measured outputs, poles, sample time, window, threshold and initial state."""
    from .simulation import bank_arrays
    design = bank_arrays(scenario)[0]
    return spec_from_design(design, scenario.h, scenario.window, scenario.threshold, scenario.initial_state(),
                            source="fdi.simulation.Scenario")


def fmu_sources(spec):
    """The files of the native FMU except its binary: ``{path inside the FMU: text}``."""
    reals, bools = _fmu_variables(spec)
    lib = generate_library(spec, FMU_PREFIX)
    wrapper = (template_dir() / "fmi2Functions.c").read_text()
    guid = native_guid(spec)
    header = _fmu_header(spec, guid, reals, bools)
    c_files = [f"{FMU_PREFIX}.c", "fmi2Functions.c"]
    files = {f"sources/{n}": t for n, t in lib.items()}
    files["sources/fmi2Functions.c"] = wrapper
    files["sources/fdi_diag_fmu.h"] = header
    files["modelDescription.xml"] = _model_description(spec, guid, reals, bools, c_files)
    files["documentation/index.html"] = (
        "<html><body><h1>" + NATIVE_MODEL_NAME + "</h1><pre>" + escape(design_comment(spec, "")) +
        "</pre><p>Generated by fdi codegen. Build from sources/: compile fdi_diag.c and fmi2Functions.c "
        "as a shared library named " + NATIVE_MODEL_NAME + " with the FMI 2.0 headers on the include path, "
        "link with -lm.</p></body></html>\n")
    return files


def _cmake_options():
    import fmpy
    opts = {"CMAKE_C_STANDARD:STRING": "99", "CMAKE_COMPILE_WARNING_AS_ERROR:BOOL": "ON"}
    if fmpy.system != "windows":
        # no FMA contraction: the same rounding as numpy's separate multiply and add
        opts["CMAKE_C_FLAGS:STRING"] = "-ffp-contract=off"
        opts["CMAKE_C_STANDARD_LIBRARIES:STRING"] = "-lm"
    return opts


def build_native_fmu(spec, out, compile=True, keep_build=None):
    """Build the native diagnoser FMU ``DiagnoserNative.fmu`` for ``spec``.

    Parameters
    ----------
    spec : NativeSpec
    out : path-like
        Folder to write ``DiagnoserNative.fmu`` into, or the ``.fmu`` path itself.
    compile : bool
        Compile the platform binary (with FMPy's CMake project and its FMI
        headers, all warnings on, warnings as errors); otherwise a source-only FMU.
    keep_build : path-like, optional
        Keep the CMake build folder here (default: a temporary folder).

    Returns
    -------
    pathlib.Path
        The written FMU.

    Raises
    ------
    CodegenError
        The design does not fit the Diagnoser interface, or compiling failed
        (the message carries the compiler output).
    """
    out = Path(out)
    fmu = out if out.suffix == ".fmu" else out / f"{NATIVE_MODEL_NAME}.fmu"
    files = fmu_sources(spec)
    with tempfile.TemporaryDirectory(prefix="fdi-native-") as tmp:
        root = Path(tmp) / "fmu"
        for name, text in files.items():
            p = root / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        if compile:
            _compile(root, Path(keep_build) if keep_build else Path(tmp) / "build")
        fmu.parent.mkdir(parents=True, exist_ok=True)
        part = fmu.with_suffix(".fmu.part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(root.rglob("*")):
                if p.is_file():
                    z.write(p, p.relative_to(root).as_posix())
        part.replace(fmu)
    return fmu


_BUILD_SCRIPT = """
import json, sys
from fmpy.build import build_platform_binary
build_platform_binary(unzipdir=sys.argv[1], build_dir=sys.argv[2], all_warnings=True,
                      cmake_options=json.loads(sys.argv[3]))
"""


def _compile(unzipdir, build_dir):
    """Compile the platform binary with FMPy's CMake project (its bundled FMI 2.0 headers).

    FMPy's build runs in a child interpreter so that CMake's output is captured
    (and shown only when the build fails).
    """
    import sys
    if shutil.which("cmake") is None:
        raise CodegenError("compiling the native FMU needs cmake (FMPy's build uses it); none on PATH")
    build_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-c", _BUILD_SCRIPT, str(unzipdir), str(build_dir), json.dumps(_cmake_options())]
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False)
    if res.returncode:
        raise CodegenError(f"compiling {NATIVE_MODEL_NAME} with fmpy.build.build_platform_binary failed (exit "
                           f"{res.returncode}):\n{res.stdout[-4000:]}")


# ------------------------------------------------------------------ running a diagnoser FMU

#: Inputs and outputs of a diagnoser FMU (SPEC section 6), in the order :func:`replay_fmu` uses.
DIAGNOSER_INPUTS = tuple(STATE_NAMES) + _INPUT_NAMES
DIAGNOSER_OUTPUTS = ("r1", "r2", "r3")
DIAGNOSER_FLAGS = ("fault1", "fault2", "fault3", "fault_detected")


def replay_fmu(fmu, y, u, h, start_values=None, log=None, instance_name="diagnoser"):
    """Step a diagnoser FMU (native or pythonfmu) through FMPy on recorded inputs.

    Sample ``k``: set ``y_k, u_k``, ``doStep(k h, h)``, read ``r1..r3`` and the
    flags, i.e. the outputs at ``t_k`` (the FMUs' step convention), which is
    what :meth:`fdi.evaluation.OnlineDiagnoser.step` returns for ``(y_k, u_k)``.

    Parameters
    ----------
    fmu : path-like
        A diagnoser FMU with the interface of SPEC section 6.
    y, u : array_like, shape (N, 6) and (N, 3)
        Measured outputs and commanded torques.
    h : float
        Communication step [s] (the diagnoser's sample time).
    start_values : dict, optional
        Parameter values set before initialization (``name: value``).
    log : list, optional
        Receives ``(status, message)`` of every message the FMU logs (default: printed, as FMPy does).

    Returns
    -------
    dict
        ``rnorm`` (N, 3), ``flags`` (N, 3) bool, ``detected`` (N,) bool,
        ``seconds`` (wall time of the stepping loop only).

    Raises
    ------
    fmpy.fmi1.FMICallException
        An FMI call returned an error status (its log went to ``log``).
    """
    import time

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2Boolean, fmi2Real, fmi2ValueReference

    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    md = read_model_description(str(fmu))
    vr = {v.name: v for v in md.modelVariables}
    missing = [n for n in DIAGNOSER_INPUTS + DIAGNOSER_OUTPUTS + DIAGNOSER_FLAGS if n not in vr]
    if missing:
        raise CodegenError(f"{fmu}: not a diagnoser FMU; it lacks {', '.join(missing)}")
    callbacks = logging_callbacks(log)
    tmp = tempfile.mkdtemp(prefix="fdi-replay-")
    slave = None
    try:
        unzip = extract(str(fmu), unzipdir=tmp)
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=instance_name)
        slave.instantiate(callbacks=callbacks)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        for name, value in (start_values or {}).items():
            v = vr[name]
            if v.type == "Boolean":
                slave.setBoolean([v.valueReference], [bool(value)])
            else:
                slave.setReal([v.valueReference], [float(value)])
        slave.exitInitializationMode()
        n = len(y)
        vin = (fmi2ValueReference * 9)(*[vr[k].valueReference for k in DIAGNOSER_INPUTS])
        vout = (fmi2ValueReference * 3)(*[vr[k].valueReference for k in DIAGNOSER_OUTPUTS])
        vflag = (fmi2ValueReference * 4)(*[vr[k].valueReference for k in DIAGNOSER_FLAGS])
        zin = (fmi2Real * 9)()
        rout = (fmi2Real * 3)()
        fout = (fmi2Boolean * 4)()
        z = np.column_stack([y, u])
        R = np.zeros((n, 3))
        F = np.zeros((n, 4), dtype=bool)
        c = slave.component
        set_real, do_step, get_real, get_bool = slave.fmi2SetReal, slave.fmi2DoStep, slave.fmi2GetReal, \
            slave.fmi2GetBoolean
        t0 = time.perf_counter()
        for k in range(n):
            zin[:] = z[k].tolist()
            set_real(c, vin, 9, zin)
            do_step(c, k * h, h, 1)
            get_real(c, vout, 3, rout)
            get_bool(c, vflag, 4, fout)
            R[k] = rout[:]
            F[k] = fout[:]
        seconds = time.perf_counter() - t0
        slave.terminate()
    finally:
        if slave is not None:
            try:
                slave.freeInstance()
            except OSError:  # unloading the library failed: keep the original error, if any
                pass
        shutil.rmtree(tmp, ignore_errors=True)
        release_callbacks(callbacks)
    return {"rnorm": R, "flags": F[:, :3], "detected": F[:, 3], "seconds": seconds}


# ------------------------------------------------------------------ command line

def _spec_from_args(a):
    from .cli import CLIError, measure_matrix, parse_float_list
    if a.design:
        if any(v is not None for v in (a.phi, a.vx, a.vy, a.poles, a.measure)):
            raise CLIError("--design FILE replaces --phi/--vx/--vy/--poles/--measure; give one or the other")
        return load_design(a.design, h=a.step, window=a.window, threshold=a.threshold)
    poles = None if a.poles is None else parse_float_list("--poles", a.poles)
    return spec_from_options(a.phi, a.vx, a.vy, poles, h=a.step or 1e-3, window=a.window, threshold=a.threshold,
                             C=measure_matrix(a.measure))


def _cmd_codegen(a):
    spec = _spec_from_args(a)
    out = Path(a.out)
    paths = write_library(spec, out, a.prefix)
    print(design_comment(spec, "  "))
    print("wrote " + ", ".join(str(p) for p in paths))
    if a.fmu:
        fmu = build_native_fmu(spec, out, compile=not a.no_compile)
        print(f"wrote {fmu}" + (" (sources only)" if a.no_compile else ""))
    return 0


def register(subparsers):
    """Add ``fdi codegen`` to the command line."""
    from .cli import _finite, add_point_options
    p = subparsers.add_parser("codegen", help="generate the diagnoser as a C99 library (and a native FMU)",
                              description="Generate a dependency-free C99 library (header and source) for one "
                              "diagnoser design, and optionally the native FMI 2.0 co-simulation FMU "
                              f"{NATIVE_MODEL_NAME}.fmu around it.")
    add_point_options(p)
    p.add_argument("--measure", help="measured states, e.g. X,Y,phi (default: all six; the FMU needs all six)")
    p.add_argument("--design", help="a design export (fdi design --json FILE [--step h]) instead of the "
                   "design options")
    p.add_argument("--step", type=_finite("--step"), default=None,
                   help="sample time [s] (default: the design file's discretisation, else 0.001)")
    p.add_argument("--window", type=_finite("--window"), default=0.1, help="moving-average window [s] (0.1)")
    p.add_argument("--threshold", type=_finite("--threshold"), default=8e-4, help="threshold on ||r_i|| (8e-4)")
    p.add_argument("--prefix", default="fdi_diag", help="file and symbol prefix of the library (fdi_diag)")
    p.add_argument("--fmu", action="store_true", help=f"also build {NATIVE_MODEL_NAME}.fmu into --out")
    p.add_argument("--no-compile", action="store_true", help="with --fmu: sources only, no platform binary")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_codegen)
    return p
