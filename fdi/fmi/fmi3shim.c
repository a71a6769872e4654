/* The binary of fdi's FMI 3.0 FMUs (x86_64 Linux): a thin layer in front of pythonfmu3 0.3.4's.
 *
 * fdi.fmi.build3 compiles this file into binaries/x86_64-linux/<Name>.so and puts pythonfmu3's library
 * beside it as binaries/x86_64-linux/pythonfmu3/<Name>.so.  Every FMI 3.0 function jumps straight to
 * pythonfmu3's, except where that one is wrong (docs/fmus.md, "FMI 3.0"):
 *
 *   - pythonfmu3's library is not linked to libpython, so a C host had to load it first: when the process
 *     has no Python yet, this one loads the libpython named in resources/fdi_libpython.txt (the building
 *     Python's: its soname, then its path) or in $FDI_LIBPYTHON, with its symbols global, before loading
 *     pythonfmu3's library; a Python host (FMPy, our master) already has one and nothing is loaded;
 *   - fmi3EnterInitializationMode does not pass the start and stop time to Python: they are set first on
 *     two value references that no variable has (FDI_EXPERIMENT_VR, read by fdi/fmi/slave3.py);
 *   - fmi3GetFMUState ignores a state passed to be reused (it writes a new one over the pointer and the old
 *     one is never released): the old one is released and the new one takes its place;
 *   - at exit (or when this library is unloaded) its static interpreter state is released once, before
 *     the C++ runtime destroys it and its own destructor releases it again (an abort, "free(): corrupted
 *     unsorted chunks", at the exit of a C host; fdi.fmi.bundle does the same from Python in a Python host);
 *   - when pythonfmu3's library cannot be loaded, fmi3InstantiateCoSimulation says why through the host's
 *     logger and returns NULL.
 *
 * Standard C and the dynamic loader only.  Written for fdi (not derived from pythonfmu3's code).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* the value references of the start and the stop time (NaN: no stop time); fdi/fmi/slave3.py EXPERIMENT_VR */
#define FDI_EXPERIMENT_VR 2147483000u

typedef void (*log_t)(void *env, int status, const char *category, const char *message);
typedef void *(*instantiate_cs_t)(const char *, const char *, const char *, bool, bool, bool, bool,
                                  const unsigned int *, size_t, void *, log_t, void *);
typedef int (*enter_t)(void *, bool, double, double, bool, double);
typedef int (*set_f64_t)(void *, const unsigned int *, size_t, const double *, size_t);
typedef int (*state_t)(void *, void **);

#define FDI_FORWARDED(X) \
    X(fmi3ActivateModelPartition) X(fmi3CompletedIntegratorStep) X(fmi3DeserializeFMUState) X(fmi3DoStep) \
    X(fmi3EnterConfigurationMode) X(fmi3EnterContinuousTimeMode) X(fmi3EnterEventMode) X(fmi3EnterStepMode) \
    X(fmi3EvaluateDiscreteStates) X(fmi3ExitConfigurationMode) X(fmi3ExitInitializationMode) \
    X(fmi3FreeFMUState) X(fmi3FreeInstance) X(fmi3GetAdjointDerivative) X(fmi3GetBinary) X(fmi3GetBoolean) \
    X(fmi3GetClock) X(fmi3GetContinuousStateDerivatives) X(fmi3GetContinuousStates) \
    X(fmi3GetDirectionalDerivative) X(fmi3GetEventIndicators) X(fmi3GetFloat32) X(fmi3GetFloat64) \
    X(fmi3GetInt16) X(fmi3GetInt32) X(fmi3GetInt64) X(fmi3GetInt8) X(fmi3GetIntervalDecimal) \
    X(fmi3GetIntervalFraction) X(fmi3GetNominalsOfContinuousStates) X(fmi3GetNumberOfContinuousStates) \
    X(fmi3GetNumberOfEventIndicators) X(fmi3GetNumberOfVariableDependencies) X(fmi3GetOutputDerivatives) \
    X(fmi3GetShiftDecimal) X(fmi3GetShiftFraction) X(fmi3GetString) X(fmi3GetUInt16) X(fmi3GetUInt32) \
    X(fmi3GetUInt64) X(fmi3GetUInt8) X(fmi3GetVariableDependencies) X(fmi3InstantiateModelExchange) \
    X(fmi3InstantiateScheduledExecution) X(fmi3Reset) X(fmi3SerializeFMUState) X(fmi3SerializedFMUStateSize) \
    X(fmi3SetBinary) X(fmi3SetBoolean) X(fmi3SetClock) X(fmi3SetContinuousStates) X(fmi3SetDebugLogging) \
    X(fmi3SetFMUState) X(fmi3SetFloat32) X(fmi3SetFloat64) X(fmi3SetInt16) X(fmi3SetInt32) X(fmi3SetInt64) \
    X(fmi3SetInt8) X(fmi3SetIntervalDecimal) X(fmi3SetIntervalFraction) X(fmi3SetShiftDecimal) \
    X(fmi3SetShiftFraction) X(fmi3SetString) X(fmi3SetTime) X(fmi3SetUInt16) X(fmi3SetUInt32) \
    X(fmi3SetUInt64) X(fmi3SetUInt8) X(fmi3Terminate) X(fmi3UpdateDiscreteStates) X(finalizePythonInterpreter)
#define FDI_OWN(X) X(fmi3InstantiateCoSimulation) X(fmi3EnterInitializationMode) X(fmi3GetFMUState)

