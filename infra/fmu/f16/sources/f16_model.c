/* The Stevens & Lewis F-16 (Appendix A) with first-order surface actuators, as an FMI 2.0 Co-Simulation FMU.
 *
 * The physics follows pilotcore/aircraft/f16.py (derivatives_row, load_factor_row, _rk4_row) line by line,
 * in the same operation order, so that a flight equals the Python model's to rounding: the same table
 * interpolation (floor, clamped cells, linear extrapolation beyond the tables), the same engine lag, the
 * same actuator model and the same classical RK4.
 *
 * Two headers are generated at build time by pilotcore.aircraft.fmu_build and are not kept in the source
 * tree: f16_tables.h (the aerodynamic and engine tables of pilotcore/aircraft/tables.py and the unit
 * constants of pilotcore/units.py, as exact doubles) and f16_variables.h (the value references, names,
 * causalities and start values of modelDescription.xml).
 *
 * Every instance keeps all of its data in its own F16Instance: no global mutable state, so any number
 * of instances may live in one process. Compile without fast-math and with -ffp-contract=off.
 */

#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "f16_tables.h"
#include "f16_variables.h"

/* ---------------------------------------------------------------------------------------------------------
 * State layout (the order of pilotcore.aircraft.state.StateIndex).
 */
enum {
    S_VT = 0, S_ALPHA, S_BETA, S_PHI, S_THETA, S_PSI, S_P, S_Q, S_R, S_PN, S_PE, S_H, S_POW,
    S_ELEVATOR, S_AILERON, S_RUDDER, N_STATES
};

/* Controls: throttle 0-1, then the surface commands in degrees (pilotcore.aircraft.state.ControlIndex). */
enum { U_THROTTLE = 0, U_ELEVATOR, U_AILERON, U_RUDDER, N_CONTROLS };

static const char *const state_names[N_STATES] = {
    "vt_fps", "alpha_rad", "beta_rad", "phi_rad", "theta_rad", "psi_rad", "p_rps", "q_rps", "r_rps",
    "pn_ft", "pe_ft", "h_ft", "pow_pct", "elevator_deg", "aileron_deg", "rudder_deg"
};

/* The book's rounded constant inside CZ: CZ * (1 - (beta_deg / 57.3)^2). */
#define CZ_BOOK_DEG_PER_RAD 57.3

/* The atmosphere model's tfac = 1 - 0.703e-5 h must stay positive (it is raised to the power 4.14). */
#define ATMOSPHERE_TOP_FT (1.0 / 0.703e-5)

/* ---------------------------------------------------------------------------------------------------------
 * The model: pilotcore/aircraft/f16.py, function by function.
 */

/* Python's min(a, b) and max(a, b) (the first argument unless the second is strictly smaller / larger). */
static double py_min(double a, double b) { return (b < a) ? b : a; }
static double py_max(double a, double b) { return (b > a) ? b : a; }

/* _cell: lower breakpoint index (clamped to [lo, hi]) and fraction, for breakpoints at integers. */
static int cell(double s, int lo, int hi, double *frac)
{
    double k = floor(s);
    if (!(k >= (double)lo)) {  /* also catches NaN, as numba's clamp of floor(NaN) does */
        k = (double)lo;
    }
    if (k > (double)hi) {
        k = (double)hi;
    }
    *frac = s - k;
    return (int)k;
}

/* _lerp_alpha: k is the breakpoint index counted from alpha = -10 deg. */
static double lerp_alpha(const double *row, int k, double f)
{
    return row[k] + f * (row[k + 1] - row[k]);
}

/* _lerp2: a table of rows of F16_N_ALPHA values, row m and m + 1 blended by fb. */
static double lerp2(const double table[][F16_N_ALPHA], int k, double fa, int m, double fb)
{
    double v = lerp_alpha(table[m], k, fa);
    double w = lerp_alpha(table[m + 1], k, fa);
    return v + fb * (w - v);
}

/* _thrust_lerp: rows Mach, columns altitude. */
static double thrust_lerp(const double table[][F16_N_THRUST_ALT], int i, double dh, int m, double dm)
{
    double s = table[m][i] * (1.0 - dh) + table[m][i + 1] * dh;
    double t = table[m + 1][i] * (1.0 - dh) + table[m + 1][i + 1] * dh;
    return s + (t - s) * dm;
}

/* RTAU: reciprocal time constant of the engine power lag. */
static double rtau(double dp)
{
    if (dp <= 25.0) {
        return 1.0;
    }
    if (dp >= 50.0) {
        return 0.1;
    }
    return 1.9 - 0.036 * dp;
}

/* PDOT: rate of change of power (percent/s) from actual p3 to commanded p1. */
static double pdot(double p3, double p1)
{
    if (p1 >= 50.0) {
        if (p3 >= 50.0) {
            return 5.0 * (p1 - p3);
        }
        return rtau(60.0 - p3) * (60.0 - p3);
    }
    if (p3 >= 50.0) {
        return 5.0 * (40.0 - p3);
    }
    return rtau(p1 - p3) * (p1 - p3);
}

