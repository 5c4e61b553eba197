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
@@WRAPPED_ERROR@@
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
    return fabs((double)x[@@NQ@@]) > (double)r->spin_rate && fabs((double)u_applied) >= u_max
           && (double)u_applied * (double)x[@@NQ@@] > 0;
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
        if (rc == 0 && !(@@FINITE_X_LOOP@@)) {
            if (err && errlen) snprintf(err, errlen, "closed loop: the state became non-finite at t = %g s", b);
            rc = -4;
        }
    }
    return rc;
}

/* ---- runs in lockstep on rk4 ----
   As in a batch (furuta_simulate.c), BASIN_LANES runs step together, stage by stage, so the core
   overlaps their independent dependency chains. A lane whose run is decided takes the next run,
   so the lanes' samples differ; each lane does, operation for operation, what one_run does (the
   same samples, steps and stats), so every run's result is the same bit for bit. An interval
   one_run's integrator would treat otherwise (another step count, a too short or over-budget
   interval, a non-finite state) and a controller with outside state (FURUTA_CTRL_EXTERNAL) go
   through one_run itself. */
#define BASIN_LANES 4
/* runs per pass of basin_runs_lanes: its redo marks live on the stack */
#define BASIN_REDO_CHUNK 4096

typedef struct {
    long run, k, n, hold, held, spun, saturated;
    int active;
    furuta_controller_state s;
    furuta_real *x;
    double a, b;
    furuta_real u;         /* the applied input over [a, b] */
    furuta_stats stats;    /* this run's, added to the caller's when it ends */
} basin_lane;

/* The controller's sample at t_k = k dt of lane L: 1 if the run is decided there (or ran out of
   samples), else 0 with the interval [a, b] and its input set. */
static int lane_sample(basin_lane *L, const furuta_real p[FURUTA_NP], const furuta_controller *c, double t_final,
                       const furuta_basin_rules *rules, double *t_stop, int *decision) {
    furuta_real u, tau;
    if (L->k >= L->n) return 1;   /* t_stop and decision: FURUTA_DECIDED_AT_END at t_final */
    L->a = (double)L->k * (double)c->dt;
    L->b = (double)(L->k + 1) * (double)c->dt;
    u = furuta_controller_step(c, &L->s, p, L->x);
    if (L->b > t_final) L->b = t_final;
    furuta_actuator(L->x, u, p, &L->u, &tau);
    if (rules && rules->enabled) {
        if (caught(rules, c, L->s.mode, L->x, L->n - L->k)) {
            *decision = FURUTA_DECIDED_CAUGHT;
            *t_stop = L->a;
            return 1;
        }
        L->spun = spinning(rules, p, L->u, L->x) ? L->spun + 1 : 0;
        if (L->spun >= L->hold) {
            *decision = FURUTA_DECIDED_FALLEN;
            *t_stop = L->a;
            return 1;
        }
        L->saturated = fabs((double)L->u) >= (double)p[FURUTA_P_u_max] ? L->saturated + 1 : 0;
        if (L->held > 0 && L->saturated >= L->held) {
            *decision = FURUTA_DECIDED_SATURATED;
            *t_stop = L->a;
            return 1;
        }
    }
    return 0;
}

static void lane_start(basin_lane *L, long run, const furuta_real *x0, const furuta_controller *c,
                       double t_final, const furuta_basin_rules *rules, furuta_real *x_final, double *t_stop,
                       int *decision) {
    L->run = run;
    L->k = 0;
    L->n = furuta_closed_loop_samples(t_final, (double)c->dt);
    L->hold = rules && rules->spin_hold > 0 ? (long)ceil(rules->spin_hold / (double)c->dt - 1e-9) : 1;
    L->held = rules && rules->saturated_hold > 0 ? (long)ceil(rules->saturated_hold / (double)c->dt - 1e-9) : 0;
    L->spun = L->saturated = 0;
    L->x = x_final + NX * run;
    memcpy(L->x, x0 + NX * run, sizeof(furuta_real) * NX);
    memset(&L->stats, 0, sizeof L->stats);
    furuta_controller_reset(c, &L->s, L->x);
    decision[run] = FURUTA_DECIDED_AT_END;
    t_stop[run] = t_final;
    L->active = 1;
}

