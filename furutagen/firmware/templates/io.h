/* @@BANNER@@ */
/* io.h - the byte channel to the host of a processor-in-the-loop run and a step counter:
   io_qemu.c (semihosting and SysTick under QEMU) or io_host.c (stdin/stdout, no counter). */
#ifndef FIRMWARE_IO_H
#define FIRMWARE_IO_H

/* 0 on success. */
int io_init(void);
/* Exactly n bytes from the host: 0, or -1 when the host has gone. */
int io_read(void *buf, int n);
void io_write(const void *buf, int n);
/* A free-running up-counter (QEMU -icount: SysTick, 24 bits) and its mask; 0 on the host. */
unsigned long io_clock(void);
unsigned long io_clock_mask(void);
/* Counter ticks of 1000 and of 2000 instructions of a counted loop plus the same overhead (their
   difference is 1000 instructions: it turns ticks into instructions under -icount). */
void io_calibrate(unsigned long *ticks_1000, unsigned long *ticks_2000);
void io_exit(void);

#endif
