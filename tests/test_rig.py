"""furutagen run on the simulated device: the encoder map, the loop, safety, homing, logs that
identify reads, the device's zero on every exit path, and the command line's bad input."""
from __future__ import annotations

import json
import math
import os
import signal

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.identify.log import read_log
from furutagen.model.conventions import get_convention, wrap
from furutagen.rig.devices import Device, Interrupted
from furutagen.rig.mapping import EncoderMap, signs_from_convention

QUBE = ["--preset", "qube2"]


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def summary(folder):
    return json.loads((folder / "summary.json").read_text())


# ----------------------------------------------------------------------------- encoder map

def test_qube_map_reads_hanging_at_zero_counts_counter_clockwise_positive():
    m = EncoderMap()                                   # the defaults are a QUBE's
    assert np.allclose(m.angles((0, 0)), (0.0, math.pi))
    quanser = get_convention("quanser")
    # counter-clockwise (Quanser's positive alpha) pendulum counts: alpha grows, theta1 falls
    q = m.angles((512, 256))
    x = quanser.states_out(np.array([q[0], q[1], 0, 0]))
    assert np.isclose(q[0], math.pi / 2)                           # a quarter turn of the arm
    assert np.isclose(wrap(x[1] - (-math.pi)), 2 * math.pi * 256 / 2048)   # alpha = -pi + 256 counts
    assert signs_from_convention("1,1", quanser) == (1, -1) == signs_from_convention(None, quanser)
    assert signs_from_convention("1,-1", get_convention("furutagen")) == (1, -1)
    up = EncoderMap(zero="upright")
    assert np.allclose(up.angles((0, 0)), (0.0, 0.0))


def test_homed_map_reads_the_homing_counts_as_arm_zero_pendulum_hanging():
    for zero in ("hanging", "upright"):
        m = EncoderMap(zero=zero)
        target = EncoderMap(zero=zero).counts((0.0, math.pi))
        h = m.homed(tuple(np.array([37, -12]) - target))
        assert np.allclose(h.angles((37, -12)), (0.0, math.pi))


# ------------------------------------------------------------------------------ the device

class Recorder(Device):
    kind = "recorder"

    def __init__(self):
        self.calls = []

    def open(self):
        self.calls.append("open")

    def safe(self):
        self.calls.append("safe")

    def close(self):
        self.calls.append("close")


def test_every_exit_path_writes_zero_before_closing():
    d = Recorder()
    with pytest.raises(RuntimeError):
        with d:
            raise RuntimeError("boom")
    assert d.calls == ["open", "safe", "close"]
    d = Recorder()
    old = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Interrupted) as info:
        with d:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):          # the handler runs between bytecodes
                pass
    assert info.value.signum == signal.SIGTERM
    assert d.calls[:2] == ["open", "safe"] and d.calls[-2:] == ["safe", "close"]
    assert signal.getsignal(signal.SIGTERM) is old            # handlers restored


# ------------------------------------------------------------------------------- the runs

