/* @@BANNER@@ */
/* Dependency-free integrators (libm only): adaptive Dormand-Prince 5(4) and fixed-step RK4 over
   one input segment, and the segment helpers furuta_idas.c shares (furuta_simulate.c drives both). */
#include "furuta.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NX FURUTA_NX

/* The segment functions take p and compute furuta_precompute(p) once: every evaluation below
   runs furuta_fd_pre, the state-dependent operations only (furuta_lean.c). */
static void rhs(double t, const furuta_real *x, const furuta_segment *seg, furuta_pre *pre,
                furuta_real *dx, furuta_stats *stats) {
    /* a constant segment (the usual case: pulse, step, csv) needs no sin() per evaluation */
    double u = seg->amp == 0 ? seg->offset : furuta_segment_value(seg, t);
    furuta_fd_pre(x, (furuta_real)u, pre, dx);
    stats->rhs_evals++;
}

FURUTA_INLINE_CALLS
void furuta_rk4_step(const furuta_real x[NX], furuta_real u, const furuta_real p[FURUTA_NP],
                     furuta_real dt, furuta_real xout[NX]) {
    furuta_real k1[NX], k2[NX], k3[NX], k4[NX], y[NX];
    const furuta_real half = dt / 2, sixth = dt / 6;
    furuta_pre pre;
    int i;
    furuta_precompute(p, &pre);
    furuta_fd_pre(x, u, &pre, k1);
    for (i = 0; i < NX; i++) y[i] = x[i] + half * k1[i];
    furuta_fd_pre(y, u, &pre, k2);
    for (i = 0; i < NX; i++) y[i] = x[i] + half * k2[i];
    furuta_fd_pre(y, u, &pre, k3);
    for (i = 0; i < NX; i++) y[i] = x[i] + dt * k3[i];
    furuta_fd_pre(y, u, &pre, k4);
    for (i = 0; i < NX; i++) xout[i] = x[i] + sixth * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

/* The input at t: a held segment (pulse, step, csv: amp 0) needs no sin(). */
static furuta_real input_at(const furuta_segment *seg, double t) {
    return (furuta_real)(seg->amp == 0 ? seg->offset : furuta_segment_value(seg, t));
}

/* One RK4 step of length h from t; k1 = f(t, x) is given (the previous step's end derivative).
   Counts its 3 evaluations and the step once. */
static void rk4_step_k1(double t, furuta_real *x, const furuta_real *k1, const furuta_segment *seg,
                        furuta_pre *pre, double h, furuta_stats *stats) {
    furuta_real k2[NX], k3[NX], k4[NX], y[NX];
    const furuta_real half = (furuta_real)(h / 2), full = (furuta_real)h, sixth = (furuta_real)(h / 6);
    const furuta_real u_mid = input_at(seg, t + h / 2), u_end = input_at(seg, t + h);
    int i;
    for (i = 0; i < NX; i++) y[i] = x[i] + half * k1[i];
    furuta_fd_pre(y, u_mid, pre, k2);
    for (i = 0; i < NX; i++) y[i] = x[i] + half * k2[i];
    furuta_fd_pre(y, u_mid, pre, k3);
    for (i = 0; i < NX; i++) y[i] = x[i] + full * k3[i];
    furuta_fd_pre(y, u_end, pre, k4);
    for (i = 0; i < NX; i++) x[i] += sixth * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    stats->rhs_evals += 3;
    stats->steps++;
}

/* x - x is 0 for a finite x and NaN for an infinite or NaN one: one comparison for the state */
int furuta_finite_state(const furuta_real x[NX]) {
    furuta_real z = 0;
    int i;
    for (i = 0; i < NX; i++) z += x[i] - x[i];
    return z == 0;
}

static double snap_distance(double a) {
    return FURUTA_BREAKPOINT_SNAP * (fabs(a) > 1.0 ? fabs(a) : 1.0);
}

int furuta_snap_outputs(const furuta_real x[NX], double a, const double *times, int m, furuta_real *out) {
    int j = 0;
    while (j < m && times[j] - a <= snap_distance(a)) {
        memcpy(out + NX * j, x, sizeof(furuta_real) * NX);
        j++;
    }
    return j;
}

int furuta_segment_too_short(double a, double b) {
    return !(b - a > snap_distance(a));
}

/* Arguments every segment function checks: a finite interval, a finite start state. */
static int check_segment(const char *who, const furuta_real *x, double a, double b, const furuta_options *opt,
                         char *err, size_t errlen) {
    if (!(isfinite(a) && isfinite(b) && b >= a)) {
        if (err && errlen) snprintf(err, errlen, "%s: the segment [%g, %g] s is not a finite interval", who, a, b);
        return -1;
    }
    if (!(opt->max_steps >= 1)) {
        if (err && errlen) snprintf(err, errlen, "%s: max_steps must be >= 1, got %ld", who, opt->max_steps);
        return -1;
    }
    if (!furuta_finite_state(x)) {
        if (err && errlen) snprintf(err, errlen, "%s: the state is not finite at t = %.17g s", who, a);
        return -4;
    }
    return 0;
}

static int not_finite(const char *who, double t, char *err, size_t errlen) {
    if (err && errlen) snprintf(err, errlen, "%s: the state became non-finite at t = %.17g s", who, t);
    return -4;
}

/* Cubic Hermite interpolation on [t0, t0 + h] from the end states and their derivatives, at
   s = (t - t0) / h in (0, 1): 4th-order accurate, like the RK4 steps themselves. */
static void hermite(const furuta_real *x0, const furuta_real *f0, const furuta_real *x1, const furuta_real *f1,
                    double h, double s, furuta_real *out) {
    const furuta_real sr = (furuta_real)s, hr = (furuta_real)h, s1 = 1 - sr;
    const furuta_real h00 = (1 + 2 * sr) * s1 * s1, h10 = sr * s1 * s1, h01 = sr * sr * (3 - 2 * sr),
                      h11 = -sr * sr * s1;
    int i;
    for (i = 0; i < NX; i++) out[i] = h00 * x0[i] + h01 * x1[i] + hr * (h10 * f0[i] + h11 * f1[i]);
}

/* RK4 steps of equal length h = (b - a) / ceil((b - a) / dt) <= dt over the whole segment, whatever
   the outputs; an output inside a step is interpolated (cubic Hermite), one on a step end is the
   state there. f(x) at a step end is the next step's first stage, so the interpolation costs at
   most one evaluation per segment (after its last step). */
FURUTA_INLINE_CALLS
int furuta_rk4_segment(furuta_real x[NX], double a, double b, const furuta_segment *seg,
                       const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                       const furuta_options *opt, furuta_stats *stats, char *err, size_t errlen) {
    furuta_real x0[NX], fa[NX], fb[NX], *f0 = fa, *f1 = fb, *swap;
    furuta_pre pre;
    double need, h;
    long k, n;
    int j, rc = check_segment("rk4", x, a, b, opt, err, errlen);
    if (rc) return rc;
    if (!(opt->dt > 0 && isfinite(opt->dt))) {
        if (err && errlen) snprintf(err, errlen, "rk4: dt must be a finite step > 0");
        return -1;
    }
    j = furuta_snap_outputs(x, a, times, m, out);
    if (furuta_segment_too_short(a, b)) return 0;
    /* the budget: the steps of length <= dt the segment needs (outputs are free) */
    need = ceil((b - a) / opt->dt - 1e-9);
    if (!(need <= (double)opt->max_steps)) {
        if (err && errlen) snprintf(err, errlen, "rk4: more than %ld steps between t = %g and %g s (dt = %g s)",
                                    opt->max_steps, a, b, opt->dt);
        return -2;
    }
    n = need < 1 ? 1 : (long)need;   /* need <= max_steps <= 1e9: no overflow in the conversion */
    h = (b - a) / (double)n;
    furuta_precompute(p, &pre);
    rhs(a, x, seg, &pre, f0, stats);
    for (k = 0; k < n; k++) {
        double t0 = a + (double)k * h, t1 = k + 1 == n ? b : a + (double)(k + 1) * h;
        int inside;
        memcpy(x0, x, sizeof x0);
        rk4_step_k1(t0, x, f0, seg, &pre, h, stats);
        if (!furuta_finite_state(x)) return not_finite("rk4", t1, err, errlen);
        inside = j < m && times[j] < t1;
        if (k + 1 < n || inside) rhs(t1, x, seg, &pre, f1, stats);
        for (; j < m && times[j] < t1; j++)
            hermite(x0, f0, x, f1, h, (times[j] - t0) / h, out + NX * j);
        for (; j < m && times[j] <= t1; j++)
            memcpy(out + NX * j, x, sizeof(furuta_real) * NX);
        swap = f0;   /* f(x) at the step's end is the next step's first stage */
        f0 = f1;
        f1 = swap;
    }
    for (; j < m; j++) memcpy(out + NX * j, x, sizeof(furuta_real) * NX);  /* (times past b) */
    return 0;
}

/* Dormand-Prince 5(4) tableau: the nodes C (times, double) and the weights (furuta_real: the
   state arithmetic is in the build's precision). */
#define R(v) ((furuta_real)(v))
static const double C2 = 1.0 / 5, C3 = 3.0 / 10, C4 = 4.0 / 5, C5 = 8.0 / 9;
static const furuta_real A21 = R(1.0 / 5);
static const furuta_real A31 = R(3.0 / 40), A32 = R(9.0 / 40);
static const furuta_real A41 = R(44.0 / 45), A42 = R(-56.0 / 15), A43 = R(32.0 / 9);
static const furuta_real A51 = R(19372.0 / 6561), A52 = R(-25360.0 / 2187), A53 = R(64448.0 / 6561), A54 = R(-212.0 / 729);
static const furuta_real A61 = R(9017.0 / 3168), A62 = R(-355.0 / 33), A63 = R(46732.0 / 5247), A64 = R(49.0 / 176),
                         A65 = R(-5103.0 / 18656);
static const furuta_real B1 = R(35.0 / 384), B3 = R(500.0 / 1113), B4 = R(125.0 / 192), B5 = R(-2187.0 / 6784), B6 = R(11.0 / 84);
static const furuta_real E1 = R(71.0 / 57600), E3 = R(-71.0 / 16695), E4 = R(71.0 / 1920), E5 = R(-17253.0 / 339200),
                         E6 = R(22.0 / 525), E7 = R(-1.0 / 40);

/* The continuous extension of Dormand-Prince 5(4) (Hairer, Norsett & Wanner, Solving Ordinary
   Differential Equations I, 2nd ed., sec. II.6, the dense output of their code DOPRI5): a
   polynomial of degree 4 in s = (t - t0) / h, 4th-order accurate, from the stages of the step
   (no extra evaluation; k7 = f(x1) is the next step's k1). */
static const furuta_real D1 = R(-12715105075.0 / 11282082432.0), D3 = R(87487479700.0 / 32700410799.0),
                         D4 = R(-10690763975.0 / 1880347072.0), D5 = R(701980252875.0 / 199316789632.0),
                         D6 = R(-1453857185.0 / 822651844.0), D7 = R(69997945.0 / 29380423.0);

#undef R

typedef struct {
    furuta_real r[5][NX];
} dopri_dense;

static void dopri_dense_init(dopri_dense *d, const furuta_real *x0, const furuta_real *x1, double h,
                             const furuta_real *k1, const furuta_real *k3, const furuta_real *k4,
                             const furuta_real *k5, const furuta_real *k6, const furuta_real *k7) {
    const furuta_real hr = (furuta_real)h;
    int i;
    for (i = 0; i < NX; i++) {
        furuta_real diff = x1[i] - x0[i], bspl = hr * k1[i] - diff;
        d->r[0][i] = x0[i];
        d->r[1][i] = diff;
        d->r[2][i] = bspl;
        d->r[3][i] = diff - hr * k7[i] - bspl;
        d->r[4][i] = hr * (D1 * k1[i] + D3 * k3[i] + D4 * k4[i] + D5 * k5[i] + D6 * k6[i] + D7 * k7[i]);
    }
}

static void dopri_dense_eval(const dopri_dense *d, double s, furuta_real *out) {
    const furuta_real sr = (furuta_real)s, s1 = 1 - sr;
    int i;
    for (i = 0; i < NX; i++)
        out[i] = d->r[0][i] + sr * (d->r[1][i] + s1 * (d->r[2][i] + sr * (d->r[3][i] + s1 * d->r[4][i])));
}

/* Adaptive DOPRI5 over [a, b]: the step size follows the error estimate only (the last step is
   cut to end on b); outputs inside a step come from the continuous extension, an output on a
   step end is the state there (so an output at b is exactly the state the segment ends in). */
FURUTA_INLINE_CALLS
int furuta_dopri_segment(furuta_real x[NX], double a, double b, const furuta_segment *seg,
                         const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                         const furuta_options *opt, furuta_stats *stats, char *err, size_t errlen) {
    furuta_real k1[NX], k2[NX], k3[NX], k4[NX], k5[NX], k6[NX], k7[NX], y[NX], ynew[NX];
    double t = a, h, span = b - a;
    furuta_real hr;   /* h in the precision of the state arithmetic */
    furuta_pre pre;
    long steps = 0;   /* the budget: every attempted step, accepted or rejected */
    int i, j, rc = check_segment("dopri", x, a, b, opt, err, errlen), blew_up = 0;
    if (rc) return rc;
    j = furuta_snap_outputs(x, a, times, m, out);
    if (furuta_segment_too_short(a, b)) return 0;
    furuta_precompute(p, &pre);
    rhs(t, x, seg, &pre, k1, stats);
    if (!furuta_finite_state(k1)) return not_finite("dopri", t, err, errlen);
    /* initial step: h = 0.01 |x| / |f| in the scaled norm (Hairer's first guess), capped */
    {
        double d0 = 0, d1 = 0;
        for (i = 0; i < NX; i++) {
            double sc = opt->atol + opt->rtol * fabs((double)x[i]);
            d0 += ((double)x[i] / sc) * ((double)x[i] / sc);
            d1 += ((double)k1[i] / sc) * ((double)k1[i] / sc);
        }
        h = (d0 < 1e-10 || d1 < 1e-10 || !isfinite(d1)) ? 1e-6 : 0.01 * sqrt(d0 / d1);
        if (h > span) h = span;
    }
    while (b - t > snap_distance(t)) {   /* a remainder within the snap distance: the state is at b */
        double err_norm = 0;
        int last = 0;
        if (steps >= opt->max_steps) {
            if (err && errlen) snprintf(err, errlen, "dopri: more than %ld steps between t = %g and %g s",
                                        opt->max_steps, a, b);
            return -2;
        }
        if (t + h >= b - 1e-12 * (fabs(b) + 1)) { h = b - t; last = 1; }
        if (h < 1e-14 * (fabs(t) + 1)) {
            if (blew_up) return not_finite("dopri", t, err, errlen);
            if (err && errlen) snprintf(err, errlen, "dopri: step size underflow at t = %.17g s", t);
            return -3;
        }
        steps++;
        hr = (furuta_real)h;
        for (i = 0; i < NX; i++) y[i] = x[i] + hr * (A21 * k1[i]);
        rhs(t + C2 * h, y, seg, &pre, k2, stats);
        for (i = 0; i < NX; i++) y[i] = x[i] + hr * (A31 * k1[i] + A32 * k2[i]);
        rhs(t + C3 * h, y, seg, &pre, k3, stats);
        for (i = 0; i < NX; i++) y[i] = x[i] + hr * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i]);
        rhs(t + C4 * h, y, seg, &pre, k4, stats);
        for (i = 0; i < NX; i++)
            y[i] = x[i] + hr * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i]);
        rhs(t + C5 * h, y, seg, &pre, k5, stats);
        for (i = 0; i < NX; i++)
            y[i] = x[i] + hr * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]);
        rhs(t + h, y, seg, &pre, k6, stats);
        for (i = 0; i < NX; i++)
            ynew[i] = x[i] + hr * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i]);
        rhs(t + h, ynew, seg, &pre, k7, stats);
        for (i = 0; i < NX; i++) {
            double e = h * (double)(E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]);
            double big = fabs((double)x[i]) > fabs((double)ynew[i]) ? fabs((double)x[i]) : fabs((double)ynew[i]);
            double sc = opt->atol + opt->rtol * big;
            err_norm += (e / sc) * (e / sc);
        }
        err_norm = sqrt(err_norm / NX);
        /* a non-finite trial state or derivative is a rejected step, never an accepted one */
        blew_up = !(isfinite(err_norm) && furuta_finite_state(ynew) && furuta_finite_state(k7));
        if (!blew_up && err_norm <= 1.0) {
            double fac, t_new = last ? b : t + h;
            if (j < m && times[j] < t_new) {
                dopri_dense d;
                dopri_dense_init(&d, x, ynew, h, k1, k3, k4, k5, k6, k7);
                for (; j < m && times[j] < t_new; j++) dopri_dense_eval(&d, (times[j] - t) / h, out + NX * j);
            }
            for (; j < m && times[j] <= t_new; j++) memcpy(out + NX * j, ynew, sizeof ynew);
            t = t_new;
            memcpy(x, ynew, sizeof ynew);
            memcpy(k1, k7, sizeof k7); /* first same as last */
            stats->steps++;
            fac = err_norm > 0 ? 0.9 * pow(err_norm, -0.2) : 5.0;
            h *= fac > 5.0 ? 5.0 : fac < 0.2 ? 0.2 : fac;
        } else {
            double fac = blew_up ? 0.2 : 0.9 * pow(err_norm, -0.2);
            stats->rejected++;
            h *= fac < 0.2 ? 0.2 : fac;
        }
    }
    for (; j < m; j++) memcpy(out + NX * j, x, sizeof(furuta_real) * NX);  /* on b, within the snap distance */
    return 0;
}

void furuta_energy_rows(const furuta_real *x, long n, const furuta_real p[FURUTA_NP], furuta_real *energy) {
    long i;
    for (i = 0; i < n; i++) energy[i] = furuta_energy(x + NX * i, p);
}
