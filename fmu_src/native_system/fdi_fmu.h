/*
 * fdi_fmu.h -- the FMI 2.0 co-simulation wrapper shared by the native components of fdi's Python-free system.
 *
 * fmi2Component.c implements the FMI 2.0 API once, over the variable table generated into fdi_component.h
 * (names, value references, kinds, start values: those of the pythonfmu FMU the component replaces); each
 * component (<Name>Native.c) implements four hooks on its own state:
 *
 *   fdi_comp_state_size   bytes of its state (allocated once, at fmi2Instantiate, with allocateMemory)
 *   fdi_comp_reset        the state of a new instance (fmi2Instantiate, fmi2Reset)
 *   fdi_comp_init         fmi2ExitInitializationMode: check the parameters, set the outputs before the first
 *                         step; FDI_OK, FDI_WARNING (logged) or FDI_ERROR (logged; the instance is unusable)
 *   fdi_comp_step         fmi2DoStep(t, h): FDI_OK, or FDI_DISCARD with the reason logged and the outputs left
 *                         as they were (the instance stays usable), as the pythonfmu FMUs' StepError
 *   fdi_comp_changed      a parameter was set after initialisation (tunable ones only)
 *
 * Nothing in fdi_comp_step allocates.
 */
#ifndef FDI_FMU_H
#define FDI_FMU_H

#include <stddef.h>

#include "fmi2Functions.h"

enum { FDI_OK = 0, FDI_WARNING = 1, FDI_DISCARD = 2, FDI_ERROR = 3 };
enum { FDI_INPUT = 0, FDI_OUTPUT = 1, FDI_FIXED = 2, FDI_TUNABLE = 3 };
enum { FDI_REAL = 0, FDI_INTEGER = 1, FDI_BOOLEAN = 2, FDI_STRING = 3 };

#include "fdi_component.h"

typedef struct fdi_instance {
    const fmi2CallbackFunctions *cb;
    char name[128];
    int logging;
    int mode;
    double start_time;
    double stop_time;
    int has_stop_time;
    double time;
    double real[FDI_NREAL + 1];
    fmi2Integer integer[FDI_NINT + 1];
    fmi2Boolean boolean[FDI_NBOOL + 1];
    char *string[FDI_NSTR + 1];   /* copies made by fmi2SetString (allocateMemory), or NULL: the start value */
    void *state;
} fdi_instance;

size_t fdi_comp_state_size(void);
void fdi_comp_reset(fdi_instance *inst);
int fdi_comp_init(fdi_instance *inst);
int fdi_comp_step(fdi_instance *inst, double t, double h);
void fdi_comp_changed(fdi_instance *inst, int type, int index);

/* the value of String variable i (its start value until set) */
const char *fdi_string(const fdi_instance *inst, int i);
/* a message for the host's logger, "<model> '<instance>': <text>", with status FDI_OK .. FDI_ERROR */
void fdi_log(fdi_instance *inst, int status, const char *fmt, ...);
/* the first non-finite Real among real[first .. first + n - 1], as an index, or -1 */
int fdi_first_nonfinite(const fdi_instance *inst, int first, int n);
/* the samples of fmi2DoStep(t, dt) (fdi.fmi.slave.check_step / sample_times): with the sample-time parameter h
 * (a component whose pythonfmu FMU has one, FDI_R_h), dt must be a whole multiple n h (else FDI_ERROR, logged);
 * without it there is one sample and h = dt (a step that is not positive: FDI_DISCARD, logged) */
int fdi_samples(fdi_instance *inst, double t, double dt, int *n, double *h);
/* the time of sample j of fmi2DoStep(t, .): (k + j) h when t = k h exactly (as a master counting t_k = k h), else
 * t + j h */
double fdi_sample_at(double t, double h, int j);
/* fdi.fmi.slave.finite_inputs: FDI_OK, or FDI_DISCARD logged naming the first non-finite value */
int fdi_finite_inputs(fdi_instance *inst, int first, int n, double t, const char *what);

#endif
