"""Compile fdi's Numba kernels into their disk cache once, before the test suite (scripts/test.sh).

On a fresh checkout the cache is empty, and every process that reaches a kernel before another has written it
compiles it too: both test workers and the CLI processes and campaign workers they start (about 11 s of CPU each
for the closed loop).  One process compiling them first costs that once.
"""
import numpy as np

from fdi import identification
from fdi.simulation import Scenario, simulate
from fdi.trajectory import Line

simulate(Scenario(duration=0.01))                                  # the closed loop (every mode is one signature)
simulate(Scenario(duration=0.01, trajectory=Line(0.02), on_fault="compensate"))
y = np.zeros((4, 6))
identification._simulate(np.r_[np.ones(14), 0.01], y, np.zeros((4, 3)), 1e-3)   # the identification model
