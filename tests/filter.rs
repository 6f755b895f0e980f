//! Filtered statistics (docs/physics.md section 6): box filters against analytic averages and the
//! brute-force overlap sums, the filtered drag of hand-computable suspensions, binning and
//! time averaging against direct computation, the Radl-Sundaresan fit, and a coupled run's
//! snapshots through `foamdem filter`.

use foamdem::bench::filter::synthetic_snapshot;
use foamdem::drag::{law_by_name, DragLaw, Fluid};
use foamdem::io::snapshot::Snapshot;
use foamdem::post::box_filter::{box_integral_brute, SummedVolumeTable};
use foamdem::post::statistics::{bin_samples, domain_slip, filter_snapshot, Sample};
use foamdem::post::{self, FilterSettings, FilterSize};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::f64::consts::PI;

const D: f64 = 75e-6;

fn beetstra() -> Box<dyn DragLaw> {
    law_by_name("beetstra").unwrap()
}

/// A snapshot on `dims` cells of side h = 3.33 d with the given cell fields and particles.
fn snapshot(dims: [usize; 3], eps: Vec<f64>, u: Vec<Vector3<f64>>, pos: Vec<Vector3<f64>>) -> Snapshot {
    let n = pos.len();
    let nc = eps.len();
    Snapshot {
        time: 0.5,
        dims,
        cell: [3.33 * D; 3],
        gravity: [0.0, -9.81, 0.0],
        terminal_velocity: 0.232,
        particle_density: 1500.0,
        gas_density: 1.3,
        gas_viscosity: 1.8e-5,
        uniform_pressure_gradient: Some([0.0, -700.0, 0.0]),
        drag_law: Some("beetstra".into()),
        position: pos,
        velocity: vec![Vector3::zeros(); n],
        diameter: vec![D; n],
        beta: vec![0.0; n],
        gas_velocity_at_particle: vec![Vector3::zeros(); n],
        pressure_gradient_at_particle: vec![Vector3::new(0.0, -700.0, 0.0); n],
        void_fraction: eps,
        gas_velocity: u,
        pressure: vec![0.0; nc],
    }
}

fn centre(dims: [usize; 3], i: usize, j: usize, k: usize) -> Vector3<f64> {
    let h = 3.33 * D;
    let _ = dims;
    Vector3::new((i as f64 + 0.5) * h, (j as f64 + 0.5) * h, (k as f64 + 0.5) * h)
}

/// Uniform eps and u, particles on a lattice all moving alike with beta from the law at
/// their own slip: every filtered quantity equals the unfiltered one and the normalised
/// drag is 1 to round-off, for every filter size (including one wider than the box).
#[test]
fn uniform_fields_and_lattice_give_unit_normalised_drag() {
    let dims = [8, 16, 8];
    let nc = 8 * 16 * 8;
    let (eps, u_gas, v) = (0.9, Vector3::new(0.01, 0.15, -0.02), Vector3::new(0.0, -0.05, 0.01));
    let mut pos = vec![];
    for k in 0..4 {
        for j in 0..8 {
            for i in 0..4 {
                pos.push(Vector3::new(i as f64 + 0.3, j as f64 + 0.7, k as f64 + 0.1) * (2.0 * 3.33 * D));
            }
        }
    }
    let mut s = snapshot(dims, vec![eps; nc], vec![u_gas; nc], pos);
    let n = s.position.len();
    let fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
    let beta = beetstra().beta(1.0 - eps, (u_gas - v).norm(), D, &fluid);
    s.velocity = vec![v; n];
    s.beta = vec![beta; n];
    s.gas_velocity_at_particle = vec![u_gas; n];
    let widths: Vec<f64> = [1.0, 3.0, 4.5, 8.0, 20.0].iter().map(|w| w * s.cell[0]).collect();
    for brute in [false, true] {
        for samples in filter_snapshot(&s, &widths, beetstra().as_ref(), brute).unwrap() {
            for x in samples {
                assert!((x.phi - 0.1).abs() < 1e-13, "phi_bar {}", x.phi);
                assert!((x.gas_velocity - u_gas).norm() < 1e-14, "u_bar {:?}", x.gas_velocity);
                assert!((x.slip - (u_gas.y - v.y)).abs() < 1e-14);
                // F = beta (u - v)_y since the pressure terms cancel
                assert!((x.force - beta * (u_gas.y - v.y)).abs() < 1e-9 * beta);
                assert!((x.force / x.micro_force - 1.0).abs() < 1e-12, "normalised {}", x.force / x.micro_force);
            }
        }
    }
    assert!((domain_slip(&s).unwrap() - (u_gas.y - v.y)).abs() < 1e-14);
}

