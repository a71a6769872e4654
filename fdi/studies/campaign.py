"""Campaigns: many closed-loop runs, their detection statistics, on all cores or on a Dask cluster.

A campaign file (TOML, see ``docs/campaigns.md``) describes the runs: settings
shared by all (``[base]``), lists whose every combination is run (``[grid]``),
random draws (``[random]``) and noise seeds (``seeds``).  :func:`load_campaign`
checks it and expands it into :class:`Run` objects, each with a stable ``id``
(a hash of everything that determines its result), so an interrupted campaign
can be finished with ``resume=True`` without running anything twice.

:func:`run_campaign` runs the missing runs in chunks, on local processes
(:class:`concurrent.futures.ProcessPoolExecutor`) or on an existing Dask
distributed cluster, and appends one JSON line per run to ``rows.jsonl`` as the
chunks finish.  A run that raises is recorded with its error; the others go on.
The statistics (:mod:`fdi.studies.campaign_stats`) are written at the end to
``summary.json``, ``summary.md`` and plots.

Engines
-------
``fast``
    :func:`fdi.simulation.run_kernel` without traces (about 17 ms for a 35 s
    run at 1 ms).  One compiled loop per run measured 4x faster than the same
    loop vectorised over a batch of runs in NumPy (see ``docs/campaigns.md``).
``cosim``
    the FMU co-simulation of :func:`fdi.studies.cosim.cosim_scenario`, optionally with
    a swapped plant FMU, the FMUs opened once per chunk; about 0.9 ms a step
    (half a minute for 35 s), for checking the fast engine's statistics on the FMUs.
"""

import ctypes
import hashlib
import itertools
import json
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .._checks import check_fits, fmt_bytes
from ..accommodation import ON_FAULT
from ..design import placement_cache, use_placement_cache
from ..evaluation import EVALUATIONS, fault_step, window_samples
from ..exceptions import FDIError
from ..fmi.master import CoSimulation
from ..model import STATE_NAMES, RobotParams
from ..sensors import SENSOR_FAULT_KINDS, SensorFault
from ..simulation import GLR_THRESHOLD, MAX_STEPS, SCHEMES, Scenario, footprint, run_kernel, run_summary, simulate
from ..trajectory import STOP_MODES, TRAJECTORIES, make_trajectory, max_speed
from .campaign_stats import rule_grid, write_summary
from .cosim import cosim_scenario, default_system
from .interrupt import interrupt_guard
from .report import atomic_write, json_default, write_text

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "DEFAULT_THRESHOLDS",
    "MAX_RUNS",
    "MAX_THRESHOLDS",
    "MAX_WORKERS_PER_CORE",
    "Campaign",
    "CampaignError",
    "Run",
    "first_crossings",
    "load_campaign",
    "parse_campaign",
    "read_rows",
    "run_campaign",
    "run_one",
    "scenario_from_params",
    "trajectory_from_params",
    "worker_init",
    "stop_pool",
    "interrupt_guard",
]

#: Default threshold grid of the trade-off: 49 thresholds from 1e-4 to 1e-2, log-spaced.
DEFAULT_THRESHOLDS = {"geomspace": [1e-4, 1e-2, 49]}
ROWS = "rows.jsonl"
#: The lock a running campaign holds in its output folder (see ``_lock_folder``).
LOCK = ".campaign.lock"
#: Where :func:`run_campaign` sets aside the lines of ``rows.jsonl`` that are not rows (one JSON line each:
#: ``line``, ``reason``, ``text``).
BAD_ROWS = "rows.jsonl.bad"
#: Most runs a campaign may expand to unless a larger ``max_runs`` is given (``fdi campaign --max-runs``):
#: about half an hour of 35 s fast runs on two cores, and a few hundred MB of settings once expanded.
MAX_RUNS = 100_000
#: Most thresholds on the trade-off grid (each run records the first crossing of each, per generator).
MAX_THRESHOLDS = 1000
#: Most local worker processes per core (more only adds start-up time and memory).
MAX_WORKERS_PER_CORE = 8
#: Memory one expanded run takes (its Run, settings and id; measured ~2.5 kB), to check an expansion fits.
RUN_BYTES = 4096
ENGINES = ("fast", "cosim")
#: Most runs in one task, per engine (fast: ~17 ms for a 35 s run; cosim: ~0.9 ms a step).
CHUNK = {"fast": 32, "cosim": 4}
PARAM_NAMES = tuple(f.name for f in fields(RobotParams))


class CampaignError(FDIError, ValueError):
    """A campaign file or campaign option is invalid."""


# ---------------------------------------------------------------------------------------------------------------
# the settings a run is made of, with their checks


def _number(where, v, low=None, high=None, low_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CampaignError(f"{where} = {v!r}: expected a finite number")
    v = float(v)
    if low is not None and (v <= low if low_open else v < low):
        raise CampaignError(f"{where} = {v!r}: expected a number {'>' if low_open else '>='} {low}")
    if high is not None and v > high:
        raise CampaignError(f"{where} = {v!r}: expected a number <= {high}")
    return v


def _faults(where, v):
    """A fault set: "none", "1,3", "1+3", [1, 3] or 2 -> sorted list of actuators."""
    given = v
    if isinstance(v, bool):
        raise CampaignError(f"{where} = {v!r}: expected a fault set such as \"none\", \"1\", \"1,3\" or [1, 3]")
    if isinstance(v, int):
        v = [v]
    if isinstance(v, str):
        s = v.strip().lower()
        parts = [] if s in ("", "none", "-") else s.replace("+", ",").split(",")
        try:
            v = [int(p) for p in parts]
        except ValueError:
            raise CampaignError(f"{where} = {v!r}: expected a fault set such as \"none\", \"1\" or \"1,3\"") from None
    if not isinstance(v, list) or any(isinstance(a, bool) or not isinstance(a, int) for a in v):
        raise CampaignError(f"{where} = {v!r}: expected a fault set such as \"none\", \"1\", \"1,3\" or [1, 3]")
    if any(not 1 <= a <= 3 for a in v) or len(set(v)) != len(v):
        raise CampaignError(f"{where} = {given!r}: expected distinct actuator numbers among 1, 2, 3")
    return sorted(v)


def _poles(where, v):
    if v is None or v == "default":
        return None
    if not isinstance(v, list) or not v:
        raise CampaignError(f"{where} = {v!r}: expected a list of poles, e.g. [-78.67, -154.12, -100, -120]")
    return [_number(f"{where}[{i}]", p) for i, p in enumerate(v)]


def _scale(where, v):
    if not isinstance(v, dict):
        raise CampaignError(f"{where} = {v!r}: expected a table of factors of Table I, e.g. {{M = 1.1}}")
    out = {}
    for k, f in v.items():
        if k not in PARAM_NAMES:
            raise CampaignError(f"{where}.{k}: unknown robot parameter; expected one of {', '.join(PARAM_NAMES)}")
        out[k] = _number(f"{where}.{k}", f, low=0.0, low_open=True)
    return dict(sorted(out.items()))


def _bool(where, v):
    if not isinstance(v, bool):
        raise CampaignError(f"{where} = {v!r}: expected true or false")
    return v


def _point(where, v):
    return None if v is None else _number(where, v)


#: Every parameter name of every trajectory kind, and the campaign's own ``speed_fraction``.
TRAJECTORY_PARAMS = tuple(sorted({f.name for cls in TRAJECTORIES.values() for f in fields(cls) if f.init}
                                 | {"speed_fraction"}))


def _trajectory_kind(where, name):
    key = str(name).strip().lower().replace("-", "").replace("_", "")
    key = {"figureeight": "figure8", "eight": "figure8"}.get(key, key)
    if key not in TRAJECTORIES:
        raise CampaignError(f"{where} = {name!r}: expected a trajectory among {', '.join(TRAJECTORIES)} or \"none\"")
    return key


def _trajectory_value(where, name, v):
    """One trajectory parameter: a number, a string (heading "tangent", a path), a boolean or a list."""
    if name not in TRAJECTORY_PARAMS:
        raise CampaignError(f"{where}: unknown trajectory parameter {name!r}; expected one of "
                            f"{', '.join(TRAJECTORY_PARAMS)}")
    if name == "speed_fraction":
        return _number(where, v, low=0.0, high=1.0, low_open=True)
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, (int, float)):
        return _number(where, v)
    if isinstance(v, list):
        return v
    raise CampaignError(f"{where} = {v!r}: expected a number, a string, true/false or a list")


