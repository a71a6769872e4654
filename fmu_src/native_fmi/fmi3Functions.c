/*
 * fmi3Functions.c -- the FMI 3.0 co-simulation API of fdi's native FMUs, over the core of fdi_fmu_core.h (the
 * variable table of fdi_component.h and the model's hooks; fdi_fmu.h has the layout): the same model code, the
 * same variables (Real as Float64, Integer as Int32), the same checks and messages as the FMI 2.0 API.
 *
 * Co-simulation only, without event mode (hasEventMode false: an instantiation asking for it is refused) and
 * without early return (mightReturnEarlyFromDoStep false: fmi3DoStep never returns early, earlyReturnAllowed or
 * not).  A step that is not taken (a non-finite input, an invalid tunable parameter) is fmi3Discard with the
 * reason in the log, the outputs unchanged, terminateSimulation false and lastSuccessfulTime the step's start.
 * Model exchange, scheduled execution, clocks, configuration mode, derivatives and the event functions are not
 * provided (fmi3Error, logged).  There are no memory callbacks in FMI 3.0: memory comes from calloc and free.
 */
#define FDI_FMI_VERSION 3
#define FDI_TYPE_NAMES "Float64", "Int32", "Boolean", "String"
#define FDI_VR_TYPE fmi3ValueReference

#include <stdlib.h>

#include "fmi3Functions.h"
#include "fdi_fmu_core.h"

#define INST ((fdi_instance *)instance)
#define STATUS(rc) ((fmi3Status)(rc))

static void *fdi_host_alloc(const fdi_instance *inst, size_t n)
{
    (void)inst;
    return calloc(n, 1);
}

static void fdi_host_free(const fdi_instance *inst, void *p)
{
    (void)inst;
    free(p);
}

static void fdi_host_log(const fdi_instance *inst, int status, const char *category, const char *message)
{
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)inst->log_message;
    if (log != NULL) {
        log(inst->env, (fmi3Status)status, category, message);
    }
}

/* ---------------------------------------------------------------- inquiry, creation, destruction */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    (void)nCategories;
    (void)categories;
    return STATUS(core_set_logging(INST, "fmi3SetDebugLogging", loggingOn));
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    fdi_instance proto;
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;  /* allowed or not, this FMU never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;  /* providesIntermediateUpdate is false */
    memset(&proto, 0, sizeof proto);
    proto.env = instanceEnvironment;
    proto.log_message = (void (*)(void))logMessage;
    strncpy(proto.name, instanceName != NULL ? instanceName : "", sizeof proto.name - 1);
    if (eventModeUsed) {
        log_host(&proto, "fmi3InstantiateCoSimulation: eventModeUsed is true, but %s has no event mode "
                 "(hasEventMode is false); instantiate it with eventModeUsed = false", FDI_MODEL_NAME);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        log_host(&proto, "fmi3InstantiateCoSimulation: %s provides no intermediate updates "
                 "(providesIntermediateUpdate is false); requiredIntermediateVariables must be empty", FDI_MODEL_NAME);
        return NULL;
    }
    return core_instantiate(&proto, "fmi3InstantiateCoSimulation", instantiationToken, loggingOn);
}

void fmi3FreeInstance(fmi3Instance instance)
{
    core_free(INST);
}

/* ---------------------------------------------------------------- initialization, termination */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    return STATUS(core_enter_initialization(INST, "fmi3EnterInitializationMode", startTime, stopTimeDefined,
                                            stopTime));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    return STATUS(core_exit_initialization(INST, "fmi3ExitInitializationMode"));
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    return STATUS(core_terminate(INST, "fmi3Terminate"));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    return STATUS(core_reset(INST, "fmi3Reset"));
}

/* ---------------------------------------------------------------- get and set */

/* the index of vr among the variables of `type`, FDI_NREAL for the independent variable time, or -1 (logged) */
static int lookup3(fdi_instance *inst, const char *fn, unsigned vr, int type, const char *tname)
{
    return type == FDI_REAL && vr == FDI_VR_TIME ? FDI_NREAL : lookup(inst, fn, vr, type, tname);
}

static int set_float64(fdi_instance *inst, int j, double v)
{
    if (j == FDI_NREAL) {
        fdi_log(inst, FDI_ERROR, "fmi3SetFloat64: time is the independent variable and cannot be set");
        return FDI_ERROR;
    }
    return core_set_number(inst, "fmi3SetFloat64", FDI_REAL, j, v);
}

/* fmi3Get<T> / fmi3Set<T> over the variables of table `type` */
#define GETTER(T, type, CT, get)                                                                           \
    FDI_ACCESSOR(fmi3Status, fmi3Get##T, fmi3Instance, nValues, ANY, type, lookup3, values[i] = (get);,   \
                 CT values[], size_t nValues)
#define SETTER(T, type, CT, set)                                                                           \
    FDI_ACCESSOR(fmi3Status, fmi3Set##T, fmi3Instance, nValues, RUNNING, type, lookup3,                   \
                 if ((set) != FDI_OK) { return fmi3Error; }, const CT values[], size_t nValues)

