//! The exchange wire format shared with foamdemFoam (openfoam-case/solver/exchange.H):
//! a 128-byte little-endian header, then the payload (f64 arrays, or text for errors).
//!
//! | offset | type | content |
//! |---|---|---|
//! | 0 | [u8; 8] | magic `FOAMDEMX` |
//! | 8 | u32 | version ([`VERSION`]) |
//! | 12 | u32 | kind ([`Kind`]) |
//! | 16 | u64 | step |
//! | 24 | f64 | time (s) |
//! | 32 | f64 | dt (s) |
//! | 40 | u64 | cell count |
//! | 48 | u64 | payload bytes |
//! | 56 | u64 | checksum of the payload ([`fnv1a`]); 0 = not computed (shared memory, where the sequence counter already publishes whole messages) |
//! | 64 | [u8; 32] | field layout, NUL-padded ("eps,K,S3", "U3,gradp3,p") |
//! | 96 | [f64; 4] | statistics (state: continuity error, pressure iterations, last pressure residual, outer iterations) |
//!
//! Vectors are stored x, y, z per cell; cells in blockMesh order (x fastest, then y, z).

pub const MAGIC: &[u8; 8] = b"FOAMDEMX";
/// 2: the save and load kinds (checkpoints)
pub const VERSION: u32 = 2;
pub const HEADER: usize = 128;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Kind {
    /// eps at t = 0 (all time levels)
    Init = 1,
    /// eps, K, S for one fluid step
    Step = 2,
    /// U, grad p, p_dyn after a step (or the acknowledgement of Init)
    State = 3,
    Stop = 4,
    /// the peer failed; payload: its message
    Error = 5,
    /// asks for the peer's complete time-level state (answered by a State in the
    /// "checkpoint" layout of openfoam-case/solver/checkpoint.H)
    Save = 6,
    /// a state to continue from, answered by the State U, grad p, p_dyn: a Save answer
    /// (layout "checkpoint") or a native solver's gas state (layout "staggered")
    Load = 7,
}

impl Kind {
    fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Init,
            2 => Self::Step,
            3 => Self::State,
            4 => Self::Stop,
            5 => Self::Error,
            6 => Self::Save,
            7 => Self::Load,
            _ => return None,
        })
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    pub kind: Kind,
    pub step: u64,
    pub time: f64,
    pub dt: f64,
    pub cells: u64,
    pub layout: String,
    pub stats: [f64; 4],
    pub data: Vec<f64>,
    pub text: String,
}

impl Message {
    pub fn new(kind: Kind, step: u64, cells: usize, layout: &str, data: Vec<f64>) -> Self {
        Self {
            kind,
            step,
            time: 0.0,
            dt: 0.0,
            cells: cells as u64,
            layout: layout.into(),
            stats: [0.0; 4],
            data,
            text: String::new(),
        }
    }
}

pub use crate::util::fnv1a;

/// Bytes of the encoded message.
pub fn encoded_len(m: &Message) -> usize {
    HEADER + if m.kind == Kind::Error { m.text.len() } else { m.data.len() * 8 }
}

/// Encode into `buf` (cleared first; capacity is reused between steps), with the checksum.
pub fn encode_into(m: &Message, buf: &mut Vec<u8>) {
    buf.clear();
    buf.resize(encoded_len(m), 0);
    encode_to_slice(m, buf, true);
}

/// Encode into `buf[..encoded_len(m)]` (e.g. straight into a shared-memory slot);
/// `checksum = false` writes 0 in the checksum field.
pub fn encode_to_slice(m: &Message, buf: &mut [u8], checksum: bool) {
    let buf = &mut buf[..encoded_len(m)];
    buf[..8].copy_from_slice(MAGIC);
    buf[8..12].copy_from_slice(&VERSION.to_le_bytes());
    buf[12..16].copy_from_slice(&(m.kind as u32).to_le_bytes());
    buf[16..24].copy_from_slice(&m.step.to_le_bytes());
    buf[24..32].copy_from_slice(&m.time.to_le_bytes());
    buf[32..40].copy_from_slice(&m.dt.to_le_bytes());
    buf[40..48].copy_from_slice(&m.cells.to_le_bytes());
    let payload = buf.len() - HEADER;
    buf[48..56].copy_from_slice(&(payload as u64).to_le_bytes());
    let l = m.layout.as_bytes();
    buf[64..64 + l.len().min(32)].copy_from_slice(&l[..l.len().min(32)]);
    for (i, s) in m.stats.iter().enumerate() {
        buf[96 + 8 * i..104 + 8 * i].copy_from_slice(&s.to_le_bytes());
    }
    if m.kind == Kind::Error {
        buf[HEADER..].copy_from_slice(m.text.as_bytes());
    } else {
        put_f64s(&mut buf[HEADER..], &m.data);
    }
    let sum = if checksum { fnv1a(&buf[HEADER..]) } else { 0 };
    buf[56..64].copy_from_slice(&sum.to_le_bytes());
}

