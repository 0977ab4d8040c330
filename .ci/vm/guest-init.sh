#!/bin/sh
# /init of the VM's initrd (busybox sh, PID 1). Built into the initrd by lib.sh.
#
# It mounts the host's root read-only (9p tag "hostroot") at /newroot and the project folder
# read-write (tag "project") at the same path inside it, loads the modules listed in
# /modules/order (virtio, 9p, CAN, vcan: insmod in dependency order, worked out on the host by
# modprobe --show-depends), creates vcan0, runs RUN/cmd.sh with the host's bash inside a chroot
# of the host's root, writes its exit code to RUN/rc and powers off.
# The kernel command line carries rac_project=PATH and rac_run=NAME (RUN = PATH/.ci/vm/cache/NAME).
# Anything that goes wrong before the command ran powers off without writing RUN/rc; the host
# reports that as a boot failure.

/bin/busybox --install -s /bin
export PATH=/bin

die() {
    echo "rac-vm: FATAL: $*"
    sync
    poweroff -f
}

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1

project=
run=
read -r cmdline </proc/cmdline
for arg in $cmdline; do
    case "$arg" in
        rac_project=*) project=${arg#rac_project=} ;;
        rac_run=*) run=${arg#rac_run=} ;;
    esac
done
if [ -z "$project" ] || [ -z "$run" ]; then
    die "rac_project= or rac_run= missing on the kernel command line"
fi

# Modules: plain insmod in the order the host computed (modprobe needs /lib/modules, which the
# host root does not have; and module autoload does not work under the chroot).
while read -r ko; do
    insmod "/modules/$ko" || die "insmod $ko failed"
done < /modules/order

# The host root is read-only, so it may cache everything (cache=loose); the project is written
# by the guest (the exit code, __pycache__) and by the host, so only mmap-ed files (Python's
# extension modules) are cached there.
opts=trans=virtio,version=9p2000.L,msize=512000
mkdir -p /newroot
mount -t 9p -o "$opts,ro,cache=loose" hostroot /newroot || die "mounting the host root failed"
mount -t proc proc /newroot/proc
mount -t sysfs sysfs /newroot/sys
mount -t devtmpfs devtmpfs /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t tmpfs tmpfs /newroot/dev/shm
mount -t tmpfs tmpfs /newroot/tmp
mount -t tmpfs tmpfs /newroot/run
# the project last: a clone under /tmp or /run would be hidden by the tmpfs mounted there
mkdir -p "/newroot$project" 2>/dev/null
mount -t 9p -o "$opts,rw,cache=mmap" project "/newroot$project" || die "mounting $project failed"

ip link set up dev lo
ip link add dev vcan0 type vcan || die "ip link add vcan0 failed"
ip link set up dev vcan0 || die "ip link set up vcan0 failed"

rundir="$project/.ci/vm/cache/$run"
[ -f "/newroot$rundir/cmd.sh" ] || die "$rundir/cmd.sh not found"
echo "rac-vm: kernel $(uname -r), $(nproc) CPUs, clocksource $(cat /sys/devices/system/clocksource/clocksource0/current_clocksource), vcan0 up"
echo "rac-vm: command start"
chroot /newroot /bin/bash "$rundir/cmd.sh"
rc=$?
echo "rac-vm: command end rc=$rc"
echo "$rc" > "/newroot$rundir/rc"
sync
umount "/newroot$project" 2>/dev/null
poweroff -f
