/*
 * FMI 2.0 co-simulation glue for the ScorpioPlant model core (model.h).
 *
 * Every function fmi2Functions.h declares is exported; the model-exchange ones and the
 * optional co-simulation ones this FMU does not support log a message and return
 * fmi2Error. Errors never crash and never change the model: a rejected value is not
 * stored, a failed step leaves the state at the last communication point.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "batch.h"
#include "model.h"

typedef enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR } State;

typedef struct {
    SmModel model;
    fmi2CallbackFunctions cb;
    fmi2Boolean logging;
    State state;
    char name[128];
} Instance;

static void logmsg(Instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->cb.logger) return;
    if (status == fmi2OK && !c->logging) return;
    char buf[512], msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    /* The message goes out as the format string with '%' doubled and no variadic
     * arguments: printf-style loggers print it verbatim, and loggers that cannot read
     * variadic arguments (ctypes callbacks without a formatting proxy) still get it. */
    size_t j = 0;
    for (size_t k = 0; buf[k] && j + 2 < sizeof(msg); k++) {
        if (buf[k] == '%') msg[j++] = '%';
        msg[j++] = buf[k];
    }
    msg[j] = '\0';
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, msg);
}

/* NULL instance, NULL arrays: checked before anything is touched. */
#define CHECK_INSTANCE(c, fn) \
    Instance *inst = (Instance *)(c); \
    if (!inst) return fmi2Error;

#define CHECK_PTR(p, fn) \
    if (!(p)) { \
        logmsg(inst, fmi2Error, "logStatusError", "%s: argument '%s' is NULL", fn, #p); \
        return fmi2Error; \
    }

static fmi2Status fail(Instance *inst, const char *fn, const char *msg) {
    logmsg(inst, fmi2Error, "logStatusError", "%s: %s", fn, msg);
    return fmi2Error;
}

/* ------------------------------------------------------------------ batch.h accessors */
/* The batch step (batch.c) reaches this version's instances only through these two. */

SmModel *sm_glue_stepping(void *instance, const char **why) {
    Instance *inst = (Instance *)instance;
    if (inst->state == ST_STEP) return &inst->model;
    *why = inst->state == ST_ERROR
        ? "in the error state after a failed step (restore a state with fmi2SetFMUstate or reset)"
        : "not in step mode (only allowed after fmi2ExitInitializationMode)";
    return NULL;
}

void sm_glue_error(void *instance, const char *msg, int enter_error) {
    Instance *inst = (Instance *)instance;
    fail(inst, "scorpio_batch_step", msg);
    if (enter_error) inst->state = ST_ERROR;
}

static fmi2Status unsupported(fmi2Component c, const char *fn) {
    Instance *inst = (Instance *)c;
    if (inst) logmsg(inst, fmi2Error, "logStatusError", "%s is not supported by this FMU "
                     "(co-simulation only, no directional derivatives)", fn);
    return fmi2Error;
}

/* ------------------------------------------------------------------ common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK_INSTANCE(c, "fmi2SetDebugLogging");
    if (nCategories > 0) CHECK_PTR(categories, "fmi2SetDebugLogging");
    inst->logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    Instance tmp;
    memset(&tmp, 0, sizeof(tmp));
    tmp.cb = *functions;
    snprintf(tmp.name, sizeof(tmp.name), "%s", instanceName ? instanceName : "ScorpioPlant");
    if (!instanceName || !instanceName[0]) {
        logmsg(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: empty instance name");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        logmsg(&tmp, fmi2Error, "logStatusError",
               "fmi2Instantiate: only co-simulation is supported");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, SM_TOKEN) != 0) {
        logmsg(&tmp, fmi2Error, "logStatusError",
               "fmi2Instantiate: GUID %s does not match this binary's %s",
               fmuGUID ? fmuGUID : "(null)", SM_TOKEN);
        return NULL;
    }
    /* calloc/free of the C library: the callbacks are optional in practice (fmpy
     * passes them), and the state copies below use the same allocator */
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    *inst = tmp;
    inst->logging = loggingOn;
    inst->state = ST_INSTANTIATED;
    sm_reset(&inst->model);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c) free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK_INSTANCE(c, "fmi2SetupExperiment");
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (inst->state != ST_INSTANTIATED)
        return fail(inst, "fmi2SetupExperiment", "only allowed after fmi2Instantiate");
    if (!isfinite(startTime)) return fail(inst, "fmi2SetupExperiment", "start time not finite");
    inst->model.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2EnterInitializationMode");
    if (inst->state != ST_INSTANTIATED)
        return fail(inst, "fmi2EnterInitializationMode", "only allowed after fmi2Instantiate");
    inst->state = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2ExitInitializationMode");
    if (inst->state != ST_INIT)
        return fail(inst, "fmi2ExitInitializationMode", "not in initialization mode");
    char msg[256];
    if (sm_initialize(&inst->model, inst->model.time, msg, sizeof(msg)) != SM_OK)
        return fail(inst, "fmi2ExitInitializationMode", msg);
    inst->state = ST_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2Terminate");
    inst->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2Reset");
    sm_reset(&inst->model);
    inst->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------ get / set */