def _trajectory(where, v):
    """A trajectory setting: ``"none"``, a kind's name, or a table ``{name = ..., <parameters>}`` -> dict or None."""
    if v is None or (isinstance(v, str) and v.strip().lower() in ("", "none")):
        return None
    if isinstance(v, str):
        return {"name": _trajectory_kind(where, v)}
    if not isinstance(v, dict) or "name" not in v:
        raise CampaignError(f"{where} = {v!r}: expected \"none\", a trajectory name such as \"circle\", or a "
                            "table {name = \"circle\", radius = 0.3, ...}")
    out = {"name": _trajectory_kind(f"{where}.name", v["name"])}
    for k, x in v.items():
        if k != "name":
            out[k] = _trajectory_value(f"{where}.{k}", k, x)
    return dict(sorted(out.items()))


def _trajectory_params(where, v):
    if not isinstance(v, dict):
        raise CampaignError(f"{where} = {v!r}: expected a table of trajectory parameters, e.g. "
                            "{speed_fraction = 0.5, direction = 1.0}")
    return dict(sorted((k, _trajectory_value(f"{where}.{k}", k, x)) for k, x in v.items()))


def _sensor_faults(where, v):
    """A list of ``"CHANNEL:KIND"`` (``"VX:bias"``, ``"phi:stuck"``): the channels and kinds of a run's sensor
    faults, each with ``sensor_fault_time`` and ``sensor_fault_size``."""
    if isinstance(v, str):
        v = [] if v.strip().lower() in ("", "none") else [p for p in v.split(",") if p.strip()]
    if not isinstance(v, list):
        raise CampaignError(f"{where} = {v!r}: expected a list of \"CHANNEL:KIND\" such as [\"VX:bias\", "
                            "\"phi:stuck\"] (KIND bias, drift, stuck or noise)")
    out = []
    for item in v:
        parts = str(item).strip().split(":") if isinstance(item, str) else []
        if len(parts) != 2 or parts[0] not in STATE_NAMES or parts[1] not in SENSOR_FAULT_KINDS:
            raise CampaignError(f"{where}: {item!r} is not CHANNEL:KIND; expected a channel among "
                                f"{', '.join(STATE_NAMES)} and a kind among {', '.join(SENSOR_FAULT_KINDS)}")
        out.append(f"{parts[0]}:{parts[1]}")
    channels = [x.split(":")[0] for x in out]
    if len(set(channels)) != len(channels):
        raise CampaignError(f"{where} = {v!r} names a channel twice; expected one fault per channel")
    return out


def _choice_of(where, v, allowed):
    if v is None or v in allowed:
        return v
    raise CampaignError(f"{where} = {v!r}: expected one of {', '.join(map(repr, allowed))}")


#: Every setting of a run: checker and default.  phi/vx/vy None everywhere: the paper's point.
SETTINGS = {
    "faults": (_faults, []),
    "fault_time": (lambda w, v: _number(w, v, low=0.0), 25.0),
    "severity": (lambda w, v: _number(w, v, low=0.0, high=1.0, low_open=True), 1.0),
    "phi": (_point, None),
    "vx": (_point, None),
    "vy": (_point, None),
    "window": (lambda w, v: _number(w, v, low=0.0, low_open=True), 0.1),
    "threshold": (lambda w, v: _number(w, v, low=0.0, low_open=True), 8e-4),
    "poles": (_poles, None),
    "duration": (lambda w, v: _number(w, v, low=0.0, low_open=True), 35.0),
    "h": (lambda w, v: _number(w, v, low=0.0, low_open=True), 1e-3),
    "noise_variance": (lambda w, v: _number(w, v, low=0.0), 1e-6),
    "stop": (_bool, True),
    "stop_delay": (lambda w, v: _number(w, v, low=0.0), 0.2),
    "plant_scale": (_scale, {}),
    "design_scale": (_scale, {}),
    "trajectory": (_trajectory, None),
    "trajectory_params": (_trajectory_params, {}),
    "scheme": (lambda w, v: _choice_of(w, v, SCHEMES), None),
    "stop_mode": (lambda w, v: _choice_of(w, v, STOP_MODES), None),
    "tau_max": (lambda w, v: _number(w, v, low=0.0, low_open=True), 0.5),
    "on_fault": (lambda w, v: _choice_of(w, v, ON_FAULT), "stop"),
    "sensor_faults": (_sensor_faults, []),
    "sensor_fault_time": (lambda w, v: _number(w, v, low=0.0), 25.0),
    "sensor_fault_size": (lambda w, v: _number(w, v), 0.0),
    "sensor_isolation": (_bool, False),
    "sensor_fault_sigmas": (lambda w, v: None if v is None else _number(w, v, low=0.0, low_open=True), None),
    "size_faults": (_bool, False),
    "evaluation": (lambda w, v: _choice_of(w, v, EVALUATIONS), "ma"),
    "glr_window": (lambda w, v: _number(w, v, low=0.0, low_open=True), 0.1),
    "glr_threshold": (lambda w, v: _number(w, v, low=0.0, low_open=True), GLR_THRESHOLD),
}
#: Settings drawn per entry in ``[random]`` (a table of distributions).
NESTED = ("plant_scale", "design_scale", "trajectory_params")
#: Settings of the moving robot; left out of a run's id while at their defaults, so that the ids of
#: campaigns written before them do not change.
MOVING = ("trajectory", "trajectory_params", "scheme", "stop_mode", "tau_max", "on_fault")
#: Settings of the sensor faults (:mod:`fdi.sensors`), left out of a run's id at their defaults as MOVING.
SENSOR = ("sensor_faults", "sensor_fault_time", "sensor_fault_size", "sensor_isolation", "sensor_fault_sigmas",
          "size_faults")
#: Settings of the detection rule (docs/theory.md §3.12), left out of a run's id at their defaults as MOVING.
EVALUATION = ("evaluation", "glr_window", "glr_threshold")
DISTRIBUTIONS = ("uniform", "loguniform", "choice")


def _check_setting(where, key, value):
    if key not in SETTINGS:
        raise CampaignError(f"{where}: unknown setting {key!r}; expected one of {', '.join(SETTINGS)}")
    return SETTINGS[key][0](f"{where}.{key}" if not where.endswith("]") else where, value)


def _table(spec, name):
    v = spec.get(name, {})
    if not isinstance(v, dict):
        raise CampaignError(f"{name} = {v!r}: expected a table [{name}]")
    return v


