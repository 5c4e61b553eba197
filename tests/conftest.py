import shutil

import numpy as np
import pytest


@pytest.fixture
def time_limit():
    """Bound a test to 120 s with SIGALRM (pytest-timeout is not installed)."""
    import signal

    def expire(signum, frame):
        raise TimeoutError("test exceeded its 120 s bound")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(120)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def one_error(result, code, *fragments):
    """A CliRunner ``result`` that exited with ``code`` and said so in one Error: line holding every
    fragment (and no traceback); returns that line."""
    assert result.exit_code == code, (result.exit_code, result.output)
    errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    for fragment in fragments:
        assert fragment in errors[0], (fragment, errors[0])
    return errors[0]


def start_cli(args, cwd, **env):
    """``python -m furutagen.cli ARGS`` in ``cwd`` on this tree, stdout and stderr piped (text)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    full = dict(os.environ, PYTHONPATH=str(root), MPLBACKEND="Agg", **env)
    return subprocess.Popen([sys.executable, "-m", "furutagen.cli", *map(str, args)], cwd=cwd, env=full,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def interrupt_inside_the_solver(args, cwd, signum, on_signal=None, **env):
    """Run the CLI and send ``signum`` once it is inside the solver: the run announces its
    estimated work ("solver steps" on stderr) just before it starts. ``on_signal(proc)`` is called
    just before the signal. Returns (exit code, the rest of stderr)."""
    proc = start_cli(args, cwd, **env)
    try:
        line = proc.stderr.readline()
        while line and "solver steps" not in line:
            line = proc.stderr.readline()
        assert "solver steps" in line, line
        if on_signal is not None:
            on_signal(proc)
        proc.send_signal(signum)
        rest = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=60)
    return proc.returncode, rest


@pytest.fixture
def rng():
    """Seeded generator: tests never use an unseeded RNG."""
    return np.random.default_rng(20261214)


def pytest_collection_modifyitems(config, items):
    """Skip compiler/SUNDIALS tests with the reason when the tool is missing (never on CI)."""
    from pathlib import Path

    have_cc = shutil.which("gcc") is not None
    have_idas = Path("/usr/include/idas/idas.h").exists()
    for item in items:
        if "needs_cc" in item.keywords and not have_cc:
            item.add_marker(pytest.mark.skip(reason="gcc is not installed"))
        if "needs_sundials" in item.keywords and not have_idas:
            item.add_marker(pytest.mark.skip(
                reason="SUNDIALS headers missing: apt-get install libsundials-dev"))


def pytest_addoption(parser):
    parser.addoption("--fuzz-long", action="store_true", default=False,
                     help="tests/test_cli_fuzz.py: about 10^4 cases in total instead of a few hundred "
                          "(hours; not run by default)")
