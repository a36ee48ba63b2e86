/*
 * ScorpioPlant model core (no FMI types here; see model.h).
 *
 * Equations (docs/model.md; the linearization of these is fmu/linear.py):
 *
 *   K_x v' + M L cos(phi) omega' - M L sin(phi) omega^2 = tau/r - b_roll v + F
 *   M L cos(phi) v' + K_theta omega' - M g L sin(phi)   = -tau + F h_F cos(theta)
 *   J_yaw yaw''  = (tau_R - tau_L) D/(2 r) - b_roll D^2/4 yaw'
 *   i' = (i_cmd - i)/tau_i,   tau_side = K_m i_side - b_motor w_rel_side
 *
 * with phi = theta + alpha (alpha: CoG angle of body + payload),
 * K_x = 2m + M + 2 J_W/r^2, K_theta = J_p + M L^2, J_yaw = J_delta + D^2 (m + J_W/r^2)/2,
 * w_rel_side = v_side/r - omega, v_L = v - D/2 yaw', v_R = v + D/2 yaw'.
 */
#include "model.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

const SmVarInfo SM_VARS[SM_NVARS + 1] = SM_VAR_TABLE;

#define PI 3.14159265358979323846
#define V(name) (m->v[SM_VR_##name])

/* ------------------------------------------------------------------ random numbers */
/* splitmix64 seeds xoshiro256** (Blackman & Vigna); Box-Muller turns uniforms into
 * standard normal deviates. All of it is plain data in SmModel, so an FMU state
 * restores the noise sequence too. */