def _seeds(v):
    where = "seeds"
    if isinstance(v, int) and not isinstance(v, bool):
        if v < 1:
            raise CampaignError(f"seeds = {v!r}: expected a positive count, a list of seeds or {{start, count}}")
        return range(v)
    if isinstance(v, dict):
        extra = set(v) - {"start", "count"}
        if extra or "count" not in v:
            raise CampaignError(f"seeds = {v!r}: expected a table {{start = S, count = N}}")
        start, count = v.get("start", 0), v["count"]
        for k, x in (("start", start), ("count", count)):
            if isinstance(x, bool) or not isinstance(x, int) or x < (1 if k == "count" else 0):
                raise CampaignError(f"{where}.{k} = {x!r}: expected a {'positive' if k == 'count' else 'non-negative'}"
                                    " integer")
        return range(start, start + count)
    if isinstance(v, list) and v:
        for i, s in enumerate(v):
            if isinstance(s, bool) or not isinstance(s, int) or s < 0:
                raise CampaignError(f"seeds[{i}] = {s!r}: expected a non-negative integer")
        if len(set(v)) != len(v):
            raise CampaignError(f"seeds = {v!r}: a seed is listed twice")
        return list(v)
    raise CampaignError(f"seeds = {v!r}: expected a positive count, a list of seeds or {{start, count}}")


def _distribution(where, key, d):
    """Check one ``[random]`` distribution; returns ``(kind, args)``."""
    if not isinstance(d, dict) or len(d) != 1 or next(iter(d)) not in DISTRIBUTIONS:
        raise CampaignError(f"{where} = {d!r}: expected one of {{uniform = [lo, hi]}}, {{loguniform = [lo, hi]}}, "
                            "{choice = [v1, v2, ...]}")
    kind, args = next(iter(d.items()))
    if not isinstance(args, list) or not args:
        raise CampaignError(f"{where}.{kind} = {args!r}: expected a non-empty list")
    if kind == "choice":
        return kind, [key(f"{where}.choice[{i}]", a) for i, a in enumerate(args)]
    if len(args) != 2:
        raise CampaignError(f"{where}.{kind} = {args!r}: expected [lo, hi]")
    lo, hi = (key(f"{where}.{kind}[{i}]", a) for i, a in enumerate(args))
    if not isinstance(lo, float) or not lo < hi:
        raise CampaignError(f"{where}.{kind} = {args!r}: expected two numbers lo < hi")
    if kind == "loguniform" and lo <= 0:
        raise CampaignError(f"{where}.loguniform = {args!r}: expected 0 < lo < hi")
    return kind, [lo, hi]


def _draw(rng, kind, args):
    if kind == "choice":
        return args[int(rng.integers(len(args)))]
    if kind == "uniform":
        return float(rng.uniform(args[0], args[1]))
    return float(np.exp(rng.uniform(np.log(args[0]), np.log(args[1]))))


def _thresholds(v):
    where = "tradeoff.thresholds"
    if isinstance(v, dict):
        if set(v) != {"geomspace"} or not isinstance(v["geomspace"], list) or len(v["geomspace"]) != 3:
            raise CampaignError(f"{where} = {v!r}: expected a list of thresholds or {{geomspace = [lo, hi, n]}}")
        lo, hi, n = v["geomspace"]
        lo = _number(f"{where}.geomspace[0]", lo, low=0.0, low_open=True)
        hi = _number(f"{where}.geomspace[1]", hi, low=lo, low_open=True)
        if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= MAX_THRESHOLDS:
            raise CampaignError(f"{where}.geomspace[2] = {n!r}: expected an integer count from 2 to "
                                f"{MAX_THRESHOLDS}")
        return [float(t) for t in np.geomspace(lo, hi, n)]
    if not isinstance(v, list) or not v:
        raise CampaignError(f"{where} = {v!r}: expected a list of thresholds or {{geomspace = [lo, hi, n]}}")
    if len(v) > MAX_THRESHOLDS:
        raise CampaignError(f"{where}: {len(v)} thresholds; expected at most {MAX_THRESHOLDS}")
    out = [_number(f"{where}[{i}]", t, low=0.0, low_open=True) for i, t in enumerate(v)]
    if any(b <= a for a, b in itertools.pairwise(out)):
        raise CampaignError(f"{where} = {v!r}: expected strictly increasing thresholds")
    return out


# ---------------------------------------------------------------------------------------------------------------
# the campaign


@dataclass(frozen=True)
class Run:
    """One run of a campaign: its stable ``id``, its place ``index`` and its settings ``params``."""

    id: str
    index: int
    params: dict


@dataclass
class Campaign:
    """A checked, expanded campaign.

    Attributes
    ----------
    name : str
    engine : {"fast", "cosim"}
    runs : list of Run
    thresholds : list of float
        Threshold grid of the trade-off (the kernel records the first crossing of each).
    varying : list of str
        Settings that differ between runs (``seed`` included).
    wrong_flag_horizon : float
        Seconds after the fault within which a healthy flag counts as a wrong isolation.
    map_axes : list of str
        Settings of the isolation-rate map (empty: chosen from ``varying``).
    cosim : dict
        Options of the ``cosim`` engine (``fmu_dir``, ``plant``).
    source : str
        The campaign file's text.
    run_bytes : int
        Memory the largest run needs (:func:`fdi.simulation.footprint`); a
        worker holds one run at a time.
    """

    name: str
    engine: str
    runs: list
    thresholds: list
    varying: list
    wrong_flag_horizon: float = 1.0
    map_axes: list = field(default_factory=list)
    cosim: dict = field(default_factory=dict)
    source: str = ""
    run_bytes: int = 0

    def __len__(self):
        return len(self.runs)


TOP_KEYS = ("name", "engine", "seeds", "base", "grid", "random", "tradeoff", "map", "cosim")


def _check_run(params, index, origin):
    """Refuse, before anything runs, a run whose settings contradict each other (each setting named with
    where it comes from: ``base.duration``, ``grid.fault_time[...]``, ``random.window``, or its default)."""
    def name(k):
        return f"{k} = {params[k]!r} ({origin[k]})"
    d, h, w = params["duration"], params["h"], params["window"]
    for k in ("duration", "window"):
        if not math.isfinite(params[k] / h) or params[k] / h > MAX_STEPS:
            raise CampaignError(f"run {index}: {name(k)} at {name('h')} is {params[k] / h:.3g} steps, more than a "
                                f"run can count ({MAX_STEPS:.0e}); expected a longer step or a shorter {k}")
    if h > d:
        raise CampaignError(f"run {index}: {name('h')} is longer than {name('duration')}; expected a run of at "
                            "least one step")
    if w < h * (1 - 1e-9):
        raise CampaignError(f"run {index}: {name('window')} is shorter than {name('h')}; expected a moving average "
                            "over at least one sample")
    if w > d:
        raise CampaignError(f"run {index}: {name('window')} is longer than {name('duration')}: the moving average "
                            "would never fill; expected a window within the run")
    if params["evaluation"] == "glr" and not h * (1 - 1e-9) <= params["glr_window"] <= d:
        raise CampaignError(f"run {index}: {name('glr_window')} is outside [{name('h')}, {name('duration')}]; "
                            "expected onsets from one step back to at most the run")
    if params["faults"] and params["fault_time"] >= d:
        raise CampaignError(f"run {index}: {name('fault_time')} is not before {name('duration')}: the fault would "
                            "never happen and the run would be an error; expected fault_time < duration")
    steps = round(d / h)
    if params["sensor_faults"] and fault_step(params["sensor_fault_time"], h) >= steps:
        raise CampaignError(f"run {index}: {name('sensor_fault_time')} is not before the last sample of "
                            f"{name('duration')}: the sensor fault would never act; expected "
                            "sensor_fault_time <= duration - h")
    if params["faults"] and fault_step(params["fault_time"], h) >= steps:
        raise CampaignError(f"run {index}: {name('fault_time')} is after the last sample of the run "
                            f"({(steps - 1) * h:g} s at {name('h')}): the fault would never act and the run would "
                            "be an error; expected fault_time <= duration - h")


