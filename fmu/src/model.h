/*
 * ScorpioPlant model core: the Scorpio robot's planar wheel-pendulum dynamics with
 * decoupled yaw, current-controlled hub-motor drivers and IMU / encoder / compass
 * sensors (docs/model.md).
 *
 * This file and model.c know nothing of FMI: the shared instance layer (instance.c,
 * under the thin fmi2.c and fmi3.c) translates FMI calls into the functions below.
 * Every variable of the FMU is held in one array indexed by its value reference; the
 * table of variables (names, types, causalities, start values, physical ranges) is
 * generated at build time from fmu/variables.toml into scorpio_vars.h (the build
 * directory, never committed).
 */
#ifndef SCORPIO_MODEL_H
#define SCORPIO_MODEL_H

#include <stddef.h>
#include <stdint.h>

#include "scorpio_vars.h"

/* Return codes of the model functions (mapped onto fmi2Status / fmi3Status). */
#define SM_OK 0
#define SM_ERROR 3

/* Continuous states, in this order. */
enum {
    SM_X, SM_V, SM_THETA, SM_OMEGA, SM_YAW, SM_YAW_RATE,
    SM_I_L, SM_I_R, SM_PHI_L, SM_PHI_R,
    SM_NSTATES
};

/* One row of the variable table (generated from fmu/variables.toml). */
typedef struct {
    const char *name;
    char type;        /* 'R' Real, 'I' Integer, 'B' Boolean */
    char causality;   /* 'p' parameter, 'i' input, 'o' output */
    double start;
    /* The physical range, the table's min / min_exclusive / max (SI units): a value is
     * refused if it is below min (at min too with min_exclusive) or above max. */
    char has_min, min_exclusive, has_max;
    double min, max;
} SmVarInfo;

/* The variable table, index = value reference (index 0 unused: `time` in FMI 3). */
extern const SmVarInfo SM_VARS[SM_NVARS + 1];

/* The whole model state: plain data, so that copying it is a complete FMU state. */
typedef struct {
    uint32_t magic;                 /* SM_MAGIC: guards deserialization */
    uint32_t size;                  /* sizeof(SmModel) */
    double v[SM_NVARS + 1];         /* every variable by value reference */
    double s[SM_NSTATES];           /* continuous state */
    double time;                    /* s */
    double bias[2];                 /* gyro bias, pitch and yaw axes, rad/s */
    uint64_t rng[4];                /* xoshiro256** state */
    double gauss_spare;             /* second Box-Muller deviate */
    int32_t has_spare;
    int32_t fallen;                 /* latched */
    int32_t initialized;            /* state set from the parameters */
    int32_t pad;
} SmModel;

#define SM_MAGIC 0x53435031u  /* "SCP1" */

/* Put every variable to its start value; the model is not yet initialized. */
void sm_reset(SmModel *m);

/* Check a value about to be assigned to a variable: finite, and inside its physical
 * range from the table. Returns SM_OK or SM_ERROR with a message in msg. */
int sm_check_value(unsigned vr, double value, char *msg, size_t n);

/* Assign a variable: parameters only before initialization (running = 0), inputs at
 * any time, outputs never. The value is checked first and left unchanged on error. */
int sm_set(SmModel *m, unsigned vr, double value, int running, char *msg, size_t n);

/* Read a variable (outputs as sampled at the last communication point). */
int sm_get(const SmModel *m, unsigned vr, double *value, char *msg, size_t n);

/* Check every parameter and input (used before initialization). */
int sm_check_all(const SmModel *m, char *msg, size_t n);

/* Set the continuous state from the parameters at time t0 and sample the sensors. */
int sm_initialize(SmModel *m, double t0, char *msg, size_t n);

/* Integrate from the model's time t (must equal m->time within 1e-9 relative) over h
 * seconds with equal RK4 sub-steps <= min(1 ms, tau_i), then sample the sensors. */
int sm_do_step(SmModel *m, double t, double h, char *msg, size_t n);

/* The derivatives of the continuous state (used by the step and the IMU model). */
void sm_derivatives(const SmModel *m, const double s[SM_NSTATES], double ds[SM_NSTATES]);

#endif
