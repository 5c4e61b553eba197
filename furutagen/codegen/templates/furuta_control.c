/* @@BANNER@@ */
/* The LQR balance, the energy swing-up and the sampled closed loop (see furuta_control.h). */
#include "furuta_control.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define NX FURUTA_NX
@@PARAM_DEFINES@@

static const double PI = 3.14159265358979323846;

void furuta_default_controller(furuta_controller *c, int kind) {
    /* designed by furutagen: @@CONTROL_DESIGN@@ */
    static const furuta_real K[NX] = {@@LQR_K@@};
    memset(c, 0, sizeof *c);
    c->kind = kind;
    c->dt = @@CONTROL_DT@@;
    memcpy(c->K, K, sizeof K);
@@SWINGUP_FIELDS@@
    c->encoder_counts = 0;
    c->cutoff_hz = 50.0;
}

furuta_real furuta_wrap(furuta_real angle) {
    /* pi - mod(pi - a, 2 pi), with the modulo taken into [0, 2 pi) */
    double r = fmod(PI - (double)angle, 2 * PI);
    if (r < 0) r += 2 * PI;
    return (furuta_real)(PI - r);
}

static furuta_real quantise(furuta_real q, long counts) {
    double step = 2 * PI / (double)counts;
    return (furuta_real)(floor((double)q / step + 0.5) * step);
}

void furuta_estimator_reset(const furuta_controller *c, furuta_controller_state *s,
                            const furuta_real q0[FURUTA_NQ]) {
    int i;
    for (i = 0; i < NX; i++) s->xhat[i] = i < FURUTA_NQ ? q0[i] : 0;
    s->started = 0;
    /* EKF: the angles known to the encoders' noise, the rates to within one count per sample */
    memset(s->P, 0, sizeof s->P);
    for (i = 0; i < FURUTA_NQ; i++) {
        s->P[NX * i + i] = c->Rq[i];
        s->P[NX * (i + 2) + i + 2] = (furuta_real)(12.0 * (double)c->Rq[i] / (c->dt * c->dt));
    }
}

static void ekf_update(const furuta_controller *c, furuta_controller_state *s, const furuta_real p[FURUTA_NP],
                       const furuta_real q[FURUTA_NQ], furuta_real u_prev) {
    furuta_real ps[FURUTA_NP], prior[NX], F[NX * NX], FP[NX * NX], P[NX * NX], L[NX * FURUTA_NQ];
    furuta_real S00, S01, S10, S11, det, e0, e1;
    int i, j, k;
    memcpy(ps, p, sizeof ps);
    ps[FURUTA_P_fc0] = 0;          /* the smooth plant: Coulomb friction is the feedforward's */
    ps[FURUTA_P_fc1] = 0;
    furuta_ekf_predict(s->xhat, u_prev, ps, (furuta_real)c->dt, prior, F);   /* F column-major */
    for (i = 0; i < NX; i++)       /* P = F P F^T + Qd */
        for (j = 0; j < NX; j++) {
            furuta_real acc = 0;
            for (k = 0; k < NX; k++) acc += F[i + NX * k] * s->P[NX * k + j];
            FP[NX * i + j] = acc;
        }
    for (i = 0; i < NX; i++)
        for (j = 0; j < NX; j++) {
            furuta_real acc = c->Qd[NX * i + j];
            for (k = 0; k < NX; k++) acc += FP[NX * i + k] * F[j + NX * k];
            P[NX * i + j] = acc;
        }
    S00 = P[0] + c->Rq[0];
    S01 = P[1];
    S10 = P[NX];
    S11 = P[NX + 1] + c->Rq[1];
    det = S00 * S11 - S01 * S10;
    for (i = 0; i < NX; i++) {     /* L = P C^T S^-1 */
        L[FURUTA_NQ * i] = (P[NX * i] * S11 - P[NX * i + 1] * S10) / det;
        L[FURUTA_NQ * i + 1] = (P[NX * i + 1] * S00 - P[NX * i] * S01) / det;
    }
    e0 = q[0] - prior[0];
    e1 = q[1] - prior[1];
    for (i = 0; i < NX; i++) s->xhat[i] = prior[i] + L[FURUTA_NQ * i] * e0 + L[FURUTA_NQ * i + 1] * e1;
    for (i = 0; i < NX; i++)       /* P = (I - L C) P, kept symmetric */
        for (j = 0; j < NX; j++)
            FP[NX * i + j] = P[NX * i + j] - L[FURUTA_NQ * i] * P[j] - L[FURUTA_NQ * i + 1] * P[NX + j];
    for (i = 0; i < NX; i++)
        for (j = 0; j < NX; j++) s->P[NX * i + j] = (furuta_real)0.5 * (FP[NX * i + j] + FP[NX * j + i]);
}

