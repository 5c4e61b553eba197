/* @@BANNER@@ */
/* furuta_sim: simulate the pendulum and print @@CSV_HEADER@@ as CSV
   (u the applied input after saturation, tau the actuator's torque on the arm). Flags mirror
   `furutagen simulate`; the defaults are the "@@PRESET@@" preset's experiment. Exit codes:
   0 success; 1 solver failure (a non-finite state, an exhausted step budget) or an output
   write error; 2 bad flags or input. Every failure says why in one line on stderr. */
#include "furuta.h"
#include "furuta_control.h"

/* FURUTA_WITH_NMPC=1 (make furuta_sim_nmpc, with the files of furutagen codegen --nmpc): the
   generated NMPC as --controller nmpc */
#ifndef FURUTA_WITH_NMPC
#define FURUTA_WITH_NMPC 0
#endif
#if FURUTA_WITH_NMPC
#if FURUTA_SINGLE_PRECISION
#error "the generated NMPC is double precision: build furuta_sim_nmpc from a double-precision codegen"
#endif
#include "furuta_nmpc.h"
#endif

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* the integrators of this build: IDAS only with SUNDIALS (FURUTA_HAVE_IDAS, furuta.h) */
#if FURUTA_HAVE_IDAS
#define METHODS "idas|dopri|rk4"
#define DEFAULT_METHOD "@@DEFAULT_METHOD@@"
#define DEFAULT_METHOD_ENUM @@DEFAULT_METHOD_ENUM@@
#define TOL_HELP "rtol = atol = @@TOL_IDAS@@ (idas), @@TOL_DOPRI@@ (dopri)"
#else
#define METHODS "dopri|rk4"
#define DEFAULT_METHOD "dopri"
#define DEFAULT_METHOD_ENUM FURUTA_DOPRI
#define TOL_HELP "rtol = atol = @@TOL_DOPRI@@ (dopri)"
#endif

static const char *USAGE =
    "usage: furuta_sim [--x0 @@X0_DOC@@] [@@INPUT_FLAG@@ SPEC] [--t-final S] [--points N]\n"
    "                  [--method " METHODS "] [--rtol R] [--atol A] [--dt S] [--max-steps N]\n"
    "                  [--max-points N]\n"
    "                  [--set NAME=VALUE]... [--repeat N]\n"
@@IF PENDULUM@@
    "                  [--controller lqr|swingup|nmpc [--control-dt S] [--u-max U] [--encoder-counts N]\n"
    "                   [--gain K0,K1,K2,K3]]\n"
@@ELSE PENDULUM@@
    "                  [--controller lqr|nmpc [--control-dt S] [--u-max U] [--gain @@GAIN_DOC@@]]\n"
@@ENDIF PENDULUM@@
    "  state x = (@@STATE_TUPLE@@) in rad, rad/s; theta1 = 0 upright, pi hanging\n"
    "  input u (@@ACTUATOR@@): @@INPUT_DOC@@\n"
    "  SPEC: zero | pulse:AMP:WIDTH | step:AMP:T0 | sine:AMP:FREQ_HZ | csv:FILE  (@@INPUT_UNIT@@, s)\n"
    "  parameters: @@PARAM_ORDER@@\n"
    "  defaults: --x0 @@DEFAULT_X0@@ @@INPUT_FLAG@@ @@DEFAULT_INPUT@@ --t-final @@DEFAULT_T_FINAL@@\n"
    "            --points 1001 --method " DEFAULT_METHOD "\n"
    "            " TOL_HELP "; rk4 --dt 0.001\n"
    "            --max-steps 10000000 (integration steps per input segment, never outputs; a run\n"
    "            over 10 s is first probed over its first second (a start of more than 1e4 half-turns\n"
    "            over its first hundredth), rk4 counted exactly, and refused\n"
    "            when its estimated steps exceed it)\n"
    "            --max-points 2000000 (rows of output: about @@CSV_ROW_BYTES@@ bytes of CSV each)\n"
@@IF PENDULUM@@
    "  --controller closes the loop (furuta_control.h): sampled every --control-dt (default @@CONTROL_DT@@ s)\n"
    "            with zero-order hold, the input clipped at u_max; the rows are the sample times.\n"
    "            The LQR gain is furutagen's design for the @@PRESET@@ preset at dt = @@CONTROL_DT@@ s\n"
    "            (--gain overrides it); --encoder-counts quantises the measured angles.\n"
    "  --controller nmpc: the generated NMPC (furuta_nmpc.h), in the furuta_sim_nmpc build only; its\n"
    "            sample time, horizon, bounds and design plant are those it was generated for (--set\n"
    "            changes the simulated plant, not the design); the solve time and SQP iterations per\n"
    "            sample are summarised on stderr.\n";
