#!/usr/bin/env bash
# Run the real-SocketCAN suite (tests/vcan) with vcan0 up.
#   native: where this kernel has CAN (vcan0 exists or can be created), pytest runs here;
#   VM:     otherwise (these development machines), boot Debian's kernel under qemu with the
#           host's root file system (virtme-ng), bring vcan0 up and run the same pytest inside.
# The pytest exit status is this script's exit status, on both paths.
# No vcan and no way to get it (no root): fail loudly, unless HIL_ALLOW_NO_VCAN=1.
# Usage: scripts/vcan_suite.sh [pytest args]   (default: --durations=15 tests/vcan)
# The fault suite (tests/vcan/test_faults_vcan.py) runs unless HIL_VCAN_FAULTS=0. The VM is killed
# after HIL_VM_TIMEOUT_S (3600 s): a hang guard, not a budget (a loaded host slows the VM 2-3x).
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PYTEST="$ROOT/.venv/bin/pytest"
ARGS=("$@")
[ ${#ARGS[@]} -eq 0 ] && ARGS=(--durations=15 tests/vcan)  # the slowest 15: where the VM time went
START=$(date +%s)

native_vcan() {
    [ -e /sys/class/net/vcan0 ] && return 0
    [ "$(id -u)" -eq 0 ] || return 1
    modprobe vcan 2>/dev/null && ip link add dev vcan0 type vcan 2>/dev/null && ip link set up vcan0 2>/dev/null
}

if python3 -c 'import socket; socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)' 2>/dev/null && native_vcan; then
    echo "vcan suite: native vcan0 on $(uname -r)"
    "$PYTEST" -q "${ARGS[@]}"
    rc=$?
    echo "vcan suite: native, exit $rc, $(( $(date +%s) - START )) s"
    exit $rc
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "##########################################################################" >&2
    echo "vcan suite: NOT RUN: this kernel has no CAN and the VM needs root to install" >&2
    echo "##########################################################################" >&2
    [ "${HIL_ALLOW_NO_VCAN:-0}" = "1" ] && { echo "HIL_ALLOW_NO_VCAN=1: continuing" >&2; exit 0; }
    exit 1
fi

bash scripts/install_vm.sh || { echo "vcan suite: VM tools could not be installed" >&2; [ "${HIL_ALLOW_NO_VCAN:-0}" = "1" ] && exit 0; exit 1; }
KERNEL=$(ls /boot/vmlinuz-* | sort -V | tail -1)
mkdir -p "$ROOT/.vcan-reports"
REPORTS=$(mktemp -d "$ROOT/.vcan-reports/run.XXXXXX")  # one per run: concurrent runs keep apart
printf -v QARGS '%q ' "${ARGS[@]}"
GUEST="modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0 && cd $(printf %q "$ROOT") && \
HIL_IN_VM=1 HIL_VCAN_FAULTS=${HIL_VCAN_FAULTS:-1} HIL_VCAN_REALTIME=${HIL_VCAN_REALTIME:-0} \
HIL_FAULTS_PERIOD_S=${HIL_FAULTS_PERIOD_S:-0.2} PYTHONDONTWRITEBYTECODE=1 $(printf %q "$PYTEST") -q -p no:cacheprovider $QARGS; \
rc=\$?; echo \$rc > $(printf %q "$REPORTS")/exit_status; exit \$rc"
echo "vcan suite: kernel $(uname -r) has no CAN; booting $KERNEL in a VM (software emulation)"
PATH=/opt/vng/bin:$PATH timeout --signal=KILL "${HIL_VM_TIMEOUT_S:-3600}" \
    vng --disable-kvm -r "$KERNEL" --memory 3G --cpus 2 --rwdir "$REPORTS" -- "$GUEST" </dev/null 2>&1 | cat
rc=${PIPESTATUS[0]}  # through a pipe: the VM's console reopens our stdout and would truncate a log file
inner=$(cat "$REPORTS/exit_status" 2>/dev/null || echo "missing")
rm -rf "$REPORTS"
echo "vcan suite: VM exit $rc, pytest inside exit $inner, $(( $(date +%s) - START )) s (boot included)"
if [ "$inner" = "missing" ] && [ $rc -eq 0 ]; then
    echo "vcan suite: pytest never reported inside the VM" >&2
    exit 1
fi
exit $rc
