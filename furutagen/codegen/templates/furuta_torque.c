/* @@BANNER@@ */
/* Input profiles with the SPECs and the CSV grammar of `furutagen simulate` (furutagen/sim/torque.py):
   zero | pulse:AMP:WIDTH | step:AMP:T0 | sine:AMP:FREQ_HZ | csv:FILE. A CSV file is UTF-8 text
   (an optional BOM, no NUL byte) read like Python's csv module (excel dialect: quotes, CR, LF
   or CRLF line ends, fields of at most 131072 characters); rows of whitespace only are
   skipped; the header is t,tau and every other row two numbers t,tau, in Python's float()
   grammar; zero-order hold. Every error names the file and the line. Only a regular file is
   read (on POSIX systems a FIFO or device is refused before reading: it could block or never
   end), and at most READ_LIMIT bytes of it (furutagen/core/files.py: READ_LIMITS). */
#if defined(__unix__) || defined(__APPLE__)
#define _POSIX_C_SOURCE 200809L /* open, fstat, fdopen; before any header */
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#define FURUTA_POSIX_FILES 1
#endif
#include "furuta.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FIELD_LIMIT 131072 /* csv.field_size_limit() of Python, in characters */
#define READ_LIMIT 67108864L /* 64 MiB: the most bytes read from a torque file */

static int fail(char *err, size_t errlen, const char *spec, const char *why) {
    if (err && errlen) snprintf(err, errlen, "torque '%s': %s", spec, why);
    return -1;
}

/* Bytes of the whitespace character (UTF-8) at s, n bytes left; 0 if there is none. Python's
   float() strips ASCII " \t\n\v\f\r" and Unicode whitespace; str.strip() also U+001C..U+001F
   (ascii_seps). */
static size_t space_len(const unsigned char *s, size_t n, int ascii_seps) {
    unsigned cp;
    if (n == 0) return 0;
    if (s[0] < 0x80) {
        if (s[0] == ' ' || (s[0] >= '\t' && s[0] <= '\r')) return 1;
        return ascii_seps && s[0] >= 0x1c && s[0] <= 0x1f ? 1 : 0;
    }
    if (n >= 2 && s[0] == 0xc2 && (s[1] == 0x85 || s[1] == 0xa0)) return 2;
    if (n < 3 || s[0] < 0xe1 || s[0] > 0xe3 || (s[1] & 0xc0) != 0x80 || (s[2] & 0xc0) != 0x80) return 0;
    cp = ((unsigned)(s[0] & 0x0f) << 12) | ((unsigned)(s[1] & 0x3f) << 6) | (unsigned)(s[2] & 0x3f);
    return cp == 0x1680 || (cp >= 0x2000 && cp <= 0x200a) || cp == 0x2028 || cp == 0x2029 || cp == 0x202f
                   || cp == 0x205f || cp == 0x3000
               ? 3 : 0;
}

/* [*b, *e): text[0..n) without its leading and trailing whitespace. */
static void trim(const char *text, size_t n, int ascii_seps, size_t *b, size_t *e) {
    const unsigned char *s = (const unsigned char *)text;
    size_t i = 0, k;
    while (i < n && (k = space_len(s + i, n - i, ascii_seps)) > 0) i += k;
    *b = *e = i;
    while (i < n) {
        k = space_len(s + i, n - i, ascii_seps);
        if (k) {
            i += k;
        } else {
            i++;
            *e = i;
        }
    }
}

static int is_digit(unsigned char c) { return c >= '0' && c <= '9'; }

/* digit (["_"] digit)*, copied without the underscores; returns how many digits */
static size_t digitpart(const unsigned char *s, size_t n, size_t *i, char *buf, size_t *o) {
    size_t count = 0;
    while (*i < n) {
        if (is_digit(s[*i])) {
            buf[(*o)++] = (char)s[(*i)++];
            count++;
        } else if (s[*i] == '_' && count > 0 && *i + 1 < n && is_digit(s[*i + 1])) {
            (*i)++;
        } else {
            break;
        }
    }
    return count;
}

static int word_is(const unsigned char *s, size_t n, const char *word) {
    size_t i;
    if (strlen(word) != n) return 0;
    for (i = 0; i < n; i++)
        if ((s[i] | 0x20) != (unsigned char)word[i]) return 0;
    return 1;
}