@pytest.mark.slow
def test_swingup_catches_and_holds_and_identify_recovers_the_sims_parameters(tmp_path):
    """The acceptance run (qube2, --u-max 5, 8 s) on a simulated rig whose damping differs from
    the design's: caught and held within 2 deg by 8 s; identify recovers the sim's values from log.csv."""
    out = tmp_path / "run"
    true = {"b0": 4e-4, "b1": 8e-5}
    r = invoke("run", *QUBE, "--device", "sim", "--controller", "swingup", "--u-max", 5, "--duration", 8,
               "--sim-set", f"b0={true['b0']}", "--sim-set", f"b1={true['b1']}", "--out", out, "--quiet")
    assert r.exit_code == 0, r.output
    s = summary(out)
    assert s["status"] == "done" and s["samples"] == 4001
    assert s["hold"]["held_from"] is not None and s["hold"]["held_from"] < 8.0
    assert s["hold"]["max_error_last_second_deg"] < 2.0
    assert s["peak_u"] <= 5.0 and s["timing"]["missed_deadlines"] == 0
    log = read_log(out / "log.csv")
    assert log.n == 4001 and np.all(np.abs(log.u) <= 5.0)
    for f in ("control.png", "theta1.png", "poses.png"):
        assert (out / f).stat().st_size > 5000
    fit = invoke("identify", *QUBE, "--data", out / "log.csv", "--free", "b0,b1,I1", "--encoder-counts", 2048,
                 "--format", "json", "--quiet")
    assert fit.exit_code == 0, fit.output
    est = json.loads(fit.output)
    assert est["converged"]
    # the log holds the pendulum upright: its open-loop sensitivities explode over 8 s, so the
    # condensed Gauss-Newton hands the fit to IPOPT (which Gauss-Newton once wrongly called flat)
    assert est["solver"] == "IPOPT" and any("open-loop sensitivities" in n for n in est["notes"]), est
    from furutagen.model.plant import preset_plant

    true["I1"] = preset_plant("qube2").params.I1
    # measured (rigid model): within 0.005 % of the sim's values, at 0.5 (b0), 0.03 (b1) and 0.4 (I1)
    # standard errors (4.4, 2.2, 1.4 on the paper model); the Gauss-Newton errors assume independent
    # quantisation noise, which a closed-loop log at rest (the same count for many samples) does not
    # have, so the bound here is 6 of them
    for name, value in true.items():
        err = est["estimates"][name] - value
        assert abs(err) < 0.005 * value, (name, est["estimates"][name], value)
        assert abs(err) < 6 * est["std_errors"][name], (name, est["estimates"][name], value, est["std_errors"][name])


def test_bad_gain_trips_the_arm_limit_zeroes_and_keeps_the_log(tmp_path):
    out = tmp_path / "bad"
    r = invoke("run", *QUBE, "--device", "sim", "--controller", "lqr", "--gain", "-20,0,0,0", "--arm-limit", 1.0,
               "--sim-x0", "0.1,pi,0,0", "--duration", 5, "--out", out, "--no-plots", "--quiet")
    assert r.exit_code == 1, r.output
    assert "arm angle" in r.output and "--arm-limit 1" in r.output and len(r.output.strip().splitlines()) == 1
    s = summary(out)
    assert s["status"] == "tripped" and s["safety"]["tripped"] and "arm angle" in s["reason"]
    assert s["output_zeroed"] is True
    log = read_log(out / "log.csv")
    rows = (out / "log.csv").read_text().strip().splitlines()
    assert rows[-1].split(",")[6] == "tripped" and log.u[-1] == 0.0
    assert abs(log.theta[-1, 0]) > 1.0 and np.all(np.abs(log.theta[:-1, 0]) <= 1.0)
    assert 20 <= log.n < 2501                                  # kept up to the breach, no further


def test_input_playback_is_held_and_logged(tmp_path):
    sig = tmp_path / "sig.csv"
    assert invoke("excite", *QUBE, "--kind", "prbs", "--amplitude", 1.0, "--duration", 1.0, "--rate", 100,
                  "--out", sig, "--quiet").exit_code == 0
    out = tmp_path / "play"
    r = invoke("run", *QUBE, "--device", "sim", "--input", sig, "--out", out, "--no-plots", "--quiet")
    assert r.exit_code == 0, r.output
    log = read_log(out / "log.csv")
    table = np.loadtxt(sig, delimiter=",", skiprows=1)
    k = np.searchsorted(table[:, 0], log.t + 1e-12, side="right") - 1
    assert np.array_equal(log.u, table[k, 1])
    assert log.t[-1] == pytest.approx(1.0)
    assert summary(out)["input"] == str(sig)


