//! Files that must not be read back corrupt (checkpoints, the in-run filter accumulation):
//! a 24-byte header (an 8-byte kind tag, the payload length, the payload's FNV-1a
//! checksum, [`crate::util::fnv1a`]) before the payload. A flipped byte, a truncation or a
//! file of another kind is refused naming the file, before anything is decoded.

use std::path::Path;

const HEADER: usize = 24;

/// The sealed bytes of `payload`, tagged `kind`.
pub fn seal(kind: &[u8; 8], payload: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(HEADER + payload.len());
    b.extend_from_slice(kind);
    b.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    b.extend_from_slice(&crate::util::fnv1a(payload).to_le_bytes());
    b.extend_from_slice(payload);
    b
}

/// A buffer for [`finish`]: the header's room, to serialise the payload after it (so the
/// sealed file needs no second copy of a large payload).
pub fn buffer(capacity: usize) -> Vec<u8> {
    let mut b = Vec::with_capacity(HEADER + capacity);
    b.resize(HEADER, 0);
    b
}

/// Seal a [`buffer`] whose payload follows the header's room.
pub fn finish(kind: &[u8; 8], buf: &mut [u8]) {
    let len = (buf.len() - HEADER) as u64;
    let sum = crate::util::fnv1a(&buf[HEADER..]);
    buf[..8].copy_from_slice(kind);
    buf[8..16].copy_from_slice(&len.to_le_bytes());
    buf[16..24].copy_from_slice(&sum.to_le_bytes());
}

/// The payload of `bytes` read from `path`, checked; `what` names the kind for messages
/// ("checkpoint").
pub fn unseal<'a>(bytes: &'a [u8], kind: &[u8; 8], path: &Path, what: &str) -> Result<&'a [u8], String> {
    if bytes.len() < HEADER || &bytes[..8] != kind {
        return Err(format!(
            "{}: not a foamdem {what} of this version (it does not start with the tag {}): a file of another \
             kind, one written by an older foamdem, or a damaged one",
            path.display(),
            String::from_utf8_lossy(kind)
        ));
    }
    let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap());
    let sum = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
    let payload = &bytes[HEADER..];
    if payload.len() as u64 != len {
        return Err(format!(
            "{}: {what} truncated or extended: {} bytes of payload where its header says {len}",
            path.display(),
            payload.len()
        ));
    }
    if crate::util::fnv1a(payload) != sum {
        return Err(format!(
            "{}: {what} corrupt: its checksum does not match its contents (the file was damaged after it was \
             written); it cannot be used",
            path.display()
        ));
    }
    Ok(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let p = Path::new("x.bin");
        let payload: Vec<u8> = (0..1000u32).flat_map(|i| i.to_le_bytes()).collect();
        let s = seal(b"FDTEST01", &payload);
        assert_eq!(unseal(&s, b"FDTEST01", p, "test").unwrap(), &payload[..]);
        let mut b = buffer(payload.len());
        b.extend_from_slice(&payload);
        finish(b"FDTEST01", &mut b);
        assert_eq!(b, s, "in-place sealing writes the same bytes");
        // every single flipped byte of the payload or the header is refused
        for i in [0usize, 9, 17, 24, 25, 2000, s.len() - 1] {
            let mut b = s.clone();
            b[i] ^= 0x10;
            assert!(unseal(&b, b"FDTEST01", p, "test").is_err(), "byte {i}");
        }
        assert!(unseal(&s[..s.len() - 1], b"FDTEST01", p, "test").unwrap_err().contains("truncated"));
        assert!(unseal(&s, b"FDOTHER1", p, "test").unwrap_err().contains("not a foamdem test"));
        assert!(unseal(b"short", b"FDTEST01", p, "test").is_err());
    }
}
