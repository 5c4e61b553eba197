/* @@BANNER@@ */
/*
 * furuta.h - friendly C API of the rotary inverted (Furuta) pendulum model.
 *
 * State     x = (@@STATE_TUPLE@@): arm angle, @@LINK_ANGLES@@ [rad]
 *               (theta1 = 0 upright, pi hanging) and their rates [rad/s].
 * Input     u: @@INPUT_DOC@@,
 *           sat(u) = clip(u, -u_max, u_max) (the saturation is inside every function).
 * Model     M(q) ddq + C(q, dq) dq + G(q) = B tau - D dq - Fc(dq), B = @@B_DOC@@, D = @@D_DOC@@,
 *           Fc = @@FC_DOC@@ (Coulomb, smoothed).
 * Params    p[FURUTA_NP] in the order of furuta_param_names (SI units); the defaults
 *           furuta_default_params are the "@@PRESET@@" preset, model "@@MODEL@@".
 * Matrices  column-major, as CasADi stores them.
 * Returns   0 on success (the functions of the model cannot fail otherwise).
 */
#ifndef FURUTA_H
#define FURUTA_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FURUTA_NX @@NX@@
#define FURUTA_NQ @@NQ@@
#define FURUTA_NP @@NP@@
#define FURUTA_SINGLE_PRECISION @@SINGLE@@
/* 1: the input u is a motor voltage (actuator "dcmotor"); 0: a torque on the arm */
#define FURUTA_DCMOTOR @@DCMOTOR@@

#if FURUTA_SINGLE_PRECISION
typedef float furuta_real;
/* FURUTA_MATH(cos)(x): the libm function of furuta_real (cosf in single precision) */
#define FURUTA_MATH(fn) fn##f
/* FURUTA_LIT(0.5): a literal of furuta_real (0.5f in single precision: no double on a board) */
#define FURUTA_LIT(x) x##f
#else
typedef double furuta_real;
#define FURUTA_MATH(fn) fn
#define FURUTA_LIT(x) x
#endif

/* 1 if the library has the IDAS integrator (SUNDIALS). CMake's FURUTA_WITH_IDAS=OFF builds
   without it and defines FURUTA_HAVE_IDAS=0 for the library and its users; never in single
   precision. Without it, the model, dopri, rk4 and the controllers need only libm. */
#ifndef FURUTA_HAVE_IDAS
#define FURUTA_HAVE_IDAS (!FURUTA_SINGLE_PRECISION)
#endif
#if FURUTA_HAVE_IDAS && FURUTA_SINGLE_PRECISION
#error "the IDAS integrator needs the double-precision build"
#endif

extern const char *const furuta_param_names[FURUTA_NP];
extern const furuta_real furuta_default_params[FURUTA_NP];
extern const char *const furuta_model_name;
extern const char *const furuta_actuator_name;

/* Index of a parameter by name, or -1. */
int furuta_param_index(const char *name);
/* 0 if p is a valid parameter vector (the rules of furutagen's params), else -1 and a message. */
int furuta_check_params(const furuta_real p[FURUTA_NP], char *err, size_t errlen);

/* Forward dynamics xdot = f(x, u, p). */
int furuta_fd(const furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
              furuta_real xdot[FURUTA_NX]);
/* Implicit residual F = [dq - v; M dv + C v + G + D v + Fc - B tau] (zero on solutions). */
int furuta_residual(const furuta_real x[FURUTA_NX], const furuta_real xdot[FURUTA_NX], furuta_real u,
                    const furuta_real p[FURUTA_NP], furuta_real F[FURUTA_NX]);
/* The Jacobian IDAS wants: J = dF/dx + cj dF/dxdot, @@NX@@x@@NX@@ column-major. */
int furuta_jac(const furuta_real x[FURUTA_NX], const furuta_real xdot[FURUTA_NX], furuta_real u,
               const furuta_real p[FURUTA_NP], furuta_real cj, furuta_real J[FURUTA_NX * FURUTA_NX]);
/* The applied input sat(u) and the actuator's torque on the arm tau [N m] at state x. */
int furuta_actuator(const furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
                    furuta_real *u_applied, furuta_real *tau);
@@IF PENDULUM@@
/* The EKF's prediction: 4 classic RK4 steps of furuta_fd over dt with u held, and the exact
   Jacobian F = d x_next / d x (column-major @@NX@@x@@NX@@). */
int furuta_ekf_predict(const furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
                       furuta_real dt, furuta_real x_next[FURUTA_NX], furuta_real F[FURUTA_NX * FURUTA_NX]);