/// eps varying sinusoidally along x (cell values = exact cell averages of
/// 0.8 + 0.1 sin(2 pi x / L)) and linearly along y within the box: for a particle at a cell
/// centre and an odd number of cells the box is cell-aligned and its mean is analytic:
/// mean over [x - w/2, x + w/2] of sin(k x) = sin(k x) sin(k w/2) / (k w/2).
#[test]
fn box_means_of_sinusoidal_and_linear_fields_are_analytic() {
    let dims = [16, 16, 4];
    let h = 3.33 * D;
    let lx = 16.0 * h;
    let kx = 2.0 * PI / lx;
    let cell_mean_sin = |i: usize| {
        // exact mean of sin(k x) over [i h, (i + 1) h]
        ((kx * i as f64 * h).cos() - (kx * (i + 1) as f64 * h).cos()) / (kx * h)
    };
    let mut eps = vec![0.0; 16 * 16 * 4];
    for k in 0..4 {
        for j in 0..16 {
            for i in 0..16 {
                eps[i + 16 * (j + 16 * k)] = 0.8 + 0.1 * cell_mean_sin(i) - 0.002 * j as f64;
            }
        }
    }
    let mut pos = vec![];
    for (i, j) in [(0, 5), (3, 7), (9, 6), (15, 8), (12, 5)] {
        pos.push(centre(dims, i, j, 2));
    }
    let s = snapshot(dims, eps, vec![Vector3::zeros(); 16 * 16 * 4], pos.clone());
    for m in [1.0, 3.0, 5.0, 9.0] {
        let w = m * h;
        let samples = &filter_snapshot(&s, &[w], beetstra().as_ref(), false).unwrap()[0];
        for (x, p) in samples.iter().zip(&pos) {
            // phi = 1 - eps; the linear part's box mean is its value at the centre
            // (boxes of at most 9 cells in y stay inside j = 1..14)
            let j = (p.y / h - 0.5).round();
            let sin_mean = (kx * p.x).sin() * (kx * w / 2.0).sin() / (kx * w / 2.0);
            let expected = 1.0 - (0.8 + 0.1 * sin_mean - 0.002 * j);
            assert!((x.phi - expected).abs() < 1e-13, "w = {m} cells at {p:?}: {} vs {expected}", x.phi);
        }
    }
}

