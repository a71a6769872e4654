/*
 * fdi_fmu_core.h -- the version-independent core of the FMI layer of fdi's native FMUs (fdi_fmu.h explains the
 * layout).  Included by exactly one file, the FMI API of the FMU's version (fmi2Functions.c or fmi3Functions.c),
 * which defines FDI_FMI_VERSION, FDI_TYPE_NAMES (its names of the four types), FDI_VR_TYPE (its value reference
 * type) and, after this header, the three functions that reach the host:
 *
 *   fdi_host_alloc(inst, n)    n zeroed bytes (FMI 2.0: allocateMemory; FMI 3.0: calloc), or NULL
 *   fdi_host_free(inst, p)     gives them back
 *   fdi_host_log(inst, status, category, message)
 *
 * so an FMU is its model's sources, its variable table, this layer and one API file: one translation unit for the
 * layer, whatever the version.  Every core function takes the FMI function's name (`fn`) for its messages.
 *
 * Variables keep the names, value references, types, causalities, variabilities and start values of the table.
 * Inputs and tunable parameters can be set at any time, fixed parameters until initialisation ends (later:
 * error), design parameters only to their start value, outputs never (error).  String values are copied with the
 * host's memory when they are set; doStep never allocates.  The FMU state is one block of the host's memory: a
 * header, the variables, the model's state (no pointers in it) and the String values; serialised, that block byte
 * for byte, read back only by an FMU with the same GUID and sizes.
 */
#ifndef FDI_FMU_CORE_H
#define FDI_FMU_CORE_H

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#define FDI_DEFINE_TABLES
#include "fdi_fmu.h"

#ifdef FDI_MODEL_HEADER
#include FDI_MODEL_HEADER  /* a model whose hooks come as a header (no translation unit of its own) */
#endif

enum { M_INSTANTIATED, M_INITIALIZATION, M_STEP, M_TERMINATED, M_ERROR };

#define ANY ((1u << M_INSTANTIATED) | (1u << M_INITIALIZATION) | (1u << M_STEP) | (1u << M_TERMINATED) | \
             (1u << M_ERROR))
#define RUNNING ((1u << M_INSTANTIATED) | (1u << M_INITIALIZATION) | (1u << M_STEP))

static void *fdi_host_alloc(const fdi_instance *inst, size_t n);
static void fdi_host_free(const fdi_instance *inst, void *p);
static void fdi_host_log(const fdi_instance *inst, int status, const char *category, const char *message);

static const char *const status_category[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                              "logStatusFatal"};

void fdi_log(fdi_instance *inst, int status, const char *fmt, ...)
{
    char msg[1024];
    int k;
    va_list ap;
    if (inst == NULL) {
        return;
    }
    k = snprintf(msg, sizeof msg, "%s '%s': ", FDI_MODEL_NAME, inst->name);
    if (k < 0 || (size_t)k >= sizeof msg) {
        k = 0;
    }
    va_start(ap, fmt);
    vsnprintf(msg + k, sizeof msg - (size_t)k, fmt, ap);
    va_end(ap);
    fdi_host_log(inst, status, status_category[status >= 0 && status <= 4 ? status : 3], msg);
}

void fdi_fail(fdi_instance *inst)
{
    inst->mode = M_ERROR;
}

int fdi_stepping(const fdi_instance *inst)
{
    return inst->mode == M_STEP;
}

static int core_finite(double v)
{
    double d = v - v;
    return d == d;
}

/* v as Python's repr prints it, for messages: the fewest digits (15, else 17) that read back as v */
static const char *core_num(double v, char buf[32])
{
    if (!core_finite(v)) {
        strcpy(buf, v != v ? "nan" : (v > 0 ? "inf" : "-inf"));
        return buf;
    }
    snprintf(buf, 32, "%.15g", v);
    if (strtod(buf, NULL) != v) {
        snprintf(buf, 32, "%.17g", v);
    }
    if (strpbrk(buf, ".e,") == NULL) {
        strcat(buf, ".0");
    }
    return buf;
}

const char *fdi_string(const fdi_instance *inst, int i)
{
    if (i < 0 || i >= FDI_NSTR) {
        return "";
    }
    return inst->string[i] != NULL ? inst->string[i] : fdi_str_start[i];
}

