/* The co-simulation master's stepping loop in C (fdi/fmi/steploop.py compiles and loads it).
 *
 * It runs macro steps k0 .. k1-1 of a plan fdi.fmi.master built (the same calls, in the same order, on the
 * same buffers as the master's Python loop, fdi/fmi/master_loop.py): per FMU, set the inputs that changed since
 * they were last sent (gathered from the signal buffers, converted to the input's type), doStep (timed), get
 * the outputs into the signal buffers, and check its Float64 outputs finite before another FMU reads them;
 * Gauss-Seidel along the sequence or Jacobi (all sets, all steps, all gets).  Before every FMU call it writes
 * the call's progress word (what the caller's time-out watches).  No allocation, no Python: the FMUs' own
 * functions are called through the pointers given, with their FMI 2.0 or FMI 3.0 signatures.
 *
 * An FMU that ends the simulation (FMI 2: fmi2DoStep returns fmi2Discard and fmi2GetBooleanStatus(fmi2Terminated)
 * is true; FMI 3: fmi3DoStep sets terminateSimulation) ends the run after the macro step it ended in: the other
 * FMUs complete that step, its row is recorded, and the loop returns with fail[1] = FDI_TERMINATED.
 */
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

/* The values' pointer is passed as void *: every FMI value type's pointer has the same representation on the
 * platforms FMI supports, and each function is called with the arity of its FMI version. */
typedef int (*get_set2_t)(void *, const unsigned int *, size_t, void *);
typedef int (*get_set3_t)(void *, const unsigned int *, size_t, void *, size_t);
typedef int (*do_step2_t)(void *, double, double, int);
typedef int (*do_step3_t)(void *, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*bool_status2_t)(void *, int, int *);
typedef int (*real_status2_t)(void *, int, double *);
typedef void (*fdi_fn)(void);  /* any of the above, as given (casts between function pointer types are ISO C) */

/* Value types of the signal buffers and of the calls (fdi/fmi/steploop.py KINDS): NumPy's f8 f4 i1 i2 i4 i8 u1
 * u2 u4 u8 and bool (one byte, FMI 3's fmi3Boolean). */
enum { K_F8, K_F4, K_I1, K_I2, K_I4, K_I8, K_U1, K_U2, K_U4, K_U8, K_BOOL };
static const size_t SIZE[] = {8, 4, 1, 2, 4, 8, 1, 2, 4, 8, 1};

typedef struct {
    fdi_fn fn;             /* fmi2Set* / fmi3Set* or fmi2Get* / fmi3Get* of the FMU */
    const unsigned int *vr;
    int64_t n;
    int64_t fmi3;          /* 1: FMI 3 signature (with nValues) */
    int64_t kind;          /* the call's value type (K_*) */
    int64_t src_kind;      /* a set: the value type of the signal buffer it gathers from */
    const int64_t *src;    /* a set: the slot of each value in that buffer; NULL: a get */
    void *store;           /* the signal buffer: a set gathers from it, a get writes into it from slot first */
    int64_t first;
    int64_t code;          /* progress code of the call (component index << 8 | call id) */
    void *buf;             /* a set: the values gathered for this step */
    void *last;            /* a set: the values last sent */
    int64_t have_last;
} fdi_call;

typedef struct {
    void *component;
    fdi_fn do_step;
    fdi_fn bool_status;               /* FMI 2: fmi2GetBooleanStatus and fmi2GetRealStatus */
    fdi_fn real_status;
    int64_t fmi3;
    int64_t step_code, bool_status_code, real_status_code;
    int64_t set0, nset, get0, nget;   /* its calls: calls[set0 .. set0+nset-1], calls[get0 .. get0+nget-1] */
    int64_t fin_first, fin_n;         /* its Float64 outputs in SR, checked finite (fin_n 0: no check) */
    double step_time;                 /* seconds inside doStep while every step is timed, accumulated */
    int64_t ended;                    /* 1: it ended the simulation */
    int64_t ended_status;             /* the status of the doStep that ended it */
    double ended_at;                  /* the last successful time it reported then */
    int64_t every;                    /* 1: time every doStep (the caller starts it at 1); 0: one in FDI_TIME_EVERY */
    int64_t n_every;                  /* doSteps timed while every */
    double sampled_time;              /* seconds inside the sampled doSteps, once sampling */
    int64_t n_sampled;                /* doSteps timed while sampling */
    int64_t n_sampling;               /* doSteps run while sampling (the caller scales sampled_time by these) */
} fdi_unit;

