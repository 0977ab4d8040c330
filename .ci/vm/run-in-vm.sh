#!/usr/bin/env bash
# Run a command inside a software-emulated VM whose kernel has SocketCAN, with vcan0 up.
#
#   .ci/vm/run-in-vm.sh CMD [ARG...]      e.g. .ci/vm/run-in-vm.sh ip -details link show vcan0
#
# The guest sees this machine's root read-only and the project folder read-write at the same
# path, runs CMD there as root with this shell's PATH and HOME (use `env VAR=value CMD` for
# more), and exits with CMD's exit code. Other exit codes: 124 the VM hit RAC_VM_TIMEOUT
# (default 900 s); 125 the guest never reported one (did not boot), or the VM's pieces could
# not be had (apt, the kernel download; the message says which). Needs root (apt-get) the
# first time; the kernel and modules are cached in .ci/vm/cache/.
set -euo pipefail
# shellcheck source=lib.sh source-path=SCRIPTDIR
source "$(dirname "$0")/lib.sh"

if [ "$#" -eq 0 ]; then
    sed -n '2,11p' "$0"
    exit 2
fi
if ! vm_setup; then
    echo "[vm] cannot run the VM: $VM_REASON"
    exit 125
fi
vm_boot "$@"
exit "$VM_RC"
