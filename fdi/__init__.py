"""fdi: fault detection and isolation for a three-wheel omnidirectional robot.

The public names of the core modules (``fdi.design``, ``fdi.simulate``, ``fdi.OperatingPoint``, ...) are
loaded on first use: ``import fdi`` costs the standard library alone, and a program (or an FMU) that uses
the model pays for numpy only, not for scipy, Numba or a plotting stack it never touches.
"""
import sys as _sys
import types as _types
from importlib import import_module as _import_module

from ._startup import begin as _begin

if __name__ == "fdi":  # the fdi command: a Ctrl-C while the modules load exits with one line (fdi/_startup.py)
    _begin()

__version__ = "0.1.0"

#: module -> the public names it gives the package (its ``__all__``; tests/test_design.py holds them equal)
EXPORTS = {
    "design": ["zoh", "ResidualGenerator", "DiagnoserDesign", "IsolabilityReport", "GeneratorAnalysis",
               "DiscreteGenerator", "fault_signatures", "analyze_isolability", "design_generator", "design_bank",
               "design", "default_poles", "discretize", "use_placement_cache",
               "placement_cache"],
    "evaluation": ["EVALUATIONS", "MovingAverage", "WindowGLR", "glr_statistic", "glr_weights", "OnlineDiagnoser", "Supervisor", "TrackingSupervisor", "FaultInjector",
                   "SensorNoise", "Fault", "calibrate_threshold", "summarize", "window_samples", "fault_step"],
    "exceptions": ["FDIError", "DimensionError", "DesignError", "IsolabilityError", "ScenarioError"],
    "geometry": ["orth", "kernel", "image", "subspace_sum", "intersection", "preimage", "complement", "dim",
                 "contains", "same_subspace", "SubspaceIteration", "infimal_conditioned_invariant",
                 "infimal_unobservability_subspace", "unobservable_subspace"],
    "model": ["RobotParams", "Coefficients", "OperatingPoint", "LinearModel", "Robot", "STATE_NAMES", "INPUT_NAMES",
              "T_U", "torques_to_U", "U_to_torques", "equilibrium_torques", "linearize", "PAPER_TORQUES"],
    "plants": ["WHEEL_ANGLES", "wheel_jacobian", "wheel_speeds", "NominalPlant", "LinearPlant", "HiFi", "HiFiPlant",
               "make_plant"],
    "simulation": ["SCHEMES", "GLR_THRESHOLD", "COSIM_RECORD_SIGNALS", "Scenario", "SimulationResult", "simulate", "bank_arrays",
                   "parse_faults", "paper_scenarios", "run_kernel", "run_summary", "footprint", "severity_of",
                   "tracking_of", "tracking_from_traces", "accommodation_summary", "sensor_summary"],
    "severity": ["SeverityEstimate", "estimate_severity", "severity_over_time", "OnlineSeverity", "residual_covariance",
                 "autocovariances", "window_covariance"],
}
_HOME = {name: module for module, names in EXPORTS.items() for name in names}
__all__ = sorted(_HOME)


def __getattr__(name):
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module 'fdi' has no attribute {name!r}")
    value = getattr(_import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOME))


class _Package(_types.ModuleType):
    """The import system binds a submodule to its name in the package when it loads; where a public name is
    also a submodule's (``fdi.design``, the function, and ``fdi/design.py``), the public name stays."""

    def __setattr__(self, name, value):
        if (isinstance(value, _types.ModuleType) and value.__name__ == f"{__name__}.{name}"
                and _HOME.get(name) == name):
            value = getattr(value, name)
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package
