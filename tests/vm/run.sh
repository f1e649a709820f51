#!/usr/bin/env bash
# Boot the test VM (QEMU, TCG) and run CMD inside it with a real vcan0.
#
# Usage: tests/vm/run.sh [--timeout SECS] [--log FILE] [--quiet] [--] CMD [ARG...]
#
# CMD runs as root in a chroot of the host's / (read-only 9p under a RAM
# overlay, so writes succeed but vanish), in the caller's working directory,
# with the caller's PATH, VIRTUAL_ENV, HOME, LANG, CI and HYDROTWIN_* variables,
# plus PYTHONDONTWRITEBYTECODE=1, HYDROTWIN_IN_VM=1 and TERM=dumb (the console
# is a serial line: no colours).
# The guest console (CMD's stdout+stderr) streams to stdout (unless --quiet)
# and is saved to FILE (default: console.log in a temp dir, kept and named at
# the end only when CMD failed).
# Exit code: CMD's; 124 on timeout; 125 if the VM died before CMD finished.
# Env: HYDROTWIN_VM_CACHE (artifacts, default <repo>/.cache/vm),
#      HYDROTWIN_VM_TIMEOUT (default 600), HYDROTWIN_VM_MEM (MiB, default 1024).
set -uo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
cache="${HYDROTWIN_VM_CACHE:-$repo/.cache/vm}"
timeout_s="${HYDROTWIN_VM_TIMEOUT:-600}"
mem="${HYDROTWIN_VM_MEM:-1024}"
log=""
quiet=0

die() { echo "vm run: $*" >&2; exit 125; }

while [ $# -gt 0 ]; do
    case "$1" in
        --timeout) timeout_s="${2:?--timeout needs seconds}"; shift 2 ;;
        --log) log="${2:?--log needs a file}"; shift 2 ;;
        --quiet) quiet=1; shift ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        --) shift; break ;;
        -*) die "unknown option '$1'" ;;
        *) break ;;
    esac
done
[ $# -gt 0 ] || die "no command given (usage: run.sh [--] CMD...)"

qemu="$(command -v qemu-system-x86_64)" || die "qemu-system-x86_64 not found (apt-get install qemu-system-x86)"
[ -s "$cache/vmlinux" ] && [ -s "$cache/initramfs.cpio" ] \
    || die "VM artifacts missing in $cache (run tests/vm/build.sh)"

xfer="$(mktemp -d "${TMPDIR:-/tmp}/hydrotwin-vm.XXXXXX")" || die "mktemp failed"
chmod 755 "$xfer"
[ -n "$log" ] || log="$xfer/console.log"
: >"$log" || die "cannot write log $log"

# The command script, run by the guest's /bin/bash inside the chroot.
{
    echo '#!/bin/bash'
    for v in PATH HOME LANG LC_ALL VIRTUAL_ENV PYTHONPATH CI PYTEST_ADDOPTS \
             $(compgen -e | grep -E '^(HYDROTWIN_|PYENV_)' | grep -vx 'HYDROTWIN_VM' || true); do
        [ -n "${!v+x}" ] && printf 'export %s=%q\n' "$v" "${!v}"
    done
    echo 'export PYTHONDONTWRITEBYTECODE=1 HYDROTWIN_IN_VM=1 TMPDIR=/tmp TERM=dumb'
    printf 'cd %q || exit 126\n' "$PWD"
    printf '%q ' "$@"; echo
} >"$xfer/cmd.sh"
# An empty tmpfs on /tmp, unless the caller works under /tmp (it would hide the cwd).
case "$PWD/" in /tmp/*) ;; *) : >"$xfer/tmpfs-tmp" ;; esac

qemu_args=(
    -accel tcg -M pc -cpu "${HYDROTWIN_VM_CPU:-max}" -smp 1 -m "$mem"
    -nodefaults -no-reboot -nographic -monitor none -nic none
    -kernel "$cache/vmlinux" -initrd "$cache/initramfs.cpio"
    -append "console=ttyS0 quiet loglevel=3 panic=-1 8250.nr_uarts=1 tsc=reliable no_timer_check"
    -serial "file:$log" -fw_cfg name=etc/sercon-port,string=0
    -virtfs "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap"
    -virtfs "local,path=$xfer,mount_tag=xfer,security_model=none"
)

start=$(date +%s.%N)
timeout -k 5 "$timeout_s" "$qemu" "${qemu_args[@]}" </dev/null >"$xfer/qemu.out" 2>&1 &
qpid=$!
trap 'kill -TERM "$qpid" 2>/dev/null' INT TERM   # timeout(1) passes it on to qemu
if [ "$quiet" = 0 ]; then
    tail -n +1 --pid="$qpid" -f "$log" 2>/dev/null | tr -d '\r' &
    tpid=$!
fi
wait "$qpid"
qrc=$?
[ "$quiet" = 0 ] && wait "$tpid" 2>/dev/null
elapsed=$(awk -v s="$start" -v e="$(date +%s.%N)" 'BEGIN{printf "%.1f", e-s}')

if [ -s "$xfer/rc" ]; then
    rc="$(cat "$xfer/rc")"
    echo "vm run: command exited $rc after ${elapsed}s$( [ "$rc" = 0 ] && [ "${log#"$xfer"/}" != "$log" ] || echo " (console: $log)")" >&2
elif [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
    rc=124
    echo "vm run: timed out after ${timeout_s}s (console: $log)" >&2
else
    rc=125
    echo "vm run: VM stopped (qemu exit $qrc) before the command finished after ${elapsed}s (console: $log)" >&2
    [ -s "$xfer/qemu.out" ] && grep -v "sercon-port" "$xfer/qemu.out" | sed "s/^/qemu: /" >&2
fi
# Keep the temp dir only when it holds the log of a failed run.
case "$log" in
    "$xfer"/*) if [ "$rc" = 0 ]; then rm -rf "$xfer"; else rm -f "$xfer/cmd.sh" "$xfer/rc" "$xfer/tmpfs-tmp"; fi ;;
    *) rm -rf "$xfer" ;;
esac
exit "$rc"
