/*
 * SensorNoiseNative.c -- the SensorNoise FMU in C: seeded Gaussian measurement noise on the six states.
 *
 * fmi2DoStep(t, dt) outputs y = x_true + v_k at t, v_k the next six draws of
 * numpy.random.default_rng(seed).normal(0, sqrt(variance)) (fdi_rng.c: SeedSequence, PCG64, numpy's ziggurat,
 * bit for bit), the stream fdi.evaluation.SensorNoise and fdi simulate draw for the same seed.  Before the
 * first step the outputs are the true inputs without noise (no draw is spent).  With the sample-time parameter
 * h, a step of n h draws the n samples (x_true held) and outputs the last.  fmi2Reset restarts the stream.
 */
#include <math.h>
#include <stdio.h>

#include "fdi_fmu.h"
#include "fdi_sys.h"

typedef struct {
    fdi_pcg64 rng;
    double sigma;
} state;

size_t fdi_comp_state_size(void) { return sizeof(state); }

void fdi_comp_reset(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    st->sigma = 0.0;
    fdi_pcg64_seed(&st->rng, 0u);
}

void fdi_comp_changed(fdi_instance *inst, int type, int index)
{
    (void)inst;
    (void)type;
    (void)index;
}

int fdi_comp_init(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    double v = inst->real[FDI_R_variance];
    char b[32];
    int i;
    if (inst->integer[FDI_I_seed] < 0) {
        fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: seed must be a non-negative integer; got %d",
                (int)inst->integer[FDI_I_seed]);
        return FDI_ERROR;
    }
    if (!fdi_finite(v) || v < 0.0) {
        fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: noise variance must be %s; got %s",
                fdi_finite(v) ? "at least 0.0" : "a finite number", fdi_num(v, b));
        return FDI_ERROR;
    }
    st->sigma = sqrt(v);
    fdi_pcg64_seed(&st->rng, (uint32_t)inst->integer[FDI_I_seed]);
    for (i = 0; i < 6; ++i) {
        inst->real[FDI_R_X + i] = inst->real[FDI_R_X_true + i];
    }
    return FDI_OK;
}

int fdi_comp_step(fdi_instance *inst, double t, double dt)
{
    state *st = (state *)inst->state;
    double h;
    int i, j, n, rc = fdi_samples(inst, t, dt, &n, &h);
    if (rc != FDI_OK) {
        return rc;
    }
    if (fdi_finite_inputs(inst, FDI_R_X_true, 6, t, "input") != FDI_OK) {
        return FDI_DISCARD;
    }
    for (j = 0; j < 6 * (n - 1); ++j) {  /* the samples before the last: their draws are spent, not seen */
        (void)fdi_standard_normal(&st->rng);
    }
    for (i = 0; i < 6; ++i) {  /* x + rng.normal(0.0, sigma, 6): loc + scale * z, drawn in order */
        double v = 0.0 + st->sigma * fdi_standard_normal(&st->rng);
        inst->real[FDI_R_X + i] = inst->real[FDI_R_X_true + i] + v;
    }
    return FDI_OK;
}
