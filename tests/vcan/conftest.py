"""The real-SocketCAN suite. Run by scripts/vcan_suite.sh: natively where the kernel has vcan,
otherwise inside a VM that boots Debian's kernel with vcan0 up.

Without vcan0 these tests FAIL (a vcan test that silently skips would pass CI without testing
anything), unless HIL_ALLOW_NO_VCAN=1, where they are reported as skipped.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

VCAN = "vcan0"


def vcan_problem(channel: str = VCAN) -> str | None:
    """Why a real SocketCAN ``channel`` cannot be used here, or None if it can."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"this kernel has no SocketCAN (socket(AF_CAN) failed: {exc})"
    try:
        if not Path(f"/sys/class/net/{channel}").exists():
            return f"no {channel} interface (modprobe vcan; ip link add dev {channel} type vcan; ip link set up {channel})"
        try:
            s.bind((channel,))
        except OSError as exc:
            return f"cannot bind to {channel}: {exc}"
    finally:
        s.close()
    return None


def pytest_collection_finish(session: pytest.Session) -> None:
    """The fault suite's warm starter (tests/vcan/warm.py) starts now when that suite is
    selected: its imports, minutes in a loaded VM, overlap the vcan tests before it."""
    faults = [i for i in session.items if Path(str(i.fspath)).name == "test_faults_vcan.py"]
    if faults and os.environ.get("HIL_VCAN_FAULTS", "1") != "0" and vcan_problem() is None:
        from tests.vcan import warm

        warm.start_early(Path(__file__).parents[2])


def pytest_sessionfinish(session: pytest.Session) -> None:
    from tests.vcan import warm

    warm.stop_early()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if Path(str(item.fspath)).is_relative_to(Path(__file__).parent):
            item.add_marker(pytest.mark.vcan)
            item.add_marker(pytest.mark.timeout(6 * 300))  # the VM is ~6x slower than a host


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """The name of a real, up vcan interface; fails (or skips with HIL_ALLOW_NO_VCAN=1) otherwise."""
    problem = vcan_problem()
    if problem:
        if os.environ.get("HIL_ALLOW_NO_VCAN") == "1":
            pytest.skip(f"vcan not available: {problem} (HIL_ALLOW_NO_VCAN=1)")
        pytest.fail(
            f"vcan not available: {problem}; run the suite through scripts/vcan_suite.sh",
            pytrace=False,
        )
    return VCAN


def in_vm() -> bool:
    """True inside the suite's virtme-ng VM only (scripts/vcan_suite.sh sets HIL_IN_VM=1 and
    virtme-ng boots with its own kernel command line): the guard of anything that changes the
    machine itself (the wall clock, mounts), which must never run on a host."""
    try:
        cmdline = Path("/proc/cmdline").read_text()
    except OSError:
        return False
    return os.environ.get("HIL_IN_VM") == "1" and "virtme" in cmdline


@pytest.fixture(scope="session")
def vcan_pair(vcan_channel: str) -> tuple[str, str]:
    """vcan0 and a second interface, vcan1 (created here as root when missing), for a relay
    between the daemon's bus and the emulator's."""
    second = "vcan1"
    if not Path(f"/sys/class/net/{second}").exists() and os.geteuid() == 0:
        import subprocess

        subprocess.run(["ip", "link", "add", "dev", second, "type", "vcan"], check=False)
        subprocess.run(["ip", "link", "set", "up", second], check=False)
    problem = vcan_problem(second)
    if problem:
        pytest.fail(f"{second} not available: {problem}", pytrace=False)
    return vcan_channel, second
