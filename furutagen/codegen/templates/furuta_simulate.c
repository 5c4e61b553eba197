/* @@BANNER@@ */
/* furuta_simulate: a whole run over the input's segments on the chosen integrator (restarting at
   every breakpoint), and furuta_simulate_many, a batch of runs in one call. It stands above the
   integrators (furuta_integrators.c) and IDAS (furuta_idas.c); neither calls back into it. */
#include "furuta.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NX FURUTA_NX

int furuta_simulate(const furuta_real x0[NX], const furuta_real p[FURUTA_NP], const furuta_torque *torque,
                    double t_final, int n, const furuta_options *opt, furuta_real *out,
                    furuta_stats *stats, char *err, size_t errlen) {
    furuta_real x[NX];
    double *grid;
    int s, i, i0 = 1, rc = 0;
    memset(stats, 0, sizeof *stats);
    if (n < 2 || !(t_final > 0 && isfinite(t_final))) {
        if (err && errlen) snprintf(err, errlen, "need n >= 2 points and a finite t_final > 0");
        return -1;
    }
    if (!isfinite(t_final * (double)(n - 1))) {
        if (err && errlen) snprintf(err, errlen, "t_final = %g s on %d points overflows the time grid", t_final, n);
        return -1;
    }
    grid = (double *)malloc(sizeof(double) * (size_t)n);
    if (!grid) {
        if (err && errlen) snprintf(err, errlen, "out of memory");
        return -1;
    }
    for (i = 0; i < n; i++) grid[i] = i == n - 1 ? t_final : t_final * (double)i / (double)(n - 1);
    memcpy(x, x0, sizeof x);
    memcpy(out, x0, sizeof x);
#if FURUTA_HAVE_IDAS
    furuta_idas *idas = NULL;
    if (opt->method == FURUTA_IDAS && !(idas = furuta_idas_new(opt, err, errlen))) {
        free(grid);
        return -1;
    }
#endif
    for (s = 0; s < torque->n && rc == 0; s++) {
        const furuta_segment *seg = &torque->seg[s];
        double a = seg->start > 0 ? seg->start : 0.0, b = seg->end < t_final ? seg->end : t_final;
        int i1 = i0, m;
        if (!(b > a)) continue;
        while (i1 < n && grid[i1] <= b) i1++;  /* outputs in (a, b] */
        m = i1 - i0;
        /* outputs on top of the breakpoint take the state there; a too short segment is skipped
           (the segment functions do the same: this keeps IDAS from re-initializing for nothing) */
        i0 += furuta_snap_outputs(x, a, grid + i0, m, out + NX * i0);
        m = i1 - i0;
        if (furuta_segment_too_short(a, b)) continue;
        switch (opt->method) {
        case FURUTA_DOPRI:
            rc = furuta_dopri_segment(x, a, b, seg, p, grid + i0, m, out + NX * i0, opt, stats, err, errlen);
            break;
        case FURUTA_RK4:
            rc = furuta_rk4_segment(x, a, b, seg, p, grid + i0, m, out + NX * i0, opt, stats, err, errlen);
            break;
#if FURUTA_HAVE_IDAS
        case FURUTA_IDAS:
            rc = furuta_idas_run(idas, x, a, b, seg, p, grid + i0, m, out + NX * i0, stats, err, errlen);
            break;
#endif
        default:
            if (err && errlen) snprintf(err, errlen, "this method is not available in this build");
            rc = -1;
        }
        i0 = i1;
    }
#if FURUTA_HAVE_IDAS
    furuta_idas_free(idas);
#endif
    if (rc == 0 && i0 != n) {
        if (err && errlen) snprintf(err, errlen, "the input segments do not cover [0, %g] s", t_final);
        rc = -1;
    }
    for (i = 0; rc == 0 && i < n; i++)
        if (!furuta_finite_state(out + NX * i)) {
            if (err && errlen) snprintf(err, errlen, "the state became non-finite at t = %.17g s", grid[i]);
            rc = -4;
        }
    free(grid);
    return rc;
}