/* furuta_rk4_segment over each lane's [a, b] with its input, the lanes in lockstep. 0, or -1 (and
   nothing changed) when a lane's interval is not the plain case this handles: then each lane's
   interval goes through furuta_rk4_segment. bad[l]: the state became non-finite. */
FURUTA_INLINE_CALLS
static int rk4_interval_lanes(int w, basin_lane *const lane[], const furuta_pre *pre0, const furuta_options *opt,
                              int bad[]) {
    furuta_real fa[BASIN_LANES][NX], fb[BASIN_LANES][NX], y[BASIN_LANES][NX], k2[BASIN_LANES][NX],
        k3[BASIN_LANES][NX], k4[BASIN_LANES][NX], half[BASIN_LANES], full[BASIN_LANES], sixth[BASIN_LANES];
    furuta_real(*f0)[NX] = fa, (*f1)[NX] = fb, (*swap)[NX];
    furuta_pre pre[BASIN_LANES];
    double need0 = 0;
    long k, steps;
    int i, l;
    if (!(opt->dt > 0 && isfinite(opt->dt)) || !(opt->max_steps >= 1)) return -1;
    for (l = 0; l < w; l++) {
        const double a = lane[l]->a, b = lane[l]->b;
        double need;
        if (!(isfinite(a) && isfinite(b) && b >= a) || !furuta_finite_state(lane[l]->x)
            || furuta_segment_too_short(a, b) || b - a <= FURUTA_BREAKPOINT_SNAP * (fabs(a) > 1.0 ? fabs(a) : 1.0))
            return -1;
        need = ceil((b - a) / opt->dt - 1e-9);
        if (!(need <= (double)opt->max_steps) || (l > 0 && need != need0)) return -1;
        need0 = need;
    }
    steps = need0 < 1 ? 1 : (long)need0;
    for (l = 0; l < w; l++) {
        const double h = (lane[l]->b - lane[l]->a) / (double)steps;
        half[l] = (furuta_real)(h / 2);
        full[l] = (furuta_real)h;
        sixth[l] = (furuta_real)(h / 6);
        pre[l] = *pre0;   /* furuta_precompute(p): the same p for every run */
        furuta_fd_pre(lane[l]->x, lane[l]->u, &pre[l], f0[l]);
        lane[l]->stats.rhs_evals++;
        bad[l] = 0;
    }
    for (k = 0; k < steps; k++) {
        for (l = 0; l < w; l++) {
            for (i = 0; i < NX; i++) y[l][i] = lane[l]->x[i] + half[l] * f0[l][i];
            furuta_fd_pre(y[l], lane[l]->u, &pre[l], k2[l]);
        }
        for (l = 0; l < w; l++) {
            for (i = 0; i < NX; i++) y[l][i] = lane[l]->x[i] + half[l] * k2[l][i];
            furuta_fd_pre(y[l], lane[l]->u, &pre[l], k3[l]);
        }
        for (l = 0; l < w; l++) {
            for (i = 0; i < NX; i++) y[l][i] = lane[l]->x[i] + full[l] * k3[l][i];
            furuta_fd_pre(y[l], lane[l]->u, &pre[l], k4[l]);
        }
        for (l = 0; l < w; l++) {
            furuta_real *x = lane[l]->x;
            for (i = 0; i < NX; i++) x[i] += sixth[l] * (f0[l][i] + 2 * k2[l][i] + 2 * k3[l][i] + k4[l][i]);
            if (!furuta_finite_state(x)) bad[l] = 1;
            lane[l]->stats.rhs_evals += 3;
            lane[l]->stats.steps++;
        }
        if (k + 1 < steps) {   /* the next step's first stage (the output at b needs none) */
            for (l = 0; l < w; l++) {
                furuta_fd_pre(lane[l]->x, lane[l]->u, &pre[l], f1[l]);
                lane[l]->stats.rhs_evals++;
            }
        }
        swap = f0;
        f0 = f1;
        f1 = swap;
    }
    return 0;
}

static void add_stats(furuta_stats *to, const furuta_stats *from) {
    to->steps += from->steps;
    to->rhs_evals += from->rhs_evals;
    to->jac_evals += from->jac_evals;
    to->rejected += from->rejected;
}

/* The runs of furuta_basin_runs on rk4, BASIN_LANES at a time. redo[i] = 1: run i must go through
   one_run (its state became non-finite inside an interval). */