/* TGEAR: throttle gearing, commanded power level in percent. */
static double tgear(double throttle)
{
    return (throttle <= 0.77) ? 64.94 * throttle : 217.38 * throttle - 117.38;
}

/* THRUST: engine thrust (lbf) from power level, altitude and Mach. */
static double thrust(double pow_pct, double h_ft, double mach)
{
    double dh, dm;
    int i = cell(0.0001 * h_ft, 0, 4, &dh);
    int m = cell(5.0 * mach, 0, 4, &dm);
    double tmil = thrust_lerp(F16_MIL_THRUST, i, dh, m, dm);
    if (pow_pct < 50.0) {
        double tidl = thrust_lerp(F16_IDLE_THRUST, i, dh, m, dm);
        return tidl + (tmil - tidl) * pow_pct * 0.02;
    }
    double tmax = thrust_lerp(F16_MAX_THRUST, i, dh, m, dm);
    return tmil + (tmax - tmil) * (pow_pct - 50.0) * 0.02;
}

/* _actuator_rate: first-order actuator, command clipped to the travel, rate clipped to the rate limit. */
static double actuator_rate(double position, double command, double limit, double rate, double bw)
{
    double target = py_min(py_max(command, -limit), limit);
    return py_min(py_max(bw * (target - position), -rate), rate);
}

/* derivatives_row: state derivative into xd; returns the normal load factor nz (g).
 * u holds the throttle and the surface commands; the aerodynamics see the actuator states.
 * p is the instance's array of real variables, indexed by value reference. */