@@ENDIF PENDULUM@@
@@RHS_DOC@@
#define FURUTA_NC @@NC@@
typedef struct {
    furuta_real base, s, c;   /* an angle and libm's sin and cos of it */
} furuta_angle;
typedef struct {
    furuta_real c[FURUTA_NC];
    int smooth;
    /* sin and cos of each angle near its last libm evaluation come from the addition theorem
       (furuta_lean.c): furuta_fd_pre updates this cache, so one furuta_pre serves one thread */
    furuta_angle angle[FURUTA_NX];
} furuta_pre;
void furuta_precompute(const furuta_real p[FURUTA_NP], furuta_pre *pre);
void furuta_fd_pre(const furuta_real x[FURUTA_NX], furuta_real u, furuta_pre *pre,
                   furuta_real xdot[FURUTA_NX]);
/* The integrators' loops take every call they make inline (furuta_fd_pre and what it calls):
   gcc -O2 keeps furuta_fd_pre, called four times an RK4 step, out of line even under -flto, and
   passing the state through memory to the call and back was a third of a one-run RK4 step's
   time (bench/rk4_numba_bench.py). The operations and their order stay the same. */
#if defined(__GNUC__)
#define FURUTA_INLINE_CALLS __attribute__((flatten))
#else
#define FURUTA_INLINE_CALLS
#endif
/* M(q), C(q, dq) (Christoffel) @@NQ@@x@@NQ@@ column-major; G(q) (@@NQ@@). Only q (and dq) of x are used. */
int furuta_mass(const furuta_real x[FURUTA_NX], const furuta_real p[FURUTA_NP], furuta_real M[@@NQ2@@]);
int furuta_coriolis(const furuta_real x[FURUTA_NX], const furuta_real p[FURUTA_NP], furuta_real C[@@NQ2@@]);
int furuta_gravity(const furuta_real x[FURUTA_NX], const furuta_real p[FURUTA_NP], furuta_real G[@@NQ@@]);
/* Total energy T + U, U = @@POTENTIAL_DOC@@ [J]. */
furuta_real furuta_energy(const furuta_real x[FURUTA_NX], const furuta_real p[FURUTA_NP]);
/* furuta_energy of each of the n rows of x (n x @@NX@@, row-major) into energy[0..n). */
void furuta_energy_rows(const furuta_real *x, long n, const furuta_real p[FURUTA_NP], furuta_real *energy);
/* A = df/dx (@@NX@@x@@NX@@), B = df/du (@@NX@@) at (x, u), e.g. at an equilibrium @@EQ_EXAMPLE@@. */
int furuta_linear(const furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
                  furuta_real A[FURUTA_NX * FURUTA_NX], furuta_real B[FURUTA_NX]);
/* 0 if the compiled work-array sizes cover what CasADi's *_work() functions ask for. */
int furuta_check_work(void);

/* Python's float() grammar (the one furutagen reads SPECs and CSV fields with): optional
   surrounding whitespace (ASCII or Unicode, UTF-8), a sign, decimal digits with single
   underscores between them, a fraction, an exponent; no hex. text[0..len). Returns 0 and the
   value, -1 if it is not a number, -2 if it is one but not finite (inf, nan, overflow). */
int furuta_parse_number(const char *text, size_t len, double *out);

/* ---- input profiles: zero | pulse:AMP:WIDTH | step:AMP:T0 | sine:AMP:FREQ_HZ | csv:FILE ---- */
typedef struct {
    double start, end;        /* segment [start, end) in s; end may be HUGE_VAL */
    double offset, amp, freq; /* u(t) = offset + amp sin(2 pi freq t) [@@INPUT_UNIT@@] */
} furuta_segment;

typedef struct {
    int n;
    furuta_segment *seg;
} furuta_torque;

/* Parse SPEC; returns 0, or -1 with a message in err. Free with furuta_torque_free. */
int furuta_torque_parse(const char *spec, furuta_torque *out, char *err, size_t errlen);
void furuta_torque_free(furuta_torque *torque);
double furuta_torque_value(const furuta_torque *torque, double t);
double furuta_segment_value(const furuta_segment *seg, double t);

/* ---- integrators ---- */
typedef struct {
    long steps, rhs_evals, jac_evals, rejected;
} furuta_stats;

typedef enum { FURUTA_IDAS = 0, FURUTA_DOPRI = 1, FURUTA_RK4 = 2 } furuta_method;

typedef struct {
    furuta_method method;
    double rtol, atol;   /* idas, dopri */
    double dt;           /* rk4 fixed step, s */
    long max_steps;      /* budget per segment, 1..1e9: integration steps, never outputs (dopri:
                            attempted steps, accepted and rejected; rk4: ceil(segment / dt);
                            idas: IDAS' own steps). furuta_sim's default 1e7 covers --t-final 5000 */
} furuta_options;