typedef struct {
    const void *store;     /* a signal buffer */
    int64_t size;          /* bytes per value */
    const int64_t *slots;
    int64_t n;
    void *rec;             /* (N + 1) x n values: row k + 1 gets store[slots] after macro step k */
} fdi_rec;

enum { FDI_OK = 0, FDI_FAILED = 1, FDI_NONFINITE = 2, FDI_TERMINATED = 3, FDI_EARLY = 4 };

/* Every doStep is timed, unless the FMU's steps are cheap: a clock read costs about as much as a native FMU's
 * whole step, so after FDI_PROBE_STEPS timed steps averaging under FDI_CHEAP seconds, an FMU's doStep is timed in
 * macro steps k with k % FDI_TIME_EVERY == 0 only (the caller scales that sum).  An FMU with expensive steps now
 * and then (a Python FMU sampling its reference in chunks, sizing a fault) stays timed at every step: sampling at
 * a fixed period would count such a step FDI_TIME_EVERY times, or never. */
#define FDI_TIME_EVERY 16
#define FDI_PROBE_STEPS 64
#define FDI_CHEAP 2e-6

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double load_f(const void *s, int64_t kind, int64_t i)
{
    return kind == K_F8 ? ((const double *)s)[i] : (double)((const float *)s)[i];
}

static int64_t load_i(const void *s, int64_t kind, int64_t i)
{
    switch (kind) {
    case K_I1: return ((const int8_t *)s)[i];
    case K_I2: return ((const int16_t *)s)[i];
    case K_I4: return ((const int32_t *)s)[i];
    case K_I8: return ((const int64_t *)s)[i];
    case K_U1: return ((const uint8_t *)s)[i];
    case K_U2: return ((const uint16_t *)s)[i];
    case K_U4: return ((const uint32_t *)s)[i];
    case K_U8: return (int64_t)((const uint64_t *)s)[i];
    default: return ((const bool *)s)[i];
    }
}

static void store_i(void *b, int64_t kind, int64_t i, int64_t v)
{
    switch (kind) {
    case K_I1: ((int8_t *)b)[i] = (int8_t)v; break;
    case K_I2: ((int16_t *)b)[i] = (int16_t)v; break;
    case K_I4: ((int32_t *)b)[i] = (int32_t)v; break;
    case K_I8: ((int64_t *)b)[i] = v; break;
    case K_U1: ((uint8_t *)b)[i] = (uint8_t)v; break;
    case K_U2: ((uint16_t *)b)[i] = (uint16_t)v; break;
    case K_U4: ((uint32_t *)b)[i] = (uint32_t)v; break;
    case K_U8: ((uint64_t *)b)[i] = (uint64_t)v; break;
    default: ((bool *)b)[i] = v != 0; break;
    }
}

/* buf[i] = store[src[i]], converted from src_kind to kind (the master connects only what converts: reals to
 * reals, integers to integers that hold them, booleans to booleans). */
static void gather(const fdi_call *c)
{
    const int64_t *src = c->src;
    if (c->kind == c->src_kind) {
        switch (SIZE[c->kind]) {
        case 8: for (int64_t i = 0; i < c->n; i++) ((uint64_t *)c->buf)[i] = ((const uint64_t *)c->store)[src[i]];
            break;
        case 4: for (int64_t i = 0; i < c->n; i++) ((uint32_t *)c->buf)[i] = ((const uint32_t *)c->store)[src[i]];
            break;
        case 2: for (int64_t i = 0; i < c->n; i++) ((uint16_t *)c->buf)[i] = ((const uint16_t *)c->store)[src[i]];
            break;
        default: for (int64_t i = 0; i < c->n; i++) ((uint8_t *)c->buf)[i] = ((const uint8_t *)c->store)[src[i]];
        }
    } else if (c->kind == K_F8) {
        for (int64_t i = 0; i < c->n; i++) ((double *)c->buf)[i] = load_f(c->store, c->src_kind, src[i]);
    } else if (c->kind == K_F4) {
        for (int64_t i = 0; i < c->n; i++) ((float *)c->buf)[i] = (float)load_f(c->store, c->src_kind, src[i]);
    } else {
        for (int64_t i = 0; i < c->n; i++) store_i(c->buf, c->kind, i, load_i(c->store, c->src_kind, src[i]));
    }
}

