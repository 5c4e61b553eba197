/* @@BANNER@@ */
/*
 * furuta_rig.h - the device side of furutagen's serial rig protocol and the encoder emulation:
 * the code a board's firmware (ESP32/STM32/Arduino with two encoders and a motor driver) runs
 * to talk to `furutagen run --device serial:PATH`, and that `furutagen rig --pty` runs on the
 * generated plant. No heap, no stdio, no globals; single-precision clean (the only floating
 * point of the protocol is float; the emulation uses furuta_real).
 *
 * Frame (every multi-byte field little-endian):
 *   START 0xA5 | LEN (1 byte) | SEQ (2 bytes) | TYPE (1 byte) | BODY (LEN - 1 bytes) | CRC (2 bytes)
 *   LEN counts TYPE and BODY (1 .. FURUTA_RIG_MAX_LEN); SEQ counts the sender's frames (each side
 *   its own, +1 per frame, wrapping at 65536); CRC is CRC-16/CCITT-FALSE (polynomial 0x1021,
 *   initial value 0xFFFF, no reflection, no final xor) over LEN, SEQ, TYPE and BODY.
 * Host to device:
 *   HELLO 0x01 (no body)              -> INFO
 *   ARM   0x02 (no body)              -> STATE; clears a watchdog trip, output stays 0 until SET
 *   READ  0x03 u32 host time, us      -> STATE (its echo field is this frame's SEQ)
 *   SET   0x04 f32 u                  the output, clamped to +-u_max; ignored unless armed
 *   SAFE  0x05 (no body)              output 0 and disarm
 *   BEAT  0x06 (no body)              heartbeat only
 * Device to host:
 *   INFO  0x81 u8 version, u32 counts/rev arm, u32 counts/rev pendulum, u32 watchdog window us,
 *              f32 u_max
 *   STATE 0x82 u32 device time us, i32 counts arm, i32 counts pendulum, f32 applied output,
 *              u8 status (bit 0 armed, bit 1 watchdog tripped), u16 echo (SEQ of the READ),
 *              u16 valid frames received (mod 65536), u16 rejected frames (bad LEN or CRC, mod 65536)
 * Watchdog: every valid host frame is a heartbeat. While armed, a gap longer than the window
 * (watchdog_us, measured by furuta_rig_device_tick on the device clock) sets the output to 0,
 * disarms and sets the tripped bit; only ARM re-arms. Call the tick at least every window / 4.
 * Resynchronisation: bytes before a START are dropped; a candidate frame whose LEN is out of range
 * or whose CRC fails loses its START byte and the bytes after it are scanned again, so a frame
 * inside garbage or after a truncated frame is still found; a partial frame older than
 * FURUTA_RIG_STALE_US is given up the same way (the tick does it).
 */
#ifndef FURUTA_RIG_H
#define FURUTA_RIG_H

#include <stddef.h>
#include <stdint.h>

#include "furuta.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FURUTA_RIG_VERSION 1
#define FURUTA_RIG_START 0xA5u
#define FURUTA_RIG_MAX_LEN 32u
/* START + LEN + SEQ (2) + CRC (2) around the LEN bytes */
#define FURUTA_RIG_OVERHEAD 6u
#define FURUTA_RIG_MAX_FRAME (FURUTA_RIG_MAX_LEN + FURUTA_RIG_OVERHEAD)
/* a partial frame pending longer than this (device clock) is given up */
#define FURUTA_RIG_STALE_US 2000u

enum {
    FURUTA_RIG_HELLO = 0x01, FURUTA_RIG_ARM = 0x02, FURUTA_RIG_READ = 0x03, FURUTA_RIG_SET = 0x04,
    FURUTA_RIG_SAFE = 0x05, FURUTA_RIG_BEAT = 0x06,
    FURUTA_RIG_INFO = 0x81, FURUTA_RIG_STATE = 0x82
};
#define FURUTA_RIG_STATUS_ARMED 0x01u
#define FURUTA_RIG_STATUS_TRIPPED 0x02u

typedef struct {
    uint16_t seq;
    uint8_t type;
    uint8_t len;                                /* body length (LEN - 1) */
    uint8_t body[FURUTA_RIG_MAX_LEN];
} furuta_rig_frame;