@@ELSE PENDULUM@@
    "  --controller lqr closes the loop (furuta_control.h): sampled every --control-dt (default @@CONTROL_DT@@ s)\n"
    "            with zero-order hold, the input clipped at u_max; the rows are the sample times.\n"
    "            The LQR gain (@@NX@@ numbers) is furutagen's design at the all-up equilibrium for the\n"
    "            @@PRESET@@ preset at dt = @@CONTROL_DT@@ s (--gain overrides it). The energy swing-up and the\n"
    "            encoders are the single pendulum's.\n"
    "  --controller nmpc: the generated NMPC (furuta_nmpc.h), in the furuta_sim_nmpc build only; its\n"
    "            sample time, horizon, bounds and design plant are those it was generated for (--set\n"
    "            changes the simulated plant, not the design); the solve time and SQP iterations per\n"
    "            sample are summarised on stderr.\n";
@@ENDIF PENDULUM@@

/* Bounds of the flags, those of `furutagen simulate` (furutagen/sim/results.py). */
#define MAX_T_FINAL 1e6
#define MAX_POINTS 20000000L
#define MAX_STEPS 1000000000L
#define MAX_REPEAT 1000000L
#define MAX_X0 1e6
#define MAX_RK4_STEPS 1e10
/* Work budgets (docs/robustness.md; furutagen/sim/budget.py does the same for simulate) */
#define DEFAULT_MAX_POINTS 2000000L /* rows written unless --max-points raises it */
#define CSV_ROW_BYTES @@CSV_ROW_BYTES@@           /* about: @@CSV_NUMBERS@@ %.17g numbers and commas (@@CSV_MEASURED@@) */
#define PROBE_ABOVE 10.0            /* s: longer runs are probed before they start */
#define PROBE_SPAN 1.0              /* s: the probe integrates the run's first second */
#define PROBE_MIN_CAP 100000L      /* steps a probe may always take (a fraction of a second) */
#define FAST_TURNS 1e4              /* a start whose rates cover more half-turns over the run is probed too */

/* text on stderr, control characters (a newline in a value or a file name) shown as '?' */
static void put_clean(const char *text) {
    for (; *text; text++) fputc((unsigned char)*text < 0x20 || *text == 0x7f ? '?' : *text, stderr);
}

/* one line on stderr: "furuta_sim: WHAT[: 'VALUE']" and a pointer to --help for bad flags */
static void say(const char *what, const char *value, const char *tail) {
    fputs("furuta_sim: ", stderr);
    put_clean(what);
    if (value) {
        fputs(": '", stderr);
        put_clean(value);
        fputc('\'', stderr);
    }
    fputs(tail, stderr);
    fputc('\n', stderr);
}

static int bad(const char *msg, const char *value) {
    say(msg, value, " (see furuta_sim --help)");
    return 2;
}

/* Flush and close stdout; 0, or 1 with a message if the output could not be written. */
static int close_output(void) {
    int failed = ferror(stdout) != 0;
    errno = 0;
    if (fflush(stdout) != 0) failed = 1;
    if (fclose(stdout) != 0) failed = 1;
    if (failed) {
        fprintf(stderr, "furuta_sim: writing the output failed: %s\n", errno ? strerror(errno) : "write error");
        return 1;
    }
    return 0;
}

static int known_flag(const char *flag) {
    static const char *const flags[] = {"--x0", "--torque", "--voltage", "--t-final", "--points", "--method", "--rtol",
                                        "--atol", "--dt", "--max-steps", "--repeat", "--set", "--controller",
                                        "--control-dt", "--u-max", "--encoder-counts", "--gain", "--max-points"};
    size_t i;
    for (i = 0; i < sizeof flags / sizeof flags[0]; i++)
        if (!strcmp(flag, flags[i])) return 1;
    return 0;
}

/* a finite number in the grammar of the SPECs (Python's float()) */
static int parse_double(const char *text, double *out) {
    return furuta_parse_number(text, strlen(text), out);
}

