//! `foamdem bench ...`: fixed, reproducible workloads timed in-process, with the peer
//! scripts under scripts/ running the same case. CI never times anything.

pub mod coupled;
pub mod dem;
pub mod exchange;
pub mod filter;
pub mod fluid;
pub mod mapping;

/// Peak resident memory of this process (bytes), from /proc/self/status (VmHWM).
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
