//! The two transports of the wire format ([`super::wire`]): files renamed into place, and
//! a memory-mapped file with sequence counters. Both move the same bytes, so runs over
//! either are bitwise identical.
//!
//! Waiting spins (yielding the core) for up to 2 ms, so a fast peer's answer costs no
//! wake-up latency, then sleeps 50 us between checks; every 10 ms it asks `alive` whether the peer still runs and gives up after the
//! timeout. Neither side ever sleeps for whole seconds.

use super::wire::{self, Message, HEADER};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Transport {
    File,
    Shm,
}

impl Transport {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "file" => Some(Self::File),
            "shm" => Some(Self::Shm),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Self::File => "file",
            Self::Shm => "shm",
        }
    }
}

/// Which way a transport sends: foamdem writes "to fluid" and reads "from fluid"; the
/// peer (foamdemFoam, or the echo peer of `foamdem bench exchange`) the other way round.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Foamdem,
    Fluid,
}

pub trait Exchange: Send {
    fn send(&mut self, m: &Message) -> Result<(), String> {
        let t0 = Instant::now();
        let mut buf = std::mem::take(self.buffer());
        wire::encode_into(m, &mut buf);
        let r = self.send_bytes(&buf);
        *self.buffer() = buf;
        self.add_busy(t0.elapsed().as_secs_f64());
        r
    }
    /// Put encoded bytes on the wire as they are.
    fn send_bytes(&mut self, bytes: &[u8]) -> Result<(), String>;
    /// the reusable encoding buffer
    fn buffer(&mut self) -> &mut Vec<u8>;
    fn add_busy(&mut self, seconds: f64);
    /// Blocks for the next message; `alive` is polled every 10 ms while waiting.
    fn receive(&mut self, alive: &mut dyn FnMut() -> Result<(), String>) -> Result<Message, String> {
        let mut m = Message::new(wire::Kind::Stop, 0, 0, "", Vec::new());
        self.receive_into(alive, &mut m)?;
        Ok(m)
    }
    /// As `receive`, into `m` (its buffers reused: no allocation per step).
    fn receive_into(&mut self, alive: &mut dyn FnMut() -> Result<(), String>, m: &mut Message) -> Result<(), String>;
    /// Seconds spent encoding, writing, reading and decoding (not waiting for the peer).
    fn busy_seconds(&self) -> f64;
    /// What the peer needs to find us: the folder (file) or the mapped file (shm).
    fn address(&self) -> &Path;
}

/// Wait until `ready()` or fail: spin ~50 us, then sleep 50 us per check.
fn wait(
    timeout: Duration,
    what: &str,
    mut ready: impl FnMut() -> Result<bool, String>,
    alive: &mut dyn FnMut() -> Result<(), String>,
) -> Result<(), String> {
    let start = Instant::now();
    let mut last_alive = start;
    loop {
        if ready()? {
            return Ok(());
        }
        let now = Instant::now();
        let waited = now - start;
        // spin (yielding) for up to 2 ms: a peer that answers within that costs no
        // wake-up latency; longer waits (the OpenFOAM solve) sleep in 50 us steps
        if waited < Duration::from_millis(2) {
            std::hint::spin_loop();
            std::thread::yield_now();
            continue;
        }
        if now - last_alive > Duration::from_millis(10) {
            alive()?;
            last_alive = now;
            if waited > timeout {
                return Err(format!("no {what} within {:.0} s (the peer stalls)", timeout.as_secs_f64()));
            }
        }
        std::thread::sleep(Duration::from_micros(50));
    }
}

pub struct FileExchange {
    dir: PathBuf,
    outgoing: PathBuf,
    incoming: PathBuf,
    timeout: Duration,
    buf: Vec<u8>,
    busy: f64,
}

