/*
 * fdi_diag_fmu.h -- DiagnoserNative: the generated diagnoser library (fdi_diag.h / fdi_diag.c) as a model of the
 * FMI layer of fdi's native FMUs (fdi_fmu.h), for FMI 2.0 and 3.0.  Its variable table (fdi_component.h, generated
 * by fdi codegen) names this header as FDI_MODEL_HEADER: the layer's translation unit (fmi2Functions.c or
 * fmi3Functions.c) compiles these hooks, so the FMU's sources are the library and that one file.
 *
 * Step convention (the same as the pythonfmu Diagnoser): doStep(t, h) reads the inputs (the values at t), first
 * completes the previous sample (fdi_diag_advance with the measurement evaluated at t - h and the torque input read
 * now: in the robot's loop, where the Diagnoser steps before the Supervisor, that is the command computed from that
 * measurement), then computes the outputs at t from y(t) (fdi_diag_evaluate).  The first step advances nothing.
 * doStep(t, n h) takes the n samples t, t + h, ..., t + (n - 1) h that way with the inputs held, and outputs those
 * of the last; a step that is not a whole multiple of h is an error with the reason (fdi_samples).
 *
 * Values are checked when they are set (FDI_SET_CHECK): the design parameters are fixed at generation time (kind
 * design: another value is refused by the layer), the threshold must be positive (it is tunable: the next step
 * uses it), no parameter may be NaN or Inf.  A non-finite input is refused by fmi2SetReal (fmi2Error; the instance
 * stays in its error state until fmi2Reset) in FMI 2.0; in FMI 3.0 fmi3SetFloat64 takes it and fmi3DoStep is
 * fmi3Discard naming it, the outputs unchanged (as the pythonfmu Diagnoser's step).
 *
 * Fault sizes (fdi.severity.OnlineSeverity; fdi_diag_size_record of the library): after each sample's evaluation
 * the raw residuals and the command of the sample before go into the sizer's ring buffers (allocated with the
 * instance, part of its FMU state); at each of the 10 window ends after a wheel's latch its fault is sized, and
 * rho_i, rho_i_low, rho_i_high, sized_i show the latest estimate: 0, 0, 1, false before the first and when it has
 * none (no torque after the onset, or an interval without noise to scale it), sized_i = the estimate's `excited`.
 */
#ifndef FDI_DIAG_FMU_H
#define FDI_DIAG_FMU_H

#include "fdi_diag.h"

typedef struct {
    fdi_diag_state diag;
    fdi_diag_sizer size;            /* the fault sizes' buffers and estimates */
    double y_prev[FDI_DIAG_NY];     /* the measurement evaluated at the previous step */
    int have_prev;                  /* 1 once a step has evaluated one */
} diag_model;

#define MODEL(inst) ((diag_model *)(inst)->state)

size_t fdi_comp_state_size(void) { return sizeof(diag_model); }

void fdi_comp_reset(fdi_instance *inst)
{
    fdi_diag_init(&MODEL(inst)->diag, NULL);
    fdi_diag_size_init(&MODEL(inst)->size);
    MODEL(inst)->have_prev = 0;
}

/* rho_i, rho_i_low, rho_i_high, sized_i from the sizer's latest estimates */
static void show_sizes(fdi_instance *inst)
{
    const fdi_diag_sizer *z = &MODEL(inst)->size;
    int i;
    for (i = 0; i < FDI_DIAG_NS; ++i) {
        const fdi_diag_size *e = &z->est[i];
        double d = (e->estimate - e->estimate) + (e->low - e->low) + (e->high - e->high);
        int known = z->count[i] > 0 && d == d;   /* finite: not NaN (no torque), not +-Inf (no noise) */
        inst->real[FDI_R_rho1 + i] = known ? e->estimate : 0.0;
        inst->real[FDI_R_rho1_low + i] = known ? e->low : 0.0;
        inst->real[FDI_R_rho1_high + i] = known ? e->high : 1.0;
        inst->boolean[FDI_B_sized1 + i] = known && e->excited;
    }
}