static double derivatives(const double *x, const double *u, const double *p, double *xd)
{
    double vt = x[S_VT], alpha_rad = x[S_ALPHA], beta_rad = x[S_BETA];
    double phi = x[S_PHI], theta = x[S_THETA], psi = x[S_PSI];
    double pr = x[S_P], qr_ = x[S_Q], rr = x[S_R];
    double alt = x[S_H], pow_pct = x[S_POW];
    double el = x[S_ELEVATOR], ail = x[S_AILERON], rdr = x[S_RUDDER];
    double thtl = py_min(py_max(u[U_THROTTLE], 0.0), 1.0);
    double alpha = alpha_rad * F16_DEG_PER_RAD, beta = beta_rad * F16_DEG_PER_RAD;

    double jx = p[F16_VR_JX_SLUGFT2], jy = p[F16_VR_JY_SLUGFT2];
    double jz = p[F16_VR_JZ_SLUGFT2], jxz = p[F16_VR_JXZ_SLUGFT2];
    double gd = p[F16_VR_G_FPS2];
    double mass = p[F16_VR_WEIGHT_LBF] / gd;
    double s_ft2 = p[F16_VR_WING_AREA_FT2], b_ft = p[F16_VR_SPAN_FT], cbar = p[F16_VR_CBAR_FT];
    double hx = p[F16_VR_ENGINE_MOMENTUM_SLUGFT2PS];
    double dxcg = p[F16_VR_XCG_REF_CBAR] - p[F16_VR_XCG_CBAR];

    /* Air data computer (ADC) and engine. */
    double tfac = 1.0 - 0.703e-5 * alt;
    double temp_r = (alt >= 35000.0) ? 390.0 : 519.0 * tfac;
    double rho = 2.377e-3 * exp(4.14 * log(tfac));
    double mach = vt / sqrt(1.4 * 1716.3 * temp_r);
    double qbar = 0.5 * rho * vt * vt;
    xd[S_POW] = pdot(pow_pct, tgear(thtl));
    double thr = thrust(pow_pct, alt, mach) * p[F16_VR_THRUST_SCALE];

    /* Table look-ups: alpha, elevator, |beta| and beta cells shared by all tables. */
    double fa, fe, fb, fs;
    int k = cell(0.2 * alpha + 2.0, 0, 10, &fa);
    int me = cell(el / 12.0 + 2.0, 0, 3, &fe);
    double sgn = (beta >= 0.0) ? 1.0 : -1.0;
    int mb = cell(0.2 * fabs(beta), 0, 5, &fb);
    int ms = cell(0.1 * beta + 3.0, 0, 5, &fs);
    double cxt = lerp2(F16_CX, k, fa, me, fe);
    double cmt = lerp2(F16_CM, k, fa, me, fe);
    double cyt = -0.02 * beta + 0.021 * (ail / 20.0) + 0.086 * (rdr / 30.0);
    double beta_book = beta / CZ_BOOK_DEG_PER_RAD;
    double czt = lerp_alpha(F16_CZ, k, fa) * (1.0 - beta_book * beta_book) - 0.19 * (el / 25.0);
    double dail = ail / 20.0, drdr = rdr / 30.0;
    double clt = lerp2(F16_CL, k, fa, mb, fb) * sgn
        + lerp2(F16_DLDA, k, fa, ms, fs) * dail
        + lerp2(F16_DLDR, k, fa, ms, fs) * drdr;
    double cnt = lerp2(F16_CN, k, fa, mb, fb) * sgn
        + lerp2(F16_DNDA, k, fa, ms, fs) * dail
        + lerp2(F16_DNDR, k, fa, ms, fs) * drdr;

    /* Damping derivatives. */
    double tvt = 0.5 / vt;
    double b2v = b_ft * tvt;
    double cq = cbar * qr_ * tvt;
    cxt += cq * lerp_alpha(F16_DAMP[0], k, fa);
    cyt += b2v * (lerp_alpha(F16_DAMP[1], k, fa) * rr + lerp_alpha(F16_DAMP[2], k, fa) * pr);
    czt += cq * lerp_alpha(F16_DAMP[3], k, fa);
    clt += b2v * (lerp_alpha(F16_DAMP[4], k, fa) * rr + lerp_alpha(F16_DAMP[5], k, fa) * pr);
    cmt += cq * lerp_alpha(F16_DAMP[6], k, fa) + czt * dxcg;
    cnt += b2v * (lerp_alpha(F16_DAMP[7], k, fa) * rr + lerp_alpha(F16_DAMP[8], k, fa) * pr);
    cnt -= cyt * dxcg * cbar / b_ft;

    /* Force equations. */
    double cbta = cos(beta_rad);
    double ub = vt * cos(alpha_rad) * cbta;
    double vb = vt * sin(beta_rad);
    double wb = vt * sin(alpha_rad) * cbta;
    double sth = sin(theta), cth = cos(theta);
    double sph = sin(phi), cph = cos(phi);
    double spsi = sin(psi), cpsi = cos(psi);
    double qs = qbar * s_ft2;
    double qsb = qs * b_ft;
    double rmqs = qs / mass;
    double gcth = gd * cth;
    double qsph = qr_ * sph;
    double ay = rmqs * cyt;
    double az = rmqs * czt;
    double udot = rr * vb - qr_ * wb - gd * sth + (qs * cxt + thr) / mass;
    double vdot = pr * wb - rr * ub + gcth * sph + ay;
    double wdot = qr_ * ub - pr * vb + gcth * cph + az;
    double dum = ub * ub + wb * wb;
    double vtdot = (ub * udot + vb * vdot + wb * wdot) / vt;
    xd[S_VT] = vtdot;
    xd[S_ALPHA] = (ub * wdot - wb * udot) / dum;
    xd[S_BETA] = (vt * vdot - vb * vtdot) * cbta / dum;

    /* Kinematics. */
    xd[S_PHI] = pr + (sth / cth) * (qsph + rr * cph);
    xd[S_THETA] = qr_ * cph - rr * sph;
    xd[S_PSI] = (qsph + rr * cph) / cth;

    /* Moments with the engine gyroscopic term. */
    double xpq = jxz * (jx - jy + jz);
    double gam = jx * jz - jxz * jxz;
    double xqr = jz * (jz - jy) + jxz * jxz;
    double zpq = (jx - jy) * jx + jxz * jxz;
    double roll = qsb * clt, pitch = qs * cbar * cmt, yaw = qsb * cnt;
    double pq = pr * qr_, qrr = qr_ * rr, qhx = qr_ * hx;
    xd[S_P] = (xpq * pq - xqr * qrr + jz * roll + jxz * (yaw + qhx)) / gam;
    xd[S_Q] = ((jz - jx) * pr * rr - jxz * (pr * pr - rr * rr) + pitch - rr * hx) / jy;
    xd[S_R] = (zpq * pq - xpq * qrr + jxz * roll + jx * (yaw + qhx)) / gam;

    /* Navigation. */
    double t1 = sph * cpsi, t2 = cph * sth, t3 = sph * spsi;
    xd[S_PN] = ub * (cth * cpsi) + vb * (t1 * sth - cph * spsi) + wb * (t2 * cpsi + t3);
    xd[S_PE] = ub * (cth * spsi) + vb * (t3 * sth + cph * cpsi) + wb * (t2 * spsi - t1);
    xd[S_H] = ub * sth - vb * (sph * cth) - wb * (cph * cth);

    /* Actuators. */
    double bw = p[F16_VR_ACTUATOR_BANDWIDTH_RPS];
    xd[S_ELEVATOR] = actuator_rate(
        el, u[U_ELEVATOR], p[F16_VR_ELEVATOR_LIMIT_DEG], p[F16_VR_ELEVATOR_RATE_LIMIT_DPS], bw);
    xd[S_AILERON] = actuator_rate(
        ail, u[U_AILERON], p[F16_VR_AILERON_LIMIT_DEG], p[F16_VR_AILERON_RATE_LIMIT_DPS], bw);
    xd[S_RUDDER] = actuator_rate(
        rdr, u[U_RUDDER], p[F16_VR_RUDDER_LIMIT_DEG], p[F16_VR_RUDDER_RATE_LIMIT_DPS], bw);
    return -az / gd;
}

