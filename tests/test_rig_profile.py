"""The rig profile (``--rig FILE``, ``furutagen rig init``), homing on the virtual rig, and
``simulate --plant-params``: a rig day from one file.

The acceptance test starts a `furutagen rig --pty` process (lockstep, a held-out parameter file and
half a count of encoder noise; ended by its pid, nothing listens on a network address) and runs
excite -> run --input -> identify -> control lqr -> run --controller swingup (twice) from one
profile, no option repeated.
"""
from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.identify.log import read_log
from furutagen.sim.rig_profile import KEYS, read_profile

ROOT = Path(__file__).resolve().parent.parent
#: the held-out plant of the virtual rig: 8 % heavier pendulum, 3x the arm damping, Coulomb friction
HELD_OUT = {"m1": 0.02592, "b0": 8.1e-4, "fc0": 1.2e-3}


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("Error:")]


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- rig init, reading

def test_rig_init_writes_a_commented_profile_that_reads_back_and_keeps_an_existing_one(tmp_path):
    path = tmp_path / "rig.toml"
    r = invoke("rig", "init", path, "--device", "sim")
    assert r.exit_code == 0, r.output
    text = path.read_text()
    assert text.count("#") >= len(KEYS)                        # every key with its comment
    profile = read_profile(path)
    assert profile.values["preset"] == "qube2" and profile.values["device"] == "sim"
    assert profile.values["params"] == tmp_path / "fit.toml"    # relative to the profile's folder
    assert profile.values["control_dt"] == 0.002 and profile.values["u_max"] == 5.0
    write(path, "# mine\n")
    r = invoke("rig", "init", path)
    assert r.exit_code == 2 and len(error_lines(r.output)) == 1 and "--force" in r.output
    assert path.read_text() == "# mine\n"                       # kept
    assert invoke("rig", "init", path, "--force").exit_code == 0 and read_profile(path).values
    r = invoke("rig", "--pty", "init", tmp_path / "other.toml")   # the virtual rig's options are not init's
    assert r.exit_code == 2 and "--pty" in r.output and not (tmp_path / "other.toml").exists()


@pytest.mark.parametrize("text, named", [
    ("[plant\nu_max = 5\n", "malformed TOML"),
    ("[controls]\ncontrol_dt = 0.002\n", "'controls'"),
    ("[control]\nestimater = \"ekf\"\n", "'estimater'"),
    ("[plant]\ncontrol_dt = 0.002\n", "'control_dt' in [plant]"),          # a key in the wrong table
    ("[control]\nestimator = \"kalmann\"\n", "[control] estimator"),
    ("[safety]\narm_limit = -1.0\n", "[safety] arm_limit"),
    ("[safety]\narm_limit = inf\n", "[safety] arm_limit"),
    ("[plant]\nu_max = \"5; system(rm)\"\n", "[plant] u_max"),              # text never passes for a number
    ("[encoders]\ncounts_per_rev = true\n", "[encoders] counts_per_rev"),
    ("[encoders]\nsign = [1, 2]\n", "[encoders] sign"),
    ("[device]\nbaud = 9600\n", "[device] baud"),                           # only with a serial device
    ("[control]\ncontrol_dt = 5.0\n", "[control] control_dt"),
    ("[plant]\npreset = \"qube9\"\n", "[plant] preset"),
    ("control = 1\n", "'control' must be a table"),
])
def test_a_bad_profile_is_one_error_line_naming_the_key_exit_2(tmp_path, text, named):
    profile = write(tmp_path / "bad.toml", text)
    r = invoke("excite", "--rig", profile, "--amplitude", 0.5, "--duration", 1, "--out", tmp_path / "s.csv")
    assert r.exit_code == 2, r.output
    lines = error_lines(r.output)
    assert len(lines) == 1 and named in lines[0] and "bad.toml" in lines[0], r.output
    assert "Traceback" not in r.output and not (tmp_path / "s.csv").exists()


