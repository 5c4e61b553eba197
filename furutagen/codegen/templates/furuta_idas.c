/* @@BANNER@@ */
/* SUNDIALS IDAS (6.4) on the implicit residual F(x, xdot) = 0 with the analytic Jacobian
   dF/dx + cj dF/dxdot, consistent initial derivatives (IDACalcIC), and a re-initialization at
   every torque breakpoint. Every SUNDIALS return code is checked and reported. */
#include "furuta.h"

#include <idas/idas.h>
#include <nvector/nvector_serial.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>

typedef struct {
    const furuta_segment *seg;
    const furuta_real *p;
} idas_data;

static int residual(realtype t, N_Vector yy, N_Vector yp, N_Vector rr, void *user) {
    const idas_data *d = (const idas_data *)user;
    return furuta_residual(N_VGetArrayPointer(yy), N_VGetArrayPointer(yp),
                           furuta_segment_value(d->seg, t), d->p, N_VGetArrayPointer(rr));
}

static int jacobian(realtype t, realtype cj, N_Vector yy, N_Vector yp, N_Vector rr, SUNMatrix J,
                    void *user, N_Vector t1, N_Vector t2, N_Vector t3) {
    const idas_data *d = (const idas_data *)user;
    (void)rr; (void)t1; (void)t2; (void)t3;
    /* SUNDIALS dense matrices are column-major like CasADi's output */
    return furuta_jac(N_VGetArrayPointer(yy), N_VGetArrayPointer(yp), furuta_segment_value(d->seg, t),
                      d->p, cj, SM_DATA_D(J));
}

#define CHECK(call, what)                                                                     \
    do {                                                                                      \
        int flag_ = (call);                                                                   \
        if (flag_ < 0) {                                                                      \
            if (err && errlen)                                                                \
                snprintf(err, errlen, "IDAS %s failed with flag %d (%s) between t = %g and %g s", \
                         what, flag_, IDAGetReturnFlagName(flag_), a, b);                     \
            rc = flag_;                                                                       \
            goto done;                                                                        \
        }                                                                                     \
    } while (0)

struct furuta_idas {
    SUNContext ctx;
    N_Vector yy, yp, id;
    SUNMatrix A;
    SUNLinearSolver LS;
    void *mem;
    idas_data data;
    int initialized;
    double rtol, atol;
    long max_steps;
};

void furuta_idas_free(furuta_idas *s) {
    if (!s) return;
    if (s->mem) IDAFree(&s->mem);
    if (s->LS) SUNLinSolFree(s->LS);
    if (s->A) SUNMatDestroy(s->A);
    if (s->yy) N_VDestroy(s->yy);
    if (s->yp) N_VDestroy(s->yp);
    if (s->id) N_VDestroy(s->id);
    if (s->ctx) SUNContext_Free(&s->ctx);
    free(s);
}

furuta_idas *furuta_idas_new(const furuta_options *opt, char *err, size_t errlen) {
    furuta_idas *s = (furuta_idas *)calloc(1, sizeof *s);
    if (!s || SUNContext_Create(NULL, &s->ctx) != 0) {
        if (err && errlen) snprintf(err, errlen, "IDAS: cannot create a SUNDIALS context");
        free(s);
        return NULL;
    }
    s->yy = N_VNew_Serial(FURUTA_NX, s->ctx);
    s->yp = N_VNew_Serial(FURUTA_NX, s->ctx);
    s->id = N_VNew_Serial(FURUTA_NX, s->ctx);
    s->A = SUNDenseMatrix(FURUTA_NX, FURUTA_NX, s->ctx);
    s->mem = IDACreate(s->ctx);
    if (!s->yy || !s->yp || !s->id || !s->A || !s->mem) {
        if (err && errlen) snprintf(err, errlen, "IDAS: out of memory");
        furuta_idas_free(s);
        return NULL;
    }
    s->LS = SUNLinSol_Dense(s->yy, s->A, s->ctx);
    N_VConst(1.0, s->id); /* every component is differential */
    s->rtol = opt->rtol;
    s->atol = opt->atol;
    s->max_steps = opt->max_steps;
    return s;
}