int fdi_first_nonfinite(const fdi_instance *inst, int first, int n)
{
    int i;
    for (i = first; i < first + n; ++i) {
        if (!core_finite(inst->real[i])) {
            return i;
        }
    }
    return -1;
}

/* Python's round(): to the nearest integer, ties to even */
static double round_half_even(double x)
{
    double r = floor(x + 0.5);
    if (r - x == 0.5 && fmod(r, 2.0) != 0.0) {
        r -= 1.0;
    }
    return r;
}

int fdi_samples(fdi_instance *inst, double t, double dt, int *n, double *h)
{
    char b[32];
#ifdef FDI_R_h
    char c[32];
    double hs = inst->real[FDI_R_h], k;
    *h = hs;
    *n = 0;
    if (!(core_finite(dt) && dt > 0)) {
        fdi_log(inst, FDI_ERROR, "communication step size %s s at t = %.9g s; expected a positive whole multiple of "
                "the sample time h = %s s", core_num(dt, b), t, core_num(hs, c));
        return FDI_ERROR;
    }
    k = round_half_even(dt / hs);
    if (k < 1 || fabs(dt - k * hs) > 1e-9 * (dt > hs ? dt : hs) || k > 2147483647.0) {
        fdi_log(inst, FDI_ERROR, "communication step size %s s at t = %.9g s is not a whole multiple of the sample "
                "time h = %s s; step with h (or n h: n samples with the inputs held), %s", core_num(dt, b), t,
                core_num(hs, c), fdi_real_kind[FDI_R_h] == FDI_DESIGN ? "or generate the FMU for the master's step "
                "(h is fixed by its design)" : "or set the parameter h to the master's step");
        return FDI_ERROR;
    }
    *n = (int)k;
    return FDI_OK;
#else
    *h = dt;
    *n = 1;
    if (!(core_finite(dt) && dt > 0)) {
        fdi_log(inst, FDI_DISCARD, "communication step size %s at t = %.9g s; expected a positive finite number",
                core_num(dt, b), t);
        return FDI_DISCARD;
    }
    return FDI_OK;
#endif
}

double fdi_sample_at(double t, double h, int j)
{
    double k = round_half_even(t / h);
    if (j == 0) {
        return k * h == t ? k * h : t;
    }
    return k * h == t ? (k + j) * h : t + j * h;
}

int fdi_finite_inputs(fdi_instance *inst, int first, int n, double t, const char *what)
{
    char b[32];
    int i = fdi_first_nonfinite(inst, first, n);
    if (i < 0) {
        return FDI_OK;
    }
    fdi_log(inst, FDI_DISCARD, "%s %s = %s at t = %.9g s is not finite; expected a finite number (the step was not "
            "taken and the outputs keep their previous values)", what, fdi_real_name[i], core_num(inst->real[i], b), t);
    return FDI_DISCARD;
}

/* ---------------------------------------------------------------- instances */

static void free_strings(fdi_instance *inst)
{
    int i;
    for (i = 0; i < FDI_NSTR; ++i) {
        if (inst->string[i] != NULL) {
            fdi_host_free(inst, inst->string[i]);
            inst->string[i] = NULL;
        }
    }
}

static void set_defaults(fdi_instance *inst)
{
    int i;
    for (i = 0; i < FDI_NREAL; ++i) {
        inst->real[i] = fdi_real_start[i];
    }
    for (i = 0; i < FDI_NINT; ++i) {
        inst->integer[i] = fdi_int_start[i];
    }
    for (i = 0; i < FDI_NBOOL; ++i) {
        inst->boolean[i] = fdi_bool_start[i];
    }
    free_strings(inst);
    inst->start_time = 0.0;
    inst->stop_time = 0.0;
    inst->has_stop_time = 0;
    inst->time = 0.0;
    fdi_comp_reset(inst);
}

/* a message before there is an instance (host from `proto`) */
static void log_host(const fdi_instance *proto, const char *fmt, const char *arg)
{
    char msg[384], text[640];
    snprintf(msg, sizeof msg, fmt, arg);
    snprintf(text, sizeof text, "%s '%s': %s", FDI_MODEL_NAME, proto->name, msg);
    fdi_host_log(proto, FDI_ERROR, "logStatusError", text);
}

