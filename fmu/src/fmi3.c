/*
 * FMI 3.0 co-simulation glue for the ScorpioPlant model core (model.h).
 *
 * Every function fmi3Functions.h declares is exported. Model exchange, scheduled
 * execution, clocks, event mode, the integer and float types this FMU does not use, and
 * derivatives log a message and return fmi3Error. Value reference 0 is `time`.
 * Errors never crash and never change the model: a rejected value is not stored, a
 * failed step leaves the state at the last communication point.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "batch.h"
#include "model.h"

typedef enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR } State;

typedef struct {
    SmModel model;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
    fmi3Boolean logging;
    State state;
    char name[128];
} Instance;

static void logmsg(Instance *c, fmi3Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->logger) return;
    if (status == fmi3OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->logger(c->env, status, category, buf);
}

#define CHECK_INSTANCE(c) \
    Instance *inst = (Instance *)(c); \
    if (!inst) return fmi3Error;

#define CHECK_PTR(p, fn) \
    if (!(p)) { \
        logmsg(inst, fmi3Error, "logStatusError", "%s: argument '%s' is NULL", fn, #p); \
        return fmi3Error; \
    }

static fmi3Status fail(Instance *inst, const char *fn, const char *msg) {
    logmsg(inst, fmi3Error, "logStatusError", "%s: %s", fn, msg);
    return fmi3Error;
}

/* ------------------------------------------------------------------ batch.h accessors */
/* The batch step (batch.c) reaches this version's instances only through these two. */

SmModel *sm_glue_stepping(void *instance, const char **why) {
    Instance *inst = (Instance *)instance;
    if (inst->state == ST_STEP) return &inst->model;
    *why = inst->state == ST_ERROR
        ? "in the error state after a failed step (restore a state with fmi3SetFMUState or reset)"
        : "not in step mode (only allowed after fmi3ExitInitializationMode)";
    return NULL;
}

void sm_glue_error(void *instance, const char *msg, int enter_error) {
    Instance *inst = (Instance *)instance;
    fail(inst, "scorpio_batch_step", msg);
    if (enter_error) inst->state = ST_ERROR;
}

static fmi3Status unsupported(fmi3Instance c, const char *fn) {
    Instance *inst = (Instance *)c;
    if (inst) logmsg(inst, fmi3Error, "logStatusError", "%s is not supported by this FMU "
                     "(co-simulation without event mode, clocks or derivatives)", fn);
    return fmi3Error;
}

/* ------------------------------------------------------------------ common */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    CHECK_INSTANCE(c);
    if (nCategories > 0) CHECK_PTR(categories, "fmi3SetDebugLogging");
    inst->logging = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName,
                                          fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: only co-simulation is supported");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)intermediateUpdate;
    Instance tmp;
    memset(&tmp, 0, sizeof(tmp));
    tmp.env = instanceEnvironment;
    tmp.logger = logMessage;
    snprintf(tmp.name, sizeof(tmp.name), "%s", instanceName ? instanceName : "ScorpioPlant");
    if (!instanceName || !instanceName[0]) {
        logmsg(&tmp, fmi3Error, "logStatusError",
               "fmi3InstantiateCoSimulation: empty instance name");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, SM_TOKEN) != 0) {
        logmsg(&tmp, fmi3Error, "logStatusError",
               "fmi3InstantiateCoSimulation: instantiation token %s does not match this "
               "binary's %s", instantiationToken ? instantiationToken : "(null)", SM_TOKEN);
        return NULL;
    }
    if (eventModeUsed) {
        logmsg(&tmp, fmi3Error, "logStatusError",
               "fmi3InstantiateCoSimulation: event mode is not supported (hasEventMode=false)");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        logmsg(&tmp, fmi3Error, "logStatusError",
               "fmi3InstantiateCoSimulation: intermediate variables are not supported");
        return NULL;
    }
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    *inst = tmp;
    inst->logging = loggingOn;
    inst->state = ST_INSTANTIATED;
    sm_reset(&inst->model);
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: only co-simulation is supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) {
    if (c) free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    CHECK_INSTANCE(c);
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (inst->state != ST_INSTANTIATED)
        return fail(inst, "fmi3EnterInitializationMode", "only allowed after instantiation");
    if (!isfinite(startTime))
        return fail(inst, "fmi3EnterInitializationMode", "start time not finite");
    inst->model.time = startTime;
    inst->state = ST_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    CHECK_INSTANCE(c);
    if (inst->state != ST_INIT)
        return fail(inst, "fmi3ExitInitializationMode", "not in initialization mode");
    char msg[256];
    if (sm_initialize(&inst->model, inst->model.time, msg, sizeof(msg)) != SM_OK)
        return fail(inst, "fmi3ExitInitializationMode", msg);
    inst->state = ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) { return unsupported(c, "fmi3EnterEventMode"); }

