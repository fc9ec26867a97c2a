#!/usr/bin/env bash
# The vcan tier: the drivers and the product on real SocketCAN (the kernel's vcan), each
# process of the rig, the daemon and the clients (candump, cansend, cantools, canopen) its own.
#
# Where the kernel has SocketCAN and we may create vcan0, the tests run here. Otherwise (a
# container kernel without CAN, as on the project's CI machines) they run inside a throwaway VM
# booted with virtme-ng on the distribution kernel, software emulation only (KVM is not used:
# it hangs on the machines this project is developed on). The VM sees this tree read-only.
#
# Without SocketCAN and without the VM tooling (a laptop without root), the tier is skipped
# with one line saying why and how to enable it; with ACCELGW_REQUIRE_VCAN=1 (CI) that is a
# failure instead.
#
# Usage: tests/vcan/run-tier.sh [PYTEST ARGS...]
#
# ACCELGW_VCAN_CAPTURE=FILE: the product run's `candump -L` capture is copied to FILE when the
# tier ends (the VM gets write access to FILE's directory only). ACCELGW_TEST_TIMEOUT_SCALE
# is passed on (otherwise the tier measures its factor itself, inside the VM).
# ACCELGW_VCAN_VM_TIMEOUT: seconds before a VM that does not end is stopped (1800).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
python="$root/.venv/bin/python"
env_vars="PYTHONDONTWRITEBYTECODE=1"
if [ -n "${ACCELGW_VCAN_CAPTURE:-}" ]; then
    capture=$(realpath -m "$ACCELGW_VCAN_CAPTURE")
    mkdir -p "$(dirname "$capture")"
    env_vars="$env_vars ACCELGW_VCAN_CAPTURE=$capture"
fi
if [ -n "${ACCELGW_TEST_TIMEOUT_SCALE:-}" ]; then
    env_vars="$env_vars ACCELGW_TEST_TIMEOUT_SCALE=$ACCELGW_TEST_TIMEOUT_SCALE"
fi
pytest_cmd="$env_vars $python -m pytest -p no:cacheprovider -q tests/vcan $*"
setup_vcan='modprobe vcan 2>/dev/null || true; ip link show vcan0 >/dev/null 2>&1 || ip link add dev vcan0 type vcan; ip link set up vcan0'

unavailable() {  # $1: why the tier cannot run here
    if [ "${ACCELGW_REQUIRE_VCAN:-0}" = 1 ]; then  # CI: the tier is required, never skipped
        echo "vcan tier: FAILED: $1; run 'sudo make vcan-tools'" >&2
        exit 3
    fi
    echo "vcan tier: SKIPPED: $1; enable it with 'sudo make vcan-tools'"
    exit 0
}

# the independent clients of the product test (the VM uses this machine's root filesystem)
if ! command -v candump >/dev/null || ! command -v cansend >/dev/null; then
    unavailable "can-utils (candump, cansend) not installed"
fi

if [ -d /sys/module/can ] || modprobe -q vcan 2>/dev/null; then
    if sh -c "$setup_vcan" 2>/dev/null; then
        echo "vcan tier: SocketCAN available on this kernel, running here"
        exec sh -c "$pytest_cmd"
    fi
fi

vng_bin=$(command -v vng || true)
[ -n "$vng_bin" ] || vng_bin="$root/.venv-vcan/bin/vng"
kernel=$(ls -1 /boot/vmlinuz-* 2>/dev/null | sort -V | tail -n 1 || true)
if [ ! -x "$vng_bin" ] || [ -z "$kernel" ] || ! command -v qemu-system-x86_64 >/dev/null; then
    unavailable "no SocketCAN on this kernel and no VM tooling (qemu, a kernel image, virtme-ng)"
fi

# The VM runs with PYTHONDONTWRITEBYTECODE=1 on a read-only tree: a module whose __pycache__
# file is missing or stale would be compiled again by every process there. Compile here first
# (a clean clone has none; a tree we may not write to keeps what it has).
"$python" -m compileall -q fdir drivers dbc gateway tests >/dev/null 2>&1 || true

# virtme-ng exports this machine's / to the guest over 9p without caching, so every file a
# process opens crosses the emulated virtio link again for each process: a bare `python -c
# pass` took 8-26 s in the VM, `import numpy` 24-51 s. The Python runtime, the venv and the
# tree are therefore exported once more, read-only, as 9p shares of their own, which the guest
# mounts over the same paths with cache=loose: each file crosses once per VM (python -c pass
# 1.6-2.4 s, import numpy 8.5-9.9 s; see docs/testing.md). Loose caching is safe here: nothing
# in these trees changes while the VM runs (a .pyc written meanwhile by the host is only
# missed, and the module compiled from its source).
read -r base_prefix venv_prefix stdlib < <("$python" -c \
    'import sys, sysconfig; print(sys.base_prefix, sys.prefix, sysconfig.get_paths()["stdlib"])')
case "$base_prefix" in
    /usr | /usr/local | /) runtime=$stdlib ;;  # a system Python: its stdlib, not all of /usr
    *) runtime=$base_prefix ;;
esac
shares=()
for dir in "$runtime" "$venv_prefix" "$root"; do
    shares+=("$(realpath "$dir")")
done
# each once, parents before what lies inside them (a clean clone's .venv is inside the tree)
mapfile -t shares < <(printf '%s\n' "${shares[@]}" |
    awk '!seen[$0]++ { print length($0) "\t" $0 }' | sort -n -s -k1,1 | cut -f2-)
qemu_opts=""
guest_mounts=""
n=0
for dir in "${shares[@]}"; do
    qemu_opts="$qemu_opts -fsdev local,id=accelgw$n,path=$dir,security_model=none,readonly=on,multidevs=remap"
    qemu_opts="$qemu_opts -device virtio-9p-pci,fsdev=accelgw$n,mount_tag=accelgw$n"
    guest_mounts="$guest_mounts mount -t 9p -o ro,trans=virtio,version=9p2000.L,msize=524288,cache=loose accelgw$n $dir || echo 'vcan tier: $dir not mounted with caching (slower)';"
    n=$((n + 1))
done
# the capture's directory, writable and uncached, mounted after the tree it may lie in
if [ -n "${capture:-}" ]; then
    capture_dir=$(dirname "$capture")
    qemu_opts="$qemu_opts -fsdev local,id=accelgwrw,path=$capture_dir,security_model=none,multidevs=remap"
    qemu_opts="$qemu_opts -device virtio-9p-pci,fsdev=accelgwrw,mount_tag=accelgwrw"
    guest_mounts="$guest_mounts mount -t 9p -o trans=virtio,version=9p2000.L,msize=524288 accelgwrw $capture_dir;"
fi

echo "vcan tier: booting $(basename "$kernel") under virtme-ng (software emulation)"
export PATH="$(dirname "$vng_bin"):$PATH"
# Through a pipe: the VM's console handling reopens its output, which truncates a log file
# that make's output is redirected to.
# The time limit is for a VM that hangs (ACCELGW_VCAN_VM_TIMEOUT seconds, 1800 by default).
timeout "${ACCELGW_VCAN_VM_TIMEOUT:-1800}" "$vng_bin" --disable-kvm --memory 2G --cpus 2 \
    --qemu-opts="$qemu_opts" --run "$kernel" --cwd "$root" -- \
    "$guest_mounts $setup_vcan && cd $root && $pytest_cmd" </dev/null 2>&1 | cat
exit "${PIPESTATUS[0]}"
