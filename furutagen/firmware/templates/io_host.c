/* @@BANNER@@ */
/* io_host.c - the host channel of the host build (--target host): stdin and stdout, no counter. */
#define _POSIX_C_SOURCE 200112L
#include "io.h"

#include <stdlib.h>
#include <unistd.h>

int io_init(void) {
    return 0;
}

int io_read(void *buf, int n) {
    char *p = (char *)buf;
    while (n > 0) {
        ssize_t got = read(0, p, (size_t)n);
        if (got <= 0) return -1;
        p += got;
        n -= (int)got;
    }
    return 0;
}

void io_write(const void *buf, int n) {
    const char *p = (const char *)buf;
    while (n > 0) {
        ssize_t put = write(1, p, (size_t)n);
        if (put <= 0) exit(1);
        p += put;
        n -= (int)put;
    }
}

unsigned long io_clock(void) {
    return 0;
}

unsigned long io_clock_mask(void) {
    return 0;
}

void io_calibrate(unsigned long *ticks_1000, unsigned long *ticks_2000) {
    *ticks_1000 = 0;
    *ticks_2000 = 0;
}

void io_exit(void) {
    exit(0);
}
