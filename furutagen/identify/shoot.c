/* furutagen identify: RK4 over every shooting segment with forward sensitivities.
 *
 * Appended to CasADi's generated code of `furuta_acc(x[4], u, p[np]) -> a[2]` (the
 * accelerations: the model's xdot is (x[2], x[3], a)) and `furuta_acc_jac(x, u, p) -> (a,
 * da/dx (2x4), da/dp (2 x np))` (dense, column-major), and to FURUTA_SUBSTEPS. One sample
 * interval, whose held input reaches the plant d late, is one RK4 step of length d under the
 * previous input and FURUTA_SUBSTEPS steps over the rest under the input (as
 * `furutagen.identify.shooting.rk4_step_graph` builds it for IPOPT).
 *
 * One call integrates all segments: segment j starts at X[j] and takes `len` intervals with
 * inputs U[j][i] and lengths H[j][i] (a shorter segment is padded with h = 0, whose step is the
 * identity). With S non-NULL it also carries S = d x / d(x_j, z) (4 x m, m = 4 + nf, row-major)
 * from S_0 = [I 0] through every stage of every step: the derivative of the RK4 formula is RK4
 * on the variational equation K = df/dx Y + df/dp P with the Jacobians at the stage points, so
 * these are the exact derivatives of the discrete trajectory. Propagating only the m columns
 * needed, with the model's Jacobian at each stage, takes a third of the operations of
 * differentiating the whole interval's graph (its full Jacobian in x and all np parameters).
 *
 * UP holds each step's previous input. A free index idx[c] < 0 is the delay: it enters through
 * the steps' lengths (d hh / d z_c = scale[c] for the first, -scale[c] / FURUTA_SUBSTEPS for the
 * others). A padding step (h = 0) takes d = 0.
 */
#include <stdlib.h>

#define FURUTA_EXPORT __attribute__((visibility("default")))
#define MAX_M 24

typedef struct {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    const double *p, *scale;
    const int *idx;
    int nf, m;
    double Jx[8], *Jp;   /* da/dx 2x4, da/dp 2 x np, column-major */
} shoot_ctx;

/* k = f(y) under the input v; with Y (4 x m) also K = df/dx Y + df/dp P, P the free
   parameters' columns (parameter = z * scale) */
static int stage(shoot_ctx *c, const double *y, double v, double *k, const double *Y, double *K) {
    const int m = c->m;
    c->arg[0] = y; c->arg[1] = &v; c->arg[2] = c->p;
    c->res[0] = k + 2;
    if (Y) {
        c->res[1] = c->Jx; c->res[2] = c->Jp;
        if (furuta_acc_jac(c->arg, c->res, c->iw, c->w, 0)) return 1;
    } else if (furuta_acc(c->arg, c->res, c->iw, c->w, 0)) {
        return 1;
    }
    k[0] = y[2];
    k[1] = y[3];
    if (!Y) return 0;
    for (int q = 0; q < m; ++q) {
        K[q] = Y[2 * m + q];
        K[m + q] = Y[3 * m + q];
    }
    for (int r = 0; r < 2; ++r) {
        const double j0 = c->Jx[r], j1 = c->Jx[r + 2], j2 = c->Jx[r + 4], j3 = c->Jx[r + 6];
        double *Kr = K + (2 + r) * m;
        for (int q = 0; q < m; ++q) Kr[q] = j0 * Y[q] + j1 * Y[m + q] + j2 * Y[2 * m + q] + j3 * Y[3 * m + q];
        for (int q = 0; q < c->nf; ++q)
            if (c->idx[q] >= 0) Kr[4 + q] += c->Jp[r + 2 * c->idx[q]] * c->scale[q];
    }
    return 0;
}

/* y = x + a k, and Y = S + a K + b k dh^T with dh nonzero in column cd only (dhv) */
static void advance(const double *x, double a, const double *k, double *y, const double *S, const double *K,
                    double *Y, int m, int cd, double b) {
    for (int r = 0; r < 4; ++r) y[r] = x[r] + a * k[r];
    if (!S) return;
    for (int q = 0; q < 4 * m; ++q) Y[q] = S[q] + a * K[q];
    if (cd >= 0)
        for (int r = 0; r < 4; ++r) Y[r * m + cd] += b * k[r];
}

/* One RK4 step of length hh under the input v: x (and S, when not NULL) in place. dhv is
   d hh / d z in the delay's column cd (-1: none). */
