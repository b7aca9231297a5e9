#!/usr/bin/env bash
# Runs Debian's cargo 1.96 (rustc-web) for the nRF52832 / Cortex-M4 target, which
# rustup cannot provide here: core is rebuilt from rust-web-src with -Zbuild-std.
# Usage: scripts/fw-cargo.sh build --release -p PACKAGE [more cargo args]
# (see ../shared/FIRMWARE.md). The target dir is separate from the host build's.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x /usr/bin/cargo ] || [ ! -x /usr/bin/rustc ]; then
  echo "fw-cargo: Debian's rustc-web/cargo-web are missing; run scripts/install-deps.sh firmware" >&2
  exit 2
fi
export PATH=/usr/bin:$PATH RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1
export CARGO_TARGET_DIR="${FW_TARGET_DIR:-target/firmware}"
exec /usr/bin/cargo "$@"
