/* @@BANNER@@ */
/*
 * furuta_env.c - the stepping loops of furutagen's Gymnasium environments (furutagen.envs):
 * one control period = n classic RK4 steps of length h (furuta_rk4_step) with the input held,
 * for one state or for a batch of states in one call. Built by furutagen.codegen.cbuild with
 * hidden visibility: only these functions are exported.
 */
#include <math.h>
#include <string.h>

#include "furuta.h"

#define ENV_EXPORT __attribute__((visibility("default")))

ENV_EXPORT int furuta_env_step(furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
                               furuta_real h, int n);
ENV_EXPORT int furuta_env_step_batch(int count, furuta_real *X, const furuta_real *U, const furuta_real *P,
                                     int p_stride, furuta_real h, int n, int *finite);

/* x (in/out) after n RK4 steps of h under the input u; 0, or -1 if the state is not finite. */
int furuta_env_step(furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP], furuta_real h, int n) {
    furuta_real y[FURUTA_NX];
    int k, i;
    for (k = 0; k < n; k++) {
        furuta_rk4_step(x, u, p, h, y);
        memcpy(x, y, sizeof y);
    }
    for (i = 0; i < FURUTA_NX; i++)
        if (!isfinite(x[i])) return -1;
    return 0;
}

/* The rows of X (count x 4, row-major, in/out) each stepped as furuta_env_step under U[j] with
   the parameters P + j * p_stride (p_stride 0: one vector for all). finite[j] = 1 if row j is
   finite afterwards. Returns the number of rows that are not. */
int furuta_env_step_batch(int count, furuta_real *X, const furuta_real *U, const furuta_real *P, int p_stride,
                          furuta_real h, int n, int *finite) {
    int j, bad = 0;
    for (j = 0; j < count; j++) {
        int ok = furuta_env_step(X + (size_t)j * FURUTA_NX, U[j], P + (size_t)j * (size_t)p_stride, h, n) == 0;
        if (finite) finite[j] = ok;
        bad += !ok;
    }
    return bad;
}
