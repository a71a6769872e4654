/* The co-simulation master's stepping loop in C (fdi/fmi/steploop.py compiles and loads it).
 *
 * It runs macro steps k0 .. k1-1 of a plan fdi.fmi.master built (the same calls, in the same order, on the
 * same buffers as the master's Python loop): per FMU, set the inputs that changed since they were last sent
 * (gathered from the signal buffers), fmi2DoStep (timed), get the outputs into the signal buffers, and check
 * its Real outputs finite before another FMU reads them; Gauss-Seidel along the sequence or Jacobi (all sets,
 * all steps, all gets).  Before every FMU call it writes the call's progress word (what the caller's time-out
 * watches).  No allocation, no Python: the FMUs' own functions are called through the pointers given.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*set_int_t)(void *, const unsigned int *, size_t, const int32_t *);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*get_int_t)(void *, const unsigned int *, size_t, int32_t *);
typedef int (*do_step_t)(void *, double, double, int);
typedef void (*fdi_fn)(void);  /* any of the above, as given (casts between function pointer types are ISO C) */

typedef struct {
    fdi_fn fn;             /* fmi2Set* or fmi2Get* of the FMU */
    const unsigned int *vr;
    int64_t n;
    int64_t is_real;       /* 1: Real values (signal buffer SR), 0: Integer or Boolean (SI) */
    const int64_t *src;    /* a set: the slot of each value in the signal buffer; NULL: a get */
    int64_t first;         /* a get: the first slot it fills */
    int64_t code;          /* progress code of the call (component index << 8 | call id) */
    void *buf;             /* a set: the values gathered for this step */
    void *last;            /* a set: the values last sent */
    int64_t have_last;
} fdi_call;

typedef struct {
    void *component;
    fdi_fn do_step;
    int64_t step_code;
    int64_t set0, nset, get0, nget;   /* its calls: calls[set0 .. set0+nset-1], calls[get0 .. get0+nget-1] */
    int64_t fin_first, fin_n;         /* its Real outputs in SR, checked finite (fin_n 0: no check) */
    double step_time;                 /* seconds inside fmi2DoStep in the timed macro steps, accumulated */
} fdi_unit;

enum { FDI_OK = 0, FDI_FAILED = 1, FDI_NONFINITE = 2 };

/* fmi2DoStep is timed in macro steps k with k % FDI_TIME_EVERY == 0 (the caller scales the sums): a clock read
 * costs about as much as a native FMU's whole step, so timing every call would double the loop's own cost. */
#define FDI_TIME_EVERY 16

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int set_inputs(fdi_unit *u, fdi_call *calls, const double *SR, const int32_t *SI, volatile int64_t *prog,
                      int64_t kb, int64_t *fail)
{
    for (int64_t j = u->set0; j < u->set0 + u->nset; j++) {
        fdi_call *c = &calls[j];
        size_t bytes;
        if (c->is_real) {
            double *b = (double *)c->buf;
            for (int64_t i = 0; i < c->n; i++) b[i] = SR[c->src[i]];
            bytes = (size_t)c->n * sizeof(double);
        } else {
            int32_t *b = (int32_t *)c->buf;
            for (int64_t i = 0; i < c->n; i++) b[i] = SI[c->src[i]];
            bytes = (size_t)c->n * sizeof(int32_t);
        }
        if (c->have_last && memcmp(c->buf, c->last, bytes) == 0) continue;  /* inputs keep their values */
        *prog = kb | c->code;
        int st = c->is_real ? ((set_real_t)c->fn)(u->component, c->vr, (size_t)c->n, (const double *)c->buf)
                            : ((set_int_t)c->fn)(u->component, c->vr, (size_t)c->n, (const int32_t *)c->buf);
        if (st > 1) {
            fail[1] = FDI_FAILED; fail[2] = st; fail[3] = c->code;
            return 1;
        }
        memcpy(c->last, c->buf, bytes);
        c->have_last = 1;
    }
    return 0;
}

static int get_outputs(fdi_unit *u, fdi_call *calls, double *SR, int32_t *SI, volatile int64_t *prog, int64_t kb,
                       int64_t *fail)
{
    for (int64_t j = u->get0; j < u->get0 + u->nget; j++) {
        fdi_call *c = &calls[j];
        *prog = kb | c->code;
        int st = c->is_real ? ((get_real_t)c->fn)(u->component, c->vr, (size_t)c->n, SR + c->first)
                            : ((get_int_t)c->fn)(u->component, c->vr, (size_t)c->n, SI + c->first);
        if (st > 1) {
            fail[1] = FDI_FAILED; fail[2] = st; fail[3] = c->code;
            return 1;
        }
    }
    return 0;
}

