/*
 * RobotPlantNative.c -- the RobotPlant FMU in C: the nonlinear robot of docs/theory.md §1, pure physics.
 *
 * fmi2DoStep(t, dt) integrates classical RK4 steps (fdi_rk4, the arithmetic of fdi.model.Robot.rk4_step) with
 * the applied torques tau1..tau3 held at their values at t, and outputs the true state at t + dt: one step of dt,
 * or, when the pythonfmu RobotPlant has the sample-time parameter h, n steps of h for dt = n h (another dt is
 * fmi2Error); before the first step the outputs are the initial state X0..Vphi0.  The Table I parameters Rw..K are tunable: a
 * change takes effect at the next step (fmi2Discard if they are then invalid).  A non-finite input, a bad
 * step or a state that becomes non-finite is fmi2Discard with the reason in the log and the outputs unchanged,
 * as in the pythonfmu RobotPlant (fdi.fmi.plantslave.PlantPorts).
 */
#include <stdio.h>

#include "fdi_fmu.h"
#include "fdi_sys.h"

typedef struct {
    fdi_coef coef;
    int coef_valid;
    double s[6];
    int have_state;
} state;

size_t fdi_comp_state_size(void) { return sizeof(state); }

void fdi_comp_reset(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    st->coef_valid = 0;
    st->have_state = 0;
}

void fdi_comp_changed(fdi_instance *inst, int type, int index)
{
    state *st = (state *)inst->state;
    if (type == FDI_REAL && index >= FDI_R_Rw && index < FDI_R_Rw + FDI_NPARAMS) {
        st->coef_valid = 0;
    }
}

int fdi_comp_init(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    char msg[256];
    int i;
    if (fdi_finite_inputs(inst, FDI_R_X0, 6, 0.0, "parameter") != FDI_OK) {
        return FDI_ERROR;
    }
    if (fdi_coefficients(&inst->real[FDI_R_Rw], &st->coef, msg, sizeof msg)) {
        fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: %s", msg);
        return FDI_ERROR;
    }
    st->coef_valid = 1;
    for (i = 0; i < 6; ++i) {
        inst->real[FDI_R_X + i] = inst->real[FDI_R_X0 + i];
    }
    st->have_state = 0;
    return FDI_OK;
}

static void vec(char *buf, size_t n, const double *v, int k)
{
    char b[32];
    int i;
    size_t used = 0;
    for (i = 0; i < k && used < n; ++i) {
        int w = snprintf(buf + used, n - used, "%s%s%s", i ? ", " : "[", fdi_num(v[i], b), i == k - 1 ? "]" : "");
        used += w > 0 ? (size_t)w : 0;
    }
}

int fdi_comp_step(fdi_instance *inst, double t, double dt)
{
    state *st = (state *)inst->state;
    double next[6], u[3], h;
    char msg[256];
    int i, j, n, rc = fdi_samples(inst, t, dt, &n, &h);
    if (rc != FDI_OK) {
        return rc;
    }
    if (fdi_finite_inputs(inst, FDI_R_tau1, 3, t, "input") != FDI_OK) {
        return FDI_DISCARD;
    }
    if (!st->coef_valid) {
        if (fdi_coefficients(&inst->real[FDI_R_Rw], &st->coef, msg, sizeof msg)) {
            fdi_log(inst, FDI_DISCARD, "robot parameters changed to invalid values: %s", msg);
            return FDI_DISCARD;
        }
        st->coef_valid = 1;
    }
    if (!st->have_state) {  /* the plant's state starts at x0 (fdi.plants.NominalPlant.initial) */
        for (i = 0; i < 6; ++i) {
            st->s[i] = inst->real[FDI_R_X0 + i];
        }
        st->have_state = 1;
    }
    for (i = 0; i < 3; ++i) {
        u[i] = inst->real[FDI_R_tau1 + i];
    }
    for (i = 0; i < 6; ++i) {
        next[i] = st->s[i];
    }
    for (j = 0; j < n; ++j) {  /* n steps of h with the torques held */
        fdi_rk4(&st->coef, next, u, h, next);
    }
    for (i = 0; i < 6; ++i) {
        if (!fdi_finite(next[i])) {
            char a[200], b[200], c[100];
            vec(a, sizeof a, next, 6);
            vec(b, sizeof b, &inst->real[FDI_R_X], 6);
            vec(c, sizeof c, u, 3);
            fdi_log(inst, FDI_DISCARD, "the state became non-finite over the step from t = %.9g s: %s (from %s with "
                    "torques %s)", t, a, b, c);
            return FDI_DISCARD;
        }
    }
    for (i = 0; i < 6; ++i) {
        st->s[i] = next[i];
        inst->real[FDI_R_X + i] = next[i];
    }
    return FDI_OK;
}
