/* @@BANNER@@ */
/*
 * port.h - the hooks a port of the firmware fills in (main.c calls them; see README.md).
 *
 * A port for a real board implements them in its own port_*.c (port_board.c is the outline);
 * port_pil.c implements them for processor-in-the-loop runs, where the host plays the plant.
 */
#ifndef FIRMWARE_PORT_H
#define FIRMWARE_PORT_H

#include "furuta_board.h"

#define FIRMWARE_DT @@DT@@f              /* s: the sample time the gain was designed for */
#define FIRMWARE_COUNTS_PER_REV @@COUNTS@@L   /* encoder counts per revolution */

/* Clocks, encoder counters, the amplifier (its output off). 0 on success. */
int port_init(void);
/* The two encoders' counts now (arm, pendulum). 0, or non-zero to stop the loop. */
int port_read_encoders(long counts[FURUTA_NQ]);
/* The motor command in @@INPUT_UNIT@@ (already clipped to +-u_max); positive u turns the arm
   the way theta0 grows (counter-clockwise seen from above on the QUBE). */
void port_write_command(furuta_real u);
/* Block until the next sample instant (every FIRMWARE_DT s). */
void port_wait_tick(void);
/* A free-running counter for the cost of one step (0 where there is none). */
unsigned long port_clock(void);
/* Telemetry after each sample (may do nothing): the command, the board's estimate, the cost. */
void port_report(const furuta_board *b, furuta_real u, unsigned long cost);
/* After the loop (the command is already 0). */
void port_exit(void);

#endif
