#!/usr/bin/env bash
# Installs the system packages opdsynth needs for headless Vulkan rendering on the CPU:
# Mesa's lavapipe >= 24.3 (SAPIEN 3 needs VK_KHR_external_semaphore_fd), libvulkan1, vulkan-tools.
# Debian 12 (bookworm) ships Mesa 22.3, so lavapipe comes from bookworm-backports there;
# Debian 13 (trixie) and newer ship a new enough Mesa. Idempotent: does nothing when all is in place.
set -euo pipefail

need_root() { if [ "$(id -u)" -ne 0 ]; then echo "sudo"; fi; }
SUDO=$(need_root)

mesa_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/[-+~].*//'; }
version_ge() { [ "$(printf '%s\n%s\n' "$2" "$1" | sort -V | head -n1)" = "$2" ]; }

if ! command -v apt-get >/dev/null 2>&1; then
  echo "setup_system: no apt-get here; install Mesa lavapipe >= 24.3 (or an NVIDIA driver) and libvulkan1 by hand." >&2
  exit 0
fi

have=$(mesa_version || true)
# Debian's chromium drives the review page's browser test (through Playwright, never a downloaded browser).
extras=""
command -v chromium >/dev/null 2>&1 || extras="chromium"
if [ -n "$have" ] && version_ge "$have" 24.3 && dpkg -s libvulkan1 >/dev/null 2>&1 && command -v vulkaninfo >/dev/null 2>&1 \
   && [ -z "$extras" ]; then
  echo "setup_system: mesa-vulkan-drivers $have, libvulkan1, vulkan-tools and chromium already installed"
  exit 0
fi

. /etc/os-release
codename=${VERSION_CODENAME:-}
echo "setup_system: Debian ${VERSION_ID:-?} ($codename), mesa-vulkan-drivers ${have:-absent}"
export DEBIAN_FRONTEND=noninteractive
if [ "$codename" = "bookworm" ]; then
  src=/etc/apt/sources.list.d/opdsynth-bookworm-backports.sources
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' | $SUDO tee "$src" >/dev/null
  fi
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 vulkan-tools
else
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1 vulkan-tools
fi
if [ -n "$extras" ]; then
  $SUDO apt-get install -y -qq $extras
fi
have=$(mesa_version)
if ! version_ge "$have" 24.3; then
  echo "setup_system: mesa-vulkan-drivers $have is older than 24.3: SAPIEN cannot render on the CPU with it" >&2
  exit 1
fi
echo "setup_system: mesa-vulkan-drivers $have installed"