def test_the_command_line_overrides_the_profile_and_the_summary_says_where_each_value_came_from(tmp_path):
    profile = write(tmp_path / "rig.toml", "[device]\ndevice = \"sim\"\n[plant]\npreset = \"qube2\"\nu_max = 3.0\n"
                    "[safety]\nrate_limit = 80.0\n[control]\ncontrol_dt = 0.004\nestimator = \"diff\"\n"
                    "process_noise = 7.0\n")
    sig = write(tmp_path / "sig.csv", "t,u\n0,0.5\n0.2,-0.5\n0.4,0\n")
    out = tmp_path / "run"
    r = invoke("run", "--rig", profile, "--input", sig, "--u-max", 4, "--out", out, "--no-plots")
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["safety"]["u_max"] == 4.0 and s["safety"]["rate_limit"] == 80.0      # typed 4 wins over 3
    src = s["rig_profile"]["options"]
    assert src["--u-max"] == {"value": 4.0, "source": "command line"}
    assert src["--control-dt"]["value"] == 0.004 and src["--control-dt"]["source"].startswith("rig profile")
    assert "--process-noise" not in src             # diff has no process noise: said, not passed on
    assert any("--process-noise" in n for n in s["rig_profile"]["notes"])
    assert np.allclose(np.diff(read_log(out / "log.csv").t), 0.004)     # the profile's period ran
    assert "rig profile" in r.output and "from the command line instead: --u-max" in r.output
    # --help names what the profile gives this command
    help_text = " ".join(invoke("run", "--help").output.split())
    assert "--rig FILE" in help_text and "--arm-limit" in help_text.split("--rig FILE", 1)[1][:600]


@pytest.mark.parametrize("command, reads", [
    (("run",), ["--device", "--speed", "--counts-per-rev", "--encoder-sign", "--zero", "--u-max", "--arm-limit",
                "--rate-limit", "--home", "--home-timeout", "--control-dt", "--estimator", "--process-noise"]),
    (("identify",), ["--encoder-counts", "--params", "--convention"]),
    (("excite",), ["--preset", "--params", "--u-max"]),
    (("control", "lqr"), ["--dt", "--u-max", "--convention"]),
    (("control", "kalman"), ["--control-dt", "--encoder-counts", "--process-noise"]),
    (("simulate",), ["--encoder-counts", "--control-dt", "--estimator", "--u-max"]),
    (("firmware",), ["--encoder-counts", "--control-dt", "--u-max", "--estimator", "--process-noise"]),
    (("codegen",), ["--u-max", "--convention", "--params"]),
    (("rig",), ["--counts-per-rev", "--encoder-sign", "--zero", "--preset", "--params", "--convention", "--u-max"]),
])
def test_every_rig_command_says_in_its_help_what_it_reads_from_the_profile(command, reads):
    text = " ".join(CliRunner().invoke(main, [*command, "--help"], terminal_width=10000).output.split())
    said = text.split("--rig FILE", 1)[1].split(". An option", 1)[0]
    assert all(opt in said.replace(",", " ").replace(";", " ").split() for opt in reads), said


def test_simulate_with_a_profile_records_the_sources_in_its_summary(tmp_path):
    profile = write(tmp_path / "rig.toml", "[plant]\npreset = \"qube2\"\nu_max = 4.0\n[encoders]\n"
                    "counts_per_rev = 4096\n[control]\ncontrol_dt = 0.004\n")
    out = tmp_path / "sim"
    r = invoke("simulate", "--rig", profile, "--controller", "lqr", "--t-final", 0.2, "--out", out, "--no-plots")
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["controller"]["dt"] == 0.004 and s["controller"]["encoders"]["counts_per_rev"] == 4096 and s["parameters"]["u_max"] == 4.0
    assert s["rig_profile"]["options"]["--control-dt"]["source"].startswith("rig profile")
    # open loop the control keys stand aside (simulate refuses --control-dt without --controller)
    r = invoke("simulate", "--rig", profile, "--t-final", 0.1, "--out", tmp_path / "open", "--no-plots")
    assert r.exit_code == 0, r.output
    assert "--control-dt only with --controller" in r.output


def test_profile_numbers_reach_generated_code_as_the_options_parsed_floats(tmp_path):
    """codegen --rig: the profile's u_max is the option's float (the label of the generated code
    prints the parsed number), the same as --u-max typed."""
    profile = write(tmp_path / "rig.toml", "[plant]\npreset = \"qube2\"\nu_max = 4.5\n")
    a, b = tmp_path / "a", tmp_path / "b"
    r = invoke("codegen", "--rig", profile, "--out", a)
    assert r.exit_code == 0, r.output
    r = invoke("codegen", "--preset", "qube2", "--u-max", 4.5, "--out", b)
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in a.iterdir() if p.is_file())
    assert names == sorted(p.name for p in b.iterdir() if p.is_file())
    assert all((a / n).read_bytes() == (b / n).read_bytes() for n in names)


# --------------------------------------------------------------------------- simulate --plant-params