static int fdi_unavailable(void) { return 4; /* fmi3Fatal: no instance can exist without the library */ }

/* one pointer per function of pythonfmu3's library; the forwarded ones are jumped through unchanged */
#define FDI_SLOT(name) __attribute__((used)) static void *p_##name = (void *)fdi_unavailable;
FDI_FORWARDED(FDI_SLOT)
FDI_OWN(FDI_SLOT)

#define FDI_JUMP(name) __asm__(".text\n.globl " #name "\n.type " #name ", @function\n" #name ":\n" \
                               "\tjmp *p_" #name "(%rip)\n.size " #name ", .-" #name "\n");
FDI_FORWARDED(FDI_JUMP)

static char fdi_error[3 * PATH_MAX] = "";
static int fdi_loaded = 0;

static void fdi_read_line(FILE *f, char *out, size_t n) {
    out[0] = '\0';
    if (fgets(out, (int)n, f) != NULL) out[strcspn(out, "\r\n")] = '\0';
}

static void fdi_load_python(const char *root) {
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) return; /* a Python host: its own libpython */
    const char *env = getenv("FDI_LIBPYTHON");
    if (env != NULL && *env && dlopen(env, RTLD_NOW | RTLD_GLOBAL) != NULL) return;
    char path[PATH_MAX + 64], soname[PATH_MAX], full[PATH_MAX];
    snprintf(path, sizeof path, "%s/resources/fdi_libpython.txt", root);
    FILE *f = fopen(path, "r");
    if (f == NULL) return;
    fdi_read_line(f, soname, sizeof soname);
    fdi_read_line(f, full, sizeof full);
    fclose(f);
    if (*soname && dlopen(soname, RTLD_NOW | RTLD_GLOBAL) != NULL) return;
    if (*full && dlopen(full, RTLD_NOW | RTLD_GLOBAL) != NULL) return;
    snprintf(fdi_error, sizeof fdi_error, "no libpython in this process and none could be loaded (%s, %s; set "
             "FDI_LIBPYTHON to one): ", soname, full);
}

static void fdi_release(void) { ((void (*)(void))p_finalizePythonInterpreter)(); }

__attribute__((constructor)) static void fdi_load(void) {
    Dl_info info;
    if (!dladdr((void *)fdi_load, &info) || info.dli_fname == NULL) {
        snprintf(fdi_error, sizeof fdi_error, "cannot find this library's own path");
        return;
    }
    char dir[PATH_MAX], root[PATH_MAX + 16], real[2 * PATH_MAX + 16];
    snprintf(dir, sizeof dir, "%s", info.dli_fname);
    char *slash = strrchr(dir, '/');
    const char *base = slash ? slash + 1 : dir;
    char name[PATH_MAX];
    snprintf(name, sizeof name, "%s", base);
    if (slash) *slash = '\0'; else snprintf(dir, sizeof dir, ".");
    snprintf(root, sizeof root, "%s/../..", dir);
    fdi_load_python(root);
    snprintf(real, sizeof real, "%s/pythonfmu3/%s", dir, name);
    void *lib = dlopen(real, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        size_t n = strlen(fdi_error);
        snprintf(fdi_error + n, sizeof fdi_error - n, "cannot load pythonfmu3's library: %s", dlerror());
        return;
    }
#define FDI_RESOLVE(fn) { void *q = dlsym(lib, #fn); if (q != NULL) p_##fn = q; }
    FDI_FORWARDED(FDI_RESOLVE)
    FDI_OWN(FDI_RESOLVE)
    fdi_loaded = 1;
    /* registered after pythonfmu3's library registered the destructor of its static state: runs before it */
    if (p_finalizePythonInterpreter != (void *)fdi_unavailable) atexit(fdi_release);
}

const char *fmi3GetVersion(void) { return "3.0"; }

void *fmi3InstantiateCoSimulation(const char *instanceName, const char *token, const char *resources, bool visible,
                                  bool loggingOn, bool eventModeUsed, bool earlyReturnAllowed,
                                  const unsigned int *required, size_t nRequired, void *env, log_t logMessage,
                                  void *intermediateUpdate) {
    if (!fdi_loaded) {
        if (logMessage != NULL) logMessage(env, 4, "logStatusFatal", fdi_error);
        return NULL;
    }
    return ((instantiate_cs_t)p_fmi3InstantiateCoSimulation)(instanceName, token, resources, visible, loggingOn,
                                                             eventModeUsed, earlyReturnAllowed, required, nRequired,
                                                             env, logMessage, intermediateUpdate);
}

int fmi3EnterInitializationMode(void *instance, bool toleranceDefined, double tolerance, double startTime,
                                bool stopTimeDefined, double stopTime) {
    const unsigned int vrs[2] = {FDI_EXPERIMENT_VR, FDI_EXPERIMENT_VR + 1};
    const double values[2] = {startTime, stopTimeDefined ? stopTime : NAN};
    int status = ((set_f64_t)p_fmi3SetFloat64)(instance, vrs, 2, values, 2);
    if (status > 1) return status;
    return ((enter_t)p_fmi3EnterInitializationMode)(instance, toleranceDefined, tolerance, startTime,
                                                    stopTimeDefined, stopTime);
}

int fmi3GetFMUState(void *instance, void **state) {
    void *old = *state, *fresh = NULL;
    int status = ((state_t)p_fmi3GetFMUState)(instance, &fresh);
    if (status > 1) return status;
    if (old != NULL) ((state_t)p_fmi3FreeFMUState)(instance, &old);
    *state = fresh;
    return status;
}
