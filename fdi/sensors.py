"""Sensor faults: what a failing odometry, heading or rate sensor does to the measurement.

A sensor fault acts on one measured channel (a state of :data:`fdi.model.STATE_NAMES`
that ``C`` measures) from its onset time ``t_f`` on, at the samples ``k >= k_f``
(``k_f`` the first sample with ``k h >= t_f``, :func:`fdi.evaluation.fault_step`).
With ``y_k = C x_k + v_k`` the healthy measurement (``v_k`` the noise sample) the
faulty channel ``a`` reads:

``bias`` (a step)
    ``y_k[a] + size``, ``size`` in the channel's unit;
``drift`` (a ramp)
    ``y_k[a] + size (t_k - t_f)``, ``size`` in the channel's unit per second,
    ``t_k = k h``;
``stuck`` (a frozen value)
    the reading of the last sample before the onset, ``y_{k_f - 1}[a]`` (the
    reading of sample 0 for an onset at 0), ``size`` unused (0);
``noise`` (more noise)
    ``y_k[a] + (size - 1) v_k[a]``: the channel's noise multiplied by ``size``
    (a factor, at least 1; it needs a noise variance above zero).

Every consumer of the measurement sees the faulty value: the diagnoser and the
tracking controller alike, as on a robot.  One fault per channel; faults on
several channels at once are allowed.

:func:`apply_sensor_faults` is the one-sample kernel the compiled engine runs;
:class:`SensorFaults` is the online object the reference engine and the
``SensorNoise`` FMU step, with the same arithmetic in the same order.
"""

from dataclasses import dataclass

import numpy as np

from ._checks import finite_scalar
from ._jit import kernel
from .evaluation import fault_step
from .exceptions import ScenarioError
from .model import STATE_NAMES

__all__ = ["SENSOR_FAULT_KINDS", "SensorFault", "SensorFaults", "parse_sensor_faults", "apply_sensor_faults",
           "sensor_fault_arrays", "describe"]

#: The kinds of sensor fault, by their code in the kernels and the FMUs (0 is "no fault").
SENSOR_FAULT_KINDS = ("bias", "drift", "stuck", "noise")
_UNITS = dict(zip(STATE_NAMES, ("m", "m", "rad", "m/s", "m/s", "rad/s")))


@dataclass(frozen=True)
class SensorFault:
    """A fault of the sensor of one channel (module docstring).

    Parameters
    ----------
    channel : str
        The measured state, one of :data:`fdi.model.STATE_NAMES`.
    kind : {"bias", "drift", "stuck", "noise"}
    time : float
        Onset [s], at least 0.
    size : float
        ``bias``: the offset [channel unit]; ``drift``: the rate [unit/s];
        ``stuck``: unused, 0; ``noise``: the factor on the noise's standard deviation (>= 1).

    Examples
    --------
    >>> SensorFault("VX", "bias", 10.0, 0.005)
    SensorFault(channel='VX', kind='bias', time=10.0, size=0.005)
    """

    channel: str
    kind: str
    time: float = 10.0
    size: float = 0.0

    def __post_init__(self):
        if self.channel not in STATE_NAMES:
            raise ScenarioError(f"sensor fault channel {self.channel!r} is not a state; expected one of "
                                f"{', '.join(STATE_NAMES)}")
        if self.kind not in SENSOR_FAULT_KINDS:
            raise ScenarioError(f"sensor fault kind {self.kind!r} on {self.channel} is not known; expected one of "
                                f"{', '.join(SENSOR_FAULT_KINDS)}")
        what = f"sensor fault ({self.kind} on {self.channel})"
        object.__setattr__(self, "time", finite_scalar(f"onset time of the {what}", self.time, low=0.0))
        size = finite_scalar(f"size of the {what}", self.size)
        if self.kind == "stuck" and size != 0.0:
            raise ScenarioError(f"size of the {what} is {size:g}; a stuck sensor repeats its last reading and takes "
                                "no size (expected 0)")
        if self.kind == "noise" and size < 1.0:
            raise ScenarioError(f"size of the {what} is {size:g}; expected the factor on the noise's standard "
                                "deviation, at least 1")
        if self.kind in ("bias", "drift") and size == 0.0:
            raise ScenarioError(f"size of the {what} is 0: no fault; expected a non-zero "
                                + ("offset" if self.kind == "bias" else "rate"))
        object.__setattr__(self, "size", size)

    @property
    def code(self):
        """The kind's code in the kernels and the FMUs (1 bias, 2 drift, 3 stuck, 4 noise)."""
        return SENSOR_FAULT_KINDS.index(self.kind) + 1

    @property
    def unit(self):
        """Unit of ``size``."""
        u = _UNITS[self.channel]
        return {"bias": u, "drift": f"{u}/s", "stuck": "-", "noise": "-"}[self.kind]

    def as_dict(self):
        return {"channel": self.channel, "kind": self.kind, "time": self.time, "size": self.size}

    def __str__(self):
        tail = "" if self.kind == "stuck" else f":{self.size:g}"
        return f"{self.channel}:{self.kind}:{self.time:g}{tail}"