def test_simulate_plant_params_simulates_another_plant_than_the_design_and_names_both(tmp_path):
    heavy = write(tmp_path / "heavy.toml", "base = \"qube2\"\n[parameters]\n" +
                  "".join(f"{k} = {v!r}\n" for k, v in HELD_OUT.items()))
    same = write(tmp_path / "same.toml", "base = \"qube2\"\n[parameters]\n")
    common = ("simulate", "--preset", "qube2", "--controller", "lqr", "--u-max", 5, "--t-final", 1.0, "--no-plots")

    def final(folder):
        return np.array(list(json.loads((folder / "summary.json").read_text())["final_state"].values()))

    r = invoke(*common, "--out", tmp_path / "design")
    assert r.exit_code == 0, r.output
    # the design's own plant given as the "true" one: the same run, bit for bit
    r = invoke(*common, "--plant-params", same, "--out", tmp_path / "same")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "same" / "trajectory.csv").read_bytes() == (tmp_path / "design" / "trajectory.csv").read_bytes()
    r = invoke(*common, "--plant-params", heavy, "--plant-set", "b1=8e-5", "--out", tmp_path / "mismatch")
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "mismatch" / "summary.json").read_text())
    assert s["parameters"]["m1"] == HELD_OUT["m1"] and s["parameters"]["b1"] == 8e-5      # simulated
    assert s["controller"]["design_plant"]["parameters"]["m1"] == 0.024                 # designed on
    assert s["controller"]["simulated_plant"]["parameters_file"] == str(heavy)
    assert "m1 0.024 -> 0.02592" in r.output
    # the controller is the design's: its gain equals the unmismatched run's, the trajectory differs
    d = json.loads((tmp_path / "design" / "summary.json").read_text())
    assert s["controller"]["K"] == d["controller"]["K"]
    assert not np.allclose(final(tmp_path / "mismatch"), final(tmp_path / "design"), atol=1e-6)
    # a simulation with the heavy plant as the design differs from the mismatch (another gain)
    r = invoke(*common, "--params", heavy, "--set", "b1=8e-5", "--out", tmp_path / "matched")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "matched" / "summary.json").read_text())["controller"]["K"] != s["controller"]["K"]
    r = invoke("simulate", "--preset", "qube2", "--plant-params", heavy, "--out", tmp_path / "open")
    assert r.exit_code == 2 and "give --controller" in r.output and not (tmp_path / "open").exists()


# --------------------------------------------------------------------------- the acceptance

def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.fixture
def virtual_rig(tmp_path):
    """A lockstep `furutagen rig --pty` on the held-out plant with half a count of noise, its arm left
    a turn and 0.003 rad round (6.286 rad, unwrapped) as an earlier run on the day left it."""
    params = write(tmp_path / "held_out.toml", "base = \"qube2\"\n[parameters]\n" +
                   "".join(f"{k} = {v!r}\n" for k, v in HELD_OUT.items()))
    err_path = tmp_path / "rig.err"
    with err_path.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "furutagen.cli", "rig", "--pty", "--preset", "qube2",
                                 "--params", str(params), "--u-max", "5", "--noise", "0.5", "--seed", "3",
                                 "--x0", "6.286,pi,0,0", "--lockstep"], stdout=subprocess.PIPE, stderr=err, env=_env(), text=True)
        try:
            ready, _, _ = select.select([proc.stdout], [], [], 600)   # a cold cache builds the C first
            assert ready, "the rig did not start"
            path = proc.stdout.readline().strip()
            assert path.startswith("/dev/"), (path, err_path.read_text())
            yield path, err_path
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGTERM)
                proc.wait(timeout=30)


def _start_rig(tmp_path, *args):
    """A `furutagen rig --pty` process and its terminal's path (ended by the caller, by pid)."""
    err = (tmp_path / f"rig{len(list(tmp_path.glob('rig*.err')))}.err").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "furutagen.cli", "rig", "--pty", "--preset", "qube2",
                             *map(str, args)], stdout=subprocess.PIPE, stderr=err, env=_env(), text=True)
    ready, _, _ = select.select([proc.stdout], [], [], 600)
    assert ready, "the rig did not start"
    return proc, proc.stdout.readline().strip()