static int finite_outputs(const fdi_unit *u, const double *SR, int64_t *fail)
{
    for (int64_t i = u->fin_first; i < u->fin_first + u->fin_n; i++) {
        if (!isfinite(SR[i])) {
            fail[1] = FDI_NONFINITE;
            return 1;
        }
    }
    return 0;
}

static int do_step(fdi_unit *u, double t, double h, volatile int64_t *prog, int64_t kb, int64_t *fail, int timed)
{
    *prog = kb | u->step_code;
    double a = timed ? now() : 0.0;
    int st = ((do_step_t)u->do_step)(u->component, t, h, 1);
    if (timed) u->step_time += now() - a;
    if (st > 1) {
        fail[1] = FDI_FAILED; fail[2] = st; fail[3] = u->step_code;
        return 1;
    }
    return 0;
}

/* Macro steps k0 .. k1-1 (time t0 + k h).  Returns the step reached: k1, or the step in which fail[] was set
 * (fail[0] the unit, fail[1] FDI_FAILED with fail[2] the status and fail[3] the call's code, or FDI_NONFINITE). */
int64_t fdi_step_loop(fdi_unit *units, int64_t nu, fdi_call *calls, double *SR, int32_t *SI, double t0, double h,
                      int64_t k0, int64_t k1, int64_t jacobi, const int64_t *rec_r, int64_t nrr, double *REC_R,
                      const int64_t *rec_i, int64_t nri, int32_t *REC_I, volatile int64_t *prog, int64_t *fail)
{
    for (int64_t k = k0; k < k1; k++) {
        double t = t0 + (double)k * h;
        int64_t kb = (k + 2) << 24;
        int timed = k % FDI_TIME_EVERY == 0;
        if (jacobi) {
            for (int64_t ui = 0; ui < nu; ui++)
                if (set_inputs(&units[ui], calls, SR, SI, prog, kb, fail)) { fail[0] = ui; return k; }
            for (int64_t ui = 0; ui < nu; ui++)
                if (do_step(&units[ui], t, h, prog, kb, fail, timed)) { fail[0] = ui; return k; }
            for (int64_t ui = 0; ui < nu; ui++)
                if (get_outputs(&units[ui], calls, SR, SI, prog, kb, fail)) { fail[0] = ui; return k; }
            for (int64_t ui = 0; ui < nu; ui++)
                if (finite_outputs(&units[ui], SR, fail)) { fail[0] = ui; return k; }
        } else {
            for (int64_t ui = 0; ui < nu; ui++) {
                fdi_unit *u = &units[ui];
                if (set_inputs(u, calls, SR, SI, prog, kb, fail) || do_step(u, t, h, prog, kb, fail, timed) ||
                    get_outputs(u, calls, SR, SI, prog, kb, fail) || finite_outputs(u, SR, fail)) {
                    fail[0] = ui;
                    return k;
                }
            }
        }
        for (int64_t i = 0; i < nrr; i++) REC_R[(k + 1) * nrr + i] = SR[rec_r[i]];
        for (int64_t i = 0; i < nri; i++) REC_I[(k + 1) * nri + i] = SI[rec_i[i]];
    }
    return k1;
}

/* FMI functions that do nothing, for measuring the loop's own cost: the same loop on the same plan with these in
 * place of the FMUs' functions takes the master's time alone (benchmarks/bench_native_system.py). */
static int stub_set_real(void *c, const unsigned int *vr, size_t n, const double *v)
{
    (void)c; (void)vr; (void)n; (void)v;
    return 0;
}
static int stub_set_int(void *c, const unsigned int *vr, size_t n, const int32_t *v)
{
    (void)c; (void)vr; (void)n; (void)v;
    return 0;
}
static int stub_get_real(void *c, const unsigned int *vr, size_t n, double *v)
{
    (void)c; (void)vr; (void)n; (void)v;
    return 0;
}
static int stub_get_int(void *c, const unsigned int *vr, size_t n, int32_t *v)
{
    (void)c; (void)vr; (void)n; (void)v;
    return 0;
}
static int stub_do_step(void *c, double t, double h, int no_prior)
{
    (void)c; (void)t; (void)h; (void)no_prior;
    return 0;
}

/* Replace every FMI function of the plan by a stub: calls[i].fn by the stub of its kind, units[j].do_step. */
void fdi_use_stubs(fdi_unit *units, int64_t nu, fdi_call *calls)
{
    for (int64_t ui = 0; ui < nu; ui++) {
        fdi_unit *u = &units[ui];
        u->do_step = (fdi_fn)stub_do_step;
        for (int64_t j = u->set0; j < u->set0 + u->nset; j++)
            calls[j].fn = calls[j].is_real ? (fdi_fn)stub_set_real : (fdi_fn)stub_set_int;
        for (int64_t j = u->get0; j < u->get0 + u->nget; j++)
            calls[j].fn = calls[j].is_real ? (fdi_fn)stub_get_real : (fdi_fn)stub_get_int;
    }
}
