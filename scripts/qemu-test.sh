#!/usr/bin/env bash
# Builds firmware/qemu-tests for the Cortex-M4 (thumbv7em-none-eabihf, core rebuilt
# with -Zbuild-std by Debian's cargo, see scripts/fw-cargo.sh) and runs the
# protocol, onboard and central self-tests on QEMU's mps2-an386 machine.
# Exits non-zero if the build fails, QEMU fails or times out, or the tally line
# `qemu: N passed, 0 failed` is missing.
# Usage: scripts/qemu-test.sh        (QEMU_TIMEOUT=seconds, default 120)
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v qemu-system-arm >/dev/null 2>&1; then
  echo "qemu-test: qemu-system-arm is missing; run scripts/install-deps.sh firmware" >&2
  exit 2
fi

target=thumbv7em-none-eabihf
scripts/fw-cargo.sh build --locked --release -p brittlestar-qemu-tests --target "$target" -Zbuild-std=core
elf="${FW_TARGET_DIR:-target/firmware}/$target/release/brittlestar-qemu-tests"

log=$(mktemp)
trap 'rm -f "$log"' EXIT
set +e
timeout "${QEMU_TIMEOUT:-120}" qemu-system-arm -M mps2-an386 -cpu cortex-m4 -nographic \
  -monitor none -serial none -semihosting-config enable=on,target=native -kernel "$elf" </dev/null | tee "$log"
status=${PIPESTATUS[0]}
set -e

if [ "$status" -eq 124 ]; then
  echo "qemu-test: QEMU timed out after ${QEMU_TIMEOUT:-120} s" >&2
  exit 1
fi
if [ "$status" -ne 0 ]; then
  echo "qemu-test: the self-tests failed on the Cortex-M4 (exit $status)" >&2
  exit 1
fi
if ! grep -Eq '^qemu: [0-9]+ passed, 0 failed$' "$log"; then
  echo "qemu-test: no tally line in the QEMU output" >&2
  exit 1
fi