impl FileExchange {
    pub fn new(dir: &Path, side: Side, timeout: Duration) -> Result<Self, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let (to, from) = (dir.join("to_fluid.bin"), dir.join("from_fluid.bin"));
        let (outgoing, incoming) = match side {
            Side::Foamdem => (to, from),
            Side::Fluid => (from, to),
        };
        if side == Side::Foamdem {
            // leftovers of an earlier run would be read as this run's messages
            for p in [&outgoing, &incoming] {
                let _ = std::fs::remove_file(p);
            }
        }
        Ok(Self { dir: dir.to_path_buf(), outgoing, incoming, timeout, buf: Vec::new(), busy: 0.0 })
    }
}

impl Exchange for FileExchange {
    fn send_bytes(&mut self, bytes: &[u8]) -> Result<(), String> {
        let tmp = self.outgoing.with_extension("bin.tmp");
        std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, &self.outgoing).map_err(|e| format!("{}: {e}", self.outgoing.display()))
    }
    fn buffer(&mut self) -> &mut Vec<u8> {
        &mut self.buf
    }
    fn add_busy(&mut self, seconds: f64) {
        self.busy += seconds;
    }

    fn receive_into(&mut self, alive: &mut dyn FnMut() -> Result<(), String>, out: &mut Message) -> Result<(), String> {
        let path = self.incoming.clone();
        let mut bytes = None;
        let mut t_read = 0.0;
        wait(
            self.timeout,
            "message",
            || match std::fs::read(&path) {
                Ok(b) => {
                    let t0 = Instant::now();
                    std::fs::remove_file(&path).map_err(|e| format!("{}: {e}", path.display()))?;
                    bytes = Some(b);
                    t_read = t0.elapsed().as_secs_f64();
                    Ok(true)
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
                Err(e) => Err(format!("{}: {e}", path.display())),
            },
            alive,
        )?;
        let t0 = Instant::now();
        let m = wire::decode_into(&bytes.unwrap(), &path.display().to_string(), out);
        self.busy += t_read + t0.elapsed().as_secs_f64();
        m
    }

    fn busy_seconds(&self) -> f64 {
        self.busy
    }
    fn address(&self) -> &Path {
        &self.dir
    }
}

/// Page 0 of the mapped file: magic, then the offsets of the two slots.
const SHM_MAGIC: &[u8; 8] = b"FDXSHM01";
const PAGE: usize = 4096;

pub struct ShmExchange {
    path: PathBuf,
    map: memmap2::MmapMut,
    outgoing: usize,
    incoming: usize,
    sent: u64,
    received: u64,
    timeout: Duration,
    buf: Vec<u8>,
    busy: f64,
    owner: bool,
}

fn round_up(n: usize) -> usize {
    n.div_ceil(PAGE) * PAGE
}

impl ShmExchange {
    /// foamdem creates the file, sized for `cells`: to-fluid slot (eps, K, S) and
    /// from-fluid slot (U, grad p, p_dyn, or an error text), each also large enough for a
    /// checkpoint of `checkpoint_values` f64 (0: none travels).
    pub fn create(path: &Path, cells: usize, checkpoint_values: usize, timeout: Duration) -> Result<Self, String> {
        let to_cap = round_up(64 + HEADER + (5 * cells).max(checkpoint_values) * 8);
        let from_cap = round_up(64 + HEADER + ((7 * cells).max(checkpoint_values) * 8).max(PAGE));
        let size = PAGE + to_cap + from_cap;
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        f.set_len(size as u64).map_err(|e| format!("{}: {e}", path.display()))?;
        // SAFETY: the file is ours and stays mapped for the exchange's life; the peer writes
        // only its own slot and publishes it through the atomic counter
        let mut map = unsafe { memmap2::MmapMut::map_mut(&f) }.map_err(|e| format!("{}: {e}", path.display()))?;
        map[..8].copy_from_slice(SHM_MAGIC);
        map[8..16].copy_from_slice(&(PAGE as u64).to_le_bytes());
        map[16..24].copy_from_slice(&((PAGE + to_cap) as u64).to_le_bytes());
        Ok(Self {
            path: path.to_path_buf(),
            map,
            outgoing: PAGE,
            incoming: PAGE + to_cap,
            sent: 0,
            received: 0,
            timeout,
            buf: Vec::new(),
            busy: 0.0,
            owner: true,
        })
    }

