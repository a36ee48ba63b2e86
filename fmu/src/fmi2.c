/*
 * FMI 2.0 co-simulation: the names and C types of fmi2Functions.h mapped onto the
 * shared instance layer (instance.h), which holds the state machine, the error state,
 * the variables, the step and the FMU states.
 *
 * Every function fmi2Functions.h declares is exported; the model-exchange ones and the
 * optional co-simulation ones this FMU does not support log a message and return
 * fmi2Error (the instance then is in the error state, as after any fmi2Error).
 */
#include <stdio.h>

#include "fmi2Functions.h"
#include "instance.h"

/* The shared layer stores fmi2Integer and fmi2Boolean as int32_t and int. */
typedef char fmi2_integer_is_int32[sizeof(fmi2Integer) == 4 ? 1 : -1];
typedef char fmi2_boolean_is_int[sizeof(fmi2Boolean) == sizeof(int) ? 1 : -1];

#define I(c) ((ScInstance *)(c))
#define ST(x) ((fmi2Status)(x))

/* The importer's logger with the message as its format string, '%' doubled and no
 * variadic arguments: printf-style loggers print it verbatim, and loggers that cannot
 * read variadic arguments (ctypes callbacks without a formatting proxy) still get it. */
static void log_fmi2(const ScInstance *inst, int status, const char *category, const char *msg) {
    char out[1024];
    size_t j = 0;
    for (size_t k = 0; msg[k] && j + 2 < sizeof(out); k++) {
        if (msg[k] == '%') out[j++] = '%';
        out[j++] = msg[k];
    }
    out[j] = '\0';
    fmi2CallbackLogger logger = (fmi2CallbackLogger)inst->logger;
    logger((fmi2ComponentEnvironment)inst->env, inst->name, (fmi2Status)status, category, out);
}

static const ScApi API = {"GUID", "fmi2SetFMUstate", "fmi2Reset", 0, log_fmi2};

#define UNSUPPORTED(c, fn) \
    ST(sc_unsupported(I(c), fn, "co-simulation only, no directional derivatives"))

/* ------------------------------------------------------------------ common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    return ST(sc_set_debug_logging(I(c), "fmi2SetDebugLogging", loggingOn != fmi2False,
                                   nCategories, categories));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    return sc_instantiate(&API, "fmi2Instantiate", instanceName, fmuGUID,
                          (void (*)(void))functions->logger, functions->componentEnvironment,
                          loggingOn != fmi2False,
                          fmuType == fmi2CoSimulation ? NULL
                                                      : "only co-simulation is supported");
}

void fmi2FreeInstance(fmi2Component c) { sc_free(I(c)); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    return ST(sc_setup(I(c), "fmi2SetupExperiment", startTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return ST(sc_enter_init(I(c), "fmi2EnterInitializationMode"));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return ST(sc_exit_init(I(c), "fmi2ExitInitializationMode"));
}

fmi2Status fmi2Terminate(fmi2Component c) { return ST(sc_terminate(I(c), "fmi2Terminate")); }

fmi2Status fmi2Reset(fmi2Component c) { return ST(sc_reset(I(c), "fmi2Reset")); }

/* ------------------------------------------------------------------ get / set */

#define GETTER(fn, ctype, kind) \
    fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                  ctype value[]) { \
        return ST(sc_get(I(c), #fn, kind, vr, nvr, value, nvr)); \
    }
#define SETTER(fn, ctype, kind) \
    fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                  const ctype value[]) { \
        return ST(sc_set(I(c), #fn, kind, vr, nvr, value, nvr)); \
    }

GETTER(fmi2GetReal, fmi2Real, SC_FLOAT64)
GETTER(fmi2GetInteger, fmi2Integer, SC_INT32)
GETTER(fmi2GetBoolean, fmi2Boolean, SC_BOOL_INT)
SETTER(fmi2SetReal, fmi2Real, SC_FLOAT64)
SETTER(fmi2SetInteger, fmi2Integer, SC_INT32)
SETTER(fmi2SetBoolean, fmi2Boolean, SC_BOOL_INT)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)vr; (void)value;
    if (nvr == 0) return fmi2OK;
    return ST(sc_fail(I(c), "fmi2GetString", "this FMU has no String variables"));
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)vr; (void)value;
    if (nvr == 0) return fmi2OK;
    return ST(sc_fail(I(c), "fmi2SetString", "this FMU has no String variables"));
}

/* ------------------------------------------------------------------ FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return ST(sc_get_state(I(c), "fmi2GetFMUstate", FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    return ST(sc_set_state(I(c), "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return ST(sc_free_state(I(c), "fmi2FreeFMUstate", FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    return ST(sc_state_size(I(c), "fmi2SerializedFMUstateSize", FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    return ST(sc_serialize(I(c), "fmi2SerializeFMUstate", FMUstate, serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    return ST(sc_deserialize(I(c), "fmi2DeSerializeFMUstate", serializedState, size,
                             FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown; (void)nUnknown; (void)vKnown; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return UNSUPPORTED(c, "fmi2GetDirectionalDerivative");
}

/* ------------------------------------------------------------------ model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) { return UNSUPPORTED(c, "fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)info;
    return UNSUPPORTED(c, "fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return UNSUPPORTED(c, "fmi2EnterContinuousTimeMode");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return UNSUPPORTED(c, "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    (void)time;
    return UNSUPPORTED(c, "fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    (void)x; (void)nx;
    return UNSUPPORTED(c, "fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    (void)derivatives; (void)nx;
    return UNSUPPORTED(c, "fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators; (void)ni;
    return UNSUPPORTED(c, "fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x; (void)nx;
    return UNSUPPORTED(c, "fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    (void)x_nominal; (void)nx;
    return UNSUPPORTED(c, "fmi2GetNominalsOfContinuousStates");
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return UNSUPPORTED(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return UNSUPPORTED(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    return ST(sc_do_step(I(c), "fmi2DoStep", currentCommunicationPoint,
                         communicationStepSize, NULL));
}

fmi2Status fmi2CancelStep(fmi2Component c) { return UNSUPPORTED(c, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return UNSUPPORTED(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s == fmi2LastSuccessfulTime) return ST(sc_time(I(c), "fmi2GetRealStatus", value));
    return UNSUPPORTED(c, "fmi2GetRealStatus for this status kind");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return UNSUPPORTED(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (s == fmi2Terminated) {
        double t;  /* the same state check and NULL check as the time */
        if (sc_time(I(c), "fmi2GetBooleanStatus", value ? &t : NULL) != SM_OK) return fmi2Error;
        *value = fmi2False;
        return fmi2OK;
    }
    return UNSUPPORTED(c, "fmi2GetBooleanStatus for this status kind");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return UNSUPPORTED(c, "fmi2GetStringStatus");
}