void furuta_estimator_update(const furuta_controller *c, furuta_controller_state *s,
                             const furuta_real p[FURUTA_NP], const furuta_real q[FURUTA_NQ], furuta_real u_prev,
                             furuta_real xhat[NX]) {
    /* kalman: x- = x_eq + Ad (x_hat - x_eq) + Bd u_prev, x_eq = (0, 2 pi k, 0, 0) nearest x_hat */
    double up = 2 * PI * floor((double)s->xhat[1] / (2 * PI) + 0.5);
    furuta_real e[NX], prior[NX];
    int i, j;
    if (c->estimator == FURUTA_EST_EKF) {
        ekf_update(c, s, p, q, u_prev);
        memcpy(xhat, s->xhat, sizeof(furuta_real) * NX);
        return;
    }
    for (i = 0; i < NX; i++) e[i] = s->xhat[i];
    e[1] = (furuta_real)((double)e[1] - up);
    for (i = 0; i < NX; i++) {
        furuta_real acc = c->Bd[i] * u_prev;
        for (j = 0; j < NX; j++) acc += c->Ad[NX * i + j] * e[j];
        prior[i] = acc;
    }
    prior[1] = (furuta_real)((double)prior[1] + up);
    for (i = 0; i < NX; i++)
        s->xhat[i] = prior[i] + c->L[FURUTA_NQ * i] * (q[0] - prior[0]) + c->L[FURUTA_NQ * i + 1] * (q[1] - prior[1]);
    memcpy(xhat, s->xhat, sizeof(furuta_real) * NX);
}

void furuta_controller_reset(const furuta_controller *c, furuta_controller_state *s,
                             const furuta_real x0[NX]) {
    int i;
    furuta_real q0[FURUTA_NQ];
    s->mode = c->kind == FURUTA_CTRL_LQR ? FURUTA_MODE_CATCH : FURUTA_MODE_SWING;
    for (i = 0; i < FURUTA_NQ; i++) {
        s->last_q[i] = c->encoder_counts > 0 ? quantise(x0[i], c->encoder_counts) : x0[i];
        s->v[i] = 0;
        q0[i] = s->last_q[i];
    }
    furuta_estimator_reset(c, s, q0);
    s->u_prev = 0;
    s->u_ff = 0;
}

static void measure(const furuta_controller *c, furuta_controller_state *s, const furuta_real p[FURUTA_NP],
                    const furuta_real x[NX], furuta_real y[NX]) {
    int i;
    if (c->encoder_counts <= 0) {
        memcpy(y, x, sizeof(furuta_real) * NX);
        return;
    }
    if (c->estimator == FURUTA_EST_KALMAN || c->estimator == FURUTA_EST_EKF) {
        furuta_real q[FURUTA_NQ];
        for (i = 0; i < FURUTA_NQ; i++) q[i] = quantise(x[i], c->encoder_counts);
        if (s->started) furuta_estimator_update(c, s, p, q, s->u_prev, y);
        else memcpy(y, s->xhat, sizeof(furuta_real) * NX);   /* the first sample: (q0, 0, 0) */
        s->started = 1;
        return;
    }
    {
        double a = c->dt / (c->dt + 1.0 / (2 * PI * c->cutoff_hz));
        for (i = 0; i < FURUTA_NQ; i++) {
            furuta_real q = quantise(x[i], c->encoder_counts);
            s->v[i] = (furuta_real)((double)s->v[i] + a * ((double)(q - s->last_q[i]) / c->dt - (double)s->v[i]));
            s->last_q[i] = q;
            y[i] = q;
            y[FURUTA_NQ + i] = s->v[i];
        }
    }
}

