"""Plant-swap validation: does the diagnoser still isolate every fault on another plant?

:func:`validate_plant` (``fdi validate``) takes a plant FMU (the reference
``RobotPlant`` by default), checks it against the plant contract of docs/theory.md
§6 (:mod:`fdi.fmi.contract`) before anything runs, swaps it into the SSP
system in place of ``RobotPlant``, and runs the standard campaign
(:func:`standard_campaign`) through the co-simulation master
(:func:`fdi.studies.cosim.cosim_scenario`): fault-free, each single and each concurrent
complete failure, and each single partial failure at a few severities, for
every noise seed.

It writes, into the output folder,

``report.json``
    the plant, the contract check, the settings and, per scenario, the
    expected faults, the latched flags with their times, the isolation delay,
    false alarms, wrong flags, residual peaks, pass/fail with the reason (or
    the error and the FMU log of a run that failed);
``report.md``
    the table, the residual plots and the overall verdict;
``scenarios/<name>/``
    each run's ``summary.json``, ``run.csv`` and ``residuals.png`` (the files
    of ``fdi cosim``).

Both reports are rewritten after every scenario, so a validation that is
interrupted, or whose plant fails mid-run, keeps what it did.  A scenario
passes when :func:`fdi.studies.report.verdict` says so: every faulty flag latched, no
false alarm, no wrong flag within 1 s of the fault.  The verdict is PASS only
if every planned scenario ran and passed.

By default the runs are short (fault at 2 s, 4 s runs, one seed: 13
scenarios); the paper's experiment is ``--fault-time 25 --duration 35``.
"""

import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..design import default_poles
from ..exceptions import FDIError, ScenarioError
from ..fmi.build import build_fmus, discover, ensure_fmus
from ..fmi.contract import check_plant
from ..fmi.master import CosimError, CoSimulation
from ..fmi.ssp import COMPONENTS
from ..model import linearize
from ..simulation import Scenario, parse_faults
from .cosim import cosim_scenario, default_system, write_cosim_run
from .interrupt import interrupt_guard
from .plotting import pyplot
from .report import scenario_table, verdict, write_json, write_text

__all__ = ["standard_campaign", "validate_plant", "ValidationReport", "PlantSwapError", "parse_plant_parameters",
           "settings", "PAIRS", "DEFAULT_SEVERITIES", "REFERENCE_PLANT"]

#: The concurrent complete failures of the campaign.
PAIRS = ((1, 2), (1, 3), (2, 3))
#: Severities of the partial failures (loss of effectiveness rho).
DEFAULT_SEVERITIES = (0.5, 0.25)
#: The component of the SSP system that a swapped plant replaces.
REFERENCE_PLANT = "RobotPlant"


class PlantSwapError(FDIError, ValueError):
    """A validation request that cannot be run (bad plant parameter, unknown plant)."""


def standard_campaign(base=None, fault_time=2.0, seeds=(0,), severities=DEFAULT_SEVERITIES):
    """The standard validation campaign.

    Fault-free; each single complete failure; each concurrent pair of complete
    failures; each single partial failure at every severity in ``severities``;
    all at ``fault_time``, for every noise seed in ``seeds``.

    Parameters
    ----------
    base : Scenario, optional
        Everything but the faults and the seed (operating point, duration,
        diagnoser settings); by default the paper's point, 4 s runs.
    fault_time : float
        [s].
    seeds : sequence of int
    severities : sequence of float
        In (0, 1).

    Returns
    -------
    list of (name, Scenario)

    Examples
    --------
    >>> [name for name, _ in standard_campaign(severities=(0.5,))][:5]
    ['fault-free', 'fault 1', 'fault 2', 'fault 3', 'fault 1+2']
    """
    base = base or Scenario(duration=4.0)
    if not base.duration > fault_time:
        raise ScenarioError(f"fault time {fault_time} s must be before the end of the run ({base.duration} s)")
    if not seeds:
        raise ScenarioError("the campaign needs at least one noise seed")
    for rho in severities:
        if not 0 < rho < 1:
            raise ScenarioError(f"partial-failure severity must be in (0, 1); got {rho}")
    sets = [("fault-free", (), 1.0)]
    sets += [(f"fault {i}", (i,), 1.0) for i in (1, 2, 3)]
    sets += [(f"fault {i}+{j}", (i, j), 1.0) for i, j in PAIRS]
    sets += [(f"partial {i} rho={rho:g}", (i,), rho) for rho in severities for i in (1, 2, 3)]
    out = []
    for seed in seeds:
        for name, acts, rho in sets:
            label = name if len(seeds) == 1 else f"{name} seed={seed}"
            out.append((label, base.with_(faults=parse_faults(list(acts), fault_time, rho), seed=int(seed))))
    return out