/* a new instance with the host of `proto` (env, log_message, name set), or NULL (logged) */
static fdi_instance *core_instantiate(fdi_instance *proto, const char *fn, const char *token, int logging)
{
    fdi_instance *inst;
    if (token == NULL || strcmp(token, FDI_GUID) != 0) {
        char msg[256];
        snprintf(msg, sizeof msg, "%.40s: GUID %.80s does not match this binary's " FDI_GUID, fn,
                 token != NULL ? token : "(null)");
        log_host(proto, "%s", msg);
        return NULL;
    }
    inst = (fdi_instance *)fdi_host_alloc(proto, sizeof(fdi_instance));
    if (inst == NULL) {
        log_host(proto, "%s: out of memory", fn);
        return NULL;
    }
    *inst = *proto;
    inst->state = fdi_host_alloc(proto, fdi_comp_state_size());
    if (inst->state == NULL) {
        log_host(proto, "%s: out of memory", fn);
        fdi_host_free(proto, inst);
        return NULL;
    }
    inst->logging = logging ? 1 : 0;
    inst->mode = M_INSTANTIATED;
    set_defaults(inst);
    return inst;
}

static void core_free(fdi_instance *inst)
{
    if (inst == NULL) {
        return;
    }
    free_strings(inst);
    fdi_host_free(inst, inst->state);
    fdi_host_free(inst, inst);
}

static int check_mode(fdi_instance *inst, const char *fn, unsigned allowed)
{
    if (inst == NULL) {
        return 0;
    }
    if (!((1u << inst->mode) & allowed)) {
        fdi_log(inst, FDI_ERROR, "%s: not allowed in the current state of the FMU (state %d)", fn, inst->mode);
        return 0;
    }
    return 1;
}

static int core_set_logging(fdi_instance *inst, const char *fn, int on)
{
    if (!check_mode(inst, fn, ANY)) {
        return FDI_ERROR;
    }
    inst->logging = on ? 1 : 0;
    return FDI_OK;
}

static int core_enter_initialization(fdi_instance *inst, const char *fn, double start, int has_stop, double stop)
{
    if (!check_mode(inst, fn, 1u << M_INSTANTIATED)) {
        return FDI_ERROR;
    }
    inst->start_time = start;
    inst->time = start;
    inst->has_stop_time = has_stop ? 1 : 0;
    inst->stop_time = has_stop ? stop : 0.0;
    inst->mode = M_INITIALIZATION;
    return FDI_OK;
}

static int core_exit_initialization(fdi_instance *inst, const char *fn)
{
    if (!check_mode(inst, fn, 1u << M_INITIALIZATION)) {
        return FDI_ERROR;
    }
#ifdef FDI_R_h
    if (!(core_finite(inst->real[FDI_R_h]) && inst->real[FDI_R_h] > 0.0)) {  /* fdi.fmi.slave.sample_time */
        char b[32];
        fdi_log(inst, FDI_ERROR, "exit_initialization_mode failed: h (sample time) must be %s; got %s",
                core_finite(inst->real[FDI_R_h]) ? "greater than 0.0" : "a finite number",
                core_num(inst->real[FDI_R_h], b));
        inst->mode = M_ERROR;
        return FDI_ERROR;
    }
#endif
    if (fdi_comp_init(inst) >= FDI_DISCARD) {
        inst->mode = M_ERROR;
        return FDI_ERROR;
    }
    inst->mode = M_STEP;
    return FDI_OK;  /* a warning is in the log, as the pythonfmu FMUs report it */
}

static int core_terminate(fdi_instance *inst, const char *fn)
{
    if (!check_mode(inst, fn, (1u << M_STEP) | (1u << M_ERROR))) {
        return FDI_ERROR;
    }
    inst->mode = M_TERMINATED;
    return FDI_OK;
}

static int core_reset(fdi_instance *inst, const char *fn)
{
    if (!check_mode(inst, fn, ANY)) {
        return FDI_ERROR;
    }
    set_defaults(inst);
    inst->mode = M_INSTANTIATED;
    return FDI_OK;
}