/* load_factor_row: nz = -Z_aero / W (g), the book's output AN, from the state alone. */
static double load_factor(const double *x, const double *p)
{
    double vt = x[S_VT], alt = x[S_H];
    double alpha = x[S_ALPHA] * F16_DEG_PER_RAD, beta = x[S_BETA] * F16_DEG_PER_RAD;
    double tfac = 1.0 - 0.703e-5 * alt;
    double qbar = 0.5 * 2.377e-3 * exp(4.14 * log(tfac)) * vt * vt;
    double fa;
    int k = cell(0.2 * alpha + 2.0, 0, 10, &fa);
    double beta_book = beta / CZ_BOOK_DEG_PER_RAD;
    double czt = lerp_alpha(F16_CZ, k, fa) * (1.0 - beta_book * beta_book) - 0.19 * (x[S_ELEVATOR] / 25.0);
    czt += p[F16_VR_CBAR_FT] * x[S_Q] * (0.5 / vt) * lerp_alpha(F16_DAMP[3], k, fa);
    return -qbar * p[F16_VR_WING_AREA_FT2] * czt / p[F16_VR_WEIGHT_LBF];
}

/* _rk4_row: one classical RK4 step in place with the controls held. */
static void rk4_step(double *x, const double *u, const double *p, double dt)
{
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], tmp[N_STATES];
    int j;
    derivatives(x, u, p, k1);
    for (j = 0; j < N_STATES; j++) {
        tmp[j] = x[j] + 0.5 * dt * k1[j];
    }
    derivatives(tmp, u, p, k2);
    for (j = 0; j < N_STATES; j++) {
        tmp[j] = x[j] + 0.5 * dt * k2[j];
    }
    derivatives(tmp, u, p, k3);
    for (j = 0; j < N_STATES; j++) {
        tmp[j] = x[j] + dt * k3[j];
    }
    derivatives(tmp, u, p, k4);
    for (j = 0; j < N_STATES; j++) {
        x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
}

/* ---------------------------------------------------------------------------------------------------------
 * The instance.
 */

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEPPING, MODE_TERMINATED, MODE_ERROR } Mode;

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocate_memory;
    fmi2CallbackFreeMemory free_memory;
    fmi2ComponentEnvironment environment;
    char *instance_name;
    fmi2Boolean logging_on;
    Mode mode;
    double start_time;
    double time;                /* the simulated time reached by the last communication step */
    double r[F16_N_VARIABLES];  /* parameters and inputs by value reference (output slots unused) */
    double x[N_STATES];         /* the state once initialised (before: built on demand from the parameters) */
    double nz;                  /* normal load factor of x, g */
} F16Instance;

static void *instance_alloc(fmi2CallbackAllocateMemory allocate_memory, size_t n, size_t size)
{
    return allocate_memory ? allocate_memory(n, size) : calloc(n, size);
}

static void instance_free(fmi2CallbackFreeMemory free_memory, void *ptr)
{
    if (free_memory) {
        free_memory(ptr);
    } else {
        free(ptr);
    }
}

/* Log through the host's logger: errors and warnings always, other messages only with debug logging on.
 * The text is formatted here; any '%' is doubled because the host treats the message as a format string. */
