"""Fuzzing the commands that read logs: `hil report`, `hil replay --check`, `hil replay
--controller` and `python -m can.player`, on truncated, bit-flipped and zero-paged logs.

The damaged files are tests/test_fuzz_mcap.py's (one place for the damage rule: its
``sim_logs`` fixture, ``damaged`` strategy and ``_materialise``). The rule here is the issue's:
a clear error (status 2, one line naming the file) or the documented status with recovered
data, never a traceback or an internal error, never a hang (every call runs under a
:func:`deadline`, which raises :class:`Hang`, a BaseException no handler of the code under
test can swallow).

Most examples run in this process, through the commands' own entry points
(:func:`hil.cli.main`, or for `hil report` its figure-free part: ``_load`` and the step
table; matplotlib takes seconds a call here); `hil replay --controller`'s simulation of the
what-if config is replaced by a recorder that checks the config it is given (a run no
longer than the logged one: a damaged log must not start an endless run) and returns the
intact log's what-if result. A few examples run each command as a real process. Oracles
come from the intact log (its cycle count, the mcap library's messages), never from the
command's output on the damaged file.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given

from hil.config import DEFAULT_CONFIG
from hil.schema import ConfigError
from tests.fuzz_settings import fuzz
from tests.test_fuzz_mcap import _materialise, damaged, sim_logs, work  # noqa: F401 (fixtures)

ROOT = Path(__file__).resolve().parent.parent
CALL_S = 60  # a bound on one call (a hang fails the example), never a measurement
LONG = 10_000  # examples per in-process input under HYPOTHESIS_PROFILE=long (`make soak`)
INTERNAL = "HIL_DEBUG=1 for a traceback"  # hil.cli's line for an exception it did not expect


class Hang(BaseException):
    """A call ran past its :func:`deadline`."""


@contextlib.contextmanager
def deadline(seconds: float) -> Iterator[None]:
    """Raise :class:`Hang` in this (the main) thread if the block runs past ``seconds``."""

    def _raise(signum, frame):
        raise Hang(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def hil_main(argv: list[str]) -> tuple[int, str, str]:
    """``hil ARGV`` in this process: (status, stdout, stderr)."""
    from hil.cli import main

    out, err = io.StringIO(), io.StringIO()
    with deadline(CALL_S), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    return status, out.getvalue(), err.getvalue()


def _clear_refusal(status: int, err: str, path: Path, allowed: tuple[int, ...]) -> None:
    """The documented status; no internal error; a status 2 is one line naming the file."""
    assert INTERNAL not in err and "Traceback" not in err, err[-2000:]
    assert status in allowed, (status, err[-2000:])
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0], err[-2000:]


def _damaged_file(sim_logs, work, case, name: str) -> Path:  # noqa: F811
    log_name, kind, args = case
    path = work / name
    _materialise(sim_logs[log_name], kind, args, path)
    return path


def _cycles(log) -> int:
    """Cycle records in the intact log, by the mcap library's reader (the reference)."""
    return sum(n for (_t, _p, data), n in log.reference.items() if b'"t_deadline_ns"' in data)


# --- hil report -------------------------------------------------------------------------------


def _report_args(path: Path) -> argparse.Namespace:
    from hil.commands.report import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args([str(path), "--json"])


@fuzz(60, long=LONG)
@given(case=damaged())
def test_hil_report_reads_a_damaged_log_or_refuses_it_clearly(sim_logs, work, case) -> None:  # noqa: F811
    """`hil report`'s reading and step table (all but the figures) on a damaged log: a
    ConfigError naming the file (the CLI's status 2) or runs with at most the intact cycles."""
    from hil.commands.report import _info, _load, _rows

    path = _damaged_file(sim_logs, work, case, "report.mcap")
    try:
        with deadline(CALL_S):
            runs = _load(_report_args(path))
            rows, per_file = _rows(runs)
            info = [_info(r) for r in runs]
    except ConfigError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc), exc
        return
    assert len(runs) == 1 and len(info) == 1
    assert 0 < per_file[0]["cycles"] <= _cycles(sim_logs[case[0]])
    json.dumps(per_file, allow_nan=True)  # the --json output can be written


@fuzz(3)
@given(case=damaged())
def test_the_hil_report_command_on_a_damaged_log(sim_logs, work, case, tmp_path_factory) -> None:  # noqa: F811
    path = _damaged_file(sim_logs, work, case, "report_cli.mcap")
    out = tmp_path_factory.mktemp("report")
    status, stdout, err = hil_main(["report", str(path), "--out", str(out), "--json"])
    _clear_refusal(status, err, path, (0, 2))
    if status == 0:
        assert (out / "report.html").is_file() and json.loads(stdout)


# --- hil replay --check -----------------------------------------------------------------------


@fuzz(60, long=LONG)
@given(case=damaged())
def test_hil_replay_check_on_a_damaged_log(sim_logs, work, case) -> None:  # noqa: F811
    """0 (what was read matched), 1 (documented: a mismatch, a missing record or revision)
    or 2 (not readable as a run), nothing else."""
    path = _damaged_file(sim_logs, work, case, "check.mcap")
    status, stdout, err = hil_main(["replay", str(path), "--check", "--json", "-q"])
    _clear_refusal(status, err, path, (0, 1, 2))
    if status in (0, 1):
        result = json.loads(stdout)
        assert result["replayed"] <= _cycles(sim_logs[case[0]]), result