def _expansion_size(grid, samples, seeds):
    """How many runs a campaign expands to at most (fault-free runs that differ only in fault time or
    severity count once each in the end), and the factors, in words."""
    sizes = [len(v) for v in grid.values()]
    n = math.prod(sizes) * samples * len(seeds)
    words = [f"{len(v)} {k}" for k, v in grid.items()] + ([f"{samples} random draws"] if samples > 1 else []) \
        + [f"{len(seeds)} seed{'s' if len(seeds) > 1 else ''}"]
    return n, " x ".join(words)


def parse_campaign(text, base_dir=".", max_runs=None):
    """Check and expand a campaign from its TOML text; see :func:`load_campaign`."""
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"campaign file is not valid TOML: {exc}") from None
    for k in spec:
        if k not in TOP_KEYS:
            hint = " (put settings under [base], [grid] or [random])" if k in SETTINGS else ""
            raise CampaignError(f"unknown key {k!r} in the campaign file{hint}; expected one of {', '.join(TOP_KEYS)}")
    name = spec.get("name", "campaign")
    if not isinstance(name, str):
        raise CampaignError(f"name = {name!r}: expected a string")
    engine = spec.get("engine", "fast")
    if engine not in ENGINES:
        raise CampaignError(f"engine = {engine!r}: expected one of {', '.join(map(repr, ENGINES))}")
    seeds = _seeds(spec.get("seeds", 1))
    base = {k: SETTINGS[k][1] for k in SETTINGS}
    origin = {k: "the default" for k in SETTINGS}
    for k, v in _table(spec, "base").items():
        if k == "seed":
            raise CampaignError("base.seed: seeds are given by the top-level key `seeds`")
        base[k] = _check_setting("base", k, v)
        origin[k] = f"base.{k}"
    grid = {}
    for k, vs in _table(spec, "grid").items():
        if k in ("seed", "seeds"):
            raise CampaignError(f"grid.{k}: seeds are given by the top-level key `seeds`")
        if not isinstance(vs, list) or not vs:
            raise CampaignError(f"grid.{k} = {vs!r}: expected a non-empty list of values")
        grid[k] = [_check_setting(f"grid.{k}[{i}]", k, v) for i, v in enumerate(vs)]
        seen = [json.dumps(v, sort_keys=True) for v in grid[k]]
        if len(set(seen)) != len(seen):
            raise CampaignError(f"grid.{k} = {vs!r}: a value is listed twice; expected distinct values")
        origin[k] = f"grid.{k}"
    rnd = dict(_table(spec, "random"))
    samples = rnd.pop("samples", 1 if not rnd else None)
    rseed = rnd.pop("seed", 0)
    if samples is None:
        raise CampaignError("random.samples is missing: expected the number of draws, e.g. samples = 100")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise CampaignError(f"random.samples = {samples!r}: expected a positive number of draws")
    if isinstance(rseed, bool) or not isinstance(rseed, int) or rseed < 0:
        raise CampaignError(f"random.seed = {rseed!r}: expected a non-negative integer")
    bound = MAX_RUNS if max_runs is None else max_runs
    if isinstance(bound, bool) or not isinstance(bound, int) or bound < 1:
        raise CampaignError(f"max_runs = {max_runs!r}: expected a positive number of runs")
    count, factors = _expansion_size(grid, samples, seeds)
    if count > bound:
        raise CampaignError(f"the campaign expands to {count:,} runs ({factors}), above the bound of {bound:,} "
                            f"runs{' (MAX_RUNS)' if max_runs is None else ''}; split it into smaller campaigns, or "
                            f"raise the bound with --max-runs {count} (max_runs={count})")
    check_fits(count * RUN_BYTES, f"expanding the campaign's {count:,} runs", f"{fmt_bytes(RUN_BYTES)} of "
               "settings per run", "split it into smaller campaigns", error=CampaignError)
    dists = {}
    for k, d in rnd.items():
        if k in grid:
            raise CampaignError(f"random.{k}: {k!r} is also in [grid]; give each setting one way of varying")
        if k not in SETTINGS or k in ("seed", "seeds"):
            raise CampaignError(f"random: unknown setting {k!r}; expected one of {', '.join(SETTINGS)}")
        if k in NESTED:
            if not isinstance(d, dict) or not d:
                raise CampaignError(f"random.{k} = {d!r}: expected a table of distributions per parameter, "
                                    "e.g. {M = {uniform = [0.9, 1.1]}}")
            for p, dp in d.items():
                if k == "trajectory_params":
                    _trajectory_value(f"random.{k}.{p}", p, 0.5)     # the name (the values are checked as drawn)
                    dists[(k, p)] = _distribution(f"random.{k}.{p}",
                                                  lambda w, v, p=p: _trajectory_value(w, p, v), dp)
                    continue
                if p not in PARAM_NAMES:
                    raise CampaignError(f"random.{k}.{p}: unknown robot parameter; expected one of "
                                        f"{', '.join(PARAM_NAMES)}")
                dists[(k, p)] = _distribution(f"random.{k}.{p}", lambda w, v: _number(w, v, low=0.0, low_open=True),
                                              dp)
        else:
            dists[(k, None)] = _distribution(f"random.{k}", SETTINGS[k][0], d)
        origin[k] = f"random.{k}"
    trade = dict(_table(spec, "tradeoff"))
    thresholds = _thresholds(trade.pop("thresholds", DEFAULT_THRESHOLDS))
    # the thresholds the runs use are on the grid too: there the trade-off is the runs' own result
    thresholds = sorted(set(thresholds) | {base["threshold"]} | set(grid.get("threshold", [])))
    horizon = _number("tradeoff.wrong_flag_horizon", trade.pop("wrong_flag_horizon", 1.0), low=0.0, low_open=True)
    if trade:
        raise CampaignError(f"tradeoff.{next(iter(trade))}: unknown key; expected thresholds, wrong_flag_horizon")
    mp = dict(_table(spec, "map"))
    axes = mp.pop("axes", [])
    if mp:
        raise CampaignError(f"map.{next(iter(mp))}: unknown key; expected axes")
    if not isinstance(axes, list) or len(axes) > 2 or any(a not in SETTINGS for a in axes):
        raise CampaignError(f"map.axes = {axes!r}: expected one or two setting names, e.g. [\"severity\", "
                            "\"fault_time\"]")
    cosim = dict(_table(spec, "cosim"))
    for k, v in cosim.items():
        if k not in ("fmu_dir", "plant"):
            raise CampaignError(f"cosim.{k}: unknown key; expected fmu_dir, plant")
        if not isinstance(v, str):
            raise CampaignError(f"cosim.{k} = {v!r}: expected a path")
        cosim[k] = str((Path(base_dir) / v).resolve())
    if engine == "cosim":
        cosim.setdefault("fmu_dir", str((Path(base_dir) / "fmus").resolve()))

    rng = np.random.default_rng(rseed)
    draws = []
    for _ in range(samples):
        d = {}
        for (k, p), (kind, args) in dists.items():
            if p is None:
                d[k] = _draw(rng, kind, args)
            else:
                d.setdefault(k, {})[p] = _draw(rng, kind, args)
        draws.append({k: dict(sorted(v.items())) if isinstance(v, dict) else v for k, v in d.items()})
    id_extra = {"engine": engine, "thresholds": thresholds, "cosim": cosim if engine == "cosim" else {}}
    runs, ids = [], set()
    keys = list(grid)
    run_bytes = 0
    for combo in itertools.product(*(grid[k] for k in keys)):
        for draw in draws:
            template = None   # the run id's JSON around the seed: the same for every seed of this combination
            for seed in seeds:
                params = dict(base, **dict(zip(keys, combo)), **draw, seed=seed)
                _check_run(params, len(runs), origin)
                if not params["faults"]:  # a fault-free run has no fault time or severity: one run, not several
                    params.update(fault_time=None, severity=None)
                if params["trajectory"] is None:  # nor do the trajectory's parameters matter without one
                    params["trajectory_params"] = {}
                if not params["sensor_faults"]:  # nor onset and size without a sensor fault
                    params.update(sensor_fault_time=SETTINGS["sensor_fault_time"][1],
                                  sensor_fault_size=SETTINGS["sensor_fault_size"][1],
                                  sensor_fault_sigmas=SETTINGS["sensor_fault_sigmas"][1])
                _check_trajectory(params, len(runs), base_dir)
                need = footprint(round(params["duration"] / params["h"]), 6,
                                 window_samples(params["window"], params["h"]), params["trajectory"] is not None,
                                 record=False, engine=engine)["total"]
                if need > run_bytes:
                    run_bytes = need
                    steps = round(params["duration"] / params["h"])
                    check_fits(need, f"run {len(runs)} of the campaign", f"{steps:,} steps for duration "
                               f"{params['duration']:g} s at h {params['h']:g} s, window {params['window']:g} s; "
                               + ("the co-simulation's record" if engine != "fast" else
                                  "the trajectory's reference sampled up front and the moving averages' buffers, no "
                                  "traces" if params["trajectory"] is not None else
                                  "the moving averages' buffers, no traces"),
                               "shorten its duration or window, or lengthen its step", error=CampaignError)
                if template is None:
                    template = _id_template(params, id_extra)
                run_id = _run_id_of(template, seed)
                if run_id not in ids:
                    ids.add(run_id)
                    runs.append(Run(run_id, len(runs), params))
    faulty = [r for r in runs if r.params["faults"]]  # fault time and severity of fault-free runs are None
    sensed = [r for r in runs if r.params["sensor_faults"]]  # nor do sensor-fault-free runs' onset and size
    varying = [k for k in list(SETTINGS) + ["seed"]
               if _varies([r.params[k] for r in (faulty if k in ("fault_time", "severity") else
                                                 sensed if k in SENSOR[1:3] + SENSOR[4:] else runs)])]
    return Campaign(name=name, engine=engine, runs=runs, thresholds=thresholds, varying=varying,
                    wrong_flag_horizon=horizon, map_axes=axes, cosim=cosim, source=text, run_bytes=run_bytes)


