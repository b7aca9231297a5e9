//! Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999): removes every
//! 0x00 from a body so that 0x00 can delimit frames.
//!
//! This module owns the byte stuffing only; it must not know about frames, CRCs
//! or streaming. Groups are at most 254 data bytes (code byte 0xFF = 254 bytes
//! and no implied zero), the standard variant; encoding is canonical.

/// Worst-case encoded length of `n` bytes (without the 0x00 delimiter).
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Encodes `data` into `out`, returns the encoded length, or `None` if `out` is
/// too short. The output contains no 0x00.
pub fn encode(data: &[u8], out: &mut [u8]) -> Option<usize> {
    let mut code_at = 0usize;
    let mut w = 1usize;
    let mut code = 1u8;
    if out.is_empty() {
        return None;
    }
    for &b in data {
        if b == 0 {
            *out.get_mut(code_at)? = code;
            code_at = w;
            w += 1;
            code = 1;
        } else {
            *out.get_mut(w)? = b;
            w += 1;
            code += 1;
            if code == 0xFF {
                *out.get_mut(code_at)? = code;
                code_at = w;
                w += 1;
                code = 1;
            }
        }
    }
    // Data that ends with a full 254-byte group (last byte non-zero, group just
    // closed) needs no final code byte: the canonical form omits it.
    if code == 1 && code_at > 0 && data.last().is_some_and(|&b| b != 0) {
        return Some(code_at);
    }
    *out.get_mut(code_at)? = code;
    Some(w)
}

/// Why a COBS byte string did not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobsError {
    /// A 0x00 inside the encoded data (cannot happen between delimiters).
    ZeroByte,
    /// A code byte promised more bytes than there are.
    Truncated,
}

/// Decodes `buf[..len]` in place (the output is never longer than the input) and
/// returns the decoded length.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, CobsError> {
    let len = buf.len();
    let mut r = 0usize;
    let mut w = 0usize;
    while r < len {
        let code = buf[r];
        if code == 0 {
            return Err(CobsError::ZeroByte);
        }
        r += 1;
        let n = code as usize - 1;
        if r + n > len {
            return Err(CobsError::Truncated);
        }
        for i in 0..n {
            let b = buf[r + i];
            if b == 0 {
                return Err(CobsError::ZeroByte);
            }
            buf[w + i] = b;
        }
        r += n;
        w += n;
        if code != 0xFF && r < len {
            buf[w] = 0;
            w += 1;
        }
    }
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn enc(data: &[u8]) -> Vec<u8> {
        let mut out = vec![0u8; max_encoded_len(data.len())];
        let n = encode(data, &mut out).unwrap();
        out.truncate(n);
        out
    }

    fn dec(data: &[u8]) -> Result<Vec<u8>, CobsError> {
        let mut b = data.to_vec();
        let n = decode_in_place(&mut b)?;
        b.truncate(n);
        Ok(b)
    }

    #[test]
    fn reference_vectors() {
        // The examples of the COBS paper / Wikipedia.
        let cases: &[(&[u8], &[u8])] = &[
            (&[], &[0x01]),
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x00, 0x11, 0x00], &[0x01, 0x02, 0x11, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (raw, coded) in cases {
            assert_eq!(enc(raw), *coded, "encode {raw:02x?}");
            assert_eq!(dec(coded).unwrap(), *raw, "decode {coded:02x?}");
        }
        // 254 non-zero bytes: one full group, no trailing code.
        let raw: Vec<u8> = (1..=254).collect();
        let coded = enc(&raw);
        assert_eq!(coded.len(), 255);
        assert_eq!(coded[0], 0xFF);
        assert_eq!(dec(&coded).unwrap(), raw);
        // 255 non-zero bytes: a full group and a group of one.
        let raw: Vec<u8> = (1..=255).collect();
        let coded = enc(&raw);
        assert_eq!(&coded[..1], &[0xFF]);
        assert_eq!(&coded[255..], &[0x02, 0xFF]);
        assert_eq!(dec(&coded).unwrap(), raw);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert_eq!(dec(&[0x05, 0x11]), Err(CobsError::Truncated));
        assert_eq!(dec(&[0x02, 0x00]), Err(CobsError::ZeroByte));
        assert_eq!(dec(&[0x00]), Err(CobsError::ZeroByte));
    }

    #[test]
    fn short_output_is_none() {
        let mut out = [0u8; 3];
        assert_eq!(encode(&[1, 2, 3], &mut out), None);
        assert_eq!(encode(&[1], &mut []), None);
    }

    proptest::proptest! {
        #[test]
        fn round_trip(data in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            let coded = enc(&data);
            proptest::prop_assert!(!coded.contains(&0));
            proptest::prop_assert!(coded.len() <= max_encoded_len(data.len()));
            proptest::prop_assert_eq!(dec(&coded).unwrap(), data);
        }
    }
}
