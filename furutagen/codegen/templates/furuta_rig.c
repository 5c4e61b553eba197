/* @@BANNER@@ */
/* furuta_rig.c - the device side of the serial rig protocol and the encoder emulation (see
   furuta_rig.h for the frame layout, the messages, the watchdog and the resynchronisation). */
#include "furuta_rig.h"

#include <math.h>
#include <string.h>

uint16_t furuta_rig_crc16(const uint8_t *data, size_t n) {
    uint16_t crc = 0xFFFFu;
    size_t i;
    int bit;
    for (i = 0; i < n; i++) {
        crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)data[i] << 8));
        for (bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000u) ? (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

void furuta_rig_put_u16(uint8_t *b, uint16_t v) {
    b[0] = (uint8_t)(v & 0xFFu);
    b[1] = (uint8_t)(v >> 8);
}

void furuta_rig_put_u32(uint8_t *b, uint32_t v) {
    b[0] = (uint8_t)(v & 0xFFu);
    b[1] = (uint8_t)((v >> 8) & 0xFFu);
    b[2] = (uint8_t)((v >> 16) & 0xFFu);
    b[3] = (uint8_t)(v >> 24);
}

/* IEEE-754 binary32 bits (every target of this code stores float so) */
void furuta_rig_put_f32(uint8_t *b, float v) {
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    furuta_rig_put_u32(b, bits);
}

uint16_t furuta_rig_get_u16(const uint8_t *b) {
    return (uint16_t)(b[0] | (uint16_t)(b[1] << 8));
}

uint32_t furuta_rig_get_u32(const uint8_t *b) {
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
}

float furuta_rig_get_f32(const uint8_t *b) {
    uint32_t bits = furuta_rig_get_u32(b);
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

size_t furuta_rig_encode(uint16_t seq, uint8_t type, const uint8_t *body, size_t len, uint8_t *out,
                         size_t cap) {
    size_t total = len + 1u + FURUTA_RIG_OVERHEAD;
    uint16_t crc;
    if (len + 1u > FURUTA_RIG_MAX_LEN || cap < total) return 0;
    out[0] = (uint8_t)FURUTA_RIG_START;
    out[1] = (uint8_t)(len + 1u);
    furuta_rig_put_u16(out + 2, seq);
    out[4] = type;
    if (len) memcpy(out + 5, body, len);
    crc = furuta_rig_crc16(out + 1, len + 4u);
    furuta_rig_put_u16(out + 5 + len, crc);
    return total;
}

void furuta_rig_parser_init(furuta_rig_parser *p) {
    memset(p, 0, sizeof *p);
}

/* drop k bytes from the front of the buffer */
static void parser_drop(furuta_rig_parser *p, size_t k) {
    if (k >= p->n) {
        p->n = 0;
        return;
    }
    memmove(p->buf, p->buf + k, p->n - k);
    p->n -= k;
    p->since_us = p->last_us;   /* the rest arrived no later than the latest byte: never older */
}

void furuta_rig_parser_push(furuta_rig_parser *p, uint8_t byte, uint32_t now_us) {
    if (p->n == sizeof p->buf) {   /* cannot happen when next() is drained; never overflow */
        parser_drop(p, 1);
        p->dropped++;
    }
    if (p->n == 0) p->since_us = now_us;
    p->last_us = now_us;
    p->buf[p->n++] = byte;
}

int furuta_rig_parser_next(furuta_rig_parser *p, furuta_rig_frame *out) {
    while (p->n > 0) {
        size_t len, total;
        if (p->buf[0] != FURUTA_RIG_START) {
            parser_drop(p, 1);
            p->dropped++;
            continue;
        }
        if (p->n < 2) return 0;
        len = p->buf[1];
        if (len < 1u || len > FURUTA_RIG_MAX_LEN) {
            parser_drop(p, 1);
            p->rejected++;
            continue;
        }
        total = len + FURUTA_RIG_OVERHEAD;
        if (p->n < total) return 0;
        if (furuta_rig_crc16(p->buf + 1, len + 3u) != furuta_rig_get_u16(p->buf + 4 + len)) {
            parser_drop(p, 1);
            p->rejected++;
            continue;
        }
        out->seq = furuta_rig_get_u16(p->buf + 2);
        out->type = p->buf[4];
        out->len = (uint8_t)(len - 1u);
        memcpy(out->body, p->buf + 5, len - 1u);
        parser_drop(p, total);
        return 1;
    }
    return 0;
}

int furuta_rig_parser_expire(furuta_rig_parser *p, uint32_t now_us) {
    if (p->n == 0 || (uint32_t)(now_us - p->since_us) <= FURUTA_RIG_STALE_US) return 0;
    parser_drop(p, 1);   /* the stale START: what follows is scanned again */
    p->rejected++;
    return 1;
}

void furuta_rig_device_init(furuta_rig_device *d, uint32_t watchdog_us, float u_max, uint32_t counts_arm,
                            uint32_t counts_pendulum) {
    memset(d, 0, sizeof *d);
    d->watchdog_us = watchdog_us;
    d->u_max = u_max;
    d->counts_per_rev[0] = counts_arm;
    d->counts_per_rev[1] = counts_pendulum;
    furuta_rig_parser_init(&d->parser);
}

static size_t reply(furuta_rig_device *d, uint8_t type, const uint8_t *body, size_t len, uint8_t *out,
                    size_t cap) {
    size_t n = furuta_rig_encode(d->tx_seq, type, body, len, out, cap);
    if (n) d->tx_seq++;
    return n;
}

static size_t reply_state(furuta_rig_device *d, uint16_t echo, uint8_t *out, size_t cap) {
    uint8_t b[23];
    furuta_rig_put_u32(b, d->now_us);
    furuta_rig_put_u32(b + 4, (uint32_t)d->counts[0]);
    furuta_rig_put_u32(b + 8, (uint32_t)d->counts[1]);
    furuta_rig_put_f32(b + 12, d->u);
    b[16] = (uint8_t)((d->armed ? FURUTA_RIG_STATUS_ARMED : 0u) | (d->tripped ? FURUTA_RIG_STATUS_TRIPPED : 0u));
    furuta_rig_put_u16(b + 17, echo);
    furuta_rig_put_u16(b + 19, (uint16_t)(d->rx_frames & 0xFFFFu));
    furuta_rig_put_u16(b + 21, (uint16_t)(d->parser.rejected & 0xFFFFu));
    return reply(d, FURUTA_RIG_STATE, b, sizeof b, out, cap);
}

static size_t act(furuta_rig_device *d, const furuta_rig_frame *f, uint8_t *out, size_t cap) {
    if (d->have_rx && f->seq != (uint16_t)(d->rx_seq + 1u)) d->rx_gaps++;
    d->have_rx = 1;
    d->rx_seq = f->seq;
    d->rx_frames++;
    d->last_rx_us = d->now_us;
    switch (f->type) {
    case FURUTA_RIG_HELLO: {
        uint8_t b[17];
        b[0] = (uint8_t)FURUTA_RIG_VERSION;
        furuta_rig_put_u32(b + 1, d->counts_per_rev[0]);
        furuta_rig_put_u32(b + 5, d->counts_per_rev[1]);
        furuta_rig_put_u32(b + 9, d->watchdog_us);
        furuta_rig_put_f32(b + 13, d->u_max);
        return reply(d, FURUTA_RIG_INFO, b, sizeof b, out, cap);
    }
    case FURUTA_RIG_ARM:
        d->armed = 1;
        d->tripped = 0;
        d->u = 0.0f;
        return reply_state(d, f->seq, out, cap);
    case FURUTA_RIG_READ:
        return reply_state(d, f->seq, out, cap);
    case FURUTA_RIG_SET:
        if (f->len >= 4u && d->armed) {
            float u = furuta_rig_get_f32(f->body);
            if (!(u == u)) u = 0.0f;   /* NaN: nothing sensible to apply */
            if (u > d->u_max) u = d->u_max;
            if (u < -d->u_max) u = -d->u_max;
            d->u = u;
        }
        return 0;
    case FURUTA_RIG_SAFE:
        d->u = 0.0f;
        d->armed = 0;
        return 0;
    default:   /* BEAT and unknown types: a heartbeat only */
        return 0;
    }
}

static size_t drain(furuta_rig_device *d, uint8_t *out, size_t cap) {
    furuta_rig_frame f;
    size_t used = 0;
    while (furuta_rig_parser_next(&d->parser, &f))
        used += act(d, &f, out + used, cap - used);
    return used;
}

size_t furuta_rig_device_receive(furuta_rig_device *d, const uint8_t *in, size_t n, uint32_t now_us,
                                 uint8_t *out, size_t cap) {
    size_t i, used = 0;
    d->now_us = now_us;
    for (i = 0; i < n; i++) {
        furuta_rig_parser_push(&d->parser, in[i], now_us);
        used += drain(d, out + used, cap - used);
    }
    return used;
}

size_t furuta_rig_device_tick(furuta_rig_device *d, uint32_t now_us, uint8_t *out, size_t cap) {
    size_t used = 0;
    d->now_us = now_us;
    if (d->armed && (uint32_t)(now_us - d->last_rx_us) > d->watchdog_us) {
        d->u = 0.0f;
        d->armed = 0;
        d->tripped = 1;
        d->trip_us = now_us;
        d->trips++;
    }
    while (furuta_rig_parser_expire(&d->parser, now_us))
        used += drain(d, out + used, cap - used);
    return used;
}

size_t furuta_rig_device_size(void) {
    return sizeof(furuta_rig_device);
}

int32_t furuta_rig_counts(furuta_real angle, furuta_real zero, int sign, uint32_t counts_per_rev) {
    const furuta_real two_pi = (furuta_real)6.283185307179586;
    furuta_real c = FURUTA_MATH(floor)((furuta_real)sign * (angle - zero) * (furuta_real)counts_per_rev / two_pi
                                       + (furuta_real)0.5);
    if (!(c == c)) return 0;
    if (c >= (furuta_real)2147483647.0) return INT32_MAX;
    if (c < (furuta_real)-2147483648.0) return INT32_MIN;
    return (int32_t)c;
}