int fdi_comp_check(fdi_instance *inst, const char *fn, int type, int index, double value)
{
    int kind = type == FDI_REAL ? fdi_real_kind[index] : FDI_FIXED;
    double d = value - value;  /* NaN exactly for NaN and +-Inf, without libm */
    if (type != FDI_REAL) {
        return FDI_OK;
    }
    if (d != d) {
        if (kind == FDI_INPUT && FDI_FMI_VERSION >= 3) {
            return FDI_OK;  /* FMI 3.0: fmi3DoStep discards it */
        }
        fdi_log(inst, FDI_ERROR, "%s: %s %s = %g is not finite (NaN or Inf); expected a finite number", fn,
                kind == FDI_INPUT ? "input" : "parameter", fdi_real_name[index], value);
        if (kind == FDI_INPUT) {
            fdi_fail(inst);
        }
        return FDI_ERROR;
    }
    if (kind == FDI_TUNABLE && !(value > 0.0)) {
        fdi_log(inst, FDI_ERROR, "%s: %s = %g must be positive", fn, fdi_real_name[index], value);
        return FDI_ERROR;
    }
    return FDI_OK;
}

void fdi_comp_changed(fdi_instance *inst, int type, int index)
{
    if (type == FDI_REAL && index == FDI_R_threshold) {
        MODEL(inst)->diag.threshold = inst->real[FDI_R_threshold];
    }
}

int fdi_comp_init(fdi_instance *inst)
{
    diag_model *m = MODEL(inst);
    int i, bad = fdi_diag_init(&m->diag, &inst->real[FDI_R_X0]);
    if (bad) {
        fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: initial state %s = %g is not finite",
                fdi_real_name[FDI_R_X0 + bad - 1], inst->real[FDI_R_X0 + bad - 1]);
        return FDI_ERROR;
    }
    m->diag.threshold = inst->real[FDI_R_threshold];
    for (i = 0; i < FDI_DIAG_NG; ++i) {
        inst->real[FDI_R_r1 + i] = 0.0;
        inst->boolean[FDI_B_fault1 + i] = 0;
    }
    inst->boolean[FDI_B_fault_detected] = 0;
    fdi_diag_size_init(&m->size);
    show_sizes(inst);
    m->have_prev = 0;
    return FDI_OK;
}

int fdi_comp_step(fdi_instance *inst, double t, double dt)
{
    diag_model *m = MODEL(inst);
    const double *y = &inst->real[FDI_R_X], *u = &inst->real[FDI_R_tau1];  /* [y; u] contiguous in the table */
    double rnorm[FDI_DIAG_NG], h;
    int flag[FDI_DIAG_NG], any = 0, bad = 0, n, j, i;
    int rc = fdi_samples(inst, t, dt, &n, &h);
    if (rc != FDI_OK) {
        return rc;
    }
    if (fdi_finite_inputs(inst, FDI_R_X, FDI_DIAG_NY + FDI_DIAG_NU, t, "input") != FDI_OK) {
        return FDI_DISCARD;  /* checked before anything changes */
    }
    for (j = 0; j < n && !bad; ++j) {  /* the samples of this step, inputs held */
        int advanced = m->have_prev;
        if (m->have_prev) {  /* complete the previous sample with the command computed from it */
            bad = fdi_diag_advance(&m->diag, m->y_prev, u);
        }
        if (!bad) {
            bad = fdi_diag_evaluate(&m->diag, y, rnorm, flag);
        }
        if (!bad) {  /* the raw residuals of this sample and the command of the one before */
            fdi_diag_size_record(&m->size, &m->diag, advanced ? u : NULL);
        }
        for (i = 0; i < FDI_DIAG_NY && !bad; ++i) {
            m->y_prev[i] = y[i];
        }
        m->have_prev = 1;
    }
    if (bad) {  /* not reached: the inputs were checked */
        fdi_log(inst, FDI_ERROR, "input %s is not finite", fdi_diag_input_name[bad - 1]);
        return FDI_ERROR;
    }
    for (i = 0; i < FDI_DIAG_NG; ++i) {
        inst->real[FDI_R_r1 + i] = rnorm[i];
        inst->boolean[FDI_B_fault1 + i] = flag[i] != 0;
        any |= flag[i];
    }
    inst->boolean[FDI_B_fault_detected] = any != 0;
    show_sizes(inst);
    return FDI_OK;
}

#endif
