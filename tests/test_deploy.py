"""Deployment: the systemd units, sd_notify, the daemon's boot counter, one daemon per rig.

The units are checked by systemd's own parser (``systemd-analyze verify``; Debian's systemd
package, installed by scripts/install_host_packages.sh from ``make test-host``) and against
the code that computes the same paths. sd_notify is received on a real AF_UNIX datagram
socket, the lock is contended by real processes, and the boot counter's atomicity is tried
with a real short write (RLIMIT_FSIZE) and a SIGKILL before the rename.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import signal
import socket
import stat
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.daemon import bootcount
from hil.daemon.bootcount import default_state_dir, next_boot_counter
from hil.daemon.rig_lock import (
    RigLock,
    RigLockError,
    RigLockHeld,
    lock_file_name,
    rig_lock_key,
    runtime_dir,
)
from hil.daemon.sdnotify import Notifier, notify_address, watchdog_interval
from hil.schema import ConfigError

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
TEMPLATE = DEPLOY / "hil@.service"
SINGLE = DEPLOY / "hil.service"
INSTALLED_HIL = "/opt/hil/venv/bin/hil"
#: ExecStart options `hil run` gets in the lead's wiring (issue 10); until then they are absent
PENDING_RUN_OPTIONS = {"--instance", "--ctl-socket"}


# ---- the units ---------------------------------------------------------------------------


def _systemd_analyze() -> str:
    found = shutil.which("systemd-analyze")
    if found is None:
        if os.environ.get("HIL_REQUIRE_SYSTEMD"):
            pytest.fail("systemd-analyze missing: run scripts/install_host_packages.sh")
        pytest.skip("systemd-analyze missing (Debian's systemd; scripts/install_host_packages.sh)")
    return found


def _hil_executable(tmp_path: Path) -> str:
    """The venv's `hil` (verify checks ExecStart's binary is executable), else a stub."""
    hil = Path(sys.executable).parent / "hil"
    if hil.is_file() and os.access(hil, os.X_OK):
        return str(hil)
    stub = tmp_path / "hil"
    stub.write_text("#!/bin/sh\nexit 0\n")
    stub.chmod(0o755)
    return str(stub)


def _verify(units: list[Path]) -> list[str]:
    """systemd-analyze verify's complaints about ``units`` (it exits 0 on unknown keys and
    bad values, and only prints them)."""
    r = subprocess.run(
        [_systemd_analyze(), "verify", "--man=no", *map(str, units)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    names = {u.name for u in units} | {str(units[0].parent)}
    ours = [line for line in (r.stdout + r.stderr).splitlines() if any(n in line for n in names)]
    if r.returncode != 0:
        ours.append(f"exit status {r.returncode}: {r.stderr.strip()}")
    return ours


def _installable_copies(tmp_path: Path, text_edit=lambda s: s) -> list[Path]:
    units = tmp_path / "units"
    units.mkdir()
    hil = _hil_executable(tmp_path)
    out = []
    for src, name in (
        (SINGLE, "hil.service"),
        (TEMPLATE, "hil@.service"),
        (TEMPLATE, "hil@rig1.service"),
    ):
        dst = units / name
        dst.write_text(text_edit(src.read_text().replace(INSTALLED_HIL, hil)))
        out.append(dst)
    return out


def test_both_units_pass_systemd_analyze_verify(tmp_path) -> None:
    assert INSTALLED_HIL in TEMPLATE.read_text() and INSTALLED_HIL in SINGLE.read_text()
    assert _verify(_installable_copies(tmp_path)) == []


def test_verify_as_used_here_reports_a_broken_unit(tmp_path) -> None:
    """The check above can fail: a misspelt key and a bad value are reported."""

    def breaks(s: str) -> str:
        return s.replace("WatchdogSec=", "WatchdogSek=").replace("Type=notify", "Type=notifyy")

    complaints = _verify(_installable_copies(tmp_path, breaks))
    assert any("WatchdogSek" in c for c in complaints)
    assert any("notifyy" in c for c in complaints)


def _settings(path: Path, instance: str | None = None) -> dict[str, list[str]]:
    """``Section.Key`` -> its values in order (systemd allows a key several times)."""
    out: dict[str, list[str]] = {}
    section = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        if instance is not None:
            value = value.replace("%i", instance)
        out.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return out


def test_the_single_rig_unit_is_the_template_for_instance_hil() -> None:
    """One definition: hil.service differs from hil@hil.service only in its description."""
    template = _settings(TEMPLATE, "hil")
    single = _settings(SINGLE)
    template.pop("Unit.Description")
    single.pop("Unit.Description")
    assert single == template


def _one(settings: dict[str, list[str]], key: str) -> str:
    values = settings.get(key, [])
    assert len(values) == 1, f"{key}: {values}"
    return values[0]


@pytest.mark.parametrize("unit", [TEMPLATE, SINGLE], ids=lambda p: p.name)
def test_the_units_notify_watch_and_keep_realtime(unit: Path) -> None:
    s = _settings(unit)
    assert _one(s, "Service.Type") == "notify"
    assert _one(s, "Service.NotifyAccess") == "main"
    assert _one(s, "Service.WatchdogSec").endswith("s")
    assert _one(s, "Service.Restart") == "on-failure"
    assert "2" in _one(s, "Service.RestartPreventExitStatus").split()
    assert _one(s, "Service.KillSignal") == "SIGTERM"
    assert _one(s, "Service.KillMode") == "mixed"  # the log writer drains on its own
    assert (_one(s, "Service.User"), _one(s, "Service.Group")) == ("hil", "hil")
    ambient = set(_one(s, "Service.AmbientCapabilities").split())
    assert {"CAP_SYS_NICE", "CAP_IPC_LOCK"} <= ambient
    # an ambient capability outside the bounding set is silently dropped
    assert ambient <= set(_one(s, "Service.CapabilityBoundingSet").split())
    assert _one(s, "Service.LimitMEMLOCK") == "infinity"
    assert int(_one(s, "Service.LimitRTPRIO")) >= 1
    families = set(_one(s, "Service.RestrictAddressFamilies").split())
    assert {"AF_UNIX", "AF_CAN", "AF_NETLINK"} <= families
    assert not families & {"AF_INET", "AF_INET6"}  # nothing but the bus and local sockets
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp"):
        assert _one(s, f"Service.{key}") == "yes"
    assert _one(s, "Service.ProtectSystem") == "strict"
    # what would break CAN or realtime
    for key in ("PrivateNetwork", "RestrictRealtime", "MemoryDenyWriteExecute"):
        assert s.get(f"Service.{key}", ["no"]) == ["no"], key
    assert _one(s, "Service.RuntimeDirectory") == "hil"
    # shared by every instance: one stopping must not remove the others' sockets and locks
    assert _one(s, "Service.RuntimeDirectoryPreserve") == "yes"
    assert _one(s, "Service.StateDirectory") == "hil"


def _syscalls(analyze: str, names: list[str]) -> set[str]:
    """The syscalls ``names`` (calls and @groups, recursively) stand for, by systemd's tables."""
    out: set[str] = set()
    for name in names:
        if not name.startswith("@"):
            out.add(name)
            continue
        listing = subprocess.run(
            [analyze, "syscall-filter", name], capture_output=True, text=True, timeout=60
        ).stdout
        members = [
            w.strip()
            for w in listing.splitlines()[1:]
            if w.strip() and not w.strip().startswith("#")
        ]
        out |= _syscalls(analyze, members)
    return out


