//! Small shared algorithms.

/// Stable counting sort of items by bucket: returns (start, order) with the items of
/// bucket b at order[start[b]..start[b + 1]], in their original order.
pub fn counting_sort(bucket_of: &[u32], buckets: usize) -> (Vec<u32>, Vec<u32>) {
    // counts, then their exclusive prefix sum with the running total in a register (an
    // in-place `start[b + 1] += start[b]` waits on the store of the step before)
    let mut start = vec![0u32; buckets + 1];
    for &b in bucket_of {
        start[b as usize] += 1;
    }
    let mut total = 0u32;
    for s in start.iter_mut() {
        let count = *s;
        *s = total;
        total += count;
    }
    // start[b] serves as bucket b's write cursor, which ends at start[b + 1]; shifting
    // the array by one afterwards restores the starts (no second array of buckets)
    let mut order = vec![0u32; bucket_of.len()];
    for (i, &b) in bucket_of.iter().enumerate() {
        let cursor = &mut start[b as usize];
        order[*cursor as usize] = i as u32;
        *cursor += 1;
    }
    start.copy_within(0..buckets, 1);
    start[0] = 0;
    (start, order)
}

/// Mean of a series and the standard error of that mean from `blocks` contiguous blocks
/// (clamped to the series length; NaN error with fewer than two blocks).
pub fn block_mean(series: &[f64], blocks: usize) -> (f64, f64) {
    let mean = series.iter().sum::<f64>() / series.len().max(1) as f64;
    let blocks = blocks.min(series.len()).max(1);
    let len = series.len() / blocks;
    if len == 0 || blocks < 2 {
        return (mean, f64::NAN);
    }
    let means: Vec<f64> =
        (0..blocks).map(|b| series[b * len..(b + 1) * len].iter().sum::<f64>() / len as f64).collect();
    let m = means.iter().sum::<f64>() / blocks as f64;
    let var = means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / ((blocks - 1) * blocks) as f64;
    (mean, var.sqrt())
}

/// [`block_mean`] of the second half of a per-step series: the usual estimate for a time
/// series whose first half is development.
pub fn second_half_mean(series: &[f64], blocks: usize) -> (f64, f64) {
    block_mean(&series[series.len() / 2..], blocks)
}

/// Whether the second half of `series` still drifts: the means of its two quarters (block
/// errors from `blocks / 2` blocks each) differ by more than three combined errors. Then
/// the block error of the second half understates the uncertainty of its mean. Returns the
/// difference in combined errors (NaN when too short to tell).
pub fn second_half_drift(series: &[f64], blocks: usize) -> f64 {
    let half = &series[series.len() / 2..];
    let (a, b) = half.split_at(half.len() / 2);
    let k = (blocks / 2).max(2);
    let ((ma, ea), (mb, eb)) = (block_mean(a, k), block_mean(b, k));
    (mb - ma).abs() / (ea * ea + eb * eb).sqrt()
}

/// The checksum of the exchange payloads, checkpoints and snapshots: FNV-1a 64 over little-endian 64-bit words in four interleaved
/// lanes (fast enough for megabytes per step), tail bytes into lane 0, lanes folded with
/// FNV-1a; never 0 (0 marks "not computed").
pub fn fnv1a(bytes: &[u8]) -> u64 {
    const BASIS: u64 = 1469598103934665603;
    const PRIME: u64 = 1099511628211;
    let mut lane = [BASIS, BASIS ^ 1, BASIS ^ 2, BASIS ^ 3];
    let words = bytes.chunks_exact(32);
    let tail = words.remainder();
    for c in words {
        for k in 0..4 {
            let w = u64::from_le_bytes(c[8 * k..8 * k + 8].try_into().unwrap());
            lane[k] = (lane[k] ^ w).wrapping_mul(PRIME);
        }
    }
    for (k, w) in tail.chunks(8).enumerate() {
        let mut b = [0u8; 8];
        b[..w.len()].copy_from_slice(w);
        lane[k] = (lane[k] ^ u64::from_le_bytes(b)).wrapping_mul(PRIME);
    }
    let mut h = BASIS ^ bytes.len() as u64;
    for l in lane {
        h = (h ^ l).wrapping_mul(PRIME);
    }
    h.max(1)
}

