#!/usr/bin/env bash
# CI stage: tests/integration/test_vcan.py over real SocketCAN (vcan0) inside a VM.
#
#   .ci/vm/vcan-stage.sh          (as root; after `make test`, which creates .venv)
#
# This machine's kernel has no CAN, so the stage boots Debian's kernel under qemu (software
# emulation, no network) with this machine's root read-only and the project read-write, and
# runs the test there with RAC_REQUIRE_VCAN=1: a missing vcan0 fails instead of skipping.
# Policy:
#   - the VM's pieces cannot be had (apt-get, the kernel download, qemu missing, not root):
#     prints "SKIPPED: <reason>" and exits 0;
#   - the VM ran and the test failed, did not report "1 passed", did not boot, or hit the
#     timeout (RAC_VM_TIMEOUT, default 900 s, on qemu): exits non-zero.
# Prints the wall time of each phase and of the whole stage. See docs/ci.md.
set -euo pipefail
# shellcheck source=lib.sh source-path=SCRIPTDIR
source "$(dirname "$0")/lib.sh"

T0=$EPOCHREALTIME
TEST=tests/integration/test_vcan.py

banner() {
    echo "================================================================================"
    echo "vcan stage: $*"
    echo "================================================================================"
}
times_line() {
    echo "vcan stage wall time: $(vm_since "$T0") s (apt ${VM_T_APT} s, kernel ${VM_T_KERNEL} s," \
        "initrd ${VM_T_INITRD} s, boot ${VM_T_BOOT} s, test ${VM_T_CMD} s, qemu in all ${VM_T_QEMU} s)"
}

banner "$TEST over SocketCAN vcan0 in a qemu VM"
if [ ! -x "$PROJECT/.venv/bin/python" ]; then
    echo "vcan stage: $PROJECT/.venv/bin/python missing: run \`make test\` first"
    exit 2
fi
if ! vm_setup; then
    banner "SKIPPED: $VM_REASON"
    times_line
    exit 0
fi

mkdir -p "$CACHE"
VM_CONSOLE_LOG=$(mktemp "$CACHE/console.XXXXXX")
# -rA lists the outcome by test name; no .pytest_cache writes from the guest. Afterwards
# vcan0's frame counters show that the traffic really went through the guest kernel.
# shellcheck disable=SC2016  # expanded by the guest's bash
vm_boot bash -c '"$@"; rc=$?; ip -s link show dev vcan0 || true; exit $rc' vcan-stage \
    env RAC_REQUIRE_VCAN=1 .venv/bin/python -m pytest -q -rA -p no:cacheprovider "$TEST"
summary=$(grep -E '^[0-9]+ (passed|failed|skipped|error)' "$VM_CONSOLE_LOG" | tail -n 1 || true)
rm -f "$VM_CONSOLE_LOG"
if [ "$VM_RC" -eq 0 ] && [[ "$summary" =~ ^1\ passed\ in ]]; then
    banner "PASSED ($summary)"
    times_line
    exit 0
fi
case "$VM_RC" in
    0) why="pytest exited 0 but did not report '1 passed' (got '${summary:-nothing}')"; VM_RC=1 ;;
    124) why="the VM hit the ${VM_TIMEOUT} s timeout" ;;
    125) why="the VM did not boot or did not report an exit code" ;;
    *) why="pytest exited $VM_RC (${summary:-no summary line})" ;;
esac
banner "FAILED: $why"
times_line
exit "$VM_RC"