def test_the_syscall_filter_keeps_what_the_daemon_calls() -> None:
    """SCHED_FIFO, affinity, mlockall, the lock, the log ring and the bus stay allowed."""
    analyze = _systemd_analyze()
    allowed: set[str] = set()
    denied: set[str] = set()
    for value in _settings(TEMPLATE)["Service.SystemCallFilter"]:
        if value.startswith("~"):
            denied |= _syscalls(analyze, value[1:].split())
        else:
            allowed |= _syscalls(analyze, value.split())
    needed = {
        "sched_setscheduler",
        "sched_setaffinity",
        "mlockall",
        "prctl",
        "flock",
        "memfd_create",
        "mmap",
        "socket",
        "sendto",
        "recvmsg",
        "setsockopt",
        "clock_nanosleep",
        "rename",
        "fsync",
    }
    assert needed <= allowed - denied, sorted(needed - (allowed - denied))


def _exec_start(unit: Path, instance: str = "rig1") -> list[str]:
    return shlex.split(_one(_settings(unit, instance), "Service.ExecStart"))


def test_exec_start_paths_are_the_ones_the_code_derives() -> None:
    """The socket, state and log paths in ExecStart are those the modules compute under the
    environment systemd gives (RUNTIME_DIRECTORY=/run/hil, STATE_DIRECTORY=/var/lib/hil)."""
    argv = _exec_start(TEMPLATE)
    assert argv[:2] == [INSTALLED_HIL, "run"]
    assert argv[-1] == "/etc/hil/rig1.yaml"
    opts = dict(zip(argv[2:-1:2], argv[3:-1:2], strict=True))
    assert opts["--instance"] == "rig1"
    run = runtime_dir({"RUNTIME_DIRECTORY": "/run/hil"})
    assert opts["--ctl-socket"].replace("%t", "/run") == str(run / "rig1.sock")
    assert opts["--log-dir"].replace("%L", "/var/log") == "/var/log/hil/rig1"
    s = _settings(TEMPLATE, "rig1")
    assert "/var/log/" + _one(s, "Service.LogsDirectory") == opts["--log-dir"].replace(
        "%L", "/var/log"
    )
    state = default_state_dir({"STATE_DIRECTORY": "/var/lib/" + _one(s, "Service.StateDirectory")})
    assert bootcount.boot_file("rig1", state) == Path("/var/lib/hil/rig1.boot")