/* Outputs read before the end of initialization are those of the initial state,
 * computed on a copy so that reading never draws from the noise generator. */
static const SmModel *readable(Instance *inst, SmModel *scratch) {
    if (inst->model.initialized) return &inst->model;
    char msg[256];
    *scratch = inst->model;
    if (sm_initialize(scratch, scratch->time, msg, sizeof(msg)) != SM_OK) return &inst->model;
    return scratch;
}

static fmi2Status get_values(Instance *inst, const char *fn, char type,
                             const fmi2ValueReference vr[], size_t nvr, void *out) {
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, fn);
    CHECK_PTR(out, fn);
    SmModel scratch;
    const SmModel *m = readable(inst, &scratch);
    char msg[256];
    for (size_t k = 0; k < nvr; k++) {
        double x;
        if (sm_get(m, vr[k], &x, msg, sizeof(msg)) != SM_OK) return fail(inst, fn, msg);
        if (SM_VARS[vr[k]].type != type) {
            snprintf(msg, sizeof(msg), "%s is not of this type", SM_VARS[vr[k]].name);
            return fail(inst, fn, msg);
        }
        if (type == 'R') ((fmi2Real *)out)[k] = x;
        else if (type == 'I') ((fmi2Integer *)out)[k] = (fmi2Integer)x;
        else ((fmi2Boolean *)out)[k] = x != 0.0 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

static fmi2Status set_values(Instance *inst, const char *fn, char type,
                             const fmi2ValueReference vr[], size_t nvr, const void *in) {
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, fn);
    CHECK_PTR(in, fn);
    if (inst->state == ST_TERMINATED || inst->state == ST_ERROR)
        return fail(inst, fn, "not allowed after termination or an error");
    int running = inst->state == ST_STEP;
    char msg[256];
    for (size_t k = 0; k < nvr; k++) {
        if (vr[k] < 1 || vr[k] > SM_NVARS) {
            snprintf(msg, sizeof(msg), "unknown value reference %u", (unsigned)vr[k]);
            return fail(inst, fn, msg);
        }
        if (SM_VARS[vr[k]].type != type) {
            snprintf(msg, sizeof(msg), "%s is not of this type", SM_VARS[vr[k]].name);
            return fail(inst, fn, msg);
        }
        double x;
        if (type == 'R') x = ((const fmi2Real *)in)[k];
        else if (type == 'I') x = (double)((const fmi2Integer *)in)[k];
        else x = ((const fmi2Boolean *)in)[k] ? 1.0 : 0.0;
        if (sm_set(&inst->model, vr[k], x, running, msg, sizeof(msg)) != SM_OK)
            return fail(inst, fn, msg);
    }
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2GetReal");
    return get_values(inst, "fmi2GetReal", 'R', vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    CHECK_INSTANCE(c, "fmi2GetInteger");
    return get_values(inst, "fmi2GetInteger", 'I', vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    CHECK_INSTANCE(c, "fmi2GetBoolean");
    return get_values(inst, "fmi2GetBoolean", 'B', vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    CHECK_INSTANCE(c, "fmi2GetString");
    (void)value;
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, "fmi2GetString");
    return fail(inst, "fmi2GetString", "this FMU has no String variables");
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2SetReal");
    return set_values(inst, "fmi2SetReal", 'R', vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    CHECK_INSTANCE(c, "fmi2SetInteger");
    return set_values(inst, "fmi2SetInteger", 'I', vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    CHECK_INSTANCE(c, "fmi2SetBoolean");
    return set_values(inst, "fmi2SetBoolean", 'B', vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    CHECK_INSTANCE(c, "fmi2SetString");
    (void)value;
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, "fmi2SetString");
    return fail(inst, "fmi2SetString", "this FMU has no String variables");
}

/* ------------------------------------------------------------------ FMU state */
/* An FMU state is a copy of the model's plain data; serialized, it is those bytes. */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2GetFMUstate");
    CHECK_PTR(FMUstate, "fmi2GetFMUstate");
    SmModel *copy = (SmModel *)(*FMUstate ? *FMUstate : malloc(sizeof(SmModel)));
    if (!copy) return fail(inst, "fmi2GetFMUstate", "out of memory");
    *copy = inst->model;
    *FMUstate = copy;
    return fmi2OK;
}

static int valid_state(const SmModel *s) {
    return s->magic == SM_MAGIC && s->size == sizeof(SmModel);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c, "fmi2SetFMUstate");
    CHECK_PTR(FMUstate, "fmi2SetFMUstate");
    const SmModel *s = (const SmModel *)FMUstate;
    if (!valid_state(s)) return fail(inst, "fmi2SetFMUstate", "not a ScorpioPlant FMU state");
    inst->model = *s;
    if (inst->model.initialized && (inst->state == ST_INSTANTIATED || inst->state == ST_INIT))
        inst->state = ST_STEP;
    /* the way out of the error state a failed batch step leaves (FMI: restore a state) */
    if (inst->state == ST_ERROR)
        inst->state = inst->model.initialized ? ST_STEP : ST_INSTANTIATED;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2FreeFMUstate");
    CHECK_PTR(FMUstate, "fmi2FreeFMUstate");
    free(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK_INSTANCE(c, "fmi2SerializedFMUstateSize");
    CHECK_PTR(FMUstate, "fmi2SerializedFMUstateSize");
    CHECK_PTR(size, "fmi2SerializedFMUstateSize");
    *size = sizeof(SmModel);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    CHECK_INSTANCE(c, "fmi2SerializeFMUstate");
    CHECK_PTR(FMUstate, "fmi2SerializeFMUstate");
    CHECK_PTR(serializedState, "fmi2SerializeFMUstate");
    if (size < sizeof(SmModel))
        return fail(inst, "fmi2SerializeFMUstate", "buffer smaller than the state size");
    memcpy(serializedState, FMUstate, sizeof(SmModel));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2DeSerializeFMUstate");
    CHECK_PTR(serializedState, "fmi2DeSerializeFMUstate");
    CHECK_PTR(FMUstate, "fmi2DeSerializeFMUstate");
    if (size != sizeof(SmModel))
        return fail(inst, "fmi2DeSerializeFMUstate", "serialized state has the wrong size");
    SmModel tmp;
    memcpy(&tmp, serializedState, sizeof(SmModel));
    if (!valid_state(&tmp))
        return fail(inst, "fmi2DeSerializeFMUstate", "not a ScorpioPlant FMU state");
    SmModel *copy = (SmModel *)(*FMUstate ? *FMUstate : malloc(sizeof(SmModel)));
    if (!copy) return fail(inst, "fmi2DeSerializeFMUstate", "out of memory");
    *copy = tmp;
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown; (void)nUnknown; (void)vKnown; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

/* ------------------------------------------------------------------ model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) { return unsupported(c, "fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)info;
    return unsupported(c, "fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return unsupported(c, "fmi2EnterContinuousTimeMode");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return unsupported(c, "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    (void)time;
    return unsupported(c, "fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    (void)x; (void)nx;
    return unsupported(c, "fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    (void)derivatives; (void)nx;
    return unsupported(c, "fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators; (void)ni;
    return unsupported(c, "fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x; (void)nx;
    return unsupported(c, "fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    (void)x_nominal; (void)nx;
    return unsupported(c, "fmi2GetNominalsOfContinuousStates");
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    CHECK_INSTANCE(c, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    if (inst->state != ST_STEP)
        return fail(inst, "fmi2DoStep", "only allowed after fmi2ExitInitializationMode");
    char msg[256];
    if (sm_do_step(&inst->model, currentCommunicationPoint, communicationStepSize, msg,
                   sizeof(msg)) != SM_OK)
        return fail(inst, "fmi2DoStep", msg);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_INSTANCE(c, "fmi2GetRealStatus");
    CHECK_PTR(value, "fmi2GetRealStatus");
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->model.time;
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetRealStatus for this status kind");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK_INSTANCE(c, "fmi2GetBooleanStatus");
    CHECK_PTR(value, "fmi2GetBooleanStatus");
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetBooleanStatus for this status kind");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
