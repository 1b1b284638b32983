"""Arming against a latched rig fault (docs/daemon.md, "States": armed clears it with
fault-reset edges): the rig's HEARTBEAT says ``fault`` until the edge lands, and that is no
new fault. Found by the vcan fault suite (tests/vcan/test_faults_vcan.py): at T = 200 ms the
clearing takes cycles in which the rig's 10 Hz HEARTBEAT is heard, and every re-arm after the
rig's watchdog trip FAULTed with "rig HEARTBEAT in state fault"."""

from __future__ import annotations

from hil.daemon.cycle import State, Supervisor
from tests.test_supervisor import OK, STABLE, Counts, _cfg

FAULTED = OK | 4  # the ENCODER status's fault bit (latched)


def _latched_and_armed():
    cfg = _cfg(STABLE)
    sup = Supervisor.from_config(cfg, armed=False)
    rig = Counts(cfg, d=1)
    for n in range(3):
        sup.rig_heartbeat(n * 0.001, "fault", 7)
        sup.step(n, rig.at(n, FAULTED), skipped=0, setpoint=10.0, now_s=n * 0.001)
    assert sup.state is State.READY
    sup.arm("test")
    assert sup.state is State.ARMED
    return sup, rig


def test_a_fault_heartbeat_while_armed_clears_a_latch_is_no_fault():
    sup, rig = _latched_and_armed()
    sup.step(3, rig.at(3, FAULTED), skipped=0, setpoint=10.0, now_s=0.003)  # reset level 0
    sup.rig_heartbeat(0.0035, "fault", 7)  # the rig's heartbeat, still latched
    assert sup.state is State.ARMED, sup.fault_reason
    step = sup.step(4, rig.at(4, FAULTED), skipped=0, setpoint=10.0, now_s=0.004)
    assert step.command.fault_reset  # the edge goes out
    step = sup.step(5, rig.at(5, OK), skipped=0, setpoint=10.0, now_s=0.005)
    assert step.state is State.RUNNING  # cleared: running in the same cycle


def test_a_fault_heartbeat_once_running_still_faults():
    sup, rig = _latched_and_armed()
    for n in (3, 4, 5):
        status = OK if n == 5 else FAULTED
        sup.step(n, rig.at(n, status), skipped=0, setpoint=10.0, now_s=n * 0.001)
    assert sup.state is State.RUNNING
    sup.rig_heartbeat(0.0055, "fault", 7)
    assert sup.state is State.FAULT and "HEARTBEAT in state fault" in sup.fault_reason


def test_a_reboot_heartbeat_while_armed_still_faults():
    sup, rig = _latched_and_armed()
    sup.rig_heartbeat(0.0035, "boot_up", 8)
    assert sup.state is State.FAULT and "rebooted" in sup.fault_reason
