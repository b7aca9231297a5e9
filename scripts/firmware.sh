#!/usr/bin/env bash
# Builds, sizes, checks and flashes the two nRF52832 images (issue 7; docs/firmware.md).
#
#   scripts/firmware.sh [build]      build both images, print flash/RAM use, check gate order
#   scripts/firmware.sh size         print flash/RAM use of the last build
#   scripts/firmware.sh check-gates  check the onboard image's gate-low-first order
#   scripts/firmware.sh flash-onboard | flash-central    build, then flash with probe-rs
#
# Each package is built on its own (-p): building both in one cargo call would merge
# their features. Exits non-zero if a build, the size read-out or the check fails.
set -euo pipefail
cd "$(dirname "$0")/.."

TARGET=thumbv7em-none-eabihf
PROFILE=release
OUT="${FW_TARGET_DIR:-target/firmware}/$TARGET/$PROFILE"
ONBOARD=brittlestar-onboard
CENTRAL=brittlestar-central
CHIP=nRF52832_xxAA
FLASH_KIB=512
RAM_KIB=64

build_one() {
  local pkg=$1
  echo "firmware: building $pkg for $TARGET" >&2
  timeout "${FW_BUILD_TIMEOUT:-1500}" scripts/fw-cargo.sh build --locked --"$PROFILE" \
    -p "$pkg" --bin "$pkg" --features chip --target "$TARGET" -Zbuild-std=core
}

find_tool() {
  local t
  for t in "$@"; do
    if command -v "$t" >/dev/null 2>&1; then echo "$t"; return 0; fi
  done
  return 1
}

SIZE_TOOL=$(find_tool llvm-size-22 llvm-size rust-size size || true)
NM_TOOL=$(find_tool llvm-nm-22 llvm-nm rust-nm || true)
OBJDUMP_TOOL=$(find_tool llvm-objdump-22 llvm-objdump rust-objdump || true)

# Flash = everything loaded into flash (vector table, code, read-only data, and the
# initial values of .data); RAM = .data + .bss + .uninit (static RAM; the stack
# grows down from the top of RAM into what is left).
size_one() {
  local pkg=$1 elf="$OUT/$1"
  [ -f "$elf" ] || { echo "firmware: $elf missing; build first" >&2; return 1; }
  [ -n "$SIZE_TOOL" ] || { echo "firmware: no llvm-size/size found" >&2; return 1; }
  "$SIZE_TOOL" -A "$elf" | awk -v pkg="$pkg" -v fk="$FLASH_KIB" -v rk="$RAM_KIB" '
    $1 == ".vector_table" || $1 == ".text" || $1 == ".rodata" { flash += $2 }
    $1 == ".data" { flash += $2; ram += $2 }
    $1 == ".bss" || $1 == ".uninit" { ram += $2 }
    END {
      if (flash == 0) { print "firmware: no sections read for " pkg > "/dev/stderr"; exit 1 }
      printf "%-20s flash %7d B (%5.1f%% of %d KiB)   RAM %6d B (%5.1f%% of %d KiB, static)\n",
        pkg, flash, 100 * flash / (fk * 1024), fk, ram, 100 * ram / (rk * 1024), rk
    }'
}