def test_exec_start_options_exist_in_hil_run() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "hil", "run", "--help"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0
    known = set(re.findall(r"--[a-z][a-z-]*", r.stdout))
    used = {a for a in _exec_start(TEMPLATE) if a.startswith("--")}
    missing = used - known
    assert missing <= PENDING_RUN_OPTIONS, f"hil run has no {sorted(missing)}"
    if missing:
        pytest.skip(f"hil run has no {sorted(missing)} yet: the lead's wiring (issue 10)")


# ---- sd_notify ---------------------------------------------------------------------------


class NotifySocket:
    """A receiver like systemd's: an AF_UNIX datagram socket with SO_PASSCRED."""

    def __init__(self, path: Path | str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self.sock.bind(path if isinstance(path, bytes) else str(path))
        self.sock.settimeout(10)

    def receive(self) -> tuple[str, int | None]:
        """One datagram and the sender's pid from SCM_CREDENTIALS."""
        data, anc, _flags, _addr = self.sock.recvmsg(4096, socket.CMSG_SPACE(12))
        pid = None
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                pid = struct.unpack("iII", payload[:12])[0]
        return data.decode(), pid

    def pending(self) -> list[str]:
        self.sock.setblocking(False)
        out = []
        try:
            while True:
                out.append(self.sock.recv(4096).decode())
        except BlockingIOError:
            pass
        self.sock.settimeout(10)
        return out

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def receiver(tmp_path):
    r = NotifySocket(tmp_path / "notify.sock")
    yield r
    r.close()


def test_a_process_sends_ready_status_watchdog_and_stopping(tmp_path, receiver) -> None:
    """A child process using Notifier as the loop will: READY=1 with its status, one
    WATCHDOG=1 per half interval of its (injected) clock, STATUS= only on change, STOPPING=1;
    each datagram from the child's own pid (what NotifyAccess=main accepts)."""
    script = textwrap.dedent(
        """
        from hil.daemon.sdnotify import Notifier
        n = Notifier()
        assert n.enabled and n.watchdog_interval_s == 2.0, n.watchdog_interval_s
        n.ready("READY: waiting for arm")
        for cycle in range(3001):            # 3 s of 1 ms cycles on the loop's clock
            n.watchdog(cycle * 0.001)
        n.status("RUNNING 10.0 rad/s")
        n.status("RUNNING 10.0 rad/s")
        n.stopping("STOPPING: ramp to zero")
        assert n.last_error() is None, n.last_error()
        """
    )
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC="2000000")
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    got = [receiver.receive() for _ in range(7)]
    messages = [m for m, _ in got]
    assert messages == [
        "READY=1\nSTATUS=READY: waiting for arm",
        "WATCHDOG=1",  # t = 0
        "WATCHDOG=1",  # t = 1 s (half of 2 s)
        "WATCHDOG=1",  # t = 2 s
        "WATCHDOG=1",  # t = 3 s
        "STATUS=RUNNING 10.0 rad/s",
        "STOPPING=1\nSTATUS=STOPPING: ramp to zero",
    ]
    assert receiver.pending() == []
    senders = {pid for _, pid in got}
    assert len(senders) == 1 and None not in senders and os.getpid() not in senders


