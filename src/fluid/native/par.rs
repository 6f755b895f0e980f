//! Data-parallel helpers with fixed chunking: results never depend on the thread count.
//! Chunks are large (8192 cells: two tasks on a 16 x 64 x 16 grid), because waking the
//! pool costs ~10 us; only loops with ~10 operations per cell or more are worth it.

use rayon::prelude::*;

/// Elements per parallel task.
pub const CHUNK: usize = 8192;

/// out[c] = f(c) for every c.
#[inline]
pub fn fill(out: &mut [f64], f: impl Fn(usize) -> f64 + Sync) {
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(k, part)| {
        let base = k * CHUNK;
        for (o, v) in part.iter_mut().enumerate() {
            *v = f(base + o);
        }
    });
}

/// out[c] = f(c) for every c of `range`.
#[inline]
pub fn fill_range(out: &mut [f64], range: std::ops::Range<usize>, f: impl Fn(usize) -> f64 + Sync) {
    let base = range.start;
    out[range].par_chunks_mut(CHUNK).enumerate().for_each(|(k, part)| {
        let start = base + k * CHUNK;
        for (o, v) in part.iter_mut().enumerate() {
            *v = f(start + o);
        }
    });
}