# --- hil replay --controller ------------------------------------------------------------------


@pytest.fixture(scope="module")
def whatif_result(sim_logs, work):  # noqa: F811
    """The what-if run of the intact zstd log: (SinkResult, state), made once, for real."""
    import hil.commands.replay as replay

    got = {}
    real = replay._run_whatif

    def keep(args, cfg):
        got["result"] = real(args, cfg)
        return got["result"]

    replay._run_whatif = keep
    try:
        status, _out, err = hil_main(
            ["replay", str(sim_logs["zstd"].path), "--controller", str(DEFAULT_CONFIG)]
            + ["--json", "-q", "--log-dir", str(work / "whatif")]
        )
    finally:
        replay._run_whatif = real
    assert status == 0, err
    return got["result"]


@fuzz(40, long=LONG)
@given(case=damaged())
def test_hil_replay_controller_on_a_damaged_log(
    sim_logs,  # noqa: F811
    work,  # noqa: F811
    whatif_result,
    case,
) -> None:
    """The damaged log's setpoints and length read, or a clear refusal; the what-if config
    handed to the simulation is never longer than the intact run (+ one period)."""
    import hil.commands.replay as replay

    seen = []

    def recorder(args, cfg):
        seen.append(cfg)
        return whatif_result

    path = _damaged_file(sim_logs, work, case, "whatif.mcap")
    real, replay._run_whatif = replay._run_whatif, recorder
    try:
        status, stdout, err = hil_main(
            ["replay", str(path), "--controller", str(DEFAULT_CONFIG), "--json", "-q"]
        )
    finally:
        replay._run_whatif = real
    _clear_refusal(status, err, path, (0, 2))
    if status == 0:
        (cfg,) = seen
        period = cfg.timing.period_s
        assert cfg.duration_s <= _cycles(sim_logs[case[0]]) * period + period + 1e-9, cfg
        assert json.loads(stdout)["logged"]["name"]


# --- python -m can.player ---------------------------------------------------------------------


@fuzz(100, long=LONG)
@given(case=damaged())
def test_can_player_s_reader_plays_a_damaged_log_or_refuses_it(sim_logs, work, case) -> None:  # noqa: F811
    """The plugin can.player reads ``.mcap`` with: frames, at most the intact file's, or a
    ValueError naming the file (not an MCAP file)."""
    from hil.mcapio.can_plugin import MCAPReader

    log = sim_logs[case[0]]
    path = _damaged_file(sim_logs, work, case, "player.mcap")
    frames = sum(n for (_t, _p, d), n in log.reference.items() if b'"arbitration_id"' in d)
    try:
        with deadline(CALL_S), MCAPReader(path) as reader:
            got = sum(1 for _ in reader)
    except ValueError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc), exc
        return
    assert got + reader.skipped <= frames


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=CALL_S, stdin=subprocess.DEVNULL
    )


def _can_player(path: Path) -> subprocess.CompletedProcess:
    return _run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "fuzz", str(path)])


def _player_clear(r: subprocess.CompletedProcess, path: Path) -> None:
    """Played (0), or one line naming the file and status 2; never a traceback."""
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.returncode in (0, 2), (r.returncode, r.stderr[-2000:])
    if r.returncode == 2:
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0], r.stderr[-2000:]


@fuzz(3)
@given(case=damaged())
def test_python_m_can_player_on_a_damaged_log(sim_logs, work, case) -> None:  # noqa: F811
    """The real `python -m can.player` on the virtual bus."""
    path = _damaged_file(sim_logs, work, case, "player_cli.mcap")
    _player_clear(_can_player(path), path)


@pytest.mark.parametrize("damage", ["garbage", "flipped magic"])
def test_can_player_on_a_file_that_is_no_mcap_says_so_in_one_line(sim_logs, work, damage) -> None:  # noqa: F811
    """Found here: python-can's player catches nothing, and the reader's "not an MCAP file"
    ended it in a traceback (status 1)."""
    path = work / "no_mcap.mcap"
    data = bytearray(b"garbage, not a log" if damage == "garbage" else sim_logs["zstd"].data)
    data[1] ^= 0x20
    path.write_bytes(bytes(data))
    r = _can_player(path)
    _player_clear(r, path)
    assert r.returncode == 2


# --- the real processes -----------------------------------------------------------------------


@fuzz(2)
@given(case=damaged())
def test_hil_report_and_replay_as_processes_on_a_damaged_log(sim_logs, work, case) -> None:  # noqa: F811
    path = _damaged_file(sim_logs, work, case, "proc.mcap")
    hil = [sys.executable, "-m", "hil"]
    for cmd, allowed in (
        (["replay", str(path), "--check", "--json", "-q"], (0, 1, 2)),
        (["report", str(path), "--out", str(work / "proc.report"), "--json"], (0, 2)),
    ):
        r = _run(hil + cmd)
        _clear_refusal(r.returncode, r.stderr, path, allowed)
