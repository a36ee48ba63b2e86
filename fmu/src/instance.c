/*
 * The FMI instance layer shared by FMI 2.0 and FMI 3.0 (instance.h). Errors never crash
 * and never change the model: a rejected value is not stored, a failed step leaves the
 * state at the last communication point; the instance then is in the error state.
 */
#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ logging */

static void vlog(const ScInstance *inst, int status, const char *fmt, va_list ap) {
    if (!inst || !inst->logger) return;
    if (status == SM_OK && !inst->logging) return;
    char buf[512];
    vsnprintf(buf, sizeof(buf), fmt, ap);
    inst->api->log(inst, status, status == SM_OK ? "logAll" : "logStatusError", buf);
}

void sc_log(const ScInstance *inst, int status, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, status, fmt, ap);
    va_end(ap);
}

void sc_log_error(const ScInstance *inst, const char *fn, const char *msg) {
    sc_log(inst, SM_ERROR, "%s: %s", fn, msg);
}

int sc_fail(ScInstance *inst, const char *fn, const char *fmt, ...) {
    if (!inst) return SM_ERROR;
    char msg[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof(msg), fmt, ap);
    va_end(ap);
    sc_log_error(inst, fn, msg);
    inst->state = ST_ERROR;
    return SM_ERROR;
}

/* ------------------------------------------------------------------ state machine */

static const char *state_name(ScState s) {
    switch (s) {
    case ST_INSTANTIATED: return "the instantiated state";
    case ST_INIT: return "initialization mode";
    case ST_STEP: return "step mode";
    case ST_TERMINATED: return "the terminated state";
    default: return "the error state";
    }
}

int sc_state_allows(const ScInstance *inst, unsigned allowed, char *why, size_t n) {
    if (inst->state & allowed) return SM_OK;
    if (inst->state == ST_ERROR) {
        snprintf(why, n, "not allowed in the error state (a call returned an error: %s "
                 "restores a saved FMU state, %s starts over)", inst->api->set_state,
                 inst->api->reset);
        return SM_ERROR;
    }
    const char *only = allowed == ST_STEP ? " (only in step mode, after the end of "
                                            "initialization)"
        : allowed == ST_INSTANTIATED ? " (only after instantiation or a reset)"
        : allowed == ST_INIT ? " (only in initialization mode)" : "";
    snprintf(why, n, "not allowed in %s%s", state_name(inst->state), only);
    return SM_ERROR;
}

/* Begin a call: the instance exists and its state allows the call. */
static int begin(ScInstance *inst, const char *fn, unsigned allowed) {
    if (!inst) return SM_ERROR;
    char why[256];
    if (sc_state_allows(inst, allowed, why, sizeof(why)) != SM_OK)
        return sc_fail(inst, fn, "%s", why);
    return SM_OK;
}

#define BEGIN(inst, fn, allowed) \
    do { if (begin((inst), (fn), (allowed)) != SM_OK) return SM_ERROR; } while (0)