/// The summed-volume path equals the direct overlap sums for random boxes: random
/// positions (some outside the box, so they wrap), non-integer widths, widths larger than
/// the box along an axis, five random fields.
#[test]
fn summed_volume_tables_equal_brute_force_overlaps() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let dims = [7, 12, 5];
    let fields = 5;
    let nc = 7 * 12 * 5;
    let values: Vec<f64> = (0..nc * fields).map(|_| rng.gen::<f64>() - 0.3).collect();
    let table = SummedVolumeTable::new(dims, fields, &values, [9.0, 9.0, 9.0]);
    for _ in 0..2000 {
        let lo = [0, 1, 2].map(|a| (rng.gen::<f64>() * 3.0 - 1.0) * dims[a] as f64);
        let width = [0, 1, 2].map(|_| 0.2 + 8.7 * rng.gen::<f64>());
        let mut fast = vec![0.0; fields];
        table.box_integral(lo, width, &mut fast);
        let slow = box_integral_brute(dims, fields, &values, lo, width);
        for f in 0..fields {
            assert!(
                (fast[f] - slow[f]).abs() < 1e-11 * (1.0 + slow[f].abs()),
                "{lo:?} {width:?}: {fast:?} vs {slow:?}"
            );
        }
    }
    // and whole snapshots: every sample field of every particle
    let s = synthetic_snapshot(3000, [10, 20, 6], 9);
    let widths = [2.5, 5.0, 7.3].map(|w| w * s.cell[0]);
    let fast = filter_snapshot(&s, &widths, beetstra().as_ref(), false).unwrap();
    let slow = filter_snapshot(&s, &widths, beetstra().as_ref(), true).unwrap();
    for (a, b) in fast.iter().flatten().zip(slow.iter().flatten()) {
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (x.abs() + y.abs() + 1e-12);
        assert!(close(a.phi, b.phi) && close(a.slip, b.slip) && close(a.force, b.force), "{a:?} vs {b:?}");
        assert!(close(a.micro_force, b.micro_force) && (a.gas_velocity - b.gas_velocity).norm() < 1e-12);
    }
}

/// Two slabs, x < L/2 dense (eps_A = 0.8) and x > L/2 dilute (eps_B = 0.98), uniform in y
/// and z, each with its own gas and particle velocity and beta of the law at its own slip.
/// A filter as wide as the box sees the whole box from every particle, so by hand:
/// phi_bar = 1 - (eps_A + eps_B) / 2, u_bar = (eps_A u_A + eps_B u_B) / (eps_A + eps_B),
/// and the bin estimate of beta_bar is sum_i beta_i w_i / sum_i (u_bar - v_i).
#[test]
fn two_region_suspension_filtered_drag_by_hand() {
    let dims = [16, 8, 8];
    let h = 3.33 * D;
    let (ea, eb) = (0.8, 0.98);
    let (ua, ub) = (0.30, 0.05);
    let (va, vb) = (-0.10, -0.20);
    let fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
    let law = beetstra();
    let (ba, bb) = (law.beta(1.0 - ea, ua - va, D, &fluid), law.beta(1.0 - eb, ub - vb, D, &fluid));
    let mut eps = vec![0.0; 16 * 64];
    let mut u = vec![Vector3::zeros(); 16 * 64];
    for c in 0..16 * 64 {
        let dense = c % 16 < 8;
        eps[c] = if dense { ea } else { eb };
        u[c] = Vector3::new(0.0, if dense { ua } else { ub }, 0.0);
    }
    // 40 particles per cell-column in A and 5 in B (the counts need not match eps for the test)
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    let (mut pos, mut vel, mut beta, mut ug) = (vec![], vec![], vec![], vec![]);
    for (count, x0, v, b, uu) in [(400, 0.0, va, ba, ua), (50, 8.0, vb, bb, ub)] {
        for _ in 0..count {
            pos.push(Vector3::new(
                (x0 + 8.0 * rng.gen::<f64>()) * h,
                8.0 * h * rng.gen::<f64>(),
                8.0 * h * rng.gen::<f64>(),
            ));
            vel.push(Vector3::new(0.0, v, 0.0));
            beta.push(b);
            ug.push(Vector3::new(0.0, uu, 0.0));
        }
    }
    let mut s = snapshot(dims, eps, u, pos);
    (s.velocity, s.beta, s.gas_velocity_at_particle) = (vel, beta, ug);
    let samples = &filter_snapshot(&s, &[16.0 * h], law.as_ref(), false).unwrap()[0];
    let phi_bar = 1.0 - 0.5 * (ea + eb);
    let u_bar = (ea * ua + eb * ub) / (ea + eb);
    for x in samples {
        assert!((x.phi - phi_bar).abs() < 1e-13 && (x.gas_velocity.y - u_bar).abs() < 1e-14);
    }
    let (na, nb) = (400.0, 50.0);
    let by_hand = (na * ba * (ua - va) + nb * bb * (ub - vb)) / (na * (u_bar - va) + nb * (u_bar - vb));
    let binned = bin_samples(samples, 100, 0.64);
    let k = (phi_bar / 0.64 * 100.0) as usize;
    let b = &binned.bins[k];
    assert_eq!(b.count, 450);
    let got = b.force / b.slip;
    assert!((got - by_hand).abs() < 1e-11 * by_hand, "beta_bar {got} vs {by_hand}");
    // and normalised by the law at (phi_bar, filtered slip) of each particle
    let micro: f64 =
        [(na, va), (nb, vb)].iter().map(|&(n, v)| n * law.beta(phi_bar, u_bar - v, D, &fluid) * (u_bar - v)).sum();
    // here the normalised drag exceeds 1: the dense slab's particles, whose local slip
    // (0.40 m/s) beats their filtered slip (0.26 m/s), carry most of the force
    let force = na * ba * (ua - va) + nb * bb * (ub - vb);
    assert!((b.force - force).abs() < 1e-11 * force);
    assert!((b.force / b.micro_force - force / micro).abs() < 1e-11 * force / micro);
}

