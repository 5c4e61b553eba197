"""A small seeded sample of bench/fuzz_round4.py (the round-4 reliability classes): no traceback,
no internal error, no broken exit contract, no hang, nothing touched outside --out, no orphan
process. The big run (>= 10^4 cases) is ``python bench/fuzz_round4.py --cases 10000``."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import fuzz_round4  # noqa: E402

pytestmark = [pytest.mark.needs_cc, pytest.mark.slow]


def test_seeded_sample_breaks_nothing():
    data = fuzz_round4.run(cases=40, seed=20261225, hostile=0.6, limit=120.0)
    assert data["cases"] == 40 and sum(data["by_command"].values()) == 40
    assert all(data["counts"][k] == 0 for k in fuzz_round4.CLASSES), {k: v for k, v in data["examples"].items() if v}


def test_the_harness_sees_what_it_reports(tmp_path):
    """The checks can fail: a file written beside --out and a child left running are reported."""
    import subprocess

    import click

    from furutagen.cli import group

    @group.main.command("fuzz-probe-bad", hidden=True)
    @click.option("--out")
    def bad(out):
        (Path.cwd() / "stray.txt").write_text("x")
        subprocess.Popen(["sleep", "30"])

    try:
        case = tmp_path / "case"
        case.mkdir()
        found = dict(fuzz_round4.run_case(["fuzz-probe-bad", "--out", str(case / "o")], case, limit=30))
    finally:
        group.main.commands.pop("fuzz-probe-bad", None)
    assert "stray.txt" in found["outside --out"]
    assert "sleep" in found["orphan"]


def test_a_case_past_its_limits_is_a_hang_and_ended_as_a_user_would(tmp_path, monkeypatch):
    """The CPU limit (load-independent) and the stall watch (no CPU progress: a case that waits
    forever) end the command by SIGTERM through its own handler (an exception raised inside a
    CasADi call was lost: a run sat on one case for 14 min); a case that computes slowly is no
    stall; a CPU overrun with --force is only noted; a command that ignores its SIGTERM is a hang
    too, said so; every case reports its cost."""
    import signal
    import time

    import click

    from furutagen.cli import group
    from furutagen.cli.common import handle_errors

    monkeypatch.setattr(fuzz_round4, "WATCH_PERIOD", 0.25)
    monkeypatch.setattr(fuzz_round4, "TERM_WALL", 1.0)
    monkeypatch.setattr(fuzz_round4, "STALL_CPU", 0.002)    # a busy process on a loaded machine gets more

    @group.main.command("fuzz-probe-busy", hidden=True)
    @click.option("--seconds", type=float, default=30)
    @click.option("--force", is_flag=True)
    @handle_errors
    def busy(seconds, force):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sum(range(1000))

    @group.main.command("fuzz-probe-idle", hidden=True)
    @handle_errors
    def idle():
        time.sleep(30)

    @group.main.command("fuzz-probe-deaf", hidden=True)
    def deaf():
        signal.signal(signal.SIGTERM, lambda *a: None)    # a command that swallows SIGTERM
        time.sleep(30)

    try:
        case = tmp_path / "case"
        case.mkdir()
        start = time.monotonic()
        cpu = dict(fuzz_round4.run_case(["fuzz-probe-busy"], case, limit=1.0))
        forced = dict(fuzz_round4.run_case(["fuzz-probe-busy", "--force"], case, limit=1.0))
        working = dict(fuzz_round4.run_case(["fuzz-probe-busy", "--seconds", "1.5"], case, limit=30, stall_limit=0.5))
        stalled = dict(fuzz_round4.run_case(["fuzz-probe-idle"], case, limit=30, stall_limit=0.5))
        deaf_ = dict(fuzz_round4.run_case(["fuzz-probe-deaf"], case, limit=30, stall_limit=0.5))
        wall = time.monotonic() - start
    finally:
        for name in ("fuzz-probe-busy", "fuzz-probe-idle", "fuzz-probe-deaf"):
            group.main.commands.pop(name, None)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    assert "more than 1 CPU-s" in cpu["hang"] and "exit 143" in cpu["hang"]
    assert "hang" not in forced and "forced long run" in forced
    assert set(working) == {"cost"}, working          # 1.5 s of work past a 0.5 s stall limit: alive
    assert "no CPU progress for 0.5 s" in stalled["hang"] and "exit 143" in stalled["hang"]
    assert "did not end within 10 CPU-s (or 1 s) of its SIGTERM" in deaf_["hang"]
    c_cpu, c_wall = (float(v) for v in cpu["cost"].split(","))
    # the cost is the case's own CPU (os.times, in clock ticks; it read 0.89 against the 1.0 CPU-s
    # timer once under load): well above nothing, and no more than the wall time allows
    assert 0.5 <= c_cpu <= c_wall + 0.5
    assert wall < 25


def test_a_stopped_run_goes_on_with_the_same_cases(monkeypatch):
    """--start-at draws the cases before it without running them: the rest are the same."""
    ran = []
    monkeypatch.setattr(fuzz_round4, "run_case", lambda args, *a, **k: ran.append(args[0]) or [("cost", "0,0")])
    full = fuzz_round4.run(cases=30, seed=5)["by_command"]
    first = list(ran)
    ran.clear()
    rest = fuzz_round4.run(cases=30, seed=5, start_at=20)
    assert ran == first[20:] and rest["first_case"] == 20 and sum(full.values()) == 30
