//! Fuzzes the streaming `Decoder` and the BLE `ChunkRx` with arbitrary bytes in
//! arbitrary chunking: no panic, counters that add up, and no frame that is not
//! present, byte for byte, in the input.
#![no_main]

use brittlestar_protocol::{encode_vec, ChunkRx, Decoder};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&cut, bytes)) = data.split_first() else {
        return;
    };
    let step = usize::from(cut % 64) + 1;

    // As a serial stream.
    let mut d = Decoder::new();
    let mut outcomes = 0u32;
    for piece in bytes.chunks(step) {
        for r in d.push(piece) {
            outcomes += 1;
            if let Ok(f) = r {
                let enc = encode_vec(&f);
                assert!(bytes.windows(enc.len()).any(|w| w == enc.as_slice()));
            }
        }
    }
    let s = d.stats();
    assert_eq!(s.bytes as usize, bytes.len());
    assert_eq!(s.frames + s.errors(), outcomes);

    // As BLE chunks (each piece a chunk: header byte, then stream bytes). A
    // frame may only come from bytes carried in the chunks, in order.
    let mut rx = ChunkRx::new();
    let mut d = Decoder::new();
    let mut carried = Vec::new();
    for chunk in bytes.chunks(step) {
        carried.extend_from_slice(chunk.get(1..).unwrap_or(&[]));
        for f in rx.feed(chunk, &mut d).flatten() {
            let enc = encode_vec(&f);
            assert!(carried.windows(enc.len()).any(|w| w == enc.as_slice()));
        }
    }
});
