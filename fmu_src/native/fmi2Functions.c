/*
 * FMI 2.0 co-simulation wrapper around the generated diagnoser library
 * (fdi_diag.h / fdi_diag.c).  Part of fdi's native diagnoser FMU; the variable
 * table (names, kinds, start values, GUID) is generated into fdi_diag_fmu.h.
 *
 * Step convention (the same as the pythonfmu Diagnoser): fmi2DoStep(t, h)
 * reads the inputs (the values at t), first completes the previous sample
 * (fdi_diag_advance with the measurement evaluated at t - h and the torque
 * input read now: in the robot's loop, where the Diagnoser steps before the
 * Supervisor, that is the command computed from that measurement), then
 * computes the outputs at t from y(t) (fdi_diag_evaluate).  The first step
 * advances nothing.  fmi2DoStep(t, n h) takes the n samples t, t + h, ...,
 * t + (n - 1) h that way with the inputs held, and outputs those of the last;
 * a step that is not a whole multiple of h is fmi2Error with the reason.
 *
 * FMU state: fmi2GetFMUstate copies the instance (mode, time, every variable,
 * the library's state struct, the previous measurement); fmi2SetFMUstate puts
 * a copy back (keeping the instance's callbacks, name and logging flag); the
 * serialised form is a header (a magic string and this FMU's GUID) and those
 * bytes, read back only by an FMU with the same GUID.
 *
 * Design parameters are fixed when the code is generated: setting one to a
 * different value is refused with fmi2Error and a log message.  The initial
 * state estimate X0..Vphi0 and the threshold can be set (the threshold is
 * tunable during the run).  A NaN or Inf input makes fmi2DoStep return
 * fmi2Error with a message naming the input.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fdi_diag.h"
#include "fdi_diag_fmu.h"

enum mode { M_INSTANTIATED, M_INITIALIZATION, M_STEP, M_TERMINATED, M_ERROR };

typedef struct {
    const fmi2CallbackFunctions *cb;
    char name[128];
    int logging;
    enum mode mode;
    double time;
    double real[FDI_FMU_NREAL];
    fmi2Boolean boolean[FDI_FMU_NBOOL];
    fdi_diag_state diag;
    double y_prev[FDI_DIAG_NY];     /* the measurement evaluated at the previous step */
    int have_prev;                  /* 1 once a step has evaluated one */
} Instance;

/* An FMU state: a copy of the instance, behind a magic number. */
#define FDI_STATE_MAGIC 0x66646953u  /* "fdiS" */
#define FDI_STATE_HEADER "fdi DiagnoserNative state 1 "
typedef struct {
    unsigned magic;
    Instance copy;
} FmuState;

static void logf_(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status, const char *category,
                  const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    if (cb == NULL || cb->logger == NULL) {
        return;
    }
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    cb->logger(cb->componentEnvironment, name, status, category, "%s", msg);
}

#define LOG_ERROR(inst, ...) logf_((inst)->cb, (inst)->name, fmi2Error, "logStatusError", __VA_ARGS__)

static void log_call(Instance *inst, const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    if (!inst->logging || inst->cb->logger == NULL) {
        return;
    }
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    inst->cb->logger(inst->cb->componentEnvironment, inst->name, fmi2OK, "logAll", "%s", msg);
}

static fmi2Status fail(Instance *inst)
{
    inst->mode = M_ERROR;
    return fmi2Error;
}

static int is_finite(double v)
{
    double d = v - v;
    return d == d;
}

static double absval(double v)
{
    return v < 0.0 ? -v : v;
}

/* v with the fewest digits (15, else 17) that read back as v, as Python's repr: "0.0015", not 0.0014999999999999999. */
static const char *shortest(char buf[32], double v)
{
    snprintf(buf, 32, "%.15g", v);
    if (strtod(buf, NULL) != v) {
        snprintf(buf, 32, "%.17g", v);
    }
    return buf;
}