/* ---- a batch on rk4: runs in lockstep ----
   Runs of one batch share the input, the options and the output grid, so on rk4 their steps,
   times and outputs are the same for every run: only x0 and p differ. FURUTA_LANES runs step
   together, stage by stage: their evaluations are independent, so the core overlaps one run's
   dependency chain (the angle polynomial, the division, the stage update) with another's, where
   a single run waits on its own. Every run does the same operations in the same order as
   furuta_simulate, so its rows and stats are the same bit for bit; a run that fails (a state
   that becomes non-finite) or any argument furuta_simulate would refuse is run again by
   furuta_simulate, which gives its reason. */
#define FURUTA_LANES 4

static furuta_real lane_input(const furuta_segment *seg, double t) {
    return (furuta_real)(seg->amp == 0 ? seg->offset : furuta_segment_value(seg, t));
}

/* furuta_rk4_segment for w runs at once (x[l], p[l], out[l]); bad[l] set for a run that is not
   finite. Returns -1 if furuta_rk4_segment would refuse the arguments themselves. */
FURUTA_INLINE_CALLS
static int rk4_segment_lanes(int w, furuta_real x[][NX], double a, double b, const furuta_segment *seg,
                             const furuta_real *const p[], const double *times, int m, furuta_real *const out[],
                             const furuta_options *opt, furuta_stats *stats, int bad[]) {
    furuta_real x0[FURUTA_LANES][NX], fa[FURUTA_LANES][NX], fb[FURUTA_LANES][NX], y[FURUTA_LANES][NX],
        k2[FURUTA_LANES][NX], k3[FURUTA_LANES][NX], k4[FURUTA_LANES][NX];
    furuta_real(*f0)[NX] = fa, (*f1)[NX] = fb, (*swap)[NX];
    furuta_pre pre[FURUTA_LANES];
    double need, h;
    long k, n;
    int i, j = 0, l;
    if (!(isfinite(a) && isfinite(b) && b >= a) || !(opt->max_steps >= 1) || !(opt->dt > 0 && isfinite(opt->dt)))
        return -1;
    for (l = 0; l < w; l++) {
        if (!furuta_finite_state(x[l])) bad[l] = 1;
        j = furuta_snap_outputs(x[l], a, times, m, out[l]);   /* the same j for every run */
    }
    if (furuta_segment_too_short(a, b)) return 0;
    need = ceil((b - a) / opt->dt - 1e-9);
    if (!(need <= (double)opt->max_steps)) return -1;
    n = need < 1 ? 1 : (long)need;
    h = (b - a) / (double)n;
    {
        const furuta_real half = (furuta_real)(h / 2), full = (furuta_real)h, sixth = (furuta_real)(h / 6);
        const furuta_real u_a = lane_input(seg, a);
        for (l = 0; l < w; l++) {
            furuta_precompute(p[l], &pre[l]);
            furuta_fd_pre(x[l], u_a, &pre[l], f0[l]);
        }
        stats->rhs_evals++;
        for (k = 0; k < n; k++) {
            double t0 = a + (double)k * h, t1 = k + 1 == n ? b : a + (double)(k + 1) * h;
            const furuta_real u_mid = lane_input(seg, t0 + h / 2), u_end = lane_input(seg, t0 + h);
            int inside;
            memcpy(x0, x, sizeof(furuta_real) * NX * (size_t)w);
            /* rk4_step_k1 of furuta_integrators.c, operation for operation, stage by stage over
               the runs: consecutive evaluations are independent, so they overlap in the core */
            for (l = 0; l < w; l++) {
                for (i = 0; i < NX; i++) y[l][i] = x[l][i] + half * f0[l][i];
                furuta_fd_pre(y[l], u_mid, &pre[l], k2[l]);
            }
            for (l = 0; l < w; l++) {
                for (i = 0; i < NX; i++) y[l][i] = x[l][i] + half * k2[l][i];
                furuta_fd_pre(y[l], u_mid, &pre[l], k3[l]);
            }
            for (l = 0; l < w; l++) {
                for (i = 0; i < NX; i++) y[l][i] = x[l][i] + full * k3[l][i];
                furuta_fd_pre(y[l], u_end, &pre[l], k4[l]);
            }
            for (l = 0; l < w; l++) {
                for (i = 0; i < NX; i++) x[l][i] += sixth * (f0[l][i] + 2 * k2[l][i] + 2 * k3[l][i] + k4[l][i]);
                if (!furuta_finite_state(x[l])) bad[l] = 1;
            }
            stats->rhs_evals += 3;
            stats->steps++;
            inside = j < m && times[j] < t1;
            if (k + 1 < n || inside) {
                const furuta_real u1 = lane_input(seg, t1);
                for (l = 0; l < w; l++) furuta_fd_pre(x[l], u1, &pre[l], f1[l]);
                stats->rhs_evals++;
            }
            for (; j < m && times[j] < t1; j++) {
                const double s = (times[j] - t0) / h;
                const furuta_real sr = (furuta_real)s, hr = (furuta_real)h, s1 = 1 - sr;
                const furuta_real h00 = (1 + 2 * sr) * s1 * s1, h10 = sr * s1 * s1, h01 = sr * sr * (3 - 2 * sr),
                                  h11 = -sr * sr * s1;
                for (l = 0; l < w; l++)   /* the cubic Hermite of furuta_integrators.c */
                    for (i = 0; i < NX; i++)
                        out[l][NX * j + i] = h00 * x0[l][i] + h01 * x[l][i] + hr * (h10 * f0[l][i] + h11 * f1[l][i]);
            }
            for (; j < m && times[j] <= t1; j++)
                for (l = 0; l < w; l++) memcpy(out[l] + NX * j, x[l], sizeof(furuta_real) * NX);
            swap = f0;
            f0 = f1;
            f1 = swap;
        }
    }
    for (; j < m; j++)
        for (l = 0; l < w; l++) memcpy(out[l] + NX * j, x[l], sizeof(furuta_real) * NX);
    return 0;
}

