/*
 * FaultInjectionNative.c -- the FaultInjection FMU in C: actuator faults between the commanded and the applied
 * torques.  From t >= fault_time_i (within 1e-9 communication steps, fdi.evaluation.STEP_SLACK) actuator i
 * delivers (1 - severity_i) of its command: tau_i = (1 - rho_i) tau_i_cmd.  Memoryless: fmi2DoStep(t, dt)
 * outputs the applied torques at t from the commands at t (with the sample-time parameter h, a step of n h
 * outputs those of its last sample, t + (n - 1) h); before the first step, those of the start time.  The fault
 * times and severities are tunable (checked when next used: fmi2Discard if invalid).
 */
#include <stdio.h>

#include "fdi_fmu.h"
#include "fdi_sys.h"

typedef struct {
    double gain[3];
    int gain_valid;
} state;

size_t fdi_comp_state_size(void) { return sizeof(state); }

void fdi_comp_reset(fdi_instance *inst)
{
    ((state *)inst->state)->gain_valid = 0;
}

void fdi_comp_changed(fdi_instance *inst, int type, int index)
{
    (void)type;
    (void)index;
    ((state *)inst->state)->gain_valid = 0;
}

/* (1 - rho_i) per actuator, checked as fdi.evaluation.Fault does: 0, or 1 with the reason in msg */
static int gain_after(fdi_instance *inst, char *msg, size_t n)
{
    state *st = (state *)inst->state;
    char b[32];
    int i;
    if (st->gain_valid) {
        return 0;
    }
    for (i = 0; i < 3; ++i) {
        double t = inst->real[FDI_R_fault_time1 + i], rho = inst->real[FDI_R_severity1 + i];
        if (!fdi_finite(t)) {
            snprintf(msg, n, "fault time of actuator %d must be a finite number; got %s", i + 1, fdi_num(t, b));
            return 1;
        }
        if (!fdi_finite(rho)) {
            snprintf(msg, n, "severity of actuator %d must be a finite number; got %s", i + 1, fdi_num(rho, b));
            return 1;
        }
        if (rho < 0.0 || rho > 1.0) {
            snprintf(msg, n, "severity of actuator %d must be in [0.0, 1.0]; got %s", i + 1, fdi_num(rho, b));
            return 1;
        }
        st->gain[i] = rho > 0.0 ? 1.0 - rho : 1.0;
    }
    st->gain_valid = 1;
    return 0;
}

static void apply(fdi_instance *inst, double t, double dt)
{
    state *st = (state *)inst->state;
    int i;
    for (i = 0; i < 3; ++i) {
        double cmd = inst->real[FDI_R_tau1_cmd + i];
        int active = t >= inst->real[FDI_R_fault_time1 + i] - FDI_STEP_SLACK * dt;
        inst->real[FDI_R_tau1 + i] = active ? st->gain[i] * cmd : cmd;
    }
}

int fdi_comp_init(fdi_instance *inst)
{
    char msg[256];
    if (gain_after(inst, msg, sizeof msg)) {
        fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: %s", msg);
        return FDI_ERROR;
    }
    if (fdi_finite_inputs(inst, FDI_R_tau1_cmd, 3, inst->start_time, "input") != FDI_OK) {
        return FDI_ERROR;
    }
    apply(inst, inst->start_time, 0.0);
    return FDI_OK;
}

int fdi_comp_step(fdi_instance *inst, double t, double dt)
{
    char msg[256];
    double h;
    int n, rc = fdi_samples(inst, t, dt, &n, &h);
    if (rc != FDI_OK) {
        return rc;
    }
    if (fdi_finite_inputs(inst, FDI_R_tau1_cmd, 3, t, "input") != FDI_OK) {
        return FDI_DISCARD;
    }
    if (gain_after(inst, msg, sizeof msg)) {
        fdi_log(inst, FDI_DISCARD, "fault parameters changed to invalid values: %s", msg);
        return FDI_DISCARD;
    }
    apply(inst, fdi_sample_at(t, h, n - 1), h);  /* the applied torques of the last sample of the step */
    return FDI_OK;
}