def test_the_virtual_rig_reads_the_profile_and_tells_the_host(tmp_path):
    """rig --pty --rig FILE serves with the profile's encoders and limit; the host learns both
    from the rig's INFO frame (its summary's device block)."""
    prof = write(tmp_path / "rig.toml", "[encoders]\ncounts_per_rev = 4096\n[plant]\nu_max = 3.0\n"
                                        "[device]\nspeed = \"max\"\n")
    proc, path = _start_rig(tmp_path, "--rig", prof, "--lockstep", "--x0", "0,0.05,0,0")
    try:
        out = tmp_path / "run"
        r = invoke("run", "--preset", "qube2", "--device", f"serial:{path}", "--speed", "max", "--controller", "lqr",
                   "--duration", "0.02", "--u-max", "3", "--out", out, "--no-plots", "--quiet")
        assert r.exit_code == 0, r.output
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    device = json.loads((out / "summary.json").read_text())["device"]["device"]
    assert device["counts_per_rev"] == [4096, 4096] and device["u_max"] == 3.0
    said = (tmp_path / "rig0.err").read_text()
    assert "rig profile" in said and "--counts-per-rev 4096,4096" in said and "--u-max 3.0" in said
    assert "--speed" not in said.split("rig profile", 1)[1].splitlines()[0]   # run's clock, not the rig's


def test_the_gymnasium_environments_read_a_rig_profile(tmp_path):
    """rig=PATH fills the keywords not given (as --rig fills the options not typed); the fit is
    the plant; a preset given sets the profile's plant aside; control_hz given wins over its
    control_dt; the vectorised environment reads it the same way; a bad file is an InputError."""
    import gymnasium

    import furutagen.envs  # noqa: F401  (registers the ids)
    from furutagen.core.errors import InputError

    write(tmp_path / "fit.toml", 'base = "qube2"\n[parameters]\nm1 = 0.0261\n')
    prof = write(tmp_path / "rig.toml", '[plant]\npreset = "qube2"\nparams = "fit.toml"\nu_max = 3.5\n'
                                        '[safety]\narm_limit = 2.0\nrate_limit = 60.0\n[control]\ncontrol_dt = 0.004\n'
                                        '[encoders]\ncounts_per_rev = 4096\n')
    s = gymnasium.make("furutagen/FurutaSwingup-v0", rig=str(prof)).unwrapped.setup
    assert (s.control_dt, s.u_max, s.arm_limit) == (0.004, 3.5, 2.0)
    assert s.max_rate == 100.0          # rate_limit is a trip, max_rate a clip of the observation
    assert s.plant.params.m1 == 0.0261
    s = gymnasium.make("furutagen/FurutaSwingup-v0", rig=str(prof), preset="paper", control_hz=50).unwrapped.setup
    assert s.plant.params.m1 != 0.0261 and s.control_dt == pytest.approx(0.02) and s.u_max == 3.5
    v = gymnasium.make_vec("furutagen/FurutaSwingup-v0", num_envs=3, vectorization_mode="vector_entry_point",
                           rig=str(prof))
    assert v.unwrapped.setup.control_dt == 0.004 and v.unwrapped.setup.plant.params.m1 == 0.0261
    write(tmp_path / "bad.toml", "[plant]\nu_max = -1\n")
    with pytest.raises(InputError, match=r"\[plant\] u_max"):
        gymnasium.make("furutagen/FurutaSwingup-v0", rig=str(tmp_path / "bad.toml"))


def _pendulum_counts(path, times):
    """One host session by hand: HELLO, then a READ at each host time (s); the pendulum's counts."""
    import serial

    from furutagen.rig import protocol

    port = serial.Serial(path, 921600, timeout=0)
    parser, seq, out = protocol.Parser(), 0, []
    try:
        def send(kind, body=b""):
            nonlocal seq
            port.write(protocol.encode(seq, kind, body))
            seq += 1
            return seq - 1

        def wait(kind):
            while True:
                r, _, _ = select.select([port.fileno()], [], [], 10)
                assert r, f"no reply of type {kind:#x}"
                for f in parser.feed(os.read(port.fileno(), 4096)):
                    if f.kind == kind:
                        return f

        send(protocol.HELLO)
        wait(protocol.INFO)
        for t in times:
            echo = send(protocol.READ, protocol.read_body(int(t * 1e6)))
            while True:
                state = protocol.parse_state(wait(protocol.STATE).body)
                if state.echo == echo:
                    out.append(state.counts[1])
                    break
    finally:
        port.close()
    return out


@pytest.mark.needs_cc
@pytest.mark.parametrize("settle", [True, False])
def test_the_virtual_rig_settles_the_pendulum_between_host_sessions(tmp_path, settle):
    """A pendulum left swinging (from 2.5 rad, lockstep: nothing moves between sessions) is at rest
    hanging at the next session with --settle (the default): its counts a whole number of turns
    from the hanging zero and still; with --no-settle it swings on."""
    pytest.importorskip("serial")
    proc, path = _start_rig(tmp_path, "--x0", "0,2.5,0,0", "--lockstep", *([] if settle else ["--no-settle"]))
    try:
        first = _pendulum_counts(path, [0.1, 0.2, 0.3])
        assert len(set(first)) == 3                                   # swinging
        second = _pendulum_counts(path, [0.1, 0.2, 0.3])
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    if settle:
        assert len(set(second)) == 1 and second[0] % 2048 == 0, second
    else:
        assert len(set(second)) == 3, second