/// Three synthetic snapshots through `accumulate` and the estimators: the per-bin counts,
/// sums and block uncertainties equal a direct computation from the brute-force samples.
#[test]
fn binning_and_time_averaging_match_direct_computation() {
    let snaps: Vec<Snapshot> = (0..3)
        .map(|k| {
            let mut s = synthetic_snapshot(2000, [8, 16, 8], 20 + k);
            s.time = 1.0 + k as f64; // t* = t g / u_t: 42, 84, 127
            s
        })
        .collect();
    let settings = FilterSettings {
        filters: vec![FilterSize::Cells(3.0), FilterSize::Diameters(20.0)],
        bins: 20,
        phi_max: 0.5,
        from_tstar: 50.0, // skips the first
        blocks: 2,
        min_samples: 10,
        law: None,
        brute_force: true,
    };
    let acc = post::accumulate(snaps.iter().cloned().map(Ok), &settings).unwrap();
    assert_eq!((acc.times.len(), acc.skipped_early), (2, 1));
    let h = snaps[0].cell[0];
    for (fi, width) in [3.0 * h, 20.0 * D].into_iter().enumerate() {
        let res = post::estimate(&acc, &acc.filters[fi]);
        // direct: samples of snapshots 1 and 2, bins by hand
        let per: Vec<Vec<Sample>> = snaps[1..]
            .iter()
            .map(|s| filter_snapshot(s, &[width], beetstra().as_ref(), true).unwrap().remove(0))
            .collect();
        for k in 0..20 {
            let in_bin = |x: &&Sample| ((x.phi / 0.5 * 20.0).floor() as usize) == k;
            let block: Vec<(f64, f64, usize)> = per
                .iter()
                .map(|v| {
                    let b: Vec<&Sample> = v.iter().filter(in_bin).collect();
                    (b.iter().map(|x| x.force).sum(), b.iter().map(|x| x.micro_force).sum(), b.len())
                })
                .collect();
            let count: usize = block.iter().map(|b| b.2).sum();
            let r = &res.bins[k];
            assert_eq!(r.count as usize, count, "bin {k}");
            if count == 0 {
                continue;
            }
            let drag = (block[0].0 + block[1].0) / (block[0].1 + block[1].1);
            assert!((r.normalised_drag - drag).abs() < 1e-12 * drag.abs(), "bin {k}");
            // two blocks of one snapshot each: standard error = |e1 - e2| / 2
            if block.iter().all(|b| b.2 > 0) {
                let (e1, e2) = (block[0].0 / block[0].1, block[1].0 / block[1].1);
                let se = (e1 - e2).abs() / 2.0;
                assert!((r.normalised_drag_uncertainty - se).abs() < 1e-12 * (1.0 + se), "bin {k}");
            }
            assert_eq!(r.sparse, count < 10);
        }
    }
}

