"""Diagnoser: the bank of Massoumnia residual generators with residual evaluation and latched flags.

At initialisation (exit_initialization_mode) it designs its generators from its parameters,
exactly as fdi does, with one of two schemes chosen by the Boolean parameter `decoupled`:

* false (the default): the fixed-point bank.  The robot (Rw..K) is linearised at the design point
  (op_phi, op_VX, op_VY with the torques op_tau1..3, or the equilibrium torques there when
  op_equilibrium is true) with fdi.model.linearize, one generator per actuator is synthesised with
  fdi.design.design_bank and the poles pole1..pole4, and the filters are discretised exactly
  (zero-order hold) at the sample time h; they start at w_i(0) = P_i x0 with x0 = (X0..Vphi0) and
  step as fdi.evaluation.OnlineDiagnoser.  Exact near the design point only.
* true: the body-frame ("decoupled") bank of fdi.decoupling, which holds at every heading and
  speed: fdi.decoupling.design_moving_bank on the body-frame model with the same parameters and
  poles, discretised at h, stepped as fdi.decoupling.MovingOnlineDiagnoser (the measurement is
  mapped to z = [X, Y, phi, Rot(-phi) [VX, VY], Vphi] and the known input n(y) every step);
  w_i(0) = P_i T(x0).  The design point op_* is not used.

A design that is impossible (unisolable faults, poles that cannot be placed, h not positive,
invalid robot parameters) makes initialisation fail with the reason in the FMU log.

Each do_step(t, h) first completes the previous sample: it advances the filters with the
measurement it evaluated at t - h and the torque input read now, which a master stepping the
Diagnoser before the Supervisor (Gauss-Seidel along the loop, or Jacobi) delivers as the command
held over [t - h, t).  It then evaluates the measured state y at t (residuals r_i = M_i w_i -
H_i y, moving average over `window` seconds, norm, flag i latched the first time the norm
exceeds `threshold`) and outputs the result *at t*.  So the filters see each measurement with
the command computed from it, as in fdi simulate, even when the command changes every step (the
tracking controller).  Before the first step r1..r3 are 0 and the flags false; the first step
advances nothing.  A communication step n h takes the n samples t, t + h, ..., t + (n - 1) h
with the inputs held at their values at t (each sample completes the one before it with the torque
input, then evaluates y) and outputs those of the last.  A step that is not a whole multiple of h
is an error (the filters are discretised at h), not a silent re-discretisation.

After a wheel's flag latches, its fault is sized (fdi.severity.OnlineSeverity, docs/theory.md §3.11): the lost
fraction rho of its torque with a 95 % interval, from the raw residual of its own generator and the commanded
torque, at 10 window ends spread over the 1 s after the latch, each from the data up to it (the onset searched
over the 3 s before the latch); the outputs rho_i, rho_i_low, rho_i_high hold the latest estimate (0, 0, 1 until
the first, or when the wheel carried no torque), and sized_i is true once the wheel carried enough torque for the
interval to be within +-0.15.  These are the values fdi simulate's summary reports as `severity` for the same
record, window end by window end.
"""

import json
import os
import warnings
from typing import ClassVar

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability

try:  # in an FMU: fdi/fmi/bundle.py of its resources/ runs the fdi bundled there (docs/fmus.md)
    from _fdi_fmu_loader import load as _load_bundle
except ModuleNotFoundError:
    _load_bundle = None
bundle = _load_bundle() if _load_bundle else None
if bundle is None:  # building from fmu_src/: the fdi that builds it
    from fdi.fmi import bundle

with bundle.bundled_fdi():
    import numpy as np

    from fdi._checks import finite_scalar
    from fdi.decoupling import MovingOnlineDiagnoser, design_moving_bank
    from fdi.design import add_placements, default_poles, design_bank, placement_record
    from fdi.evaluation import OnlineDiagnoser
    from fdi.fmi.slave import (
        DEFAULT_EXPERIMENT,
        ROBOT_PARAM_NAMES,
        ROBOT_PARAMETERS,
        STATE_DESCRIPTIONS,
        boolean,
        check_step,
        finite_inputs,
        fmi_boundary,
        log_warnings,
        reals,
        torque_descriptions,
    )
    from fdi.fmi.slave import SIZE_BOOLEANS, SIZE_REALS
    from fdi.model import INPUT_NAMES, STATE_NAMES, OperatingPoint, RobotParams, linearize
    from fdi.severity import OnlineSeverity

