#!/usr/bin/env bash
# Install the Debian packages the SocketCAN VM harness needs (tests/vm/).
# Idempotent: packages already present are left alone and apt is not touched.
#   qemu-system-x86   the VM (TCG, no KVM needed)
#   linux-image-amd64 a Debian kernel with vcan/can/can-raw modules
#   busybox-static    the guest initramfs userland
#   can-utils         candump/cansend/canplayer on host and (via the root share) guest
#   systemd           PID 1 for the systemd scenarios (usually present already)
#   qemu-user-static  an arm64 Python under user-mode emulation (the aarch64 bundle test)
#   debootstrap       fetches that arm64 Debian (python3-minimal) into the VM cache
set -euo pipefail

packages=(qemu-system-x86 linux-image-amd64 busybox-static can-utils systemd qemu-user-static
    debootstrap)

missing=()
for p in "${packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
        missing+=("$p")
    fi
done

if [ "${#missing[@]}" -eq 0 ]; then
    echo "vm deps: all present (${packages[*]})"
    exit 0
fi

echo "vm deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then
    sudo_cmd=(sudo)
fi
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "vm deps: done"
