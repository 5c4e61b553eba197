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

long furuta_simulate_many(long nruns, const furuta_real *x0s, const furuta_real *ps,
                          const furuta_torque *torque, double t_final, int n, const furuta_options *opt,
                          const long *rows, long nrows, furuta_real *work, furuta_real *out,
                          furuta_real *energy, furuta_stats *stats, int *rc, char *err, size_t errlen) {
    long i, r, failed = 0;
    for (i = 0; i < nruns; i++) {
        const furuta_real *p = ps + (size_t)FURUTA_NP * (size_t)i;
        furuta_real *kept = out + (size_t)NX * (size_t)nrows * (size_t)i;
        char *why = err ? err + errlen * (size_t)i : NULL;
        rc[i] = furuta_simulate(x0s + (size_t)NX * (size_t)i, p, torque, t_final, n, opt, work, stats + i,
                                why, why ? errlen : 0);
        if (rc[i] != 0) {
            failed++;
            continue;
        }
        for (r = 0; r < nrows; r++) memcpy(kept + NX * r, work + NX * rows[r], sizeof(furuta_real) * NX);
        if (energy) furuta_energy_rows(kept, nrows, p, energy + (size_t)nrows * (size_t)i);
    }
    return failed;
}
