#!/usr/bin/env bash
# Install what the vcan test VM needs (idempotent; root): qemu, Debian's kernel (it has the vcan
# module; this machine's kernel has no CAN), busybox, can-utils, and virtme-ng in /opt/vng.
set -euo pipefail

need=()
command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
ls /boot/vmlinuz-* >/dev/null 2>&1 || need+=(linux-image-amd64)
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || need+=(busybox-static)
command -v candump >/dev/null || need+=(can-utils)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "install_vm.sh: need root to install: ${need[*]}" >&2
        exit 1
    fi
    echo "install_vm.sh: installing ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
if [ ! -x /opt/vng/bin/vng ]; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "install_vm.sh: need root to create /opt/vng" >&2
        exit 1
    fi
    echo "install_vm.sh: installing virtme-ng into /opt/vng"
    python3 -m venv /opt/vng
    /opt/vng/bin/pip install -q virtme-ng
fi
echo "install_vm.sh: VM tools present ($(ls /boot/vmlinuz-* | tail -1))"