fmi3Status fmi3Terminate(fmi3Instance c) {
    CHECK_INSTANCE(c);
    inst->state = ST_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance c) {
    CHECK_INSTANCE(c);
    sm_reset(&inst->model);
    inst->state = ST_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------------------ get / set */

static const SmModel *readable(Instance *inst, SmModel *scratch) {
    /* before the end of initialization: the initial state's outputs, on a copy, so
     * that reading never draws from the noise generator */
    if (inst->model.initialized) return &inst->model;
    char msg[256];
    *scratch = inst->model;
    if (sm_initialize(scratch, scratch->time, msg, sizeof(msg)) != SM_OK) return &inst->model;
    return scratch;
}

static fmi3Status get_values(Instance *inst, const char *fn, char type,
                             const fmi3ValueReference vr[], size_t nvr, void *out,
                             size_t nValues) {
    if (nvr == 0) return fmi3OK;
    CHECK_PTR(vr, fn);
    CHECK_PTR(out, fn);
    char msg[256];
    if (nValues != nvr) {
        snprintf(msg, sizeof(msg), "nValues %zu != number of value references %zu "
                 "(all variables are scalars)", nValues, nvr);
        return fail(inst, fn, msg);
    }
    SmModel scratch;
    const SmModel *m = readable(inst, &scratch);
    for (size_t k = 0; k < nvr; k++) {
        double x;
        if (vr[k] == 0 && type == 'R') {
            ((fmi3Float64 *)out)[k] = m->time;
            continue;
        }
        if (sm_get(m, vr[k], &x, msg, sizeof(msg)) != SM_OK) return fail(inst, fn, msg);
        if (SM_VARS[vr[k]].type != type) {
            snprintf(msg, sizeof(msg), "%s is not of this type", SM_VARS[vr[k]].name);
            return fail(inst, fn, msg);
        }
        if (type == 'R') ((fmi3Float64 *)out)[k] = x;
        else if (type == 'I') ((fmi3Int32 *)out)[k] = (fmi3Int32)x;
        else ((fmi3Boolean *)out)[k] = x != 0.0;
    }
    return fmi3OK;
}

static fmi3Status set_values(Instance *inst, const char *fn, char type,
                             const fmi3ValueReference vr[], size_t nvr, const void *in,
                             size_t nValues) {
    if (nvr == 0) return fmi3OK;
    CHECK_PTR(vr, fn);
    CHECK_PTR(in, fn);
    char msg[256];
    if (nValues != nvr) {
        snprintf(msg, sizeof(msg), "nValues %zu != number of value references %zu "
                 "(all variables are scalars)", nValues, nvr);
        return fail(inst, fn, msg);
    }
    if (inst->state == ST_TERMINATED || inst->state == ST_ERROR)
        return fail(inst, fn, "not allowed after termination or an error");
    int running = inst->state == ST_STEP;
    for (size_t k = 0; k < nvr; k++) {
        if (vr[k] == 0) return fail(inst, fn, "time (value reference 0) cannot be set");
        if (vr[k] > SM_NVARS) {
            snprintf(msg, sizeof(msg), "unknown value reference %u", (unsigned)vr[k]);
            return fail(inst, fn, msg);
        }
        if (SM_VARS[vr[k]].type != type) {
            snprintf(msg, sizeof(msg), "%s is not of this type", SM_VARS[vr[k]].name);
            return fail(inst, fn, msg);
        }
        double x;
        if (type == 'R') x = ((const fmi3Float64 *)in)[k];
        else if (type == 'I') x = (double)((const fmi3Int32 *)in)[k];
        else x = ((const fmi3Boolean *)in)[k] ? 1.0 : 0.0;
        if (sm_set(&inst->model, vr[k], x, running, msg, sizeof(msg)) != SM_OK)
            return fail(inst, fn, msg);
    }
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues) {
    CHECK_INSTANCE(c);
    return get_values(inst, "fmi3GetFloat64", 'R', vr, nvr, values, nValues);
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Int32 values[], size_t nValues) {
    CHECK_INSTANCE(c);
    return get_values(inst, "fmi3GetInt32", 'I', vr, nvr, values, nValues);
}

fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Boolean values[], size_t nValues) {
    CHECK_INSTANCE(c);
    return get_values(inst, "fmi3GetBoolean", 'B', vr, nvr, values, nValues);
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    CHECK_INSTANCE(c);
    return set_values(inst, "fmi3SetFloat64", 'R', vr, nvr, values, nValues);
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int32 values[], size_t nValues) {
    CHECK_INSTANCE(c);
    return set_values(inst, "fmi3SetInt32", 'I', vr, nvr, values, nValues);
}

fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues) {
    CHECK_INSTANCE(c);
    return set_values(inst, "fmi3SetBoolean", 'B', vr, nvr, values, nValues);
}

/* The types this FMU has no variables of. */
#define NO_SUCH_TYPE(fn, ctype, constq) \
    fmi3Status fn(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, \
                  constq ctype values[], size_t nValues) { \
        (void)vr; (void)values; (void)nValues; \
        if (nvr == 0) return fmi3OK; \
        return unsupported(c, #fn " (this FMU has no variables of this type)"); \
    }

NO_SUCH_TYPE(fmi3GetFloat32, fmi3Float32, )
NO_SUCH_TYPE(fmi3GetInt8, fmi3Int8, )
NO_SUCH_TYPE(fmi3GetUInt8, fmi3UInt8, )
NO_SUCH_TYPE(fmi3GetInt16, fmi3Int16, )
NO_SUCH_TYPE(fmi3GetUInt16, fmi3UInt16, )
NO_SUCH_TYPE(fmi3GetUInt32, fmi3UInt32, )
NO_SUCH_TYPE(fmi3GetInt64, fmi3Int64, )
NO_SUCH_TYPE(fmi3GetUInt64, fmi3UInt64, )
NO_SUCH_TYPE(fmi3GetString, fmi3String, )
NO_SUCH_TYPE(fmi3SetFloat32, fmi3Float32, const)
NO_SUCH_TYPE(fmi3SetInt8, fmi3Int8, const)
NO_SUCH_TYPE(fmi3SetUInt8, fmi3UInt8, const)
NO_SUCH_TYPE(fmi3SetInt16, fmi3Int16, const)
NO_SUCH_TYPE(fmi3SetUInt16, fmi3UInt16, const)
NO_SUCH_TYPE(fmi3SetUInt32, fmi3UInt32, const)
NO_SUCH_TYPE(fmi3SetInt64, fmi3Int64, const)
NO_SUCH_TYPE(fmi3SetUInt64, fmi3UInt64, const)
NO_SUCH_TYPE(fmi3SetString, fmi3String, const)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues;
    if (nvr == 0) return fmi3OK;
    return unsupported(c, "fmi3GetBinary (this FMU has no Binary variables)");
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues;
    if (nvr == 0) return fmi3OK;
    return unsupported(c, "fmi3SetBinary (this FMU has no Binary variables)");
}

fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values;
    return unsupported(c, "fmi3GetClock");
}

fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values;
    return unsupported(c, "fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr,
                                               size_t *nDependencies) {
    (void)vr; (void)nDependencies;
    return unsupported(c, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    return unsupported(c, "fmi3GetVariableDependencies");
}

/* ------------------------------------------------------------------ FMU state */
/* An FMU state is a copy of the model's plain data; serialized, it is those bytes. */

static int valid_state(const SmModel *s) {
    return s->magic == SM_MAGIC && s->size == sizeof(SmModel);
}

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *FMUState) {
    CHECK_INSTANCE(c);
    CHECK_PTR(FMUState, "fmi3GetFMUState");
    SmModel *copy = (SmModel *)(*FMUState ? *FMUState : malloc(sizeof(SmModel)));
    if (!copy) return fail(inst, "fmi3GetFMUState", "out of memory");
    *copy = inst->model;
    *FMUState = copy;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState FMUState) {
    CHECK_INSTANCE(c);
    CHECK_PTR(FMUState, "fmi3SetFMUState");
    const SmModel *s = (const SmModel *)FMUState;
    if (!valid_state(s)) return fail(inst, "fmi3SetFMUState", "not a ScorpioPlant FMU state");
    inst->model = *s;
    if (inst->model.initialized && (inst->state == ST_INSTANTIATED || inst->state == ST_INIT))
        inst->state = ST_STEP;
    /* the way out of the error state a failed batch step leaves (FMI: restore a state) */
    if (inst->state == ST_ERROR)
        inst->state = inst->model.initialized ? ST_STEP : ST_INSTANTIATED;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *FMUState) {
    CHECK_INSTANCE(c);
    CHECK_PTR(FMUState, "fmi3FreeFMUState");
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState FMUState, size_t *size) {
    CHECK_INSTANCE(c);
    CHECK_PTR(FMUState, "fmi3SerializedFMUStateSize");
    CHECK_PTR(size, "fmi3SerializedFMUStateSize");
    *size = sizeof(SmModel);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    CHECK_INSTANCE(c);
    CHECK_PTR(FMUState, "fmi3SerializeFMUState");
    CHECK_PTR(serializedState, "fmi3SerializeFMUState");
    if (size < sizeof(SmModel))
        return fail(inst, "fmi3SerializeFMUState", "buffer smaller than the state size");
    memcpy(serializedState, FMUState, sizeof(SmModel));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    CHECK_INSTANCE(c);
    CHECK_PTR(serializedState, "fmi3DeserializeFMUState");
    CHECK_PTR(FMUState, "fmi3DeserializeFMUState");
    if (size != sizeof(SmModel))
        return fail(inst, "fmi3DeserializeFMUState", "serialized state has the wrong size");
    SmModel tmp;
    memcpy(&tmp, serializedState, sizeof(SmModel));
    if (!valid_state(&tmp))
        return fail(inst, "fmi3DeserializeFMUState", "not a ScorpioPlant FMU state");
    SmModel *copy = (SmModel *)(*FMUState ? *FMUState : malloc(sizeof(SmModel)));
    if (!copy) return fail(inst, "fmi3DeserializeFMUState", "out of memory");
    *copy = tmp;
    *FMUState = copy;
    return fmi3OK;
}

/* ------------------------------------------------------------------ not supported */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return unsupported(c, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return unsupported(c, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    return unsupported(c, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    return unsupported(c, "fmi3ExitConfigurationMode");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)intervals; (void)qualifiers;
    return unsupported(c, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers;
    return unsupported(c, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts;
    return unsupported(c, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr; (void)nvr; (void)intervals;
    return unsupported(c, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts;
    return unsupported(c, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) {
    return unsupported(c, "fmi3EvaluateDiscreteStates");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate; (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined; (void)nextEventTime;
    return unsupported(c, "fmi3UpdateDiscreteStates");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    return unsupported(c, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return unsupported(c, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    (void)time;
    return unsupported(c, "fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(c, "fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives; (void)nContinuousStates;
    return unsupported(c, "fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    (void)eventIndicators; (void)nEventIndicators;
    return unsupported(c, "fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(c, "fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals; (void)nContinuousStates;
    return unsupported(c, "fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return unsupported(c, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return unsupported(c, "fmi3GetNumberOfContinuousStates");
}

fmi3Status fmi3EnterStepMode(fmi3Instance c) { return unsupported(c, "fmi3EnterStepMode"); }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)vr; (void)nvr; (void)orders; (void)values; (void)nValues;
    return unsupported(c, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK_PTR(eventHandlingNeeded, "fmi3DoStep");
    CHECK_PTR(terminateSimulation, "fmi3DoStep");
    CHECK_PTR(earlyReturn, "fmi3DoStep");
    CHECK_PTR(lastSuccessfulTime, "fmi3DoStep");
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = inst->model.time;
    if (inst->state != ST_STEP)
        return fail(inst, "fmi3DoStep", "only allowed after fmi3ExitInitializationMode");
    char msg[256];
    fmi3Status st = fmi3OK;
    if (sm_do_step(&inst->model, currentCommunicationPoint, communicationStepSize, msg,
                   sizeof(msg)) != SM_OK)
        st = fail(inst, "fmi3DoStep", msg);
    *lastSuccessfulTime = inst->model.time;
    return st;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return unsupported(c, "fmi3ActivateModelPartition");
}
