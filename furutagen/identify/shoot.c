/* furutagen identify: RK4 over every shooting segment with forward sensitivities.
 *
 * Appended to CasADi's generated code of `furuta_rk4_sens(x[4], u, u_prev, p[np], h, d) ->
 * (x+[4], A = dx+/dx (4x4), B = dx+/dp (4 x np), Bd = dx+/dd (4))` (dense, column-major): one
 * sample interval whose held input reaches the plant d late; and of `furuta_rk4_plain`, the same
 * step without its Jacobians (used when S is NULL). One call integrates all
 * segments: segment j starts at X[j] and takes `len` steps with inputs U[j][i] and steps H[j][i]
 * (a shorter segment is padded with h = 0, whose step is the identity). With S non-NULL it also
 * propagates S = d x / d(x_j, z) (4 x m, m = 4 + nf, row-major) from S_0 = [I 0] by
 * S+ = A S + [0, B[:, idx] * scale]: the exact derivatives of the discrete trajectory.
 *
 * UP holds each step's previous input. A free index idx[c] < 0 is the delay: its column is
 * Bd * scale[c]. A padding step (h = 0) takes d = 0.
 */
#include <stdlib.h>

#define FURUTA_EXPORT __attribute__((visibility("default")))

FURUTA_EXPORT int furuta_shoot(int nseg, int len, int np, int nf, const double *X, const double *U,
                               const double *H, const double *UP, double delay, const double *p,
                               const int *idx, const double *scale, double *xs, double *S)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    casadi_int pl_arg, pl_res, pl_iw, pl_w;
    if (furuta_rk4_sens_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
    if (furuta_rk4_plain_work(&pl_arg, &pl_res, &pl_iw, &pl_w)) return 1;
    if (pl_arg > sz_arg) sz_arg = pl_arg;   /* one work area serves both functions */
    if (pl_res > sz_res) sz_res = pl_res;
    if (pl_iw > sz_iw) sz_iw = pl_iw;
    if (pl_w > sz_w) sz_w = pl_w;
    const casadi_real **arg = malloc(sizeof(*arg) * (size_t)(sz_arg > 6 ? sz_arg : 6));
    casadi_real **res = malloc(sizeof(*res) * (size_t)(sz_res > 4 ? sz_res : 4));
    casadi_int *iw = malloc(sizeof(*iw) * (size_t)(sz_iw > 0 ? sz_iw : 1));
    casadi_real *w = malloc(sizeof(*w) * (size_t)(sz_w > 0 ? sz_w : 1));
    double *B = malloc(sizeof(double) * (size_t)(4 * np));
    int m = 4 + nf, status = 0;
    if (!arg || !res || !iw || !w || !B) { status = 2; goto done; }
    double x[4], u, up, h, d, A[16], Bd[4], Sk[4 * 24], Sn[4 * 24];
    if (m > 24) { status = 3; goto done; }
    for (int j = 0; j < nseg; ++j) {
        for (int r = 0; r < 4; ++r) x[r] = X[4 * j + r];
        for (int r = 0; r < 4; ++r)
            for (int c = 0; c < m; ++c) Sk[r * m + c] = (c == r) ? 1.0 : 0.0;
        for (int i = 0; i < len; ++i) {
            double *out = xs + 4 * ((size_t)j * len + i);
            u = U[(size_t)j * len + i];
            up = UP[(size_t)j * len + i];
            h = H[(size_t)j * len + i];
            d = h > 0.0 ? delay : 0.0;
            arg[0] = x; arg[1] = &u; arg[2] = &up; arg[3] = p; arg[4] = &h; arg[5] = &d;
            res[0] = out; res[1] = A; res[2] = B; res[3] = Bd;
            if (!S) {   /* the trajectory alone: the step without its Jacobians */
                if (furuta_rk4_plain(arg, res, iw, w, 0)) { status = 4; goto done; }
                for (int r = 0; r < 4; ++r) x[r] = out[r];
                continue;
            }
            if (furuta_rk4_sens(arg, res, iw, w, 0)) { status = 4; goto done; }
            for (int r = 0; r < 4; ++r) x[r] = out[r];
            for (int r = 0; r < 4; ++r) {
                for (int c = 0; c < m; ++c) {
                    double s = 0.0;
                    for (int k = 0; k < 4; ++k) s += A[r + 4 * k] * Sk[k * m + c];
                    Sn[r * m + c] = s;
                }
                for (int c = 0; c < nf; ++c)
                    Sn[r * m + 4 + c] += (idx[c] < 0 ? Bd[r] : B[r + 4 * idx[c]]) * scale[c];
            }
            double *dst = S + (size_t)4 * m * ((size_t)j * len + i);
            for (int q = 0; q < 4 * m; ++q) dst[q] = Sk[q] = Sn[q];
        }
    }
done:
    free(arg); free(res); free(iw); free(w); free(B);
    return status;
}
