"""Writing run outputs: ``summary.json``, the CSV record, plots, and scenario tables.

Shared by ``fdi simulate``, ``fdi paper``, ``fdi cosim`` and ``fdi demo`` so that
every run writes the same files in the same format.

Every file is written atomically (:func:`atomic_write`): into a temporary file
in the same folder, flushed to disk (``fsync``), then renamed over the target
(``os.replace``), so that a crash or a kill leaves the old file or the new one,
never half of one.  JSON is strict: a NaN or an infinity is written as ``null``.
"""

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..simulation import severity_of
from .plotting import plot_path, plot_residuals, plot_severity

__all__ = ["write_run", "write_simulation", "write_summary", "write_csv", "scenario_table", "json_default",
           "write_json", "write_text", "atomic_write", "to_json", "verdict", "SUMMARY_KEYS"]

#: The summary entries the commands print after a run (docs/theory.md §6).
SUMMARY_KEYS = ("faulty", "fault_time", "latch_times", "isolation_delay", "false_alarms", "wrong_flags", "stopped")


def json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, complex):
        return [o.real, o.imag]
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot write {type(o).__name__} as JSON")


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_write(path, mode="w"):
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path`` atomically.

    The data are flushed and ``fsync``-ed before the rename, and the folder is
    synced after it, so ``path`` holds either its old content or all of the new
    one.  On an exception (Ctrl-C included) the temporary file is removed and
    ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def write_text(path, text):
    """Write ``text`` to ``path`` atomically (:func:`atomic_write`)."""
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)


def _strict(o):
    """``o`` with every non-finite float replaced by None (JSON has no NaN or Infinity)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _strict(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_strict(v) for v in o]
    if isinstance(o, np.ndarray):
        return _strict(o.tolist())
    if isinstance(o, np.floating):
        return _strict(float(o))
    return o


def to_json(obj, **kw):
    """``json.dumps`` of ``obj`` as strict JSON: NumPy values converted, NaN and infinities as ``null``."""
    return json.dumps(_strict(obj), default=json_default, allow_nan=False, **kw)


def write_json(path, obj):
    """Write ``obj`` as strict JSON (:func:`to_json`) to ``path`` atomically."""
    return write_text(path, to_json(obj, indent=2) + "\n")


def write_summary(outdir, summary):
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    write_json(outdir / "summary.json", summary)
    return outdir / "summary.json"


def write_csv(path, names, data, precision=12):
    """Write a CSV with a header row; floats with ``precision`` significant digits."""
    data = np.atleast_2d(np.asarray(data, dtype=float))
    if data.shape[1] != len(names):
        raise ValueError(f"CSV {path}: {len(names)} column names for {data.shape[1]} columns")
    with atomic_write(path) as fh:
        np.savetxt(fh, data, fmt=f"%.{precision}g", delimiter=",", header=",".join(names), comments="")
    return Path(path)


def write_run(outdir, summary, names, data, t, rnorm, threshold, title=None, stop_time=None, plot=True):
    """Write ``summary.json``, ``run.csv`` and (if ``plot``) ``residuals.png`` for one run into ``outdir``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    write_summary(outdir, summary)
    write_csv(outdir / "run.csv", names, data)
    if not plot:
        return outdir
    lt = [summary["latch_times"][str(i + 1)] for i in range(np.shape(rnorm)[1])]
    plot_residuals(t, rnorm, threshold, outdir / "residuals.png", fault_time=summary.get("fault_time"),
                   latch_times=lt, title=title, stop_time=stop_time)
    return outdir


def write_simulation(res, outdir, title=None, plot=True):
    """Write summary.json, run.csv and (if ``plot``) residuals.png of a :class:`fdi.simulation.SimulationResult`,
    and ``path.png`` (:func:`fdi.studies.plotting.plot_path`) when the robot follows a trajectory."""
    names, data = res.columns()
    summary = dict(res.summary, scenario=res.scenario.as_dict(), engine="simulate")
    outdir = write_run(outdir, summary, names, data, res.t, res.rnorm, res.scenario.threshold, title=title,
                       stop_time=res.summary.get("stop_time"), plot=plot)
    if plot and res.scenario.trajectory is not None:
        lt = [summary["latch_times"][str(i + 1)] for i in range(res.rnorm.shape[1])]
        acc = summary.get("accommodation") or {}
        moved_on = acc.get("action") in ("compensate", "limp")
        plot_path(res.t, res.x, res.ref, res.rnorm, res.scenario.threshold, outdir / "path.png",
                  fault_time=summary.get("fault_time"), latch_times=lt, stop_time=summary.get("stop_time"),
                  title=title, switch_time=acc.get("switch_time") if moved_on else None,
                  switch_label=acc.get("action"))
    if plot and summary.get("severity"):
        series = severity_of(res.scenario, res.y, res.u_cmd, res.latch_steps, over_time=True)
        plot_severity(series, outdir / "severity.png", truth={f.actuator: f.severity for f in res.scenario.faults},
                      title=title)
    return outdir


def _fmt_t(v):
    return "-" if v is None else f"{v:.3f}"


def scenario_table(rows, markdown=True):
    """A table of scenario outcomes.

    Parameters
    ----------
    rows : list of (name, summary)
    markdown : bool
        Markdown table (True) or aligned plain text.
    """
    head = ["scenario", "faulty", "flags latched (s)", "isolation delay (ms)", "false alarms", "wrong flags",
            "stopped", "verdict"]
    body = []
    for name, s in rows:
        lt = s["latch_times"]
        flags = ", ".join(f"{k}@{_fmt_t(v)}" for k, v in lt.items() if v is not None) or "none"
        delay = "-" if s.get("isolation_delay") is None else f"{1e3 * s['isolation_delay']:.0f}"
        wrong = ", ".join(f"{k}@{_fmt_t(v)}" for k, v in s.get("wrong_flags", {}).items()) or "none"
        ok = verdict(s)
        body.append([name, ",".join(map(str, s["faulty"])) or "none", flags, delay,
                     ",".join(map(str, s["false_alarms"])) or "none", wrong, "yes" if s["stopped"] else "no",
                     "PASS" if ok[0] else "FAIL: " + ok[1]])
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in body]
        return "\n".join(lines)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    return "\n".join("  ".join(str(x).ljust(w) for x, w in zip(r, widths)) for r in [head] + body)


def verdict(summary, wrong_flag_horizon=1.0):
    """``(ok, reason)``: every faulty flag latched after the fault, no false alarm,
    and no wrong flag within ``wrong_flag_horizon`` seconds of the fault."""
    s = summary
    if s["false_alarms"]:
        return False, f"false alarm on {s['false_alarms']}"
    if s["faulty"] and not s["isolated"]:
        return False, f"missed {s['missed']}"
    t_f = s.get("fault_time")
    early = {k: v for k, v in s.get("wrong_flags", {}).items() if t_f is not None and v - t_f <= wrong_flag_horizon}
    if early:
        return False, f"wrong flag {early}"
    return True, ""