/// H = h / (1 + a L_c / Delta) made from known h, a at four filter sizes is fitted back to
/// 1e-6, and the fitted table, read as the drag library's coefficients, reproduces it.
#[test]
fn radl_sundaresan_fit_recovers_known_coefficients() {
    for (h, a) in [(0.6, 3.0), (0.9, 0.5), (0.3, 12.0), (-0.2, 2.0)] {
        let pts: Vec<(f64, f64)> = [0.4, 0.24, 0.15, 0.075].iter().map(|&x| (x, h / (1.0 + a * x))).collect();
        let (hf, af, rms) = post::fit::fit_bin(&pts).unwrap();
        assert!((hf - h).abs() < 1e-6 && (af - a).abs() < 1e-5 * a.max(1.0) && rms < 1e-8, "{h},{a}: {hf},{af}");
    }
    let fits: Vec<post::fit::BinFit> = [(0.05, 0.5, 3.0), (0.1, 0.7, 2.0), (0.2, 0.8, 1.5)]
        .iter()
        .map(|&(phi, h, a)| post::fit::BinFit { phi, h, a, rms_residual: 0.0, filters_used: 4, at_bound: false })
        .collect();
    let c = post::fit::coefficients(&fits, "test".into()).unwrap();
    assert!((c.h.eval(0.1) - 0.7).abs() < 1e-14 && (c.a.eval(0.15) - 1.75).abs() < 1e-14);
    assert!((c.h.eval(0.01) - 0.5).abs() < 1e-14 && (c.a.eval(0.5) - 1.5).abs() < 1e-14);
}

/// A short coupled run writes snapshots; `foamdem filter` on them gives, for each snapshot,
/// the domain-averaged slip the run itself logged at that time (an independent computation
/// from the cell fields), and writes its tables and valid PNG plots.
#[test]
fn filter_command_on_a_coupled_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let exe = env!("CARGO_BIN_EXE_foamdem");
    let st = std::process::Command::new(exe)
        .args(["run", "--quiet", "--set", "time.duration_tstar=0.1", "--set", "output.snapshot_interval=0.0008"])
        .args(["--set", "output.series_interval=0.0008", "--set"])
        .arg(format!("output.directory=\"{}\"", out.display()))
        .args(["--set", "output.vtk_interval=1.0"])
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let snaps = post::snapshot_files(&out).unwrap();
    assert!(snaps.len() >= 2, "{} snapshots", snaps.len());
    let rows = foamdem::io::series::NumericTable::read(&out.join("series.csv")).unwrap().rows;
    for p in &snaps {
        let s = Snapshot::read(p).unwrap();
        let row = rows.iter().find(|r| (r[0] - s.time).abs() < 1e-12).expect("a series row at the snapshot time");
        let slip = domain_slip(&s).unwrap();
        // column 5: slip along gravity over u_t, positive against gravity
        assert!(
            (slip / s.terminal_velocity - row[5]).abs() < 1e-9,
            "t = {}: {} vs {}",
            s.time,
            slip / s.terminal_velocity,
            row[5]
        );
    }
    let settings = FilterSettings { from_tstar: 0.0, min_samples: 5, ..Default::default() };
    let (rep, files) = post::filter_run(&out, &settings, None).unwrap();
    assert_eq!(rep.snapshots, snaps.len());
    assert_eq!(rep.filters.len(), 4);
    let n: u64 = rep.filters[0].bins.iter().map(|b| b.count).sum::<u64>()
        + rep.filters[0].out_of_range
        + rep.filters[0].undefined;
    let particles = Snapshot::read(&snaps[0]).unwrap().position.len() as u64;
    assert_eq!(n, particles * snaps.len() as u64, "every particle sampled once per snapshot");
    for f in files.iter().filter(|f| f.extension().is_some_and(|e| e == "png")) {
        let b = std::fs::read(f).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{}", f.display());
        let (w, h) =
            (u32::from_be_bytes(b[16..20].try_into().unwrap()), u32::from_be_bytes(b[20..24].try_into().unwrap()));
        if !f.ends_with("clusters.png") {
            assert_eq!((w, h), (900, 620));
        }
    }
    assert!(files.iter().any(|f| f.ends_with("summary.json")) && files.iter().any(|f| f.ends_with("clusters.png")));
    // the CSV tables hold what the report holds: every bin of every filter, by column name
    for f in &rep.filters {
        let p = out.join("filter").join(format!("bins_{}.csv", post::report::label(f)));
        assert!(files.contains(&p), "{} not among {files:?}", p.display());
        let t = foamdem::io::series::NumericTable::read(&p).unwrap();
        assert_eq!(t.rows.len(), f.bins.len(), "{}", p.display());
        let (c_count, c_drag) = (t.column("count", &p).unwrap(), t.column("normalised_drag", &p).unwrap());
        for (row, b) in t.rows.iter().zip(&f.bins) {
            assert_eq!(row[c_count], b.count as f64);
            assert!(row[c_drag] == b.normalised_drag || (row[c_drag].is_nan() && b.normalised_drag.is_nan()));
        }
    }
}

