#!/usr/bin/env bash
# System packages for headless simulation on CPU:
#   - EGL/OSMesa for MuJoCo (Meta-World, robosuite, Gymnasium-Robotics) offscreen rendering;
#   - the Vulkan loader plus a recent Mesa lavapipe (software Vulkan) for ManiSkill3/SAPIEN, which
#     needs Vulkan even for state-only simulation and cannot use Debian 12's lavapipe (Mesa 22.3);
#   - chromium, the headless browser the tests render report.html in (tests/test_report.py).
# The newer lavapipe is unpacked into .deps/mesa (no system-wide change); envs/maniskill.py points
# VK_ICD_FILENAMES and LD_LIBRARY_PATH at it.
# Idempotent: re-running skips what is there; an edit of this script (a new package) runs it again.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
deps="$root/.deps"
stamp="$deps/system.stamp"
[ "$stamp" -nt "$0" ] && { echo "system packages: already installed ($stamp)"; exit 0; }

sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"

apt_pkgs=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 libosmesa6 libglu1-mesa
          libvulkan1 libllvm15 libxcb-randr0 libx11-xcb1 libxcb-dri3-0 libxcb-present0 libxcb-xfixes0
          libxcb-sync1 libxcb-shm0 libxshmfence1 libwayland-client0 libsensors5 libelf1 libexpat1
          libzstd1 libx11-6 libxext6 libxrender1 libglib2.0-0 patchelf ffmpeg chromium)
missing=()
for p in "${apt_pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "apt: installing ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# Recent lavapipe from the distribution's backports suite, fetched with a private apt state so the
# system's sources stay untouched. The mirror is the one the system already uses.
mesa="$deps/mesa"
if ! ls "$mesa"/usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  mirror=""
  if [ -f /etc/apt/sources.list.d/debian.sources ]; then
    mirror=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources)
  fi
  if [ -z "$mirror" ] && [ -f /etc/apt/sources.list ]; then
    mirror=$(awk '$1=="deb"{print $2; exit}' /etc/apt/sources.list)
  fi
  [ -n "$mirror" ] || { echo "error: cannot find the Debian mirror in /etc/apt sources" >&2; exit 1; }
  codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-bookworm}")
  apt_dir="$deps/apt"
  mkdir -p "$apt_dir/lists/partial" "$apt_dir/archives/partial" "$deps/debs"
  echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] $mirror $codename-backports main" \
    > "$apt_dir/sources.list"
  apt_opts=(-o "Dir::Etc::SourceList=$apt_dir/sources.list" -o "Dir::Etc::SourceParts=-"
            -o "Dir::State::Lists=$apt_dir/lists" -o "Dir::Cache::Archives=$apt_dir/archives"
            -o "Debug::NoLocking=1")
  echo "apt: fetching lavapipe from $codename-backports"
  apt-get "${apt_opts[@]}" update -qq
  (cd "$deps/debs" && apt-get "${apt_opts[@]}" download \
      mesa-vulkan-drivers mesa-libgallium libdrm2 libdrm-amdgpu1 libdrm-intel1)
  mkdir -p "$mesa"
  for deb in "$deps"/debs/*.deb; do dpkg -x "$deb" "$mesa"; done
fi
# Make the unpacked driver self-contained: it finds its own libdrm first (RUNPATH), and an ICD file
# with an absolute path lets the Vulkan loader find it from VK_ICD_FILENAMES alone.
lib="$mesa/usr/lib/$(uname -m)-linux-gnu"
patchelf --set-rpath '$ORIGIN' "$lib/libvulkan_lvp.so"
cat > "$mesa/lvp_icd.json" <<JSON
{"file_format_version": "1.0.0", "ICD": {"api_version": "1.4.305", "library_path": "$lib/libvulkan_lvp.so"}}
JSON
touch "$stamp"
echo "system packages: ok"
