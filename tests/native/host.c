/* A minimal FMI 2.0 co-simulation host without Python: loads the native
   diagnoser's binary with dlopen, holds VX at 0.03 m/s (off the design point
   0.02) with the design torques for N steps of 1 ms, and prints r1 r2 r3 and
   fault1 fault2 fault3.  Usage: host BINARY.so GUID N
   Value references (fixed by fdi.fmi.codegen): X..Vphi 0..5, tau1..3 6..8,
   r1..r3 9..11, fault1..3 101..103. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list ap;
    (void)env;
    (void)category;
    va_start(ap, message);
    fprintf(stderr, "[%s %d] ", name, (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

/* dlsym returns an object pointer; copy its bits into the function pointer (the POSIX way, ISO-clean) */
#define LOAD(T, f) T f; { void *p_ = dlsym(lib, #f); if (p_ == NULL) { fprintf(stderr, "missing %s\n", #f); \
    return 1; } memcpy(&f, &p_, sizeof f); }
#define CHECK(call) if ((call) != fmi2OK) { fprintf(stderr, "%s failed\n", #call); return 1; }

int main(int argc, char **argv)
{
    void *lib;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c;
    const fmi2ValueReference vin[9] = {0, 1, 2, 3, 4, 5, 6, 7, 8}, vr[3] = {9, 10, 11}, vf[3] = {101, 102, 103};
    const fmi2Real z[9] = {0.0, 0.0, 0.0, 0.03, 0.0, 0.0, -0.05, -0.05, 0.1};
    fmi2Real r[3];
    fmi2Boolean f[3];
    int k, n;
    if (argc != 4) {
        fprintf(stderr, "usage: host BINARY GUID N\n");
        return 1;
    }
    n = atoi(argv[3]);
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 1;
    }
    {
        LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
        LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
        LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
        LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
        LOAD(fmi2SetRealTYPE *, fmi2SetReal)
        LOAD(fmi2GetRealTYPE *, fmi2GetReal)
        LOAD(fmi2GetBooleanTYPE *, fmi2GetBoolean)
        LOAD(fmi2DoStepTYPE *, fmi2DoStep)
        LOAD(fmi2TerminateTYPE *, fmi2Terminate)
        LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
        c = fmi2Instantiate("host", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
        if (c == NULL) {
            fprintf(stderr, "fmi2Instantiate failed\n");
            return 1;
        }
        CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
        CHECK(fmi2EnterInitializationMode(c))
        CHECK(fmi2ExitInitializationMode(c))
        for (k = 0; k < n; ++k) {
            CHECK(fmi2SetReal(c, vin, 9, z))
            CHECK(fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True))
        }
        CHECK(fmi2GetReal(c, vr, 3, r))
        CHECK(fmi2GetBoolean(c, vf, 3, f))
        printf("%.17g %.17g %.17g %d %d %d\n", r[0], r[1], r[2], (int)f[0], (int)f[1], (int)f[2]);
        CHECK(fmi2Terminate(c))
        fmi2FreeInstance(c);
    }
    dlclose(lib);
    return 0;
}
