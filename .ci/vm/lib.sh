# shellcheck shell=bash disable=SC2034  # (sets VM_* for the scripts that source it)
# Shared by run-in-vm.sh and vcan-stage.sh (sourced, not run): get the VM's pieces and boot it.
#
#   vm_install    apt: qemu-system-x86, busybox-static, kmod (only what is missing)
#   vm_kernel     the current Debian kernel linux-image-amd64 points to: apt-get download,
#                 dpkg-deb -x, depmod -b; keeps vmlinuz and the few modules the VM loads
#   vm_initrd     busybox + those modules + guest-init.sh as /init, a newc cpio
#   vm_boot CMD   boots qemu (software emulation, no network), runs CMD in the project folder
#                 inside the guest, sets VM_RC to CMD's exit code
#
# The vm_install, vm_kernel and vm_initrd functions return 1 with VM_REASON set when the
# infrastructure cannot be had (the caller decides whether that is a skip). Each sets
# VM_T_<phase> to its wall time in seconds. Every command that can wait on the outside world
# runs under `timeout`.

VM_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)
PROJECT=$(cd "$VM_DIR/../.." && pwd -P)
CACHE="$VM_DIR/cache"                     # git-ignored
VM_TIMEOUT=${RAC_VM_TIMEOUT:-900}         # hard limit on one qemu run, seconds
VM_MEM=${RAC_VM_MEM:-1G}
VM_SMP=${RAC_VM_SMP:-2}
# What the guest loads, in this order (with their dependencies first).
VM_MODULES=(virtio_pci 9pnet_virtio 9p can can_raw can_bcm vcan)
VM_CONSOLE_LOG=${VM_CONSOLE_LOG:-}        # if set, vm_boot copies the guest's console there
VM_REASON=
VM_RC=
VM_T_APT=0 VM_T_KERNEL=0 VM_T_INITRD=0 VM_T_BOOT=0 VM_T_CMD=0 VM_T_QEMU=0

vm_log() { echo "[vm] $*"; }

# Seconds since $1 (an $EPOCHREALTIME), one decimal.
vm_since() { awk -v a="$1" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }'; }

vm_have_tools() {
    command -v qemu-system-x86_64 >/dev/null && command -v depmod >/dev/null &&
        command -v modprobe >/dev/null && command -v dpkg-deb >/dev/null &&
        [ -x /bin/busybox ] && file_is_static /bin/busybox
}

# busybox-static's /bin/busybox runs inside the initrd without any library.
file_is_static() { ! LC_ALL=C ldd "$1" >/dev/null 2>&1; }

vm_install() {
    local t0=$EPOCHREALTIME
    export DEBIAN_FRONTEND=noninteractive
    if [ "$(id -u)" -ne 0 ]; then  # no apt-get install without root: use what is there
        vm_have_tools && return 0
        VM_REASON="not root, and qemu-system-x86_64, busybox-static or kmod is not installed"
        return 1
    fi
    # The package lists are needed to find the current kernel too, so refresh them every time
    # (about 2 s). A failure is not fatal yet: what is installed and cached may be enough.
    if ! timeout 120 apt-get update -q >"$CACHE/apt-update.log" 2>&1; then
        vm_log "apt-get update failed (see $CACHE/apt-update.log); going on with what is there"
    fi
    if ! vm_have_tools; then
        vm_log "apt-get install qemu-system-x86 busybox-static kmod"
        if ! timeout 240 apt-get install -y -q --no-install-recommends -o DPkg::Lock::Timeout=60 \
                qemu-system-x86 busybox-static kmod >"$CACHE/apt-install.log" 2>&1; then
            tail -n 5 "$CACHE/apt-install.log"
            VM_REASON="apt-get install qemu-system-x86 busybox-static kmod failed"
            VM_T_APT=$(vm_since "$t0")
            return 1
        fi
    fi
    VM_T_APT=$(vm_since "$t0")
    if ! vm_have_tools; then
        VM_REASON="qemu-system-x86_64, depmod, modprobe, dpkg-deb or a static /bin/busybox missing after apt"
        return 1
    fi
    vm_log "packages ready ($(qemu-system-x86_64 --version | head -n 1)) in ${VM_T_APT} s"
}

