//! Stiff and extreme cases: each is either stable within the bounds stated in its comment,
//! or refused before it starts with a message naming the key, never a silent NaN.
//! (The NaN stop itself: tests/coupled.rs `a_nan_stops_the_run_naming_where_and_what`.)

use foamdem::coupling::coupled::{mixture_density, CoupledSimulation, CouplingMode};
use foamdem::dem::{ContactParams, Dem, Domain, Particles};
use foamdem::drag::{self, Fluid};
use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::mapping::{Centre, Grid, Kernel, Quartic};
use foamdem::scene;
use nalgebra::Vector3;
use std::path::Path;

const GAS: Fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };

/// A dry frictional granular gas at phi 0.3 (1,000 particles) with the given contact keys.
fn granular(contact: &str, time: &str) -> String {
    format!(
        r#"
[domain]
size_in_diameters = [12.0, 12.0, 12.0]
periodic = [true, true, true]
[physics]
gravity = [0.0, 0.0, 0.0]
[fluid]
density = 1.3
viscosity = 1.8e-5
drag_law = "beetstra"
[particles]
volume_fraction = 0.3
diameter = 75e-6
density = 1500.0
placement = "random"
seed = 3
velocity = "random"
temperature = 3.3e-3
[contact]
{contact}
restitution = 0.9
friction = 0.3
[time]
{time}
steps = 1
[output]
directory = "out/unused"
"#
    )
}

/// Energy (kinetic + rotational + elastic) every step; with e = 0.9 and friction it can only
/// fall, up to the O((omega dt)^2) oscillation of the leapfrog velocity average.
fn energy_history(dem: &mut Dem, steps: usize) -> Vec<f64> {
    let mut e = Vec::with_capacity(steps);
    for _ in 0..steps {
        dem.step();
        e.push(dem.total_energy());
        assert!(e.last().unwrap().is_finite());
    }
    e
}

/// k_n 1000 x the reference (6000 N/m, gamma* = 1e-6) with the step derived from it (t_c/50): the
/// step shrinks by sqrt(1000), the dissipative gas cools, the energy never rises above its
/// first value by more than 1%, and overlaps stay below 0.1% of the radius (1000 x stiffer
/// springs, sqrt(1000) x smaller overlaps than the reference's ~1%).
#[test]
fn thousandfold_stiffness_with_derived_step_is_stable() {
    let reference =
        scene::from_str(&granular("stiffness = 6.0", "dem_step_fraction = 0.02"), Path::new("ref"), &[]).unwrap();
    let stiff =
        scene::from_str(&granular("stiffness = 6000.0", "dem_step_fraction = 0.02"), Path::new("stiff"), &[]).unwrap();
    let ratio = reference.dem_step / stiff.dem_step;
    println!("DEM step {:.3e} s (reference {:.3e} s, ratio {ratio:.2})", stiff.dem_step, reference.dem_step);
    assert!((ratio - 1000f64.sqrt()).abs() < 0.01 * 1000f64.sqrt(), "step ratio {ratio}");
    let mut dem = stiff.build_dem().unwrap();
    let e = energy_history(&mut dem, 3000);
    let max_rise = e.iter().fold(0.0f64, |m, &x| m.max(x / e[0] - 1.0));
    let mut max_overlap = 0.0f64;
    for _ in 0..200 {
        dem.step();
        max_overlap = max_overlap.max(dem.stats.max_relative_overlap);
    }
    println!(
        "energy {:.4e} -> {:.4e} J, largest rise {max_rise:.2e}, max overlap {max_overlap:.2e} r",
        e[0],
        e[e.len() - 1]
    );
    assert!(max_rise < 0.01, "energy rose by {max_rise}");
    assert!(e[e.len() - 1] < e[0], "a dissipative gas must cool");
    assert!(max_overlap < 1e-3, "overlap {max_overlap}");
}

