#!/usr/bin/env bash
# Build the QEMU VM artifacts that give the tests a real SocketCAN vcan0.
#
# Idempotent: downloads Debian's linux-image-amd64 and busybox-static with
# `apt-get download` (never installs them), extracts an uncompressed vmlinux
# (QEMU boots it through its PVH entry point) and builds a busybox initramfs
# holding the init script and the kernel modules for 9p, overlay and CAN.
#
# Usage: tests/vm/build.sh [--refresh]
#   --refresh   forget the cached .debs and download the current ones.
# Cache: $HYDROTWIN_VM_CACHE (default <repo>/.cache/vm).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
cache="${HYDROTWIN_VM_CACHE:-$repo/.cache/vm}"

die() { echo "vm build: $*" >&2; exit 1; }

refresh=0
for a in "$@"; do
    case "$a" in
        --refresh) refresh=1 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        *) die "unknown argument '$a' (only --refresh)" ;;
    esac
done

# Modules the guest needs; their dependencies are resolved from .modinfo.
WANTED_MODULES="virtio_pci 9pnet_virtio 9p overlay can can_raw can_bcm can_dev vcan"

for tool in apt-get apt-cache dpkg-deb xz tar grep tr sha256sum; do
    command -v "$tool" >/dev/null 2>&1 || die "'$tool' not found (need a Debian host)"
done

mkdir -p "$cache/debs"
debs="$cache/debs"
[ "$refresh" = 1 ] && rm -f "$debs"/*.deb

# --- 1. downloads ----------------------------------------------------------
fetch() {  # fetch PKG GLOB: make sure one .deb matching GLOB is in $debs
    local pkg="$1" glob="$2"
    if ! compgen -G "$debs/$glob" >/dev/null; then
        (cd "$debs" && apt-get download -q "$pkg" >/dev/null 2>"$cache/apt.err") \
            || die "apt-get download $pkg failed ($(tail -n1 "$cache/apt.err")); run 'apt-get update' first?"
    fi
}

if ! compgen -G "$debs/linux-image-[0-9]*.deb" >/dev/null; then
    # linux-image-amd64 is a meta package: download the image it depends on.
    kpkg="$(apt-cache depends --no-recommends linux-image-amd64 2>/dev/null \
            | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')"
    [ -n "$kpkg" ] || die "cannot resolve linux-image-amd64 (run 'apt-get update' first)"
    fetch "$kpkg" "linux-image-[0-9]*.deb"
fi
fetch busybox-static "busybox-static_*.deb"

kdeb="$(ls "$debs"/linux-image-[0-9]*.deb | sort -V | tail -n1)"
bdeb="$(ls "$debs"/busybox-static_*.deb | sort -V | tail -n1)"

# --- 2. up to date? --------------------------------------------------------
stamp_want="$( { sha256sum "$here/init" "$0"; basename "$kdeb"; basename "$bdeb"; echo "$WANTED_MODULES"; } | sha256sum | cut -d' ' -f1)"
if [ -s "$cache/vmlinux" ] && [ -s "$cache/initramfs.cpio" ] \
   && [ "$(cat "$cache/stamp" 2>/dev/null)" = "$stamp_want" ]; then
    echo "vm build: up to date"
    echo "kernel:    $cache/vmlinux"
    echo "initramfs: $cache/initramfs.cpio"
    exit 0
fi

# --- 3. extract ------------------------------------------------------------
work="$(mktemp -d "$cache/work.XXXXXX")"
trap 'rm -rf "$work"' EXIT
dpkg-deb -x "$kdeb" "$work/k" || die "cannot extract $(basename "$kdeb")"
dpkg-deb -x "$bdeb" "$work/bb" || die "cannot extract $(basename "$bdeb")"

vmlinuz="$(ls "$work"/k/boot/vmlinuz-* 2>/dev/null | head -n1)"
[ -n "$vmlinuz" ] || die "no /boot/vmlinuz-* in $(basename "$kdeb")"
kver="${vmlinuz##*/vmlinuz-}"
moddir="$work/k/lib/modules/$kver"
[ -d "$moddir" ] || die "no lib/modules/$kver in $(basename "$kdeb")"

# vmlinuz = bzImage setup + xz-compressed vmlinux (+ trailing data): find the
# xz magic (fd 37 7a 58 5a 00), decompress from each candidate until an ELF appears.
found=0
for off in $(LC_ALL=C grep -obUaP '\xfd7zXZ\x00' "$vmlinuz" | cut -d: -f1); do
    tail -c +"$((off + 1))" "$vmlinuz" | xz -dc 2>/dev/null >"$work/vmlinux" || true
    if [ "$(head -c 4 "$work/vmlinux" | od -An -tx1 | tr -d ' \n')" = 7f454c46 ]; then
        found=1; break
    fi
done
[ "$found" = 1 ] || die "no xz-compressed ELF vmlinux inside $(basename "$vmlinuz")"

# --- 4. modules in dependency order -----------------------------------------
declare -A modpath=()
while IFS= read -r f; do
    b="${f##*/}"; b="${b%%.ko*}"; modpath["${b//-/_}"]="$f"
done < <(find "$moddir/kernel" -name '*.ko' -o -name '*.ko.xz' -o -name '*.ko.zst' -o -name '*.ko.gz')

mkdir -p "$work/root/bin" "$work/root/lib/modules"
decompress_mod() {  # decompress_mod SRC DEST.ko
    case "$1" in
        *.ko) cp "$1" "$2" ;;
        *.ko.xz) xz -dc "$1" >"$2" ;;
        *.ko.gz) gzip -dc "$1" >"$2" ;;
        *.ko.zst) command -v zstd >/dev/null || die "zstd needed for $1"; zstd -qdc "$1" >"$2" ;;
    esac
}
declare -A state=()
order=()
visit() {  # depth-first: dependencies before dependants
    local m="${1//-/_}" dep deps
    [ "${state[$m]:-}" = done ] && return 0
    [ "${state[$m]:-}" = busy ] && die "module dependency cycle at $m"
    [ -n "${modpath[$m]:-}" ] || die "module $m not found in $(basename "$kdeb")"
    state[$m]=busy
    decompress_mod "${modpath[$m]}" "$work/root/lib/modules/$m.ko"
    deps="$(tr '\0' '\n' <"$work/root/lib/modules/$m.ko" | grep -a -m1 '^depends=' | cut -d= -f2- || true)"
    for dep in ${deps//,/ }; do visit "$dep"; done
    state[$m]=done
    order+=("$m")
}
for m in $WANTED_MODULES; do visit "$m"; done
printf '%s\n' "${order[@]}" >"$work/root/lib/modules/order"

# --- 5. initramfs ------------------------------------------------------------
cp "$work/bb/bin/busybox" "$work/root/bin/busybox"
cp "$here/init" "$work/root/init"
chmod 755 "$work/root/init" "$work/root/bin/busybox"
mkdir -p "$work/root/proc" "$work/root/sys" "$work/root/dev" "$work/root/lower" \
         "$work/root/rw" "$work/root/newroot" "$work/root/xfer"
(cd "$work/root" && find . | "$work/bb/bin/busybox" cpio -o -H newc 2>/dev/null) \
    >"$work/initramfs.cpio" || die "cpio failed"

mv -f "$work/vmlinux" "$cache/vmlinux"
mv -f "$work/initramfs.cpio" "$cache/initramfs.cpio"
echo "$kver" >"$cache/kernel-version"
echo "$stamp_want" >"$cache/stamp"

echo "vm build: kernel $kver, modules: ${order[*]}"
echo "kernel:    $cache/vmlinux"
echo "initramfs: $cache/initramfs.cpio"