static int core_step(fdi_instance *inst, const char *fn, double t, double h)
{
    int st;
    if (!check_mode(inst, fn, 1u << M_STEP)) {
        return FDI_ERROR;
    }
    st = fdi_comp_step(inst, t, h);
    if (st == FDI_OK || st == FDI_WARNING) {
        inst->time = t + h;
        return st;
    }
    if (st != FDI_DISCARD) {
        inst->mode = M_ERROR;
        return FDI_ERROR;
    }
    return FDI_DISCARD;
}

/* ---------------------------------------------------------------- get and set */

static const char *const type_name[] = {FDI_TYPE_NAMES};  /* the API's names of Real, Integer, Boolean, String */

/* the index of value reference vr among the variables of type `type`, or -1 (logged) */
static int lookup(fdi_instance *inst, const char *fn, unsigned vr, int type, const char *tname)
{
    if (vr >= FDI_NVR || fdi_vr_type[vr] != type) {
        fdi_log(inst, FDI_ERROR, "%s: unknown %s value reference %u", fn, tname, vr);
        return -1;
    }
    return fdi_vr_index[vr];
}

/* the start of a get or set call allowed in the modes `allowed` (nvalues: FMI 3.0's count, nvr for FMI 2.0) */
static int core_begin(fdi_instance *inst, const char *fn, unsigned allowed, size_t nvr, size_t nvalues)
{
    if (!check_mode(inst, fn, allowed)) {
        return FDI_ERROR;
    }
    if (nvalues != nvr) {
        fdi_log(inst, FDI_ERROR, "%s: %u values for %u value references; every variable of this FMU is a scalar", fn,
                (unsigned)nvalues, (unsigned)nvr);
        return FDI_ERROR;
    }
    return FDI_OK;
}

/* a typed get or set function of either API, `Status name(Handle, vr[], nvr, ...)`: the call checked (mode `allowed`,
 * `nvalues` values), then every value reference looked up among the variables of `type` with `lookup_fn` (index j)
 * and `stmt` run on it (element i; a statement that returns on an error); the first error stops */