/// A step of t_c/5 (the largest the scene check allows; the leapfrog limit for the contact
/// oscillator is 2/pi t_c = 0.64 t_c) stays stable: energy bounded by 5% above its start
/// (the velocity average is less accurate there) and falling overall. Beyond it the scene is
/// refused with the key, the value and the limit.
#[test]
fn step_near_the_contact_limit_is_stable_and_beyond_it_refused() {
    let s = scene::from_str(&granular("stiffness = 6.0", "dem_step_fraction = 0.2"), Path::new("tc5"), &[]).unwrap();
    let mut dem = s.build_dem().unwrap();
    let e = energy_history(&mut dem, 2000);
    let max_rise = e.iter().fold(0.0f64, |m, &x| m.max(x / e[0] - 1.0));
    println!("t_c/5: energy {:.4e} -> {:.4e} J, largest rise {max_rise:.2e}", e[0], e[e.len() - 1]);
    assert!(max_rise < 0.05 && e[e.len() - 1] < e[0]);

    let err = scene::from_str(&granular("stiffness = 6.0", "dem_step_fraction = 0.3"), Path::new("tc3"), &[])
        .unwrap_err()
        .to_string();
    println!("refused: {err}");
    assert!(err.contains("time.dem_step_fraction") && err.contains("0.3") && err.contains("at most 0.2"), "{err}");
}

/// phi = 0.6 on a simple cubic lattice of spacing 0.956 d with random jitter: every
/// neighbour pair overlaps by about 4% of d at the start. The packing expands and the
/// contacts dissipate (by 5% at least in 4,000 steps): the energy never exceeds the initial (mostly elastic) energy by more
/// than 1%, no particle is lost or leaves the box through the periodic wrap, all finite.
#[test]
fn dense_packing_with_initial_overlaps_stays_bounded() {
    let d: f64 = 75e-6;
    let spacing = d * (std::f64::consts::PI / 6.0 / 0.6).cbrt();
    let per_axis = 10;
    let l = spacing * per_axis as f64;
    let domain = Domain::new(Vector3::new(l, l, l), [true; 3]);
    let mut state = 12345u64;
    let mut jitter = || {
        // a small LCG: the test needs reproducible scatter, not quality
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.05 * d
    };
    let mut pos = Vec::new();
    for k in 0..per_axis {
        for j in 0..per_axis {
            for i in 0..per_axis {
                let c = Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * spacing;
                pos.push(domain.wrap(c + Vector3::new(jitter(), jitter(), jitter())));
            }
        }
    }
    let n = pos.len();
    let p = Particles::new(pos, vec![d / 2.0; n], 1500.0);
    let params = ContactParams { normal_stiffness: 6.0, restitution: 0.9, friction: 0.3, ..Default::default() };
    let mass = 1500.0 * std::f64::consts::PI / 6.0 * d.powi(3);
    let dt = params.contact_time(0.5 * mass) / 50.0;
    let mut dem = Dem::new(p, domain.clone(), params, dt, Vector3::zeros(), 0.1 * d);
    let phi = dem.particles.solid_volume() / domain.volume();
    let e = energy_history(&mut dem, 4000);
    let max_rise = e.iter().fold(0.0f64, |m, &x| m.max(x / e[0] - 1.0));
    let inside = dem.particles.position.iter().all(|x| (0..3).all(|k| x[k] >= 0.0 && x[k] < l));
    println!(
        "phi {phi:.3}, {n} particles: energy {:.3e} -> {:.3e} J (largest rise {max_rise:.2e}), overlap now {:.2e} r",
        e[0],
        e[e.len() - 1],
        dem.stats.max_relative_overlap
    );
    assert!((phi - 0.6).abs() < 1e-9);
    assert_eq!(dem.particles.len(), n);
    assert!(inside, "a particle left the periodic box");
    assert!(max_rise < 0.01, "energy rose by {max_rise}");
    // a fixed periodic box at phi 0.6 cannot expand much: the overlaps relax slowly
    assert!(e[e.len() - 1] < 0.95 * e[0], "the contacts must dissipate");
}

/// One particle in a quiescent periodic box, one-way coupled (gas at rest), Schiller-Naumann
/// drag (no volume-fraction dependence, so the particle's own volume in its cell does not
/// shift the terminal velocity); returns the slip history (m/s, along -g) and the law's
/// terminal velocity (0 for a particle no heavier than the gas).
fn settle(d: f64, rho_p: f64, dt: f64, substeps: usize, fluid_steps: usize) -> (Vec<f64>, f64) {
    let h = 3.33 * d;
    let cells = [4usize, 8, 4];
    let length = Vector3::new(4.0 * h, 8.0 * h, 4.0 * h);
    let domain = Domain::new(length, [true; 3]);
    let p = Particles::new(vec![Vector3::new(2.0 * h, 4.0 * h, 2.0 * h)], vec![d / 2.0], rho_p);
    let gravity = Vector3::new(0.0, -9.81, 0.0);
    let dem = Dem::new(p, domain.clone(), ContactParams::default(), dt, gravity, 0.1 * d);
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity,
        mixture_density: Some(GAS.density),
        ..Default::default()
    };
    let fluid = Box::new(NativeSolver::new(Grid::new(length, cells, [true; 3]), settings));
    let law = drag::law_by_name("schiller-naumann").unwrap();
    let u_t = drag::terminal_velocity(law.as_ref(), d, rho_p, &GAS, 9.81).unwrap_or(0.0);
    let mut sim = CoupledSimulation::new(
        dem,
        fluid,
        Box::new(Quartic),
        law,
        GAS,
        CouplingMode::OneWay,
        substeps,
        GAS.density,
        u_t.max(1e-12),
    );
    let slips = (0..fluid_steps).map(|_| sim.step().slip.y).collect();
    (slips, u_t)
}

