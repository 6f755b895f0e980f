//! Data-parallel helpers with fixed chunking: results never depend on the thread count
//! (reductions add fixed chunks in a fixed order).

use rayon::prelude::*;

/// Elements per parallel task.
pub const CHUNK: usize = 2048;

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

/// sum_c a[c] b[c], chunk sums added in order.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let parts: Vec<f64> =
        a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)).map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum()).collect();
    parts.iter().sum()
}

/// y += alpha x
#[inline]
pub fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
        for (y, x) in y.iter_mut().zip(x) {
            *y += alpha * x;
        }
    });
}