def _varies(values):
    """Whether ``values`` hold two that JSON writes differently (a value shared by every run is compared once)."""
    if not values:
        return False
    first = values[0]
    text = json.dumps(first)
    return any(v is not first and json.dumps(v) != text for v in values)


def load_campaign(path, max_runs=None):
    """Read, check and expand a campaign file.

    Parameters
    ----------
    path : str or Path
        A TOML file (see ``docs/campaigns.md``).  Relative paths in ``[cosim]``
        are taken from the file's folder.
    max_runs : int, optional
        Most runs the file may expand to (default :data:`MAX_RUNS`).  The runs
        are counted before the grid is expanded, so a grid of 10^8 runs is
        refused at once, saying how many it would be.

    Returns
    -------
    Campaign

    Raises
    ------
    CampaignError
        Naming the key, its value and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise CampaignError(f"campaign file {str(path)!r} does not exist" if not path.exists() else
                            f"campaign file {str(path)!r} is {'a folder' if path.is_dir() else 'not a regular file'}; "
                            f"expected a TOML file")
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise CampaignError(f"campaign file {str(path)!r} is not text (UTF-8): byte {exc.start} cannot be "
                            "read; expected a TOML file") from None
    return parse_campaign(text, base_dir=path.parent, max_runs=max_runs)


def _run_id(params, extra):
    """A run's id: the first 16 hex digits of the SHA-1 of its settings' JSON (keys sorted; the settings that came
    later left out at their defaults, so that older campaigns keep their ids)."""
    params = {k: v for k, v in params.items() if not (k in MOVING + SENSOR + EVALUATION and v == SETTINGS[k][1])}
    blob = json.dumps({"params": params, **extra}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


#: Stands for the seed in :func:`_id_template`.
_SEED_MARK = "\x00seed\x00"


def _id_template(params, extra):
    """The JSON of :func:`_run_id` split around the seed, so that the runs of one combination differing only in
    their seed are identified without encoding everything again (200,001 seeds: 13 s of JSON before)."""
    mark = json.dumps(_SEED_MARK)
    params = {k: v for k, v in params.items() if not (k in MOVING + SENSOR + EVALUATION and v == SETTINGS[k][1])}
    blob = json.dumps({"params": dict(params, seed=_SEED_MARK), **extra}, sort_keys=True, separators=(",", ":"))
    parts = blob.split(mark)
    return tuple(parts) if len(parts) == 2 else (params, extra)   # a setting that holds the mark: no template


def _run_id_of(template, seed):
    """:func:`_run_id` of the run with ``seed`` from :func:`_id_template` (the same bytes: a seed is an int)."""
    head, tail = template
    if isinstance(head, dict):
        return _run_id(dict(head, seed=seed), tail)
    return hashlib.sha1((head + json.dumps(seed) + tail).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------------------------
# one run


def _trajectory_spec(params):
    """Kind and parameters of a run's trajectory: the ``trajectory`` table, then the ``trajectory_params``
    the kind has and the table does not set; ``speed_fraction`` apart (None if not given)."""
    spec = dict(params["trajectory"])
    name = spec.pop("name")
    known = {f.name for f in fields(TRAJECTORIES[name]) if f.init}
    for k, v in params["trajectory_params"].items():
        if k not in spec and (k in known or k == "speed_fraction"):
            spec[k] = v
    return name, spec, spec.pop("speed_fraction", None)


def _check_trajectory(params, index, base_dir):
    """Refuse, before anything runs, a run whose trajectory cannot be built (feasibility is checked in the run)."""
    if params["trajectory"] is None:
        if params["stop_mode"] == "hold":
            raise CampaignError(f"run {index}: stop_mode = 'hold' needs a trajectory (the tracking controller "
                                "holds the pose); without one the stop is 'zero-torque'")
        return
    path = params["trajectory"].get("path", params["trajectory_params"].get("path"))
    if isinstance(path, str) and not Path(path).is_absolute():
        where = "trajectory" if "path" in params["trajectory"] else "trajectory_params"
        params[where] = dict(params[where], path=str((Path(base_dir) / path).resolve()))
    try:
        name, spec, fraction = _trajectory_spec(params)
        if fraction is not None:
            field = TRAJECTORIES[name].speed_field
            if not field:
                raise CampaignError(f"speed_fraction: trajectory {name} has no speed to scale; expected line, "
                                    "circle, figure8, spin or waypoints")
            spec.setdefault(field, 0.01)
        make_trajectory(name, **spec)
    except FDIError as exc:
        raise CampaignError(f"run {index} ({json.dumps(params['trajectory'])}): {exc}") from None


def trajectory_from_params(params):
    """The trajectory of a run's settings (None without one).

    The kind and its parameters come from the ``trajectory`` table, completed by
    the ``trajectory_params`` that the kind has (others are ignored, so one
    ``[random]`` table of parameters serves several kinds).  ``speed_fraction``
    sets the speed (the rate of a ``spin``) to that fraction of
    :func:`fdi.trajectory.max_speed`: the largest the torque limit ``tau_max``
    delivers over the run with every other parameter kept.
    """
    if params["trajectory"] is None:
        return None
    name, spec, fraction = _trajectory_spec(params)
    if fraction is None:
        return make_trajectory(name, **spec)
    field = TRAJECTORIES[name].speed_field
    spec.setdefault(field, 0.01)
    traj = make_trajectory(name, **spec)
    top = max_speed(traj, params["duration"], params["tau_max"], RobotParams().scaled(**params["plant_scale"]))
    return make_trajectory(name, **dict(spec, **{field: float(fraction * top) * (-1.0 if spec[field] < 0 else 1.0)}))


def scenario_from_params(params):
    """The :class:`fdi.simulation.Scenario` of a run's settings.

    The plant has Table I scaled by ``plant_scale``, the diagnoser is designed
    with Table I scaled by ``design_scale`` (both empty: no mismatch); without
    ``phi``, ``vx``, ``vy`` the point is the paper's (with a trajectory: its
    start), else the equilibrium at that point (unset ones ``0, 0.02, 0``), as
    in ``fdi simulate``.  The trajectory is :func:`trajectory_from_params`;
    ``scheme``, ``stop_mode`` and ``tau_max`` go to the scenario as they are.
    """
    p = params
    return Scenario.from_options(
        trajectory=trajectory_from_params(p), scheme=p["scheme"], stop_mode=p["stop_mode"], tau_max=p["tau_max"],
        on_fault=p.get("on_fault", "stop"),
        faults=list(p["faults"]), fault_time=p["fault_time"] or 0.0, severity=p["severity"] or 1.0,
        duration=p["duration"],
        seed=p["seed"], phi=p["phi"], vx=p["vx"], vy=p["vy"], window=p["window"], threshold=p["threshold"],
        stop=p["stop"], h=p["h"], noise_variance=p["noise_variance"], stop_delay=p["stop_delay"],
        poles=None if p["poles"] is None else tuple(p["poles"]),
        sensor_faults=sensor_faults_from_params(p), sensor_isolation=bool(p.get("sensor_isolation", False)),
        evaluation=p.get("evaluation", "ma"), glr_window=p.get("glr_window", 0.1),
        glr_threshold=p.get("glr_threshold", GLR_THRESHOLD),
        plant_params=RobotParams().scaled(**p["plant_scale"]),
        design_params=RobotParams().scaled(**p["design_scale"]))


def sensor_faults_from_params(params):
    """The :class:`fdi.sensors.SensorFault` of a run's ``sensor_faults`` at ``sensor_fault_time``, each of size
    ``sensor_fault_size`` (a stuck sensor takes none), or with ``sensor_fault_sigmas`` = s that many noise standard
    deviations ``sigma = sqrt(noise_variance)``: a bias of ``s sigma``, a drift of ``s sigma`` per second, noise
    ``s`` times as large, one number for channels of every unit.  Refused in one line, as a run error, when a size
    does not fit its kind (a zero bias, a noise factor below 1)."""
    out = []
    sigma = math.sqrt(params["noise_variance"])
    for item in params.get("sensor_faults") or ():
        channel, kind = item.split(":")
        s = params.get("sensor_fault_sigmas")
        size = params["sensor_fault_size"] if s is None else (s if kind == "noise" else s * sigma)
        size = 0.0 if kind == "stuck" else size
        out.append(SensorFault(channel, kind, params["sensor_fault_time"], size))
    return tuple(out)


def first_crossings(rnorm, thresholds):
    """``cross[i, g]``: the first sample at which ``rnorm[:, i] > thresholds[g]`` (-1: never).

    The same quantity the compiled kernel records, computed from a trace (for the
    ``cosim`` engine).
    """
    R = np.asarray(rnorm, dtype=float)
    T = np.asarray(thresholds, dtype=float)
    above = R[:, :, None] > T[None, None, :]
    first = np.argmax(above, axis=0)
    return np.where(above.any(axis=0), first, -1)


def _cosim_out(scenario, thresholds, cosim, session=None):
    res = cosim_scenario(scenario, cosim["fmu_dir"], plant=cosim.get("plant"), cosim=session)
    return res.summary, first_crossings(res.rnorm, thresholds)


def _open_cosim(cosim):
    """One co-simulation of the FMUs (and the swapped plant), reused by every run of a chunk."""
    plant = cosim.get("plant")
    return CoSimulation(default_system(), fmus=cosim["fmu_dir"], replace={"RobotPlant": plant} if plant else None)


def run_one(run, engine="fast", thresholds=(), cosim=None, session=None):
    """Run one campaign run; returns its row (a dict), with ``status`` ``"ok"`` or ``"error"``.

    The row holds the run's ``id``, ``index`` and ``params``, the summary of
    :func:`fdi.simulation.run_summary` (latch times, detection and isolation
    delays, missed, false alarms, wrong flags, peaks before and after the fault,
    stop time), ``cross`` (first sample above each trade-off threshold, per
    generator; -1 never) and ``elapsed`` [s].  An exception in the run is caught
    and recorded as ``error`` (``"Type: message"``).  ``cosim`` holds the ``[cosim]``
    options of the ``cosim`` engine; ``session``, an open co-simulation to reuse.
    """
    t0 = time.perf_counter()
    row = {"id": run.id, "index": run.index, "params": run.params}
    thresholds = rule_grid(thresholds, run.params)
    try:
        sc = scenario_from_params(run.params)
        if engine == "fast" and run.params.get("size_faults") and sc.faults:
            # the traces the fault sizes are estimated from (fdi.severity): a run of fdi simulate
            res = simulate(sc)
            summary, cross = res.summary, first_crossings(res.rnorm[:, :3], thresholds)
        elif engine == "fast":
            out = run_kernel(sc, record=False, grid=thresholds)
            summary, cross = run_summary(sc, out), out["cross"][:3]  # the wheel generators' (structured bank too)
        else:
            summary, cross = _cosim_out(sc, thresholds, cosim or {}, session)
        row.update(status="ok", **summary, cross=np.asarray(cross).tolist())
    except Exception as exc:  # noqa: BLE001 - any failure of one run is recorded, the campaign goes on
        row.update(status="error", error=f"{type(exc).__name__}: {exc}")
    row["elapsed"] = time.perf_counter() - t0
    return row


def _run_chunk(runs, engine, thresholds, cosim):
    if engine != "cosim":
        return [run_one(r, engine, thresholds) for r in runs]
    try:
        session = _open_cosim(cosim)
    except Exception as exc:  # noqa: BLE001 - recorded on every run of the chunk, the campaign goes on
        return [{"id": r.id, "index": r.index, "params": r.params, "status": "error",
                 "error": f"{type(exc).__name__}: {exc}", "elapsed": 0.0} for r in runs]
    try:
        return [run_one(r, engine, thresholds, cosim, session) for r in runs]
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------------------------
# rows on disk


#: What a row of each status holds (key -> the types it may have), checked when rows are read back.
_ROW_KEYS = {"id": (str,), "index": (int,), "params": (dict,), "status": (str,)}
_OK_KEYS = {"faulty": (list,), "latch_times": (dict,), "false_alarms": (list,), "wrong_flags": (dict,),
            "isolated": (bool,), "cross": (list,), "fault_time": (int, float, type(None)),
            "isolation_delay": (int, float, type(None)), "detection_delay": (int, float, type(None)),
            "stop_time": (int, float, type(None))}


def _row_problem(row):
    """Why ``row`` (parsed JSON) is not a campaign row, or None."""
    if not isinstance(row, dict):
        return f"a JSON {type(row).__name__}, not a row (an object with {', '.join(_ROW_KEYS)})"
    status = row.get("status")
    need = dict(_ROW_KEYS, **(_OK_KEYS if status == "ok" else {"error": (str,)}))
    for key, types in need.items():
        if key not in row:
            return f"a JSON object without {key!r}, not a row"
        value = row[key]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            return f"a row whose {key!r} is {json.dumps(value)[:40]}; expected {' or '.join(t.__name__ for t in types)}"
    if status not in ("ok", "error"):
        return f"a row whose status is {json.dumps(status)[:40]}; expected \"ok\" or \"error\""
    if status == "ok" and (len(row["cross"]) != 3 or not all(isinstance(c, list) for c in row["cross"])):
        return "a row whose 'cross' is not three lists (one per generator)"
    return None


def _number_or_none(v):
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))


def _fits(row, thresholds):
    """Why an ``ok`` row cannot be a row of a campaign with ``thresholds`` trade-off thresholds, or None."""
    if row["status"] != "ok":
        return None
    if any(not isinstance(c, list) or len(c) != thresholds or not all(isinstance(k, int) for k in c)
           for c in row["cross"]):
        return f"a row whose 'cross' is not 3 lists of {thresholds} sample numbers (one per threshold)"
    lt = row["latch_times"]
    if sorted(lt) != ["1", "2", "3"] or not all(_number_or_none(v) for v in lt.values()):
        return "a row whose 'latch_times' is not a number or null for each of '1', '2', '3'"
    if not all(isinstance(a, int) and 1 <= a <= 3 for a in row["faulty"]):
        return "a row whose 'faulty' is not a list of actuators among 1, 2, 3"
    return None


def read_rows(path, check=None):
    """The rows of a ``rows.jsonl`` file, the last one of each id, and the lines that are not rows.

    Every line is read: a line that is not JSON, JSON that is not a row (see
    ``_row_problem``), or a torn last line (no end of line: the write was
    interrupted) is returned in ``bad`` and does not stop the reading, so one
    bad line never hides the rows after it.  ``check(row)``, if given, says
    why a well-formed row still does not belong (or returns None).

    Returns
    -------
    rows : dict
        ``id -> row``.
    bad : list of dict
        ``{"line": number (from 1), "reason": ..., "text": the line}`` for each line that is not a row.
    """
    path = Path(path)
    rows, bad = {}, []
    if not path.exists():
        return rows, bad
    with open(path, "rb") as fh:
        for number, line in enumerate(fh, start=1):
            text = line.decode("utf-8", errors="backslashreplace")   # the bytes kept, even if not UTF-8
            if not line.endswith(b"\n"):
                bad.append({"line": number, "reason": "torn last line (no end of line: its write was interrupted)",
                            "text": text})
                break
            if not line.strip():
                bad.append({"line": number, "reason": "empty line", "text": text.rstrip("\n")})
                continue
            try:
                row = json.loads(line.decode("utf-8"))   # rows are UTF-8 (json.loads would guess UTF-16)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                reason = (f"not JSON ({exc.msg} at column {exc.colno})" if isinstance(exc, json.JSONDecodeError)
                          else "not JSON (not UTF-8)")
                bad.append({"line": number, "reason": reason, "text": text.rstrip("\n")})
                continue
            problem = _row_problem(row)
            if problem is None and check is not None:
                problem = check(row)
            if problem is not None:
                bad.append({"line": number, "reason": problem, "text": text.rstrip("\n")})
                continue
            rows[row["id"]] = row
    return rows, bad


def _set_aside(rows_path, bad):
    """Move the ``bad`` lines of ``rows_path`` into :data:`BAD_ROWS` beside it; the rows stay, in order.

    The bad lines are appended to ``rows.jsonl.bad`` (and synced) first, then
    ``rows.jsonl`` is rewritten without them atomically: a crash in between
    leaves a line in both files, never in neither.
    """
    rows_path = Path(rows_path)
    bad_path = rows_path.with_name(BAD_ROWS)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    with open(bad_path, "ab") as fh:
        for b in bad:
            fh.write((json.dumps(dict(b, set_aside=stamp, file=rows_path.name)) + "\n").encode())
        fh.flush()
        os.fsync(fh.fileno())
    skip = {b["line"] for b in bad}
    with open(rows_path, "rb") as src:
        kept = [line for number, line in enumerate(src, start=1) if number not in skip]
    with atomic_write(rows_path, "wb") as fh:
        fh.write(b"".join(kept))
    return bad_path


def _chunks(runs, workers, most=32):
    size = max(1, min(most, math.ceil(len(runs) / (8 * max(1, workers)))))
    return [runs[i:i + size] for i in range(0, len(runs), size)]


def _json_line(row):
    return json.dumps(row, default=json_default, separators=(",", ":")) + "\n"


_PR_SET_PDEATHSIG = 1


def _watch_parent(parent):
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(0.5)


def worker_init(parent, placements=None):
    """Initializer of every local worker process: it dies with its parent, and leaves Ctrl-C to it, and keeps
    pole placements where its parent does (``placements``, :func:`fdi.design.use_placement_cache`).

    On Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (through libc) has the kernel
    kill the worker when the parent dies, ``kill -9`` included; elsewhere (or
    if libc cannot be called) a daemon thread exits the worker once its
    parent pid changes.  SIGINT is ignored: one Ctrl-C reaches the parent,
    which stops the pool (:func:`stop_pool`) and keeps what was written.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="fdi-parent-watch").start()
    if os.getppid() != parent:  # the parent died before the death signal was armed
        os._exit(1)
    if placements is not None:
        use_placement_cache(placements)