/// Density ratios rho_p/rho_f from 1 to 10^4 at Re_p of order 1, with a step of a tenth of
/// the particle relaxation time: the slip ends at the drag law's terminal velocity within
/// 1% (for rho_p = rho_f, where buoyancy cancels the weight, at zero within 1e-9 m/s).
/// The implicit drag update approaches it without overshoot.
#[test]
fn density_ratios_from_one_to_ten_thousand() {
    let d = 75e-6;
    for ratio in [1.0, 10.0, 100.0, 1e3, 1e4] {
        let rho_p = ratio * GAS.density;
        // relaxation time of the Stokes regime (an upper bound here): rho_p d^2 / (18 mu)
        let tau = rho_p * d * d / (18.0 * GAS.viscosity);
        let dt = 0.1 * tau;
        let (slips, u_t) = settle(d, rho_p, dt, 10, 150); // 150 tau
        let last = *slips.last().unwrap();
        let overshoot = slips.iter().fold(0.0f64, |m, &s| m.max(s / last.max(1e-300) - 1.0));
        println!("rho_p/rho_f {ratio:>7}: slip {last:.6e} m/s, terminal {u_t:.6e} m/s, overshoot {overshoot:.1e}");
        assert!(slips.iter().all(|s| s.is_finite()));
        if ratio == 1.0 {
            assert!(last.abs() < 1e-9, "neutrally buoyant slip {last}");
        } else {
            assert!((last - u_t).abs() < 0.01 * u_t, "ratio {ratio}: {last} vs {u_t}");
            assert!(overshoot < 1e-6, "overshoot {overshoot}");
        }
    }
}

/// Particles so small that the drag relaxation time is 100x shorter than the DEM step
/// (d = 2 um: tau = 1.9e-5 s, dt = 1.9e-3 s): the explicit update would blow up at
/// dt/tau > 2; the implicit one lands on the terminal velocity (Stokes, Re ~ 1e-6) within
/// 0.1% at the first step and stays there.
#[test]
fn relaxation_far_shorter_than_the_step_stays_stable() {
    let (d, rho_p) = (2e-6, 1500.0);
    let tau = rho_p * d * d / (18.0 * GAS.viscosity);
    let (slips, u_t) = settle(d, rho_p, 100.0 * tau, 1, 50);
    let stokes = (rho_p - GAS.density) * 9.81 * d * d / (18.0 * GAS.viscosity);
    println!("tau {tau:.2e} s, slips {:?}, terminal {u_t:.6e}, Stokes {stokes:.6e}", &slips[..5]);
    assert!((u_t - stokes).abs() < 0.01 * stokes, "the law's terminal velocity is Stokes' here");
    for (k, s) in slips.iter().enumerate().skip(1) {
        assert!((s - u_t).abs() < 1e-3 * u_t, "step {k}: slip {s} vs {u_t}");
    }
}

