//! Exact box integrals of cell-constant fields over arbitrary, periodically wrapped boxes.
//!
//! A summed-volume table P (the 3-D prefix sum of the cell values, tiled periodically past
//! the box by the widest filter) gives the cumulative integral F(x, y, z) of the
//! piecewise-constant field; inside a cell F is exactly the trilinear interpolation of P at
//! the cell's corners. The integral over a box is then the signed sum of F at its eight
//! corners: 4 x 4 x 4 table reads per box and field, whatever the box size, so filtering
//! costs O(cells + particles) per filter size. [`box_integral_brute`] sums cell overlaps
//! directly, for tests.

/// Prefix sums of `fields` interleaved cell fields on a periodic grid, tiled by `margin`
/// cells per axis so that boxes up to `margin - 1` cells wide need no wrap at lookup.
#[derive(Clone, Debug)]
pub struct SummedVolumeTable {
    dims: [usize; 3],
    /// table points per axis (dims + margin + 1)
    points: [usize; 3],
    fields: usize,
    /// per-field cell mean, taken out before summing so that the table holds deviations
    /// only (uniform fields come back exactly; large boxes lose no digits to cancellation)
    mean: Vec<f64>,
    data: Vec<f64>,
}

impl SummedVolumeTable {
    /// `values[c * fields + f]` is field f in cell c (x fastest, then y, then z). Boxes up to
    /// `max_width` cells along each axis can be integrated.
    pub fn new(dims: [usize; 3], fields: usize, values: &[f64], max_width: [f64; 3]) -> Self {
        assert_eq!(values.len(), dims.iter().product::<usize>() * fields);
        let points = [0, 1, 2].map(|a| dims[a] + max_width[a].ceil() as usize + 2);
        let [px, py, pz] = points;
        let cells = values.len() / fields;
        let mean: Vec<f64> =
            (0..fields).map(|f| (0..cells).map(|c| values[c * fields + f]).sum::<f64>() / cells as f64).collect();
        let mut data = vec![0.0; px * py * pz * fields];
        let at = |i: usize, j: usize, k: usize| ((k * py + j) * px + i) * fields;
        // P[i][j][k] = sum over cells (i' < i, j' < j, k' < k) of the tiled field, built axis by axis
        for k in 1..pz {
            for j in 1..py {
                for i in 1..px {
                    let c = ((i - 1) % dims[0]) + dims[0] * (((j - 1) % dims[1]) + dims[1] * ((k - 1) % dims[2]));
                    let o = at(i, j, k);
                    for f in 0..fields {
                        data[o + f] = values[c * fields + f] - mean[f];
                    }
                }
            }
        }
        for k in 0..pz {
            for j in 0..py {
                for i in 1..px {
                    let (o, p) = (at(i, j, k), at(i - 1, j, k));
                    for f in 0..fields {
                        data[o + f] += data[p + f];
                    }
                }
            }
        }
        for k in 0..pz {
            for j in 1..py {
                for i in 0..px {
                    let (o, p) = (at(i, j, k), at(i, j - 1, k));
                    for f in 0..fields {
                        data[o + f] += data[p + f];
                    }
                }
            }
        }
        for k in 1..pz {
            for j in 0..py {
                for i in 0..px {
                    let (o, p) = (at(i, j, k), at(i, j, k - 1));
                    for f in 0..fields {
                        data[o + f] += data[p + f];
                    }
                }
            }
        }
        Self { dims, points, fields, mean, data }
    }

    pub fn fields(&self) -> usize {
        self.fields
    }

    /// Integral over the box [lo, lo + width) in cell units (cell volume = 1), wrapped
    /// periodically, added into `out` (length `fields`).
    #[inline]
    pub fn box_integral(&self, lo: [f64; 3], width: [f64; 3], out: &mut [f64]) {
        // per axis the four table points and signed weights of F(hi) - F(lo)
        let mut idx = [[0usize; 4]; 3];
        let mut w = [[0.0f64; 4]; 3];
        for a in 0..3 {
            let n = self.dims[a] as f64;
            let start = lo[a].rem_euclid(n);
            let end = start + width[a];
            debug_assert!(end < (self.points[a] - 1) as f64, "box wider than the table margin");
            let (i0, f0) = (start.floor(), start - start.floor());
            let (i1, f1) = (end.floor(), end - end.floor());
            idx[a] = [i0 as usize, i0 as usize + 1, i1 as usize, i1 as usize + 1];
            w[a] = [-(1.0 - f0), -f0, 1.0 - f1, f1];
        }
        let f = self.fields;
        let volume = width[0] * width[1] * width[2];
        for q in 0..f {
            out[q] += self.mean[q] * volume;
        }
        for (kk, &k) in idx[2].iter().enumerate() {
            for (jj, &j) in idx[1].iter().enumerate() {
                let wjk = w[2][kk] * w[1][jj];
                if wjk == 0.0 {
                    continue;
                }
                let row = (k * self.points[1] + j) * self.points[0];
                for (ii, &i) in idx[0].iter().enumerate() {
                    let wi = wjk * w[0][ii];
                    if wi == 0.0 {
                        continue;
                    }
                    let o = (row + i) * f;
                    for q in 0..f {
                        out[q] += wi * self.data[o + q];
                    }
                }
            }
        }
    }
}

/// The same integral by summing each cell's overlap with the wrapped box: O(cells), for tests.
pub fn box_integral_brute(dims: [usize; 3], fields: usize, values: &[f64], lo: [f64; 3], width: [f64; 3]) -> Vec<f64> {
    // overlap along one axis of cell c (at [c, c+1)) with the periodic images of [lo, lo+w)
    let overlap = |a: usize, c: usize| -> f64 {
        let n = dims[a] as f64;
        let (s, e) = (lo[a], lo[a] + width[a]);
        let first = ((s - (c as f64 + 1.0)) / n).floor() as i64;
        let last = ((e - c as f64) / n).ceil() as i64;
        let mut sum = 0.0;
        for m in first..=last {
            let (c0, c1) = (c as f64 + m as f64 * n, c as f64 + 1.0 + m as f64 * n);
            sum += (e.min(c1) - s.max(c0)).max(0.0);
        }
        sum
    };
    let ox: Vec<f64> = (0..dims[0]).map(|c| overlap(0, c)).collect();
    let oy: Vec<f64> = (0..dims[1]).map(|c| overlap(1, c)).collect();
    let oz: Vec<f64> = (0..dims[2]).map(|c| overlap(2, c)).collect();
    let mut out = vec![0.0; fields];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let v = ox[i] * oy[j] * oz[k];
                if v > 0.0 {
                    let c = i + dims[0] * (j + dims[1] * k);
                    for f in 0..fields {
                        out[f] += v * values[c * fields + f];
                    }
                }
            }
        }
    }
    out
}
