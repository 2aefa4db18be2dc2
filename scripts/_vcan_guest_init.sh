#!/bin/bash
# PID 1 of the User-Mode Linux guest started by scripts/vcan-guest. Not meant to be run by hand.
#
# scripts/vcan-guest copies this file into a fresh per-run folder on the host file system
# (RUN below) next to two files it writes there:
#   guest.conf  settings of this run (bash): modules_dir, guest_cwd, guest_cmd (array),
#               host_stdout_is_tty, guest_umask, guest_hostname
#   env         the caller's exported environment, as `export NAME=value` lines
# The guest's root file system is the host's "/" (hostfs), so every host path, including RUN,
# the cache holding the CAN modules and the caller's checkout, is visible at the same path.
#
# What it does: mounts the pseudo file systems, loads the CAN modules, creates vcan0 and vcan1
# (mtu 72 = CAN FD), runs the command in the caller's working directory with the caller's
# environment, writes the command's exit status to RUN/status, and powers the guest off.
# A failure before the command starts is written to RUN/error instead. PID 1 must never exit
# (the kernel would panic), so this script does not use `set -e`: every step is checked.

export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export HOME=/root
RUN=${0%/*}

# Powers the guest off. The kernel's own last words ("reboot: Power down") are silenced by
# dropping the console log level first. Several fallbacks, because PID 1 returning is a panic.
power_off() {
    sync
    echo 0 >/proc/sys/kernel/printk 2>/dev/null
    poweroff -f >/dev/null 2>&1
    halt -f -p >/dev/null 2>&1
    # LINUX_REBOOT_CMD_POWER_OFF through libc's reboot(2) wrapper.
    python3 -c 'import ctypes; ctypes.CDLL(None).reboot(0x4321FEDC)' >/dev/null 2>&1
    echo o >/proc/sysrq-trigger 2>/dev/null
    sleep 5
    exit 1
}

# Reports a setup failure to the caller (console and RUN/error) and powers off.
setup_failed() {
    echo "vcan-guest: guest setup failed: $*" >&2
    printf '%s\n' "$*" >"$RUN/error"
    power_off
}

mount -t proc proc /proc || setup_failed "cannot mount /proc"
mount -t sysfs sysfs /sys || setup_failed "cannot mount /sys"

# Settings of this run, written by scripts/vcan-guest (defaults first, in case one is missing).
modules_dir="" guest_cwd=/ guest_cmd=(true) host_stdout_is_tty=0 guest_umask=022 guest_hostname=""
source "$RUN/guest.conf" || setup_failed "cannot read $RUN/guest.conf"
[ -d "$modules_dir" ] || setup_failed "no modules folder '$modules_dir'"

# The console is a tty in the guest. When the host side reads it through a pipe (always, see
# scripts/vcan-guest), newline translation must be off or every line would end in "\r\n".
stty -onlcr 2>/dev/null

# CAN modules, in dependency order: vcan needs can-dev; can-raw and can-bcm need can.
# Loaded before /run gets its tmpfs, in case the cache lives below /run on the host.
for module in net/can/can.ko drivers/net/can/dev/can-dev.ko net/can/can-raw.ko \
    net/can/can-bcm.ko drivers/net/can/vcan.ko; do
    insmod "$modules_dir/kernel/$module" || setup_failed "insmod $modules_dir/kernel/$module failed"
done
# The CAN gateway (cangw) is handy for routing vcan0 <-> vcan1 but not needed: best effort.
insmod "$modules_dir/kernel/net/can/can-gw.ko" 2>/dev/null

# The kernel mounted devtmpfs on /dev already; add what a normal system has on top of it.
mkdir -p /dev/shm /dev/pts
mount -t tmpfs -o mode=1777 tmpfs /dev/shm || setup_failed "cannot mount /dev/shm"
mount -t devpts -o gid=5,mode=620,ptmxmode=666 devpts /dev/pts 2>/dev/null
ln -sfn /proc/self/fd /dev/fd
ln -sfn /proc/self/fd/0 /dev/stdin
ln -sfn /proc/self/fd/1 /dev/stdout
ln -sfn /proc/self/fd/2 /dev/stderr
# A private /run, so nothing in the guest writes into the host's runtime state.
mount -t tmpfs -o mode=755 tmpfs /run || setup_failed "cannot mount /run"
mkdir -p /run/lock

ip link set lo up || setup_failed "cannot bring lo up"
for dev in vcan0 vcan1; do
    ip link add dev "$dev" type vcan || setup_failed "cannot create $dev"
    ip link set dev "$dev" mtu 72 up || setup_failed "cannot set $dev to mtu 72 and up"
done

[ -n "${guest_hostname:-}" ] && echo "$guest_hostname" >/proc/sys/kernel/hostname 2>/dev/null

# The command, in a subshell so that the caller's environment (PATH included) cannot change how
# this script finishes. stdin is /dev/null: the guest console has no input. stderr goes to the
# console like stdout, so the caller sees errors on its stdout, in order. When the caller's
# stdout is not a terminal, the command's stdout is a pipe too, so that isatty() answers as it
# would on the host (no colour codes in log files).
(
    source "$RUN/env"
    # The private /run hides the host's runtime folder; give the command an empty one.
    [ -n "${XDG_RUNTIME_DIR:-}" ] && mkdir -p "$XDG_RUNTIME_DIR" 2>/dev/null && chmod 700 "$XDG_RUNTIME_DIR"
    umask "$guest_umask"
    cd -- "$guest_cwd" || { echo "vcan-guest: cannot enter $guest_cwd in the guest" >&2; exit 125; }
    # Report a missing command in the caller's terms rather than as a line of this script.
    command -v -- "${guest_cmd[0]}" >/dev/null ||
        { echo "vcan-guest: ${guest_cmd[0]}: command not found" >&2; exit 127; }
    if [ "$host_stdout_is_tty" = 1 ]; then
        exec "${guest_cmd[@]}" </dev/null 2>&1
    else
        "${guest_cmd[@]}" </dev/null 2>&1 | cat
        exit "${PIPESTATUS[0]}"
    fi
)
status=$?

# Files the command wrote may still sit in the guest's page cache: flush them to the host
# before reporting, then write the status atomically (the host only reads a complete file).
sync
echo "$status" >"$RUN/status.tmp" && mv -f "$RUN/status.tmp" "$RUN/status"
power_off
