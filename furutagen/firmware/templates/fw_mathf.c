/* @@BANNER@@ */
/*
 * fw_mathf.c - sinf, cosf and tanhf for the firmware, the same bits on every machine.
 *
 * The board files call libm's sinf, cosf and tanhf. Libraries differ in their last bit (newlib's
 * fdlibm kernels on the target, glibc's on a PC), and a swing-up amplifies one ulp into a
 * different trajectory; these definitions take their place on the target and in the host build
 * (`make MATH=libm` links the toolchain's instead), so a processor-in-the-loop run and the host
 * build compute bit for bit the same. They use only IEEE single-precision +, -, *, / (no
 * contraction under -std=c99) and the exact floorf and fabsf; the error, measured against double
 * precision (tests/test_firmware.py), is a few ulp at most.
 *
 *   sin, cos: x = k pi/2 + r, |r| <= pi/4, with pi/2 = P1 + P2 + P3 (Cody and Waite; k P1 and
 *             k P2 exact for |k| < 2^12, i.e. |x| < 6400); beyond that x is first reduced with
 *             fmodf by 2 pi in single precision (a float angle there is coarser than 1e-3 rad);
 *             Taylor polynomials of degree 9 (sin) and 10 (cos) on [-pi/4, pi/4].
 *   tanh:     the odd Taylor series to x^17 for |x| < 0.5; 1 - 2 / (e^2|x| + 1) above, with
 *             e^y = 2^k e^r, |r| <= ln 2 / 2 (degree 8); +-1 beyond |x| = 9.1.
 */
#include <math.h>

static const float P1 = 1.5703125f, P2 = 4.838705062866211e-4f, P3 = -4.371138828673793e-8f;
static const float TWO_OVER_PI = 0.63661977236758134f;

static float sin_kernel(float r) {
    float r2 = r * r;
    return r + r * r2 * (-1.0f / 6 + r2 * (1.0f / 120 + r2 * (-1.0f / 5040 + r2 * (1.0f / 362880))));
}

static float cos_kernel(float r) {
    float r2 = r * r;
    return 1.0f - 0.5f * r2
           + r2 * r2 * (1.0f / 24 + r2 * (-1.0f / 720 + r2 * (1.0f / 40320 + r2 * (-1.0f / 3628800))));
}

/* r and the quadrant k mod 4 of x = k pi/2 + r */
static float reduce(float x, unsigned *quadrant) {
    float k;
    if (!(fabsf(x) < 6400.0f)) x = fmodf(x, 6.2831853071795865f);
    k = floorf(x * TWO_OVER_PI + 0.5f);
    *quadrant = (unsigned)((long)k & 3L);
    return ((x - k * P1) - k * P2) - k * P3;
}

float sinf(float x) {
    unsigned q;
    float r;
    if (!(x == x) || fabsf(x) > 3.4e38f) return x - x;   /* NaN for NaN and +-inf */
    if (fabsf(x) < 1e-4f) return x;                       /* x^3/6 is below half an ulp */
    r = reduce(x, &q);
    switch (q) {
    case 0: return sin_kernel(r);
    case 1: return cos_kernel(r);
    case 2: return -sin_kernel(r);
    default: return -cos_kernel(r);
    }
}

float cosf(float x) {
    unsigned q;
    float r;
    if (!(x == x) || fabsf(x) > 3.4e38f) return x - x;
    r = reduce(x, &q);
    switch (q) {
    case 0: return cos_kernel(r);
    case 1: return -sin_kernel(r);
    case 2: return -cos_kernel(r);
    default: return sin_kernel(r);
    }
}

/* e^y for 0 <= y <= 18.2 */
static float exp_small(float y) {
    static const float L1 = 0.693145751953125f, L2 = 1.428606765330187e-6f;
    float k = floorf(y * 1.4426950408889634f + 0.5f), r = (y - k * L1) - k * L2, e;
    int n = (int)k;
    e = 1.0f + r * (1.0f + r * (0.5f + r * (1.0f / 6 + r * (1.0f / 24 + r * (1.0f / 120
        + r * (1.0f / 720 + r * (1.0f / 5040 + r * (1.0f / 40320))))))));
    while (n-- > 0) e *= 2.0f;
    return e;
}

float tanhf(float x) {
    float a = fabsf(x), t;
    if (!(x == x) || a < 1e-4f) return x;                 /* x^3/3 is below half an ulp */
    if (a < 0.5f) {
        float x2 = x * x;
        return x + x * x2 * (-1.0f / 3 + x2 * (2.0f / 15 + x2 * (-17.0f / 315 + x2 * (62.0f / 2835
               + x2 * (-1382.0f / 155925 + x2 * (21844.0f / 6081075 + x2 * (-929569.0f / 638512875
               + x2 * (6404582.0f / 10854718875.0f))))))));
    }
    t = a > 9.1f ? 1.0f : 1.0f - 2.0f / (exp_small(2.0f * a) + 1.0f);
    return x < 0 ? -t : t;
}