/// The scene's filtered correction as the coupling sees it: Radl-Sundaresan at phi = 0.05
/// with Delta_f = one cell of 3.33 d, by hand from docs/physics.md section 3:
/// h(0.05) = 0.239 + 4.64 x - 4.41 x^2 + 253.63 x^3 (x = 0.02) = 0.332065,
/// a(0.05) = 1.96 + 29.40 phi + 164.91 phi^2 - 1923 phi^3 = 3.601900,
/// L_c = d Fr_p^(1/3) with the Wen-Yu u_t, H = h / (1 + a L_c / Delta_f),
/// beta = (1 - H) beta_Beetstra. A fitted coefficients file is read back the same way.
#[test]
fn scene_filtered_correction_is_the_published_closure() {
    use foamdem::scene;
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml")).unwrap();
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/default.toml"));
    let s = scene::from_str(&text, path, &["fluid.filtered_correction=\"radl-sundaresan\"".into()]).unwrap();
    assert!(s.summary().contains("filtered drag correction radl-sundaresan on beetstra"));
    let law = foamdem::pipeline::coupling_drag_law(&s).unwrap();
    assert_eq!(law.microscopic_name(), "beetstra");
    let fluid = s.fluid.as_ref().unwrap();
    let u_wy = fluid.terminal_velocity_wen_yu;
    let lc = D * (u_wy * u_wy / (9.81 * D)).cbrt();
    let cell = s.domain.length.x / s.coupling.as_ref().unwrap().cells[0] as f64;
    let h = 0.239 + 4.64 * 0.02 - 4.41 * 0.02f64.powi(2) + 253.63 * 0.02f64.powi(3);
    let a = 1.96 + 29.40 * 0.05 + 164.91 * 0.05f64.powi(2) - 1923.0 * 0.05f64.powi(3);
    let factor = 1.0 - h / (1.0 + a * lc / cell);
    let micro = beetstra().beta(0.05, 0.1, D, &fluid.fluid);
    let got = law.beta(0.05, 0.1, D, &fluid.fluid);
    println!("h {h:.6} a {a:.6} L_c/Delta {:.4} factor {factor:.5}", lc / cell);
    assert!((got / micro - factor).abs() < 1e-12, "{} vs {factor}", got / micro);
    // t* keeps the microscopic u_t
    assert!((fluid.terminal_velocity - 0.2320).abs() < 5e-5);

    // a coefficients file (h = 0.5, a = 2 everywhere) and twice the filter size
    let dir = tempfile::tempdir().unwrap();
    let fits = [0.01, 0.3].map(|phi| post::fit::BinFit {
        phi,
        h: 0.5,
        a: 2.0,
        rms_residual: 0.0,
        filters_used: 3,
        at_bound: false,
    });
    let c = post::fit::coefficients(&fits, "test".into()).unwrap();
    std::fs::write(dir.path().join("fit.json"), serde_json::to_string(&c).unwrap()).unwrap();
    let scene_path = dir.path().join("coarse.toml");
    let sets = [
        "fluid.filtered_correction=\"radl-sundaresan\"".to_string(),
        "fluid.filtered_coefficients=\"fit.json\"".into(),
        "fluid.filter_size_in_cells=2.0".into(),
    ];
    let s = scene::from_str(&text, &scene_path, &sets).unwrap();
    let got = foamdem::pipeline::coupling_drag_law(&s).unwrap().beta(0.05, 0.1, D, &fluid.fluid) / micro;
    let factor = 1.0 - 0.5 / (1.0 + 2.0 * lc / (2.0 * cell));
    assert!((got - factor).abs() < 1e-12, "{got} vs {factor}");
    // refusals name the key
    for (set, key) in [
        ("fluid.filtered_correction=\"radl\"", "fluid.filtered_correction"),
        ("fluid.filter_size_in_cells=2.0", "fluid.filter_size_in_cells"),
    ] {
        let e = scene::from_str(&text, &scene_path, &[set.to_string()]).unwrap_err().to_string();
        assert!(e.contains(key), "{e}");
    }
    let missing = [
        "fluid.filtered_correction=\"radl-sundaresan\"".to_string(),
        "fluid.filtered_coefficients=\"nope.json\"".into(),
    ];
    let e = scene::from_str(&text, &scene_path, &missing).unwrap_err().to_string();
    assert!(e.contains("fluid.filtered_coefficients") && e.contains("nope.json"), "{e}");
}