def test_home_on_a_pendulum_at_rest_and_refuses_a_swinging_one(tmp_path):
    """Homing keeps the arm's zero mark: an arm resting 0.05 rad off it still reads 0.05 rad (the
    offset moves by whole turns only), the pendulum reads exactly hanging; a pendulum that does not
    come to rest within --home-timeout is refused before anything runs."""
    out = tmp_path / "home"
    r = invoke("run", *QUBE, "--device", "sim", "--controller", "swingup", "--home", "--duration", 0.1,
               "--kick", "none", "--sim-x0", "0.05,pi,0,0", "--out", out, "--no-plots", "--quiet")
    assert r.exit_code == 0, r.output
    s = summary(out)
    assert s["homing"]["spread_counts"] == [0, 0] and s["encoders"]["offsets"] == [0, 0]
    assert s["homing"]["arm_turns_removed"] == 0
    log = read_log(out / "log.csv")
    assert abs(log.theta[0, 0] - 0.05) <= 2 * math.pi / 2048          # within a count of where it rests
    r = invoke("run", *QUBE, "--device", "sim", "--controller", "swingup", "--home", "--home-timeout", 1,
               "--duration", 0.1, "--sim-x0", "0,2.8,0,0", "--out", tmp_path / "no", "--no-plots")
    assert r.exit_code == 1 and "homing refused" in r.output and "did not come to rest within --home-timeout 1" \
        in r.output, r.output
    assert "homing: waiting for rest" in r.output            # the progress line while it waited
    assert not (tmp_path / "no").exists()


def test_home_removes_whole_turns_of_the_arm_so_a_run_left_turned_starts(tmp_path):
    """The arm left 6.286 rad round (a turn and 0.003 rad, unwrapped) by an earlier run trips at
    t = 0 without homing (the message points at --home); with it the arm reads 0.003 rad and the
    run starts. Encoder noise of half a count (the mean of each part of the window) is rest."""
    args = ("run", *QUBE, "--device", "sim", "--controller", "swingup", "--kick", "none", "--duration", 0.1,
            "--sim-x0", "6.286,pi,0,0", "--sim-noise", 0.5, "--no-plots")
    r = invoke(*args, "--out", tmp_path / "trip")
    assert r.exit_code == 1 and "beyond --arm-limit" in r.output and "--home re-zeroes it" in r.output, r.output
    r = invoke(*args, "--home", "--out", tmp_path / "homed")
    assert r.exit_code == 0, r.output
    s = summary(tmp_path / "homed")
    assert s["homing"]["arm_turns_removed"] == 1 and s["encoders"]["offsets"][0] == 2048
    assert max(s["homing"]["spread_counts"]) >= 1          # the noise was there, and was rest
    log = read_log(tmp_path / "homed" / "log.csv")
    assert abs(log.theta[0, 0] - (6.286 - 2 * math.pi)) <= 3 * 2 * math.pi / 2048
    assert abs(wrap(log.theta[0, 1] - math.pi)) <= 3 * 2 * math.pi / 2048
    # an arm resting far from its zero would trip at the first sample: homing refuses it instead
    r = invoke("run", *QUBE, "--device", "sim", "--controller", "swingup", "--kick", "none", "--duration", 0.1,
               "--sim-x0", "2,pi,0,0", "--arm-limit", 1.5, "--home", "--no-plots", "--out", tmp_path / "far")
    assert r.exit_code == 1 and "the arm rests at 2 rad" in r.output, r.output