def _slug(name):
    return re.sub(r"[^A-Za-z0-9=.]+", "_", name).strip("_")


def parse_plant_parameters(spec):
    """``"coulomb=0.002,M_factor=1.5"`` -> ``{"coulomb": 0.002, "M_factor": 1.5}`` (``true``/``false`` too)."""
    out = {}
    for part in (spec or "").split(","):
        part = part.strip()
        if not part:
            continue
        name, eq, value = part.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name or not value:
            raise PlantSwapError(f"--plant-param entry {part!r} is not of the form NAME=VALUE")
        low = value.lower()
        if low in ("true", "false"):
            out[name] = low == "true"
            continue
        try:
            v = float(value)
        except ValueError:
            raise PlantSwapError(f"--plant-param {name}: {value!r} is not a number or true/false") from None
        out[name] = int(v) if v.is_integer() and "." not in value and "e" not in low else v
    return out


def _check_plant_parameters(params, contract):
    """Every plant parameter must exist in the FMU as a parameter (through the mapping)."""
    md = contract.model_description
    by = {v.name: v for v in md.modelVariables}
    problems = []
    for name in params:
        fmu_name = contract.mapping.get(name, name)
        v = by.get(fmu_name)
        if v is None:
            have = sorted(x.name for x in md.modelVariables if x.causality == "parameter")
            problems.append(f"plant parameter {name!r} does not exist in {contract.path.name}; its parameters are "
                            + ", ".join(have))
        elif v.causality != "parameter":
            problems.append(f"plant parameter {name!r} has causality {v.causality!r} in {contract.path.name}; "
                            "expected 'parameter'")
    if problems:
        raise PlantSwapError("; ".join(problems))


def _check_module_name(contract):
    """A pythonfmu plant named like another component of the system cannot run beside it."""
    md = contract.model_description
    if md is None or md.coSimulation is None or not (md.generationTool or "").startswith("PythonFMU"):
        return
    ident = md.coSimulation.modelIdentifier
    if ident in set(COMPONENTS) - {REFERENCE_PLANT}:
        contract.problems.append(
            f"the plant is a pythonfmu FMU named {ident!r}, like the system's {ident} component: pythonfmu runs "
            "both from one Python module of that name in one process, so they cannot run together; give the "
            "plant's slave class another name")


def _explain(exc):
    """The reason of a co-simulation failure, traced back to the plant where the FMU logs allow.

    A plant that outputs NaN usually steps fine itself; the FMU it feeds (SensorNoise) refuses the
    value.  pythonfmu FMUs in one process may deliver a message to another instance's logger, so
    every log of the run is searched.
    """
    first = str(exc).split("; FMU log:")[0].split("\n")[0]
    logs = list(getattr(exc, "log", [])) + [ln for v in (getattr(exc, "logs", None) or {}).values() for ln in v]
    for line in logs:
        m = re.search(r"input (\w+)_true = (\S+) at t = (\S+) s is not finite", line)
        if m:
            return (f"the plant output {m.group(1)} = {m.group(2)} at t = {m.group(3)} s is not finite "
                    f"(SensorNoise, which the plant feeds, refused it: {first})")
    return first