static furuta_real lqr(const furuta_controller *c, const furuta_real x[NX]) {
    furuta_real e[NX];
    e[0] = furuta_wrap(x[0]);
    e[1] = furuta_wrap(x[1]);
    e[2] = x[2];
    e[3] = x[3];
    return -(c->K[0] * e[0] + c->K[1] * e[1] + c->K[2] * e[2] + c->K[3] * e[3]);
}

/* The input that gives the arm the acceleration `accel` (collocated partial feedback
   linearization through the model's rows, then the actuator's inverse). */
static furuta_real input_for_arm_acceleration(const furuta_real p[FURUTA_NP], const furuta_real x[NX],
                                              furuta_real accel) {
    furuta_real M[4], C[4], G[2], h[2], dd1, tau;
    int i;
    /* the design model is the smooth plant (Coulomb friction out; its feedforward is separate) */
    furuta_mass(x, p, M);      /* column-major */
    furuta_coriolis(x, p, C);
    furuta_gravity(x, p, G);
    for (i = 0; i < 2; i++) {
        furuta_real v = x[2 + i];
        furuta_real b = i == 0 ? p[FURUTA_P_b0] : p[FURUTA_P_b1];
        h[i] = C[i] * x[2] + C[i + 2] * x[3] + G[i] + b * v;   /* the smooth model: no Coulomb term */
    }
    dd1 = -(M[1] * accel + h[1]) / M[3];
    tau = M[0] * accel + M[2] * dd1 + h[0];
#if FURUTA_DCMOTOR
    return tau * p[FURUTA_P_Rm] / (p[FURUTA_P_eta] * p[FURUTA_P_Kg] * p[FURUTA_P_km])
           + p[FURUTA_P_Kg] * p[FURUTA_P_km] * x[2];
#else
    return tau;
#endif
}

static furuta_real swingup(const furuta_controller *c, furuta_controller_state *s,
                           const furuta_real p[FURUTA_NP], const furuta_real x[NX]) {
    furuta_real J1 = p[FURUTA_P_I1] + p[FURUTA_P_m1] * p[FURUTA_P_l1] * p[FURUTA_P_l1];
    furuta_real mgl = p[FURUTA_P_m1] * p[FURUTA_P_g] * p[FURUTA_P_l1];
    furuta_real angle = furuta_wrap(x[1]);
    furuta_real E = (furuta_real)0.5 * J1 * x[3] * x[3] + mgl * (FURUTA_MATH(cos)(x[1]) - 1);
    furuta_real accel, u, w;
    int near = fabs((double)(E - c->energy_ref)) < (double)c->catch_energy;
    if (s->mode == FURUTA_MODE_SWING && fabs((double)angle) < (double)c->catch_angle && near)
        s->mode = FURUTA_MODE_CATCH;
    else if (s->mode == FURUTA_MODE_CATCH && fabs((double)angle) > (double)c->release_angle)
        s->mode = FURUTA_MODE_SWING;
    if (s->mode == FURUTA_MODE_CATCH) return lqr(c, x);
    w = -x[3] * FURUTA_MATH(cos)(x[1]);
    if (E < -2 * mgl * (1 - c->start_band) && fabs((double)w) < (double)c->start_rate)
        w = w < 0 ? -c->start_rate : c->start_rate;      /* the kick from the hanging rest */
    accel = c->energy_gain * (c->energy_ref - E) * w
            - c->centre_gain * furuta_wrap(x[0]) - c->centre_damping * x[2];
    if (accel > c->accel_limit) accel = c->accel_limit;
    if (accel < -c->accel_limit) accel = -c->accel_limit;
    u = input_for_arm_acceleration(p, x, accel);
    return u > c->swing_limit ? c->swing_limit : u < -c->swing_limit ? -c->swing_limit : u;
}

furuta_real furuta_controller_step(const furuta_controller *c, furuta_controller_state *s,
                                   const furuta_real p[FURUTA_NP], const furuta_real x[NX]) {
    furuta_real y[NX], u, lim = p[FURUTA_P_u_max];
    measure(c, s, p, x, y);
    memcpy(s->xhat, y, sizeof y);
    u = c->kind == FURUTA_CTRL_LQR ? lqr(c, y) : swingup(c, s, p, y);
    s->u_ff = c->ff_amplitude != 0 ? c->ff_amplitude * FURUTA_MATH(tanh)(y[2] / c->ff_width) : 0;
    u += s->u_ff;
    /* what the plant will apply (its saturation) less the feedforward, which cancels the Coulomb
       friction the smooth design model leaves out: the estimator's next model input */
    s->u_prev = (u > lim ? lim : u < -lim ? -lim : u) - s->u_ff;
    return u;
}

