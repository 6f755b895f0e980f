//! Particle-grid mapping: volume conservation, kernel moments, interpolation exactness and
//! continuity across the periodic wrap, corners, thread independence, coupling sums.

use foamdem::mapping::kernel::quartic_cdf;
use foamdem::mapping::*;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::f64::consts::PI;

fn kernels() -> Vec<Box<dyn Kernel>> {
    KERNELS.iter().map(|c| (c.build)()).collect()
}

fn volume(r: f64) -> f64 {
    4.0 / 3.0 * PI * r.powi(3)
}

/// 1e5 random particles per scheme, radii from a tenth of a cell to 2.5 cells (larger
/// than a cell), in a periodic box and in a box with walls: the deposited solid volume
/// equals the particles' volume to round-off, and so does every single particle's.
#[test]
fn every_scheme_conserves_particle_volume() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    for periodic in [[true; 3], [true, false, true]] {
        let grid = Grid::new(Vector3::new(1.0, 2.0, 0.8), [10, 16, 8], periodic);
        let h = grid.cell.x;
        let n = 100_000;
        let pos: Vec<Vector3<f64>> = (0..n)
            .map(|_| Vector3::new(rng.gen::<f64>() * 1.0, rng.gen::<f64>() * 2.0, rng.gen::<f64>() * 0.8))
            .collect();
        let rad: Vec<f64> = (0..n).map(|_| h * (0.1 + 2.4 * rng.gen::<f64>())).collect();
        let total: f64 = rad.iter().map(|&r| volume(r)).sum();
        for k in kernels() {
            let f = deposit(&grid, k.as_ref(), &ParticleSample { position: &pos, radius: &rad, beta: &[], slip: &[] });
            let got: f64 = f.solid_fraction.iter().sum::<f64>() * grid.cell_volume();
            assert!((got - total).abs() < 1e-12 * total, "{}: {got} vs {total}", k.name());
            // single particles, including exact corners of the periodic box
            for (x, r) in
                [(Vector3::zeros(), 0.3 * h), (Vector3::new(1.0 - 1e-15, 2.0 - 1e-15, 0.0), 2.2 * h), (pos[7], rad[7])]
            {
                let one =
                    deposit(&grid, k.as_ref(), &ParticleSample { position: &[x], radius: &[r], beta: &[], slip: &[] });
                let v: f64 = one.solid_fraction.iter().sum::<f64>() * grid.cell_volume();
                assert!((v - volume(r)).abs() < 1e-14 * volume(r), "{} at {x:?}", k.name());
            }
        }
    }
}

/// Zeroth and second moments of the quartic kernel: 1 and r^2/7 per axis. Measured on a
/// fine grid, where the cell weights sample the kernel: sum w (x_c - x)^2 = r^2/7 + h^2/12
/// (the variance of the position within a cell adds h^2/12).
#[test]
fn quartic_kernel_moments() {
    let r = 1.0;
    let h = 1e-3;
    let x = 0.123_456_7;
    let w = Quartic.weights_1d(x, r, 0.2); // coarse: zeroth moment only
    assert!((w.cells().map(|c| c.1).sum::<f64>() - 1.0).abs() < 1e-15);
    // fine grid, by hand from the closed form: each cell's weight = C(u_hi) - C(u_lo)
    let mut m0 = 0.0;
    let mut m2 = 0.0;
    let first = ((x - r) / h).floor() as i64;
    let last = ((x + r) / h).floor() as i64;
    for c in first..=last {
        let (lo, hi) = (c as f64 * h, (c + 1) as f64 * h);
        let wc = quartic_cdf((hi - x) / r) - quartic_cdf((lo - x) / r);
        let xc = 0.5 * (lo + hi);
        m0 += wc;
        m2 += wc * (xc - x).powi(2);
    }
    assert!((m0 - 1.0).abs() < 1e-12);
    assert!((m2 - (r * r / 7.0 + h * h / 12.0)).abs() < 1e-9, "second moment {m2}");
    // the kernel's own weights are those closed-form cell integrals (on a grid of 15 cells
    // across the support, within the kernel's 16-cell limit)
    let hk = 2.0 * r / 14.5;
    let k = Quartic.weights_1d(x, r, hk);
    for (c, wk) in k.cells() {
        let (lo, hi) = (c as f64 * hk, (c + 1) as f64 * hk);
        let by_hand = quartic_cdf((hi - x) / r) - quartic_cdf((lo - x) / r);
        assert!((wk - by_hand).abs() < 1e-15, "cell {c}: {wk} vs {by_hand}");
    }
    // C(-1) = 0, C(0) = 1/2, C(1) = 1: 1/2 + 15/16 (1 - 2/3 + 1/5) = 1/2 + 15/16 * 8/15
    assert_eq!(quartic_cdf(-1.0), 0.0);
    assert_eq!(quartic_cdf(0.0), 0.5);
    assert!((quartic_cdf(1.0) - 1.0).abs() < 1e-16);
}