/* One segment [a, b]: IDAInit the first time, IDAReInit at every later breakpoint. */
int furuta_idas_run(furuta_idas *s, furuta_real x[FURUTA_NX], double a, double b, const furuta_segment *seg,
                    const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                    furuta_stats *stats, char *err, size_t errlen) {
    void *mem = s->mem;
    realtype tret;
    long nst = 0, nre = 0, nje = 0, netf = 0;
    int rc = 0, j;
    s->data.seg = seg;
    s->data.p = p;
    memcpy(N_VGetArrayPointer(s->yy), x, sizeof(realtype) * FURUTA_NX);
    /* consistent initial derivatives: xdot = f(x) is exact; IDACalcIC checks and refines it */
    furuta_fd(x, furuta_segment_value(seg, a), p, N_VGetArrayPointer(s->yp));
    if (!s->initialized) {
        CHECK(IDAInit(mem, residual, a, s->yy, s->yp), "IDAInit");
        CHECK(IDASStolerances(mem, s->rtol, s->atol), "IDASStolerances");
        CHECK(IDASetUserData(mem, &s->data), "IDASetUserData");
        CHECK(IDASetId(mem, s->id), "IDASetId");
        CHECK(IDASetMaxNumSteps(mem, s->max_steps), "IDASetMaxNumSteps");
        if (!s->LS) {
            if (err && errlen) snprintf(err, errlen, "IDAS: cannot create the dense linear solver");
            return -1;
        }
        CHECK(IDASetLinearSolver(mem, s->LS, s->A), "IDASetLinearSolver");
        CHECK(IDASetJacFn(mem, jacobian), "IDASetJacFn");
        s->initialized = 1;
    } else {
        CHECK(IDAReInit(mem, a, s->yy, s->yp), "IDAReInit");
    }
    /* IDAReInit clears the stop time in 6.4.1: set it after every (re-)initialization */
    CHECK(IDASetStopTime(mem, b), "IDASetStopTime");
    CHECK(IDACalcIC(mem, IDA_YA_YDP_INIT, a + 1e-6 * (b - a)), "IDACalcIC");
    CHECK(IDAGetConsistentIC(mem, s->yy, s->yp), "IDAGetConsistentIC");
    for (j = 0; j < m; j++) {
        CHECK(IDASolve(mem, times[j], &tret, s->yy, s->yp, IDA_NORMAL), "IDASolve");
        memcpy(out + FURUTA_NX * j, N_VGetArrayPointer(s->yy), sizeof(realtype) * FURUTA_NX);
    }
    if (m == 0 || times[m - 1] < b) CHECK(IDASolve(mem, b, &tret, s->yy, s->yp, IDA_NORMAL), "IDASolve");
    memcpy(x, N_VGetArrayPointer(s->yy), sizeof(realtype) * FURUTA_NX);
    CHECK(IDAGetNumSteps(mem, &nst), "IDAGetNumSteps");
    CHECK(IDAGetNumResEvals(mem, &nre), "IDAGetNumResEvals");
    CHECK(IDAGetNumJacEvals(mem, &nje), "IDAGetNumJacEvals");
    CHECK(IDAGetNumErrTestFails(mem, &netf), "IDAGetNumErrTestFails");
    stats->steps += nst;
    stats->rhs_evals += nre;
    stats->jac_evals += nje;
    stats->rejected += netf;
done:
    return rc;
}

int furuta_idas_segment(furuta_real x[FURUTA_NX], double a, double b, const furuta_segment *seg,
                        const furuta_real p[FURUTA_NP], const double *times, int m, furuta_real *out,
                        const furuta_options *opt, furuta_stats *stats, char *err, size_t errlen) {
    furuta_idas *s = furuta_idas_new(opt, err, errlen);
    int rc;
    if (!s) return -1;
    rc = furuta_idas_run(s, x, a, b, seg, p, times, m, out, stats, err, errlen);
    furuta_idas_free(s);
    return rc;
}