#define NOT_NULL(inst, fn, p) \
    do { if (!(p)) return sc_fail((inst), (fn), "argument '%s' is NULL", #p); } while (0)

int sc_unsupported(ScInstance *inst, const char *fn, const char *why) {
    return sc_fail(inst, fn, "not supported by this FMU (%s)", why);
}

/* ------------------------------------------------------------------ life cycle */

ScInstance *sc_instantiate(const ScApi *api, const char *fn, const char *name,
                           const char *token, void (*logger)(void), void *env, int logging,
                           const char *refusal) {
    ScInstance tmp;
    memset(&tmp, 0, sizeof(tmp));
    tmp.api = api;
    tmp.logger = logger;
    tmp.env = env;
    snprintf(tmp.name, sizeof(tmp.name), "%s", name ? name : "ScorpioPlant");
    if (!name || !name[0]) {
        sc_log_error(&tmp, fn, "empty instance name");
        return NULL;
    }
    if (!token || strcmp(token, SM_TOKEN) != 0) {
        sc_log(&tmp, SM_ERROR, "%s: %s %s does not match this binary's %s", fn,
               api->token, token ? token : "(null)", SM_TOKEN);
        return NULL;
    }
    if (refusal) {
        sc_log_error(&tmp, fn, refusal);
        return NULL;
    }
    /* calloc/free of the C library: the callbacks are optional in practice (fmpy
     * passes them), and the FMU state copies use the same allocator */
    ScInstance *inst = (ScInstance *)calloc(1, sizeof(ScInstance));
    if (!inst) {
        sc_log_error(&tmp, fn, "out of memory");
        return NULL;
    }
    *inst = tmp;
    inst->logging = logging;
    inst->state = ST_INSTANTIATED;
    sm_reset(&inst->model);
    return inst;
}

void sc_free(ScInstance *inst) { free(inst); }

int sc_set_debug_logging(ScInstance *inst, const char *fn, int on, size_t n_categories,
                         const void *categories) {
    BEGIN(inst, fn, ST_ANY);
    if (n_categories > 0) NOT_NULL(inst, fn, categories);
    inst->logging = on;
    return SM_OK;
}

int sc_setup(ScInstance *inst, const char *fn, double start_time) {
    BEGIN(inst, fn, ST_INSTANTIATED);
    if (!isfinite(start_time)) return sc_fail(inst, fn, "start time %g is not finite",
                                              start_time);
    inst->model.time = start_time;
    return SM_OK;
}

int sc_enter_init(ScInstance *inst, const char *fn) {
    BEGIN(inst, fn, ST_INSTANTIATED);
    inst->state = ST_INIT;
    return SM_OK;
}

int sc_exit_init(ScInstance *inst, const char *fn) {
    BEGIN(inst, fn, ST_INIT);
    char msg[256];
    if (sm_initialize(&inst->model, inst->model.time, msg, sizeof(msg)) != SM_OK)
        return sc_fail(inst, fn, "%s", msg);
    inst->state = ST_STEP;
    return SM_OK;
}

int sc_terminate(ScInstance *inst, const char *fn) {
    BEGIN(inst, fn, ST_STEP);
    inst->state = ST_TERMINATED;
    return SM_OK;
}

int sc_reset(ScInstance *inst, const char *fn) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    sm_reset(&inst->model);
    inst->state = ST_INSTANTIATED;
    return SM_OK;
}

/* ------------------------------------------------------------------ variables */

static char type_of(ScArray kind) {
    return kind == SC_FLOAT64 ? 'R' : kind == SC_INT32 ? 'I' : 'B';
}

/* Outputs read before the end of initialization are those of the initial state,
 * computed on a copy so that reading never draws from the noise generator. */
static const SmModel *readable(const ScInstance *inst, SmModel *scratch) {
    if (inst->model.initialized) return &inst->model;
    char msg[256];
    *scratch = inst->model;
    if (sm_initialize(scratch, scratch->time, msg, sizeof(msg)) != SM_OK) return &inst->model;
    return scratch;
}

/* The arguments of a getter or setter: arrays present, one value per reference. */
static int check_arrays(ScInstance *inst, const char *fn, const unsigned vr[], size_t nvr,
                        const void *values, size_t nvalues) {
    NOT_NULL(inst, fn, vr);
    NOT_NULL(inst, fn, values);
    if (nvalues != nvr)
        return sc_fail(inst, fn, "nValues %zu != number of value references %zu (all "
                       "variables are scalars)", nvalues, nvr);
    return SM_OK;
}

/* A value reference of a variable of the array's type (time excluded). */
static int check_variable(ScInstance *inst, const char *fn, unsigned vr, ScArray kind) {
    if (vr < 1 || vr > SM_NVARS) return sc_fail(inst, fn, "unknown value reference %u", vr);
    if (SM_VARS[vr].type != type_of(kind))
        return sc_fail(inst, fn, "%s is not of this type", SM_VARS[vr].name);
    return SM_OK;
}

int sc_get(ScInstance *inst, const char *fn, ScArray kind, const unsigned vr[], size_t nvr,
           void *values, size_t nvalues) {
    BEGIN(inst, fn, SC_ALLOW_GET);
    if (nvr == 0) return SM_OK;
    if (check_arrays(inst, fn, vr, nvr, values, nvalues) != SM_OK) return SM_ERROR;
    SmModel scratch;
    const SmModel *m = readable(inst, &scratch);
    for (size_t k = 0; k < nvr; k++) {
        double x;
        if (vr[k] == 0 && inst->api->time_is_vr0 && kind == SC_FLOAT64) {
            x = m->time;
        } else {
            if (check_variable(inst, fn, vr[k], kind) != SM_OK) return SM_ERROR;
            x = m->v[vr[k]];
        }
        switch (kind) {
        case SC_FLOAT64: ((double *)values)[k] = x; break;
        case SC_INT32: ((int32_t *)values)[k] = (int32_t)x; break;
        case SC_BOOL_INT: ((int *)values)[k] = x != 0.0; break;
        case SC_BOOL_C: ((bool *)values)[k] = x != 0.0; break;
        }
    }
    return SM_OK;
}

int sc_set(ScInstance *inst, const char *fn, ScArray kind, const unsigned vr[], size_t nvr,
           const void *values, size_t nvalues) {
    BEGIN(inst, fn, SC_ALLOW_SET);
    if (nvr == 0) return SM_OK;
    if (check_arrays(inst, fn, vr, nvr, values, nvalues) != SM_OK) return SM_ERROR;
    int running = inst->state == ST_STEP;
    char msg[256];
    for (size_t k = 0; k < nvr; k++) {
        if (vr[k] == 0 && inst->api->time_is_vr0)
            return sc_fail(inst, fn, "time (value reference 0) cannot be set");
        if (check_variable(inst, fn, vr[k], kind) != SM_OK) return SM_ERROR;
        double x = 0.0;
        switch (kind) {
        case SC_FLOAT64: x = ((const double *)values)[k]; break;
        case SC_INT32: x = (double)((const int32_t *)values)[k]; break;
        case SC_BOOL_INT: x = ((const int *)values)[k] ? 1.0 : 0.0; break;
        case SC_BOOL_C: x = ((const bool *)values)[k] ? 1.0 : 0.0; break;
        }
        if (sm_set(&inst->model, vr[k], x, running, msg, sizeof(msg)) != SM_OK)
            return sc_fail(inst, fn, "%s", msg);
    }
    return SM_OK;
}

/* ------------------------------------------------------------------ step */

int sc_do_step(ScInstance *inst, const char *fn, double t, double h, double *end_time) {
    BEGIN(inst, fn, ST_STEP);
    char msg[256];
    int st = sm_do_step(&inst->model, t, h, msg, sizeof(msg));
    if (end_time) *end_time = inst->model.time;
    if (st != SM_OK) return sc_fail(inst, fn, "%s", msg);
    return SM_OK;
}

int sc_time(ScInstance *inst, const char *fn, double *t) {
    BEGIN(inst, fn, SC_ALLOW_STATUS);
    NOT_NULL(inst, fn, t);
    *t = inst->model.time;
    return SM_OK;
}

/* ------------------------------------------------------------------ FMU states */

static int valid_state(const SmModel *s) {
    return s->magic == SM_MAGIC && s->size == sizeof(SmModel);
}

/* *state, or a new copy if it is NULL (the importer's buffer reused, as FMI allows). */
static SmModel *state_buffer(ScInstance *inst, const char *fn, void **state) {
    SmModel *copy = (SmModel *)(*state ? *state : malloc(sizeof(SmModel)));
    if (!copy) sc_fail(inst, fn, "out of memory");
    return copy;
}

int sc_get_state(ScInstance *inst, const char *fn, void **state) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    NOT_NULL(inst, fn, state);
    SmModel *copy = state_buffer(inst, fn, state);
    if (!copy) return SM_ERROR;
    *copy = inst->model;
    *state = copy;
    return SM_OK;
}

