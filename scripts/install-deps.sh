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
    python) apt_pkgs+=(python3 python3-pip python3-venv) ;;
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

# The Python package's test venv (python/, `make python-test`), pinned versions.
PY_VENV="${PY_VENV:-$HOME/.cache/brittlestar/py-venv}"
PY_PINS=(pandas==3.1.1 matplotlib==3.11.2 pytest==9.2.0 mcap==1.6.0
  mcap-protobuf-support==0.6.0 protobuf==7.36.2 jsonschema==4.26.0 requests==2.34.2
  foxglove-schemas-protobuf==0.4.0 flit-core==4.2.0)
PY_PINS+=(eclipse-zenoh==1.10.2) # python/tests/test_zenoh.py: the same Zenoh as the `zenoh` crate
for g in "${groups[@]}"; do
  if [ "$g" = python ]; then
    if ! python3 -c 'import mcap' 2>/dev/null; then
      echo "install-deps: installing the Python mcap reader"
      python3 -m pip install --quiet mcap
    fi
    stamp="$PY_VENV/.brittlestar-pins"
    if [ ! -x "$PY_VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "${PY_PINS[*]}" ]; then
      echo "install-deps: the Python venv $PY_VENV"
      python3 -m venv "$PY_VENV"
      "$PY_VENV/bin/pip" install --quiet "${PY_PINS[@]}"
      echo "${PY_PINS[*]}" > "$stamp"
    fi
  fi
done

# The rustup toolchain needs rustfmt and clippy for `make test`.
if command -v rustup >/dev/null 2>&1; then
  for c in rustfmt clippy; do
    rustup component list --installed 2>/dev/null | grep -q "^$c" || rustup component add "$c"
  done
fi