static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t xoshiro_next(uint64_t s[4]) {
    const uint64_t result = rotl(s[1] * 5, 7) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

static void rng_seed(SmModel *m, int64_t seed) {
    uint64_t x = (uint64_t)seed;
    for (int k = 0; k < 4; k++) m->rng[k] = splitmix64(&x);
    m->has_spare = 0;
    m->gauss_spare = 0.0;
}

/* uniform in (0, 1], 53 bits */
static double rng_uniform(SmModel *m) {
    return ((double)(xoshiro_next(m->rng) >> 11) + 1.0) * (1.0 / 9007199254740992.0);
}

static double rng_gauss(SmModel *m) {
    if (m->has_spare) {
        m->has_spare = 0;
        return m->gauss_spare;
    }
    double u1 = rng_uniform(m), u2 = rng_uniform(m);
    double rad = sqrt(-2.0 * log(u1));
    m->gauss_spare = rad * sin(2.0 * PI * u2);
    m->has_spare = 1;
    return rad * cos(2.0 * PI * u2);
}

/* ------------------------------------------------------------------ parameters */

int sm_check_value(unsigned vr, double x, char *msg, size_t n) {
    if (vr < 1 || vr > SM_NVARS) {
        snprintf(msg, n, "unknown value reference %u", vr);
        return SM_ERROR;
    }
    const SmVarInfo *info = &SM_VARS[vr];
    if (!isfinite(x)) {
        snprintf(msg, n, "%s: non-finite value %g rejected", info->name, x);
        return SM_ERROR;
    }
    /* the ranges are the table's (generated into SM_VAR_TABLE), the same that
     * scorpio.fmu.variables.Variable.range_error checks in Python, with the same words */
    if (info->has_min && (info->min_exclusive ? !(x > info->min) : !(x >= info->min))) {
        snprintf(msg, n, "%s = %g is not physical: must be %s %g", info->name, x,
                 info->min_exclusive ? ">" : ">=", info->min);
        return SM_ERROR;
    }
    if (info->has_max && !(x <= info->max)) {
        snprintf(msg, n, "%s = %g is not physical: must be <= %g", info->name, x, info->max);
        return SM_ERROR;
    }
    return SM_OK;
}

void sm_reset(SmModel *m) {
    memset(m, 0, sizeof(*m));
    m->magic = SM_MAGIC;
    m->size = (uint32_t)sizeof(*m);
    for (unsigned vr = 1; vr <= SM_NVARS; vr++) m->v[vr] = SM_VARS[vr].start;
}

int sm_check_all(const SmModel *m, char *msg, size_t n) {
    for (unsigned vr = 1; vr <= SM_NVARS; vr++) {
        if (SM_VARS[vr].causality == 'o') continue;
        if (sm_check_value(vr, m->v[vr], msg, n) != SM_OK) return SM_ERROR;
    }
    return SM_OK;
}

int sm_set(SmModel *m, unsigned vr, double value, int running, char *msg, size_t n) {
    if (vr < 1 || vr > SM_NVARS) {
        snprintf(msg, n, "unknown value reference %u", vr);
        return SM_ERROR;
    }
    const SmVarInfo *info = &SM_VARS[vr];
    if (info->causality == 'o') {
        snprintf(msg, n, "%s is an output and cannot be set", info->name);
        return SM_ERROR;
    }
    if (info->causality == 'p' && running) {
        snprintf(msg, n, "%s is a fixed parameter: it can only be set before initialization",
                 info->name);
        return SM_ERROR;
    }
    if (sm_check_value(vr, value, msg, n) != SM_OK) return SM_ERROR;
    m->v[vr] = value;
    return SM_OK;
}

int sm_get(const SmModel *m, unsigned vr, double *value, char *msg, size_t n) {
    if (vr < 1 || vr > SM_NVARS) {
        snprintf(msg, n, "unknown value reference %u", vr);
        return SM_ERROR;
    }
    *value = m->v[vr];
    return SM_OK;
}

/* ------------------------------------------------------------------ dynamics */

/* Body with payload, as fmu/linear.py body_properties: total mass, CoG distance, pitch
 * inertia about the combined CoG (parallel axes) and CoG angle alpha = atan2(c_x, c_z). */
typedef struct { double M, L, J, alpha; } Body;

static Body body_of(const SmModel *m) {
    double M0 = V(M), L0 = V(L), J0 = V(J_p);
    double mp = V(payload_mass), px = V(payload_x), pz = V(payload_z);
    double Mt = M0 + mp;
    double cx = mp * px / Mt;
    double cz = (M0 * L0 + mp * pz) / Mt;
    Body b;
    b.M = Mt;
    b.L = hypot(cx, cz);
    b.J = J0 + M0 * (cx * cx + (L0 - cz) * (L0 - cz))
        + mp * ((px - cx) * (px - cx) + (pz - cz) * (pz - cz));
    b.alpha = atan2(cx, cz);
    return b;
}

/* What the equations of motion need that depends on the parameters and the inputs only
 * (the body with its payload, the mass-matrix terms): constant over a communication step,
 * so computed once per step instead of in each of its 4 x (sub-steps) derivative
 * evaluations and the sampling (hypot and atan2 were a sixth of the model's time). Each
 * term is the same expression, evaluated in the same order, as it was inline, so the
 * results are bit-identical. */
typedef struct {
    Body b;
    double Kx, Kth, Jyaw, ML, c_yaw;
} StepConsts;

static StepConsts step_consts(const SmModel *m) {
    StepConsts c;
    double r = V(r), D = V(D), JW = V(J_W), mw = V(m);
    c.b = body_of(m);
    c.Kx = 2.0 * mw + c.b.M + 2.0 * JW / (r * r);
    c.Kth = c.b.J + c.b.M * c.b.L * c.b.L;
    c.Jyaw = V(J_delta) + D * D * (mw + JW / (r * r)) / 2.0;
    c.ML = c.b.M * c.b.L;
    c.c_yaw = V(b_roll) * D * D / 4.0;
    return c;
}

/* The feasible current of one driver: the set-point clamped to +-I_max, then to the
 * range where the terminal voltage |r_a i + K_e w_rel| stays within U_bus (the voltage
 * limit wins when both cannot hold, as a real bridge saturates). */
static double feasible_current(const SmModel *m, double i, double w_rel) {
    double imax = V(I_max);
    if (i > imax) i = imax;
    if (i < -imax) i = -imax;
    double lo = (-V(U_bus) - V(K_e) * w_rel) / V(r_a);
    double hi = (V(U_bus) - V(K_e) * w_rel) / V(r_a);
    if (i > hi) i = hi;
    if (i < lo) i = lo;
    return i;
}

static int frozen(const SmModel *m) { return m->fallen || V(support) != 0.0; }

/* Wheel speeds relative to the body (rad/s), left and right. */
static void wheel_rel(const SmModel *m, const double s[SM_NSTATES], double *wl, double *wr) {
    double half = 0.5 * V(D) * s[SM_YAW_RATE];
    *wl = (s[SM_V] - half) / V(r) - s[SM_OMEGA];
    *wr = (s[SM_V] + half) / V(r) - s[SM_OMEGA];
}

static void derivatives(const SmModel *m, const StepConsts *k, const double s[SM_NSTATES],
                        double ds[SM_NSTATES]) {
    double wl, wr;
    wheel_rel(m, s, &wl, &wr);
    double tau_i = V(tau_i);
    ds[SM_I_L] = (feasible_current(m, V(i_ref_left), wl) - s[SM_I_L]) / tau_i;
    ds[SM_I_R] = (feasible_current(m, V(i_ref_right), wr) - s[SM_I_R]) / tau_i;
    if (frozen(m)) {
        /* body held (support) or lying on its chassis (fallen): only the drivers move */
        ds[SM_X] = ds[SM_V] = ds[SM_THETA] = ds[SM_OMEGA] = 0.0;
        ds[SM_YAW] = ds[SM_YAW_RATE] = ds[SM_PHI_L] = ds[SM_PHI_R] = 0.0;
        return;
    }
    double r = V(r), D = V(D), g = V(g);
    double bm = V(b_motor), br = V(b_roll), F = V(F_push);
    double v = s[SM_V], th = s[SM_THETA], om = s[SM_OMEGA], yr = s[SM_YAW_RATE];
    double phi = th + k->b.alpha;
    double Kx = k->Kx, Kth = k->Kth;
    double tl = V(K_m) * s[SM_I_L] - bm * wl;
    double tr = V(K_m) * s[SM_I_R] - bm * wr;
    double tau = tl + tr;
    double ML = k->ML;
    double c = ML * cos(phi), sn = sin(phi);
    /* the push's moment arm term; without a push it is a signed zero, F * h_F * cos(th)
     * with cos(th) > 0 for |th| < 1.5 rad, so cos is skipped there (same bits) */
    double push = (F == 0.0 && fabs(th) < 1.5) ? F * V(h_F) : F * V(h_F) * cos(th);
    double Qx = tau / r - br * v + F + ML * sn * om * om;
    double Qth = -tau + push + ML * g * sn;
    double det = Kx * Kth - c * c;  /* > 0: J_p > 0 and the wheels' inertia */
    ds[SM_X] = v;
    ds[SM_V] = (Kth * Qx - c * Qth) / det;
    ds[SM_THETA] = om;
    ds[SM_OMEGA] = (Kx * Qth - c * Qx) / det;
    ds[SM_YAW] = yr;
    ds[SM_YAW_RATE] = ((tr - tl) * D / (2.0 * r) - k->c_yaw * yr) / k->Jyaw;
    ds[SM_PHI_L] = wl;
    ds[SM_PHI_R] = wr;
}

void sm_derivatives(const SmModel *m, const double s[SM_NSTATES], double ds[SM_NSTATES]) {
    StepConsts k = step_consts(m);
    derivatives(m, &k, s, ds);
}

/* After each sub-step: the drivers' current cannot leave the voltage-feasible range,
 * the support holds the body at rest, and a fall latches and freezes the body. */
static void constrain(SmModel *m) {
    double *s = m->s;
    if (!frozen(m) && fabs(s[SM_THETA]) >= V(theta_fall)) {
        m->fallen = 1;
        s[SM_THETA] = copysign(V(theta_fall), s[SM_THETA]);
    }
    if (frozen(m)) {
        s[SM_V] = s[SM_OMEGA] = s[SM_YAW_RATE] = 0.0;
    }
    double wl, wr;
    wheel_rel(m, s, &wl, &wr);
    s[SM_I_L] = feasible_current(m, s[SM_I_L], wl);
    s[SM_I_R] = feasible_current(m, s[SM_I_R], wr);
}

static void rk4(SmModel *m, const StepConsts *k, double dt) {
    double k1[SM_NSTATES], k2[SM_NSTATES], k3[SM_NSTATES], k4[SM_NSTATES], y[SM_NSTATES];
    int j;
    derivatives(m, k, m->s, k1);
    for (j = 0; j < SM_NSTATES; j++) y[j] = m->s[j] + 0.5 * dt * k1[j];
    derivatives(m, k, y, k2);
    for (j = 0; j < SM_NSTATES; j++) y[j] = m->s[j] + 0.5 * dt * k2[j];
    derivatives(m, k, y, k3);
    for (j = 0; j < SM_NSTATES; j++) y[j] = m->s[j] + dt * k3[j];
    derivatives(m, k, y, k4);
    for (j = 0; j < SM_NSTATES; j++)
        m->s[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    constrain(m);
}

/* ------------------------------------------------------------------ sensors */

/* 16-bit converter over +-range: round to the LSB, clamp to the code range. */
static double quantize(double x, double range) {
    double lsb = range / 32768.0;
    double q = floor(x / lsb + 0.5);
    if (q > 32767.0) q = 32767.0;
    if (q < -32768.0) q = -32768.0;
    return q * lsb;
}

/* Angle wrapped to (-pi, pi]. */
static double wrap_pi(double a) {
    double w = a - 2.0 * PI * ceil((a - PI) / (2.0 * PI));
    if (w <= -PI) w += 2.0 * PI;
    if (w > PI) w -= 2.0 * PI;
    return w;
}

/* Encoder count of a relative wheel angle; the counter wraps like a 32-bit register. */
static double encoder(double phi, double cpr) {
    double c = floor(phi * cpr / (2.0 * PI));
    double w = fmod(c, 4294967296.0);
    if (w >= 2147483648.0) w -= 4294967296.0;
    if (w < -2147483648.0) w += 4294967296.0;
    return w;
}

/* Sample every output at the current state (truth exactly, sensors with their errors). */
static void sample_outputs(SmModel *m, const StepConsts *k) {
    const double *s = m->s;
    double ds[SM_NSTATES];
    derivatives(m, k, s, ds);
    double wl, wr;
    wheel_rel(m, s, &wl, &wr);
    Body b = k->b;
    V(x) = s[SM_X];
    V(v) = s[SM_V];
    V(theta) = s[SM_THETA];
    V(omega) = s[SM_OMEGA];
    V(yaw) = s[SM_YAW];
    V(yaw_rate) = s[SM_YAW_RATE];
    V(i_left) = s[SM_I_L];
    V(i_right) = s[SM_I_R];
    V(u_left) = V(r_a) * s[SM_I_L] + V(K_e) * wl;
    V(u_right) = V(r_a) * s[SM_I_R] + V(K_e) * wr;
    V(theta_eq) = 0.0 - b.alpha; /* never -0.0 */
    V(fallen) = m->fallen ? 1.0 : 0.0;

    /* IMU at height h on the body axis: position (x + h sin th, h cos th); its specific
     * force (acceleration minus gravity) projected on the body's forward and up axes. */
    double th = s[SM_THETA], om = s[SM_OMEGA], h = V(h_imu), g = V(g);
    double ax = ds[SM_V] * cos(th) + h * ds[SM_OMEGA] - g * sin(th);
    double az = ds[SM_V] * sin(th) - h * om * om + g * cos(th);
    /* An IMU mounted rotated by beta about the pitch axis measures the same specific
     * force in axes rotated by beta: its tilt atan2(-a_x, a_z) reads theta + beta. The
     * rotation axis is the pitch axis, so the gyro's pitch rate is unchanged, and the
     * yaw gyro (modelled as the yaw rate, not its body-axis projection) too. Skipped
     * at 0 so that the default leaves every output bit-identical. */
    double beta = V(imu_pitch_offset);
    if (beta != 0.0) {
        double cb = cos(beta), sb = sin(beta);
        double ax_m = ax * cb - az * sb;
        az = ax * sb + az * cb;
        ax = ax_m;
    }
    double gy = om, gz = s[SM_YAW_RATE];
    double hd = s[SM_YAW];
    if (V(noise) != 0.0) {
        /* fixed draw order: the sequence depends only on the seed and the step count */
        double n_ax = rng_gauss(m), n_az = rng_gauss(m);
        double n_gy = rng_gauss(m), n_gz = rng_gauss(m), n_hd = rng_gauss(m);
        ax = quantize(ax + V(acc_noise) * n_ax, V(acc_range));
        az = quantize(az + V(acc_noise) * n_az, V(acc_range));
        gy = quantize(gy + m->bias[0] + V(gyro_noise) * n_gy, V(gyro_range));
        gz = quantize(gz + m->bias[1] + V(gyro_noise) * n_gz, V(gyro_range));
        hd += V(compass_noise) * n_hd
            + V(compass_current_gain) * (fabs(s[SM_I_L]) + fabs(s[SM_I_R]));
    }
    V(acc_x) = ax;
    V(acc_z) = az;
    V(gyro_y) = gy;
    V(gyro_z) = gz;
    V(heading) = wrap_pi(hd);
    V(enc_left) = encoder(s[SM_PHI_L], V(enc_cpr));
    V(enc_right) = encoder(s[SM_PHI_R], V(enc_cpr));
}

/* ------------------------------------------------------------------ initialize, step */

int sm_initialize(SmModel *m, double t0, char *msg, size_t n) {
    if (!isfinite(t0)) {
        snprintf(msg, n, "start time %g is not finite", t0);
        return SM_ERROR;
    }
    if (sm_check_all(m, msg, n) != SM_OK) return SM_ERROR;
    memset(m->s, 0, sizeof(m->s));
    m->s[SM_THETA] = V(theta0);
    m->time = t0;
    m->fallen = 0;
    m->bias[0] = m->bias[1] = V(gyro_bias0);
    rng_seed(m, (int64_t)V(seed));
    m->initialized = 1;
    constrain(m);
    StepConsts k = step_consts(m);
    sample_outputs(m, &k);
    return SM_OK;
}

static int outputs_finite(const SmModel *m) {
    for (unsigned vr = 1; vr <= SM_NVARS; vr++)
        if (!isfinite(m->v[vr])) return 0;
    for (int j = 0; j < SM_NSTATES; j++)
        if (!isfinite(m->s[j])) return 0;
    return 1;
}

int sm_do_step(SmModel *m, double t, double h, char *msg, size_t n) {
    if (!m->initialized) {
        snprintf(msg, n, "doStep before initialization");
        return SM_ERROR;
    }
    if (!isfinite(t) || !isfinite(h)) {
        snprintf(msg, n, "non-finite communication point %g or step size %g", t, h);
        return SM_ERROR;
    }
    if (h < 0.0) {
        snprintf(msg, n, "negative communication step size %g", h);
        return SM_ERROR;
    }
    double tol = 1e-9 * fmax(1.0, fabs(m->time));
    if (fabs(t - m->time) > tol) {
        snprintf(msg, n, "communication point %.17g does not match the FMU's time %.17g",
                 t, m->time);
        return SM_ERROR;
    }
    /* inputs were checked when set; check again so that no path lets a bad value in */
    for (unsigned vr = 1; vr <= SM_NVARS; vr++) {
        if (SM_VARS[vr].causality == 'i' && sm_check_value(vr, m->v[vr], msg, n) != SM_OK)
            return SM_ERROR;
    }
    SmModel before = *m;
    double limit = fmin(1e-3, V(tau_i));
    double steps = ceil(h / limit * (1.0 - 1e-12));
    if (h > 0.0 && steps < 1.0) steps = 1.0;
    if (steps > 1e8) {
        /* about 20 s of CPU: refuse rather than appear to hang */
        snprintf(msg, n, "communication step size %g s would need %.3g RK4 sub-steps "
                 "(more than 1e8)", h, steps);
        return SM_ERROR;
    }
    double dt = steps > 0.0 ? h / steps : 0.0;
    StepConsts consts = step_consts(m);
    for (double k = 0.0; k < steps; k += 1.0) rk4(m, &consts, dt);
    m->time = t + h;
    if (V(noise) != 0.0 && h > 0.0) {
        double sq = V(gyro_bias_rw) * sqrt(h);
        m->bias[0] += sq * rng_gauss(m);
        m->bias[1] += sq * rng_gauss(m);
    }
    sample_outputs(m, &consts);
    if (!outputs_finite(m)) {
        *m = before;
        snprintf(msg, n, "the state became non-finite at t = %g (step rejected)", t);
        return SM_ERROR;
    }
    return SM_OK;
}
