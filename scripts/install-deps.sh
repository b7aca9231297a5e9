#!/usr/bin/env bash
# Installs what a fresh machine lacks for brittlestar, skipping what is present.
# Usage: scripts/install-deps.sh [host] [firmware] [browser] [deploy] [python]
# Debian packages go through apt (with sudo when not root); nothing is downloaded
# from anywhere but the Debian, PyPI and npm registries.
set -euo pipefail

groups=("$@")
[ ${#groups[@]} -gt 0 ] || groups=(host)

apt_pkgs=()
for g in "${groups[@]}"; do
  case "$g" in
    host) apt_pkgs+=(pkg-config clang libclang-dev libopencv-dev) ;;
    # rust-web-llvm brings /usr/bin/rust-lld (the linker) and llvm-22 the objdump/nm/size
    # that scripts/firmware.sh checks the images with; both are only "Recommends".
    firmware) apt_pkgs+=(rustc-web cargo-web rust-web-src rust-web-llvm llvm-22 lld-22 qemu-system-arm libclang-dev) ;;
    browser) apt_pkgs+=(chromium chromium-driver) ;;
    # systemd-analyze, to verify deploy/brittlestar.service (tests/it/deploy_unit.rs).
    deploy) apt_pkgs+=(systemd) ;;
    python) command -v python3 >/dev/null 2>&1 || apt_pkgs+=(python3 python3-pip) ;;
    *) echo "install-deps: unknown group '$g' (host, firmware, browser, deploy, python)" >&2; exit 2 ;;
  esac
done

missing=()
for p in "${apt_pkgs[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -gt 0 ]; then
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  echo "install-deps: installing ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

for g in "${groups[@]}"; do
  if [ "$g" = python ]; then
    if ! python3 -c 'import mcap' 2>/dev/null; then
      echo "install-deps: installing the Python mcap reader"
      python3 -m pip install --quiet mcap
    fi
  fi
done

# The rustup toolchain needs rustfmt and clippy for `make test`.
if command -v rustup >/dev/null 2>&1; then
  for c in rustfmt clippy; do
    rustup component list --installed 2>/dev/null | grep -q "^$c" || rustup component add "$c"
  done
fi