int furuta_parse_number(const char *text, size_t len, double *out) {
    const unsigned char *s;
    char small[128], *buf, *end;
    size_t b, e, n, i = 0, o = 0, digits;
    int rc = -1;
    double v;
    trim(text, len, 0, &b, &e);
    s = (const unsigned char *)text + b;
    n = e - b;
    if (n == 0) return -1;
    buf = n < sizeof small ? small : (char *)malloc(n + 1);
    if (!buf) return -1;
    if (s[0] == '+' || s[0] == '-') buf[o++] = (char)s[i++];
    if (word_is(s + i, n - i, "inf") || word_is(s + i, n - i, "infinity") || word_is(s + i, n - i, "nan")) {
        rc = -2;
        goto done;
    }
    digits = digitpart(s, n, &i, buf, &o);
    if (i < n && s[i] == '.') {
        buf[o++] = '.';
        i++;
        digits += digitpart(s, n, &i, buf, &o);
    }
    if (digits == 0) goto done;
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        buf[o++] = 'e';
        i++;
        if (i < n && (s[i] == '+' || s[i] == '-')) buf[o++] = (char)s[i++];
        if (digitpart(s, n, &i, buf, &o) == 0) goto done;
    }
    if (i != n) goto done;
    buf[o] = '\0';
    v = strtod(buf, &end); /* correctly rounded like Python's; an underflow to 0 is accepted */
    if (end != buf + o) goto done;
    if (!isfinite(v)) {
        rc = -2;
        goto done;
    }
    *out = v;
    rc = 0;
done:
    if (buf != small) free(buf);
    return rc;
}

static int number(const char *text, size_t len, double *out) {
    return furuta_parse_number(text, len, out) == 0 ? 0 : -1;
}

static int set_segments(furuta_torque *out, int n) {
    out->seg = (furuta_segment *)calloc((size_t)n, sizeof(furuta_segment));
    out->n = out->seg ? n : 0;
    return out->seg ? 0 : -1;
}

static furuta_segment segment(double start, double end, double offset, double amp, double freq) {
    furuta_segment s;
    s.start = start; s.end = end; s.offset = offset; s.amp = amp; s.freq = freq;
    return s;
}

/* ---- CSV: the state machine of CPython's _csv.c (excel dialect, strict = False) ---- */
typedef struct {
    char *data;
    size_t len, cap;
} bytes;

static int put(bytes *b, const char *s, size_t n) {
    if (b->len + n + 1 > b->cap) {
        size_t cap = b->cap ? b->cap : 64;
        char *d;
        while (cap < b->len + n + 1) cap *= 2;
        d = (char *)realloc(b->data, cap);
        if (!d) return -1;
        b->data = d;
        b->cap = cap;
    }
    memcpy(b->data + b->len, s, n);
    b->len += n;
    b->data[b->len] = '\0';
    return 0;
}

enum { START_RECORD, START_FIELD, IN_FIELD, IN_QUOTED_FIELD, QUOTE_IN_QUOTED_FIELD, EAT_CRNL };
#define EOL (-1)
#define E_MEMORY (-1)
#define E_FIELD_LIMIT (-2)
#define E_NEWLINE (-3)

typedef struct {
    int state;
    bytes field;        /* the field being read */
    size_t chars;       /* its length in characters */
    bytes first[2];     /* the record's first two fields */
    long nfields;
    int nonblank;       /* a field of the record has more than whitespace */
} csv_reader;

static int save_field(csv_reader *r) {
    size_t b, e;
    trim(r->field.data, r->field.len, 1, &b, &e);
    if (e > b) r->nonblank = 1;
    if (r->nfields < 2) {
        r->first[r->nfields].len = 0;
        if (put(&r->first[r->nfields], r->field.data ? r->field.data : "", r->field.len)) return E_MEMORY;
    }
    r->nfields++;
    r->field.len = 0;
    r->chars = 0;
    return 0;
}

static int add_char(csv_reader *r, int c) {
    char ch = (char)c;
    if ((c & 0xc0) != 0x80) { /* a UTF-8 continuation byte belongs to the last character */
        if (r->chars >= FIELD_LIMIT) return E_FIELD_LIMIT;
        r->chars++;
    }
    return put(&r->field, &ch, 1) ? E_MEMORY : 0;
}