long furuta_closed_loop_samples(double t_final, double dt) {
    return (long)ceil(t_final / dt - 1e-9);
}

int furuta_closed_loop(const furuta_real x0[NX], const furuta_real p[FURUTA_NP], const furuta_controller *c,
                       double t_final, const furuta_options *opt, furuta_real *out_x, furuta_real *out_u,
                       int *out_mode, furuta_real x_final[NX], furuta_stats *stats, char *err, size_t errlen) {
    return furuta_closed_loop_log(x0, p, c, t_final, opt, out_x, out_u, out_mode, NULL, NULL, x_final, stats,
                                  err, errlen);
}

int furuta_closed_loop_log(const furuta_real x0[NX], const furuta_real p[FURUTA_NP], const furuta_controller *c,
                           double t_final, const furuta_options *opt, furuta_real *out_x, furuta_real *out_u,
                           int *out_mode, furuta_real *out_uff, furuta_real *out_xhat, furuta_real x_final[NX],
                           furuta_stats *stats, char *err, size_t errlen) {
    furuta_controller_state s;
    furuta_real x[NX], out[NX];
    long k, n;
    int rc = 0;
#if FURUTA_HAVE_IDAS
    furuta_idas *idas = NULL;
#endif
    memset(stats, 0, sizeof *stats);
    if (!(c->dt > 0) || !(t_final > 0) || !(t_final / c->dt < 1e9)) {
        if (err && errlen) snprintf(err, errlen, "closed loop: need dt > 0, t_final > 0 and fewer than 1e9 samples");
        return -1;
    }
    n = furuta_closed_loop_samples(t_final, c->dt);
#if FURUTA_HAVE_IDAS
    if (opt->method == FURUTA_IDAS && !(idas = furuta_idas_new(opt, err, errlen))) return -1;
#endif
    memcpy(x, x0, sizeof x);
    furuta_controller_reset(c, &s, x0);
    for (k = 0; k <= n && rc == 0; k++) {
        double a = (double)k * c->dt, b = (double)(k + 1) * c->dt;
        furuta_real u = furuta_controller_step(c, &s, p, x), u_applied, tau;
        furuta_segment seg;
        if (a > t_final || k == n) a = t_final;
        if (b > t_final) b = t_final;
        furuta_actuator(x, u, p, &u_applied, &tau);
        if (out_x) memcpy(out_x + NX * k, x, sizeof x);
        if (out_u) out_u[k] = u_applied;
        if (out_mode) out_mode[k] = s.mode;
        if (out_uff) out_uff[k] = s.u_ff;
        if (out_xhat) memcpy(out_xhat + NX * k, s.xhat, sizeof x);
        if (k == n) break;
        seg.start = a;
        seg.end = b;
        seg.offset = (double)u_applied;
        seg.amp = 0;
        seg.freq = 0;
        switch (opt->method) {
        case FURUTA_DOPRI:
            rc = furuta_dopri_segment(x, a, b, &seg, p, &b, 1, out, opt, stats, err, errlen);
            break;
        case FURUTA_RK4:
            rc = furuta_rk4_segment(x, a, b, &seg, p, &b, 1, out, opt, stats, err, errlen);
            break;
#if FURUTA_HAVE_IDAS
        case FURUTA_IDAS:
            rc = furuta_idas_run(idas, x, a, b, &seg, p, &b, 1, out, stats, err, errlen);
            break;
#endif
        default:
            if (err && errlen) snprintf(err, errlen, "this method is not available in this build");
            rc = -1;
        }
        if (rc == 0 && !(fabs((double)x[0]) < 1e300 && fabs((double)x[1]) < 1e300 && fabs((double)x[2]) < 1e300
                         && fabs((double)x[3]) < 1e300)) {
            if (err && errlen) snprintf(err, errlen, "closed loop: the state became non-finite at t = %g s", b);
            rc = -4;
        }
    }
#if FURUTA_HAVE_IDAS
    furuta_idas_free(idas);
#endif
    if (x_final) memcpy(x_final, x, sizeof x);
    return rc;
}