# Shows, from the linked onboard ELF, that every gate is driven low before anything
# else: see docs/firmware.md "Gate-low ordering" for what each step proves.
check_gates() {
  local elf="$OUT/$ONBOARD"
  [ -f "$elf" ] || { echo "firmware: $elf missing; build first" >&2; return 1; }
  [ -n "$NM_TOOL" ] && [ -n "$OBJDUMP_TOOL" ] || { echo "firmware: llvm-nm/llvm-objdump missing" >&2; return 1; }
  local nm dis
  nm=$(mktemp) dis=$(mktemp)
  "$NM_TOOL" "$elf" >"$nm"
  "$OBJDUMP_TOOL" -d --no-show-raw-insn "$elf" >"$dis"
  local rc=0
  python3 - "$nm" "$dis" "${GATES_RS:-firmware/onboard/src/chip/gates.rs}" <<'PY' || rc=$?
import re, sys
nm_path, dis_path, gates_rs = sys.argv[1:4]
fail = []
def check(ok, what):
    print(("  ok   " if ok else "  FAIL ") + what)
    if not ok: fail.append(what)

syms = {}
for line in open(nm_path):
    parts = line.split()
    if len(parts) == 3:
        syms.setdefault(parts[2], int(parts[0], 16))

# Expected gate mask, straight from the pin table in the source.
src = open(gates_rs).read()
table = re.search(r"pub const BOARDS[^=]*=\s*\[(.*?)\];", src, re.S).group(1)
pins = [int(x) for row in re.findall(r"\[([\d,\s]+)\]", table) for x in row.split(",") if x.strip()]
mask = 0
for p in pins: mask |= 1 << p
check(len(pins) == 20 and bin(mask).count("1") == 20, f"pin table: 20 distinct pins, P0 mask {mask:#010x}")

# Split the disassembly into functions: address -> list of (addr, text).
funcs, cur = {}, None
for line in open(dis_path):
    m = re.match(r"^([0-9a-f]+) <(.+)>:$", line)
    if m:
        cur = int(m.group(1), 16); funcs.setdefault(cur, [])
        continue
    m = re.match(r"^\s+([0-9a-f]+):\s+(.*)$", line)
    if m and cur is not None:
        funcs[cur].append((int(m.group(1), 16), m.group(2)))

def body(name):
    a = syms.get(name)
    return funcs.get(a, []) if a is not None else []
def branches(insns):
    out = []
    for a, t in insns:
        m = re.match(r"(bl|b\.w|b)\S*\s+0x[0-9a-f]+ <([^>+]+)>", t)
        if m: out.append((a, m.group(2)))
    return out

G = "brittlestar_gates_all_off"
check(G in syms and syms.get("__pre_init") == syms[G],
      "__pre_init (called by Reset before RAM init) is the gates-off routine")

g = " ".join(t for _, t in body(G))
def val(reg):
    lo = re.search(r"movw\s+" + reg + r", #(0x[0-9a-f]+|\d+)", g); hi = re.search(r"movt\s+" + reg + r", #(0x[0-9a-f]+|\d+)", g)
    if not (lo and hi): return None
    return (int(hi.group(1), 0) << 16) | int(lo.group(1), 0)
stores = [t for _, t in body(G) if t.startswith("str")]
check(val("r0") == 0x50000000 and val("r1") == mask,
      f"routine loads P0 base 0x50000000 and the table's mask {mask:#010x}")
check(len(stores) >= 2 and "#0x50c" in stores[0] and "#0x518" in stores[1],
      "routine writes OUTCLR (0x50c, latch low) before DIRSET (0x518, drive)")
check(not any(re.search(r"\b(push|pop|sp)\b", t) for _, t in body(G)),
      "routine uses no stack (sound before RAM init)")

reset = branches(body("Reset"))
check(bool(reset) and reset[0][1] == G, "Reset's first call is the gates-off routine")
calls_main = [a for a, n in reset if n == "main"]
check(bool(calls_main) and reset[0][0] < calls_main[0], "... and it comes before Reset calls main")

# The function that starts the BLE stack (calls mpsl_init) drives the gates low first.
starters = [fa for fa, ins in funcs.items() if any(n == "mpsl_init" for _, n in branches(ins))]
check(len(starters) == 1, "mpsl_init has exactly one caller (the main task)")
if starters:
    br = branches(funcs[starters[0]])
    first_g = next((a for a, n in br if n == G), None)
    first_mpsl = next(a for a, n in br if n == "mpsl_init")
    sdc = [a for a, n in br if n.endswith("Builder3new")]
    check(first_g is not None and first_g < first_mpsl and all(first_g < a for a in sdc),
          "main task drives gates low before mpsl_init and the SDC Builder (sdc_init)")

def first_call(pattern):
    names = [n for n in syms if re.search(pattern, n)]
    if not names: return None, None
    br = branches(body(names[0]))
    return names[0], (br[0][1] if br else None)
for label, pattern in [("panic handler", r"rust_begin_unwind$"),
                       ("HardFault handler", r"__cortex_m_rt_HardFault$"),
                       ("WDT timeout interrupt", r"^WDT$")]:
    name, first = first_call(pattern)
    check(first == G, f"{label}'s first call is the gates-off routine")

if fail:
    print(f"firmware: gate-order check FAILED ({len(fail)})"); sys.exit(1)
print("firmware: gate-order check passed")
PY
  rm -f "$nm" "$dis"
  return $rc
}