def parse_sensor_faults(spec):
    """Sensor faults from text: ``"CHANNEL:KIND:TIME[:SIZE]"``, several separated by commas.

    ``""``, ``"none"`` or None: no sensor fault.  A list of such strings, of
    :class:`SensorFault` or of their ``as_dict()`` is accepted too.

    Examples
    --------
    >>> parse_sensor_faults("VX:bias:10:0.005,phi:stuck:12")
    (SensorFault(channel='VX', kind='bias', time=10.0, size=0.005), SensorFault(channel='phi', kind='stuck', time=12.0, size=0.0))
    """
    if spec is None:
        return ()
    if isinstance(spec, str):
        s = spec.strip()
        if s.lower() in ("", "none", "-"):
            return ()
        spec = [p for p in s.split(",") if p.strip()]
    out = []
    for item in spec:
        if isinstance(item, SensorFault):
            out.append(item)
        elif isinstance(item, dict):
            unknown = set(item) - {"channel", "kind", "time", "size"}
            if unknown:
                raise ScenarioError(f"sensor fault {item!r} has unknown fields {sorted(unknown)}; expected channel, "
                                    "kind, time and size")
            out.append(SensorFault(**item))
        elif isinstance(item, str):
            parts = [p.strip() for p in item.strip().split(":")]
            if len(parts) not in (3, 4):
                raise ScenarioError(f"sensor fault {item.strip()!r} is not CHANNEL:KIND:TIME[:SIZE] (such as "
                                    "VX:bias:10:0.005 or phi:stuck:12)")
            nums = []
            for name, text in zip(("time", "size"), parts[2:]):
                try:
                    nums.append(float(text))
                except ValueError:
                    raise ScenarioError(f"sensor fault {item.strip()!r}: {name} {text!r} is not a number") from None
            out.append(SensorFault(parts[0], parts[1], *nums))
        else:
            raise ScenarioError(f"sensor fault {item!r} is not CHANNEL:KIND:TIME[:SIZE], a SensorFault or a dict")
    channels = [f.channel for f in out]
    twice = sorted({c for c in channels if channels.count(c) > 1})
    if twice:
        raise ScenarioError(f"sensor faults name {', '.join(twice)} more than once; expected one fault per channel")
    return tuple(out)


