//! Keeps docs/protocol.md honest: every ```hex block there names a sample frame
//! (`selftest::SAMPLES`) and gives its body and its wire bytes; this test checks
//! that the bytes decode to exactly that frame, that encoding the frame gives
//! exactly those bytes, and that every sample is shown.
//!
//! To regenerate the blocks after a layout change:
//! `cargo test -p brittlestar-protocol --test docs -- --ignored --nocapture`.

use brittlestar_protocol::selftest::SAMPLES;
use brittlestar_protocol::{cobs, encode_vec, Decoder};
use std::collections::BTreeSet;

fn doc() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/protocol.md");
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {path}: {e}"))
}

fn hex(line: &str) -> Vec<u8> {
    line.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap_or_else(|e| panic!("bad hex byte {b:?}: {e}")))
        .collect()
}

/// (name, body bytes, frame bytes) of every example block.
fn examples(doc: &str) -> Vec<(String, Vec<u8>, Vec<u8>)> {
    let mut out = Vec::new();
    let mut lines = doc.lines();
    while let Some(line) = lines.next() {
        if line.trim() != "```hex" {
            continue;
        }
        let (mut name, mut body, mut frame) = (None, None, None);
        for l in lines.by_ref() {
            let l = l.trim();
            if l == "```" {
                break;
            }
            if let Some(n) = l.strip_prefix("# ") {
                name = Some(n.split_whitespace().next().unwrap_or("").to_string());
            } else if let Some(b) = l.strip_prefix("body:") {
                body = Some(hex(b));
            } else if let Some(f) = l.strip_prefix("frame:") {
                frame = Some(hex(f));
            }
        }
        match (name, body, frame) {
            (Some(n), Some(b), Some(f)) => out.push((n, b, f)),
            other => panic!("incomplete ```hex block in docs/protocol.md: {other:?}"),
        }
    }
    out
}

#[test]
fn every_hex_example_decodes_to_its_message() {
    let doc = doc();
    let examples = examples(&doc);
    let mut seen = BTreeSet::new();
    for (name, body, frame) in &examples {
        let Some((_, expected)) = SAMPLES.iter().find(|(n, _)| n == name) else {
            panic!("docs/protocol.md shows {name:?}, which is not a sample");
        };
        let mut d = Decoder::new();
        assert_eq!(d.push_vec(frame), vec![*expected], "{name}: frame bytes");
        assert_eq!(&encode_vec(expected), frame, "{name}: encoding differs from the doc");
        let mut decoded = frame[..frame.len() - 1].to_vec();
        let n = cobs::decode_in_place(&mut decoded).expect("valid COBS");
        assert_eq!(&decoded[..n], &body[..], "{name}: body bytes");
        seen.insert(name.clone());
    }
    for (name, _) in SAMPLES {
        assert!(seen.contains(*name), "docs/protocol.md has no example of {name}");
    }
    println!("docs/protocol.md: {} hex examples checked", examples.len());
}

fn spaced(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(" ")
}

#[test]
#[ignore = "prints the example blocks for docs/protocol.md"]
fn print_examples() {
    for (name, f) in SAMPLES {
        let frame = encode_vec(f);
        let mut body = frame[..frame.len() - 1].to_vec();
        let n = cobs::decode_in_place(&mut body).expect("valid COBS");
        println!("```hex\n# {name} {f:?}\nbody:  {}\nframe: {}\n```\n", spaced(&body[..n]), spaced(&frame));
    }
}
