#!/usr/bin/env bash
# The vcan tier: the drivers on real SocketCAN (the kernel's vcan), in separate processes.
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
# ACCELGW_VCAN_CAPTURE=tests/data/vcan-run.log writes the product test's 10-s candump capture
# to that file (the VM gets write access to its directory only). ACCELGW_TEST_TIMEOUT_SCALE
# is passed on (otherwise the tier measures its factor itself, inside the VM).
# ACCELGW_VCAN_VM_TIMEOUT: seconds before a VM that does not end is stopped (1800).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
python="$root/.venv/bin/python"
env_vars="PYTHONDONTWRITEBYTECODE=1"
rw_dirs=()
if [ -n "${ACCELGW_VCAN_CAPTURE:-}" ]; then
    capture=$(realpath -m "$ACCELGW_VCAN_CAPTURE")
    mkdir -p "$(dirname "$capture")"
    env_vars="$env_vars ACCELGW_VCAN_CAPTURE=$capture"
    rw_dirs=(--rwdir "$(dirname "$capture")")
fi
if [ -n "${ACCELGW_TEST_TIMEOUT_SCALE:-}" ]; then
    env_vars="$env_vars ACCELGW_TEST_TIMEOUT_SCALE=$ACCELGW_TEST_TIMEOUT_SCALE"
fi
# The product tests (the daemon, the rig and candump in separate processes on vcan0, cansend,
# a canopen RemoteNode) take about 8 minutes under software emulation, which `make test` cannot
# afford within CI's 20 minutes; they run with ACCELGW_VCAN_PRODUCT=1 (or when a real SocketCAN
# kernel runs the tier), and the tier says so when it leaves them out.
select="tests/vcan"
if [ "${ACCELGW_VCAN_PRODUCT:-0}" != 1 ] && ! [ -d /sys/module/can ]; then
    select="tests/vcan --ignore=tests/vcan/test_vcan_product.py"
    echo "vcan tier: the product tests (tests/vcan/test_vcan_product.py, about 8 min in the VM) are left out; run them with ACCELGW_VCAN_PRODUCT=1 tests/vcan/run-tier.sh"
fi
pytest_cmd="$env_vars $python -m pytest -p no:cacheprovider -q $select $*"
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
echo "vcan tier: booting $(basename "$kernel") under virtme-ng (software emulation)"
export PATH="$(dirname "$vng_bin"):$PATH"
# Through a pipe: the VM's console handling reopens its output, which truncates a log file
# that make's output is redirected to.
# The time limit is for a VM that hangs (ACCELGW_VCAN_VM_TIMEOUT seconds, 1800 by default).
timeout "${ACCELGW_VCAN_VM_TIMEOUT:-1800}" "$vng_bin" --disable-kvm --memory 2G --cpus 2 "${rw_dirs[@]}" --run "$kernel" --cwd "$root" -- \
    "$setup_vcan && cd $root && $pytest_cmd" </dev/null 2>&1 | cat
exit "${PIPESTATUS[0]}"