/// The `[filter]` scene table accumulates during the run what `foamdem filter` computes
/// afterwards from snapshots written at the same times (identical report), and a run
/// stopped and resumed gives the same in-run report as an uninterrupted one.
#[test]
fn in_run_accumulation_equals_post_processing_and_survives_resume() {
    let dir = tempfile::tempdir().unwrap();
    // a run, or its continuation, optionally stopped after a fluid step; Ok when it ended
    let run = |out: &std::path::Path, stop_after: Option<u64>, resume: bool| {
        let options = foamdem::pipeline::RunOptions { stop_after, ..Default::default() };
        if resume {
            return foamdem::pipeline::resume(out, &[], &options).map(drop);
        }
        let set: Vec<String> = [
            "time.duration_tstar=0.12",
            "output.snapshot_interval=0.0006",
            "filter.interval=0.0006",
            "filter.from_tstar=0.0",
            "filter.min_samples=5",
            "output.vtk_interval=1.0",
            "output.checkpoint_interval=0.0005",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("output.directory=\"{}\"", out.display())])
        .collect();
        let s = foamdem::scene::from_str(
            include_str!("../scenes/default.toml"),
            std::path::Path::new("default.toml"),
            &set,
        )
        .unwrap();
        foamdem::pipeline::run_with(&s, &options).map(drop)
    };
    let a = dir.path().join("a");
    run(&a, None, false).unwrap();
    let in_run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("filter/summary.json")).unwrap()).unwrap();
    let settings = FilterSettings { from_tstar: 0.0, min_samples: 5, ..Default::default() };
    post::filter_run(&a, &settings, Some(&dir.path().join("post"))).unwrap();
    let post: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("post/summary.json")).unwrap()).unwrap();
    assert!(in_run["snapshots"].as_u64().unwrap() >= 3, "{}", in_run["snapshots"]);
    assert_eq!(in_run, post, "in-run and post-processed reports differ");
    // stopped after fluid step 4 (a checkpoint lies between accumulated states), resumed
    let b = dir.path().join("b");
    assert!(run(&b, Some(4), false).is_err(), "the stop must end the run early");
    run(&b, None, true).unwrap();
    let resumed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("filter/summary.json")).unwrap()).unwrap();
    assert_eq!(in_run, resumed, "a resumed run's in-run report differs");
}