def sensor_fault_arrays(faults, measured, h):
    """The per-output arrays the kernels take: ``(kind, k_f, t_f, size)``, each of length ``p``.

    Parameters
    ----------
    faults : sequence of SensorFault
    measured : sequence of str
        Names of the measured states in the order of ``y``.
    h : float
        Sample time [s].

    Raises
    ------
    ScenarioError
        A fault's channel is not measured.
    """
    measured = tuple(measured)
    p = len(measured)
    kind = np.zeros(p, dtype=np.int64)
    k0 = np.full(p, np.iinfo(np.int64).max, dtype=np.int64)
    t0 = np.zeros(p)
    size = np.zeros(p)
    for f in faults:
        if f.channel not in measured:
            raise ScenarioError(f"sensor fault on {f.channel}, which is not measured (the measurement is "
                                f"{', '.join(measured) or 'empty'}); expected a fault on a measured channel")
        a = measured.index(f.channel)
        kind[a], k0[a], t0[a], size[a] = f.code, fault_step(f.time, h), f.time, f.size
    return kind, k0, t0, size


@kernel
def apply_sensor_faults(k, h, y, v, kind, k0, t0, size, last):
    """Apply the sensor faults at sample ``k`` to ``y`` in place (module docstring).

    ``v`` is the noise sample in ``y``; ``last`` (p) keeps each stuck channel's
    last healthy reading between calls.
    """
    for a in range(y.shape[0]):
        c = kind[a]
        if c == 0:
            continue
        if k < k0[a]:
            if c == 3:
                last[a] = y[a]
            continue
        if c == 1:
            y[a] = y[a] + size[a]
        elif c == 2:
            y[a] = y[a] + size[a] * (k * h - t0[a])
        elif c == 3:
            if k == 0:
                last[a] = y[a]
            y[a] = last[a]
        else:
            y[a] = y[a] + (size[a] - 1.0) * v[a]


class SensorFaults:
    """Sensor faults on a measurement, applied sample by sample (the reference of the compiled engine).

    Parameters
    ----------
    faults : sequence of SensorFault
    measured : sequence of str
        Names of the measured states in the order of ``y``.
    h : float
        Sample time [s].
    noise_variance : float, optional
        Variance of the measurement noise; a ``noise`` fault is refused without noise to multiply.
    """

    def __init__(self, faults, measured, h, noise_variance=None):
        self.faults = parse_sensor_faults(faults)
        self.h = float(h)
        if noise_variance is not None and noise_variance <= 0.0:
            more = [f.channel for f in self.faults if f.kind == "noise"]
            if more:
                raise ScenarioError(f"sensor fault 'noise' on {', '.join(more)} multiplies the measurement noise, "
                                    f"but the noise variance is {noise_variance:g}; expected a variance above 0")
        self.kind, self.k0, self.t0, self.size = sensor_fault_arrays(self.faults, measured, self.h)
        self.reset()

    def reset(self):
        self.last = np.zeros(self.kind.size)

    def __bool__(self):
        return bool(self.faults)

    def apply(self, k, y, v):
        """The faulty measurement at sample ``k`` from the healthy ``y`` with noise sample ``v`` (a new array)."""
        y = np.array(y, dtype=float)
        apply_sensor_faults(k, self.h, y, np.asarray(v, dtype=float), self.kind, self.k0, self.t0, self.size,
                            self.last)
        return y

    def apply_rows(self, Y, V):
        """:meth:`apply` over the rows of ``Y`` (N x p), sample 0 first; a new array (the state is reset first)."""
        self.reset()
        Y = np.array(Y, dtype=float)
        V = np.asarray(V, dtype=float)
        for k in range(Y.shape[0]):
            apply_sensor_faults(k, self.h, Y[k], V[k], self.kind, self.k0, self.t0, self.size, self.last)
        return Y


def describe(faults):
    """One line per fault, for reports: ``"VX bias +0.005 m/s from 10 s"``."""
    out = []
    for f in faults:
        what = {"bias": f"bias {f.size:+g} {f.unit}", "drift": f"drift {f.size:+g} {f.unit}",
                "stuck": "stuck", "noise": f"noise x{f.size:g}"}[f.kind]
        out.append(f"{f.channel} {what} from {f.time:g} s")
    return out