@pytest.mark.needs_cc
def test_a_rig_day_from_one_profile_on_the_virtual_rig_with_a_held_out_plant(tmp_path, virtual_rig, monkeypatch):
    pytest.importorskip("serial")
    pty, rig_err = virtual_rig
    monkeypatch.chdir(tmp_path)      # the outputs' relative paths; the profile's params is from its own folder
    profile = write(tmp_path / "rig.toml", f"""
[device]
device = "serial:{pty}"
speed = "max"            # the virtual rig runs in lockstep
[encoders]
counts_per_rev = 2048
[plant]
preset = "qube2"
params = "fit.toml"      # written by identify --rig below
u_max = 5.0
[safety]
home = true
home_timeout = 5.0
[control]
control_dt = 0.002
estimator = "diff"
""")
    r = invoke("excite", "--rig", profile, "--amplitude", 1, "--duration", 4, "--out", "sig.csv")
    assert r.exit_code == 0, r.output
    assert "does not exist yet" in r.output                     # the preset until the fit exists, said
    # without homing (--no-home over the profile's home = true) the turned arm trips at t = 0, and
    # the message says what to do
    r = invoke("run", "--rig", profile, "--no-home", "--input", "sig.csv", "--out", "nohome", "--no-plots")
    assert r.exit_code == 1 and "t = 0 s" in r.output and "--home re-zeroes it by whole turns" in r.output, r.output
    # with it (the profile's) the same rig, the pendulum settled, homes by one turn and runs
    r = invoke("run", "--rig", profile, "--input", "sig.csv", "--out", "exp", "--no-plots")
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "exp" / "summary.json").read_text())
    assert s["homing"]["arm_turns_removed"] == 1 and s["safety"]["u_max"] == 5.0
    assert abs(s["homing"]["arm_after_rad"] - (6.286 - 2 * math.pi)) < 3 * 2 * math.pi / 2048
    assert s["samples"] == 2001 and s["status"] == "done"

    r = invoke("identify", "--rig", profile, "--data", "exp/log.csv", "--free", "m1,b0,fc0", "--quiet")
    assert r.exit_code == 0, r.output
    fit = read_profile(profile).params_path
    assert fit == tmp_path / "fit.toml" and fit.exists()        # the profile's params: the fit went there
    from furutagen.model.params import read_param_file

    fitted = read_param_file(fit).values
    # the held-out plant, found from its rig: the mass within 3 %; the arm's viscous and Coulomb
    # friction trade off against each other on a 4 s excitation (correlation about -0.97), each
    # within 10 % (measured 0.1-2 % on this machine, 5 % once under heavy load)
    for name, true in HELD_OUT.items():
        assert abs(fitted[name] - true) <= (0.03 if name == "m1" else 0.10) * true, (name, fitted[name], true)

    r = invoke("control", "lqr", "--rig", profile, "--format", "json")
    assert r.exit_code == 0, r.output
    design = json.loads(r.output[r.output.index("{"):])
    assert design["dt"] == 0.002 and design["plant"]["u_max"] == 5.0
    r = invoke("control", "lqr", "--preset", "qube2", "--u-max", 5, "--dt", 0.002, "--format", "json")
    preset_design = json.loads(r.output[r.output.index("{"):])
    assert design["K"] != preset_design["K"]                     # designed on the fit, not on the preset

    # two swing-ups in a row on one rig: each homes (the previous run left the arm turned) and starts
    for out in ("swing1", "swing2"):
        r = invoke("run", "--rig", profile, "--controller", "swingup", "--duration", 4, "--out", out, "--no-plots")
        assert r.exit_code == 0, r.output
        s = json.loads((tmp_path / out / "summary.json").read_text())
        assert s["hold"]["held_from"] is not None and s["hold"]["held_from"] < 3.0, s["hold"]
        assert s["parameters"]["m1"] == pytest.approx(fitted["m1"])        # designed on the fit
        assert abs(s["homing"]["arm_after_rad"]) < math.pi and s["samples"] == 2001
        assert s["rig_profile"]["options"]["--home"]["source"].startswith("rig profile")
    text = rig_err.read_text()
    assert text.count("the plant came to rest") == 3   # every session after the first (exp, swing1, swing2)
