//! Small shared algorithms.

/// Stable counting sort of items by bucket: returns (start, order) with the items of
/// bucket b at order[start[b]..start[b + 1]], in their original order.
pub fn counting_sort(bucket_of: &[u32], buckets: usize) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; buckets + 1];
    for &b in bucket_of {
        start[b as usize + 1] += 1;
    }
    for b in 0..buckets {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; bucket_of.len()];
    for (i, &b) in bucket_of.iter().enumerate() {
        order[fill[b as usize] as usize] = i as u32;
        fill[b as usize] += 1;
    }
    (start, order)
}

#[cfg(test)]
mod tests {
    #[test]
    fn counting_sort_is_stable() {
        let (start, order) = super::counting_sort(&[2, 0, 2, 1, 0], 3);
        assert_eq!(start, vec![0, 2, 3, 5]);
        assert_eq!(order, vec![1, 4, 3, 0, 2]);
    }
}
