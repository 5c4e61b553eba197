/* @@BANNER@@ */
/*
 * furuta_env.c - the stepping loops of furutagen's Gymnasium environments (furutagen.envs):
 * one control period = n classic RK4 steps of length h (furuta_rk4_step) with the input held,
 * for one state or for a batch of states in one call. Built by furutagen.codegen.cbuild with
 * hidden visibility: only these functions are exported.
 *
 * The single environment calls furuta_env_run(env, u) once per step: the loop, the observation
 * (in the environment's sign convention) and the info values in one foreign call, so that the
 * Python side of a step does only the reward, the termination and the info dict.
 */
#include <math.h>
#include <string.h>

#include "furuta.h"

#define ENV_EXPORT __attribute__((visibility("default")))

/* One single environment's buffers and settings (furutagen.envs.core.EnvContext mirrors it). */
typedef struct {
    furuta_real *x;           /* state (theta0, theta1, dtheta0, dtheta1), in/out, furutagen's signs */
    const furuta_real *p;     /* parameters (FURUTA_NP) */
    furuta_real h;            /* RK4 step, s */
    int n;                    /* RK4 steps per control period */
    int quanser;              /* 1: alpha = -theta1, dalpha = -dtheta1 in obs and aux */
    int angles;               /* 0: obs (cos th0, sin th0, cos a, sin a, d0, da); 1: (th0, wrap(a), d0, da) */
    furuta_real max_rate;     /* the observed rates are clipped to +-max_rate */
    float *obs;               /* out: 6 (angles 0) or 4 (angles 1) values */
    furuta_real *aux;         /* out: th0, a, d0, da (convention), u applied, tau, energy, wrap(a) */
} furuta_env;

ENV_EXPORT int furuta_env_step(furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
                               furuta_real h, int n);
ENV_EXPORT int furuta_env_step_batch(int count, furuta_real *X, const furuta_real *U, const furuta_real *P,
                                     int p_stride, furuta_real h, int n, int *finite);
ENV_EXPORT int furuta_env_observe(furuta_env *e, furuta_real u);
ENV_EXPORT int furuta_env_run(furuta_env *e, furuta_real u);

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

static furuta_real clip(furuta_real v, furuta_real r) { return v > r ? r : v < -r ? -r : v; }

/* Angle into [-pi, pi) (gym-brt's normalisation of alpha). */
static furuta_real wrap_pi(furuta_real a) {
    const double pi = 3.14159265358979323846;
    double r = fmod((double)a + pi, 2 * pi);
    if (r < 0) r += 2 * pi;
    return (furuta_real)(r - pi);
}

/* Observation and aux of the current state with the input u held (u as given: it is saturated
   here as in the model). 0, or -1 if the state is not finite (obs then of the state with its
   non-finite entries replaced by 0). */
int furuta_env_observe(furuta_env *e, furuta_real u) {
    furuta_real s = e->quanser ? -1 : 1, xs[FURUTA_NX], ua = 0, tau = 0;
    int i, ok = 1;
    for (i = 0; i < FURUTA_NX; i++) {
        if (!isfinite(e->x[i])) {
            e->x[i] = 0;
            ok = 0;
        }
    }
    xs[0] = e->x[0];
    xs[1] = s * e->x[1];
    xs[2] = e->x[2];
    xs[3] = s * e->x[3];
    furuta_actuator(e->x, u, e->p, &ua, &tau);
    for (i = 0; i < FURUTA_NX; i++) e->aux[i] = xs[i];
    e->aux[4] = ua;
    e->aux[5] = tau;
    e->aux[6] = furuta_energy(e->x, e->p);
    e->aux[7] = wrap_pi(xs[1]);
    if (e->angles) {
        e->obs[0] = (float)xs[0];
        e->obs[1] = (float)e->aux[7];
        e->obs[2] = (float)clip(xs[2], e->max_rate);
        e->obs[3] = (float)clip(xs[3], e->max_rate);
    } else {
        e->obs[0] = (float)cos(xs[0]);
        e->obs[1] = (float)sin(xs[0]);
        e->obs[2] = (float)cos(xs[1]);
        e->obs[3] = (float)sin(xs[1]);
        e->obs[4] = (float)clip(xs[2], e->max_rate);
        e->obs[5] = (float)clip(xs[3], e->max_rate);
    }
    return ok ? 0 : -1;
}

/* One control period under u (held, saturated inside the model), then furuta_env_observe. */
int furuta_env_run(furuta_env *e, furuta_real u) {
    int bad = furuta_env_step(e->x, u, e->p, e->h, e->n);
    return furuta_env_observe(e, u) != 0 || bad ? -1 : 0;
}