/// Linear fields are interpolated exactly away from the wrap, and periodic fields
/// continuously across it.
#[test]
fn interpolation_exact_for_linear_fields_and_continuous_across_the_wrap() {
    let grid = Grid::new(Vector3::new(1.0, 1.0, 1.0), [8, 8, 8], [true; 3]);
    let b = Vector3::new(1.5, 0.25, -0.75);
    let mut lin = vec![0.0; grid.n_cells()];
    let mut per = vec![0.0; grid.n_cells()];
    for k in 0..8 {
        for j in 0..8 {
            for i in 0..8 {
                let c = grid.centre(i, j, k);
                lin[grid.index(i, j, k)] = 0.7 + b.dot(&c);
                per[grid.index(i, j, k)] = (2.0 * PI * c.x).sin() + (2.0 * PI * c.z).cos();
            }
        }
    }
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    // away from the wrap: inside the hull of the cell centres [h/2, 1 - h/2]
    let pts: Vec<Vector3<f64>> =
        (0..1000).map(|_| Vector3::from_fn(|_, _| 0.0625 + 0.875 * rng.gen::<f64>())).collect();
    let got = interpolate_scalars(&grid, &lin, &pts);
    for (x, g) in pts.iter().zip(&got) {
        assert!((g - (0.7 + b.dot(x))).abs() < 1e-13, "{g} at {x:?}");
    }
    // across x = 0 = 1: values on both sides agree as they approach the face
    for eps in [1e-3, 1e-6, 1e-9] {
        let l = interpolate_scalars(&grid, &per, &[Vector3::new(1.0 - eps, 0.4, 0.3)])[0];
        let r = interpolate_scalars(&grid, &per, &[Vector3::new(eps, 0.4, 0.3)])[0];
        assert!((l - r).abs() < 20.0 * eps, "jump {} at eps {eps}", (l - r).abs());
    }
    // and the wrapped stencil of a point on the face mixes the first and last cells equally
    let x = Vector3::new(0.0, 0.0625, 0.0625);
    let v = interpolate_scalars(&grid, &per, &[x])[0];
    let expected = 0.5 * (per[grid.index(0, 0, 0)] + per[grid.index(7, 0, 0)]);
    assert!((v - expected).abs() < 1e-15);
}

/// A particle centred on a corner of the periodic box: trilinear and quartic split it
/// equally over the 8 corner cells.
#[test]
fn particle_on_a_periodic_corner() {
    let grid = Grid::new(Vector3::new(1.0, 1.0, 1.0), [5, 5, 5], [true; 3]);
    for k in [&Trilinear as &dyn Kernel, &Quartic] {
        let r = 0.05; // smaller than the cell (0.2): the quartic support fits the 8 cells
        let f =
            deposit(&grid, k, &ParticleSample { position: &[Vector3::zeros()], radius: &[r], beta: &[], slip: &[] });
        let eighth = volume(r) / grid.cell_volume() / 8.0;
        for (i, j, l) in [(0, 0, 0), (4, 0, 0), (0, 4, 0), (0, 0, 4), (4, 4, 0), (4, 0, 4), (0, 4, 4), (4, 4, 4)] {
            let s = f.solid_fraction[grid.index(i, j, l)];
            assert!((s - eighth).abs() < 1e-15, "{}: corner cell ({i},{j},{l}) has {s}, expected {eighth}", k.name());
        }
    }
}