def test_watchdog_pings_at_half_the_interval_on_the_callers_clock(receiver, tmp_path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "100000"})
    assert n.watchdog_interval_s == pytest.approx(0.1)
    sent_at = []
    for i in range(1000):  # 1 s of 1 ms cycles on the caller's clock
        if n.watchdog(i * 0.001):
            sent_at.append(i * 0.001)
            assert receiver.pending() == ["WATCHDOG=1"]
    # the first at once, then never sooner than half the interval and never later than half
    # the interval plus one cycle: 19 or 20 pings in 1 s
    assert sent_at[0] == 0.0 and 19 <= len(sent_at) <= 20
    gaps = [b - a for a, b in zip(sent_at, sent_at[1:], strict=False)]
    assert min(gaps) >= 0.05 - 1e-9 and max(gaps) <= 0.05 + 0.001 + 1e-9
    assert n.sent == len(sent_at) and n.errors == 0


def test_a_stalled_loop_gets_no_catch_up_burst(receiver, tmp_path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "100000"})
    assert n.watchdog(0.0)
    assert n.watchdog(10.0)  # after a stall: one ping, then the normal pace
    assert not n.watchdog(10.01)
    assert receiver.pending() == ["WATCHDOG=1", "WATCHDOG=1"]


def test_status_is_one_line_and_sent_only_when_it_changes(receiver, tmp_path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    assert n.watchdog_interval_s is None and not n.watchdog(0.0)
    assert n.status("FAULT: ENCODER missing\n11 cycles")
    assert not n.status("FAULT: ENCODER missing 11 cycles")
    assert n.status("x" * 10_000)
    got = receiver.pending()
    assert got[0] == "STATUS=FAULT: ENCODER missing 11 cycles"
    assert got[1].startswith("STATUS=xxx") and "\n" not in got[1] and len(got[1]) <= 4096


def test_an_abstract_notify_socket(tmp_path) -> None:
    name = f"hil-test-{os.getpid()}-{tmp_path.name}"
    r = NotifySocket(b"\0" + name.encode())
    try:
        assert notify_address("@" + name) == b"\0" + name.encode()
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        assert r.receive()[0] == "READY=1"
    finally:
        r.close()


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4242"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4243"}, None),  # meant for another
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
        ({"WATCHDOG_USEC": "2s"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_as_sd_watchdog_enabled_reads_it(env, expected) -> None:
    assert watchdog_interval(env, pid=4242) == expected


def test_without_notify_socket_everything_is_a_no_op() -> None:
    n = Notifier({"WATCHDOG_USEC": "2000000"})
    assert not n.enabled and n.watchdog_interval_s is None
    assert not n.ready("x") and not n.status("y") and not n.watchdog(0.0) and not n.stopping()
    assert n.last_error() is None and n.sent == 0


def test_send_errors_are_recorded_not_raised(tmp_path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock"), "WATCHDOG_USEC": "1000"})
    assert n.enabled
    assert not n.ready("READY")
    assert "nobody-listens.sock" in n.last_error()
    assert n.take_error() == n.last_error() and n.take_error() is None  # reported once
    for i in range(100):
        n.watchdog(i * 0.001)
    assert n.errors == 101 and n.take_error() is not None  # pending again after new failures


def test_an_unsupported_notify_socket_is_an_error_not_a_crash() -> None:
    n = Notifier({"NOTIFY_SOCKET": "vsock:2:1234", "WATCHDOG_USEC": "1000000"})
    assert not n.enabled and n.watchdog_interval_s is None
    assert "vsock:2:1234" in n.take_error()


@pytest.mark.timeout(30)
def test_a_receiver_that_does_not_read_never_blocks_the_sender(receiver, tmp_path) -> None:
    """systemd busy or hung: the datagram queue fills and sends fail at once (EAGAIN)."""
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    for i in range(5000):  # far more than a datagram queue holds (net.unix.max_dgram_qlen)
        n.status(f"RUNNING {i}")
    assert n.errors > 0 and "Resource temporarily unavailable" in n.last_error()
    assert 0 < n.sent < 5000


# ---- the boot counter --------------------------------------------------------------------


def test_the_counter_starts_at_0_and_counts_each_start(tmp_path) -> None:
    got = [next_boot_counter("rig1", tmp_path) for _ in range(4)]
    assert got == [(0, None), (1, None), (2, None), (3, None)]
    assert (tmp_path / "rig1.boot").read_text() == "3\n"
    assert next_boot_counter("rig2", tmp_path) == (0, None)  # per instance
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig1.boot", "rig2.boot"]


def test_the_counter_wraps_at_256(tmp_path) -> None:
    (tmp_path / "rig1.boot").write_text("254\n")
    assert [next_boot_counter("rig1", tmp_path)[0] for _ in range(3)] == [255, 0, 1]


@pytest.mark.parametrize(
    "content", [b"abc\n", b"256\n", b"-1\n", b"", b"\xff\xfe\x00", b"1" * 10_000, b"1.5"]
)
def test_a_corrupt_file_restarts_at_0_with_a_warning(tmp_path, content) -> None:
    path = tmp_path / "rig1.boot"
    path.write_bytes(content)
    counter, warning = next_boot_counter("rig1", tmp_path)
    assert counter == 0
    assert str(path) in warning and "corrupt" in warning
    assert path.read_text() == "0\n" and next_boot_counter("rig1", tmp_path) == (1, None)


def test_an_unusable_file_is_a_warning_and_the_daemon_still_gets_a_counter(tmp_path) -> None:
    (tmp_path / "rig1.boot").mkdir()  # neither readable as a file nor replaceable
    counter, warning = next_boot_counter("rig1", tmp_path)
    assert counter == 0
    assert "unreadable" in warning and "cannot store" in warning
    assert [p.name for p in tmp_path.iterdir()] == ["rig1.boot"]  # no temporary file left


def _run_counter_child(tmp_path: Path, prologue: str) -> subprocess.CompletedProcess:
    script = prologue + textwrap.dedent(
        f"""
        from pathlib import Path
        from hil.daemon.bootcount import next_boot_counter
        print(next_boot_counter("rig1", Path({str(tmp_path)!r})))
        """
    )
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )


def test_a_short_write_leaves_the_old_counter_whole(tmp_path) -> None:
    """A disk that takes 1 byte of "12\\n" (RLIMIT_FSIZE, as a full disk would): the file
    still holds 11, the warning says why, and no partial or temporary file remains."""
    (tmp_path / "rig1.boot").write_text("11\n")
    r = _run_counter_child(
        tmp_path,
        "import resource, signal\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (1, 1))\n",
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("(12, ") and "cannot store" in r.stdout
    assert (tmp_path / "rig1.boot").read_text() == "11\n"
    assert [p.name for p in tmp_path.iterdir()] == ["rig1.boot"]


def test_killed_before_the_rename_the_next_start_counts_on(tmp_path) -> None:
    """SIGKILL when the new value is written but not yet renamed over the old one."""
    (tmp_path / "rig1.boot").write_text("11\n")
    r = _run_counter_child(
        tmp_path,
        "import os, signal, sys\n"
        "def hook(event, args):\n"
        "    if event == 'os.rename':\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "sys.addaudithook(hook)\n",
    )
    assert r.returncode == -signal.SIGKILL
    assert (tmp_path / "rig1.boot").read_text() == "11\n"
    assert next_boot_counter("rig1", tmp_path) == (12, None)


def test_the_state_directory_follows_systemd_then_xdg(monkeypatch, tmp_path) -> None:
    assert default_state_dir({"STATE_DIRECTORY": "/var/lib/hil:/var/lib/other"}) == Path(
        "/var/lib/hil"
    )
    assert default_state_dir({"XDG_STATE_HOME": "/x/state"}) == Path("/x/state/hil")
    monkeypatch.setenv("HOME", str(tmp_path))
    home = tmp_path / ".local" / "state" / "hil"
    assert default_state_dir({"XDG_STATE_HOME": "relative/ignored"}) == home
    assert default_state_dir({"STATE_DIRECTORY": "relative"}) == home
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path / "svc"))
    assert next_boot_counter("rig1") == (0, None)
    assert (tmp_path / "svc" / "rig1.boot").read_text() == "0\n"


@pytest.mark.parametrize("instance", ["", "../etc", "a/b", ".hidden", "x" * 65, "rig 1"])
def test_a_bad_instance_name_is_a_config_error(tmp_path, instance) -> None:
    with pytest.raises(ConfigError, match="--instance") as err:
        next_boot_counter(instance, tmp_path)
    assert "A-Z a-z 0-9" in str(err.value)
    assert list(tmp_path.iterdir()) == []


# ---- one daemon per rig ------------------------------------------------------------------

HOLDER = textwrap.dedent(
    """
    import subprocess, sys
    from pathlib import Path
    from hil.daemon.rig_lock import RigLock
    lock = RigLock(sys.argv[1], Path(sys.argv[2])).acquire()
    if len(sys.argv) > 3:   # a child process of the holder, as the log writer is
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], close_fds=False)
    print("locked", flush=True)
    sys.stdin.read()
    """
)


def _holder(tmp_path: Path, key: str, with_child: bool = False) -> subprocess.Popen:
    args = [sys.executable, "-c", HOLDER, key, str(tmp_path / "run")]
    proc = subprocess.Popen(
        [*args, "child"] if with_child else args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    assert proc.stdout.readline() == "locked\n"
    return proc


def test_a_second_daemon_for_the_rig_is_refused_with_the_holders_pid(tmp_path) -> None:
    key = rig_lock_key("socketcan", "can0", 1)
    assert key == "socketcan-can0-node1"
    holder = _holder(tmp_path, key)
    try:
        with pytest.raises(RigLockHeld) as err:
            RigLock(key, tmp_path / "run").acquire()
        assert err.value.pid == holder.pid
        assert err.value.lock_path == tmp_path / "run" / "rig-socketcan-can0-node1.lock"
        assert f"pid {holder.pid}" in str(err.value) and str(err.value.lock_path) in str(err.value)
        assert isinstance(err.value, ConfigError)  # `hil run` exits 2 with it
        with RigLock(rig_lock_key("socketcan", "can0", 2), tmp_path / "run"):
            pass  # another node on the same bus is another rig
    finally:
        holder.stdin.close()
        assert holder.wait(timeout=30) == 0
    with RigLock(key, tmp_path / "run") as lock:  # released at the holder's exit
        assert lock.held and lock.path.read_text() == f"{os.getpid()}\n"
    assert not lock.held and lock.path.read_text() == ""


@pytest.mark.parametrize("with_child", [False, True], ids=["alone", "with-a-child"])
def test_the_lock_is_released_when_the_holder_is_killed(tmp_path, with_child) -> None:
    """SIGKILL (or the OOM killer): the kernel drops the flock, even while a child process
    the holder started (the log writer) still runs."""
    key = rig_lock_key("socketcan", "can0", 1)
    holder = _holder(tmp_path, key, with_child)
    try:
        with pytest.raises(RigLockHeld):
            RigLock(key, tmp_path / "run").acquire()
        holder.kill()
        holder.wait(timeout=30)
        with RigLock(key, tmp_path / "run") as lock:
            assert lock.held
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(holder.pid, signal.SIGKILL)  # the child too
        holder.wait(timeout=30)


def test_two_locks_in_one_process_exclude_each_other(tmp_path) -> None:
    first = RigLock("virtual-bus-node1", tmp_path).acquire()
    assert first.acquire() is first  # acquiring again what one holds is a no-op
    with pytest.raises(RigLockHeld) as err:
        RigLock("virtual-bus-node1", tmp_path).acquire()
    assert err.value.pid == os.getpid()
    first.release()
    first.release()
    RigLock("virtual-bus-node1", tmp_path).acquire().release()


def test_lock_file_names_are_safe_and_distinct() -> None:
    keys = ["socketcan-can0-node1", "pcan-PCAN_USBBUS1-node1", "a/b", "a_b", "../../x", "", "é"]
    keys += ["k" * 300, "k" * 300 + "x"]
    names = [lock_file_name(k) for k in keys]
    assert len(set(names)) == len(names)
    for name in names:
        assert re.fullmatch(r"rig-[A-Za-z0-9._-]+\.lock", name) and len(name) < 200
    assert names[0] == "rig-socketcan-can0-node1.lock"
    assert rig_lock_key(None, None, 3) == "default-default-node3"
    assert rig_lock_key("socketcan", "can1", 1, id_base=0x200) == "socketcan-can1-base0x200-node1"


def test_the_runtime_directory_follows_systemd_then_xdg() -> None:
    assert runtime_dir({"RUNTIME_DIRECTORY": "/run/hil:/run/x"}) == Path("/run/hil")
    assert runtime_dir({"XDG_RUNTIME_DIR": "/run/user/1000"}) == Path("/run/user/1000/hil")
    assert runtime_dir({"XDG_RUNTIME_DIR": "rel"}) == Path(f"/tmp/hil-{os.geteuid()}")
    assert runtime_dir({}) == Path(f"/tmp/hil-{os.geteuid()}")


def test_a_runtime_directory_others_could_tamper_with_is_refused(tmp_path) -> None:
    created = tmp_path / "new" / "hil"
    RigLock("k", created).acquire().release()
    assert stat.S_IMODE(created.stat().st_mode) == 0o700
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with pytest.raises(RigLockError, match="not a directory"):
        RigLock("k", tmp_path / "link").acquire()
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.raises(RigLockError, match="writable by others"):
        RigLock("k", shared).acquire()
    (tmp_path / "file").write_text("")
    with pytest.raises(RigLockError, match="cannot create"):
        RigLock("k", tmp_path / "file").acquire()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to make a folder owned by another uid")
def test_a_runtime_directory_of_another_user_is_refused(tmp_path) -> None:
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 65534, 65534)
    with pytest.raises(RigLockError, match="belongs to uid 65534"):
        RigLock("k", theirs).acquire()


def test_a_symlinked_lock_file_is_not_followed(tmp_path) -> None:
    target = tmp_path / "victim"
    target.write_text("precious\n")
    run = tmp_path / "run"
    run.mkdir(mode=0o700)
    (run / lock_file_name("k")).symlink_to(target)
    with pytest.raises(RigLockError, match="cannot open"):
        RigLock("k", run).acquire()
    assert target.read_text() == "precious\n"