static int call_values(const fdi_unit *u, const fdi_call *c, void *values)
{
    return c->fmi3 ? ((get_set3_t)c->fn)(u->component, c->vr, (size_t)c->n, values, (size_t)c->n)
                   : ((get_set2_t)c->fn)(u->component, c->vr, (size_t)c->n, values);
}

static int set_inputs(fdi_unit *u, fdi_call *calls, volatile int64_t *prog, int64_t kb, int64_t *fail)
{
    for (int64_t j = u->set0; j < u->set0 + u->nset; j++) {
        fdi_call *c = &calls[j];
        size_t bytes = (size_t)c->n * SIZE[c->kind];
        gather(c);
        if (c->have_last && memcmp(c->buf, c->last, bytes) == 0) continue;  /* inputs keep their values */
        *prog = kb | c->code;
        int st = call_values(u, c, c->buf);
        if (st > 1) {
            fail[1] = FDI_FAILED; fail[2] = st; fail[3] = c->code;
            return 1;
        }
        memcpy(c->last, c->buf, bytes);
        c->have_last = 1;
    }
    return 0;
}

static int get_outputs(fdi_unit *u, fdi_call *calls, volatile int64_t *prog, int64_t kb, int64_t *fail)
{
    for (int64_t j = u->get0; j < u->get0 + u->nget; j++) {
        fdi_call *c = &calls[j];
        *prog = kb | c->code;
        int st = call_values(u, c, (char *)c->store + (size_t)c->first * SIZE[c->kind]);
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

/* 0: stepped; 1: failed (fail[] set); and u->ended set when the FMU ended the simulation. */
static void timed_step(fdi_unit *u, double dt)
{
    if (u->every) {
        u->step_time += dt;
        if (++u->n_every == FDI_PROBE_STEPS && u->step_time < FDI_CHEAP * (double)FDI_PROBE_STEPS)
            u->every = 0;
    } else {
        u->sampled_time += dt;
        u->n_sampled++;
    }
}

static int do_step(fdi_unit *u, double t, double h, volatile int64_t *prog, int64_t kb, int64_t *fail, int64_t k)
{
    *prog = kb | u->step_code;
    int timed = u->every || k % FDI_TIME_EVERY == 0;
    if (!u->every) u->n_sampling++;
    double a = timed ? now() : 0.0;
    int st;
    if (u->fmi3) {
        bool event = false, terminate = false, early = false;
        double last = t + h;
        st = ((do_step3_t)u->do_step)(u->component, t, h, true, &event, &terminate, &early, &last);
        if (timed) timed_step(u, now() - a);
        if (st <= 2 && terminate) {
            u->ended = 1; u->ended_status = st; u->ended_at = last;
            return 0;
        }
        if (st <= 1 && early) {
            fail[1] = FDI_EARLY; fail[2] = st; fail[3] = u->step_code;
            u->ended_at = last;
            return 1;
        }
    } else {
        st = ((do_step2_t)u->do_step)(u->component, t, h, 1);
        if (timed) timed_step(u, now() - a);
        if (st == 2 && u->bool_status) {
            int done = 0;
            *prog = kb | u->bool_status_code;
            if (((bool_status2_t)u->bool_status)(u->component, 3 /* fmi2Terminated */, &done) <= 1 && done) {
                double last = t + h;
                *prog = kb | u->real_status_code;
                if (((real_status2_t)u->real_status)(u->component, 2 /* fmi2LastSuccessfulTime */, &last) > 1)
                    last = t + h;
                u->ended = 1; u->ended_status = st; u->ended_at = last;
                return 0;
            }
        }
    }
    if (st > 1) {
        fail[1] = FDI_FAILED; fail[2] = st; fail[3] = u->step_code;
        return 1;
    }
    return 0;
}

#define FDI_COPY(T) for (int64_t i = 0; i < x->n; i++) ((T *)dst)[i] = ((const T *)x->store)[x->slots[i]]

static void record(const fdi_rec *recs, int64_t nrec, int64_t row)
{
    for (int64_t r = 0; r < nrec; r++) {
        const fdi_rec *x = &recs[r];
        char *dst = (char *)x->rec + (size_t)(row * x->n) * (size_t)x->size;
        switch (x->size) {
        case 8: FDI_COPY(uint64_t); break;
        case 4: FDI_COPY(uint32_t); break;
        case 2: FDI_COPY(uint16_t); break;
        default: FDI_COPY(uint8_t);
        }
    }
}

/* Macro steps k0 .. k1-1 (time t0 + k h).  Returns the step reached: k1, or the step in which fail[] was set
 * (fail[0] the unit, fail[1] FDI_FAILED with fail[2] the status and fail[3] the call's code, FDI_NONFINITE, or
 * FDI_EARLY), or, when an FMU ended the simulation in macro step k, k + 1 with fail[1] = FDI_TERMINATED and
 * fail[0] the first unit that ended it (its row k + 1 recorded). */
int64_t fdi_step_loop(fdi_unit *units, int64_t nu, fdi_call *calls, const double *SR, double t0, double h,
                      int64_t k0, int64_t k1, int64_t jacobi, const fdi_rec *recs, int64_t nrec,
                      volatile int64_t *prog, int64_t *fail)
{
    for (int64_t k = k0; k < k1; k++) {
        double t = t0 + (double)k * h;
        int64_t kb = (k + 2) << 24;
        if (jacobi) {
            for (int64_t ui = 0; ui < nu; ui++)
                if (set_inputs(&units[ui], calls, prog, kb, fail)) { fail[0] = ui; return k; }
            for (int64_t ui = 0; ui < nu; ui++)
                if (do_step(&units[ui], t, h, prog, kb, fail, k)) { fail[0] = ui; return k; }
            for (int64_t ui = 0; ui < nu; ui++)
                if (get_outputs(&units[ui], calls, prog, kb, fail)) { fail[0] = ui; return k; }
            for (int64_t ui = 0; ui < nu; ui++)
                if (finite_outputs(&units[ui], SR, fail)) { fail[0] = ui; return k; }
        } else {
            for (int64_t ui = 0; ui < nu; ui++) {
                fdi_unit *u = &units[ui];
                if (set_inputs(u, calls, prog, kb, fail) || do_step(u, t, h, prog, kb, fail, k) ||
                    get_outputs(u, calls, prog, kb, fail) || finite_outputs(u, SR, fail)) {
                    fail[0] = ui;
                    return k;
                }
            }
        }
        record(recs, nrec, k + 1);
        for (int64_t ui = 0; ui < nu; ui++) {
            if (units[ui].ended) {
                fail[0] = ui; fail[1] = FDI_TERMINATED;
                return k + 1;
            }
        }
    }
    return k1;
}

/* FMI functions that do nothing, for measuring the loop's own cost: the same loop on the same plan with these in
 * place of the FMUs' functions takes the master's time alone (benchmarks/bench_native_system.py). */
static int stub_values(void *c, const unsigned int *vr, size_t n, void *v)
{
    (void)c; (void)vr; (void)n; (void)v;
    return 0;
}
static int stub_do_step(void *c, double t, double h, int no_prior)
{
    (void)c; (void)t; (void)h; (void)no_prior;
    return 0;
}

/* Replace every FMI function of the plan by a stub (of FMI 2 signature): calls[i].fn, units[j].do_step. */
void fdi_use_stubs(fdi_unit *units, int64_t nu, fdi_call *calls)
{
    for (int64_t ui = 0; ui < nu; ui++) {
        fdi_unit *u = &units[ui];
        u->do_step = (fdi_fn)stub_do_step;
        u->fmi3 = 0;
        for (int64_t j = u->set0; j < u->set0 + u->nset; j++) { calls[j].fn = (fdi_fn)stub_values; calls[j].fmi3 = 0; }
        for (int64_t j = u->get0; j < u->get0 + u->nget; j++) { calls[j].fn = (fdi_fn)stub_values; calls[j].fmi3 = 0; }
    }
}
