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
        assert_eq!(
            &encode_vec(expected),
            frame,
            "{name}: encoding differs from the doc"
        );
        let mut decoded = frame[..frame.len() - 1].to_vec();
        let n = cobs::decode_in_place(&mut decoded).expect("valid COBS");
        assert_eq!(&decoded[..n], &body[..], "{name}: body bytes");
        seen.insert(name.clone());
    }
    for (name, _) in SAMPLES {
        assert!(
            seen.contains(*name),
            "docs/protocol.md has no example of {name}"
        );
    }
    println!("docs/protocol.md: {} hex examples checked", examples.len());
}

fn spaced(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
#[ignore = "prints the example blocks for docs/protocol.md"]
fn print_examples() {
    for (name, f) in SAMPLES {
        let frame = encode_vec(f);
        let mut body = frame[..frame.len() - 1].to_vec();
        let n = cobs::decode_in_place(&mut body).expect("valid COBS");
        println!(
            "```hex\n# {name} {f:?}\nbody:  {}\nframe: {}\n```\n",
            spaced(&body[..n]),
            spaced(&frame)
        );
    }
}

#[test]
fn chunk_example_matches_the_chunker() {
    use brittlestar_protocol::ChunkTx;
    let (_, actuate) = SAMPLES
        .iter()
        .find(|(n, _)| *n == "host.actuate")
        .expect("sample exists");
    let frame = encode_vec(actuate);
    let mut out = [0u8; 64];
    let (n, len) = ChunkTx::new().write_chunk(&frame, 20, &mut out);
    assert_eq!(n, frame.len());
    let shown = format!("`{}`", spaced(&out[..len]));
    assert!(
        doc().contains(&shown),
        "docs/protocol.md should show the chunk {shown}"
    );
}

/// The Python client of docs/protocol.md, run against every hex example (skipped,
/// with a note, where `python3` is not installed).
#[test]
fn python_client_in_the_doc_decodes_every_example() {
    let doc = doc();
    let start = doc
        .find("```python\n")
        .expect("docs/protocol.md has a ```python block")
        + 10;
    let len = doc[start..].find("```").expect("closed python block");
    let client = &doc[start..start + len];
    let cases: Vec<String> = examples(&doc)
        .iter()
        .map(|(n, b, f)| {
            format!(
                "({n:?}, bytes.fromhex({:?}), bytes.fromhex({:?}))",
                spaced(b),
                spaced(f)
            )
        })
        .collect();
    let script = format!(
        "{client}\n\
         cases = [{}]\n\
         stream = b''\n\
         for name, body, frame in cases:\n\
         \x20   kind, seq, payload = decode_frame(frame[:-1])\n\
         \x20   assert body == struct.pack('<BH', kind, seq) + payload + body[-4:], name\n\
         \x20   assert encode_frame(kind, seq, payload) == frame, name\n\
         \x20   stream += b'\\x11\\x22\\x00' + frame\n\
         d = Decoder()\n\
         got = [f for i in range(0, len(stream), 7) for f in d.push(stream[i:i + 7])]\n\
         assert len(got) == len(cases), (len(got), len(cases))\n\
         assert d.dropped == len(cases)\n\
         hb = cases[[c[0] for c in cases].index('host.heartbeat')][2]\n\
         d = Decoder()\n\
         assert list(d.push(b'\\x11\\x22' + hb)) == [], 'a fragment swallows the next frame'\n\
         assert len(list(d.push(b'\\x11\\x22\\x00' + hb))) == 1, 'a leading 0x00 saves it'\n\
         d = Decoder()\n\
         assert list(d.push(b'\\x55' * 100000 + b'\\x00' + hb)) != [] and d.dropped == 1\n\
         assert len(d.buf) == 0 and not d.skipping\n\
         d = Decoder()\n\
         for i in range(1000):\n\
         \x20   list(d.push(b'\\x55' * 1000))\n\
         \x20   assert len(d.buf) <= MAX_ENCODED, 'the buffer is bounded'\n\
         print('python client: %d examples ok' % len(cases))\n",
        cases.join(", ")
    );
    let dir = std::env::temp_dir().join(format!("brittlestar-doc-client-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("client.py");
    std::fs::write(&path, script).expect("write client.py");
    let out = match std::process::Command::new("python3").arg(&path).output() {
        Ok(out) => out,
        Err(e) => {
            println!("python3 not available ({e}): Python client check skipped");
            return;
        }
    };
    let _ = std::fs::remove_dir_all(&dir);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "python client failed:\n{stdout}\n{stderr}"
    );
    println!("{}", stdout.trim());
}

/// The doc's advice to send a leading 0x00 (Framing): a fragment without its
/// delimiter swallows the next good frame; a 0x00 before the frame saves it.
#[test]
fn a_leading_delimiter_saves_the_frame_after_a_fragment() {
    let doc = doc();
    assert!(doc.contains("**the fragment swallows the next good frame**"));
    let (_, hb) = SAMPLES
        .iter()
        .find(|(n, _)| *n == "host.heartbeat")
        .expect("sample exists");
    let frame = encode_vec(hb);
    let mut d = Decoder::new();
    let mut bytes = vec![0x11, 0x22];
    bytes.extend_from_slice(&frame);
    assert!(d.push_vec(&bytes).is_empty(), "swallowed");
    assert_eq!(d.stats().errors(), 1);
    let mut bytes = vec![0x11, 0x22, 0x00];
    bytes.extend_from_slice(&frame);
    assert_eq!(d.push_vec(&bytes), vec![*hb], "saved by the leading 0x00");
}

/// The accepted ranges of `SetLimits` in the doc's table are the code's:
/// `Limits::STRICTEST` on one side, `Limits::DEFAULT` (the stock ceiling) on
/// the other.
#[test]
fn setlimits_ranges_in_the_doc_are_the_codes() {
    use brittlestar_protocol::Limits;
    let doc = doc();
    let (s, d) = (Limits::STRICTEST, Limits::DEFAULT);
    for (field, lo, hi) in [
        ("max_on_ms", s.max_on_ms, d.max_on_ms),
        ("min_off_ms", d.min_off_ms, s.min_off_ms),
        ("max_lease_ms", s.max_lease_ms, d.max_lease_ms),
        ("host_watchdog_ms", s.host_watchdog_ms, d.host_watchdog_ms),
        (
            "max_simultaneous",
            s.max_simultaneous as u32,
            d.max_simultaneous as u32,
        ),
    ] {
        let row = format!("| `{field}` | {lo} ..= {hi}");
        assert!(doc.contains(&row), "docs/protocol.md should have {row:?}");
    }
}