static void log_message(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, const char *name,
                        fmi2Boolean logging_on, fmi2Status status, const char *fmt, va_list args)
{
    char text[512], escaped[1024];
    size_t i, j = 0;
    if (!logger || (status == fmi2OK && !logging_on)) {
        return;
    }
    vsnprintf(text, sizeof text, fmt, args);
    for (i = 0; text[i] != '\0' && j + 2 < sizeof escaped; i++) {
        if (text[i] == '%') {
            escaped[j++] = '%';
        }
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    logger(environment, name ? name : "pilotcore_f16", status,
           (status == fmi2OK) ? "logAll" : "logStatusError", escaped);
}

static void log_instance(const F16Instance *c, fmi2Status status, const char *fmt, ...)
{
    va_list args;
    va_start(args, fmt);
    log_message(c->logger, c->environment, c->instance_name, c->logging_on, status, fmt, args);
    va_end(args);
}

static void log_callbacks(const fmi2CallbackFunctions *functions, const char *name, const char *fmt, ...)
{
    va_list args;
    if (!functions) {
        return;
    }
    va_start(args, fmt);
    log_message(functions->logger, functions->componentEnvironment, name, fmi2True, fmi2Error, fmt, args);
    va_end(args);
}

static fmi2Status fail(F16Instance *c, const char *fmt, ...)
{
    va_list args;
    va_start(args, fmt);
    log_message(c->logger, c->environment, c->instance_name, c->logging_on, fmi2Error, fmt, args);
    va_end(args);
    return fmi2Error;
}

static void set_start_values(F16Instance *c)
{
    memcpy(c->r, f16_start, sizeof c->r);
    memset(c->x, 0, sizeof c->x);
    c->nz = 0.0;
    c->start_time = 0.0;
    c->time = 0.0;
}

/* The 16-state vector from the initial-state parameters and the inputs: angles deg -> rad, rates
 * deg/s -> rad/s, the engine at its equilibrium power for the throttle and every actuator at its
 * command clipped to its travel (so that a trim holds exactly). */
static void build_initial_state(F16Instance *c)
{
    const double *r = c->r;
    double *x = c->x;
    x[S_VT] = r[F16_VR_INIT_VT_FPS];
    x[S_ALPHA] = r[F16_VR_INIT_ALPHA_DEG] * F16_RAD_PER_DEG;
    x[S_BETA] = r[F16_VR_INIT_BETA_DEG] * F16_RAD_PER_DEG;
    x[S_PHI] = r[F16_VR_INIT_PHI_DEG] * F16_RAD_PER_DEG;
    x[S_THETA] = r[F16_VR_INIT_THETA_DEG] * F16_RAD_PER_DEG;
    x[S_PSI] = r[F16_VR_INIT_PSI_DEG] * F16_RAD_PER_DEG;
    x[S_P] = r[F16_VR_INIT_P_DPS] * F16_RAD_PER_DEG;
    x[S_Q] = r[F16_VR_INIT_Q_DPS] * F16_RAD_PER_DEG;
    x[S_R] = r[F16_VR_INIT_R_DPS] * F16_RAD_PER_DEG;
    x[S_PN] = r[F16_VR_INIT_PN_FT];
    x[S_PE] = r[F16_VR_INIT_PE_FT];
    x[S_H] = r[F16_VR_INIT_H_FT];
    x[S_POW] = tgear(py_min(py_max(r[F16_VR_THROTTLE], 0.0), 1.0));
    x[S_ELEVATOR] = py_min(py_max(r[F16_VR_ELEVATOR_CMD_DEG], -r[F16_VR_ELEVATOR_LIMIT_DEG]),
                           r[F16_VR_ELEVATOR_LIMIT_DEG]);
    x[S_AILERON] = py_min(py_max(r[F16_VR_AILERON_CMD_DEG], -r[F16_VR_AILERON_LIMIT_DEG]),
                          r[F16_VR_AILERON_LIMIT_DEG]);
    x[S_RUDDER] = py_min(py_max(r[F16_VR_RUDDER_CMD_DEG], -r[F16_VR_RUDDER_LIMIT_DEG]),
                         r[F16_VR_RUDDER_LIMIT_DEG]);
    c->nz = load_factor(c->x, c->r);
}

static void current_controls(const F16Instance *c, double *u)
{
    u[U_THROTTLE] = c->r[F16_VR_THROTTLE];
    u[U_ELEVATOR] = c->r[F16_VR_ELEVATOR_CMD_DEG];
    u[U_AILERON] = c->r[F16_VR_AILERON_CMD_DEG];
    u[U_RUDDER] = c->r[F16_VR_RUDDER_CMD_DEG];
}

static int first_non_finite_state(const double *x)
{
    int j;
    for (j = 0; j < N_STATES; j++) {
        if (!isfinite(x[j])) {
            return j;
        }
    }
    return -1;
}

/* Why the start is impossible, or NULL; the message is written into text. */
static const char *check_start(F16Instance *c, char *text, size_t size)
{
    static const int positive[] = {
        F16_VR_INIT_VT_FPS, F16_VR_WEIGHT_LBF, F16_VR_G_FPS2, F16_VR_DT_S, F16_VR_JX_SLUGFT2,
        F16_VR_JY_SLUGFT2, F16_VR_JZ_SLUGFT2, F16_VR_SPAN_FT
    };
    static const int not_negative[] = {
        F16_VR_ACTUATOR_BANDWIDTH_RPS, F16_VR_ELEVATOR_LIMIT_DEG, F16_VR_AILERON_LIMIT_DEG,
        F16_VR_RUDDER_LIMIT_DEG, F16_VR_ELEVATOR_RATE_LIMIT_DPS, F16_VR_AILERON_RATE_LIMIT_DPS,
        F16_VR_RUDDER_RATE_LIMIT_DPS, F16_VR_FAULT_NAN_AFTER_S
    };
    const double *r = c->r;
    double xd[N_STATES], u[N_CONTROLS];
    size_t i;
    int bad;
    for (i = 0; i < F16_N_VARIABLES; i++) {
        if (f16_causality[i] != F16_OUTPUT && !isfinite(r[i])) {
            snprintf(text, size, "%s must be finite, got %g", f16_variable_names[i], r[i]);
            return text;
        }
    }
    for (i = 0; i < sizeof positive / sizeof positive[0]; i++) {
        if (!(r[positive[i]] > 0.0)) {
            snprintf(text, size, "%s must be > 0, got %.17g", f16_variable_names[positive[i]], r[positive[i]]);
            return text;
        }
    }
    for (i = 0; i < sizeof not_negative / sizeof not_negative[0]; i++) {
        if (!(r[not_negative[i]] >= 0.0)) {
            snprintf(text, size, "%s must be >= 0, got %.17g", f16_variable_names[not_negative[i]],
                     r[not_negative[i]]);
            return text;
        }
    }
    if (!(r[F16_VR_JX_SLUGFT2] * r[F16_VR_JZ_SLUGFT2] > r[F16_VR_JXZ_SLUGFT2] * r[F16_VR_JXZ_SLUGFT2])) {
        snprintf(text, size, "inertia tensor not positive definite: jx_slugft2 * jz_slugft2 must exceed "
                 "jxz_slugft2^2, got jxz_slugft2 = %.17g", r[F16_VR_JXZ_SLUGFT2]);
        return text;
    }
    if (!(r[F16_VR_INIT_H_FT] < ATMOSPHERE_TOP_FT)) {
        snprintf(text, size, "init_h_ft must be below %.1f ft (the top of the atmosphere model), got %.17g",
                 ATMOSPHERE_TOP_FT, r[F16_VR_INIT_H_FT]);
        return text;
    }
    build_initial_state(c);
    current_controls(c, u);
    derivatives(c->x, u, c->r, xd);
    bad = first_non_finite_state(xd);
    if (bad >= 0 || !isfinite(c->nz)) {
        snprintf(text, size, "the initial state gives a non-finite %s", bad >= 0 ? state_names[bad] : "nz_g");
        return text;
    }
    return NULL;
}

/* An output from the state x (NaN once the fault-injection time has passed). */
static double output_value(const F16Instance *c, fmi2ValueReference vr)
{
    const double *x = c->x;
    double fault_after = c->r[F16_VR_FAULT_NAN_AFTER_S];
    if (fault_after > 0.0 && c->time > fault_after) {
        return NAN;
    }
    switch (vr) {
    case F16_VR_VT_FPS: return x[S_VT];
    case F16_VR_ALPHA_DEG: return x[S_ALPHA] * F16_DEG_PER_RAD;
    case F16_VR_BETA_DEG: return x[S_BETA] * F16_DEG_PER_RAD;
    case F16_VR_PHI_DEG: return x[S_PHI] * F16_DEG_PER_RAD;
    case F16_VR_THETA_DEG: return x[S_THETA] * F16_DEG_PER_RAD;
    case F16_VR_PSI_DEG: return x[S_PSI] * F16_DEG_PER_RAD;
    case F16_VR_P_DPS: return x[S_P] * F16_DEG_PER_RAD;
    case F16_VR_Q_DPS: return x[S_Q] * F16_DEG_PER_RAD;
    case F16_VR_R_DPS: return x[S_R] * F16_DEG_PER_RAD;
    case F16_VR_PN_FT: return x[S_PN];
    case F16_VR_PE_FT: return x[S_PE];
    case F16_VR_H_FT: return x[S_H];
    case F16_VR_NZ_G: return c->nz;
    case F16_VR_POWER_PCT: return x[S_POW];
    case F16_VR_ELEVATOR_DEG: return x[S_ELEVATOR];
    case F16_VR_AILERON_DEG: return x[S_AILERON];
    case F16_VR_RUDDER_DEG: return x[S_RUDDER];
    default: return NAN;
    }
}

static const char *mode_name(Mode mode)
{
    switch (mode) {
    case MODE_INSTANTIATED: return "instantiated";
    case MODE_INITIALIZATION: return "initialization mode";
    case MODE_STEPPING: return "step mode";
    case MODE_TERMINATED: return "terminated";
    default: return "error state";
    }
}

/* ---------------------------------------------------------------------------------------------------------
 * FMI 2.0 functions.
 */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    F16Instance *c = (F16Instance *)component;
    size_t i;
    if (!c) {
        return fmi2Error;
    }
    c->logging_on = loggingOn;
    for (i = 0; i < nCategories; i++) {
        if (!categories || !categories[i]
            || (strcmp(categories[i], "logStatusError") != 0 && strcmp(categories[i], "logAll") != 0)) {
            log_instance(c, fmi2Warning, "fmi2SetDebugLogging: unknown log category '%s' (known: logStatusError, "
                         "logAll)", (categories && categories[i]) ? categories[i] : "(null)");
            return fmi2Warning;
        }
    }
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    F16Instance *c;
    size_t length;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) {
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        log_callbacks(functions, instanceName, "pilotcore_f16 supports Co-Simulation only");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, F16_GUID) != 0) {
        log_callbacks(functions, instanceName, "wrong GUID %s (this FMU is %s)", fmuGUID ? fmuGUID : "(null)",
                      F16_GUID);
        return NULL;
    }
    c = (F16Instance *)instance_alloc(functions->allocateMemory, 1, sizeof(F16Instance));
    if (!c) {
        log_callbacks(functions, instanceName, "out of memory");
        return NULL;
    }
    length = instanceName ? strlen(instanceName) : 0;
    c->instance_name = (char *)instance_alloc(functions->allocateMemory, length + 1, 1);
    if (!c->instance_name) {
        instance_free(functions->freeMemory, c);
        log_callbacks(functions, instanceName, "out of memory");
        return NULL;
    }
    if (length > 0) {
        memcpy(c->instance_name, instanceName, length);
    }
    c->instance_name[length] = '\0';
    c->logger = functions->logger;
    c->allocate_memory = functions->allocateMemory;
    c->free_memory = functions->freeMemory;
    c->environment = functions->componentEnvironment;
    c->logging_on = loggingOn;
    c->mode = MODE_INSTANTIATED;
    set_start_values(c);
    return c;
}

