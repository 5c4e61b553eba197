"""The serial rig protocol: the generated device side (furuta_rig.c, through ctypes) against the
host side (furutagen.rig.protocol) — framing, CRC, resynchronisation after garbage and truncated
frames, the watchdog on the device clock — and the encoder emulation against the encoder map."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from furutagen.rig import protocol
from furutagen.rig.mapping import EncoderMap

pytestmark = pytest.mark.needs_cc


@pytest.fixture(scope="module")
def lib():
    from furutagen.rig.clib import library

    return library("paper", "dcmotor")


def device(lib, watchdog=0.004, u_max=5.0):
    from furutagen.rig.clib import DeviceSide

    return DeviceSide(lib, watchdog, u_max, (2048, 4096))


def replies(data: bytes):
    return protocol.Parser().feed(data)


def test_crc_is_ccitt_false_in_python_and_c(lib, rng):
    import ctypes

    assert protocol.crc16(b"123456789") == 0x29B1            # the standard check value
    for n in (0, 1, 7, 31, 64):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        buf = (ctypes.c_uint8 * max(n, 1)).from_buffer_copy(data or b"\0")
        assert lib.furuta_rig_crc16(buf, n) == protocol.crc16(data)


def test_c_and_python_encode_the_same_frames(lib, rng):
    import ctypes

    out = (ctypes.c_uint8 * 64)()
    for _ in range(50):
        body = rng.integers(0, 256, int(rng.integers(0, 32)), dtype=np.uint8).tobytes()
        seq, kind = int(rng.integers(0, 65536)), int(rng.integers(0, 256))
        src = (ctypes.c_uint8 * max(len(body), 1)).from_buffer_copy(body or b"\0")
        n = lib.furuta_rig_encode(seq, kind, src, len(body), out, 64)
        assert bytes(out[:n]) == protocol.encode(seq, kind, body)
        [f] = replies(bytes(out[:n]))
        assert (f.seq, f.kind, f.body) == (seq, kind, body)
    assert lib.furuta_rig_encode(0, 1, (ctypes.c_uint8 * 32)(), 32, out, 64) == 0   # body too long


def test_hello_arm_read_set_safe(lib):
    d = device(lib)
    d.set_counts(123, -45)
    [info] = replies(d.receive(protocol.encode(0, protocol.HELLO), 1000))
    i = protocol.parse_info(info.body)
    assert (i.version, i.counts_per_rev, i.watchdog_s, i.u_max) == (1, (2048, 4096), 0.004, 5.0)
    d.receive(protocol.encode(1, protocol.SET, protocol.set_body(2.0)), 1100)
    assert d.u == 0.0                                            # not armed: SET ignored
    [st] = replies(d.receive(protocol.encode(2, protocol.ARM), 1200))
    assert protocol.parse_state(st.body).armed
    d.receive(protocol.encode(3, protocol.SET, protocol.set_body(7.5)), 1300)
    assert d.u == 5.0                                            # clamped to u_max
    [st] = replies(d.receive(protocol.encode(4, protocol.READ, protocol.read_body(99)), 1400))
    s = protocol.parse_state(st.body)
    assert (s.counts, s.u, s.echo, s.rx_frames, s.rx_rejected, s.time_us) == ((123, -45), 5.0, 4, 5, 0, 1400)
    assert st.seq == 2                                           # the device's third frame
    d.receive(protocol.encode(5, protocol.SAFE), 1500)
    assert d.u == 0.0 and not d.dev.armed


def test_resync_after_garbage_and_truncated_frames_c_and_python_agree(lib, rng):
    """Valid READs between random garbage and truncated frames, fed in random chunks: the device
    answers every READ once, in order; the Python parser finds exactly the same frames."""
    d = device(lib, watchdog=10.0)
    d.receive(protocol.encode(0, protocol.ARM), 0)
    stream, seqs = bytearray(), []
    for k in range(1, 300):
        choice = rng.integers(0, 4)
        if choice == 1:
            stream += rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        elif choice == 2:
            junk = protocol.encode(60000 + k, protocol.SET, protocol.set_body(1.0))
            stream += junk[: int(rng.integers(1, len(junk)))]        # a truncated frame
        elif choice == 3:
            stream += bytes([protocol.START, int(rng.integers(0, 256))])  # a false START and LEN
        frame = protocol.encode(k, protocol.READ, protocol.read_body(k))
        stream += frame
        seqs.append(k)
    # a tail of padding so that no READ waits behind a partial candidate at the end
    stream += protocol.encode(9999, protocol.BEAT) * 4
    host = protocol.Parser()
    py_frames = [f.seq for f in host.feed(bytes(stream)) if f.kind == protocol.READ]
    out, i, t = b"", 0, 1
    while i < len(stream):
        n = int(rng.integers(1, 64))
        out += d.receive(bytes(stream[i:i + n]), t)
        i, t = i + n, t + 1
    echoes = [protocol.parse_state(f.body).echo for f in replies(out) if f.kind == protocol.STATE]
    assert echoes == seqs
    assert py_frames == seqs
    assert d.dev.parser.rejected == host.rejected and d.dev.parser.dropped == host.dropped
    assert d.dev.parser.rejected > 0 and d.dev.parser.dropped > 0


def test_a_truncated_frame_at_the_end_is_given_up_after_the_stale_time(lib):
    d = device(lib, watchdog=10.0)
    d.receive(protocol.encode(0, protocol.ARM), 0)
    cut = protocol.encode(1, protocol.SET, protocol.set_body(1.0) + b"\0" * 20)[:5]   # claims 26 bytes
    read = protocol.encode(2, protocol.READ, protocol.read_body(0))
    assert d.receive(cut + read, 100) == b""                   # waits: the candidate may still complete
    assert d.tick(100 + 1000) == b""                           # not stale yet (2 ms)
    [st] = replies(d.tick(100 + 2500))                         # stale: dropped, the READ behind it found
    assert protocol.parse_state(st.body).echo == 2


def test_watchdog_zeroes_within_three_periods_on_the_device_clock(lib):
    """Host frames every 2 ms (500 Hz), then none: the output is zeroed within 3 periods of the last
    host frame, not before the window, and stays zero (SET ignored) until ARM."""
    period_us, window = 2000, 0.004
    d = device(lib, watchdog=window)
    d.receive(protocol.encode(0, protocol.ARM), 0)
    seq = 1
    for k in range(10):
        d.receive(protocol.encode(seq, protocol.SET, protocol.set_body(1.5)), k * period_us)
        seq += 1
    last = 9 * period_us
    zeroed_at = None
    for t in range(last, last + 10 * period_us, 250):          # the board's periodic tick
        d.tick(t)
        if zeroed_at is None and d.u == 0.0:
            zeroed_at = t
        if t - last <= window * 1e6:
            assert d.u == 1.5, t                               # inside the window: untouched
    assert zeroed_at is not None and zeroed_at - last <= 3 * period_us
    assert d.dev.tripped and d.dev.trips == 1
    d.receive(protocol.encode(seq, protocol.SET, protocol.set_body(1.5)), zeroed_at + 100)
    assert d.u == 0.0                                          # tripped: SET ignored
    [st] = replies(d.receive(protocol.encode(seq + 1, protocol.READ, protocol.read_body(0)), zeroed_at + 200))
    assert protocol.parse_state(st.body).tripped
    d.receive(protocol.encode(seq + 2, protocol.ARM), zeroed_at + 300)
    assert d.dev.armed and not d.dev.tripped and d.u == 0.0


def test_encoder_emulation_is_the_inverse_of_the_map(lib, rng):
    from furutagen.rig.clib import EncoderEmulation

    for counts, signs, zero in (((2048, 2048), (1, -1), "hanging"), ((4096, 1000), (-1, 1), "upright")):
        m = EncoderMap(counts, signs, zero)
        emu = EncoderEmulation(lib, counts, signs, m.zeros)
        for q in rng.uniform(-20, 20, (200, 2)):
            c = emu.counts(q)
            assert np.all(np.abs(m.angles(c) - q) <= m.resolution / 2 + 1e-12)
            assert tuple(m.counts(m.angles(c))) == tuple(c)


def test_state_body_layout():
    body = struct.pack("<IiifBHHH", 5, -1, 2, 0.5, 3, 7, 8, 9)
    s = protocol.parse_state(body)
    assert (s.time_us, s.counts, s.u, s.armed, s.tripped, s.echo, s.rx_frames, s.rx_rejected) == \
        (5, (-1, 2), 0.5, True, True, 7, 8, 9)
    assert len(protocol.encode(0, protocol.STATE, body)) == len(body) + 1 + protocol.OVERHEAD
    assert math.isclose(protocol.parse_info(struct.pack("<BIIIf", 1, 2, 3, 4000, 1.0)).watchdog_s, 0.004)


def test_device_side_c_is_firmware_clean(tmp_path):
    """furuta_rig.c in single precision: strict flags, -Wdouble-promotion, no heap, no stdio, no
    globals; the only symbols it needs are the C library's memory functions and floorf."""
    import re
    import subprocess

    from furutagen import codegen
    from furutagen.model.plant import preset_plant

    files = codegen.generate(preset_plant("qube2"), single=True)
    codegen.write(tmp_path, files)
    text = files["furuta_rig.c"]
    assert not re.search(r"\b(malloc|calloc|free|printf|fprintf|snprintf|double)\b", text)
    assert "#include <stdio.h>" not in text and "#include <stdlib.h>" not in text
    obj = tmp_path / "rig.o"
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
                    "-Wfloat-conversion", "-c", str(tmp_path / "furuta_rig.c"), "-o", str(obj)], check=True)
    nm = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()
    undefined = {line.split()[-1] for line in nm if line.split()[0] == "U"}
    assert undefined <= {"memcpy", "memmove", "memset", "floorf"}, undefined
    data = [line for line in nm if len(line.split()) == 3 and line.split()[1] in "BbDdCc"]
    assert not data, data                                              # no globals, no statics
