//! The twenty MOSFET gate outputs: the one pin table, and the only code that drives
//! the gate pins.
//!
//! PATRICK has five MOSFET breakout boards of four SQ23 MOSFETs, one board per limb.
//! Board `k` drives limb `k`; gate `role` on that board drives SMA
//! `index = limb * 4 + role` (the index the protocol's `Mask` bit uses). [`BOARDS`]
//! is the single source of truth for which nRF52832 P0 pin drives which SMA: the
//! reset path, the panic/fault path and the control loop all derive their register
//! masks from it, and compile-time checks below reject a table with a repeated pin,
//! a reserved pin or a pin outside P0.00..P0.31.
//!
//! This module must not block, allocate, or depend on RAM being initialised in
//! [`gates_all_off`]: that routine runs from the reset vector before `.bss`/`.data`
//! exist, and from the panic and fault handlers.

use brittlestar_protocol::{Mask, LIMB_COUNT, SMA_COUNT, SPRINGS_PER_LIMB};

/// Number of limbs (and breakout boards).
pub const LIMBS: usize = LIMB_COUNT;
/// Gates per breakout board (SMAs per limb); the protocol calls the role "spring".
pub const ROLES: usize = SPRINGS_PER_LIMB;

/// `BOARDS[limb][role]` = the P0 pin number wired to that MOSFET gate.
///
/// Board k's four-pin header goes to four neighbouring module pads, in role order.
/// Change the wiring here and nowhere else (docs/firmware.md carries the same table).
pub const BOARDS: [[u8; ROLES]; LIMBS] = [
    [3, 4, 5, 6],     // board 0 -> limb 0, SMA 0..3
    [7, 8, 11, 12],   // board 1 -> limb 1, SMA 4..7
    [13, 14, 15, 16], // board 2 -> limb 2, SMA 8..11
    [17, 18, 19, 20], // board 3 -> limb 3, SMA 12..15
    [22, 23, 24, 25], // board 4 -> limb 4, SMA 16..19
];

/// Pins the gate table must never use:
/// P0.00/P0.01 (32.768 kHz crystal pads), P0.09/P0.10 (NFC antenna pads, NFC by
/// default in UICR), P0.21 (nRESET when pin reset is enabled), and the battery
/// sense input P0.02/AIN0 (see `config::BATTERY`).
pub const RESERVED_PINS: [u8; 6] = [0, 1, 2, 9, 10, 21];

/// P0 pin driving SMA `index` (`limb * 4 + role`).
pub const fn gate_pin(index: usize) -> u8 {
    BOARDS[index / ROLES][index % ROLES]
}

/// Bit mask over the P0 port of every gate pin.
pub const GATE_PORT_MASK: u32 = {
    let mut mask = 0u32;
    let mut i = 0;
    while i < SMA_COUNT {
        mask |= 1 << gate_pin(i);
        i += 1;
    }
    mask
};

// Compile-time checks of the pin table: 20 distinct pins in range, none reserved,
// and the same SMA numbering as the protocol's `Mask`.
const _: () = {
    assert!(LIMBS * ROLES == SMA_COUNT);
    let mut limb = 0;
    while limb < LIMBS {
        let mut role = 0;
        while role < ROLES {
            match Mask::sma_index(limb, role) {
                Some(i) => assert!(
                    gate_pin(i) == BOARDS[limb][role],
                    "SMA numbering differs from Mask"
                ),
                None => panic!("pin table larger than the protocol's Mask"),
            }
            role += 1;
        }
        limb += 1;
    }
    let mut i = 0;
    while i < SMA_COUNT {
        let pin = gate_pin(i);
        assert!(pin < 32, "gate pin outside P0.00..P0.31");
        let mut r = 0;
        while r < RESERVED_PINS.len() {
            assert!(pin != RESERVED_PINS[r], "gate pin on a reserved pin");
            r += 1;
        }
        i += 1;
    }
    assert!(
        GATE_PORT_MASK.count_ones() as usize == SMA_COUNT,
        "two SMAs share one gate pin"
    );
};

/// nRF52832 GPIO P0 register block and offsets (nRF52832 PS v1.4, section 20).
const P0_BASE: u32 = 0x5000_0000;
const OUTCLR_OFFSET: u32 = 0x50C;
const DIRSET_OFFSET: u32 = 0x518;
const OUT_OFFSET: u32 = 0x504;
const OUTSET_OFFSET: u32 = 0x508;