/* furuta_simulate on rk4 for w runs: their n-row outputs in work[l]. 0 if every argument was
   good (a run with bad[l] set failed: furuta_simulate says why), -1 if furuta_simulate would
   refuse the call itself. */
static int simulate_rk4_lanes(int w, const furuta_real *const x0[], const furuta_real *const p[],
                              const furuta_torque *torque, double t_final, int n, const double *grid,
                              const furuta_options *opt, furuta_real *const work[], furuta_stats *stats,
                              int bad[]) {
    furuta_real x[FURUTA_LANES][NX];
    furuta_real *out[FURUTA_LANES];
    int s, i, l, i0 = 1;
    memset(stats, 0, sizeof *stats);
    for (l = 0; l < w; l++) {
        memcpy(x[l], x0[l], sizeof x[l]);
        memcpy(work[l], x0[l], sizeof x[l]);
        bad[l] = 0;
    }
    for (s = 0; s < torque->n; s++) {
        const furuta_segment *seg = &torque->seg[s];
        double a = seg->start > 0 ? seg->start : 0.0, b = seg->end < t_final ? seg->end : t_final;
        int i1 = i0, m, snapped = 0;
        if (!(b > a)) continue;
        while (i1 < n && grid[i1] <= b) i1++;
        m = i1 - i0;
        for (l = 0; l < w; l++) snapped = furuta_snap_outputs(x[l], a, grid + i0, m, work[l] + NX * i0);
        i0 += snapped;
        m = i1 - i0;
        if (furuta_segment_too_short(a, b)) continue;
        for (l = 0; l < w; l++) out[l] = work[l] + NX * i0;
        if (rk4_segment_lanes(w, x, a, b, seg, p, grid + i0, m, out, opt, stats, bad) != 0) return -1;
        i0 = i1;
    }
    if (i0 != n) return -1;
    for (l = 0; l < w; l++)
        for (i = 0; !bad[l] && i < n; i++)
            if (!furuta_finite_state(work[l] + NX * i)) bad[l] = 1;
    return 0;
}