/* an integer in [lo, hi]: decimal digits with an optional sign, nothing else */
static int parse_long(const char *text, long lo, long hi, long *out) {
    char *end;
    const char *d = text + (text[0] == '+' || text[0] == '-');
    long v;
    if (!(*d >= '0' && *d <= '9')) return -1;
    errno = 0;
    v = strtol(text, &end, 10);
    if (*end != '\0' || errno == ERANGE || v < lo || v > hi) return -1;
    *out = v;
    return 0;
}

/* Exactly @@NX_WORD@@ comma-separated numbers, each |v| <= bound: no empty field, no trailing comma. */
static int parse_four(const char *value, double bound, furuta_real out[FURUTA_NX]) {
    const char *field = value;
    int k;
    for (k = 0; k < FURUTA_NX; k++) {
        const char *comma = strchr(field, ',');
        size_t len = comma ? (size_t)(comma - field) : strlen(field);
        double v;
        if ((k < FURUTA_NX - 1) != (comma != NULL) || furuta_parse_number(field, len, &v) || fabs(v) > bound)
            return -1;
        out[k] = (furuta_real)v;
        field = comma ? comma + 1 : field + len;
    }
    return 0;
}

#if FURUTA_WITH_NMPC
static void free_log(furuta_nmpc_log *log) {
    free(log->wall_s);
    free(log->cpu_s);
    free(log->iterations);
    free(log->status);
}

static furuta_nmpc nmpc;   /* this program's one NMPC (its memory; the library keeps none) */
#endif