pub fn encode(m: &Message) -> Vec<u8> {
    let mut b = Vec::new();
    encode_into(m, &mut b);
    b
}

/// f64s to little-endian bytes: one memcpy on little-endian machines (megabytes per step).
fn put_f64s(out: &mut [u8], v: &[f64]) {
    #[cfg(target_endian = "little")]
    {
        // SAFETY: f64 has no padding and any byte pattern is a valid u8; the lengths match
        let bytes = unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, v.len() * 8) };
        out[..bytes.len()].copy_from_slice(bytes);
    }
    #[cfg(not(target_endian = "little"))]
    for (chunk, x) in out.chunks_exact_mut(8).zip(v) {
        chunk.copy_from_slice(&x.to_le_bytes());
    }
}

/// Little-endian bytes (a multiple of 8) to f64s, into `v` (its capacity reused).
fn get_f64s_into(b: &[u8], v: &mut Vec<f64>) {
    let n = b.len() / 8;
    v.resize(n, 0.0);
    #[cfg(target_endian = "little")]
    {
        // SAFETY: the destination holds exactly n * 8 bytes, and every bit pattern is an f64
        let dst = unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr() as *mut u8, n * 8) };
        dst.copy_from_slice(&b[..n * 8]);
    }
    #[cfg(not(target_endian = "little"))]
    for (x, c) in v.iter_mut().zip(b.chunks_exact(8)) {
        *x = f64::from_le_bytes(c.try_into().unwrap());
    }
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}
fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

/// Decode and validate (magic, version, length, checksum); errors name `where` and the cause.
pub fn decode(b: &[u8], place: &str) -> Result<Message, String> {
    let mut m = Message::new(Kind::Stop, 0, 0, "", Vec::new());
    decode_into(b, place, &mut m)?;
    Ok(m)
}

/// As [`decode`], reusing `m`'s buffers (no allocation per step once warm).
pub fn decode_into(b: &[u8], place: &str, m: &mut Message) -> Result<(), String> {
    if b.len() < HEADER {
        return Err(format!("{place}: truncated message ({} bytes; the header alone is {HEADER})", b.len()));
    }
    if &b[..8] != MAGIC {
        return Err(format!("{place}: not a foamdem exchange message (magic {:?})", String::from_utf8_lossy(&b[..8])));
    }
    let version = u32::from_le_bytes(b[8..12].try_into().unwrap());
    if version != VERSION {
        return Err(format!("{place}: wire format version {version}; this foamdem speaks version {VERSION}"));
    }
    let kind_raw = u32::from_le_bytes(b[12..16].try_into().unwrap());
    let kind = Kind::from_u32(kind_raw).ok_or(format!("{place}: unknown message kind {kind_raw}"))?;
    let payload = u64_at(b, 48) as usize;
    if b.len() < HEADER + payload {
        return Err(format!(
            "{place}: truncated message ({} payload bytes, the header announces {payload})",
            b.len() - HEADER
        ));
    }
    let body = &b[HEADER..HEADER + payload];
    let sum = u64_at(b, 56);
    if sum != 0 && fnv1a(body) != sum {
        return Err(format!("{place}: corrupted message (payload checksum mismatch)"));
    }
    if kind != Kind::Error && !payload.is_multiple_of(8) {
        return Err(format!("{place}: payload of {payload} bytes is not a whole number of f64"));
    }
    m.layout.clear();
    m.layout.push_str(String::from_utf8_lossy(&b[64..96]).trim_end_matches('\0'));
    m.stats = [f64_at(b, 96), f64_at(b, 104), f64_at(b, 112), f64_at(b, 120)];
    m.text.clear();
    if kind == Kind::Error {
        m.data.clear();
        m.text.push_str(&String::from_utf8_lossy(body));
    } else {
        get_f64s_into(body, &mut m.data);
    }
    (m.kind, m.step, m.time, m.dt, m.cells) = (kind, u64_at(b, 16), f64_at(b, 24), f64_at(b, 32), u64_at(b, 40));
    Ok(())
}