/* Run i's kept rows (and their energies) from its n-row output */
static void keep_run(long i, const furuta_real *p, const furuta_real *run, const long *rows, long nrows,
                     furuta_real *out, furuta_real *energy) {
    furuta_real *kept = out + (size_t)NX * (size_t)nrows * (size_t)i;
    long r;
    for (r = 0; r < nrows; r++) memcpy(kept + NX * r, run + NX * rows[r], sizeof(furuta_real) * NX);
    if (energy) furuta_energy_rows(kept, nrows, p, energy + (size_t)nrows * (size_t)i);
}

long furuta_simulate_many(long nruns, const furuta_real *x0s, const furuta_real *ps,
                          const furuta_torque *torque, double t_final, int n, const furuta_options *opt,
                          const long *rows, long nrows, furuta_real *work, furuta_real *out,
                          furuta_real *energy, furuta_stats *stats, int *rc, char *err, size_t errlen) {
    long i = 0, failed = 0;
    double *grid = NULL;
    furuta_real *lanes = NULL;
    /* rk4 in lockstep: the shared grid of furuta_simulate and one n-row output per lane */
    if (opt->method == FURUTA_RK4 && nruns > 1 && n >= 2 && t_final > 0 && isfinite(t_final)
        && isfinite(t_final * (double)(n - 1))) {
        grid = (double *)malloc(sizeof(double) * (size_t)n);
        lanes = (furuta_real *)malloc(sizeof(furuta_real) * NX * (size_t)n * FURUTA_LANES);
        if (grid && lanes) {
            int g;
            for (g = 0; g < n; g++) grid[g] = g == n - 1 ? t_final : t_final * (double)g / (double)(n - 1);
        } else {
            free(grid);
            free(lanes);
            grid = NULL;
            lanes = NULL;
        }
    }
    while (i < nruns) {
        int w = 1, l, bad[FURUTA_LANES] = {0};
        if (lanes) {
            const furuta_real *x0[FURUTA_LANES], *p[FURUTA_LANES];
            furuta_real *run[FURUTA_LANES];
            furuta_stats group;
            w = nruns - i < FURUTA_LANES ? (int)(nruns - i) : FURUTA_LANES;
            for (l = 0; l < w; l++) {
                x0[l] = x0s + (size_t)NX * (size_t)(i + l);
                p[l] = ps + (size_t)FURUTA_NP * (size_t)(i + l);
                run[l] = lanes + (size_t)NX * (size_t)n * (size_t)l;
            }
            if (simulate_rk4_lanes(w, x0, p, torque, t_final, n, grid, opt, run, &group, bad) == 0) {
                for (l = 0; l < w; l++) {
                    if (bad[l]) continue;   /* furuta_simulate below, for its reason */
                    stats[i + l] = group;
                    rc[i + l] = 0;
                    keep_run(i + l, p[l], run[l], rows, nrows, out, energy);
                }
            } else {
                for (l = 0; l < w; l++) bad[l] = 1;
            }
        } else {
            bad[0] = 1;
        }
        for (l = 0; l < w; l++) {
            const long r = i + l;
            const furuta_real *p = ps + (size_t)FURUTA_NP * (size_t)r;
            char *why = err ? err + errlen * (size_t)r : NULL;
            if (!bad[l]) continue;
            rc[r] = furuta_simulate(x0s + (size_t)NX * (size_t)r, p, torque, t_final, n, opt, work, stats + r,
                                    why, why ? errlen : 0);
            if (rc[r] != 0) {
                failed++;
                continue;
            }
            keep_run(r, p, work, rows, nrows, out, energy);
        }
        i += w;
    }
    free(grid);
    free(lanes);
    return failed;
}