# The check must be able to fail: against a pin table that differs from the one
# linked into the image (one pin moved), it has to report a failure.
check_gates_can_fail() {
  local doctored
  doctored=$(mktemp)
  python3 - firmware/onboard/src/chip/gates.rs "$doctored" <<'PY' || { rm -f "$doctored"; return 1; }
import re, sys
src = open(sys.argv[1]).read()
m = re.search(r"(pub const BOARDS[^=]*=\s*\[)(.*?)(\];)", src, re.S)
pins = [int(x) for x in re.findall(r"\d+", re.sub(r"//[^\n]*", "", m.group(2)))]
spare = next(p for p in range(32) if p not in pins)
last = re.search(r"(\d+)(\]\s*,?\s*(//[^\n]*)?\s*)$", m.group(2))
body = m.group(2)[:last.start(1)] + str(spare) + m.group(2)[last.end(1):]
open(sys.argv[2], "w").write(src[:m.start(2)] + body + src[m.end(2):])
PY
  if GATES_RS="$doctored" check_gates >/dev/null 2>&1; then
    echo "firmware: gate-order check passed a wrong pin table: the check is broken" >&2
    rm -f "$doctored"; return 1
  fi
  rm -f "$doctored"
  echo "firmware: gate-order check rejects a mismatched pin table (negative check ok)"
}

# docs/firmware.md's pin map must be the code's table.
check_docs_pins() {
  python3 - firmware/onboard/src/chip/gates.rs docs/firmware.md <<'PY'
import re, sys
src, doc = (open(p).read() for p in sys.argv[1:3])
table = re.search(r"pub const BOARDS[^=]*=\s*\[(.*?)\];", src, re.S).group(1)
code = [[int(x) for x in row.split(",") if x.strip()] for row in re.findall(r"\[([\d,\s]+)\]", table)]
docs = [[int(p) for p in re.findall(r"P0\.(\d\d)", line)]
        for line in doc.splitlines() if re.match(r"\|\s*\d\s*\|\s*P0\.", line)]
if code != docs:
    print(f"firmware: docs/firmware.md pin map {docs} differs from gates.rs BOARDS {code}", file=sys.stderr)
    sys.exit(1)
print("firmware: docs/firmware.md pin map matches gates.rs")
PY
}

probe_flash() {
  local pkg=$1
  command -v probe-rs >/dev/null 2>&1 || {
    echo "firmware: probe-rs not installed (cargo install probe-rs-tools --locked)" >&2; exit 2; }
  # --chip-erase: nrf-sdc is linked into the image; no SoftDevice region to keep.
  probe-rs download --chip "$CHIP" --chip-erase "$OUT/$pkg"
  probe-rs reset --chip "$CHIP"
}

cmd=${1:-build}
case "$cmd" in
  build)
    build_one "$ONBOARD"
    build_one "$CENTRAL"
    echo "firmware: sizes ($TARGET, $PROFILE)"
    size_one "$ONBOARD"
    size_one "$CENTRAL"
    check_gates
    check_gates_can_fail
    check_docs_pins
    ;;
  size)
    size_one "$ONBOARD"
    size_one "$CENTRAL"
    ;;
  check-gates)
    check_gates
    ;;
  flash-onboard)
    build_one "$ONBOARD"; size_one "$ONBOARD"; check_gates; probe_flash "$ONBOARD" ;;
  flash-central)
    build_one "$CENTRAL"; size_one "$CENTRAL"; probe_flash "$CENTRAL" ;;
  *)
    echo "usage: scripts/firmware.sh [build|size|check-gates|flash-onboard|flash-central]" >&2
    exit 2
    ;;
esac