/// Particle Reynolds numbers near 0 (d = 5 um, Re ~ 4e-4) and near 1000 (d = 1.6 mm): the
/// slip reaches the drag law's terminal velocity within 1% at both ends of the range.
#[test]
fn reynolds_numbers_near_zero_and_near_one_thousand() {
    for d in [5e-6, 1.6e-3] {
        let rho_p = 1500.0;
        let law = drag::law_by_name("schiller-naumann").unwrap();
        let u_t = drag::terminal_velocity(law.as_ref(), d, rho_p, &GAS, 9.81).unwrap();
        let re = GAS.density * d * u_t / GAS.viscosity;
        // 30 relaxation times (u_t / g bounds the relaxation time from above)
        let tau = u_t / 9.81;
        let dt = tau / 50.0;
        let (slips, u_t) = settle(d, rho_p, dt, 10, 150);
        let last = *slips.last().unwrap();
        println!("d {d:.1e} m: Re_p {re:.3e}, slip {last:.6e} vs terminal {u_t:.6e}");
        assert!((last - u_t).abs() < 0.01 * u_t, "d {d}: {last} vs {u_t}");
    }
    let re_max = {
        let d = 1.6e-3;
        let u = drag::terminal_velocity(drag::law_by_name("schiller-naumann").unwrap().as_ref(), d, 1500.0, &GAS, 9.81)
            .unwrap();
        GAS.density * d * u / GAS.viscosity
    };
    assert!(re_max > 500.0 && re_max < 1000.0, "the large particle must sit near Re 1000: {re_max}");
}

/// Ten particles stacked in one cell with the centre kernel: the cell's mapped void fraction
/// is negative. The step refuses to hand it to the gas: it reports the cell, the value and
/// the key, and nothing becomes NaN.
#[test]
fn void_fraction_driven_to_zero_stops_with_the_cell() {
    let d = 75e-6;
    let h = 1.2 * d;
    let cells = [4usize, 4, 4];
    let length = Vector3::new(4.0 * h, 4.0 * h, 4.0 * h);
    let domain = Domain::new(length, [true; 3]);
    let mut pos: Vec<Vector3<f64>> =
        (0..10).map(|k| Vector3::new(1.5 * h, 2.5 * h, 0.5 * h + 1e-7 * k as f64)).collect();
    pos.push(Vector3::new(3.5 * h, 0.5 * h, 3.5 * h));
    let n = pos.len();
    let p = Particles::new(pos, vec![d / 2.0; n], 1500.0);
    let gravity = Vector3::new(0.0, -9.81, 0.0);
    let dem = Dem::new(
        p,
        domain.clone(),
        ContactParams { normal_stiffness: 6.0, ..Default::default() },
        3e-7,
        gravity,
        0.1 * d,
    );
    let rho_mix = mixture_density(&dem, &GAS, domain.volume());
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity,
        mixture_density: Some(rho_mix),
        ..Default::default()
    };
    let fluid = Box::new(NativeSolver::new(Grid::new(length, cells, [true; 3]), settings));
    let kernel: Box<dyn Kernel> = Box::new(Centre);
    let mut sim = CoupledSimulation::new(
        dem,
        fluid,
        kernel,
        drag::law_by_name("beetstra").unwrap(),
        GAS,
        CouplingMode::FourWay,
        5,
        rho_mix,
        0.23,
    );
    let s = sim.step();
    let why = s.fluid.failure.clone().expect("the step must refuse");
    // 10 particles of volume pi/6 d^3 in a cell of (1.2 d)^3: eps = 1 - 10 pi/6 / 1.728
    let expected = 1.0 - 10.0 * std::f64::consts::PI / 6.0 / 1.728;
    println!("{why} (expected eps {expected:.4})");
    assert!(why.contains("cell (1, 2, 0)") && why.contains("coupling.min_void_fraction"), "{why}");
    assert!(why.contains(&format!("{expected:.4}")), "{why}");
    assert!(sim.first_non_finite().is_none());
}

/// A fixed fluid step far above the Courant limit: the gas moving at 2 m/s crosses more than
/// a cell per step, and the run stops with a message naming the Courant number and
/// coupling.fluid_step instead of going on; the adaptive step (the default) sub-steps the
/// same case (tests/scenes.rs `fluid_step_adapts_to_the_courant_limit`).
#[test]
fn courant_above_one_with_a_fixed_step_is_refused() {
    let bin = env!("CARGO_BIN_EXE_foamdem");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fast");
    let run = std::process::Command::new(bin)
        .args(["run", "--quiet", "--threads", "2"])
        .args(["--set", "domain.size_in_diameters=[20.0, 40.0, 20.0]", "--set", "time.duration_tstar=0.2"])
        .args(["--set", "particles.velocity=\"uniform\"", "--set", "particles.velocity_value=[0.0, 2.0, 0.0]"])
        .args(["--set", "coupling.fluid_step=1e-3"])
        .args(["--set"])
        .arg(format!("output.directory=\"{}\"", out.display()))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    println!("{err}");
    assert!(!run.status.success());
    assert!(err.contains("Courant") && err.contains("coupling.fluid_step"), "{err}");
}
