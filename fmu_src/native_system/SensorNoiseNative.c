/*
 * SensorNoiseNative.c -- the SensorNoise FMU in C: seeded Gaussian measurement noise on the six states.
 *
 * fmi2DoStep(t, dt) outputs y = x_true + v_k at t, v_k the next six draws of
 * numpy.random.default_rng(seed).normal(0, sqrt(variance)) (fdi_rng.c: SeedSequence, PCG64, numpy's ziggurat,
 * bit for bit), the stream fdi.evaluation.SensorNoise and fdi simulate draw for the same seed.  Before the
 * first step the outputs are the true inputs without noise (no draw is spent).  With the sample-time parameter
 * h, a step of n h draws the n samples (x_true held) and outputs the last.  fmi2Reset restarts the stream.
 *
 * Sensor faults (fdi.sensors, fdi.sensors.apply_sensor_faults operation for operation): <name>_fault (0 none,
 * 1 bias, 2 drift, 3 stuck, 4 more noise), <name>_fault_time, <name>_fault_size act on sample k = t / h + i
 * from the first sample k_f with k_f h >= onset: bias y + size, drift y + size (k h - onset), stuck the reading
 * of the sample before k_f, noise y + (size - 1) v.
 */
#include <math.h>
#include <stdio.h>

#include "fdi_fmu.h"
#include "fdi_sys.h"

typedef struct {
    fdi_pcg64 rng;
    double sigma;
    int kind[6];
    long long k0[6];
    double last[6];
    int faulty;
} state;

static const char *const KINDS[] = {"none", "bias", "drift", "stuck", "noise"};
static const char *const NAMES[] = {"X", "Y", "phi", "VX", "VY", "Vphi"};

size_t fdi_comp_state_size(void) { return sizeof(state); }

void fdi_comp_reset(fdi_instance *inst)
{
    state *st = (state *)inst->state;
    int i;
    st->sigma = 0.0;
    fdi_pcg64_seed(&st->rng, 0u);
    st->faulty = 0;
    for (i = 0; i < 6; ++i) {
        st->kind[i] = 0;
        st->k0[i] = 0;
        st->last[i] = 0.0;
    }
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
    char b[32], c[32];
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
    st->faulty = 0;
    for (i = 0; i < 6; ++i) {
        int code = (int)inst->integer[FDI_I_X_fault + i];
        double t0 = inst->real[FDI_R_X_fault_time + i], size = inst->real[FDI_R_X_fault_size + i];
        st->kind[i] = code;
        st->last[i] = 0.0;
        if (code == 0) {
            continue;
        }
        if (code < 0 || code > 4) {
            fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: %s_fault is %d; expected 0 (none), 1 bias, "
                    "2 drift, 3 stuck or 4 noise", NAMES[i], code);
            return FDI_ERROR;
        }
        if (!fdi_finite(t0) || t0 < 0.0 || !fdi_finite(size)) {
            fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: sensor fault (%s on %s): onset %s s and size "
                    "%s; expected a finite onset of at least 0 and a finite size", KINDS[code], NAMES[i],
                    fdi_num(t0, b), fdi_num(size, c));
            return FDI_ERROR;
        }
        if ((code == 3 && size != 0.0) || (code == 4 && size < 1.0) || (code <= 2 && size == 0.0) ||
            (code == 4 && v <= 0.0)) {
            fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: size of the sensor fault (%s on %s) is %s; "
                    "expected %s", KINDS[code], NAMES[i], fdi_num(size, b),
                    code == 3 ? "0 (a stuck sensor takes no size)" :
                    code == 4 ? "a factor of at least 1 on a noise variance above 0" : "a non-zero size");
            return FDI_ERROR;
        }
        st->k0[i] = (long long)ceil(t0 / inst->real[FDI_R_h] - FDI_STEP_SLACK);
        st->faulty = 1;
    }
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
    if (!st->faulty) {
        for (j = 0; j < 6 * (n - 1); ++j) {  /* the samples before the last: their draws are spent, not seen */
            (void)fdi_standard_normal(&st->rng);
        }
        for (i = 0; i < 6; ++i) {  /* x + rng.normal(0.0, sigma, 6): loc + scale * z, drawn in order */
            double v = 0.0 + st->sigma * fdi_standard_normal(&st->rng);
            inst->real[FDI_R_X + i] = inst->real[FDI_R_X_true + i] + v;
        }
        return FDI_OK;
    }
    {
        long long k = (long long)nearbyint(t / h);  /* the sample index of t (the master's t_k = k h) */
        for (j = 0; j < n; ++j, ++k) {  /* every sample: a stuck channel keeps the reading before its onset */
            for (i = 0; i < 6; ++i) {
                double v = 0.0 + st->sigma * fdi_standard_normal(&st->rng);
                double y = inst->real[FDI_R_X_true + i] + v;
                int c = st->kind[i];
                if (c != 0) {
                    if (k < st->k0[i]) {
                        if (c == 3) {
                            st->last[i] = y;
                        }
                    } else if (c == 1) {
                        y = y + inst->real[FDI_R_X_fault_size + i];
                    } else if (c == 2) {
                        y = y + inst->real[FDI_R_X_fault_size + i] * ((double)k * h - inst->real[FDI_R_X_fault_time + i]);
                    } else if (c == 3) {
                        if (k == 0) {
                            st->last[i] = y;
                        }
                        y = st->last[i];
                    } else {
                        y = y + (inst->real[FDI_R_X_fault_size + i] - 1.0) * v;
                    }
                }
                inst->real[FDI_R_X + i] = y;
            }
        }
    }
    return FDI_OK;
}
