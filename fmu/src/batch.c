/*
 * scorpio_batch_step (batch.h): N FMI instances stepped by one call.
 *
 * Written once for both FMI versions on the shared instance layer (instance.h): the
 * instances are ScInstance, whichever glue file (fmi2.c or fmi3.c) is linked into the
 * library. Per instance it does what fmi2SetReal + fmi2DoStep + fmi2GetReal (or their
 * FMI 3 counterparts) do, through the same model functions in the same order, so its
 * results are bit for bit those of the separate calls.
 */
#include <math.h>
#include <stdio.h>

#include "batch.h"
#include "instance.h"

static const char FN[] = "scorpio_batch_step";

/* An input value as the FMI setters would store it (fmi2SetBoolean stores 0 or 1). */
static double as_stored(unsigned vr, double x) {
    if (SM_VARS[vr].type == 'B') return x != 0.0 ? 1.0 : 0.0;
    return x;
}

/* The arguments shared by every instance; SM_OK or SM_ERROR with a message. */
static int check_arguments(void *const instances[], size_t n, const unsigned in_vr[],
                           size_t n_in, const double inputs[], const unsigned out_vr[],
                           size_t n_out, const double outputs[], char *msg, size_t len) {
    if (n > 0 && !instances) {
        snprintf(msg, len, "argument 'instances' is NULL");
        return SM_ERROR;
    }
    if (n_in > 0 && (!in_vr || (n > 0 && !inputs))) {
        snprintf(msg, len, "argument 'in_vr' or 'inputs' is NULL");
        return SM_ERROR;
    }
    if (n_out > 0 && (!out_vr || (n > 0 && !outputs))) {
        snprintf(msg, len, "argument 'out_vr' or 'outputs' is NULL");
        return SM_ERROR;
    }
    for (size_t j = 0; j < n_in; j++) {
        unsigned vr = in_vr[j];
        if (vr < 1 || vr > SM_NVARS) {
            snprintf(msg, len, "in_vr[%zu]: unknown value reference %u", j, vr);
            return SM_ERROR;
        }
        if (SM_VARS[vr].causality != 'i' || SM_VARS[vr].type == 'I') {
            /* parameters are fixed in step mode; the table has no Integer input, whose
             * double value would need a rounding rule */
            snprintf(msg, len, "in_vr[%zu]: %s is not a Real or Boolean input", j,
                     SM_VARS[vr].name);
            return SM_ERROR;
        }
    }
    for (size_t j = 0; j < n_out; j++) {
        if (out_vr[j] < 1 || out_vr[j] > SM_NVARS) {
            snprintf(msg, len, "out_vr[%zu]: unknown value reference %u", j, out_vr[j]);
            return SM_ERROR;
        }
    }
    return SM_OK;
}

/* One instance's step: inputs, sm_do_step, outputs. On error the inputs already set are
 * put back (in reverse, so a repeated value reference ends at its old value) and the
 * model is at its last communication point, as sm_do_step leaves it. */
static int step_one(SmModel *m, double t, double h, const unsigned in_vr[], size_t n_in,
                    const double x[], const unsigned out_vr[], size_t n_out, double y[],
                    char *msg, size_t len) {
    double old[SM_NVARS];
    size_t set = 0;
    int st = SM_OK;
    for (; set < n_in; set++) {
        unsigned vr = in_vr[set];
        old[set] = m->v[vr];
        if (sm_set(m, vr, as_stored(vr, x[set]), 1, msg, len) != SM_OK) {
            st = SM_ERROR;
            break;
        }
    }
    if (st == SM_OK) st = sm_do_step(m, t, h, msg, len);
    if (st != SM_OK) {
        while (set-- > 0) m->v[in_vr[set]] = old[set];
        return SM_ERROR;
    }
    for (size_t j = 0; j < n_out; j++) sm_get(m, out_vr[j], &y[j], msg, len);
    return SM_OK;
}

int scorpio_batch_step(void *const instances[], size_t n, double t, double h,
                       const unsigned in_vr[], size_t n_in, const double inputs[],
                       const unsigned out_vr[], size_t n_out, double outputs[],
                       const int8_t active[], int status[]) {
    char msg[256], line[320];
    if (n > 0 && !status) return SCORPIO_BATCH_ERROR;  /* nowhere to report */
    if (n_in > SM_NVARS) {
        /* a longer list repeats a value reference; refusing it bounds step_one's buffer */
        snprintf(msg, sizeof(msg), "n_in = %zu exceeds the number of variables %d", n_in,
                 SM_NVARS);
    } else if (check_arguments(instances, n, in_vr, n_in, inputs, out_vr, n_out, outputs,
                               msg, sizeof(msg)) == SM_OK) {
        msg[0] = '\0';
    }
    if (msg[0]) {
        for (size_t k = 0; k < n; k++) {
            status[k] = SCORPIO_BATCH_ERROR;
            if (instances && instances[k]) sc_log_error(instances[k], FN, msg);
        }
        return SCORPIO_BATCH_ERROR;
    }
    int worst = SCORPIO_BATCH_OK;
    for (size_t k = 0; k < n; k++) {
        if (active && !active[k]) {
            status[k] = SCORPIO_BATCH_SKIPPED;
            continue;
        }
        status[k] = SCORPIO_BATCH_ERROR;
        ScInstance *inst = (ScInstance *)instances[k];
        if (!inst || sc_state_allows(inst, ST_STEP, msg, sizeof(msg)) != SM_OK) {
            /* refused as fmi2DoStep / fmi3DoStep outside step mode would be, but the
             * instance keeps its state: the call is not an FMI call, and one instance's
             * refusal says nothing about its model */
            if (inst) {
                snprintf(line, sizeof(line), "instance %zu: %s", k, msg);
                sc_log_error(inst, FN, line);
            }
            worst = SCORPIO_BATCH_ERROR;
            continue;
        }
        SmModel *m = &inst->model;
        /* no pointer arithmetic on a NULL array when there are no inputs or outputs */
        const double *x = n_in ? inputs + k * n_in : NULL;
        double *y = n_out ? outputs + k * n_out : NULL;
        if (step_one(m, t, h, in_vr, n_in, x, out_vr, n_out, y, msg, sizeof(msg)) != SM_OK) {
            sc_fail(inst, FN, "instance %zu: %s", k, msg);  /* the FMI error state */
            worst = SCORPIO_BATCH_ERROR;
            continue;
        }
        status[k] = SCORPIO_BATCH_OK;
    }
    return worst;
}
