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

#include "furuta_env.h"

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
   here as in the model), written into row `row` of obs and states (each skipped if NULL), and
   row advanced. 0, or -1 if the state is not finite (obs then of the state with its non-finite
   entries replaced by 0). */
static int env_observe(furuta_env *e, furuta_real u, int with_energy) {
    furuta_real s = e->quanser ? -1 : 1, xs[FURUTA_NX], ua = 0, tau = 0;
    float obs[6];
    int i, ok = 1, nobs = e->angles ? 4 : 6;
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
    if (e->states) memcpy(e->states + (size_t)e->row * FURUTA_NX, xs, sizeof xs);
    e->aux[4] = ua;
    e->aux[5] = tau;
    e->aux[6] = with_energy ? furuta_energy(e->x, e->p) : 0;   /* the vector environment reports no energy */
    e->aux[7] = wrap_pi(xs[1]);
    if (e->angles) {
        obs[0] = (float)clip(xs[0], FURUTA_ENV_ARM_OBS);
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
    if (e->obs) memcpy(e->obs + (size_t)e->row * (size_t)nobs, obs, sizeof(float) * (size_t)nobs);
    e->row++;
    return ok ? 0 : -1;
}

int furuta_env_observe(furuta_env *e, furuta_real u) {
    return env_observe(e, u, 1);
}

/* furuta_env_observe, the reward into aux[8] and the termination code (FURUTA_ENV_*) after a
   control period under u whose stepping returned `bad` (furuta_env_step's code). */
static int env_finish(furuta_env *e, furuta_real u, int bad, int with_energy) {
    const double pi = 3.14159265358979323846;
    furuta_real r, eff, up;
    if (env_observe(e, u, with_energy) != 0 || bad) {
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

/* One control period under u (held, saturated inside the model), furuta_env_observe, the reward
   into aux[8] and the termination code (FURUTA_ENV_*). */
int furuta_env_run(furuta_env *e, furuta_real u) {
    return env_finish(e, u, furuta_env_step(e->x, u, e->p, e->h, e->n), 1);
}

/* furuta_env_step for w copies at once (rows x[l], inputs u[l], one parameter vector), stage by
   stage: the copies' evaluations are independent, so the core overlaps their dependency chains.
   Each copy does furuta_rk4_step's operations in its order (furuta_precompute per step: pre0
   copied), so its state is the same bit for bit. bad[l]: furuta_env_step's code. */
#define ENV_LANES 4
FURUTA_INLINE_CALLS
static void env_step_lanes(int w, furuta_real *const x[], const furuta_real u[], const furuta_pre *pre0,
                           furuta_real h, int n, int bad[]) {
    furuta_real k1[ENV_LANES][FURUTA_NX], k2[ENV_LANES][FURUTA_NX], k3[ENV_LANES][FURUTA_NX],
        k4[ENV_LANES][FURUTA_NX], y[ENV_LANES][FURUTA_NX];
    furuta_pre pre[ENV_LANES];
    const furuta_real half = h / 2, sixth = h / 6;
    int k, i, l;
    for (k = 0; k < n; k++) {
        for (l = 0; l < w; l++) {
            pre[l] = *pre0;
            furuta_fd_pre(x[l], u[l], &pre[l], k1[l]);
        }
        for (l = 0; l < w; l++) {
            for (i = 0; i < FURUTA_NX; i++) y[l][i] = x[l][i] + half * k1[l][i];
            furuta_fd_pre(y[l], u[l], &pre[l], k2[l]);
        }
        for (l = 0; l < w; l++) {
            for (i = 0; i < FURUTA_NX; i++) y[l][i] = x[l][i] + half * k2[l][i];
            furuta_fd_pre(y[l], u[l], &pre[l], k3[l]);
        }
        for (l = 0; l < w; l++) {
            for (i = 0; i < FURUTA_NX; i++) y[l][i] = x[l][i] + h * k3[l][i];
            furuta_fd_pre(y[l], u[l], &pre[l], k4[l]);
        }
        for (l = 0; l < w; l++)
            for (i = 0; i < FURUTA_NX; i++) x[l][i] = x[l][i] + sixth * (k1[l][i] + 2 * k2[l][i] + 2 * k3[l][i] + k4[l][i]);
    }
    for (l = 0; l < w; l++) {
        bad[l] = 0;
        for (i = 0; i < FURUTA_NX; i++)
            if (!isfinite(x[l][i])) bad[l] = -1;
    }
}

/* The vector environment's step, every copy in one call. Copy j: row j of X (count x 4, in/out)
   stepped as furuta_env_run under U[j] (in/out: clipped to +-u_max first, as the environment
   reports it) with e's settings and parameters, and elapsed[j] counted up; but if ended[j] (its
   episode ended on the last step: it autoresets) its row, the new episode's start, is only
   observed, elapsed[j] = 0, reward 0, not terminated, not truncated. Then obs row j, states row j
   (the state in the environment's convention), rewards[j], terminated[j] (a furuta_env_run code
   other than running), truncated[j] (elapsed[j] >= max_steps, not terminated), and ended[j] =
   terminated[j] or truncated[j]. e's x, obs, aux, states, row and steps are not used. Returns the
   number of copies whose episode ended, or -1 (nothing changed) if an action is NaN. */
int furuta_env_run_batch(const furuta_env *e, int count, furuta_real *X, furuta_real *U, unsigned char *ended,
                         long long *elapsed, float *obs, furuta_real *states, furuta_real *rewards,
                         unsigned char *terminated, unsigned char *truncated) {
    furuta_pre pre0;
    int j = 0, n_ended = 0;
    for (j = 0; j < count; j++) {
        if (U[j] != U[j]) return -1;
        U[j] = clip(U[j], e->u_max);
    }
    furuta_precompute(e->p, &pre0);
    j = 0;
    while (j < count) {
        furuta_real *x[ENV_LANES], u[ENV_LANES], aux[9];
        int idx[ENV_LANES], bad[ENV_LANES], w = 0, l;
        furuta_env one = *e;
        one.obs = obs;
        one.aux = aux;
        one.states = states;
        for (; j < count && w < ENV_LANES; j++) {   /* the next copies that step */
            if (!ended[j]) {
                idx[w] = j;
                x[w] = X + (size_t)j * FURUTA_NX;
                u[w++] = U[j];
                continue;
            }
            one.x = X + (size_t)j * FURUTA_NX;
            one.row = j;
            env_observe(&one, 0, 0);
            rewards[j] = 0;
            elapsed[j] = 0;
            terminated[j] = truncated[j] = ended[j] = 0;
        }
        env_step_lanes(w, x, u, &pre0, e->h, e->n, bad);
        for (l = 0; l < w; l++) {
            const int k = idx[l];
            one.x = x[l];
            one.row = k;
            terminated[k] = env_finish(&one, u[l], bad[l], 0) != FURUTA_ENV_RUNNING;
            rewards[k] = aux[8];
            elapsed[k]++;
            truncated[k] = !terminated[k] && elapsed[k] >= (long long)e->max_steps;
            ended[k] = terminated[k] || truncated[k];
            n_ended += ended[k];
        }
    }
    return n_ended;
}
