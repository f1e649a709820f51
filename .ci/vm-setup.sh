#!/usr/bin/env bash
# Install what the SocketCAN test VM needs on a Debian host, then build it.
#
# Installs only user-space tools: qemu-system-x86 (without recommends) and
# can-utils (candump/cansend run inside the VM from the host's root).
# The guest kernel and busybox are NOT installed: tests/vm/build.sh fetches
# them with `apt-get download` and unpacks them into its cache folder.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)

need=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
command -v candump >/dev/null 2>&1 && command -v cansend >/dev/null 2>&1 || need+=(can-utils)

if [ "$(id -u)" = 0 ]; then
    # Fresh package lists: build.sh's apt-get download needs them too.
    apt-get update -q >/dev/null || echo "vm-setup: apt-get update failed; going on with the lists there are" >&2
    if [ ${#need[@]} -gt 0 ]; then
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null
    fi
elif [ ${#need[@]} -gt 0 ]; then
    echo "vm-setup: missing ${need[*]} and not root to install them" >&2
    exit 1
fi

bash tests/vm/build.sh
echo "vm-setup: done in $(( $(date +%s) - start )) s"