static int process(csv_reader *r, int c) {
    int line_end = c == '\n' || c == '\r' || c == EOL;
    switch (r->state) {
    case START_RECORD:
        if (c == EOL) return 0; /* an empty line: an empty record */
        if (c == '\n' || c == '\r') {
            r->state = EAT_CRNL;
            return 0;
        }
        r->state = START_FIELD;
        /* fall through */
    case START_FIELD:
        if (line_end) {
            r->state = c == EOL ? START_RECORD : EAT_CRNL;
            return save_field(r);
        }
        if (c == '"') {
            r->state = IN_QUOTED_FIELD;
            return 0;
        }
        if (c == ',') return save_field(r);
        r->state = IN_FIELD;
        return add_char(r, c);
    case IN_FIELD:
        if (line_end) {
            r->state = c == EOL ? START_RECORD : EAT_CRNL;
            return save_field(r);
        }
        if (c == ',') {
            r->state = START_FIELD;
            return save_field(r);
        }
        return add_char(r, c);
    case IN_QUOTED_FIELD:
        if (c == EOL) return 0;
        if (c == '"') {
            r->state = QUOTE_IN_QUOTED_FIELD;
            return 0;
        }
        return add_char(r, c);
    case QUOTE_IN_QUOTED_FIELD:
        if (c == '"') { /* "" is a quote */
            r->state = IN_QUOTED_FIELD;
            return add_char(r, c);
        }
        if (c == ',') {
            r->state = START_FIELD;
            return save_field(r);
        }
        if (line_end) {
            r->state = c == EOL ? START_RECORD : EAT_CRNL;
            return save_field(r);
        }
        r->state = IN_FIELD;
        return add_char(r, c);
    default: /* EAT_CRNL */
        if (c == EOL) r->state = START_RECORD;
        else if (c != '\n' && c != '\r') return E_NEWLINE;
        return 0;
    }
}

/* Offset of the first byte that is not valid UTF-8 (Python's strict decoder), or n. */
static size_t utf8_invalid(const unsigned char *s, size_t n) {
    size_t i = 0;
    while (i < n) {
        unsigned char c = s[i];
        size_t k, need;
        unsigned char lo = 0x80, hi = 0xbf;
        if (c < 0x80) {
            i++;
            continue;
        }
        if (c >= 0xc2 && c <= 0xdf) need = 1;
        else if (c >= 0xe0 && c <= 0xef) {
            need = 2;
            if (c == 0xe0) lo = 0xa0;
            if (c == 0xed) hi = 0x9f; /* no surrogates */
        } else if (c >= 0xf0 && c <= 0xf4) {
            need = 3;
            if (c == 0xf0) lo = 0x90;
            if (c == 0xf4) hi = 0x8f;
        } else return i;
        if (i + need >= n) return i; /* cut short by the end of the file */
        for (k = 1; k <= need; k++) {
            unsigned char d = s[i + k];
            if (k == 1 ? (d < lo || d > hi) : (d & 0xc0) != 0x80) return i;
        }
        i += need + 1;
    }
    return n;
}

static int line_of(const char *data, size_t upto) {
    int line = 1;
    size_t i;
    for (i = 0; i < upto; i++)
        if (data[i] == '\n') line++;
    return line;
}

typedef struct {
    const char *path;
    char *err;
    size_t errlen;
    int rows;           /* records with content so far (the header is the first) */
    double *t, *v;
    int n, cap;
} csv_rows;

static int row_fail(csv_rows *c, int line, const char *why) {
    if (c->err && c->errlen) snprintf(c->err, c->errlen, "torque file '%s' line %d: %s", c->path, line, why);
    return -1;
}

static int csv_field_number(csv_rows *c, int line, const bytes *f, const char *what, double *out) {
    char why[160], shown[48];
    size_t b, e, k, o = 0;
    int rc = furuta_parse_number(f->data ? f->data : "", f->len, out);
    if (rc == 0) return 0;
    trim(f->data ? f->data : "", f->len, 1, &b, &e);
    for (k = b; k < e && o < 40; k++) /* one line: control characters shown as '?' */
        shown[o++] = (unsigned char)f->data[k] < 0x20 || f->data[k] == 0x7f ? '?' : f->data[k];
    shown[o] = '\0';
    snprintf(why, sizeof why, rc == -2 ? "%s must be finite, got '%s'" : "%s '%s' is not a number", what, shown);
    return row_fail(c, line, why);
}