/* The closed loop: rows at the sample times, each with the input applied from that time on. */
static int run_closed_loop(int kind, double control_dt, long encoder_counts, const furuta_real *gain,
                           const furuta_real x0[FURUTA_NX], const furuta_real p[FURUTA_NP], double t_final,
                           furuta_options *opt, double rtol, double atol, long rows) {
    furuta_controller c;
    furuta_stats stats;
    furuta_real *x, *u, xf[FURUTA_NX];
    char err[512];
    long n, k;
#if FURUTA_WITH_NMPC
    furuta_nmpc_log log;
    memset(&log, 0, sizeof log);
#endif
    furuta_default_controller(&c, kind == FURUTA_CTRL_EXTERNAL ? FURUTA_CTRL_LQR : kind);
#if FURUTA_WITH_NMPC
    if (kind == FURUTA_CTRL_EXTERNAL) {
        if (gain) return bad("--gain is the LQR's: the NMPC has none", NULL);
        if (control_dt > 0 && control_dt != furuta_nmpc_dt) {
            char why[160];
            snprintf(why, sizeof why, "this NMPC was generated for a sample time of %g s: leave --control-dt out "
                     "or give %g", furuta_nmpc_dt, furuta_nmpc_dt);
            return bad(why, NULL);
        }
        c.kind = FURUTA_CTRL_EXTERNAL;
        c.dt = (furuta_real)furuta_nmpc_dt;
        c.external_reset = furuta_nmpc_external_reset;
        c.external_step = furuta_nmpc_external_step;
        c.external_ctx = &nmpc;
        control_dt = -1;
    }
#endif
    if (control_dt > 0 && (furuta_real)control_dt != c.dt && !gain)   /* say so: the gain is not redesigned here */
        fprintf(stderr, "furuta_sim: note: the default LQR gain was designed for dt = %g s, not the "
                        "--control-dt %g s: pass a gain designed for it with --gain (furutagen control "
                        "lqr --dt %g)\n", (double)c.dt, control_dt, control_dt);
    if (control_dt > 0) c.dt = (furuta_real)control_dt;
    if (gain) memcpy(c.K, gain, sizeof c.K);
    c.encoder_counts = encoder_counts;
    if (t_final / (double)c.dt > 5e6) return bad("more than 5e6 control samples (t-final / control-dt)", NULL);
    opt->rtol = rtol > 0 ? rtol : opt->method == FURUTA_IDAS ? @@TOL_IDAS@@ : @@TOL_DOPRI@@;
    opt->atol = atol > 0 ? atol : opt->method == FURUTA_IDAS ? @@TOL_IDAS@@ : @@TOL_DOPRI@@;
    n = furuta_closed_loop_samples(t_final, (double)c.dt);
    if (rows && rows != n + 1) { /* --points given: the rows are the sample times, so only their count fits */
        char why[200];
        snprintf(why, sizeof why, "with --controller the rows are the %ld sample times (t-final %g s, "
                 "control-dt %g s): --points must be %ld or left out", n + 1, t_final, (double)c.dt, n + 1);
        return bad(why, NULL);
    }
    x = (furuta_real *)malloc(sizeof(furuta_real) * FURUTA_NX * (size_t)(n + 1));
    u = (furuta_real *)malloc(sizeof(furuta_real) * (size_t)(n + 1));
#if FURUTA_WITH_NMPC
    if (kind == FURUTA_CTRL_EXTERNAL) {   /* the log, allocated before the loop: nothing inside it */
        log.capacity = n + 1;
        log.wall_s = (double *)malloc(sizeof(double) * (size_t)(n + 1));
        log.cpu_s = (double *)malloc(sizeof(double) * (size_t)(n + 1));
        log.iterations = (int *)malloc(sizeof(int) * (size_t)(n + 1));
        log.status = (int *)malloc(sizeof(int) * (size_t)(n + 1));
        if (x && u && log.wall_s && log.cpu_s && log.iterations && log.status && furuta_nmpc_init_default(&nmpc)) {
            fprintf(stderr, "furuta_sim: the NMPC's work arrays are smaller than its solver needs\n");
            free_log(&log);
            free(x);
            free(u);
            return 1;
        }
        furuta_nmpc_attach(&nmpc, &log, 0);
        if (!log.wall_s || !log.cpu_s || !log.iterations || !log.status) {
            free(x);
            x = NULL;
        }
    }
#endif
    if (!x || !u) {
        free(x);
        free(u);
#if FURUTA_WITH_NMPC
        free_log(&log);
#endif
        fprintf(stderr, "furuta_sim: out of memory\n");
        return 1;
    }
    if (furuta_closed_loop(x0, p, &c, t_final, opt, x, u, NULL, xf, &stats, err, sizeof err)) {
        fputs("furuta_sim: solver failure: ", stderr);
        put_clean(err);
        fputc('\n', stderr);
        free(x);
        free(u);
#if FURUTA_WITH_NMPC
        free_log(&log);
#endif
        return 1;
    }
    if (printf("@@CSV_HEADER@@\n") < 0) n = -1;
    for (k = 0; k <= n; k++) {
        double t = k == n ? t_final : (double)k * (double)c.dt;
        const furuta_real *xk = x + FURUTA_NX * k;
        furuta_real ua, tau;
        furuta_actuator(xk, u[k], p, &ua, &tau);
        if (printf("@@ROW_FORMAT@@\n", t, @@ROW_ANGLES_XK@@,
                   @@ROW_RATES_XK@@, (double)ua, (double)tau, (double)furuta_energy(xk, p)) < 0)
            break;
    }
    free(x);
    free(u);
    if (close_output()) {
#if FURUTA_WITH_NMPC
        free_log(&log);
#endif
        return 1;
    }
    fprintf(stderr, "furuta_sim: %s closed loop, %ld samples of %g s, %ld steps\n",
            kind == FURUTA_CTRL_LQR ? "lqr" : kind == FURUTA_CTRL_SWINGUP ? "swingup" : "nmpc", n, (double)c.dt,
            stats.steps);
#if FURUTA_WITH_NMPC
    if (kind == FURUTA_CTRL_EXTERNAL) furuta_nmpc_report(&log, 0, stderr);
    free_log(&log);
#endif
    return 0;
}