def stop_pool(pool):
    """Stop a :class:`ProcessPoolExecutor` now: cancel what has not started and end the workers' running tasks.

    ``shutdown`` alone waits for the running tasks (a cosim chunk: minutes); after
    a Ctrl-C or an error their results are not wanted.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)   # shutdown forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        try:
            proc.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    for proc in procs:
        try:
            proc.join(timeout=5)
        except (OSError, ValueError, AssertionError):
            pass
    # Let the executor's manager thread finish here: at exit, concurrent.futures wakes it through a pipe that the
    # thread closes on its way out, unlocked in Python 3.11; a worker's death made the two race, and the exit
    # printed "OSError: Bad file descriptor" with a traceback after our one line (1 run in 36 with the machine busy).
    if manager is not None:
        manager.join(timeout=5)


def _local_results(runs, args, workers):
    """Run ``runs`` in chunks on ``workers`` local processes; yields each chunk's rows as it finishes.

    The workers die with this process (:func:`worker_init`); if the generator
    is left early (Ctrl-C, an error, ``close()``) they are stopped at once
    (:func:`stop_pool`).  A worker that dies (the OOM killer, ``kill -9``) ends
    the campaign with a :class:`CampaignError`, the rows written so far kept.
    """
    chunks = _chunks(runs, workers, CHUNK[args[0]])
    workers = max(1, min(workers, len(chunks)))
    # On Linux, fork after warming the kernel and the first design here, so workers start with both loaded;
    # only from a single-threaded process (forking a threaded one can deadlock), else spawn fresh workers.
    warm = sys.platform.startswith("linux") and threading.active_count() == 1
    ctx = mp.get_context("fork" if warm else "spawn")
    if warm and args[0] == "fast":
        _run_chunk(chunks[0][:1], *args)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=worker_init,
                               initargs=(os.getpid(), placement_cache()))
    finished = False
    try:
        pending = {pool.submit(_run_chunk, c, *args) for c in chunks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    rows = fut.result()
                except BrokenProcessPool as exc:
                    raise CampaignError(f"a worker process died while running ({exc}); the rows written so far "
                                        "are kept: finish with --resume") from None
                yield rows
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:
            stop_pool(pool)


def _dask_results(runs, args, scheduler):
    """Run ``runs`` in chunks on a Dask distributed cluster; yields each chunk's rows as it finishes."""
    from distributed import (  # lazy: Dask is an optional dependency (the cluster extra)
        Client,
        as_completed,
    )
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        chunks = _chunks(runs, sum(client.nthreads().values()), CHUNK[args[0]])
        engine, thresholds, cosim = args
        futures = client.map(_run_chunk, chunks, pure=False, engine=engine, thresholds=thresholds, cosim=cosim)
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.cancel(futures)
    finally:
        if own:
            client.close()


