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
}
