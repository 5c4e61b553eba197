/* @@BANNER@@ */
/* Closed-loop runs with early decisions, many per call (see furuta_basin.h). */
#include "furuta_basin.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define NX FURUTA_NX
@@PARAM_DEFINES@@

static double quadratic_form(const furuta_real P[NX * NX], const furuta_real e[NX]) {
    double v = 0;
    int i, j;
    for (i = 0; i < NX; i++)
        for (j = 0; j < NX; j++) v += (double)e[i] * (double)P[NX * i + j] * (double)e[j];
    return v;
}

/* samples_left: the controller samples still to come before t_final */
static int caught(const furuta_basin_rules *r, const furuta_controller *c, int mode, const furuta_real x[NX],
                  long samples_left) {
    furuta_real e[NX];
    double v, need;
    /* the rule is about the plain LQR on the true state: not with encoders (an estimator) or a
       friction feedforward added to it */
    if (!(r->caught_level > 0) || mode != FURUTA_MODE_CATCH || c->encoder_counts > 0 || c->ff_amplitude != 0)
        return 0;
    e[0] = furuta_wrap(x[0]);
    e[1] = furuta_wrap(x[1]);
    e[2] = x[2];
    e[3] = x[3];
    v = quadratic_form(r->P, e);
    if (v < (double)r->caught_level) return 1;
    if (!(v < (double)r->far_level) || !(r->decay > 0 && r->decay < 1)) return 0;
    /* the samples V needs to shrink below caught_level at the guaranteed rate */
    need = ceil(log((double)r->caught_level / v) / log((double)r->decay));
    return need < (double)samples_left;
}

static int spinning(const furuta_basin_rules *r, const furuta_real p[FURUTA_NP], furuta_real u_applied,
                    const furuta_real x[NX]) {
    double u_max = (double)p[FURUTA_P_u_max];
    if (!(r->spin_rate > 0) || !isfinite(u_max)) return 0;
    return fabs((double)x[2]) > (double)r->spin_rate && fabs((double)u_applied) >= u_max
           && (double)u_applied * (double)x[2] > 0;
}

/* One run; the loop of furuta_closed_loop with the rules checked at every sample. */
static int one_run(const furuta_real x0[NX], const furuta_real p[FURUTA_NP], const furuta_controller *c,
                   double t_final, const furuta_options *opt, const furuta_basin_rules *rules,
                   furuta_real x[NX], double *t_stop, int *decision, furuta_stats *stats, char *err,
                   size_t errlen) {
    furuta_controller_state s;
    furuta_real out[NX];
    long k, n = furuta_closed_loop_samples(t_final, (double)c->dt);
    long hold = rules && rules->spin_hold > 0 ? (long)ceil(rules->spin_hold / (double)c->dt - 1e-9) : 1;
    long held = rules && rules->saturated_hold > 0 ? (long)ceil(rules->saturated_hold / (double)c->dt - 1e-9) : 0;
    long spun = 0, saturated = 0;
    int rc = 0;
    memcpy(x, x0, sizeof(furuta_real) * NX);
    furuta_controller_reset(c, &s, x0);
    *decision = FURUTA_DECIDED_AT_END;
    *t_stop = t_final;
    for (k = 0; k < n && rc == 0; k++) {
        double a = (double)k * (double)c->dt, b = (double)(k + 1) * (double)c->dt;
        furuta_real u = furuta_controller_step(c, &s, p, x), u_applied, tau;
        furuta_segment seg;
        if (b > t_final) b = t_final;
        furuta_actuator(x, u, p, &u_applied, &tau);
        if (rules && rules->enabled) {
            if (caught(rules, c, s.mode, x, n - k)) {
                *decision = FURUTA_DECIDED_CAUGHT;
                *t_stop = a;
                return 0;
            }
            spun = spinning(rules, p, u_applied, x) ? spun + 1 : 0;
            if (spun >= hold) {
                *decision = FURUTA_DECIDED_FALLEN;
                *t_stop = a;
                return 0;
            }
            saturated = fabs((double)u_applied) >= (double)p[FURUTA_P_u_max] ? saturated + 1 : 0;
            if (held > 0 && saturated >= held) {
                *decision = FURUTA_DECIDED_SATURATED;
                *t_stop = a;
                return 0;
            }
        }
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
        default:
            if (err && errlen) snprintf(err, errlen, "the basin runs use the dopri or rk4 integrator");
            rc = -1;
        }
        if (rc == 0 && !(fabs((double)x[0]) < 1e300 && fabs((double)x[1]) < 1e300 && fabs((double)x[2]) < 1e300
                         && fabs((double)x[3]) < 1e300)) {
            if (err && errlen) snprintf(err, errlen, "closed loop: the state became non-finite at t = %g s", b);
            rc = -4;
        }
    }
    return rc;
}

long furuta_basin_runs(long n, const furuta_real *x0, const furuta_real p[FURUTA_NP],
                       const furuta_controller *c, double t_final, const furuta_options *opt,
                       const furuta_basin_rules *rules, furuta_real *x_final, double *t_stop,
                       int *decision, int *rc, furuta_stats *stats, char *err, size_t errlen) {
    long i, failed = 0;
    memset(stats, 0, sizeof *stats);
    if (n < 0 || !(c->dt > 0) || !(t_final > 0) || !(t_final / (double)c->dt < 1e9)
        || (opt->method != FURUTA_DOPRI && opt->method != FURUTA_RK4)) {
        if (err && errlen)
            snprintf(err, errlen, "basin runs: need n >= 0, dt > 0, t_final > 0, fewer than 1e9 samples "
                                  "and the dopri or rk4 integrator");
        return -1;
    }
    for (i = 0; i < n; i++) {
        rc[i] = one_run(x0 + NX * i, p, c, t_final, opt, rules, x_final + NX * i, t_stop + i, decision + i,
                        stats, err, errlen);
        if (rc[i] != 0) failed++;
    }
    return failed;
}
