/*
 * The FMI instance of the ScorpioPlant FMU, written once for FMI 2.0 and FMI 3.0
 * (docs/model.md, "FMI layer"): allocation, logging, the state machine (which call is
 * allowed in which state) with the error state, variables by value reference, DoStep
 * and FMU states, all on the model core (model.h). fmi2.c and fmi3.c only map their
 * version's function names and C types onto these functions, as Reference-FMUs'
 * per-version files do onto its shared cosimulation.c; batch.c steps these instances.
 *
 * Every function returns SM_OK or SM_ERROR (the fmi2Status / fmi3Status codes 0 and 3).
 * A function that returns SM_ERROR for a valid instance has logged why, through the
 * importer's logger, and put the instance in the error state, as both standards say
 * of a call that returns fmiError ("the simulation cannot be continued"): from there
 * only the calls of SC_IN_ERROR are accepted, and sc_set_state (a saved FMU state
 * restored) or sc_reset leave it.
 */
#ifndef SCORPIO_INSTANCE_H
#define SCORPIO_INSTANCE_H

#include <stddef.h>

#include "model.h"

/* The states of a co-simulation instance (bit flags, so that a set of them is a mask). */
typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT = 1 << 1,        /* initialization mode */
    ST_STEP = 1 << 2,        /* FMI 2 stepComplete, FMI 3 Step Mode */
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4
} ScState;

#define ST_ANY (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)

/* Where each call is allowed: the co-simulation state table of FMI 2.0 (section 4.2.4)
 * and the state machine of FMI 3.0, for the calls this FMU supports. Two deliberate
 * extensions, kept from before the shared layer: getters work in the instantiated
 * state too (the start values, and the outputs of the initial state computed on a
 * copy), and fmi3Set* is refused in the terminated state (FMI 3 allows it; nothing is
 * simulated afterwards). In the error state: getters, FMU states, reset, free, debug logging. */
#define SC_IN_ERROR ST_ERROR
#define SC_ALLOW_GET (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | SC_IN_ERROR)
#define SC_ALLOW_SET (ST_INSTANTIATED | ST_INIT | ST_STEP)
#define SC_ALLOW_STATE ST_ANY  /* get, set, free, serialize FMU states; reset */
#define SC_ALLOW_STATUS (ST_STEP | ST_TERMINATED)  /* fmi2Get*Status */

typedef struct ScInstance ScInstance;

/* What differs between the two versions, besides the C types: a glue file defines one. */
typedef struct {
    const char *token;       /* "GUID" / "instantiation token" (in messages) */
    const char *set_state;   /* "fmi2SetFMUstate" / "fmi3SetFMUState" */
    const char *reset;       /* "fmi2Reset" / "fmi3Reset" */
    int time_is_vr0;         /* FMI 3: value reference 0 is `time` */
    /* Hand one formatted message to the importer's logger (inst->logger, inst->env). */
    void (*log)(const ScInstance *inst, int status, const char *category, const char *msg);
} ScApi;

struct ScInstance {
    SmModel model;
    const ScApi *api;
    void (*logger)(void);    /* the importer's callback, cast back by api->log */
    void *env;               /* componentEnvironment / instanceEnvironment */
    int logging;             /* debug logging on (messages of status OK) */
    ScState state;
    char name[128];
};

/* The element type of a getter's or setter's value array. */
typedef enum {
    SC_FLOAT64,   /* fmi2Real, fmi3Float64: Real variables */
    SC_INT32,     /* fmi2Integer, fmi3Int32: Integer variables */
    SC_BOOL_INT,  /* fmi2Boolean (int): Boolean variables */
    SC_BOOL_C     /* fmi3Boolean (C99 bool): Boolean variables */
} ScArray;

/* Log through the importer's logger; status OK only with debug logging on. */
void sc_log(const ScInstance *inst, int status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Log "fn: message" as an error and put the instance in the error state; SM_ERROR.
 * With inst NULL nothing can be logged: SM_ERROR only. */
int sc_fail(ScInstance *inst, const char *fn, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Log "fn: message" as an error without changing the state (the batch step's refusals). */
void sc_log_error(const ScInstance *inst, const char *fn, const char *msg);

/* SM_OK if the instance's state is in `allowed`; else why not into why[n], SM_ERROR. */
int sc_state_allows(const ScInstance *inst, unsigned allowed, char *why, size_t n);

/* A call this FMU does not support: logged, error state; SM_ERROR. */
int sc_unsupported(ScInstance *inst, const char *fn, const char *why);

/* A new instance in the instantiated state, at its start values; NULL (the reason
 * logged through the logger) for an empty name, a token that is not this binary's, no
 * memory, or a non-NULL `refusal` (a feature the importer asked for that this FMU
 * lacks, e.g. model exchange). */
ScInstance *sc_instantiate(const ScApi *api, const char *fn, const char *name,
                           const char *token, void (*logger)(void), void *env, int logging,
                           const char *refusal);
void sc_free(ScInstance *inst);

int sc_set_debug_logging(ScInstance *inst, const char *fn, int on, size_t n_categories,
                         const void *categories);

/* The start time of the experiment, s (fmi2SetupExperiment, fmi3EnterInitializationMode). */
int sc_setup(ScInstance *inst, const char *fn, double start_time);
int sc_enter_init(ScInstance *inst, const char *fn);
/* Initialize the model (sm_initialize: every parameter checked) and enter step mode. */
int sc_exit_init(ScInstance *inst, const char *fn);
int sc_terminate(ScInstance *inst, const char *fn);
/* Every variable back to its start value, the instantiated state (also from error). */
int sc_reset(ScInstance *inst, const char *fn);

/* Read nvr variables into values[] (element type `kind`; nvalues must equal nvr). */
int sc_get(ScInstance *inst, const char *fn, ScArray kind, const unsigned vr[], size_t nvr,
           void *values, size_t nvalues);
/* Assign nvr variables from values[]; each value checked (sm_set) before it is stored. */
int sc_set(ScInstance *inst, const char *fn, ScArray kind, const unsigned vr[], size_t nvr,
           const void *values, size_t nvalues);

/* One communication step from t over h s (sm_do_step); *end_time: the model's time after
 * it (the step's end, or t when it failed), if end_time is not NULL. */
int sc_do_step(ScInstance *inst, const char *fn, double t, double h, double *end_time);
/* The model's time, s (fmi2GetRealStatus(fmi2LastSuccessfulTime)). */
int sc_time(ScInstance *inst, const char *fn, double *t);

/* FMU states: a copy of the plain-data SmModel; serialized, its bytes. */
int sc_get_state(ScInstance *inst, const char *fn, void **state);
/* Restore a state; from the error state back to step mode (or instantiated, if the state
 * was saved before initialization), from instantiated / initialization mode to step mode
 * if the state was initialized. */
int sc_set_state(ScInstance *inst, const char *fn, const void *state);
int sc_free_state(ScInstance *inst, const char *fn, void **state);
int sc_state_size(ScInstance *inst, const char *fn, const void *state, size_t *size);
int sc_serialize(ScInstance *inst, const char *fn, const void *state, void *bytes,
                 size_t size);
int sc_deserialize(ScInstance *inst, const char *fn, const void *bytes, size_t size,
                   void **state);

#endif