/// K and S are assembled from the same weights: their cell sums equal the particle sums
/// sum_i V_i beta_i and sum_i V_i beta_i (v_i - u_i); and the result is bitwise the same
/// on 1 and 2 threads.
#[test]
fn coupling_fields_sums_and_thread_independence() {
    let grid = Grid::new(Vector3::new(1.0, 4.0, 1.0), [16, 64, 16], [true; 3]);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    let n = 50_000;
    let pos: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(rng.gen(), 4.0 * rng.gen::<f64>(), rng.gen())).collect();
    let rad = vec![0.01; n];
    let beta: Vec<f64> = (0..n).map(|_| 1e5 * (0.5 + rng.gen::<f64>())).collect();
    let slip: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(rng.gen::<f64>() - 0.5, rng.gen(), 0.1)).collect();
    let sample = ParticleSample { position: &pos, radius: &rad, beta: &beta, slip: &slip };
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| deposit(&grid, &Quartic, &sample))
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a, b, "deposit differs between 1 and 2 threads");
    let vc = grid.cell_volume();
    let k_sum: f64 = a.implicit.iter().sum::<f64>() * vc;
    let k_exp: f64 = (0..n).map(|i| volume(rad[i]) * beta[i]).sum();
    assert!((k_sum - k_exp).abs() < 1e-12 * k_exp);
    let a_sum: Vector3<f64> = a.explicit_slip.iter().sum::<Vector3<f64>>() * vc;
    let a_exp: Vector3<f64> = (0..n).map(|i| slip[i] * (volume(rad[i]) * beta[i])).sum();
    assert!((a_sum - a_exp).norm() < 1e-12 * a_exp.norm());
    // S = A + K u: for a uniform gas velocity the source sum gains K_total u
    let u = vec![Vector3::new(0.0, 0.2, 0.0); grid.n_cells()];
    let s_sum: Vector3<f64> = a.explicit_source(&u).iter().sum::<Vector3<f64>>() * vc;
    assert!((s_sum - (a_exp + Vector3::new(0.0, 0.2, 0.0) * k_exp)).norm() < 1e-12 * s_sum.norm());
    // void fraction: 1 - solid fraction, mean = 1 - total solid volume / box
    let mean_eps = a.void_fraction.iter().sum::<f64>() / grid.n_cells() as f64;
    let solid: f64 = rad.iter().map(|&r| volume(r)).sum::<f64>() / 4.0;
    assert!((mean_eps - (1.0 - solid)).abs() < 1e-12);
}

/// The packed gas table the coupled substeps read (one record per cell) gives, at every
/// position, bitwise what the three separate trilinear interpolations of u, grad p and eps
/// give: periodic and walled axes, positions anywhere in the box and on its faces.
#[test]
fn packed_gas_table_equals_the_separate_interpolations_bitwise() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    for periodic in [[true; 3], [false, true, false]] {
        let length = Vector3::new(1.0, 2.0, 0.8);
        let grid = Grid::new(length, [5, 12, 4], periodic);
        let n = grid.n_cells();
        let mut vector = || -> Vec<Vector3<f64>> {
            (0..n)
                .map(|_| Vector3::new(rng.gen::<f64>() - 0.5, rng.gen::<f64>() - 0.5, rng.gen::<f64>() - 0.5))
                .collect()
        };
        let (u, g) = (vector(), vector());
        let eps: Vec<f64> = (0..n).map(|_| 0.4 + 0.6 * rng.gen::<f64>()).collect();
        let mut x: Vec<Vector3<f64>> = (0..20_000)
            .map(|_| {
                Vector3::new(rng.gen::<f64>() * length.x, rng.gen::<f64>() * length.y, rng.gen::<f64>() * length.z)
            })
            .collect();
        x.extend([Vector3::zeros(), length, Vector3::new(0.0, length.y, 0.5 * length.z)]);
        let mut table = CornerTable::default();
        table.fill(&grid, &u, &g, &eps);
        let (iu, ig, ie) = (
            interpolate_vectors(&grid, &u, &x),
            interpolate_vectors(&grid, &g, &x),
            interpolate_scalars(&grid, &eps, &x),
        );
        for k in 0..x.len() {
            let (su, sg, se) = table.sample(&grid, &x[k]);
            assert!(su == iu[k] && sg == ig[k] && se == ie[k], "{periodic:?}, position {:?}", x[k]);
        }
    }
}