def _bar_class():

    class Bar(tqdm):
        monitor_interval = 0  # no monitor thread: local workers are forked from this process

    return Bar


def run_campaign(campaign, out, workers=None, scheduler=None, resume=False, progress=True, limit=None,
                 summarize=True):
    """Run a campaign, streaming one row per run to ``out/rows.jsonl``, then write its summary.

    Parameters
    ----------
    campaign : Campaign or str or Path
        A :class:`Campaign` or the path of a campaign file.
    out : str or Path
        Output folder: ``rows.jsonl``, ``campaign.toml`` (the file as run),
        ``summary.json``, ``summary.md`` and the plots.
    workers : int, optional
        Local processes (default: every core).  Ignored with ``scheduler``.
    scheduler : str or distributed.Client, optional
        Address of a running Dask scheduler (or a client): run there instead.
    resume : bool
        Finish a campaign whose ``rows.jsonl`` exists: run only the runs whose id
        has no row yet (a row with an error counts as done).  Without it an
        existing non-empty ``rows.jsonl`` is an error, so nothing is overwritten.
    progress : bool
        Show a tqdm bar (runs done, failures, time left).
    limit : int, optional
        Run at most this many of the missing runs (a partial campaign; finish it
        with ``resume=True``).
    summarize : bool
        Write the summary when every run has a row.

    Returns
    -------
    dict
        ``rows`` (the campaign's rows in run order), ``ran``, ``failed``,
        ``missing`` (runs without a row), ``summary`` (or None) and
        ``set_aside`` (numbers of the lines of ``rows.jsonl`` that were not
        rows, moved to ``rows.jsonl.bad``; their runs run again).

    Notes
    -----
    ``rows.jsonl`` is append-only and synced after every chunk;
    ``campaign.toml``, ``summary.json`` and ``summary.md`` are written
    atomically.  On resume every line is read: a line that is not a row (not
    JSON, JSON that is not a row, the torn last line of a killed run) is moved
    to ``rows.jsonl.bad`` with its line number and reason, and the valid rows
    before and after it are kept.
    """
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers = {workers!r}: expected a positive number of processes")
    cores = os.cpu_count() or 1
    if scheduler is None and workers > MAX_WORKERS_PER_CORE * cores:
        raise CampaignError(f"workers = {workers}: more than {MAX_WORKERS_PER_CORE} processes per core ({cores} "
                            f"cores) only adds start-up time and memory; expected at most "
                            f"{MAX_WORKERS_PER_CORE * cores}")
    if scheduler is None and campaign.run_bytes:
        n = min(workers, len(campaign.runs))
        check_fits(n * campaign.run_bytes, f"{n} workers", f"{fmt_bytes(campaign.run_bytes)} for the largest run "
                   "in each", "use fewer workers", error=CampaignError)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _lock_folder(out):
        return _run_locked(campaign, out, workers, scheduler, resume, progress, limit, summarize)