/* One record of the file (line: where it ends). */
static int csv_record(csv_rows *c, const csv_reader *r, int line) {
    char why[160];
    double tv, vv;
    if (!r->nonblank) return 0;
    if (c->rows++ == 0) {
        size_t b0, e0, b1, e1;
        if (r->nfields == 2) {
            trim(r->first[0].data, r->first[0].len, 1, &b0, &e0);
            trim(r->first[1].data, r->first[1].len, 1, &b1, &e1);
            /* t,tau (a torque), t,u (any input) or t,V (a voltage) */
            if (e0 - b0 == 1 && r->first[0].data[b0] == 't'
                && ((e1 - b1 == 3 && !strncmp(r->first[1].data + b1, "tau", 3))
                    || (e1 - b1 == 1 && (r->first[1].data[b1] == 'u' || r->first[1].data[b1] == 'V'))))
                return 0;
        }
        return row_fail(c, line, "must be the header 't,tau', 't,u' or 't,V'");
    }
    if (r->nfields != 2) {
        snprintf(why, sizeof why, "expected two columns t,tau, got %ld", r->nfields);
        return row_fail(c, line, why);
    }
    if (csv_field_number(c, line, &r->first[0], "t", &tv) || csv_field_number(c, line, &r->first[1], "tau", &vv))
        return -1;
    if (tv < 0) {
        snprintf(why, sizeof why, "t = %g s; times must be >= 0", tv);
        return row_fail(c, line, why);
    }
    if (c->n > 0 && tv <= c->t[c->n - 1]) {
        snprintf(why, sizeof why, "t = %g s does not increase (previous %g s); times must be strictly increasing",
                 tv, c->t[c->n - 1]);
        return row_fail(c, line, why);
    }
    if (c->n == c->cap) {
        double *nt, *nv;
        int cap = c->cap ? 2 * c->cap : 64;
        nt = (double *)realloc(c->t, (size_t)cap * sizeof *nt);
        if (nt) c->t = nt;
        nv = (double *)realloc(c->v, (size_t)cap * sizeof *nv);
        if (nv) c->v = nv;
        if (!nt || !nv) return row_fail(c, line, "out of memory");
        c->cap = cap;
    }
    c->t[c->n] = tv;
    c->v[c->n] = vv;
    c->n++;
    return 0;
}

static void reset_record(csv_reader *r) {
    r->nfields = 0;
    r->nonblank = 0;
}

#ifdef FURUTA_POSIX_FILES
/* the file opened for reading if it is a regular file; NULL with a message otherwise */
static FILE *open_regular(const char *path, char *err, size_t errlen) {
    struct stat st;
    const char *kind;
    /* O_NONBLOCK: opening a FIFO must not wait for a writer (it is refused just below) */
    int fd = open(path, O_RDONLY | O_NONBLOCK | O_NOCTTY);
    FILE *fh;
    memset(&st, 0, sizeof st);
    if (fd < 0) {
        if (err && errlen) snprintf(err, errlen, "torque file '%s': %s", path, strerror(errno));
        return NULL;
    }
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        kind = S_ISDIR(st.st_mode) ? "a folder" : S_ISFIFO(st.st_mode) ? "a FIFO (named pipe)"
             : S_ISCHR(st.st_mode) ? "a character device" : "a special file";
        close(fd);
        if (err && errlen)
            snprintf(err, errlen, "torque file '%s' is %s, not a regular file: only regular files are read", path,
                     kind);
        return NULL;
    }
    fh = fdopen(fd, "rb");
    if (!fh) {
        close(fd);
        if (err && errlen) snprintf(err, errlen, "torque file '%s': %s", path, strerror(errno));
    }
    return fh;
}
#endif

