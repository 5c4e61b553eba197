/* Cost of one call of the generated forward dynamics, in a C loop (bench/run.py builds it). */
#define _POSIX_C_SOURCE 199309L
#include "furuta.h"

#include <stdio.h>
#include <stdlib.h>
#include <time.h>

int main(int argc, char **argv) {
    long i, n = argc > 1 ? atol(argv[1]) : 10000000L;
    furuta_real x[FURUTA_NX] = {0.1, 3.0, 0.2, -0.3}, xdot[FURUTA_NX], p[FURUTA_NP];
    volatile furuta_real scale = 1; /* parameters are run-time data, as with --set: no constant folding */
    double sink = 0;
    struct timespec a, b;
    for (i = 0; i < FURUTA_NP; i++) p[i] = furuta_default_params[i] * scale;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (i = 0; i < n; i++) {
        x[1] = 3.0 + 1e-9 * (double)(i & 1023); /* a changing state: no hoisting by the compiler */
        furuta_fd(x, 0.1, p, xdot);
        sink += xdot[3];
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    printf("%.4f %.17g\n", ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / (double)n,
           sink);
    return 0;
}