static void set_defaults(Instance *inst)
{
    size_t i;
    for (i = 0; i < FDI_FMU_NREAL; ++i) {
        inst->real[i] = fdi_fmu_real_start[i];
    }
    for (i = 0; i < FDI_FMU_NBOOL; ++i) {
        inst->boolean[i] = fdi_fmu_bool_start[i];
    }
    inst->time = 0.0;
    inst->have_prev = 0;
}

static int check_mode(Instance *inst, const char *fn, unsigned allowed)
{
    if (inst == NULL) {
        return 0;
    }
    if (!((1u << inst->mode) & allowed)) {
        LOG_ERROR(inst, "%s: not allowed in the current state of the FMU (state %d)", fn, (int)inst->mode);
        return 0;
    }
    return 1;
}

#define ANY ((1u << M_INSTANTIATED) | (1u << M_INITIALIZATION) | (1u << M_STEP) | (1u << M_TERMINATED) | \
             (1u << M_ERROR))
#define SETUP ((1u << M_INSTANTIATED) | (1u << M_INITIALIZATION))
#define RUNNING ((1u << M_INSTANTIATED) | (1u << M_INITIALIZATION) | (1u << M_STEP))

/* ---------------------------------------------------------------- inquiry */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    Instance *inst = (Instance *)c;
    (void)nCategories;
    (void)categories;
    if (!check_mode(inst, "fmi2SetDebugLogging", ANY)) {
        return fmi2Error;
    }
    inst->logging = loggingOn ? 1 : 0;
    return fmi2OK;
}

/* ------------------------------------------------- creation, destruction */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Instance *inst;
    const char *name = instanceName != NULL ? instanceName : "";
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        logf_(functions, name, fmi2Error, "logStatusError",
              "fmi2Instantiate: " FDI_FMU_MODEL_NAME " supports co-simulation only");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, FDI_FMU_GUID) != 0) {
        logf_(functions, name, fmi2Error, "logStatusError",
              "fmi2Instantiate: GUID %s does not match this binary's %s", fmuGUID ? fmuGUID : "(null)",
              FDI_FMU_GUID);
        return NULL;
    }
    inst = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (inst == NULL) {
        logf_(functions, name, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(inst, 0, sizeof *inst);
    inst->cb = functions;
    strncpy(inst->name, name, sizeof inst->name - 1);
    inst->logging = loggingOn ? 1 : 0;
    inst->mode = M_INSTANTIATED;
    set_defaults(inst);
    fdi_diag_init(&inst->diag, NULL);
    log_call(inst, "fmi2Instantiate: %s, design GUID %s", FDI_FMU_MODEL_NAME, FDI_FMU_GUID);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (inst == NULL) {
        return;
    }
    inst->cb->freeMemory(inst);
}

/* ------------------------------------------------------- initialization */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *inst = (Instance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!check_mode(inst, "fmi2SetupExperiment", 1u << M_INSTANTIATED)) {
        return fmi2Error;
    }
    inst->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!check_mode(inst, "fmi2EnterInitializationMode", 1u << M_INSTANTIATED)) {
        return fmi2Error;
    }
    inst->mode = M_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    size_t i;
    int bad;
    if (!check_mode(inst, "fmi2ExitInitializationMode", 1u << M_INITIALIZATION)) {
        return fmi2Error;
    }
    bad = fdi_diag_init(&inst->diag, &inst->real[FDI_FMU_VR_X0]);
    if (bad) {
        LOG_ERROR(inst, "fmi2ExitInitializationMode: initial state %s = %g is not finite",
                  fdi_fmu_real_name[FDI_FMU_VR_X0 + bad - 1], inst->real[FDI_FMU_VR_X0 + bad - 1]);
        return fail(inst);
    }
    inst->diag.threshold = inst->real[FDI_FMU_VR_THRESHOLD];
    for (i = 0; i < FDI_DIAG_NG; ++i) {
        inst->real[FDI_FMU_VR_R0 + i] = 0.0;
        inst->boolean[FDI_FMU_BI_FLAG0 + i] = fmi2False;
    }
    inst->boolean[FDI_FMU_BI_DETECTED] = fmi2False;
    inst->have_prev = 0;
    inst->mode = M_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!check_mode(inst, "fmi2Terminate", (1u << M_STEP) | (1u << M_ERROR))) {
        return fmi2Error;
    }
    inst->mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!check_mode(inst, "fmi2Reset", ANY)) {
        return fmi2Error;
    }
    set_defaults(inst);
    fdi_diag_init(&inst->diag, NULL);
    inst->mode = M_INSTANTIATED;
    return fmi2OK;
}