int sc_set_state(ScInstance *inst, const char *fn, const void *state) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    NOT_NULL(inst, fn, state);
    const SmModel *s = (const SmModel *)state;
    if (!valid_state(s)) return sc_fail(inst, fn, "not a ScorpioPlant FMU state");
    inst->model = *s;
    if (inst->state == ST_ERROR)
        inst->state = inst->model.initialized ? ST_STEP : ST_INSTANTIATED;
    else if (inst->model.initialized && (inst->state & (ST_INSTANTIATED | ST_INIT)))
        inst->state = ST_STEP;
    return SM_OK;
}

int sc_free_state(ScInstance *inst, const char *fn, void **state) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    NOT_NULL(inst, fn, state);
    free(*state);
    *state = NULL;
    return SM_OK;
}

int sc_state_size(ScInstance *inst, const char *fn, const void *state, size_t *size) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    NOT_NULL(inst, fn, state);
    NOT_NULL(inst, fn, size);
    *size = sizeof(SmModel);
    return SM_OK;
}

int sc_serialize(ScInstance *inst, const char *fn, const void *state, void *bytes,
                 size_t size) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    NOT_NULL(inst, fn, state);
    NOT_NULL(inst, fn, bytes);
    if (size < sizeof(SmModel)) return sc_fail(inst, fn, "buffer smaller than the state size");
    memcpy(bytes, state, sizeof(SmModel));
    return SM_OK;
}

int sc_deserialize(ScInstance *inst, const char *fn, const void *bytes, size_t size,
                   void **state) {
    BEGIN(inst, fn, SC_ALLOW_STATE);
    NOT_NULL(inst, fn, bytes);
    NOT_NULL(inst, fn, state);
    if (size != sizeof(SmModel))
        return sc_fail(inst, fn, "serialized state has the wrong size");
    SmModel tmp;
    memcpy(&tmp, bytes, sizeof(SmModel));
    if (!valid_state(&tmp)) return sc_fail(inst, fn, "not a ScorpioPlant FMU state");
    SmModel *copy = state_buffer(inst, fn, state);
    if (!copy) return SM_ERROR;
    *copy = tmp;
    *state = copy;
    return SM_OK;
}