// `brittlestar_gates_all_off`: every gate pin's output latch to 0 (OUTCLR), then the
// pins to outputs (DIRSET), so each gate is actively driven low. Uses only r0/r1, no
// stack and no RAM, so it is sound as cortex-m-rt's `__pre_init` (called by `Reset`
// before .bss/.data are initialised and long before `main`), and from the panic,
// HardFault and watchdog-timeout handlers. Latch first, direction second: a pin
// never drives high on its way to being an output.
core::arch::global_asm!(
    ".section .text.brittlestar_gates_all_off,\"ax\",%progbits",
    ".global brittlestar_gates_all_off",
    ".type brittlestar_gates_all_off,%function",
    ".thumb_func",
    "brittlestar_gates_all_off:",
    "movw r0, #{base_lo}",
    "movt r0, #{base_hi}",
    "movw r1, #{mask_lo}",
    "movt r1, #{mask_hi}",
    "str r1, [r0, #{outclr}]",
    "str r1, [r0, #{dirset}]",
    "dsb",
    "bx lr",
    ".size brittlestar_gates_all_off, . - brittlestar_gates_all_off",
    // The reset handler's first call. Defining it overrides cortex-m-rt's empty default.
    ".global __pre_init",
    ".thumb_set __pre_init, brittlestar_gates_all_off",
    base_lo = const P0_BASE & 0xFFFF,
    base_hi = const P0_BASE >> 16,
    mask_lo = const GATE_PORT_MASK & 0xFFFF,
    mask_hi = const GATE_PORT_MASK >> 16,
    outclr = const OUTCLR_OFFSET,
    dirset = const DIRSET_OFFSET,
);

unsafe extern "C" {
    fn brittlestar_gates_all_off();
}

/// Drive every gate low now. Safe from any context, including fault handlers.
#[inline(always)]
pub fn all_off() {
    // SAFETY: the routine only writes the GPIO P0 OUTCLR/DIRSET registers for the
    // gate pins (which nothing else in this image drives) and clobbers r0/r1, which
    // the C ABI lets a callee clobber.
    unsafe { brittlestar_gates_all_off() }
}

/// Port bit mask for a 20-bit SMA mask (bit `i` = SMA `i`). Bits above 19 are ignored.
pub const fn port_bits(sma_bits: u32) -> u32 {
    let mut port = 0u32;
    let mut i = 0;
    while i < SMA_COUNT {
        if sma_bits & (1 << i) != 0 {
            port |= 1 << gate_pin(i);
        }
        i += 1;
    }
    port
}

// The SMA-mask -> port-mask mapping, checked at compile time.
const _: () = {
    assert!(port_bits(0) == 0);
    assert!(port_bits((1 << SMA_COUNT) - 1) == GATE_PORT_MASK);
    assert!(port_bits(1 << 0) == 1 << BOARDS[0][0]);
    assert!(port_bits(1 << 19) == 1 << BOARDS[4][3]);
    // Bits above SMA 19 never reach a pin.
    assert!(port_bits(!((1u32 << SMA_COUNT) - 1)) == 0);
};

/// Drive exactly the SMAs in `sma_bits` on and every other gate off, off first.
/// Returns `Err(read_back)` if the port output latch does not read back as
/// commanded; the caller then treats the board as faulted.
pub fn apply(sma_bits: u32) -> Result<(), u32> {
    let on = port_bits(sma_bits);
    let reg = |offset: u32| (P0_BASE + offset) as *mut u32;
    // SAFETY: P0 OUTCLR/OUTSET/OUT are always-mapped 32-bit registers; writing
    // OUTCLR/OUTSET touches only the bits written as 1, i.e. only gate pins.
    let read_back = unsafe {
        core::ptr::write_volatile(reg(OUTCLR_OFFSET), GATE_PORT_MASK & !on);
        core::ptr::write_volatile(reg(OUTSET_OFFSET), on);
        core::ptr::read_volatile(reg(OUT_OFFSET)) & GATE_PORT_MASK
    };
    if read_back == on {
        Ok(())
    } else {
        all_off();
        Err(read_back)
    }
}
