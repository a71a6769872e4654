"""SensorNoise: seeded Gaussian measurement noise on the six states.

do_step(t, h) outputs y = x_true + v_k at t, with v_k one draw of 6 values from
fdi.evaluation.SensorNoise (numpy default_rng(seed).normal(0, sqrt(variance), 6)) per sample: the
same stream fdi simulate draws for the same seed, so co-simulation sees the same noise sample
by sample.  A communication step n h takes n samples (n draws) with x_true held and outputs the
last, x_true + v_(k+n-1): the stream stays that of the samples.  Before the first step the
outputs are the true inputs without noise (no draw is spent).  Reset or re-instantiation
restarts the stream.

Sensor faults (fdi.sensors): per channel <name>_fault (0 none, 1 bias, 2 drift, 3 stuck, 4 more noise),
<name>_fault_time (onset, s) and <name>_fault_size (bias: offset in the channel's unit; drift: rate per
second; stuck: 0; noise: the factor on the noise's standard deviation) act on the measured value after the
noise, at the samples t_k = k h >= onset, as fdi simulate's sensor_faults do: every FMU reading y (the
Diagnoser, the Supervisor's controller) sees the faulty value.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability

try:  # in an FMU: fdi/fmi/bundle.py of its resources/ runs the fdi bundled there (docs/fmus.md)
    from _fdi_fmu_loader import load as _load_bundle
except ModuleNotFoundError:
    _load_bundle = None
bundle = _load_bundle() if _load_bundle else None
if bundle is None:  # building from fmu_src/: the fdi that builds it
    from fdi.fmi import bundle

with bundle.bundled_fdi():
    from fdi.evaluation import SensorNoise as Noise
    from fdi.exceptions import ScenarioError
    from fdi.sensors import SENSOR_FAULT_KINDS, SensorFault, SensorFaults
    from fdi.fmi.slave import (
        DEFAULT_EXPERIMENT,
        STATE_DESCRIPTIONS,
        check_step,
        finite_inputs,
        fmi_boundary,
        integer,
        reals,
        sample_time,
        sample_time_parameter,
    )
    from fdi.model import STATE_NAMES

TRUE_NAMES = tuple(n + "_true" for n in STATE_NAMES)
KIND_CODES = ", ".join(f"{i + 1} {k}" for i, k in enumerate(SENSOR_FAULT_KINDS))


@fmi_boundary
class SensorNoise(Fmi2Slave):
    """Measurement noise: true state in, measured state out."""

    author = "fdi"
    description = ("Seeded Gaussian measurement noise (fdi.evaluation.SensorNoise): y = x_true + v_k, one draw "
                   "of 6 per communication step")
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = reals(self, TRUE_NAMES, [f"true {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                       Fmi2Causality.input)
        self.y = reals(self, STATE_NAMES, [f"measured {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                       Fmi2Causality.output, variability=Fmi2Variability.discrete)
        self.var = reals(self, ("variance",), [("variance of the noise on each output, in that output's "
                                                "unit squared [-]")], Fmi2Causality.parameter, start=(1e-6,),
                         variability=Fmi2Variability.fixed)
        integer(self, "seed", "seed of the noise stream, a non-negative integer [-]", Fmi2Causality.parameter,
                start=0, variability=Fmi2Variability.fixed)
        #: ModelStructure/InitialUnknowns: before the first step y = x_true.
        self.initial_dependencies = {n: [t] for n, t in zip(STATE_NAMES, TRUE_NAMES)}
        self.noise = None
        self.faults = None
        self.h = sample_time_parameter(self)
        # the sensor faults, registered after h so that the variables before keep their value references
        for n in STATE_NAMES:
            integer(self, f"{n}_fault", f"sensor fault of the measured {n}: 0 none, {KIND_CODES} [-]",
                    Fmi2Causality.parameter, start=0, variability=Fmi2Variability.fixed)
        self.fault_time = reals(self, tuple(f"{n}_fault_time" for n in STATE_NAMES),
                                [f"onset of the sensor fault of {n} [s]" for n in STATE_NAMES],
                                Fmi2Causality.parameter, start=(0.0,) * 6, variability=Fmi2Variability.fixed)
        self.fault_size = reals(self, tuple(f"{n}_fault_size" for n in STATE_NAMES),
                                [f"size of the sensor fault of {n}: bias offset, drift rate per second, 0 when "
                                 "stuck, factor on the noise's standard deviation [-]" for n in STATE_NAMES],
                                Fmi2Causality.parameter, start=(0.0,) * 6, variability=Fmi2Variability.fixed)

    def exit_initialization_mode(self):
        sample_time(self.h[0])
        if self.seed < 0:
            raise ScenarioError(f"seed must be a non-negative integer; got {self.seed}")
        self.noise = Noise(self.var[0], self.seed, len(STATE_NAMES))
        faults = []
        for a, n in enumerate(STATE_NAMES):
            code = getattr(self, f"{n}_fault")
            if not 0 <= code <= len(SENSOR_FAULT_KINDS):
                raise ScenarioError(f"{n}_fault is {code}; expected 0 (none) or {KIND_CODES}")
            if code:
                faults.append(SensorFault(n, SENSOR_FAULT_KINDS[code - 1], float(self.fault_time[a]),
                                          float(self.fault_size[a])))
        h = float(self.h[0])
        self.faults = SensorFaults(faults, STATE_NAMES, h, self.var[0]) if faults else None
        self.y[:] = self.x

    def do_step(self, current_time, step_size):
        n = check_step(current_time, step_size, float(self.h[0]))
        finite_inputs(TRUE_NAMES, self.x, current_time)
        if self.faults is None:
            for _ in range(n - 1):  # the samples before the last: their draws are spent, their outputs not seen
                self.noise.sample()
            self.y[:] = self.x + self.noise.sample()
            return True
        k0 = int(round(current_time / self.faults.h))   # the sample index of t (the master's t_k = k h)
        for i in range(n):  # every sample: a stuck channel keeps the reading before its onset
            v = self.noise.sample()
            y = self.faults.apply(k0 + i, self.x + v, v)
        self.y[:] = y
        return True


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