typedef struct {
    uint8_t buf[FURUTA_RIG_MAX_FRAME];
    size_t n;                                   /* bytes pending in buf */
    uint32_t since_us;                          /* device time the pending candidate started */
    uint32_t last_us;                           /* device time of the latest byte */
    uint32_t rejected;                          /* candidates with a bad LEN or CRC, or stale */
    uint32_t dropped;                           /* bytes dropped while resynchronising */
} furuta_rig_parser;

typedef struct {
    /* configuration: set by furuta_rig_device_init, may be changed before use */
    uint32_t watchdog_us;                       /* heartbeat window, us */
    float u_max;                                /* every SET is clamped to +-u_max */
    uint32_t counts_per_rev[2];                 /* reported in INFO */
    /* input: the firmware writes the encoder counts before each furuta_rig_device_receive */
    int32_t counts[2];
    /* output: what the motor driver applies */
    float u;
    uint8_t armed, tripped;
    /* bookkeeping */
    uint32_t now_us, last_rx_us, trip_us, trips;
    uint16_t tx_seq, rx_seq;
    uint32_t rx_frames, rx_gaps;                /* valid frames; SEQ jumps seen */
    int have_rx;
    furuta_rig_parser parser;
} furuta_rig_device;

/* CRC-16/CCITT-FALSE of data[0..n). */
uint16_t furuta_rig_crc16(const uint8_t *data, size_t n);
/* Write one frame into out (capacity cap); returns its size, or 0 if len > MAX_LEN - 1 or cap is
   too small. */
size_t furuta_rig_encode(uint16_t seq, uint8_t type, const uint8_t *body, size_t len, uint8_t *out,
                         size_t cap);

void furuta_rig_parser_init(furuta_rig_parser *p);
/* Append one received byte at device time now_us. */
void furuta_rig_parser_push(furuta_rig_parser *p, uint8_t byte, uint32_t now_us);
/* 1 and the next valid frame in *out, or 0 when more bytes are needed. Call it until it returns
   0 after every push. */
int furuta_rig_parser_next(furuta_rig_parser *p, furuta_rig_frame *out);
/* Give up a partial frame pending longer than FURUTA_RIG_STALE_US (then call next again). */
int furuta_rig_parser_expire(furuta_rig_parser *p, uint32_t now_us);

/* Little-endian field access. */
void furuta_rig_put_u16(uint8_t *b, uint16_t v);
void furuta_rig_put_u32(uint8_t *b, uint32_t v);
void furuta_rig_put_f32(uint8_t *b, float v);
uint16_t furuta_rig_get_u16(const uint8_t *b);
uint32_t furuta_rig_get_u32(const uint8_t *b);
float furuta_rig_get_f32(const uint8_t *b);

/* Defaults: watchdog window, output limit and counts per revolution; output 0, disarmed. */
void furuta_rig_device_init(furuta_rig_device *d, uint32_t watchdog_us, float u_max, uint32_t counts_arm,
                            uint32_t counts_pendulum);
/* Feed received bytes at device time now_us; every complete frame is acted on and its reply
   written to out (capacity cap). Returns the number of reply bytes. */
size_t furuta_rig_device_receive(furuta_rig_device *d, const uint8_t *in, size_t n, uint32_t now_us,
                                 uint8_t *out, size_t cap);
/* The periodic duties at device time now_us: the watchdog and stale partial frames (which may
   complete frames behind them: their replies go to out). Returns the number of reply bytes. */
size_t furuta_rig_device_tick(furuta_rig_device *d, uint32_t now_us, uint8_t *out, size_t cap);

/* sizeof(furuta_rig_device): lets a binding (furutagen's ctypes) check its mirror of the struct. */
size_t furuta_rig_device_size(void);

/* Encoder emulation: the counts of a quadrature encoder with counts_per_rev counts per turn whose
   count is 0 at the angle zero and grows with sign * (angle - zero):
   round(sign * (angle - zero) * counts_per_rev / (2 pi)), saturated to the int32 range. */
int32_t furuta_rig_counts(furuta_real angle, furuta_real zero, int sign, uint32_t counts_per_rev);

#ifdef __cplusplus
}
#endif

#endif /* FURUTA_RIG_H */