def test_a_non_qube_encoder_layout_reads_the_same_state(tmp_path):
    """A rig whose counts run the other way, 4096 per turn, zero upright: with the matching flags the
    logged angles are the simulated plant's within one count."""
    out = tmp_path / "layout"
    r = invoke("run", *QUBE, "--convention", "quanser", "--device", "sim", "--input", _zero_input(tmp_path),
               "--counts-per-rev", 4096, "--encoder-sign", "-1,-1", "--zero", "upright", "--sim-x0", "0.3,-2.5,0,0",
               "--out", out, "--no-plots", "--quiet")
    assert r.exit_code == 0, r.output
    import csv

    rows = list(csv.DictReader((out / "log.csv").open()))
    for row in rows[:: max(1, len(rows) // 20)]:
        for j in (0, 1):
            assert abs(float(row[f"theta{j}"]) - float(row[f"true_theta{j}"])) <= math.pi / 4096 + 1e-12
    assert float(rows[0]["theta1"]) == pytest.approx(-2.5, abs=2 * math.pi / 4096)   # quanser's alpha
    rms = summary(out)["estimator"]["measured_rms_error"]       # the diff estimator against the truth
    assert rms["theta0"] <= math.pi / 4096 and rms["theta1"] <= math.pi / 4096
    assert 0 < rms["dtheta1"] < 1.0


def _zero_input(tmp_path):
    path = tmp_path / "zero.csv"
    path.write_text("t,u\n" + "".join(f"{k * 0.01:.2f},0\n" for k in range(51)))
    return path


@pytest.mark.parametrize("args, message", [
    (["--device", "bogus", "--controller", "lqr"], "unknown --device"),
    (["--device", "sim"], "give --controller"),
    (["--device", "sim", "--controller", "swingup", "--gain", "1,2,3,4"], "--gain applies"),
    (["--device", "sim", "--controller", "lqr", "--gain", "1,2"], "four numbers"),
    (["--device", "sim", "--controller", "lqr", "--control-dt", "0"], "--control-dt"),
    (["--device", "sim", "--controller", "lqr", "--speed", "fast"], "--speed"),
    (["--device", "quanser", "--controller", "lqr", "--speed", "max"], "--speed max"),
    (["--device", "quanser", "--controller", "lqr"], "quanser.hardware"),
    (["--device", "serial:/nonexistent/tty", "--controller", "lqr"], "cannot open serial device"),
    (["--device", "sim", "--controller", "lqr", "--counts-per-rev", "3"], "--counts-per-rev"),
    (["--device", "sim", "--controller", "lqr", "--encoder-sign", "1,2"], "--encoder-sign"),
    (["--device", "sim", "--controller", "lqr", "--arm-limit", "-1"], "--arm-limit"),
    (["--device", "sim", "--controller", "lqr", "--kick", "99:0.1"], "--kick"),
    (["--device", "serial:/dev/null", "--controller", "lqr", "--sim-noise", "1"], "--sim-"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, message):
    r = invoke("run", *QUBE, *args, "--out", tmp_path / "o", "--quiet")
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()


class SlowDevice(Device):
    """A device on a virtual clock whose reads cost time: ``cost[k]`` seconds at sample k."""

    kind = "slow"

    def __init__(self, cost):
        from furutagen.rig.devices import VirtualClock

        self.clock, self.cost, self.k = VirtualClock(), cost, 0

    def open(self):
        pass

    def read(self):
        t = self.clock.now()
        self.clock.t += self.cost.get(self.k, 0.0)
        self.k += 1
        return t, 0, 0

    def write(self, u):
        pass

    def safe(self):
        pass

    def close(self):
        pass


def test_deadlines_are_absolute_and_an_overrun_skips_to_the_grid():
    from furutagen.sim.closed_loop import FilteredDifference
    from furutagen.rig.loop import Envelope, HeldInput, run_loop, timing_summary

    dt = 0.01
    dev = SlowDevice({10: 2.5 * dt, 20: 0.4 * dt})
    with dev:
        res = run_loop(dev, EncoderMap(), FilteredDifference(dt), dt, 0.3, Envelope(), signal=HeldInput([0, 1], [0, 0], "z"))
    r = res.record
    wake = np.round(np.array(r.t_host) / dt, 9)
    # on the grid except the sample after the overrun, which starts late (its slot 11 was skipped)
    assert list(wake[:11]) == list(range(11)) and wake[11] == 12.5 and list(wake[12:]) == list(range(13, 31))
    assert r.missed[10] == 1 and sum(r.missed) == 1
    assert r.late[11] == pytest.approx(0.5 * dt) and r.late[21] == 0.0     # 0.4 dt of compute: on time
    t = timing_summary(res)
    assert t["skipped_slots"] == 1 and t["overran_samples"] == 1 and t["missed_deadlines"] == 2
    assert t["period"]["max"] == pytest.approx(2.5 * dt)


def test_a_loop_that_keeps_missing_its_deadlines_trips_and_zeroes_the_output():
    """More than --miss-limit missed deadlines in 100 slots is a trip, said with the period and
    the option; sporadic misses below it are only counted; the limit 100 never trips."""
    from furutagen.sim.closed_loop import FilteredDifference
    from furutagen.rig.loop import Envelope, HeldInput, run_loop

    dt = 0.01
    zero = HeldInput([0, 10], [0.5, 0.5], "z")

    def run(cost, envelope):
        dev = SlowDevice(cost)
        zeros = []
        dev.safe = lambda: zeros.append(dev.k)
        with dev:
            return run_loop(dev, EncoderMap(), FilteredDifference(dt), dt, 2.0, envelope, signal=zero), zeros

    slow = {k: 1.2 * dt for k in range(30, 400)}          # every read from slot 30 overruns
    res, zeros = run(slow, Envelope())
    assert res.status == "tripped" and "could not keep its 10 ms period" in res.reason
    assert "12 of the last 100 deadlines missed (--miss-limit 10)" in res.reason
    assert zeros and res.record.u[-1] == 0.0 and res.record.mode[-1] == "tripped"
    # the message counts what the record holds: overrun samples plus skipped slots
    r = res.record
    assert sum(c > dt for c in r.compute[:-1]) + sum(r.missed) == 12 and 30 < len(r) < 30 + 12 + 1
    sparse = {k: 1.2 * dt for k in range(0, 200, 20)}     # one overrun in every 20 samples
    res, _ = run(sparse, Envelope())
    assert res.status == "done" and sum(c > dt for c in res.record.compute) == 10
    res, _ = run(slow, Envelope(miss_limit=100))
    assert res.status == "done"


def test_a_real_time_loop_runs_with_the_imports_frozen_out_of_the_collector():
    """A full collection over everything imported took ~30 ms and tripped the rig's 20 ms
    watchdog at 500 Hz; on a real-time clock the loop freezes what exists (and unfreezes after),
    and the summary counts the collections that ran."""
    import gc

    from furutagen.rig.devices import RealClock
    from furutagen.sim.closed_loop import FilteredDifference
    from furutagen.rig.loop import Envelope, HeldInput, run_loop, timing_summary

    class Watched(SlowDevice):
        def __init__(self, clock):
            super().__init__({})
            self.clock, self.frozen = clock, []

        def read(self):
            self.frozen.append(gc.get_freeze_count())
            [[] for _ in range(800)]            # young garbage: the collector still runs on it
            return self.clock.now(), 0, 0

    dt = 0.002
    for clock, frozen in ((RealClock(1.0), True), (SlowDevice({}).clock, False)):
        dev = Watched(clock)
        with dev:
            res = run_loop(dev, EncoderMap(), FilteredDifference(dt), dt, 0.1, Envelope(),
                           signal=HeldInput([0, 1], [0, 0], "z"))
        assert (min(dev.frozen) > 1000) == frozen and gc.get_freeze_count() == 0
        g = timing_summary(res)["gc"]
        assert g["frozen"] == frozen and g["collections"] >= 1 and 0 < g["max"] < 0.1


def test_sim_device_delays_the_measurement_and_the_input():
    from furutagen.model.plant import preset_plant
    from furutagen.rig.devices import SimDevice, SimOptions

    dev = SimDevice(preset_plant("qube2"), SimOptions(delay=0.004, latency=0.01))
    with dev:
        dev.read()
        dev.write(3.0)                                    # acts at t = 0.01
        dev.clock.sleep_until(0.012)
        dev.read()                                        # shows the plant at 0.008: still at rest
        assert dev.stepper.t == pytest.approx(0.008) and abs(dev.truth[2]) < 1e-12   # sin(pi) != 0: 1e-16
        dev.clock.sleep_until(0.03)
        dev.read()                                        # at 0.026: 16 ms of input
        assert dev.stepper.t == pytest.approx(0.026) and dev.truth[2] > 0.1


def test_an_interrupt_whose_exception_python_dropped_still_ends_the_run():
    """A signal handler that runs inside a garbage collector's callback: Python prints its
    exception and drops it. The device's handler zeroed the output and recorded the signal;
    the loop ends as interrupted at its next slot instead of driving on."""
    from furutagen.sim.closed_loop import FilteredDifference
    from furutagen.rig.loop import Envelope, HeldInput, run_loop

    class Dropped(SlowDevice):
        def read(self):
            if self.k == 5:                     # what _on_signal leaves when its raise is lost
                self.signalled = signal.SIGINT
            return super().read()

    dt = 0.01
    dev = Dropped({})
    with dev:
        res = run_loop(dev, EncoderMap(), FilteredDifference(dt), dt, 1.0, Envelope(), signal=HeldInput([0, 1], [0, 0], "z"))
    assert res.status == "interrupted" and res.signum == signal.SIGINT and res.reason == "interrupted by SIGINT"
    assert len(res.record) == 7          # six samples, then the interrupt's end row


@pytest.mark.parametrize("said, signum", [("KeyboardInterrupt", signal.SIGINT), ("Terminated", signal.SIGTERM)])
def test_an_interrupt_native_code_reported_as_its_error_ends_the_run_as_interrupted(said, signum):
    """CasADi's poll inside a controller turns a signal into its own RuntimeError naming it."""
    from furutagen.core import signals
    from furutagen.sim.closed_loop import FilteredDifference
    from furutagen.rig.loop import Envelope, run_loop

    class Polled:
        mode = "casadi"

        def reset(self):
            pass

        def step(self, t, x):
            if t > 0.03:
                signals._last.append(signum)
                raise RuntimeError(f".../casadi/core/function.cpp: Error in Function::call: {said}")
            return 0.0

    dt = 0.01
    dev = SlowDevice({})
    try:
        with dev:
            res = run_loop(dev, EncoderMap(), FilteredDifference(dt), dt, 1.0, Envelope(), controller=Polled())
    finally:
        signals._last.clear()
    assert res.status == "interrupted" and res.signum == signum
    assert res.reason == f"interrupted by {signal.Signals(signum).name}" and res.record.mode[-1] == "interrupted"


def test_a_signal_while_the_summary_is_written_waits_for_it(tmp_path, monkeypatch):
    """A run that ended just before a Ctrl-C: the summary still lands (then the interrupt acts,
    exit 130), so the folder says how the run ended."""
    from furutagen.rig import logs

    real = logs.summary

    def interrupted_summary(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)      # deferred: recorded, sent again once written
        for _ in range(1000):
            pass
        return real(*args, **kwargs)

    monkeypatch.setattr(logs, "summary", interrupted_summary)
    out = tmp_path / "r"
    r = invoke("run", *QUBE, "--device", "sim", "--controller", "lqr", "--sim-x0", "0,0.05,0,0",
               "--duration", 0.2, "--out", out, "--no-plots")
    assert r.exit_code == 130, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "done" and s["exit_code"] == 0 and read_log(out / "log.csv").n == s["samples"]


def test_an_input_file_finer_than_the_loop_is_said_to_be_resampled(tmp_path):
    """excite writes 1 kHz, run's loop defaults to 500 Hz: a note says that only every other
    sample reaches the motor and how to apply them all; at the file's rate no note."""
    u = tmp_path / "u.csv"
    u.write_text("t,u\n" + "".join(f"{k * 1e-3!r},{0.2 * math.sin(k * 1e-2)!r}\n" for k in range(201)))
    r = invoke("run", *QUBE, "--device", "sim", "--input", u, "--out", tmp_path / "a", "--no-plots")
    assert r.exit_code == 0, r.output
    [note] = [x for x in r.output.splitlines() if x.startswith("note:") and "sample every 0.001 s" in x]
    assert "one in 2 of its samples reaches the motor" in note and "--control-dt 0.001" in note
    r = invoke("run", *QUBE, "--device", "sim", "--input", u, "--control-dt", 0.001, "--out", tmp_path / "b",
               "--no-plots")
    assert r.exit_code == 0, r.output
    assert "reaches the motor" not in r.output