/* --------------------------------------------------------- get and set */

static int real_index(Instance *inst, const char *fn, fmi2ValueReference vr)
{
    if (vr >= FDI_FMU_NREAL) {
        LOG_ERROR(inst, "%s: unknown Real value reference %u", fn, (unsigned)vr);
        return -1;
    }
    return (int)vr;
}

static int bool_index(Instance *inst, const char *fn, fmi2ValueReference vr)
{
    if (vr < FDI_FMU_BOOL_VR0 || vr >= FDI_FMU_BOOL_VR0 + FDI_FMU_NBOOL) {
        LOG_ERROR(inst, "%s: unknown Boolean value reference %u", fn, (unsigned)vr);
        return -1;
    }
    return (int)(vr - FDI_FMU_BOOL_VR0);
}

/* Integer and String: this FMU has none; any value reference is an error. */
static fmi2Status no_such(fmi2Component c, const char *fn, unsigned allowed, const char *type, size_t nvr,
                          const fmi2ValueReference vr[])
{
    Instance *inst = (Instance *)c;
    if (!check_mode(inst, fn, allowed)) {
        return fmi2Error;
    }
    if (nvr > 0) {
        LOG_ERROR(inst, "%s: unknown %s value reference %u (this FMU has none)", fn, type, (unsigned)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *inst = (Instance *)c;
    size_t i;
    if (!check_mode(inst, "fmi2GetReal", ANY)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        int j = real_index(inst, "fmi2GetReal", vr[i]);
        if (j < 0) {
            return fmi2Error;
        }
        value[i] = inst->real[j];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    (void)value;
    return no_such(c, "fmi2GetInteger", ANY, "Integer", nvr, vr);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    Instance *inst = (Instance *)c;
    size_t i;
    if (!check_mode(inst, "fmi2GetBoolean", ANY)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        int j = bool_index(inst, "fmi2GetBoolean", vr[i]);
        if (j < 0) {
            return fmi2Error;
        }
        value[i] = inst->boolean[j];
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    (void)value;
    return no_such(c, "fmi2GetString", ANY, "String", nvr, vr);
}

static fmi2Status set_real(Instance *inst, int j, double v)
{
    const char *name = fdi_fmu_real_name[j];
    int kind = fdi_fmu_real_kind[j];
    double d = fdi_fmu_real_start[j];
    int setup = inst->mode == M_INSTANTIATED || inst->mode == M_INITIALIZATION;
    if (kind == FDI_FMU_OUTPUT) {
        LOG_ERROR(inst, "fmi2SetReal: %s is an output and cannot be set", name);
        return fmi2Error;
    }
    if (!is_finite(v)) {
        LOG_ERROR(inst, "fmi2SetReal: %s %s = %g is not finite (NaN or Inf); expected a finite number",
                  kind == FDI_FMU_INPUT ? "input" : "parameter", name, v);
        return kind == FDI_FMU_INPUT ? fail(inst) : fmi2Error;
    }
    if (kind != FDI_FMU_INPUT && kind != FDI_FMU_TUNABLE && !setup) {
        LOG_ERROR(inst, "fmi2SetReal: parameter %s is fixed; it can be set only before initialization ends", name);
        return fmi2Error;
    }
    if (kind == FDI_FMU_DESIGN && v != d && absval(v - d) > 1e-12 * absval(d)) {
        LOG_ERROR(inst, "fmi2SetReal: parameter %s = %.15g differs from the design value %.15g this FMU was "
                  "generated for; the design is fixed at generation time: regenerate it (fdi codegen / fdi build) "
                  "for another design", name, v, d);
        return fmi2Error;
    }
    if (kind == FDI_FMU_TUNABLE && !(v > 0.0)) {
        LOG_ERROR(inst, "fmi2SetReal: %s = %g must be positive", name, v);
        return fmi2Error;
    }
    inst->real[j] = v;
    if (kind == FDI_FMU_TUNABLE && inst->mode == M_STEP) {
        inst->diag.threshold = v;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *inst = (Instance *)c;
    size_t i;
    if (!check_mode(inst, "fmi2SetReal", RUNNING)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        int j = real_index(inst, "fmi2SetReal", vr[i]);
        fmi2Status st;
        if (j < 0) {
            return fmi2Error;
        }
        st = set_real(inst, j, value[i]);
        if (st != fmi2OK) {
            return st;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    (void)value;
    return no_such(c, "fmi2SetInteger", RUNNING, "Integer", nvr, vr);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    Instance *inst = (Instance *)c;
    size_t i;
    if (!check_mode(inst, "fmi2SetBoolean", RUNNING)) {
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        int j = bool_index(inst, "fmi2SetBoolean", vr[i]);
        fmi2Boolean v = value[i] ? fmi2True : fmi2False;
        if (j < 0) {
            return fmi2Error;
        }
        if (fdi_fmu_bool_kind[j] == FDI_FMU_OUTPUT) {
            LOG_ERROR(inst, "fmi2SetBoolean: %s is an output and cannot be set", fdi_fmu_bool_name[j]);
            return fmi2Error;
        }
        if (inst->mode == M_STEP) {
            LOG_ERROR(inst, "fmi2SetBoolean: parameter %s is fixed; it can be set only before initialization ends",
                      fdi_fmu_bool_name[j]);
            return fmi2Error;
        }
        if (fdi_fmu_bool_kind[j] == FDI_FMU_DESIGN && v != fdi_fmu_bool_start[j]) {
            LOG_ERROR(inst, "fmi2SetBoolean: parameter %s = %s differs from the design value %s this FMU was "
                      "generated for; the design is fixed at generation time: regenerate it for another design",
                      fdi_fmu_bool_name[j], v ? "true" : "false", fdi_fmu_bool_start[j] ? "true" : "false");
            return fmi2Error;
        }
        inst->boolean[j] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    (void)value;
    return no_such(c, "fmi2SetString", RUNNING, "String", nvr, vr);
}

/* ------------------------------------------------------------ FMU state */

static FmuState *checked_state(Instance *inst, const char *fn, fmi2FMUstate FMUstate)
{
    FmuState *st = (FmuState *)FMUstate;
    if (st == NULL || st->magic != FDI_STATE_MAGIC) {
        LOG_ERROR(inst, "%s: not an FMU state of " FDI_FMU_MODEL_NAME " (from fmi2GetFMUstate or "
                  "fmi2DeSerializeFMUstate of this FMU)", fn);
        return NULL;
    }
    return st;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = (Instance *)c;
    FmuState *st;
    if (!check_mode(inst, "fmi2GetFMUstate", ANY)) {
        return fmi2Error;
    }
    if (FMUstate == NULL) {
        LOG_ERROR(inst, "fmi2GetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    st = (FmuState *)*FMUstate;
    if (st == NULL) {  /* a new state; an existing one (magic set) is overwritten in place */
        st = (FmuState *)inst->cb->allocateMemory(1, sizeof(FmuState));
        if (st == NULL) {
            LOG_ERROR(inst, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    } else if (checked_state(inst, "fmi2GetFMUstate", st) == NULL) {
        return fmi2Error;
    }
    st->magic = FDI_STATE_MAGIC;
    st->copy = *inst;
    *FMUstate = st;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    Instance *inst = (Instance *)c;
    const fmi2CallbackFunctions *cb;
    int logging;
    char name[sizeof inst->name];
    FmuState *st;
    if (!check_mode(inst, "fmi2SetFMUstate", ANY)) {
        return fmi2Error;
    }
    st = checked_state(inst, "fmi2SetFMUstate", FMUstate);
    if (st == NULL) {
        return fmi2Error;
    }
    cb = inst->cb;
    logging = inst->logging;
    memcpy(name, inst->name, sizeof name);
    *inst = st->copy;
    inst->cb = cb;
    inst->logging = logging;
    memcpy(inst->name, name, sizeof name);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = (Instance *)c;
    if (!check_mode(inst, "fmi2FreeFMUstate", ANY)) {
        return fmi2Error;
    }
    if (FMUstate == NULL || *FMUstate == NULL) {
        return fmi2OK;
    }
    if (checked_state(inst, "fmi2FreeFMUstate", *FMUstate) == NULL) {
        return fmi2Error;
    }
    ((FmuState *)*FMUstate)->magic = 0;
    inst->cb->freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialised: FDI_STATE_HEADER, the GUID (with its NUL), then the instance's bytes with its pointer zeroed. */
#define FDI_STATE_PREFIX (sizeof FDI_STATE_HEADER - 1 + sizeof FDI_FMU_GUID)

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *inst = (Instance *)c;
    if (!check_mode(inst, "fmi2SerializedFMUstateSize", ANY) ||
        checked_state(inst, "fmi2SerializedFMUstateSize", FMUstate) == NULL) {
        return fmi2Error;
    }
    *size = FDI_STATE_PREFIX + sizeof(Instance);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    Instance *inst = (Instance *)c;
    FmuState *st;
    Instance copy;
    if (!check_mode(inst, "fmi2SerializeFMUstate", ANY)) {
        return fmi2Error;
    }
    st = checked_state(inst, "fmi2SerializeFMUstate", FMUstate);
    if (st == NULL) {
        return fmi2Error;
    }
    if (size < FDI_STATE_PREFIX + sizeof(Instance)) {
        LOG_ERROR(inst, "fmi2SerializeFMUstate: %lu bytes given; the state needs %lu", (unsigned long)size,
                  (unsigned long)(FDI_STATE_PREFIX + sizeof(Instance)));
        return fmi2Error;
    }
    copy = st->copy;
    copy.cb = NULL;
    memcpy(serializedState, FDI_STATE_HEADER, sizeof FDI_STATE_HEADER - 1);
    memcpy(serializedState + sizeof FDI_STATE_HEADER - 1, FDI_FMU_GUID, sizeof FDI_FMU_GUID);
    memcpy(serializedState + FDI_STATE_PREFIX, &copy, sizeof copy);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    Instance *inst = (Instance *)c;
    FmuState *st;
    if (!check_mode(inst, "fmi2DeSerializeFMUstate", ANY)) {
        return fmi2Error;
    }
    if (serializedState == NULL || size != FDI_STATE_PREFIX + sizeof(Instance) ||
        memcmp(serializedState, FDI_STATE_HEADER, sizeof FDI_STATE_HEADER - 1) != 0) {
        LOG_ERROR(inst, "fmi2DeSerializeFMUstate: %lu bytes that are not a serialised state of " FDI_FMU_MODEL_NAME
                  " (expected %lu bytes beginning with \"" FDI_STATE_HEADER "\")", (unsigned long)size,
                  (unsigned long)(FDI_STATE_PREFIX + sizeof(Instance)));
        return fmi2Error;
    }
    if (memcmp(serializedState + sizeof FDI_STATE_HEADER - 1, FDI_FMU_GUID, sizeof FDI_FMU_GUID) != 0) {
        LOG_ERROR(inst, "fmi2DeSerializeFMUstate: the state was serialised by another FMU (GUID %.38s); this one is "
                  "%s", (const char *)serializedState + sizeof FDI_STATE_HEADER - 1, FDI_FMU_GUID);
        return fmi2Error;
    }
    st = (FmuState *)inst->cb->allocateMemory(1, sizeof(FmuState));
    if (st == NULL) {
        LOG_ERROR(inst, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    st->magic = FDI_STATE_MAGIC;
    memcpy(&st->copy, serializedState + FDI_STATE_PREFIX, sizeof(Instance));
    *FMUstate = st;
    return fmi2OK;
}

/* ------------------------------------------ derivatives, status (not supported) */

static fmi2Status unsupported(fmi2Component c, const char *fn)
{
    Instance *inst = (Instance *)c;
    if (inst != NULL) {
        LOG_ERROR(inst, "%s: not supported by " FDI_FMU_MODEL_NAME
                  " (providesDirectionalDerivative and canInterpolateInputs are false)", fn);
    }
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

/* --------------------------------------------------------------- stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *inst = (Instance *)c;
    double rnorm[FDI_DIAG_NG];
    int flag[FDI_DIAG_NG];
    const double h = inst != NULL ? inst->real[FDI_FMU_VR_H] : 0.0;
    const double *y, *u;
    int bad = 0, any = 0;
    long n, j;
    size_t i;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!check_mode(inst, "fmi2DoStep", 1u << M_STEP)) {
        return fmi2Error;
    }
    n = (long)(communicationStepSize / h + 0.5);
    if (!(communicationStepSize > 0.0) || !is_finite(communicationStepSize) || n < 1 ||
        absval(communicationStepSize - (double)n * h) > 1e-9 * (communicationStepSize > h ? communicationStepSize : h)) {
        char b1[32], b2[32], b3[32];
        LOG_ERROR(inst, "fmi2DoStep: communication step size %s s at t = %s s is not a whole multiple of the "
                  "sample time h = %s s the filters were discretised at; step with h (or n h: n samples with the "
                  "inputs held)", shortest(b1, communicationStepSize), shortest(b2, currentCommunicationPoint),
                  shortest(b3, h));
        return fmi2Error;
    }
    y = &inst->real[FDI_FMU_VR_Y0];
    u = &inst->real[FDI_FMU_VR_U0];
    for (i = 0; i < FDI_DIAG_NY + FDI_DIAG_NU && !bad; ++i) {  /* [y; u] are contiguous: check before any change */
        if (!is_finite(y[i])) {
            bad = (int)i + 1;
        }
    }
    for (j = 0; j < n && !bad; ++j) {  /* the samples of this step, inputs held */
        if (inst->have_prev) {  /* complete the previous sample with the command computed from it */
            bad = fdi_diag_advance(&inst->diag, inst->y_prev, u);
        }
        if (!bad) {
            bad = fdi_diag_evaluate(&inst->diag, y, rnorm, flag);
        }
        for (i = 0; i < FDI_DIAG_NY && !bad; ++i) {
            inst->y_prev[i] = y[i];
        }
        inst->have_prev = 1;
    }
    if (bad) {
        LOG_ERROR(inst, "fmi2DoStep at t = %.17g: input %s = %g is not finite (NaN or Inf); the diagnoser "
                  "stops instead of producing flags from it", currentCommunicationPoint,
                  fdi_diag_input_name[bad - 1], inst->real[FDI_FMU_VR_Y0 + bad - 1]);
        return fail(inst);
    }
    for (i = 0; i < FDI_DIAG_NG; ++i) {
        inst->real[FDI_FMU_VR_R0 + i] = rnorm[i];
        inst->boolean[FDI_FMU_BI_FLAG0 + i] = flag[i] ? fmi2True : fmi2False;
        any |= flag[i];
    }
    inst->boolean[FDI_FMU_BI_DETECTED] = any ? fmi2True : fmi2False;
    inst->time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return unsupported(c, "fmi2CancelStep");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *inst = (Instance *)c;
    if (s == fmi2LastSuccessfulTime && inst != NULL) {
        *value = inst->time;
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