static void basin_runs_lanes(long n, const furuta_real *x0, const furuta_real p[FURUTA_NP],
                             const furuta_controller *c, double t_final, const furuta_options *opt,
                             const furuta_basin_rules *rules, furuta_real *x_final, double *t_stop,
                             int *decision, int *rc, unsigned char *redo, furuta_stats *stats, char *err,
                             size_t errlen) {
    basin_lane lanes[BASIN_LANES];
    furuta_pre pre0;
    long next = 0;
    int l;
    furuta_precompute(p, &pre0);
    for (l = 0; l < BASIN_LANES; l++) lanes[l].active = 0;
    for (;;) {
        basin_lane *go[BASIN_LANES];
        int w = 0, bad[BASIN_LANES];
        /* every lane to its next interval: a decided run ends and the lane takes the next one */
        for (l = 0; l < BASIN_LANES; l++) {
            basin_lane *L = &lanes[l];
            for (;;) {
                if (!L->active) {
                    if (next >= n) break;
                    lane_start(L, next++, x0, c, t_final, rules, x_final, t_stop, decision);
                }
                if (!lane_sample(L, p, c, t_final, rules, t_stop + L->run, decision + L->run)) break;
                rc[L->run] = 0;
                add_stats(stats, &L->stats);
                L->active = 0;
            }
            if (L->active) go[w++] = L;
        }
        if (w == 0) return;
        if (rk4_interval_lanes(w, go, &pre0, opt, bad) != 0) {
            for (l = 0; l < w; l++) {   /* one_run's integrator call, lane by lane */
                furuta_segment seg;
                furuta_real out[NX];
                double b = go[l]->b;
                seg.start = go[l]->a;
                seg.end = b;
                seg.offset = (double)go[l]->u;
                seg.amp = 0;
                seg.freq = 0;
                bad[l] = furuta_rk4_segment(go[l]->x, go[l]->a, b, &seg, p, &b, 1, out, opt, &go[l]->stats,
                                            err, errlen);
            }
            for (l = 0; l < w; l++) {
                if (bad[l] == 0) continue;
                rc[go[l]->run] = bad[l];   /* as one_run: the run ends with the integrator's code */
                add_stats(stats, &go[l]->stats);
                go[l]->active = 0;
                bad[l] = 0;
            }
        }
        for (l = 0; l < w; l++) {
            basin_lane *L = go[l];
            const furuta_real *x = L->x;
            if (!L->active) continue;
            if (bad[l]) {   /* one_run returns inside the interval: it says so itself */
                redo[L->run] = 1;
                L->active = 0;
                continue;
            }
            if (!(@@FINITE_X_LANE@@)) {
                if (err && errlen)
                    snprintf(err, errlen, "closed loop: the state became non-finite at t = %g s", L->b);
                rc[L->run] = -4;
                add_stats(stats, &L->stats);
                L->active = 0;
                continue;
            }
            L->k++;
        }
    }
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
    if (opt->method == FURUTA_RK4 && c->kind != FURUTA_CTRL_EXTERNAL) {
        /* the runs to redo through one_run, marked per pass (no heap: furuta_basin.h) */
        unsigned char redo[BASIN_REDO_CHUNK];
        long start;
        for (start = 0; start < n; start += BASIN_REDO_CHUNK) {
            long m = n - start < BASIN_REDO_CHUNK ? n - start : BASIN_REDO_CHUNK;
            memset(redo, 0, (size_t)m);
            basin_runs_lanes(m, x0 + NX * start, p, c, t_final, opt, rules, x_final + NX * start, t_stop + start,
                             decision + start, rc + start, redo, stats, err, errlen);
            for (i = 0; i < m; i++)
                if (redo[i])
                    rc[start + i] = one_run(x0 + NX * (start + i), p, c, t_final, opt, rules,
                                            x_final + NX * (start + i), t_stop + start + i,
                                            decision + start + i, stats, err, errlen);
        }
        for (i = 0; i < n; i++)
            if (rc[i] != 0) failed++;
        return failed;
    }
    for (i = 0; i < n; i++) {
        rc[i] = one_run(x0 + NX * i, p, c, t_final, opt, rules, x_final + NX * i, t_stop + i, decision + i,
                        stats, err, errlen);
        if (rc[i] != 0) failed++;
    }
    return failed;
}