FIXED = Fmi2Variability.fixed
PARAM = Fmi2Causality.parameter
FLAG_NAMES = ("fault1", "fault2", "fault3")
R_NAMES = ("r1", "r2", "r3")
POLE_NAMES = ("pole1", "pole2", "pole3", "pole4")
PLACEMENTS = "placements.json"  # in resources/: the default designs' pole placements (build_resources)
X0_NAMES = tuple(n + "0" for n in STATE_NAMES)
SIZE_NAMES = tuple(n for n, _ in SIZE_REALS + SIZE_BOOLEANS)
UNSIZED = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0)  # rho_i, rho_i_low, rho_i_high before a wheel is sized


@fmi_boundary
class Diagnoser(Fmi2Slave):
    """Residual-generator bank: measured state and commanded torques in, residual norms and flags out."""

    author = "fdi"
    description = ("Massoumnia residual generators for the three actuators (fdi.design, or the body-frame bank "
                   "of fdi.decoupling with decoupled = true), designed at initialisation from the parameters, with "
                   "moving-average evaluation and latched flags (fdi.evaluation.OnlineDiagnoser)")
    default_experiment = DEFAULT_EXPERIMENT
    #: what fdi.fmi.build runs to find the modules the FMU needs: start values, both schemes, and poles whose placement
    #: and discretisation the FMU does not ship (scipy.signal and scipy.linalg: what other parameters need)
    requirement_probes: ClassVar[list] = [{}, {"decoupled": True}, {"pole1": -90.0}]

    def build_resources(self):
        """What fdi.fmi.build adds to resources/: ``placements.json``, the pole placements of the default designs of
        both schemes (fdi.design.placement_record), so that an instance with the default parameters designs its
        bank without importing scipy.signal; other parameters place their poles as usual."""
        with placement_record() as placed:
            for decoupled in (False, True):
                self.decoupled = decoupled
                self.exit_initialization_mode()
        self.decoupled = False
        self.diag = None
        return {PLACEMENTS: json.dumps(placed, sort_keys=True).encode()}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        point = OperatingPoint.paper()
        params = RobotParams()
        self.y = reals(self, STATE_NAMES, [f"measured {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                       Fmi2Causality.input, start=point.state())
        self.u = reals(self, INPUT_NAMES, torque_descriptions("commanded to"),
                       Fmi2Causality.input, start=point.tau)
        self.r = reals(self, R_NAMES, [f"norm ||rbar_{i}|| of the moving-averaged residual of generator {i} "
                                       "(mixed units of the measured outputs) [-]" for i in (1, 2, 3)],
                       Fmi2Causality.output, variability=Fmi2Variability.discrete)
        for i, name in enumerate(FLAG_NAMES):
            boolean(self, name, f"actuator {i + 1} fault isolated: ||rbar_{i + 1}|| exceeded the threshold "
                    "(latched) [-]", Fmi2Causality.output)
        boolean(self, "fault_detected", "any of fault1..fault3 [-]", Fmi2Causality.output)
        self.op = reals(self, ("op_phi", "op_VX", "op_VY"),
                        ["design point: heading [rad]", "design point: velocity along X [m/s]",
                         "design point: velocity along Y [m/s]"], PARAM, start=(point.phi, point.vx, point.vy),
                        variability=FIXED)
        self.op_tau = reals(self, ("op_tau1", "op_tau2", "op_tau3"),
                            [f"design point: torque of wheel {i} (unused if op_equilibrium) [N.m]"
                             for i in (1, 2, 3)], PARAM, start=point.tau, variability=FIXED)
        boolean(self, "op_equilibrium", "true: design torques from the equilibrium at op_phi, op_VX, op_VY "
                "instead of op_tau1..3 [-]", PARAM, start=False, variability=FIXED)
        self.p = reals(self, ROBOT_PARAM_NAMES, {n: f"design model: {d}" for n, d in ROBOT_PARAMETERS.items()},
                       PARAM, start=[params.as_dict()[n] for n in ROBOT_PARAM_NAMES], variability=FIXED)
        self.poles = reals(self, POLE_NAMES, [f"eigenvalue {i} of every generator's F [1/s]" for i in (1, 2, 3, 4)],
                           PARAM, start=default_poles(linearize(point, params), 4), variability=FIXED)
        self.eval = reals(self, ("window", "threshold", "h"),
                          ["moving-average window [s]", "threshold on ||rbar_i|| [-]",
                           "sample time the filters are discretised at; every communication step must be a whole "
                           "multiple n h of it (n samples, inputs held) [s]"],
                          PARAM, start=(0.1, 8e-4, 1e-3), variability=FIXED)
        self.x0 = reals(self, X0_NAMES, [f"initial estimate of the {STATE_DESCRIPTIONS[n]}" for n in STATE_NAMES],
                        PARAM, start=point.state(), variability=FIXED)
        boolean(self, "decoupled", "true: the body-frame bank of fdi.decoupling, exact at every heading and "
                "speed (op_* unused); false: the bank designed at the design point op_* [-]", PARAM, start=False,
                variability=FIXED)
        # after every earlier variable, so that their value references stay
        self.size = reals(self, [n for n, _ in SIZE_REALS], [d for _, d in SIZE_REALS], Fmi2Causality.output,
                          start=UNSIZED, variability=Fmi2Variability.discrete)
        for name, desc in SIZE_BOOLEANS:
            boolean(self, name, desc, Fmi2Causality.output)
        #: ModelStructure/InitialUnknowns: before the first step the outputs are 0 / false (rho_i_high 1).
        self.initial_dependencies = {n: [] for n in R_NAMES + FLAG_NAMES + ("fault_detected",) + SIZE_NAMES}
        self.diag = None
        self.sizer = None
        self.h = None
        self.y_prev = None

    def exit_initialization_mode(self):
        known = os.path.join(self.resources or "", PLACEMENTS)
        if self.resources and os.path.isfile(known):
            with open(known, encoding="utf-8") as f:
                add_placements(json.load(f))
        params = RobotParams(**dict(zip(ROBOT_PARAM_NAMES, self.p.tolist())))
        tau = None if self.op_equilibrium else tuple(self.op_tau.tolist())
        point = OperatingPoint(*self.op.tolist(), tau=tau)
        window, threshold, h = self.eval.tolist()
        self.h = finite_scalar("h (sample time)", h, low=0.0, low_open=True)
        finite_inputs(X0_NAMES, self.x0, 0.0, what="parameter")
        with warnings.catch_warnings(record=True) as records:
            warnings.simplefilter("always")
            if self.decoupled:
                design = design_moving_bank(params, poles=self.poles.copy())
                self.diag = MovingOnlineDiagnoser(design.discretize(self.h), window, threshold, self.x0.copy())
            else:
                design = design_bank(linearize(point, params), poles=self.poles.copy())
                self.diag = OnlineDiagnoser(design.discretize(self.h), window, threshold, self.x0.copy())
        log_warnings(self, records)
        self.sizer = OnlineSeverity(self.diag)
        self.size[:] = UNSIZED
        self.sized1 = self.sized2 = self.sized3 = False
        self.y_prev = None

    def do_step(self, current_time, step_size):
        n = check_step(current_time, step_size, self.h)
        finite_inputs(STATE_NAMES, self.y, current_time)
        finite_inputs(INPUT_NAMES, self.u, current_time)
        for _ in range(n):  # the samples of this step, inputs held
            if self.y_prev is not None:  # complete the sample before with the command computed from it
                self.diag.advance(self.y_prev, self.u)
            rnorm, flags = self.diag.evaluate(self.y)
            for w in self.sizer.record(self.u):
                self._show_size(w, self.sizer.estimates[w])
            self.y_prev = self.y.copy()
        self.r[:] = rnorm
        self.fault1, self.fault2, self.fault3 = flags.tolist()
        self.fault_detected = self.fault1 or self.fault2 or self.fault3
        return True

    def _show_size(self, wheel, e):
        i = wheel - 1
        known = bool(np.isfinite([e.estimate, e.low, e.high]).all())   # NaN: no torque after the onset
        self.size[i], self.size[3 + i], self.size[6 + i] = (e.estimate, e.low, e.high) if known else (0.0, 0.0, 1.0)
        setattr(self, f"sized{wheel}", bool(known and e.excited))


bundle.finish(globals(), locals())  # the class pythonfmu instantiates (fdi/fmi/bundle.py)