#define FDI_ACCESSOR(Status, name, Handle, nvalues, allowed, type, lookup_fn, stmt, ...)                       \
    Status name(Handle instance, const FDI_VR_TYPE vr[], size_t nvr, __VA_ARGS__)                           \
    {                                                                                                         \
        fdi_instance *inst = (fdi_instance *)instance;                                                        \
        size_t i;                                                                                             \
        if (core_begin(inst, #name, allowed, nvr, nvalues) != FDI_OK) {                                       \
            return (Status)FDI_ERROR;                                                                         \
        }                                                                                                     \
        for (i = 0; i < nvr; ++i) {                                                                           \
            int j = lookup_fn(inst, #name, vr[i], type, type_name[type]);                                     \
            if (j < 0) {                                                                                      \
                return (Status)FDI_ERROR;                                                                     \
            }                                                                                                 \
            stmt                                                                                              \
        }                                                                                                     \
        return (Status)FDI_OK;                                                                                \
    }

static const char *const *const table_name[] = {fdi_real_name, fdi_int_name, fdi_bool_name, fdi_str_name};
static const int *const table_kind[] = {fdi_real_kind, fdi_int_kind, fdi_bool_kind, fdi_str_kind};

/* may variable j of `type` take `value` now (a String's value is `text`)?  FDI_OK or FDI_ERROR (logged) */
static int settable(fdi_instance *inst, const char *fn, int type, int j, double value, const char *text)
{
    const char *name = table_name[type][j];
    int kind = table_kind[type][j];
    if (kind == FDI_OUTPUT) {
        fdi_log(inst, FDI_ERROR, "%s: %s is an output and cannot be set", fn, name);
        return FDI_ERROR;
    }
    if ((kind == FDI_FIXED || kind == FDI_DESIGN) && inst->mode == M_STEP) {
        fdi_log(inst, FDI_ERROR, "%s: %s is a fixed parameter and cannot change after initialisation (parameter %s "
                "is fixed until reset or a new instance)", fn, name, name);
        return FDI_ERROR;
    }
    if (kind == FDI_DESIGN) {
        double d = type == FDI_REAL ? fdi_real_start[j] : type == FDI_INTEGER ? fdi_int_start[j] :
                   type == FDI_BOOLEAN ? fdi_bool_start[j] : 0.0;
        int differs = type == FDI_STRING ? strcmp(text, fdi_str_start[j]) != 0 :
                      value != d && fabs(value - d) > 1e-12 * fabs(d);
        if (differs) {
            char a[64], b[64];
            if (type == FDI_BOOLEAN) {
                strcpy(a, value != 0.0 ? "true" : "false");
                strcpy(b, d != 0.0 ? "true" : "false");
            } else {
                snprintf(a, sizeof a, "%.15g", value);
                snprintf(b, sizeof b, "%.15g", d);
            }
            fdi_log(inst, FDI_ERROR, "%s: parameter %s = %s differs from the design value %s this FMU was generated "
                    "for; the design is fixed at generation time: regenerate it (fdi codegen / fdi build) for another "
                    "design", fn, name, type == FDI_STRING ? text : a, type == FDI_STRING ? fdi_str_start[j] : b);
            return FDI_ERROR;
        }
    }
#ifdef FDI_SET_CHECK
    return fdi_comp_check(inst, fn, type, j, value);
#else
    return FDI_OK;
#endif
}

static void changed(fdi_instance *inst, int type, int j)
{
    if (table_kind[type][j] == FDI_TUNABLE && inst->mode == M_STEP) {
        fdi_comp_changed(inst, type, j);
    }
}

/* set the numeric variable j of `type` (Real, Integer, Boolean) to v, checked */
static int core_set_number(fdi_instance *inst, const char *fn, int type, int j, double v)
{
    if (settable(inst, fn, type, j, v, NULL) != FDI_OK) {
        return FDI_ERROR;
    }
    if (type == FDI_REAL) {
        inst->real[j] = v;
    } else if (type == FDI_INTEGER) {
        inst->integer[j] = (int)v;
    } else {
        inst->boolean[j] = v != 0.0;
    }
    changed(inst, type, j);
    return FDI_OK;
}

static int core_set_string(fdi_instance *inst, const char *fn, int j, const char *value)
{
    const char *v = value != NULL ? value : "";
    size_t len = strlen(v);
    char *copy;
    if (settable(inst, fn, FDI_STRING, j, 0.0, v) != FDI_OK) {
        return FDI_ERROR;
    }
    copy = (char *)fdi_host_alloc(inst, len + 1);
    if (copy == NULL) {
        fdi_log(inst, FDI_ERROR, "%s: out of memory for %s (%u characters)", fn, fdi_str_name[j], (unsigned)len);
        return FDI_ERROR;
    }
    memcpy(copy, v, len + 1);
    if (inst->string[j] != NULL) {
        fdi_host_free(inst, inst->string[j]);
    }
    inst->string[j] = copy;
    changed(inst, FDI_STRING, j);
    return FDI_OK;
}

/* ---------------------------------------------------------------- FMU state */

#define STATE_MAGIC "fdi-native-st 1"

typedef struct {
    char magic[16];
    char guid[64];
    size_t size;         /* bytes of the whole block */
    size_t comp_size;
    int mode;
    int has_stop_time;
    double start_time, stop_time, time;
    size_t str_len[FDI_NSTR + 1];
    int str_set[FDI_NSTR + 1];
} saved;

#define VALUES_SIZE (sizeof(double) * FDI_NREAL + sizeof(int) * FDI_NINT + sizeof(int) * FDI_NBOOL)

static size_t block_size(size_t strings)
{
    return sizeof(saved) + VALUES_SIZE + fdi_comp_state_size() + strings;
}

/* copy the variables and the model's state between an instance and the bytes at p (to_block: into p) */
static unsigned char *copy_values(fdi_instance *inst, unsigned char *p, int to_block)
{
    struct { void *at; size_t n; } part[4];
    int i;
    part[0].at = inst->real;
    part[0].n = sizeof(double) * FDI_NREAL;
    part[1].at = inst->integer;
    part[1].n = sizeof(int) * FDI_NINT;
    part[2].at = inst->boolean;
    part[2].n = sizeof(int) * FDI_NBOOL;
    part[3].at = inst->state;
    part[3].n = fdi_comp_state_size();
    for (i = 0; i < 4; ++i) {
        if (to_block) {
            memcpy(p, part[i].at, part[i].n);
        } else {
            memcpy(part[i].at, p, part[i].n);
        }
        p += part[i].n;
    }
    return p;
}

static int core_get_state(fdi_instance *inst, const char *fn, void **state)
{
    size_t strings = 0, size;
    saved *b;
    unsigned char *p;
    int i;
    if (!check_mode(inst, fn, ANY)) {
        return FDI_ERROR;
    }
    if (state == NULL) {
        fdi_log(inst, FDI_ERROR, "%s: the FMU state pointer is NULL", fn);
        return FDI_ERROR;
    }
    for (i = 0; i < FDI_NSTR; ++i) {
        strings += strlen(fdi_string(inst, i)) + 1;
    }
    size = block_size(strings);
    b = (saved *)*state;
    if (b == NULL || b->size != size) {  /* a new block, or one of another size: replaced */
        if (b != NULL) {
            fdi_host_free(inst, b);
        }
        b = (saved *)fdi_host_alloc(inst, size);
        if (b == NULL) {
            fdi_log(inst, FDI_ERROR, "%s: out of memory (%u bytes)", fn, (unsigned)size);
            *state = NULL;
            return FDI_ERROR;
        }
    }
    memset(b, 0, sizeof *b);
    memcpy(b->magic, STATE_MAGIC, sizeof STATE_MAGIC);
    strncpy(b->guid, FDI_GUID, sizeof b->guid - 1);
    b->size = size;
    b->comp_size = fdi_comp_state_size();
    b->mode = inst->mode;
    b->has_stop_time = inst->has_stop_time;
    b->start_time = inst->start_time;
    b->stop_time = inst->stop_time;
    b->time = inst->time;
    p = copy_values(inst, (unsigned char *)b + sizeof(saved), 1);
    for (i = 0; i < FDI_NSTR; ++i) {
        const char *v = fdi_string(inst, i);
        b->str_len[i] = strlen(v);
        b->str_set[i] = inst->string[i] != NULL;
        memcpy(p, v, b->str_len[i] + 1);
        p += b->str_len[i] + 1;
    }
    *state = b;
    return FDI_OK;
}

static int valid_block(fdi_instance *inst, const char *fn, const saved *b, size_t size)
{
    size_t strings = 0;
    int i;
    if (b == NULL || size < sizeof(saved) || memcmp(b->magic, STATE_MAGIC, sizeof STATE_MAGIC) != 0 ||
        strncmp(b->guid, FDI_GUID, sizeof b->guid) != 0 || b->size != size ||
        b->comp_size != fdi_comp_state_size()) {
        fdi_log(inst, FDI_ERROR, "%s: not a state of this FMU (%s %s)", fn, FDI_MODEL_NAME, FDI_GUID);
        return 0;
    }
    for (i = 0; i < FDI_NSTR; ++i) {
        strings += b->str_len[i] + 1;
    }
    if (block_size(strings) != size) {
        fdi_log(inst, FDI_ERROR, "%s: a state of this FMU with inconsistent sizes", fn);
        return 0;
    }
    return 1;
}

static int core_set_state(fdi_instance *inst, const char *fn, const void *state)
{
    const saved *b = (const saved *)state;
    const unsigned char *q;
    int i;
    if (!check_mode(inst, fn, ANY) || !valid_block(inst, fn, b, b ? b->size : 0)) {
        return FDI_ERROR;
    }
    q = (const unsigned char *)b + sizeof(saved) + VALUES_SIZE + b->comp_size;
    for (i = 0; i < FDI_NSTR; ++i) {  /* the strings first: the only part that can fail (memory) */
        if (b->str_set[i]) {
            char *copy = (char *)fdi_host_alloc(inst, b->str_len[i] + 1);
            if (copy == NULL) {
                fdi_log(inst, FDI_ERROR, "%s: out of memory", fn);
                return FDI_ERROR;
            }
            memcpy(copy, q, b->str_len[i] + 1);
            if (inst->string[i] != NULL) {
                fdi_host_free(inst, inst->string[i]);
            }
            inst->string[i] = copy;
        } else if (inst->string[i] != NULL) {
            fdi_host_free(inst, inst->string[i]);
            inst->string[i] = NULL;
        }
        q += b->str_len[i] + 1;
    }
    copy_values(inst, (unsigned char *)b + sizeof(saved), 0);
    inst->mode = b->mode;
    inst->has_stop_time = b->has_stop_time;
    inst->start_time = b->start_time;
    inst->stop_time = b->stop_time;
    inst->time = b->time;
    return FDI_OK;
}

static int core_free_state(fdi_instance *inst, const char *fn, void **state)
{
    if (!check_mode(inst, fn, ANY) || state == NULL) {
        return FDI_ERROR;
    }
    if (*state != NULL) {
        fdi_host_free(inst, *state);
        *state = NULL;
    }
    return FDI_OK;
}

static int core_state_size(fdi_instance *inst, const char *fn, const void *state, size_t *size)
{
    const saved *b = (const saved *)state;
    if (!check_mode(inst, fn, ANY) || size == NULL || !valid_block(inst, fn, b, b ? b->size : 0)) {
        return FDI_ERROR;
    }
    *size = b->size;
    return FDI_OK;
}

static int core_serialize(fdi_instance *inst, const char *fn, const void *state, unsigned char *out, size_t size)
{
    const saved *b = (const saved *)state;
    if (!check_mode(inst, fn, ANY) || out == NULL || !valid_block(inst, fn, b, b ? b->size : 0)) {
        return FDI_ERROR;
    }
    if (size < b->size) {
        fdi_log(inst, FDI_ERROR, "%s: %u bytes given; the state needs %u", fn, (unsigned)size, (unsigned)b->size);
        return FDI_ERROR;
    }
    memcpy(out, b, b->size);
    return FDI_OK;
}

static int core_deserialize(fdi_instance *inst, const char *fn, const unsigned char *bytes, size_t size, void **state)
{
    saved head;
    void *copy;
    if (!check_mode(inst, fn, ANY) || bytes == NULL || state == NULL) {
        return FDI_ERROR;
    }
    if (size < sizeof head) {
        fdi_log(inst, FDI_ERROR, "%s: %u bytes are not a state of this FMU", fn, (unsigned)size);
        return FDI_ERROR;
    }
    memcpy(&head, bytes, sizeof head);  /* the bytes need not be aligned */
    if (!valid_block(inst, fn, &head, size)) {
        return FDI_ERROR;
    }
    copy = fdi_host_alloc(inst, size);
    if (copy == NULL) {
        fdi_log(inst, FDI_ERROR, "%s: out of memory (%u bytes)", fn, (unsigned)size);
        return FDI_ERROR;
    }
    memcpy(copy, bytes, size);
    *state = copy;
    return FDI_OK;
}

/* the six FMU state functions of either API (their names differ in case between FMI 2.0 and 3.0) */
#define FDI_STATE_API(Status, Handle, State, Byte, get, set, free_, size_, serialize, deserialize)                \
    Status get(Handle instance, State *s)                                                                       \
    {                                                                                                           \
        return (Status)core_get_state((fdi_instance *)instance, #get, s);                                       \
    }                                                                                                           \
    Status set(Handle instance, State s)                                                                        \
    {                                                                                                           \
        return (Status)core_set_state((fdi_instance *)instance, #set, s);                                       \
    }                                                                                                           \
    Status free_(Handle instance, State *s)                                                                     \
    {                                                                                                           \
        return (Status)core_free_state((fdi_instance *)instance, #free_, s);                                    \
    }                                                                                                           \
    Status size_(Handle instance, State s, size_t *size)                                                        \
    {                                                                                                           \
        return (Status)core_state_size((fdi_instance *)instance, #size_, s, size);                              \
    }                                                                                                           \
    Status serialize(Handle instance, State s, Byte bytes[], size_t size)                                       \
    {                                                                                                           \
        return (Status)core_serialize((fdi_instance *)instance, #serialize, s, (unsigned char *)bytes, size);   \
    }                                                                                                           \
    Status deserialize(Handle instance, const Byte bytes[], size_t size, State *s)                              \
    {                                                                                                           \
        return (Status)core_deserialize((fdi_instance *)instance, #deserialize, (const unsigned char *)bytes,   \
                                        size, s);                                                               \
    }

/* a function of the standard this FMU does not provide: FDI_ERROR, logged with the capability flag that says so */
static int core_unsupported(fdi_instance *inst, const char *fn, const char *why)
{
    if (inst != NULL) {
        fdi_log(inst, FDI_ERROR, "%s: not supported by this FMU (%s)", fn, why);
    }
    return FDI_ERROR;
}

#endif