static int read_file(const char *path, bytes *data, char *err, size_t errlen) {
#ifdef FURUTA_POSIX_FILES
    FILE *fh = open_regular(path, err, errlen);
#else
    FILE *fh = fopen(path, "rb");
#endif
    char chunk[65536];
    size_t got;
    long total = 0;
    int bad;
    if (!fh) {
#ifndef FURUTA_POSIX_FILES
        if (err && errlen) snprintf(err, errlen, "torque file '%s': %s", path, strerror(errno));
#endif
        return -1;
    }
    while ((got = fread(chunk, 1, sizeof chunk, fh)) > 0) {
        total += (long)got;
        if (total > READ_LIMIT) {
            fclose(fh);
            if (err && errlen)
                snprintf(err, errlen, "torque file '%s' is larger than 64 MiB, the most furutagen reads from a "
                         "torque file", path);
            return -1;
        }
        if (put(data, chunk, got)) {
            fclose(fh);
            if (err && errlen) snprintf(err, errlen, "torque file '%s': out of memory", path);
            return -1;
        }
    }
    bad = ferror(fh);
    if (bad) {
        int e = errno;
        fclose(fh);
        if (err && errlen) snprintf(err, errlen, "torque file '%s': %s", path, e ? strerror(e) : "read error");
        return -1;
    }
    fclose(fh);
    return 0;
}

static int parse_csv(const char *spec, const char *path, furuta_torque *out, char *err, size_t errlen) {
    bytes data = {NULL, 0, 0};
    csv_reader r;
    csv_rows c;
    const char *text;
    size_t len, i, pos, bad;
    int rc = -1, line = 0, i_seg;
    char why[160];
    memset(&r, 0, sizeof r);
    memset(&c, 0, sizeof c);
    c.path = path;
    c.err = err;
    c.errlen = errlen;
    if (!*path) return fail(err, errlen, spec, "csv:FILE needs a file name");
    if (read_file(path, &data, err, errlen)) goto done;
    for (i = 0; i < data.len; i++)
        if (!(data.data[i] == ' ' || (data.data[i] >= '\t' && data.data[i] <= '\r'))) break;
    if (i == data.len) {
        row_fail(&c, 1, "the file is empty; expected the header 't,tau'");
        goto done;
    }
    bad = utf8_invalid((const unsigned char *)data.data, data.len);
    if (bad < data.len) {
        snprintf(why, sizeof why, "not UTF-8 text (byte 0x%02x)", (unsigned char)data.data[bad]);
        row_fail(&c, line_of(data.data, bad), why);
        goto done;
    }
    text = data.data;
    len = data.len;
    if (len >= 3 && !memcmp(text, "\xef\xbb\xbf", 3)) {
        text += 3;
        len -= 3;
    }
    for (i = 0; i < len; i++)
        if (text[i] == '\0') {
            row_fail(&c, line_of(text, i), "contains a NUL byte (a binary file?)");
            goto done;
        }
    /* lines as Python's io.StringIO(newline="") yields them: each ends after LF, CR or CRLF */
    for (pos = 0; pos < len;) {
        size_t end = pos;
        int e = 0;
        while (end < len && text[end] != '\n' && text[end] != '\r') end++;
        if (end < len) end += text[end] == '\r' && end + 1 < len && text[end + 1] == '\n' ? 2 : 1;
        line++;
        for (i = pos; i < end && !e; i++) e = process(&r, (unsigned char)text[i]);
        if (!e) e = process(&r, EOL);
        if (e) {
            row_fail(&c, line, e == E_FIELD_LIMIT ? "field larger than field limit (131072)"
                               : e == E_NEWLINE ? "new-line character seen in unquoted field" : "out of memory");
            goto done;
        }
        if (r.state == START_RECORD) {
            if (csv_record(&c, &r, line)) goto done;
            reset_record(&r);
        }
        pos = end;
    }
    if (r.field.len != 0 || r.state == IN_QUOTED_FIELD) { /* the end of the data inside a field */
        if (save_field(&r)) {
            row_fail(&c, line, "out of memory");
            goto done;
        }
        if (csv_record(&c, &r, line)) goto done;
    }
    if (c.rows == 0) {
        row_fail(&c, 1, "the file is empty; expected the header 't,tau'");
        goto done;
    }
    if (c.n == 0) {
        row_fail(&c, line, "only the header 't,tau'; the file has no data rows");
        goto done;
    }
    {
        int lead = c.t[0] > 0 ? 1 : 0;
        if (set_segments(out, c.n + lead)) {
            fail(err, errlen, spec, "out of memory");
            goto done;
        }
        if (lead) out->seg[0] = segment(0.0, c.t[0], 0.0, 0.0, 0.0);
        for (i_seg = 0; i_seg < c.n; i_seg++)
            out->seg[lead + i_seg] = segment(c.t[i_seg], i_seg + 1 < c.n ? c.t[i_seg + 1] : HUGE_VAL, c.v[i_seg], 0.0, 0.0);
    }
    rc = 0;
done:
    free(data.data);
    free(r.field.data);
    free(r.first[0].data);
    free(r.first[1].data);
    free(c.t);
    free(c.v);
    return rc;
}