static int rk4(shoot_ctx *c, double *x, double v, double hh, double *S, int cd, double dhv) {
    double k1[4], k2[4], k3[4], k4[4], y[4];
    double K1[4 * MAX_M], K2[4 * MAX_M], K3[4 * MAX_M], K4[4 * MAX_M], Y[4 * MAX_M];
    const int m = c->m;
    const double half = hh / 2, sixth = hh / 6;
    if (stage(c, x, v, k1, S, K1)) return 1;
    advance(x, half, k1, y, S, K1, Y, m, cd, dhv / 2);
    if (stage(c, y, v, k2, S ? Y : NULL, K2)) return 1;
    advance(x, half, k2, y, S, K2, Y, m, cd, dhv / 2);
    if (stage(c, y, v, k3, S ? Y : NULL, K3)) return 1;
    advance(x, hh, k3, y, S, K3, Y, m, cd, dhv);
    if (stage(c, y, v, k4, S ? Y : NULL, K4)) return 1;
    for (int r = 0; r < 4; ++r) {
        const double sum = k1[r] + 2 * k2[r] + 2 * k3[r] + k4[r];
        x[r] = x[r] + sixth * sum;
        if (S && cd >= 0) S[r * m + cd] += dhv / 6 * sum;
    }
    if (S)
        for (int q = 0; q < 4 * m; ++q) S[q] += sixth * (K1[q] + 2 * K2[q] + 2 * K3[q] + K4[q]);
    return 0;
}

FURUTA_EXPORT int furuta_shoot(int nseg, int len, int np, int nf, const double *X, const double *U,
                               const double *H, const double *UP, double delay, const double *p,
                               const int *idx, const double *scale, double *xs, double *S)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w, a_arg, a_res, a_iw, a_w;
    if (furuta_acc_jac_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
    if (furuta_acc_work(&a_arg, &a_res, &a_iw, &a_w)) return 1;
    if (a_arg > sz_arg) sz_arg = a_arg;   /* one work area serves both functions */
    if (a_res > sz_res) sz_res = a_res;
    if (a_iw > sz_iw) sz_iw = a_iw;
    if (a_w > sz_w) sz_w = a_w;
    shoot_ctx c;
    c.arg = malloc(sizeof(*c.arg) * (size_t)(sz_arg > 3 ? sz_arg : 3));
    c.res = malloc(sizeof(*c.res) * (size_t)(sz_res > 3 ? sz_res : 3));
    c.iw = malloc(sizeof(*c.iw) * (size_t)(sz_iw > 0 ? sz_iw : 1));
    c.w = malloc(sizeof(*c.w) * (size_t)(sz_w > 0 ? sz_w : 1));
    c.Jp = malloc(sizeof(double) * (size_t)(2 * np));
    c.p = p; c.scale = scale; c.idx = idx; c.nf = nf; c.m = 4 + nf;
    const int m = c.m;
    int status = 0, cd = -1;
    if (!c.arg || !c.res || !c.iw || !c.w || !c.Jp) { status = 2; goto done; }
    if (m > MAX_M) { status = 3; goto done; }
    for (int q = 0; q < nf; ++q)
        if (idx[q] < 0) cd = 4 + q;
    double x[4], Sk[4 * MAX_M];
    for (int j = 0; j < nseg; ++j) {
        for (int r = 0; r < 4; ++r) x[r] = X[4 * j + r];
        for (int r = 0; r < 4; ++r)
            for (int q = 0; q < m; ++q) Sk[r * m + q] = (q == r) ? 1.0 : 0.0;
        for (int i = 0; i < len; ++i) {
            const size_t at = (size_t)j * len + i;
            const double u = U[at], up = UP[at], h = H[at], d = h > 0.0 ? delay : 0.0;
            double *Sp = S ? Sk : NULL;
            /* d hh / d z of the delay's column: the steps' lengths are d and (h - d) / n */
            const double dz = cd >= 0 && h > 0.0 ? scale[cd - 4] : 0.0;
            if (rk4(&c, x, up, d, Sp, cd, dz)) { status = 4; goto done; }
            for (int s = 0; s < FURUTA_SUBSTEPS; ++s)
                if (rk4(&c, x, u, (h - d) / FURUTA_SUBSTEPS, Sp, cd, -dz / FURUTA_SUBSTEPS)) { status = 4; goto done; }
            for (int r = 0; r < 4; ++r) xs[4 * at + r] = x[r];
            if (S)
                for (int q = 0; q < 4 * m; ++q) S[(size_t)4 * m * at + q] = Sk[q];
        }
    }
done:
    free(c.arg); free(c.res); free(c.iw); free(c.w); free(c.Jp);
    return status;
}