/// A run-time-selectable model (a drag law, a mapping kernel): its scene name and its
/// constructor. Models are listed in one table per kind, so adding one is its file and one
/// table entry; a scene stores the checked choice, not a name to look up again.
pub struct Choice<T: ?Sized + 'static> {
    pub name: &'static str,
    pub build: fn() -> Box<T>,
}

impl<T: ?Sized + 'static> Choice<T> {
    /// The entry of `table` named `name`.
    pub fn find(table: &'static [Choice<T>], name: &str) -> Option<&'static Choice<T>> {
        table.iter().find(|c| c.name == name)
    }

    /// The names of `table`, for messages ("one of ...").
    pub fn names(table: &'static [Choice<T>]) -> Vec<&'static str> {
        table.iter().map(|c| c.name).collect()
    }
}

impl<T: ?Sized> std::fmt::Debug for Choice<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

impl<T: ?Sized> std::fmt::Display for Choice<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

impl<T: ?Sized> PartialEq for Choice<T> {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

/// Complementary error function, fractional error below 1.2e-7 everywhere (the Chebyshev
/// fit of Press et al., Numerical Recipes, 2nd ed., section 6.2). Used for the share of a
/// truncated lognormal size distribution, where that accuracy is ample.
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let c = [
        -1.26551223,
        1.00002368,
        0.37409196,
        0.09678418,
        -0.18628806,
        0.27886807,
        -1.13520398,
        1.48851587,
        -0.82215223,
        0.17087277,
    ];
    let poly = c.iter().rev().fold(0.0, |acc, &k| acc * t + k);
    let r = t * (-z * z + poly).exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn counting_sort_is_stable() {
        let (start, order) = super::counting_sort(&[2, 0, 2, 1, 0], 3);
        assert_eq!(start, vec![0, 2, 3, 5]);
        assert_eq!(order, vec![1, 4, 3, 0, 2]);
    }

    #[test]
    fn second_half_mean_and_block_error() {
        // second half [1, 2, 3, 4]: mean 2.5; blocks [1, 2] and [3, 4] have means 1.5 and
        // 3.5, so the standard error is sqrt(((1)^2 + (1)^2) / (1 * 2)) = 1
        let (m, se) = super::second_half_mean(&[9.0, 9.0, 9.0, 9.0, 1.0, 2.0, 3.0, 4.0], 2);
        assert!((m - 2.5).abs() < 1e-15 && (se - 1.0).abs() < 1e-15, "{m} {se}");
        assert!(super::second_half_mean(&[1.0, 2.0], 10).1.is_nan());
    }

    #[test]
    fn a_drifting_signal_is_told_from_a_stationary_one() {
        // a ramp drifts; an alternating signal about a constant does not
        let ramp: Vec<f64> = (0..400).map(|i| i as f64).collect();
        let flat: Vec<f64> = (0..400).map(|i| 1.0 + if i % 2 == 0 { 0.1 } else { -0.1 } * ((i % 7) as f64)).collect();
        assert!(super::second_half_drift(&ramp, 10) > 3.0);
        assert!(super::second_half_drift(&flat, 10) < 3.0);
    }

    #[test]
    fn erfc_against_tabulated_values() {
        // Abramowitz & Stegun table 7.1: erf(0.5) = 0.5204998778, erf(1) = 0.8427007929,
        // erf(2) = 0.9953222650
        for (x, erf) in [(0.0, 0.0), (0.5, 0.5204998778), (1.0, 0.8427007929), (2.0, 0.9953222650)] {
            let (p, m) = (super::erfc(x), super::erfc(-x));
            assert!(((1.0 - erf) - p).abs() <= 1.2e-7 * (1.0 - erf), "erfc({x}) = {p}");
            assert!(((1.0 + erf) - m).abs() <= 1.2e-7 * (1.0 + erf), "erfc(-{x}) = {m}");
        }
    }
}
