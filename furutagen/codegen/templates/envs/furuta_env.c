/* @@BANNER@@ */
/*
 * furuta_env.c - the stepping loops of furutagen's Gymnasium environments (furutagen.envs):
 * one control period = n classic RK4 steps of length h (furuta_rk4_step) with the input held,
 * for one state or for a batch of states in one call. Built by furutagen.codegen.cbuild with
 * hidden visibility: only these functions are exported.
 *
 * The single environment calls furuta_env_run(env, u) once per step: the loop, the observation
 * (in the environment's sign convention), the info values, the reward and the termination in one
 * foreign call, so that the Python side of a step only builds the info dict. The rewards are
 * those of furutagen.envs.core's tasks (Task.reward, the reference; tests compare the two).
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
    float *obs;               /* out: rows of 6 (angles 0) or 4 (angles 1) values, row `row` written */
    furuta_real *aux;         /* out: th0, a, d0, da (convention), u applied, tau, energy, wrap(a), reward */
    int reward_kind;          /* FURUTA_ENV_REWARD_* */
    furuta_real effort_weight, u_max;   /* reward term -effort_weight (u / u_max)^2 */
    furuta_real arm_limit, arm_penalty; /* |theta0| > arm_limit: reward -arm_penalty, FURUTA_ENV_ARM */
    furuta_real band;         /* |wrap(theta1)| > band: FURUTA_ENV_FELL (HUGE_VAL: never) */
    furuta_real *states;      /* out: rows of 4, th0, a, d0, da (convention), row `row` written */
    int row;                  /* the row of obs and states written next; every observe advances it, and
                                 the caller hands over fresh rows before they run out (no row is reused,
                                 so the arrays returned to the user never change afterwards) */
} furuta_env;

/* Rewards: 1 - w e; (1 + cos theta1) / 2 - w e; max(0, 1 - (0.8 |wrap theta1| + 0.2 |theta0|) / pi) - w e
   (gym-brt's shape), e = (u / u_max)^2. */
enum { FURUTA_ENV_REWARD_CONSTANT = 0, FURUTA_ENV_REWARD_COSINE = 1, FURUTA_ENV_REWARD_QUBE = 2 };
/* What furuta_env_run returns (the first that applies, in this order). */
enum { FURUTA_ENV_RUNNING = 0, FURUTA_ENV_NONFINITE = 1, FURUTA_ENV_ARM = 2, FURUTA_ENV_FELL = 3 };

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

/* a mod m (m > 0) as Python's float % and numpy's np.mod compute it, into [0, m). */
static double py_mod(double a, double m) {
    double r = fmod(a, m);
    if (r != 0 && r < 0) r += m;
    return r;
}

static furuta_real clip(furuta_real v, furuta_real r) { return v > r ? r : v < -r ? -r : v; }

/* Angle into [-pi, pi) (gym-brt's normalisation of alpha). */
static furuta_real wrap_pi(furuta_real a) {
    const double pi = 3.14159265358979323846;
    return (furuta_real)(py_mod((double)a + pi, 2 * pi) - pi);
}

/* Observation and aux of the current state with the input u held (u as given: it is saturated
   here as in the model). 0, or -1 if the state is not finite (obs then of the state with its
   non-finite entries replaced by 0). */
int furuta_env_observe(furuta_env *e, furuta_real u) {
    furuta_real s = e->quanser ? -1 : 1, xs[FURUTA_NX], ua = 0, tau = 0;
    float *obs = e->obs + (size_t)e->row * (e->angles ? 4 : 6);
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
    for (i = 0; i < FURUTA_NX; i++) e->aux[i] = e->states[(size_t)e->row * FURUTA_NX + i] = xs[i];
    e->row++;
    e->aux[4] = ua;
    e->aux[5] = tau;
    e->aux[6] = furuta_energy(e->x, e->p);
    e->aux[7] = wrap_pi(xs[1]);
    if (e->angles) {
        obs[0] = (float)xs[0];
        obs[1] = (float)e->aux[7];
        obs[2] = (float)clip(xs[2], e->max_rate);
        obs[3] = (float)clip(xs[3], e->max_rate);
    } else {
        obs[0] = (float)cos(xs[0]);
        obs[1] = (float)sin(xs[0]);
        obs[2] = (float)cos(xs[1]);
        obs[3] = (float)sin(xs[1]);
        obs[4] = (float)clip(xs[2], e->max_rate);
        obs[5] = (float)clip(xs[3], e->max_rate);
    }
    return ok ? 0 : -1;
}

/* One control period under u (held, saturated inside the model), furuta_env_observe, the reward
   into aux[8] and the termination code (FURUTA_ENV_*). */
int furuta_env_run(furuta_env *e, furuta_real u) {
    const double pi = 3.14159265358979323846;
    int bad = furuta_env_step(e->x, u, e->p, e->h, e->n);
    furuta_real r, eff, up;
    if (furuta_env_observe(e, u) != 0 || bad) {
        e->aux[8] = 0;
        return FURUTA_ENV_NONFINITE;
    }
    if (fabs(e->x[0]) > e->arm_limit) {
        e->aux[8] = -e->arm_penalty;
        return FURUTA_ENV_ARM;
    }
    eff = e->aux[4] / e->u_max;
    eff = e->effort_weight * eff * eff;
    up = fabs(pi - py_mod(pi - e->x[1], 2 * pi));   /* |wrap(theta1)|, wrap into (-pi, pi] */
    switch (e->reward_kind) {
    case FURUTA_ENV_REWARD_COSINE:
        r = 0.5 * (1.0 + cos(e->x[1])) - eff;
        break;
    case FURUTA_ENV_REWARD_QUBE:
        r = 1.0 - (0.8 * up + 0.2 * fabs(e->x[0])) / pi;
        r = (r > 0 ? r : 0) - eff;
        break;
    default:
        r = 1.0 - eff;
    }
    e->aux[8] = r;
    return up > e->band ? FURUTA_ENV_FELL : FURUTA_ENV_RUNNING;
}