/* Outputs closer than FURUTA_BREAKPOINT_SNAP * max(1, |a|) to a segment start a take the state
   at a (the state is continuous across an input jump, and no integrator steps one ulp); a
   segment shorter than that is skipped (nothing moves). */
#define FURUTA_BREAKPOINT_SNAP 1e-12
/* Copies x into the rows of out for the leading times within the snap distance of a; returns
   how many. */
int furuta_snap_outputs(const furuta_real x[FURUTA_NX], double a, const double *times, int m,
                        furuta_real *out);
/* 1 if b - a is too short to integrate (see FURUTA_BREAKPOINT_SNAP). */
int furuta_segment_too_short(double a, double b);
/* 1 if every entry of the state is finite. */
int furuta_finite_state(const furuta_real x[FURUTA_NX]);

/* One classic Runge-Kutta 4 step of length dt with constant input u: for a control loop. */
void furuta_rk4_step(const furuta_real x[FURUTA_NX], furuta_real u, const furuta_real p[FURUTA_NP],
                     furuta_real dt, furuta_real xout[FURUTA_NX]);

/* Integrate x (in/out) over [a, b] under one input segment, writing the state at the m output
   times (a < times[i] <= b, increasing) into out (m x @@NX@@, row-major). The steps do not depend on
   the outputs: dopri steps by its error estimate and interpolates with its 4th-order continuous
   extension, rk4 takes ceil((b - a) / dt) equal steps and interpolates by cubic Hermite; an
   output on a step end (e.g. at b) is the state there. 0 on success, else a
   negative code with the reason in err: a non-finite state, an exhausted step budget, a step
   size underflow, bad options. */
int furuta_dopri_segment(furuta_real x[FURUTA_NX], double a, double b, const furuta_segment *seg,
                         const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                         const furuta_options *opt, furuta_stats *stats, char *err, size_t errlen);
int furuta_rk4_segment(furuta_real x[FURUTA_NX], double a, double b, const furuta_segment *seg,
                       const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                       const furuta_options *opt, furuta_stats *stats, char *err, size_t errlen);
#if FURUTA_HAVE_IDAS
/* SUNDIALS IDAS on the implicit residual with the analytic Jacobian (furuta_idas.c). */
int furuta_idas_segment(furuta_real x[FURUTA_NX], double a, double b, const furuta_segment *seg,
                        const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                        const furuta_options *opt, furuta_stats *stats, char *err, size_t errlen);
/* A reusable IDAS solver: furuta_idas_run re-initializes it (IDAReInit) at each new segment. */
typedef struct furuta_idas furuta_idas;
furuta_idas *furuta_idas_new(const furuta_options *opt, char *err, size_t errlen);
int furuta_idas_run(furuta_idas *solver, furuta_real x[FURUTA_NX], double a, double b,
                    const furuta_segment *seg, const furuta_real p[FURUTA_NP], const double *times, int m,
                    furuta_real *out, furuta_stats *stats, char *err, size_t errlen);
void furuta_idas_free(furuta_idas *solver);
#endif

/* Whole simulation on the uniform grid t_i = i t_final / (n - 1), restarting at every input
   breakpoint. out: n x @@NX@@ row-major (out[0..@@NX_LAST@@] = x0). 0 on success; -1 (reason in err) for bad
   arguments (n < 2, t_final not finite and > 0, a grid t_final (n - 1) that overflows), a solver
   failure or a non-finite state; every row of out is written when it returns 0. */
int furuta_simulate(const furuta_real x0[FURUTA_NX], const furuta_real p[FURUTA_NP],
                    const furuta_torque *torque, double t_final, int n, const furuta_options *opt,
                    furuta_real *out, furuta_stats *stats, char *err, size_t errlen);

/* Many runs of furuta_simulate with one input and one set of options: run i starts at
   x0s[i * @@NX@@] with parameters ps[i * FURUTA_NP] and keeps the rows rows[0..nrows) of its n-point
   output in out[i * nrows * @@NX@@] and, unless energy is NULL, their energies in energy[i * nrows].
   work holds one run's n x @@NX@@ output. stats[i] and rc[i] (0 or -1) per run; a failed run's reason
   is at err + i * errlen and its rows are left alone. Returns the number of failed runs. One call
   per batch lets a caller from an interpreter run the batch without a call (and a lock) per run. */
long furuta_simulate_many(long nruns, const furuta_real *x0s, const furuta_real *ps,
                          const furuta_torque *torque, double t_final, int n, const furuta_options *opt,
                          const long *rows, long nrows, furuta_real *work, furuta_real *out,
                          furuta_real *energy, furuta_stats *stats, int *rc, char *err, size_t errlen);

#ifdef __cplusplus
}
#endif

#endif /* FURUTA_H */