void fmi2FreeInstance(fmi2Component component)
{
    F16Instance *c = (F16Instance *)component;
    fmi2CallbackFreeMemory free_memory;
    if (!c) {
        return;
    }
    free_memory = c->free_memory;
    instance_free(free_memory, c->instance_name);
    instance_free(free_memory, c);
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    F16Instance *c = (F16Instance *)component;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!c) {
        return fmi2Error;
    }
    if (c->mode != MODE_INSTANTIATED) {
        return fail(c, "fmi2SetupExperiment: only allowed after fmi2Instantiate or fmi2Reset (instance is %s)",
                    mode_name(c->mode));
    }
    if (!isfinite(startTime)) {
        return fail(c, "fmi2SetupExperiment: startTime must be finite");
    }
    c->start_time = startTime;
    c->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component)
{
    F16Instance *c = (F16Instance *)component;
    if (!c) {
        return fmi2Error;
    }
    if (c->mode != MODE_INSTANTIATED) {
        return fail(c, "fmi2EnterInitializationMode: instance is %s", mode_name(c->mode));
    }
    c->mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component)
{
    F16Instance *c = (F16Instance *)component;
    char text[400];
    const char *why;
    if (!c) {
        return fmi2Error;
    }
    if (c->mode != MODE_INITIALIZATION) {
        return fail(c, "fmi2ExitInitializationMode: instance is %s", mode_name(c->mode));
    }
    why = check_start(c, text, sizeof text);
    if (why) {
        c->mode = MODE_ERROR;
        return fail(c, "%s", why);
    }
    c->time = c->start_time;
    c->mode = MODE_STEPPING;
    log_instance(c, fmi2OK, "initialised at vt = %.6g ft/s, h = %.6g ft, nz = %.6g g", c->x[S_VT], c->x[S_H],
                 c->nz);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component)
{
    F16Instance *c = (F16Instance *)component;
    if (!c) {
        return fmi2Error;
    }
    if (c->mode != MODE_STEPPING && c->mode != MODE_ERROR) {
        return fail(c, "fmi2Terminate: instance is %s", mode_name(c->mode));
    }
    c->mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component)
{
    F16Instance *c = (F16Instance *)component;
    if (!c) {
        return fmi2Error;
    }
    set_start_values(c);
    c->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    F16Instance *c = (F16Instance *)component;
    size_t i;
    if (!c) {
        return fmi2Error;
    }
    if (nvr > 0 && (!vr || !value)) {
        return fail(c, "fmi2GetReal: null array");
    }
    if (c->mode == MODE_INSTANTIATED || c->mode == MODE_INITIALIZATION) {
        build_initial_state(c);  /* outputs before initialisation: those of the start being set up */
    }
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= F16_N_VARIABLES) {
            return fail(c, "fmi2GetReal: unknown value reference %u", (unsigned)vr[i]);
        }
        value[i] = (f16_causality[vr[i]] == F16_OUTPUT) ? output_value(c, vr[i]) : c->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    F16Instance *c = (F16Instance *)component;
    size_t i;
    if (!c) {
        return fmi2Error;
    }
    if (nvr > 0 && (!vr || !value)) {
        return fail(c, "fmi2SetReal: null array");
    }
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= F16_N_VARIABLES) {
            return fail(c, "fmi2SetReal: unknown value reference %u", (unsigned)vr[i]);
        }
        switch (f16_causality[vr[i]]) {
        case F16_OUTPUT:
            return fail(c, "fmi2SetReal: %s is an output and cannot be set", f16_variable_names[vr[i]]);
        case F16_PARAMETER:
            if (c->mode != MODE_INSTANTIATED && c->mode != MODE_INITIALIZATION) {
                return fail(c, "fmi2SetReal: %s is a fixed parameter, settable only before "
                            "fmi2ExitInitializationMode (instance is %s)", f16_variable_names[vr[i]],
                            mode_name(c->mode));
            }
            break;
        default:
            if (c->mode == MODE_TERMINATED || c->mode == MODE_ERROR) {
                return fail(c, "fmi2SetReal: instance is %s", mode_name(c->mode));
            }
            break;
        }
        c->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