int furuta_torque_parse(const char *spec, furuta_torque *out, char *err, size_t errlen) {
    const char *c1 = strchr(spec, ':'), *c2 = c1 ? strchr(c1 + 1, ':') : NULL;
    size_t klen = c1 ? (size_t)(c1 - spec) : strlen(spec);
    double amp, arg;
    out->n = 0;
    out->seg = NULL;
    if (klen == 4 && !strncmp(spec, "zero", 4) && (!c1 || c1[1] == '\0')) {
        if (set_segments(out, 1)) return fail(err, errlen, spec, "out of memory");
        out->seg[0] = segment(0.0, HUGE_VAL, 0.0, 0.0, 0.0);
        return 0;
    }
    if (klen == 3 && !strncmp(spec, "csv", 3)) return parse_csv(spec, c1 ? c1 + 1 : "", out, err, errlen);
    if (!c1 || !c2 || strchr(c2 + 1, ':')
        || !((klen == 5 && !strncmp(spec, "pulse", 5)) || (klen == 4 && !strncmp(spec, "step", 4))
             || (klen == 4 && !strncmp(spec, "sine", 4))))
        return fail(err, errlen, spec, "malformed; expected zero, pulse:AMP:WIDTH, step:AMP:T0, "
                                       "sine:AMP:FREQ_HZ or csv:FILE");
    if (number(c1 + 1, (size_t)(c2 - c1 - 1), &amp) || number(c2 + 1, strlen(c2 + 1), &arg))
        return fail(err, errlen, spec, "AMP and its argument must be finite numbers");
    if (spec[0] == 'p') {
        if (arg <= 0) return fail(err, errlen, spec, "WIDTH must be > 0");
        if (set_segments(out, 2)) return fail(err, errlen, spec, "out of memory");
        out->seg[0] = segment(0.0, arg, amp, 0.0, 0.0);
        out->seg[1] = segment(arg, HUGE_VAL, 0.0, 0.0, 0.0);
        return 0;
    }
    if (spec[1] == 't') {
        if (arg < 0) return fail(err, errlen, spec, "T0 must be >= 0");
        if (arg == 0) {
            if (set_segments(out, 1)) return fail(err, errlen, spec, "out of memory");
            out->seg[0] = segment(0.0, HUGE_VAL, amp, 0.0, 0.0);
            return 0;
        }
        if (set_segments(out, 2)) return fail(err, errlen, spec, "out of memory");
        out->seg[0] = segment(0.0, arg, 0.0, 0.0, 0.0);
        out->seg[1] = segment(arg, HUGE_VAL, amp, 0.0, 0.0);
        return 0;
    }
    if (arg < 0) return fail(err, errlen, spec, "FREQ_HZ must be >= 0");
    if (set_segments(out, 1)) return fail(err, errlen, spec, "out of memory");
    out->seg[0] = segment(0.0, HUGE_VAL, 0.0, amp, arg);
    return 0;
}

void furuta_torque_free(furuta_torque *torque) {
    free(torque->seg);
    torque->seg = NULL;
    torque->n = 0;
}

double furuta_segment_value(const furuta_segment *seg, double t) {
    return seg->offset + seg->amp * sin(2.0 * 3.14159265358979323846 * seg->freq * t);
}

double furuta_torque_value(const furuta_torque *torque, double t) {
    int i;
    for (i = 0; i < torque->n; i++)
        if (t >= torque->seg[i].start && t < torque->seg[i].end)
            return furuta_segment_value(&torque->seg[i], t);
    return 0.0;
}
