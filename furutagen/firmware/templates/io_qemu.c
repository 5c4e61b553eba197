/* @@BANNER@@ */
/* io_qemu.c - the host channel through Arm semihosting (the ":tt" console, which QEMU connects to
   its stdin and stdout) and SysTick as the step counter. Under `qemu-system-arm -icount shift=S`
   virtual time advances 2^S ns per instruction, so SysTick ticks count instructions. */
#include "io.h"

#define SYST_CSR (*(volatile unsigned long *)0xE000E010UL)
#define SYST_RVR (*(volatile unsigned long *)0xE000E014UL)
#define SYST_CVR (*(volatile unsigned long *)0xE000E018UL)

static int in_fd = -1, out_fd = -1;

static int semihost(int op, void *arg) {
    register int r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static int open_console(int mode) {
    static const char name[] = ":tt";
    unsigned long args[3];
    args[0] = (unsigned long)name;
    args[1] = (unsigned long)mode;
    args[2] = 3;
    return semihost(0x01, args);      /* SYS_OPEN */
}

int io_init(void) {
    in_fd = open_console(0);          /* "r" */
    out_fd = open_console(4);         /* "w" */
    SYST_RVR = 0xFFFFFFUL;
    SYST_CVR = 0;
    SYST_CSR = 5;                     /* enabled, processor clock, no interrupt */
    return in_fd < 0 || out_fd < 0;
}

int io_read(void *buf, int n) {
    unsigned char *p = (unsigned char *)buf;
    while (n > 0) {
        unsigned long args[3];
        int left;
        args[0] = (unsigned long)in_fd;
        args[1] = (unsigned long)p;
        args[2] = (unsigned long)n;
        left = semihost(0x06, args);  /* SYS_READ: the number of bytes not read */
        if (left < 0 || left >= n) return -1;
        p += n - left;
        n = left;
    }
    return 0;
}

void io_write(const void *buf, int n) {
    unsigned long args[3];
    args[0] = (unsigned long)out_fd;
    args[1] = (unsigned long)buf;
    args[2] = (unsigned long)n;
    semihost(0x05, args);             /* SYS_WRITE */
}

unsigned long io_clock(void) {
    return 0xFFFFFFUL - SYST_CVR;     /* SysTick counts down */
}

unsigned long io_clock_mask(void) {
    return 0xFFFFFFUL;
}

/* n passes of a two-instruction loop (subs, bne): 2 n instructions plus a constant */
static unsigned long spin(unsigned long n) {
    unsigned long a = io_clock(), b;
    __asm__ volatile("1:\n\tsubs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
    b = io_clock();
    return (b - a) & 0xFFFFFFUL;
}

void io_calibrate(unsigned long *ticks_1000, unsigned long *ticks_2000) {
    *ticks_1000 = spin(500);          /* 1000 loop instructions */
    *ticks_2000 = spin(1000);         /* 2000: the difference is 1000 instructions */
}

void io_exit(void) {
    unsigned long args[2];
    args[0] = 0x20026UL;              /* ADP_Stopped_ApplicationExit */
    args[1] = 0;
    semihost(0x20, args);             /* SYS_EXIT_EXTENDED */
    for (;;) {
    }
}