    /// The peer's side of an existing file.
    pub fn open(path: &Path, timeout: Duration) -> Result<Self, String> {
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        // SAFETY: as in `create`
        let map = unsafe { memmap2::MmapMut::map_mut(&f) }.map_err(|e| format!("{}: {e}", path.display()))?;
        if map.len() < PAGE || &map[..8] != SHM_MAGIC {
            return Err(format!("{}: not a foamdem shared-memory exchange", path.display()));
        }
        let to = u64::from_le_bytes(map[8..16].try_into().unwrap()) as usize;
        let from = u64::from_le_bytes(map[16..24].try_into().unwrap()) as usize;
        Ok(Self {
            path: path.to_path_buf(),
            map,
            outgoing: from,
            incoming: to,
            sent: 0,
            received: 0,
            timeout,
            buf: Vec::new(),
            busy: 0.0,
            owner: false,
        })
    }

    fn counter(&self, slot: usize) -> &AtomicU64 {
        // SAFETY: slots start on page boundaries of a live mapping; AtomicU64 has the
        // alignment and size of u64, and the peer accesses the word only atomically
        unsafe { &*(self.map.as_ptr().add(slot) as *const AtomicU64) }
    }

    fn capacity(&self, slot: usize) -> usize {
        let end =
            if slot < self.incoming.max(self.outgoing) { self.incoming.max(self.outgoing) } else { self.map.len() };
        end - slot - 64
    }
}

impl Exchange for ShmExchange {
    /// Straight into the slot, without a checksum: the counter publishes whole messages.
    fn send(&mut self, m: &Message) -> Result<(), String> {
        let t0 = Instant::now();
        let len = wire::encoded_len(m);
        let cap = self.capacity(self.outgoing);
        if len > cap {
            return Err(format!("shared-memory slot of {cap} bytes is too small for a {len}-byte message"));
        }
        let at = self.outgoing + 64;
        wire::encode_to_slice(m, &mut self.map[at..at + len], false);
        self.sent += 1;
        self.counter(self.outgoing).store(self.sent, Ordering::Release);
        self.busy += t0.elapsed().as_secs_f64();
        Ok(())
    }
    fn send_bytes(&mut self, bytes: &[u8]) -> Result<(), String> {
        let cap = self.capacity(self.outgoing);
        if bytes.len() > cap {
            return Err(format!("shared-memory slot of {cap} bytes is too small for a {}-byte message", bytes.len()));
        }
        let at = self.outgoing + 64;
        self.map[at..at + bytes.len()].copy_from_slice(bytes);
        self.sent += 1;
        self.counter(self.outgoing).store(self.sent, Ordering::Release);
        Ok(())
    }
    fn buffer(&mut self) -> &mut Vec<u8> {
        &mut self.buf
    }
    fn add_busy(&mut self, seconds: f64) {
        self.busy += seconds;
    }

    fn receive_into(&mut self, alive: &mut dyn FnMut() -> Result<(), String>, out: &mut Message) -> Result<(), String> {
        let want = self.received + 1;
        let slot = self.incoming;
        {
            let counter = self.counter(slot);
            wait(self.timeout, "message", || Ok(counter.load(Ordering::Acquire) >= want), alive)?;
        }
        let t0 = Instant::now();
        self.received = want;
        let at = slot + 64;
        let cap = self.capacity(slot);
        let announced = u64::from_le_bytes(self.map[at + 48..at + 56].try_into().unwrap()) as usize;
        let len = (HEADER + announced).min(cap);
        let m = wire::decode_into(&self.map[at..at + len], "shared memory", out);
        self.busy += t0.elapsed().as_secs_f64();
        m
    }

    fn busy_seconds(&self) -> f64 {
        self.busy
    }
    fn address(&self) -> &Path {
        &self.path
    }
}

impl Drop for ShmExchange {
    fn drop(&mut self) {
        if self.owner {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}
