/*
 * fmi2Functions.c -- the FMI 2.0 co-simulation API of fdi's native FMUs, over the core of fdi_fmu_core.h (the
 * variable table of fdi_component.h and the model's hooks; fdi_fmu.h has the layout).  Memory comes from the
 * host's allocateMemory only; errors and warnings reach the host's logger whether logging is on or not.  There
 * are no directional derivatives, no input interpolation and no asynchronous steps (fmi2Error, logged).
 */
#define FDI_FMI_VERSION 2
#define FDI_TYPE_NAMES "Real", "Integer", "Boolean", "String"
#define FDI_VR_TYPE fmi2ValueReference

#include "fmi2Functions.h"
#include "fdi_fmu_core.h"

#define INST ((fdi_instance *)c)
#define STATUS(rc) ((fmi2Status)(rc))

static const fmi2CallbackFunctions *callbacks(const fdi_instance *inst)
{
    return (const fmi2CallbackFunctions *)inst->env;
}

static void *fdi_host_alloc(const fdi_instance *inst, size_t n)
{
    return callbacks(inst)->allocateMemory(n, 1);
}

static void fdi_host_free(const fdi_instance *inst, void *p)
{
    callbacks(inst)->freeMemory(p);
}

static void fdi_host_log(const fdi_instance *inst, int status, const char *category, const char *message)
{
    const fmi2CallbackFunctions *cb = callbacks(inst);
    if (cb != NULL && cb->logger != NULL) {
        cb->logger(cb->componentEnvironment, inst->name, (fmi2Status)status, category, "%s", message);
    }
}

/* ---------------------------------------------------------------- inquiry, creation, destruction */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    return STATUS(core_set_logging(INST, "fmi2SetDebugLogging", loggingOn));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    fdi_instance proto;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        return NULL;
    }
    memset(&proto, 0, sizeof proto);
    proto.env = (void *)functions;
    strncpy(proto.name, instanceName != NULL ? instanceName : "", sizeof proto.name - 1);
    if (fmuType != fmi2CoSimulation) {
        log_host(&proto, "fmi2Instantiate: %s supports co-simulation only", FDI_MODEL_NAME);
        return NULL;
    }
    return core_instantiate(&proto, "fmi2Instantiate", fmuGUID, loggingOn);
}

void fmi2FreeInstance(fmi2Component c)
{
    core_free(INST);
}

/* ---------------------------------------------------------------- initialization, termination */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    fdi_instance *inst = INST;
    (void)toleranceDefined;
    (void)tolerance;
    if (!check_mode(inst, "fmi2SetupExperiment", 1u << M_INSTANTIATED)) {
        return fmi2Error;
    }
    inst->start_time = startTime;
    inst->time = startTime;
    inst->has_stop_time = stopTimeDefined ? 1 : 0;
    inst->stop_time = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    fdi_instance *inst = INST;
    if (inst == NULL) {
        return fmi2Error;
    }
    return STATUS(core_enter_initialization(inst, "fmi2EnterInitializationMode", inst->start_time,
                                            inst->has_stop_time, inst->stop_time));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return STATUS(core_exit_initialization(INST, "fmi2ExitInitializationMode"));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    return STATUS(core_terminate(INST, "fmi2Terminate"));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    return STATUS(core_reset(INST, "fmi2Reset"));
}

/* ---------------------------------------------------------------- get and set */

/* fmi2Get<T> / fmi2Set<T> over the variables of table `type` */
#define GETTER(T, type, CT, get) \
    FDI_ACCESSOR(fmi2Status, fmi2Get##T, fmi2Component, nvr, ANY, type, lookup, values[i] = (get);, CT values[])
#define SETTER(T, type, CT, set)                                                                       \
    FDI_ACCESSOR(fmi2Status, fmi2Set##T, fmi2Component, nvr, RUNNING, type, lookup,                   \
                 if ((set) != FDI_OK) { return fmi2Error; }, const CT values[])

GETTER(Real, FDI_REAL, fmi2Real, inst->real[j])
GETTER(Integer, FDI_INTEGER, fmi2Integer, inst->integer[j])
GETTER(Boolean, FDI_BOOLEAN, fmi2Boolean, inst->boolean[j] ? fmi2True : fmi2False)
GETTER(String, FDI_STRING, fmi2String, fdi_string(inst, j))
SETTER(Real, FDI_REAL, fmi2Real, core_set_number(inst, "fmi2SetReal", FDI_REAL, j, values[i]))
SETTER(Integer, FDI_INTEGER, fmi2Integer, core_set_number(inst, "fmi2SetInteger", FDI_INTEGER, j, values[i]))
SETTER(Boolean, FDI_BOOLEAN, fmi2Boolean, core_set_number(inst, "fmi2SetBoolean", FDI_BOOLEAN, j, values[i] != 0))
SETTER(String, FDI_STRING, fmi2String, core_set_string(inst, "fmi2SetString", j, values[i]))

/* ---------------------------------------------------------------- FMU state */

FDI_STATE_API(fmi2Status, fmi2Component, fmi2FMUstate, fmi2Byte, fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate,
              fmi2SerializedFMUstateSize, fmi2SerializeFMUstate, fmi2DeSerializeFMUstate)

/* ---------------------------------------------------------------- stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    return STATUS(core_step(INST, "fmi2DoStep", currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (s == fmi2LastSuccessfulTime && c != NULL && value != NULL) {
        *value = INST->time;
        return fmi2OK;
    }
    return STATUS(core_unsupported(INST, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime"));
}

/* ---------------------------------------------------------------- not supported */

#define NO_DERIVATIVES "providesDirectionalDerivative and canInterpolateInputs are false"
#define NO_ASYNC "fmi2DoStep never returns fmi2Pending"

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
    return STATUS(core_unsupported(INST, "fmi2GetDirectionalDerivative", NO_DERIVATIVES));
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return STATUS(core_unsupported(INST, "fmi2SetRealInputDerivatives", NO_DERIVATIVES));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return STATUS(core_unsupported(INST, "fmi2GetRealOutputDerivatives", NO_DERIVATIVES));
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return STATUS(core_unsupported(INST, "fmi2CancelStep", NO_ASYNC));
}

#define STATUS_GETTER(T, CT)                                                                    \
    fmi2Status fmi2Get##T##Status(fmi2Component c, const fmi2StatusKind s, CT *value)        \
    {                                                                                           \
        (void)s;                                                                                \
        (void)value;                                                                            \
        return STATUS(core_unsupported(INST, "fmi2Get" #T "Status", NO_ASYNC));                \
    }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    return STATUS(core_unsupported(INST, "fmi2GetStatus", NO_ASYNC));
}

STATUS_GETTER(Integer, fmi2Integer)
STATUS_GETTER(Boolean, fmi2Boolean)
STATUS_GETTER(String, fmi2String)