# Sets VM_KVER and VM_KDIR (holding vmlinuz, modules/*.ko and modules/order).
vm_kernel() {
    local t0=$EPOCHREALTIME pkg tmp ko
    # linux-image-amd64 is a metapackage: its dependency names the real one, whose version
    # moves with security updates.
    pkg=$(apt-cache depends linux-image-amd64 2>/dev/null |
        awk '$1 == "Depends:" && $2 ~ /^linux-image-[0-9]/ { print $2; exit }') || pkg=
    if [ -z "$pkg" ]; then
        # No package lists: fall back on a kernel cached by an earlier run, if any.
        VM_KDIR=$(find "$CACHE" -maxdepth 1 -name 'kernel-*' -type d 2>/dev/null | sort -V | tail -n 1)
        if [ -z "$VM_KDIR" ] || [ ! -f "$VM_KDIR/ok" ]; then
            VM_REASON="cannot find which kernel linux-image-amd64 points to (apt-cache depends)"
            return 1
        fi
        VM_KVER=${VM_KDIR##*/kernel-}
        vm_log "no package lists: using the cached kernel $VM_KVER"
        VM_T_KERNEL=$(vm_since "$t0")
        return 0
    fi
    VM_KVER=${pkg#linux-image-}
    VM_KDIR="$CACHE/kernel-$VM_KVER"
    if [ -f "$VM_KDIR/ok" ]; then
        vm_log "kernel $VM_KVER cached in $VM_KDIR"
        VM_T_KERNEL=$(vm_since "$t0")
        return 0
    fi
    rm -rf "$VM_KDIR"
    tmp=$(mktemp -d "$CACHE/dl.XXXXXX")
    vm_log "apt-get download $pkg"
    # As root into a folder _apt cannot write: tell apt not to drop to _apt for it.
    if ! (cd "$tmp" && timeout 300 apt-get download -q -o APT::Sandbox::User=root "$pkg") \
            >"$CACHE/apt-download.log" 2>&1; then
        tail -n 5 "$CACHE/apt-download.log"
        rm -rf "$tmp"
        VM_REASON="apt-get download $pkg failed"
        return 1
    fi
    # The whole package is about 400 MiB unpacked; only vmlinuz and ~15 modules are kept.
    if ! dpkg-deb -x "$tmp"/*.deb "$tmp/root" || ! depmod -b "$tmp/root" "$VM_KVER"; then
        rm -rf "$tmp"
        VM_REASON="unpacking $pkg failed"
        return 1
    fi
    mkdir -p "$VM_KDIR/modules"
    if ! cp "$tmp/root/boot/vmlinuz-$VM_KVER" "$VM_KDIR/vmlinuz"; then
        rm -rf "$tmp"
        VM_REASON="no boot/vmlinuz-$VM_KVER in $pkg"
        return 1
    fi
    : >"$VM_KDIR/modules/order"
    # "insmod /path/x.ko" lines, dependencies first; keep each module once, in first order.
    for ko in $(modprobe -a -d "$tmp/root" -S "$VM_KVER" --show-depends "${VM_MODULES[@]}" |
            awk '$1 == "insmod" { print $2 }' | awk '!seen[$0]++'); do
        cp "$ko" "$VM_KDIR/modules/"
        basename "$ko" >>"$VM_KDIR/modules/order"
    done
    rm -rf "$tmp"
    if [ "$(grep -c . "$VM_KDIR/modules/order")" -lt "${#VM_MODULES[@]}" ]; then
        VM_REASON="modprobe --show-depends did not resolve ${VM_MODULES[*]} in $pkg"
        return 1
    fi
    touch "$VM_KDIR/ok"
    # Kernels replaced by a newer linux-image-amd64 are of no further use.
    find "$CACHE" -maxdepth 1 \( -name 'kernel-*' -o -name 'initrd-*' \) \
        ! -name "kernel-$VM_KVER" ! -name "initrd-$VM_KVER.cpio" -exec rm -rf {} +
    VM_T_KERNEL=$(vm_since "$t0")
    vm_log "kernel $VM_KVER: vmlinuz + $(grep -c . "$VM_KDIR/modules/order") modules in ${VM_T_KERNEL} s"
}

# Sets VM_INITRD. Rebuilt every time (well under a second), so guest-init.sh edits take effect.
vm_initrd() {
    local t0=$EPOCHREALTIME dir
    dir=$(mktemp -d "$CACHE/initrd.XXXXXX")
    VM_INITRD="$CACHE/initrd-$VM_KVER.cpio"
    # (Callers run this under `if`, where set -e does not act: every step is checked.)
    if ! mkdir -p "$dir"/{bin,dev,proc,sys,newroot,modules} ||
            ! cp /bin/busybox "$dir/bin/busybox" || ! ln -s busybox "$dir/bin/sh" ||
            ! cp "$VM_KDIR"/modules/* "$dir/modules/" ||
            ! install -m 0755 "$VM_DIR/guest-init.sh" "$dir/init" ||
            ! (cd "$dir" && find . | busybox cpio -o -H newc -R 0:0 >"$VM_INITRD.tmp" 2>/dev/null); then
        rm -rf "$dir"
        VM_REASON="building the initrd failed"
        return 1
    fi
    mv "$VM_INITRD.tmp" "$VM_INITRD"
    rm -rf "$dir"
    VM_T_INITRD=$(vm_since "$t0")
    vm_log "initrd $(du -h "$VM_INITRD" | cut -f1) in ${VM_T_INITRD} s"
}

# One setup at a time (two runs must not unpack into the same cache); the VMs themselves may
# run side by side.
vm_setup() {
    local rc=0
    mkdir -p "$CACHE" || { VM_REASON="cannot create $CACHE"; return 1; }
    exec 9>"$CACHE/setup.lock"
    flock -w 900 9 || { VM_REASON="another setup holds $CACHE/setup.lock"; return 1; }
    vm_install && vm_kernel && vm_initrd || rc=1
    exec 9>&-
    return "$rc"
}

# vm_boot CMD [ARG...]: run CMD in $PROJECT inside the guest, with this shell's PATH and HOME.
# Sets VM_RC: CMD's exit code; 124 if qemu hit the timeout; 125 if the guest never reported an
# exit code (it did not boot, or died). Sets VM_T_BOOT (qemu start to CMD start), VM_T_CMD and
# VM_T_QEMU (the whole qemu run).
vm_boot() {
    local run rundir t0 t_start="" t_end="" line qrc
    case "$PROJECT" in
        *[[:space:],]*) vm_log "the project path '$PROJECT' has a space or comma: qemu's -fsdev cannot take it"
                        VM_RC=125; return 0 ;;
    esac
    rundir=$(mktemp -d "$CACHE/run.XXXXXX")
    run=${rundir##*/}
    {
        echo "# written by .ci/vm/lib.sh, run by the guest's /init with the host's bash"
        printf 'export PATH=%q HOME=%q LANG=C.UTF-8 TERM=dumb\n' "$PATH" "$HOME"
        printf 'cd %q || exit 126\n' "$PROJECT"
        printf '%q ' "$@"
        echo
    } >"$rundir/cmd.sh"
    vm_log "booting: qemu TCG, $VM_SMP CPUs, $VM_MEM, no network, timeout $VM_TIMEOUT s"
    t0=$EPOCHREALTIME
    set +e
    # The console is the serial port on stdio; stdin is /dev/null so that CI without a
    # terminal works. Lines are passed through as they come, the guest's markers timed.
    # Kernel: quiet console; panic=-1 + -no-reboot make a dead guest end qemu at once;
    # mitigations=off (a throwaway guest running only our tests; its syscalls and 9p file
    # accesses measured 10-20 % cheaper, noisily); the TSC as clock (with hpet, perf_counter()
    # costs 2.6 us).
    timeout --kill-after=10 "$VM_TIMEOUT" qemu-system-x86_64 \
        -accel tcg,thread=multi -cpu max -smp "$VM_SMP" -m "$VM_MEM" \
        -nodefaults -display none -monitor none -serial stdio -no-reboot -net none \
        -kernel "$VM_KDIR/vmlinuz" -initrd "$VM_INITRD" \
        -append "console=ttyS0 quiet loglevel=3 panic=-1 mitigations=off tsc=reliable clocksource=tsc rac_project=$PROJECT rac_run=$run" \
        -fsdev local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap \
        -device virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot \
        -fsdev "local,id=project,path=$PROJECT,security_model=none,multidevs=remap" \
        -device virtio-9p-pci,fsdev=project,mount_tag=project \
        </dev/null 2>&1 |
    while IFS= read -r line || [ -n "$line" ]; do
        line=${line%$'\r'}
        printf '%s\n' "$line"
        [ -z "$VM_CONSOLE_LOG" ] || printf '%s\n' "$line" >>"$VM_CONSOLE_LOG"
        case "$line" in
            *"rac-vm: command start"*) echo "$EPOCHREALTIME" >"$rundir/t_start" ;;
            *"rac-vm: command end"*) echo "$EPOCHREALTIME" >"$rundir/t_end" ;;
        esac
    done
    qrc=${PIPESTATUS[0]}
    set -e
    VM_T_QEMU=$(vm_since "$t0")
    [ -f "$rundir/t_start" ] && t_start=$(cat "$rundir/t_start")
    [ -f "$rundir/t_end" ] && t_end=$(cat "$rundir/t_end")
    if [ -n "$t_start" ]; then
        VM_T_BOOT=$(awk -v a="$t0" -v b="$t_start" 'BEGIN { printf "%.1f", b - a }')
        [ -n "$t_end" ] && VM_T_CMD=$(awk -v a="$t_start" -v b="$t_end" 'BEGIN { printf "%.1f", b - a }')
    fi
    if [ "$qrc" -eq 124 ] || [ "$qrc" -eq 137 ]; then
        vm_log "TIMEOUT: qemu killed after $VM_TIMEOUT s"
        VM_RC=124
    elif [ -f "$rundir/rc" ]; then
        VM_RC=$(cat "$rundir/rc")
    else
        vm_log "the guest ended without an exit code (qemu exit $qrc): it did not boot, or died"
        VM_RC=125
    fi
    rm -rf "$rundir"
    vm_log "qemu ${VM_T_QEMU} s (boot ${VM_T_BOOT} s, command ${VM_T_CMD} s), command exit $VM_RC"
}