static fmi2Status no_variables(F16Instance *c, const char *function, const fmi2ValueReference vr[], size_t nvr)
{
    if (!c) {
        return fmi2Error;
    }
    if (nvr == 0) {
        return fmi2OK;
    }
    return fail(c, "%s: unknown value reference %u (this FMU has Real variables only)", function,
                vr ? (unsigned)vr[0] : 0u);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    (void)value;
    return no_variables((F16Instance *)c, "fmi2GetInteger", vr, nvr);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    (void)value;
    return no_variables((F16Instance *)c, "fmi2GetBoolean", vr, nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    (void)value;
    return no_variables((F16Instance *)c, "fmi2GetString", vr, nvr);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    (void)value;
    return no_variables((F16Instance *)c, "fmi2SetInteger", vr, nvr);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    (void)value;
    return no_variables((F16Instance *)c, "fmi2SetBoolean", vr, nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    (void)value;
    return no_variables((F16Instance *)c, "fmi2SetString", vr, nvr);
}

static fmi2Status unsupported(fmi2Component component, const char *function)
{
    F16Instance *c = (F16Instance *)component;
    if (!c) {
        return fmi2Error;
    }
    return fail(c, "%s is not supported by pilotcore_f16", function);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    (void)FMUstate;
    return unsupported(c, "fmi2GetFMUstate");
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    (void)FMUstate;
    return unsupported(c, "fmi2SetFMUstate");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    (void)FMUstate;
    return unsupported(c, "fmi2FreeFMUstate");
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)FMUstate;
    (void)size;
    return unsupported(c, "fmi2SerializedFMUstateSize");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    return unsupported(c, "fmi2SerializeFMUstate");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    return unsupported(c, "fmi2DeSerializeFMUstate");
}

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
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

/* Hold the inputs and integrate n = max(1, ceil(h / dt_s - 1e-9)) RK4 steps of h / n each, as
 * SourceAircraft.advance does; then update nz. */
fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    F16Instance *c = (F16Instance *)component;
    double u[N_CONTROLS], x[N_STATES];
    double h = communicationStepSize, n_steps, dt;
    long i, n;
    int bad;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!c) {
        return fmi2Error;
    }
    if (c->mode != MODE_STEPPING) {
        return fail(c, "fmi2DoStep: instance is %s (call fmi2ExitInitializationMode first)", mode_name(c->mode));
    }
    if (!(h > 0.0) || !isfinite(h) || !isfinite(currentCommunicationPoint)) {
        return fail(c, "fmi2DoStep: the communication step must be finite and > 0, got %g at t = %g", h,
                    currentCommunicationPoint);
    }
    current_controls(c, u);
    for (i = 0; i < N_CONTROLS; i++) {
        if (!isfinite(u[i])) {
            static const int input_vr[N_CONTROLS] = {
                F16_VR_THROTTLE, F16_VR_ELEVATOR_CMD_DEG, F16_VR_AILERON_CMD_DEG, F16_VR_RUDDER_CMD_DEG
            };
            return fail(c, "fmi2DoStep: input %s is not finite (%g) at t = %g", f16_variable_names[input_vr[i]],
                        u[i], currentCommunicationPoint);
        }
    }
    n_steps = ceil(h / c->r[F16_VR_DT_S] - 1e-9);
    if (n_steps < 1.0) {
        n_steps = 1.0;
    }
    if (n_steps > 1e9) {
        return fail(c, "fmi2DoStep: step %g s needs more than 1e9 RK4 steps of dt_s = %g s", h,
                    c->r[F16_VR_DT_S]);
    }
    n = (long)n_steps;
    dt = h / (double)n;
    memcpy(x, c->x, sizeof x);
    for (i = 0; i < n; i++) {
        rk4_step(x, u, c->r, dt);
    }
    memcpy(c->x, x, sizeof x);
    c->nz = load_factor(c->x, c->r);
    c->time = currentCommunicationPoint + h;
    bad = first_non_finite_state(c->x);
    if (bad >= 0 || !isfinite(c->nz)) {
        c->mode = MODE_ERROR;
        return fail(c, "the state became non-finite (%s = %g) in the step from t = %g to t = %g s",
                    bad >= 0 ? state_names[bad] : "nz_g", bad >= 0 ? c->x[bad] : c->nz, currentCommunicationPoint,
                    c->time);
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component component)
{
    F16Instance *c = (F16Instance *)component;
    if (!c) {
        return fmi2Error;
    }
    return fail(c, "fmi2CancelStep: no step is pending (fmi2DoStep runs synchronously)");
}

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value)
{
    F16Instance *c = (F16Instance *)component;
    if (!c || !value) {
        return fmi2Error;
    }
    if (s == fmi2DoStepStatus) {
        *value = (c->mode == MODE_ERROR) ? fmi2Error : fmi2OK;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value)
{
    F16Instance *c = (F16Instance *)component;
    if (!c || !value) {
        return fmi2Error;
    }
    if (s == fmi2LastSuccessfulTime) {
        *value = c->time;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return component ? fmi2Discard : fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean *value)
{
    F16Instance *c = (F16Instance *)component;
    if (!c || !value) {
        return fmi2Error;
    }
    if (s == fmi2Terminated) {
        *value = fmi2False;  /* the FMU never asks to end the simulation */
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return component ? fmi2Discard : fmi2Error;
}