GETTER(Float64, FDI_REAL, fmi3Float64, j == FDI_NREAL ? inst->time : inst->real[j])
GETTER(Int32, FDI_INTEGER, fmi3Int32, (fmi3Int32)inst->integer[j])
GETTER(Boolean, FDI_BOOLEAN, fmi3Boolean, inst->boolean[j] != 0)
GETTER(String, FDI_STRING, fmi3String, fdi_string(inst, j))
SETTER(Float64, FDI_REAL, fmi3Float64, set_float64(inst, j, values[i]))
SETTER(Int32, FDI_INTEGER, fmi3Int32, core_set_number(inst, "fmi3SetInt32", FDI_INTEGER, j, values[i]))
SETTER(Boolean, FDI_BOOLEAN, fmi3Boolean, core_set_number(inst, "fmi3SetBoolean", FDI_BOOLEAN, j, values[i] ? 1 : 0))
SETTER(String, FDI_STRING, fmi3String, core_set_string(inst, "fmi3SetString", j, values[i]))

/* a type this FMU has no variable of (FMI 3.0's Float32, Int8, ..., Binary): any value reference is an error */
static int core_none(fdi_instance *inst, const char *fn, unsigned allowed, const char *tname, size_t nvr,
                     const unsigned vr[])
{
    if (!check_mode(inst, fn, allowed)) {
        return FDI_ERROR;
    }
    if (nvr > 0) {
        fdi_log(inst, FDI_ERROR, "%s: unknown %s value reference %u (this FMU has none)", fn, tname, vr[0]);
        return FDI_ERROR;
    }
    return FDI_OK;
}

/* the types this FMU has no variable of */
#define NONE(T, CT)                                                                                           \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, CT values[],    \
                          size_t nValues)                                                                     \
    {                                                                                                         \
        (void)values;                                                                                         \
        (void)nValues;                                                                                        \
        return STATUS(core_none(INST, "fmi3Get" #T, ANY, #T, nvr, vr));                                       \
    }                                                                                                         \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,                  \
                          const CT values[], size_t nValues)                                                  \
    {                                                                                                         \
        (void)values;                                                                                         \
        (void)nValues;                                                                                        \
        return STATUS(core_none(INST, "fmi3Set" #T, RUNNING, #T, nvr, vr));                                   \
    }

NONE(Float32, fmi3Float32)
NONE(Int8, fmi3Int8)
NONE(UInt8, fmi3UInt8)
NONE(Int16, fmi3Int16)
NONE(UInt16, fmi3UInt16)
NONE(UInt32, fmi3UInt32)
NONE(Int64, fmi3Int64)
NONE(UInt64, fmi3UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return STATUS(core_none(INST, "fmi3GetBinary", ANY, "Binary", nvr, vr));
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return STATUS(core_none(INST, "fmi3SetBinary", RUNNING, "Binary", nvr, vr));
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[])
{
    (void)values;
    return STATUS(core_none(INST, "fmi3GetClock", ANY, "Clock", nvr, vr));
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[])
{
    (void)values;
    return STATUS(core_none(INST, "fmi3SetClock", RUNNING, "Clock", nvr, vr));
}

/* ---------------------------------------------------------------- FMU state */

FDI_STATE_API(fmi3Status, fmi3Instance, fmi3FMUState, fmi3Byte, fmi3GetFMUState, fmi3SetFMUState, fmi3FreeFMUState,
              fmi3SerializedFMUStateSize, fmi3SerializeFMUState, fmi3DeserializeFMUState)

/* ---------------------------------------------------------------- stepping */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    int rc;
    (void)noSetFMUStatePriorToCurrentPoint;
    rc = core_step(INST, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded != NULL) {
        *eventHandlingNeeded = fmi3False;
    }
    if (terminateSimulation != NULL) {
        *terminateSimulation = fmi3False;
    }
    if (earlyReturn != NULL) {
        *earlyReturn = fmi3False;
    }
    if (lastSuccessfulTime != NULL) {
        *lastSuccessfulTime = rc <= FDI_WARNING ? currentCommunicationPoint + communicationStepSize
                                                : currentCommunicationPoint;
    }
    return STATUS(rc);
}

/* ---------------------------------------------------------------- not provided */

#define NO_EVENTS "co-simulation without event mode: hasEventMode is false"
#define NO_ME "a co-simulation FMU: no model exchange"
#define NO_CLOCKS "no clocks, no model partitions"
#define NO_DERIVATIVES "providesDirectionalDerivatives, providesAdjointDerivatives and maxOutputDerivativeOrder say no"
#define NOT_PROVIDED(fn, why) return STATUS(core_unsupported(INST, fn, why))

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   FDI_MODEL_NAME ": fmi3InstantiateModelExchange: a co-simulation FMU only");
    }
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   FDI_MODEL_NAME ": fmi3InstantiateScheduledExecution: a co-simulation FMU only");
    }
    return NULL;
}