@dataclass
class ValidationReport:
    """What :func:`validate_plant` did (the content of ``report.json``)."""

    out_dir: Path
    plant: dict
    contract: dict
    settings: dict
    planned: list
    scenarios: list = field(default_factory=list)
    started: float = field(default_factory=time.time)
    setup_error: str = None
    interrupted: bool = False

    @property
    def complete(self):
        return len(self.scenarios) == len(self.planned)

    @property
    def passed(self):
        return sum(1 for s in self.scenarios if s["pass"])

    @property
    def ok(self):
        """Every planned scenario ran and passed."""
        return self.contract.get("ok", False) and self.complete and self.passed == len(self.planned)

    @property
    def verdict(self):
        if not self.contract.get("ok", False):
            return "REJECTED"
        if self.ok:
            return "PASS"
        return "FAIL" if self.complete else "INCOMPLETE"

    def as_dict(self):
        errors = [s["name"] for s in self.scenarios if s["status"] == "error"]
        return {"verdict": self.verdict, "passed": self.passed, "failed": len(self.scenarios) - self.passed,
                "errors": errors, "planned": len(self.planned), "run": len(self.scenarios),
                "complete": self.complete, "plant": self.plant, "contract": self.contract,
                "settings": self.settings, "scenarios": self.scenarios, "planned_scenarios": self.planned,
                "setup_error": self.setup_error, "interrupted": self.interrupted,
                "elapsed": time.time() - self.started}

    def write(self):
        """Write ``report.json`` and ``report.md`` (called after every scenario)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        write_json(self.out_dir / "report.json", self.as_dict())
        write_text(self.out_dir / "report.md", _markdown(self))


def _entry(name, sc, res, wall, rel_dir):
    s = res.summary
    ok, why = verdict(s)
    plant_log = res.cosim.logs.get(REFERENCE_PLANT, []) if res.cosim is not None else []
    return {"name": name, "status": "pass" if ok else "fail", "pass": ok, "reason": why,
            "faulty": s["faulty"], "severity": sc.faults[0].severity if sc.faults else None, "seed": sc.seed,
            "fault_time": s["fault_time"], "latch_times": s["latch_times"], "detection_delay": s["detection_delay"],
            "isolation_delay": s["isolation_delay"], "isolated": s["isolated"], "missed": s["missed"],
            "false_alarms": s["false_alarms"], "wrong_flags": s["wrong_flags"], "stopped": s["stopped"],
            "stop_time": s.get("stop_time"), "peak_pre_fault": s["peak_pre_fault"],
            "peak_post_fault": s["peak_post_fault"],
            "fault_free_margin": max(s["peak_pre_fault"]) / sc.threshold,
            "wall_time": wall, "dir": rel_dir, "plant_log": plant_log[-20:]}


def _error_entry(name, sc, exc, wall):
    return {"name": name, "status": "error", "pass": False, "reason": "co-simulation failed: " + _explain(exc),
            "faulty": sorted(f.actuator for f in sc.faults), "seed": sc.seed,
            "severity": sc.faults[0].severity if sc.faults else None,
            "fault_time": min((f.time for f in sc.faults), default=None), "error": str(exc),
            "component": getattr(exc, "component", None), "fmu_log": list(getattr(exc, "log", [])),
            "fmu_logs": {k: v[-20:] for k, v in (getattr(exc, "logs", None) or {}).items() if v},
            "wall_time": wall}


def _markdown(rep):
    d = rep.as_dict()
    st = rep.settings
    lines = [f"# Plant-swap validation: {rep.plant['name']}", "",
             f"**Verdict: {rep.verdict}** ({rep.passed} of {len(rep.planned)} scenarios pass"
             + ("" if rep.complete else f"; {len(rep.scenarios)} of {len(rep.planned)} run") + ")"
             + (" -- interrupted (Ctrl-C): the scenarios run so far are kept" if rep.interrupted else ""), "",
             f"- plant FMU: `{rep.plant['fmu']}`" + (" (the reference plant)" if rep.plant["reference"] else
                                                     f" in place of {REFERENCE_PLANT}"),
             f"- name mapping: {rep.plant['mapping'] or 'none'}",
             f"- plant parameters set: {rep.plant['parameters'] or 'none (the FMU defaults)'}",
             f"- operating point: phi = {st['point']['phi']} rad, VX = {st['point']['vx']} m/s, "
             f"VY = {st['point']['vy']} m/s, torques {st['torques']} N.m",
             f"- faults at {st['fault_time']} s, runs of {st['duration']} s at h = {st['h']} s, seeds {st['seeds']}, "
             f"partial severities {st['severities']}",
             f"- diagnoser: window {st['window']} s, threshold {st['threshold']:g}, poles {st['poles']}, "
             f"noise variance {st['noise_variance']:g}", ""]
    c = rep.contract
    lines += ["## Plant contract (docs/theory.md §6)", "",
              "The FMU fits the contract." if c["ok"] else "The FMU does **not** fit the contract:"]
    lines += [f"- problem: {p}" for p in c["problems"]] + [f"- warning: {w}" for w in c["warnings"]] + [""]
    if rep.setup_error:
        lines += ["## The co-simulation could not be set up", "", "```", rep.setup_error, "```", ""]
    done = [s for s in rep.scenarios if s["status"] != "error"]
    if done:
        lines += ["## Scenarios", "", scenario_table([(s["name"], s) for s in done]), ""]
        lines += ["Fault-free margin (peak ||r̄_i|| before the fault / threshold, largest over i): "
                  + ", ".join(f"{s['name']}: {s['fault_free_margin']:.2f}" for s in done if not s["faulty"]), ""]
    errs = [s for s in rep.scenarios if s["status"] == "error"]
    if errs:
        lines += ["## Scenarios that failed to run", ""]
        for s in errs:
            lines += [f"### {s['name']}", "", s["reason"], ""]
            logs = dict(s.get("fmu_logs") or {})
            if s["fmu_log"]:
                logs[s["component"]] = s["fmu_log"]
            if not logs:
                lines += ["(no FMU logged anything)", ""]
            for comp, log in logs.items():
                lines += [f"FMU log of {comp}:", "", "```"] + log + ["```", ""]
            if len(logs) and s["component"] not in logs:
                lines += [f"({s['component']} logged nothing itself; pythonfmu FMUs in one process may deliver "
                          "a message to another instance's logger)", ""]
    todo = [n for n in rep.planned if n not in {s["name"] for s in rep.scenarios}]
    if todo:
        lines += ["## Not run (yet)", "", ", ".join(todo), ""]
    if done:
        lines += ["## Residuals", ""]
        if (rep.out_dir / "residuals_overview.png").is_file():
            lines += ["![every scenario's residuals](residuals_overview.png)", ""]
        lines += [f"- [{s['name']}]({s['dir']}/residuals.png)" for s in done if s.get("plot")] + [""]
        lines += [f"![{s['name']}]({s['dir']}/residuals.png)" for s in done if s.get("plot") and not s["pass"]]
        lines += [""]
    lines += [f"_{d['run']} scenario(s) run in {d['elapsed']:.1f} s._", ""]
    return "\n".join(lines)


def _overview_plot(rep, results, path):
    """One small panel per scenario: ``||rbar_i|| / threshold`` for i = 1..3, the threshold at 1."""
    plt = pyplot()
    n = len(results)
    cols = 4
    rows = (n + cols - 1) // cols
    fig, axs = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.0 * rows + 0.4), squeeze=False, sharex=True)
    for ax, (name, res) in zip(axs.ravel(), results):
        thr = res.scenario.threshold
        for i in range(3):
            ax.plot(res.t, res.rnorm[:, i] / thr, lw=0.7, label=f"r{i + 1}")
        ax.axhline(1.0, color="C3", ls="--", lw=0.8)
        ft = res.summary.get("fault_time")
        if ft is not None:
            ax.axvline(ft, color="0.4", ls=":", lw=0.8)
        ax.set_title(name, fontsize=8)
        ax.set_ylim(0, 3)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axs.ravel()[n:]:
        ax.axis("off")
    axs[0][0].legend(fontsize=6, loc="upper left")
    fig.suptitle(f"{rep.plant['name']}: ||r̄_i|| / threshold (clipped at 3)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def settings(base, fault_time, seeds, severities):
    poles = base.poles if base.poles is not None else default_poles(linearize(base.point, base.diagnoser_params), 4)
    return {"point": base.point.as_dict(), "torques": [float(v) for v in base.torques()], "fault_time": fault_time,
            "duration": base.duration, "h": base.h, "seeds": list(seeds), "severities": list(severities),
            "window": base.window, "threshold": base.threshold, "poles": [float(np.real(p)) for p in poles],
            "noise_variance": base.noise_variance, "stop": base.stop, "stop_delay": base.stop_delay,
            "design_params": base.diagnoser_params.as_dict()}


def _resolve_plant(plant_fmu, fmu_dir, build):
    """``(path, name, reference)``: None is the reference plant; a name of fmu_src/ is built into ``fmu_dir``.

    ``build="missing"`` builds only FMUs that are not there; ``"stale"`` also rebuilds those older
    than their sources (what the command line does: rebuilding FMUs that this process has already
    loaded is not safe with pythonfmu, so a library caller gets the files as they are).
    """
    fmu_dir = Path(fmu_dir)

    def need(names):
        if build == "stale":
            return ensure_fmus(fmu_dir, names=names)
        missing = [n for n in names if not (fmu_dir / f"{n}.fmu").is_file()]
        if missing:
            build_fmus(fmu_dir, names=missing)
        return {n: fmu_dir / f"{n}.fmu" for n in names}

    need(list(COMPONENTS))
    if plant_fmu is None:
        return fmu_dir / f"{REFERENCE_PLANT}.fmu", REFERENCE_PLANT, True
    p = Path(plant_fmu)
    if not p.exists() and p.suffix == "" and str(plant_fmu) in discover():
        return need([str(plant_fmu)])[str(plant_fmu)], str(plant_fmu), False
    return p, p.stem, False


def validate_plant(plant_fmu=None, out_dir="out/validate", point=None, fault_time=2.0, seeds=(0,),
                   severities=DEFAULT_SEVERITIES, base=None, mapping=None, plant_parameters=None, fmu_dir="fmus",
                   order="gauss-seidel", plots="failed", only=None, build="missing", progress=None,
                   timeout=None):
    """Validate the diagnoser on a plant FMU: contract check, then the standard campaign by co-simulation.

    Parameters
    ----------
    plant_fmu : str or Path, optional
        The plant FMU; None: the reference ``RobotPlant``; the name of a plant
        in ``fmu_src/`` (``RobotPlantLinear``, ``RobotPlantHiFi``): built into
        ``fmu_dir`` if needed.
    out_dir : str or Path
        Where ``report.json``, ``report.md`` and ``scenarios/`` go.
    point : fdi.model.OperatingPoint, optional
        Operating point (design point, initial state, commanded torques);
        default: ``base.point`` (the paper's).
    fault_time : float
        [s] (2).
    seeds : sequence of int
    severities : sequence of float
        Partial-failure severities in (0, 1).
    base : fdi.simulation.Scenario, optional
        The diagnoser's settings and the run length (``window``, ``threshold``,
        ``poles``, ``duration``, ``h``, ``noise_variance``, ``stop``,
        ``design_params``); default: ``Scenario(duration=4.0)``.
    mapping : dict, optional
        ``{contract name: FMU name}`` (see :mod:`fdi.fmi.contract`).
    plant_parameters : dict, optional
        Parameters to set on the plant FMU, e.g. ``{"coulomb": 0.002}`` (contract
        names are mapped).
    fmu_dir : str or Path
        Folder with the five FMUs of the system (built if needed).
    order : str
        Step order of the master (see :mod:`fdi.fmi.master`).
    plots : {"failed", "all"}
        Which scenarios get their own ``residuals.png`` (a figure costs about a
        second); ``residuals_overview.png`` always shows every scenario.
    only : sequence of str, optional
        Run only the campaign's scenarios of these names (e.g. ``["fault-free",
        "fault 1"]``).
    build : {"missing", "stale"}
        Build the system's FMUs (and a named shipped plant) into ``fmu_dir`` when
        missing, or also when older than their sources (``fdi validate`` does that).
    progress : callable, optional
        ``progress(i, n, entry)`` after every scenario.
    timeout : float, optional
        Seconds one FMU call may take (:class:`fdi.fmi.master.CoSimulation`): a plant that
        hangs is stopped and that scenario is an error; default ``default_timeout()``.

    Returns
    -------
    ValidationReport
        ``.ok`` is True only if every scenario ran and passed.

    Raises
    ------
    fdi.fmi.contract.PlantContractError
        The FMU does not fit the contract (``report.json`` and ``report.md``
        are written first, with every problem).
    PlantSwapError
        A plant parameter the FMU does not have.
    """
    if plots not in ("failed", "all"):
        raise PlantSwapError(f"plots must be 'failed' or 'all'; got {plots!r}")
    out_dir = Path(out_dir)
    base = base or Scenario(duration=4.0)
    if point is not None:
        base = base.with_(point=point)
    campaign = standard_campaign(base, fault_time, seeds, severities)
    if only is not None:
        if not list(only):
            raise PlantSwapError("only = []: names no scenario; expected some of "
                                 + ", ".join(n for n, _ in campaign) + " (or None for all)")
        names = [n for n, _ in campaign]
        unknown = [n for n in only if n not in names]
        if unknown:
            raise PlantSwapError(f"scenario {unknown[0]!r} is not in the campaign; expected some of "
                                 + ", ".join(names))
        campaign = [(n, sc) for n, sc in campaign if n in set(only)]
    if build not in ("missing", "stale"):
        raise PlantSwapError(f"build must be 'missing' or 'stale'; got {build!r}")
    path, name, reference = _resolve_plant(plant_fmu, fmu_dir, build)
    mapping = dict(mapping or {})
    plant_parameters = dict(plant_parameters or {})
    contract = check_plant(path, mapping)
    _check_module_name(contract)
    rep = ValidationReport(out_dir, {"fmu": str(path), "name": name, "reference": reference, "mapping": mapping,
                                     "parameters": plant_parameters}, contract.as_dict(),
                           settings(base, fault_time, seeds, severities), [n for n, _ in campaign])
    rep.write()
    contract.raise_for_problems()
    _check_plant_parameters(plant_parameters, contract)
    extra = {f"{REFERENCE_PLANT}.{k}": v for k, v in plant_parameters.items()}
    results = []
    with interrupt_guard() as interrupt:   # one Ctrl-C stops the campaign, even inside an FMU
        try:
            _run_validation(rep, campaign, path, mapping, fmu_dir, extra, plots, name, progress, out_dir, results,
                            interrupt, timeout)
        except KeyboardInterrupt:
            interrupt.ack()
            if not rep.interrupted:  # during the set-up: the report says so too
                rep.interrupted = True
                rep.write()
            raise
    return rep


def _run_validation(rep, campaign, path, mapping, fmu_dir, extra, plots, name, progress, out_dir, results,
                    interrupt, timeout=None):
    try:
        cs = CoSimulation(default_system(), fmus=fmu_dir, replace={REFERENCE_PLANT: path},
                          mapping={REFERENCE_PLANT: mapping} if mapping else None, timeout=timeout)
    except CosimError as exc:  # the system cannot be set up with this plant: say why in the report too
        if interrupt.hit:
            raise KeyboardInterrupt from None
        rep.setup_error = str(exc)
        rep.write()
        raise
    try:
        for i, (sname, sc) in enumerate(campaign):
            t = time.perf_counter()
            try:
                res = cosim_scenario(sc, cosim=cs, parameters=extra)
            except CosimError as exc:
                if interrupt.hit:  # the Ctrl-C, caught by an FMU: not the plant's failure
                    raise KeyboardInterrupt from None
                entry = _error_entry(sname, sc, exc, time.perf_counter() - t)
            else:
                rel = f"scenarios/{_slug(sname)}"
                entry = _entry(sname, sc, res, time.perf_counter() - t, rel)
                entry["plot"] = plots == "all" or not entry["pass"]
                write_cosim_run(res, out_dir / rel, title=f"{name}: {sname}", extra={"plant": rep.plant},
                                plot=entry["plot"])
                results.append((sname, res))
            rep.scenarios.append(entry)
            rep.write()
            if progress is not None:
                progress(i + 1, len(campaign), entry)
    except KeyboardInterrupt:
        interrupt.ack()
        rep.interrupted = True   # report.json keeps every scenario done, and says the campaign was cut short
        raise
    finally:
        cs.close()
        if results:
            _overview_plot(rep, results, out_dir / "residuals_overview.png")
        rep.write()


