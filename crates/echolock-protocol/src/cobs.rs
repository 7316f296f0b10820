//! Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): removes every zero byte from
//! a frame so that `0x00` can delimit frames on the wire. Encoding adds one byte per 254
//! bytes of input (plus one); decoding rejects any malformed input instead of panicking.

/// Largest encoded length of `n` input bytes (without the delimiters).
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Encode `input` into `out` (no delimiter written). Returns the encoded length, or `None`
/// when `out` is shorter than [`max_encoded_len`]`(input.len())` requires.
pub fn encode(input: &[u8], out: &mut [u8]) -> Option<usize> {
    if out.len() < max_encoded_len(input.len()) {
        return None;
    }
    let mut code_at = 0usize;
    let mut o = 1usize;
    let mut code = 1u8;
    for &b in input {
        if b == 0 {
            out[code_at] = code;
            code_at = o;
            o += 1;
            code = 1;
        } else {
            out[o] = b;
            o += 1;
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = o;
                o += 1;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    Some(o)
}

/// Why a COBS block was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobsError {
    /// A zero byte inside the block (zeros are delimiters and cannot occur in it).
    ZeroByte,
    /// A code byte points past the end of the block.
    Truncated,
}

/// Decode the COBS block `buf` in place (no delimiters in it); returns the decoded length.
/// The decoded bytes are `buf[..len]`.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, CobsError> {
    let n = buf.len();
    let mut r = 0usize;
    let mut w = 0usize;
    while r < n {
        let code = buf[r] as usize;
        if code == 0 {
            return Err(CobsError::ZeroByte);
        }
        r += 1;
        let end = r + code - 1;
        if end > n {
            return Err(CobsError::Truncated);
        }
        while r < end {
            let b = buf[r];
            if b == 0 {
                return Err(CobsError::ZeroByte);
            }
            buf[w] = b;
            w += 1;
            r += 1;
        }
        // A code below 0xFF stands for a zero, except at the very end of the block.
        if code < 0xFF && r < n {
            buf[w] = 0;
            w += 1;
        }
    }
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(input: &[u8]) {
        let mut enc = [0u8; 1200];
        let n = encode(input, &mut enc).unwrap();
        assert!(n <= max_encoded_len(input.len()));
        assert!(!enc[..n].contains(&0), "{input:?} → {:?}", &enc[..n]);
        let mut buf = enc;
        let m = decode_in_place(&mut buf[..n]).unwrap();
        assert_eq!(&buf[..m], input);
    }

    #[test]
    fn known_vectors() {
        // Wikipedia's examples.
        let mut out = [0u8; 16];
        let n = encode(&[0x00], &mut out).unwrap();
        assert_eq!(&out[..n], &[0x01, 0x01]);
        let n = encode(&[0x11, 0x22, 0x00, 0x33], &mut out).unwrap();
        assert_eq!(&out[..n], &[0x03, 0x11, 0x22, 0x02, 0x33]);
        let n = encode(&[], &mut out).unwrap();
        assert_eq!(&out[..n], &[0x01]);
        for len in [0usize, 1, 253, 254, 255, 256, 508, 509, 1000] {
            let v: [u8; 1000] = core::array::from_fn(|i| (i % 7) as u8 + 1);
            roundtrip(&v[..len]);
            let z = [0u8; 1000];
            roundtrip(&z[..len]);
        }
    }

    /// Input without zeros costs one code byte per 254 bytes plus the final one, which is
    /// `max_encoded_len`: the encoder writes exactly that many bytes, into a buffer of that
    /// size but not one byte shorter.
    #[test]
    fn the_largest_overhead_fits_exactly() {
        for (len, want) in [
            (0usize, 1usize),
            (1, 2),
            (253, 254),
            (254, 256),
            (508, 511),
            (1000, 1004),
        ] {
            assert_eq!(max_encoded_len(len), want, "{len}");
            let input = [0x5Au8; 1000];
            let mut out = [0u8; 1100];
            assert_eq!(encode(&input[..len], &mut out[..want]), Some(want), "{len}");
            assert_eq!(encode(&input[..len], &mut out[..want - 1]), None, "{len}");
        }
    }

    #[test]
    fn malformed_blocks_are_errors() {
        assert_eq!(
            decode_in_place(&mut [0x05, 1, 2]),
            Err(CobsError::Truncated)
        );
        assert_eq!(decode_in_place(&mut [0x03, 0, 2]), Err(CobsError::ZeroByte));
        assert_eq!(decode_in_place(&mut [0x00]), Err(CobsError::ZeroByte));
        assert_eq!(decode_in_place(&mut []), Ok(0));
    }
}