/* fmi3<name>(instance): not provided */
#define PLAIN(name, why)                                 \
    fmi3Status fmi3##name(fmi3Instance instance)         \
    {                                                    \
        NOT_PROVIDED("fmi3" #name, why);                 \
    }

PLAIN(EnterEventMode, NO_EVENTS)
PLAIN(EnterStepMode, NO_EVENTS)
PLAIN(EvaluateDiscreteStates, NO_EVENTS)
PLAIN(EnterConfigurationMode, "no structural parameters")
PLAIN(ExitConfigurationMode, "no structural parameters")
PLAIN(EnterContinuousTimeMode, NO_ME)

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate;
    (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined;
    (void)nextEventTime;
    NOT_PROVIDED("fmi3UpdateDiscreteStates", NO_EVENTS);
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference;
    (void)nDependencies;
    NOT_PROVIDED("fmi3GetNumberOfVariableDependencies", "the dependencies are in modelDescription.xml");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    NOT_PROVIDED("fmi3GetVariableDependencies", "the dependencies are in modelDescription.xml");
}

/* fmi3Get{Directional,Adjoint}Derivative */
#define DERIVATIVE(name)                                                                                      \
    fmi3Status fmi3Get##name##Derivative(fmi3Instance instance, const fmi3ValueReference unknowns[],        \
                                         size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, \
                                         const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],   \
                                         size_t nSensitivity)                                                 \
    {                                                                                                         \
        (void)unknowns;                                                                                       \
        (void)nUnknowns;                                                                                      \
        (void)knowns;                                                                                         \
        (void)nKnowns;                                                                                        \
        (void)seed;                                                                                           \
        (void)nSeed;                                                                                          \
        (void)sensitivity;                                                                                    \
        (void)nSensitivity;                                                                                   \
        NOT_PROVIDED("fmi3Get" #name "Derivative", NO_DERIVATIVES);                                          \
    }

DERIVATIVE(Directional)
DERIVATIVE(Adjoint)

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    NOT_PROVIDED("fmi3GetOutputDerivatives", NO_DERIVATIVES);
}

/* the clock functions (no clocks): fmi3<name>(instance, value references, n, the arrays), `unused` voiding them */
#define CLOCK(name, unused, ...)                                                                             \
    fmi3Status fmi3##name(fmi3Instance instance, const fmi3ValueReference valueReferences[],                \
                          size_t nValueReferences, __VA_ARGS__)                                              \
    {                                                                                                        \
        (void)valueReferences;                                                                               \
        (void)nValueReferences;                                                                              \
        unused                                                                                               \
        NOT_PROVIDED("fmi3" #name, NO_CLOCKS);                                                               \
    }

CLOCK(GetIntervalDecimal, (void)a; (void)b;, fmi3Float64 a[], fmi3IntervalQualifier b[])
CLOCK(GetIntervalFraction, (void)a; (void)b; (void)c;, fmi3UInt64 a[], fmi3UInt64 b[], fmi3IntervalQualifier c[])
CLOCK(GetShiftDecimal, (void)a;, fmi3Float64 a[])
CLOCK(GetShiftFraction, (void)a; (void)b;, fmi3UInt64 a[], fmi3UInt64 b[])
CLOCK(SetIntervalDecimal, (void)a;, const fmi3Float64 a[])
CLOCK(SetIntervalFraction, (void)a; (void)b;, const fmi3UInt64 a[], const fmi3UInt64 b[])
CLOCK(SetShiftDecimal, (void)a;, const fmi3Float64 a[])
CLOCK(SetShiftFraction, (void)a; (void)b;, const fmi3UInt64 a[], const fmi3UInt64 b[])

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference;
    (void)activationTime;
    NOT_PROVIDED("fmi3ActivateModelPartition", NO_CLOCKS);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    NOT_PROVIDED("fmi3CompletedIntegratorStep", NO_ME);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    NOT_PROVIDED("fmi3SetTime", NO_ME);
}

/* the model-exchange functions on an array of doubles */
#define ME_ARRAY(name, CT)                                                    \
    fmi3Status fmi3##name(fmi3Instance instance, CT values[], size_t n)      \
    {                                                                         \
        (void)values;                                                         \
        (void)n;                                                              \
        NOT_PROVIDED("fmi3" #name, NO_ME);                                    \
    }

ME_ARRAY(SetContinuousStates, const fmi3Float64)
ME_ARRAY(GetContinuousStateDerivatives, fmi3Float64)
ME_ARRAY(GetEventIndicators, fmi3Float64)
ME_ARRAY(GetContinuousStates, fmi3Float64)
ME_ARRAY(GetNominalsOfContinuousStates, fmi3Float64)

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    NOT_PROVIDED("fmi3GetNumberOfEventIndicators", NO_ME);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    NOT_PROVIDED("fmi3GetNumberOfContinuousStates", NO_ME);
}