int main(int argc, char **argv) {
    furuta_real x0[FURUTA_NX] = {0, (furuta_real)3.14159265358979323846, 0, 0}, p[FURUTA_NP];
    const char *spec = "@@DEFAULT_INPUT@@";
    double t_final = @@DEFAULT_T_FINAL@@, rtol = -1, atol = -1;
    long points = 1001, repeat = 1, r, max_points = DEFAULT_MAX_POINTS;
    int controller = -1, input_given = 0, points_given = 0;
    double control_dt = -1, u_max = -1;
    long encoder_counts = 0;
    furuta_real gain[FURUTA_NX];
    int gain_given = 0;
    furuta_options opt;
    furuta_torque torque;
    furuta_stats stats;
    furuta_real *out;
    char err[512];
    int i, rc = 0, fast;
    double rate;
    memcpy(p, furuta_default_params, sizeof p);
    opt.method = DEFAULT_METHOD_ENUM;
    opt.dt = 1e-3;
    opt.max_steps = 10000000;   /* per input segment: --t-final 5000 needs about 6e5 dopri steps */
    for (i = 1; i < argc; i++) {
        const char *flag = argv[i], *value = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(flag, "--help") || !strcmp(flag, "-h")) {
            fputs(USAGE, stdout);
            return close_output();
        }
        if (strncmp(flag, "--", 2) != 0) return bad("unexpected argument", flag);
        if (!known_flag(flag)) return bad("unknown flag", flag);
        if (!value) return bad("missing value after", flag);
        i++;
        if (!strcmp(flag, "--x0")) {
            if (parse_four(value, MAX_X0, x0))
                return bad("--x0 expects @@NX_WORD@@ finite numbers @@X0_DOC@@ (|value| <= 1e6)", value);
        } else if (!strcmp(flag, "--torque") || !strcmp(flag, "--voltage")) {
            if (strcmp(flag, "@@INPUT_FLAG@@") != 0)
                return bad(FURUTA_DCMOTOR ? "this model is driven by a motor voltage: use --voltage SPEC (V)"
                                          : "this model is driven by a torque: use --torque SPEC (N m)", NULL);
            spec = value;
            input_given = 1;
        } else if (!strcmp(flag, "--controller")) {
@@IF PENDULUM@@
            if (!strcmp(value, "lqr")) controller = FURUTA_CTRL_LQR;
            else if (!strcmp(value, "swingup")) controller = FURUTA_CTRL_SWINGUP;
            else if (!strcmp(value, "nmpc")) {
                if (!FURUTA_WITH_NMPC)
                    return bad("--controller nmpc needs the NMPC build: furutagen codegen --nmpc, then make "
                               "furuta_sim_nmpc", NULL);
                controller = FURUTA_CTRL_EXTERNAL;
            } else return bad("--controller must be lqr, swingup or nmpc", value);
@@ELSE PENDULUM@@
            if (!strcmp(value, "lqr")) controller = FURUTA_CTRL_LQR;
            else if (!strcmp(value, "nmpc")) {
                if (!FURUTA_WITH_NMPC)
                    return bad("--controller nmpc needs the NMPC build: furutagen codegen --nmpc, then make "
                               "furuta_sim_nmpc", NULL);
                controller = FURUTA_CTRL_EXTERNAL;
            } else return bad("--controller must be lqr or nmpc: the energy swing-up is the single pendulum's "
                              "(a rotary chain swings up along a trajectory: furutagen control trajopt)", value);
@@ENDIF PENDULUM@@
        } else if (!strcmp(flag, "--control-dt")) {
            if (parse_double(value, &control_dt) || !(control_dt > 0 && control_dt <= 1))
                return bad("--control-dt must be a sample time in (0, 1] s", value);
        } else if (!strcmp(flag, "--u-max")) {
            if (parse_double(value, &u_max) || !(u_max > 0)) return bad("--u-max must be > 0", value);
        } else if (!strcmp(flag, "--encoder-counts")) {
            if (parse_long(value, 4, 1000000000L, &encoder_counts))
                return bad("--encoder-counts must be an integer in [4, 1e9]", value);
        } else if (!strcmp(flag, "--gain")) {
            if (parse_four(value, 1e9, gain)) return bad("--gain expects @@NX_WORD@@ finite numbers @@GAIN_DOC@@", value);
            gain_given = 1;
        } else if (!strcmp(flag, "--t-final")) {
            if (parse_double(value, &t_final) || !(t_final > 0 && t_final <= MAX_T_FINAL))
                return bad("--t-final must be a time in (0, 1e6] s", value);
        } else if (!strcmp(flag, "--points")) {
            if (parse_long(value, 2, MAX_POINTS, &points)) return bad("--points must be an integer in [2, 2e7]", value);
            points_given = 1;
        } else if (!strcmp(flag, "--method")) {
            if (!strcmp(value, "dopri")) opt.method = FURUTA_DOPRI;
            else if (!strcmp(value, "rk4")) opt.method = FURUTA_RK4;
            else if (!strcmp(value, "idas")) {
#if !FURUTA_HAVE_IDAS
                return bad(FURUTA_SINGLE_PRECISION ? "idas is not available in the single-precision build: use dopri or rk4"
                                                   : "this build has no IDAS (FURUTA_WITH_IDAS=OFF or make WITH_IDAS=0): use dopri or rk4", NULL);
#else
                opt.method = FURUTA_IDAS;
#endif
            } else return bad("--method must be one of " METHODS, value);
        } else if (!strcmp(flag, "--rtol")) {
            if (parse_double(value, &rtol) || !(rtol >= 1e-15 && rtol < 1)) return bad("--rtol must lie in [1e-15, 1)", value);
        } else if (!strcmp(flag, "--atol")) {
            if (parse_double(value, &atol) || !(atol >= 1e-15 && atol < 1)) return bad("--atol must lie in [1e-15, 1)", value);
        } else if (!strcmp(flag, "--dt")) {
            if (parse_double(value, &opt.dt) || !(opt.dt > 0)) return bad("--dt must be a finite step > 0", value);
        } else if (!strcmp(flag, "--max-steps")) {
            if (parse_long(value, 1, MAX_STEPS, &opt.max_steps))
                return bad("--max-steps must be an integer in [1, 1e9]", value);
        } else if (!strcmp(flag, "--max-points")) {
            if (parse_long(value, 2, MAX_POINTS, &max_points))
                return bad("--max-points must be an integer in [2, 2e7]", value);
        } else if (!strcmp(flag, "--repeat")) {
            if (parse_long(value, 1, MAX_REPEAT, &repeat)) return bad("--repeat must be an integer in [1, 1e6]", value);
        } else if (!strcmp(flag, "--set")) {
            char name[64];
            const char *eq = strchr(value, '=');
            double v;
            int k;
            if (!eq || (size_t)(eq - value) >= sizeof name) return bad("--set expects NAME=VALUE", value);
            memcpy(name, value, (size_t)(eq - value));
            name[eq - value] = '\0';
            k = furuta_param_index(name);
            if (k < 0) return bad("unknown parameter (known: @@PARAM_ORDER@@)", name);
            if (!strcmp(name, "u_max") && (!strcmp(eq + 1, "inf") || !strcmp(eq + 1, "infinity"))) v = HUGE_VAL;
            else if (parse_double(eq + 1, &v)) return bad("--set value is not a finite number", value);
            p[k] = (furuta_real)v;
        }
    }
    if (opt.method == FURUTA_RK4 && t_final / opt.dt > MAX_RK4_STEPS) {
        char why[160];
        snprintf(why, sizeof why, "--dt %g s over %g s is %.3g rk4 steps; more than 1e10 is refused", opt.dt,
                 t_final, t_final / opt.dt);
        return bad(why, NULL);
    }
    if (u_max > 0) p[furuta_param_index("u_max")] = (furuta_real)u_max;
    if (furuta_check_params(p, err, sizeof err)) return bad(err, NULL);
    if (controller < 0 && (control_dt > 0 || u_max > 0 || encoder_counts || gain_given))
        return bad("--control-dt, --u-max, --encoder-counts and --gain need --controller lqr|swingup|nmpc", NULL);
    if (controller >= 0) {
        if (input_given) return bad("give --controller or an open-loop input, not both", NULL);
@@IF CHAIN@@
        if (encoder_counts)
            return bad("--encoder-counts: the encoders are the single pendulum's; a rotary chain's controller "
                       "sees the true state", NULL);
@@ENDIF CHAIN@@
        return run_closed_loop(controller, control_dt, encoder_counts, gain_given ? gain : NULL, x0, p, t_final,
                               &opt, rtol, atol, points_given ? points : 0);
    }
    opt.rtol = rtol > 0 ? rtol : opt.method == FURUTA_IDAS ? @@TOL_IDAS@@ : @@TOL_DOPRI@@;
    opt.atol = atol > 0 ? atol : opt.method == FURUTA_IDAS ? @@TOL_IDAS@@ : @@TOL_DOPRI@@;
    if (furuta_check_work()) {
        fprintf(stderr, "furuta_sim: CasADi work arrays larger than compiled in\n");
        return 1;
    }
    if (points > max_points) {
        char why[200];
        snprintf(why, sizeof why, "--points %ld is about %.3g bytes of CSV (%d a row), more than the budget of "
                 "--max-points %ld rows: raise --max-points (at most 2e7) to write them", points,
                 (double)points * CSV_ROW_BYTES, CSV_ROW_BYTES, max_points);
        return bad(why, NULL);
    }
    if (furuta_torque_parse(spec, &torque, err, sizeof err)) return bad(err, NULL);
    rate = @@MAX_RATE@@;
    fast = rate * t_final / 3.14159265358979323846 > FAST_TURNS && opt.method != FURUTA_RK4;
    if (t_final > PROBE_ABOVE || fast) {   /* state the work of a long (or fast) run before it starts */
        double estimate;
        char how[120];
        if (opt.method == FURUTA_RK4) {
            estimate = ceil(t_final / opt.dt);
            snprintf(how, sizeof how, "t-final / dt = %g / %g", t_final, opt.dt);
        } else {
            /* the probe may take its share of the budget, no more: once it needs more, the run is
               over budget (a start at 1e6 rad/s used to integrate for minutes) */
            double span = t_final > PROBE_ABOVE ? PROBE_SPAN : t_final / 100;
            furuta_options popt = opt;
            furuta_real probe[2 * FURUTA_NX];
            popt.max_steps = (long)ceil((double)opt.max_steps * span / t_final) + 1;
            if (popt.max_steps < PROBE_MIN_CAP) popt.max_steps = PROBE_MIN_CAP;   /* its count is worth saying */
            if (popt.max_steps > opt.max_steps) popt.max_steps = opt.max_steps;
            memset(&stats, 0, sizeof stats);
            if (furuta_simulate(x0, p, &torque, span, 2, &popt, probe, &stats, err, sizeof err)) {
                if (strstr(err, "more than") || strstr(err, "TOO_MUCH_WORK")) {   /* its step limit */
                    estimate = ceil((double)popt.max_steps * t_final / span);
                    snprintf(how, sizeof how, "more than %ld steps over the first %g s", popt.max_steps, span);
                } else {
                    estimate = 0;                 /* another failure: the run itself reports it */
                    snprintf(how, sizeof how, "the probe over the first %g s failed", span);
                }
            } else {
                estimate = ceil((double)(stats.steps > 0 ? stats.steps : 1) * t_final / span);
                snprintf(how, sizeof how, "%ld steps over the first %g s", stats.steps, span);
            }
        }
        if (estimate > (double)opt.max_steps) {
            char why[300];
            snprintf(why, sizeof why, "--t-final %g s implies about %.3g integration steps (%s), more than the "
                     "budget of --max-steps %ld: raise --max-steps (at most 1e9) to run it, or shorten --t-final",
                     t_final, estimate, how, opt.max_steps);
            furuta_torque_free(&torque);
            return bad(why, NULL);
        }
        if (estimate > 0)
            fprintf(stderr, "furuta_sim: about %.3g integration steps (%s); budget --max-steps %ld\n", estimate, how,
                    opt.max_steps);
    }
    out = (furuta_real *)malloc(sizeof(furuta_real) * FURUTA_NX * (size_t)points);
    if (!out) {
        furuta_torque_free(&torque);
        fprintf(stderr, "furuta_sim: out of memory\n");
        return 1;
    }
    for (r = 0; r < repeat && rc == 0; r++)
        rc = furuta_simulate(x0, p, &torque, t_final, (int)points, &opt, out, &stats, err, sizeof err);
    if (rc) {
        fputs("furuta_sim: solver failure: ", stderr);
        put_clean(err);
        fputc('\n', stderr);
        free(out);
        furuta_torque_free(&torque);
        return 1;
    }
    if (printf("@@CSV_HEADER@@\n") < 0) points = 0;
    for (i = 0; i < points; i++) {
        double t = i == points - 1 ? t_final : t_final * (double)i / (double)(points - 1);
        const furuta_real *x = out + FURUTA_NX * i;
        furuta_real u_applied, tau;
        furuta_actuator(x, (furuta_real)furuta_torque_value(&torque, t), p, &u_applied, &tau);
        if (printf("@@ROW_FORMAT@@\n", t, @@ROW_ANGLES@@,
                   @@ROW_RATES@@, (double)u_applied, (double)tau, (double)furuta_energy(x, p)) < 0)
            break; /* a write error: reported below */
    }
    free(out);
    furuta_torque_free(&torque);
    if (close_output()) return 1;
    fprintf(stderr, "furuta_sim: %ld steps, %ld rhs/residual evaluations, %ld Jacobians, %ld rejected\n",
            stats.steps, stats.rhs_evals, stats.jac_evals, stats.rejected);
    return 0;
}
