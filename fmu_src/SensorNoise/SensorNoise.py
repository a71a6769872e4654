"""SensorNoise: seeded Gaussian measurement noise on the six states.

do_step(t, dt) outputs y = x_true + v_k at t, with v_k one draw of 6 values from
fdi.evaluation.SensorNoise (numpy default_rng(seed).normal(0, sqrt(variance), 6)) per step: the
same stream fdi simulate draws for the same seed, so co-simulation sees the same noise sample
by sample.  Before the first step the outputs are the true inputs without noise (no draw is
spent).  Reset or re-instantiation restarts the stream.
"""

import sys
from pathlib import Path

_RESOURCES = str(Path(__file__).resolve().parent)
if sys.path[:1] != [_RESOURCES]:  # run the fdi bundled in resources/, the code that was tested
    sys.path.insert(0, _RESOURCES)

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability  # noqa: E402

from fdi.evaluation import SensorNoise as Noise  # noqa: E402
from fdi.exceptions import ScenarioError  # noqa: E402
from fdi.fmi.slave import (  # noqa: E402
    DEFAULT_EXPERIMENT,
    STATE_DESCRIPTIONS,
    check_step,
    finite_inputs,
    fmi_boundary,
    integer,
    reals,
)
from fdi.model import STATE_NAMES  # noqa: E402

TRUE_NAMES = tuple(n + "_true" for n in STATE_NAMES)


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

    def exit_initialization_mode(self):
        if self.seed < 0:
            raise ScenarioError(f"seed must be a non-negative integer; got {self.seed}")
        self.noise = Noise(self.var[0], self.seed, len(STATE_NAMES))
        self.y[:] = self.x

    def do_step(self, current_time, step_size):
        check_step(current_time, step_size)
        finite_inputs(TRUE_NAMES, self.x, current_time)
        self.y[:] = self.x + self.noise.sample()
        return True
