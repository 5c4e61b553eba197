"""Robust input files: ``--torque csv:FILE`` rejects every malformed file with exit 2 and
one ``Error: ...`` line naming the file and the line, never a traceback."""
from __future__ import annotations


import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.sim.torque import parse_torque

SIM = ["simulate", "--no-plots", "--t-final", "0.2", "--points", "11", "--quiet", "--engine", "scipy"]


pytestmark = pytest.mark.usefixtures("time_limit")   # a hang (e.g. on a FIFO) fails the test


def garbage() -> bytes:
    # Seeded: bytes that are neither UTF-8 nor CSV; the first one is already invalid UTF-8.
    return b"\xff" + bytes(np.random.default_rng(7).integers(0, 256, 2048, dtype=np.uint8))


CASES = {
    # name: (content, the line the message must name; None: no line applies)
    "not_utf8": (b"t,tau\n0,0.1\n0.1,\xe9\n", 3),
    "binary_garbage": (garbage(), 1),
    "nul_byte": (b"t,tau\n0,0\x00.1\n", 2),
    "field_over_limit": (b"t,tau\n0,0\n0.1," + b"1" * 200_000 + b"\n", 3),
    "empty": (b"", 1),
    "header_only": (b"t,tau\n", 1),
    "wrong_header": (b"time,torque\n0,1\n", 1),
    "nan": (b"t,tau\n0,0\n0.1,nan\n", 3),
    "inf_time": (b"t,tau\n0,0\ninf,1\n", 3),
    "not_a_number": (b"t,tau\n0,0\n0.1,abc\n", 3),
    "times_not_increasing": (b"t,tau\n0,0\n0.5,1\n0.5,2\n", 4),
    "times_decreasing": (b"t,tau\n0,0\n0.5,1\n0.25,2\n", 4),
    "negative_time": (b"t,tau\n-1,0\n", 2),
    "three_columns": (b"t,tau\n0,0\n0.1,1,2\n", 3),
    "one_column": (b"t,tau\n0\n", 2),
}


def run(path, tmp_path):
    out = tmp_path / "out"
    r = CliRunner().invoke(main, [*SIM, "--torque", f"csv:{path}", "--out", str(out)])
    assert not out.exists()
    return r


def error_line(r) -> str:
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert "Traceback" not in r.output, r.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.output
    return lines[0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_csv_exits_2_naming_file_and_line(tmp_path, case):
    content, line = CASES[case]
    f = tmp_path / f"{case}.csv"
    f.write_bytes(content)
    r = run(f, tmp_path)
    assert r.exit_code == 2, r.output
    message = error_line(r)
    assert str(f) in message and f"line {line}:" in message, message


@pytest.mark.parametrize("kind", ["directory", "missing"])
def test_unreadable_csv_exits_2_naming_the_file(tmp_path, kind):
    f = tmp_path / "tau.csv"
    if kind == "directory":
        f.mkdir()
    r = run(f, tmp_path)
    assert r.exit_code == 2, r.output
    message = error_line(r)
    assert str(f) in message
    assert ("is a folder" if kind == "directory" else "does not exist") in message.lower()


def test_bom_crlf_and_blank_lines_are_fine(tmp_path):
    f = tmp_path / "tau.csv"
    f.write_bytes(b"\xef\xbb\xbft,tau\r\n0,0.1\r\n\r\n0.5, -0.2\r\n")
    assert parse_torque(f"csv:{f}").value([0.0, 0.6]).tolist() == [0.1, -0.2]
