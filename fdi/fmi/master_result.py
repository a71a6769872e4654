"""The co-simulation master's errors, its result, and the progress words of its FMU calls (:mod:`fdi.fmi.master`)."""

from dataclasses import dataclass, field

import numpy as np

from ..exceptions import FDIError

__all__ = ["CosimError", "CosimResult"]

_STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
_FATAL = 4
_LOG_KEEP = 200
#: The FMI 3.0 value types the master reads, writes or sets (``fmi3Get<type>``, ``fmi3Set<type>``).
FMI3_TYPES = ("Float64", "Float32", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64",
              "Boolean", "String")

#: FMU calls by number, for the progress word a host shares with the caller
_CALLS = ("(no FMU call)", "loading the binary", "fmi2Instantiate", "fmi2SetupExperiment", "fmi2SetReal",
          "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2EnterInitializationMode",
          "fmi2ExitInitializationMode", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2DoStep",
          "fmi2Terminate", "fmi2FreeInstance", "fmi2GetBooleanStatus", "fmi2GetRealStatus",
          "fmi3InstantiateCoSimulation", "fmi3EnterInitializationMode", "fmi3ExitInitializationMode", "fmi3DoStep",
          "fmi3Terminate", "fmi3FreeInstance") + tuple(f"fmi3{d}{t}" for t in FMI3_TYPES for d in ("Set", "Get"))
_CALL_ID = {n: i for i, n in enumerate(_CALLS)}


def _code(k, ci, call):
    """The progress word: macro step ``k`` (-1: set-up and initialisation), component index, call."""
    return ((k + 2) << 24) | (ci << 8) | _CALL_ID[call]


def _decode(code):
    return (code >> 24) - 2, (code >> 8) & 0xFFFF, code & 0xFF


class CosimError(FDIError, RuntimeError):
    """A co-simulation cannot be set up or an FMU call failed.

    Attributes
    ----------
    component : str or None
        The component concerned.
    log : list of str
        The FMU's log messages (for a failing call).
    logs : dict
        Every component's log messages, for a run that failed (``{}`` otherwise).
    """

    def __init__(self, message, component=None, log=()):
        super().__init__(message)
        self.component = component
        self.log = list(log)
        self.logs = {}

    def state(self):
        """What it takes to raise it again in another process."""
        return {"message": str(self), "component": self.component, "log": self.log, "logs": self.logs}

    @classmethod
    def from_state(cls, st):
        exc = cls(st["message"], st.get("component"), st.get("log", ()))
        exc.logs = dict(st.get("logs") or {})
        return exc


@dataclass
class CosimResult:
    """The record of one co-simulation run.

    Attributes
    ----------
    data : numpy.ndarray
        Structured array, ``time`` first, then one field per recorded variable
        (``"Component.variable"``); ``N + 1`` rows, ``t0 .. t0 + N h``, or fewer when an FMU
        ended the simulation (:attr:`terminated_by`): then the last row is the macro step it ended in.
    order : str or list
    step : float
    wall_time : float
        Seconds spent in the stepping loop (instantiation and initialisation excluded).
    step_times : dict
        Seconds spent inside each component's ``fmi2DoStep`` or ``fmi3DoStep`` in the loop (the compiled loop
        times every step, or for an FMU whose steps take under 2 us one macro step in
        :data:`fdi.fmi.steploop.TIME_EVERY`, scaled).
    init_time : float
        Seconds to instantiate, parameterise and initialise the FMUs.
    logs : dict
        Each component's FMU log messages.
    loop : str
        ``"compiled"``: the macro steps ran in the compiled loop (:mod:`fdi.fmi.steploop`); ``"python"``: in
        the master's Python loop (no C compiler, or ``FDI_STEP_LOOP=python``).  Both make the same calls.
    terminated_by : str or None
        The component whose FMU ended the simulation (FMI 2: ``fmi2DoStep`` returned ``fmi2Discard``
        and ``fmi2GetBooleanStatus(fmi2Terminated)`` is true; FMI 3: ``fmi3DoStep`` set
        ``terminateSimulation``); None when the run reached its stop time.
    stop_time : float or None
        Where the run ended: the stop time, or the time the terminating FMU reached (its last
        successful time; the rows stay on the grid ``t0 + k h``).
    """

    data: np.ndarray
    order: object
    step: float
    wall_time: float
    step_times: dict
    init_time: float = 0.0
    logs: dict = field(default_factory=dict)
    loop: str = "python"
    terminated_by: str = None
    stop_time: float = None

    @property
    def steps(self):
        return len(self.data) - 1

    @property
    def overhead(self):
        """Wall time of the loop divided by the summed ``do_step`` time of the FMUs."""
        s = sum(self.step_times.values())
        return self.wall_time / s if s > 0 else float("nan")

    def __getitem__(self, name):
        return self.data[name]


class _Failed(Exception):
    """An FMI call in the loop returned error or fatal (or, ``problem``, did what the master declined)."""

    def __init__(self, inst, function, status=3, problem=None):
        super().__init__(function)
        self.inst, self.function = inst, function
        self.status = status
        self.label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        self.problem = problem or f"{function} failed with status {self.label}"


class _NonFinite(Exception):
    """A Real output the master read is NaN or infinite."""

    def __init__(self, inst, comp):
        super().__init__(comp)
        self.inst, self.comp = inst, comp


def _one_line(text):
    return " ".join(str(text).split())