def _lock_folder(out):
    """Hold ``out/.campaign.lock`` (``flock``) while a campaign writes into ``out``: a second campaign into the
    same folder would interleave its rows with this one's; it is refused, naming the process that holds it."""
    return _FolderLock(Path(out) / LOCK)


class _FolderLock:
    def __init__(self, path):
        self.path = path
        self.fh = None

    def __enter__(self):
        if fcntl is None:  # pragma: no cover - not POSIX: no lock
            return self
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.seek(0)
            holder = self.fh.read().strip() or "another process"
            self.fh.close()
            raise CampaignError(f"{self.path.parent} is in use by another fdi campaign ({holder}); wait for it to "
                                "end, or choose another --out") from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"pid {os.getpid()}\n")
        self.fh.flush()
        return self

    def __exit__(self, *exc):
        if self.fh is not None:
            self.fh.close()   # closing releases the lock (a kill releases it too)
        return False


def _run_locked(campaign, out, workers, scheduler, resume, progress, limit, summarize):
    rows_path = out / ROWS
    done, bad = read_rows(rows_path, check=lambda row: _fits(row, len(campaign.thresholds)))
    if (done or bad) and not resume:
        held = f"{len(done)} rows" + (f" and {len(bad)} lines that are not rows" if bad else "")
        raise CampaignError(f"{rows_path} already holds {held}; pass --resume to finish that campaign, "
                            "or choose another --out")
    set_aside = []
    if bad:
        bad_path = _set_aside(rows_path, bad)
        set_aside = [b["line"] for b in bad]
        lines = ", ".join(f"{b['line']} ({b['reason']})" for b in bad[:3]) + (", ..." if len(bad) > 3 else "")
        print(f"{rows_path}: {len(bad)} line{'s' if len(bad) > 1 else ''} that {'are' if len(bad) > 1 else 'is'} "
              f"not a row set aside into {bad_path}: line {lines}; {len(done)} rows kept, the runs without one "
              "run again", file=sys.stderr)
    write_text(out / "campaign.toml", campaign.source)
    todo = [r for r in campaign.runs if r.id not in done]
    if limit is not None:
        todo = todo[:max(0, int(limit))]
    args = (campaign.engine, campaign.thresholds, campaign.cosim)
    ran = failed = 0
    bar = _bar_class()(total=len(todo), unit="run", desc=campaign.name, disable=not progress or not todo,
                       dynamic_ncols=True, postfix={"failed": 0})
    if todo:
        results = (_dask_results(todo, args, scheduler) if scheduler is not None
                   else _local_results(todo, args, workers))
        with open(rows_path, "ab") as fh:  # append-only: a kill can tear only the last line (set aside on resume)
            try:
                for rows in results:
                    fh.write("".join(_json_line(row) for row in rows).encode())
                    fh.flush()
                    os.fsync(fh.fileno())
                    for row in rows:
                        done[row["id"]] = row
                        failed += row["status"] != "ok"
                    ran += len(rows)
                    bar.update(len(rows))
                    bar.set_postfix(failed=failed, refresh=False)
            finally:
                bar.close()
                results.close()
    rows = [done[r.id] for r in campaign.runs if r.id in done]
    missing = len(campaign.runs) - len(rows)
    summary = write_summary(campaign, rows, out) if summarize and not missing else None
    return {"rows": rows, "ran": ran, "failed": failed, "missing": missing, "summary": summary,
            "set_aside": set_aside}


