//! The coupled CFD-DEM loop: single-particle settling, homogeneous suspensions against the
//! force balance of the drag library, momentum conservation, void-fraction volume.

use foamdem::coupling::coupled::{mixture_density, CoupledSimulation, CouplingMode};
use foamdem::dem::{insertion, ContactParams, Dem, Domain, Particles};
use foamdem::drag::{self, DragLaw, Fluid};
use foamdem::fluid::native::{NativeSettings, NativeSolver};
use foamdem::mapping::{Grid, Quartic};
use nalgebra::Vector3;
use std::f64::consts::PI;

const GAS: Fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
const D: f64 = 75e-6;
const RHO_P: f64 = 1500.0;
const G: f64 = 9.81;

fn simulation(
    positions: Vec<Vector3<f64>>,
    cells: [usize; 3],
    h: f64,
    law: &str,
    mode: CouplingMode,
    dt: f64,
    velocity: Vector3<f64>,
) -> CoupledSimulation {
    simulation_in([true; 3], positions, cells, h, law, mode, dt, velocity)
}

/// As `simulation`, periodic or walled per axis.
#[allow(clippy::too_many_arguments)]
fn simulation_in(
    periodic: [bool; 3],
    positions: Vec<Vector3<f64>>,
    cells: [usize; 3],
    h: f64,
    law: &str,
    mode: CouplingMode,
    dt: f64,
    velocity: Vector3<f64>,
) -> CoupledSimulation {
    let length = Vector3::new(cells[0] as f64 * h, cells[1] as f64 * h, cells[2] as f64 * h);
    let domain = Domain::new(length, periodic);
    let n = positions.len();
    let mut p = Particles::new(positions, vec![D / 2.0; n], RHO_P);
    p.velocity = vec![velocity; n];
    let gravity = Vector3::new(0.0, -G, 0.0);
    let dem = Dem::new(
        p,
        domain.clone(),
        ContactParams { normal_stiffness: 6.0, ..Default::default() },
        dt,
        gravity,
        0.1 * D,
    );
    let rho_mix = if mode.feeds_back() { mixture_density(&dem, &GAS, domain.volume()) } else { GAS.density };
    let grid = Grid::new(length, cells, periodic);
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity,
        mixture_density: Some(rho_mix),
        ..Default::default()
    };
    let fluid = Box::new(NativeSolver::new(grid, settings));
    let u_t = drag::terminal_velocity(drag::law_by_name(law).unwrap().as_ref(), D, RHO_P, &GAS, G).unwrap();
    CoupledSimulation::new(dem, fluid, Box::new(Quartic), drag::law_by_name(law).unwrap(), GAS, mode, 1, rho_mix, u_t)
}

/// Random non-overlapping particles filling a periodic box of `cells` cells of size `h` to
/// volume fraction `phi`.
fn random_fill(cells: [usize; 3], h: f64, phi: f64, seed: u64) -> Vec<Vector3<f64>> {
    let length = Vector3::new(cells[0] as f64 * h, cells[1] as f64 * h, cells[2] as f64 * h);
    let domain = Domain::new(length, [true; 3]);
    let n = (phi * domain.volume() / (PI / 6.0 * D.powi(3))) as usize;
    insertion::random_positions(&domain, &vec![D / 2.0; n], seed).unwrap()
}

/// One particle in the middle of an 8 x 16 x 8 box of 3.33 d cells, one-way coupled with
/// Schiller-Naumann drag.
fn lone_particle(dt: f64) -> CoupledSimulation {
    let h = 3.33 * D;
    simulation(
        vec![Vector3::new(4.0 * h, 8.0 * h, 4.0 * h)],
        [8, 16, 8],
        h,
        "schiller-naumann",
        CouplingMode::OneWay,
        dt,
        Vector3::zeros(),
    )
}

/// One particle settling through quiescent gas (one-way: the gas stays hydrostatic):
/// its slip reaches the Schiller-Naumann terminal velocity within 1% and follows the
/// transient dv/dt = g (1 - rho_f/rho_p) - beta(|v|) v / rho_p, integrated independently
/// here with RK4 on a fine step.
#[test]
fn single_particle_settles_at_terminal_velocity() {
    let dt = 2e-4;
    let mut sim = lone_particle(dt);
    let u_t = drag::terminal_velocity(&drag::laws::SchillerNaumann, D, RHO_P, &GAS, G).unwrap();
    // reference transient (the slip grows from 0 to u_t)
    let accel =
        |v: f64| G * (1.0 - GAS.density / RHO_P) - drag::laws::SchillerNaumann.beta(0.0, v, D, &GAS) * v / RHO_P;
    let mut v_ref = 0.0;
    let fine = dt / 100.0;
    let mut worst: f64 = 0.0;
    for step in 1..=1000 {
        let s = sim.step();
        for _ in 0..100 {
            let k1 = accel(v_ref);
            let k2 = accel(v_ref + 0.5 * fine * k1);
            let k3 = accel(v_ref + 0.5 * fine * k2);
            let k4 = accel(v_ref + fine * k3);
            v_ref += fine / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        let slip = s.slip.y; // gas at rest: slip = -v_y of the particle, upwards
        worst = worst.max((slip - v_ref).abs() / u_t);
        if step == 1000 {
            println!("slip {slip:.6} m/s, u_t {u_t:.6} m/s, transient worst deviation {worst:.4} u_t");
            assert!((slip - u_t).abs() < 0.01 * u_t, "slip {slip} vs u_t {u_t}");
        }
    }
    // the implicit update lags the transient by O(dt / tau_p)
    assert!(worst < 0.02, "transient deviates by {worst} u_t");
}

/// Particles on a lattice commensurate with the cells (so eps is uniform), no collisions,
/// two-way coupling with the mixture-weight split: the steady slip equals the force-balance
/// value beta(phi, w) w = (1 - phi)(rho_p - rho_f) g of the drag library within 1%.
#[test]
fn homogeneous_suspension_matches_force_balance() {
    for (phi_target, per_cell) in [(0.05, [2usize, 1, 2]), (0.25, [2, 2, 2])] {
        // the cell holding `per_cell` particles at the target phi
        let count = (per_cell[0] * per_cell[1] * per_cell[2]) as f64;
        let h = (count * PI / 6.0 * D.powi(3) / phi_target).cbrt();
        let cells = [4usize, 8, 4];
        let pos = lattice(cells, h, per_cell);
        for law in ["beetstra", "wen-yu"] {
            // the explicit part of the coupling lags the particles by one fluid step: a
            // first-order splitting error in the momentum exchange while the suspension
            // accelerates (measured 1.0e-3 to 1.9e-3 of M_p u_t here); the dense case runs
            // at the smaller step
            let dt = if phi_target > 0.1 { 1e-4 } else { 2e-4 };
            let mut sim = simulation(pos.clone(), cells, h, law, CouplingMode::TwoWay, dt, Vector3::zeros());
            let expected =
                drag::homogeneous_slip(drag::law_by_name(law).unwrap().as_ref(), phi_target, D, RHO_P, &GAS, G)
                    .unwrap();
            let mut s = sim.step();
            // >= 15 particle relaxation times rho_p/beta (17 ms at phi 0.05, 6 ms at 0.25);
            // shorter for the dense case, whose clustering instability grows from round-off
            let duration = if phi_target > 0.1 { 0.12 } else { 0.3 };
            for _ in 0..(duration / dt) as usize {
                s = sim.step();
            }
            let var = s.void_fraction_variance;
            println!(
                "phi {phi_target} {law}: slip {:.6} vs {expected:.6} ({:+.3}%), eps variance {var:.2e}, drift {:.2e}",
                s.slip.y,
                100.0 * (s.slip.y - expected) / expected,
                s.momentum_drift
            );
            // uniform to round-off at the start; the dense suspension's clustering
            // instability then grows from round-off, but stays far below 1e-3 here
            assert!(var.sqrt() < 1e-3, "eps must stay nearly uniform for this test");
            assert!((s.slip.y - expected).abs() < 0.01 * expected, "{law} at phi {phi_target}");
            assert!(s.momentum_drift < 0.01);
        }
    }
}

/// Hindered settling in a closed column (walls below and above, periodic sideways, four-way
/// so that the particles meet the walls), against the same random suspension in a fully
/// periodic box. In the column nothing crosses a horizontal plane on balance, so the gas
/// volume flux sum eps_c u_c V_c must cancel the particle volume flux sum V_p v_p over the
/// middle half (away from the clear gas opening under the top wall and the sediment on the
/// bottom one): the gas returns upwards. The slip u_g - v_p there must equal the slip of the
/// periodic box (an independent code path: no walls, the mixture-weight split holds the
/// weight) within 4%: measured 1.020 w against 1.047 w, the random suspension's slip rising
/// above w from the start (as in the reference box), a little faster where no wall bounds
/// its structures; the volume fluxes cancel to 0.1%. Both start at v_p = -(1 - phi) w under a gas at rest, w the homogeneous
/// slip of the drag library; measured while the particles fall 0.9 mm (12 d).
#[test]
fn hindered_settling_in_a_closed_column() {
    let phi = 0.05;
    let h = 3.33 * D;
    let cells = [6usize, 60, 6];
    let length = Vector3::new(6.0 * h, 60.0 * h, 6.0 * h);
    let walled = Domain::new(length, [true, false, true]);
    let count = (phi * walled.volume() / (PI / 6.0 * D.powi(3))) as usize;
    let pos = insertion::random_positions(&walled, &vec![D / 2.0; count], 7).unwrap();
    let w = drag::homogeneous_slip(&drag::laws::Beetstra, phi, D, RHO_P, &GAS, G).unwrap();
    let n = pos.len();
    let (lo, hi) = (15.0 * h, 45.0 * h);
    let vol_p = PI / 6.0 * D.powi(3);
    let mut results = Vec::new();
    for periodic in [[true, false, true], [true; 3]] {
        // DEM step t_c/10 for k_n = 6 N/m, 125 substeps: fluid step 2.06e-4 s
        let mut sim = simulation_in(
            periodic,
            pos.clone(),
            cells,
            h,
            "beetstra",
            CouplingMode::FourWay,
            1.65e-6,
            Vector3::new(0.0, -(1.0 - phi) * w, 0.0),
        );
        sim.substeps = 125;
        let steps = 65;
        let (mut slip_sum, mut gas_flux, mut particle_flux, mut samples) = (0.0, 0.0, 0.0, 0usize);
        for step in 1..=steps {
            let r = sim.step();
            assert!(r.fluid.continuity_error < 1e-8, "step {step}: continuity {}", r.fluid.continuity_error);
            if step <= steps / 2 {
                continue;
            }
            let inside: Vec<usize> = (0..n).filter(|&i| (lo..hi).contains(&sim.dem.particles.position[i].y)).collect();
            let vp = inside.iter().map(|&i| sim.dem.synchronized_velocity(i).y).sum::<f64>();
            let st = sim.fluid.state();
            let eps = sim.void_fraction();
            let band: Vec<usize> =
                (0..st.velocity.len()).filter(|&c| (lo..hi).contains(&((c / 6 % 60) as f64 * h + 0.5 * h))).collect();
            let eps_u = band.iter().map(|&c| eps[c] * st.velocity[c].y).sum::<f64>();
            let eps_sum = band.iter().map(|&c| eps[c]).sum::<f64>();
            slip_sum += eps_u / eps_sum - vp / inside.len() as f64;
            gas_flux += eps_u * sim.grid().cell_volume();
            particle_flux += vp * vol_p;
            samples += 1;
        }
        let outside = sim.dem.particles.position.iter().filter(|x| x.y < 0.0 || x.y > length.y).count();
        let slip = slip_sum / samples as f64;
        println!(
            "periodic {periodic:?}: slip {slip:.5} m/s = {:.4} w, gas volume flux {:.4e} vs particle {:.4e} m^4/s, {outside} particles outside",
            slip / w,
            gas_flux / samples as f64,
            particle_flux / samples as f64
        );
        results.push((slip, gas_flux, particle_flux));
        if periodic[1] {
            continue;
        }
        assert_eq!(outside, 0, "particles left the column through a wall");
        assert!(
            (gas_flux + particle_flux).abs() < 0.03 * particle_flux.abs(),
            "net volume flux {:.3e} of the particle flux {:.3e}",
            gas_flux + particle_flux,
            particle_flux
        );
    }
    let (walled_slip, periodic_slip) = (results[0].0, results[1].0);
    assert!(
        (walled_slip - periodic_slip).abs() < 0.04 * periodic_slip,
        "slip in the column {walled_slip:.5} vs the periodic box {periodic_slip:.5}"
    );
}

/// A dense frictional suspension with collisions (four-way): gas plus particle momentum
/// stays within 1% of M_p u_t, and the void fraction seen by the gas integrates to the
/// particle volume.
#[test]
fn four_way_momentum_conservation_and_volume() {
    let (h, cells) = (3.33 * D, [6usize, 12, 6]);
    let pos = random_fill(cells, h, 0.15, 5);
    let n = pos.len();
    // DEM step t_c/50 for k_n = 6 N/m: 3.3e-7 s; 20 substeps per fluid step
    let mut sim = simulation(pos, cells, h, "beetstra", CouplingMode::FourWay, 3.3e-7, Vector3::zeros());
    sim.substeps = 20;
    sim.dem.particles.velocity = insertion::thermal_velocities(n, 1e-3, 2);
    let mut s = sim.step();
    for _ in 0..150 {
        s = sim.step();
    }
    let solid: f64 = sim.dem.particles.solid_volume();
    let cell_volume = sim.grid().cell_volume();
    let mapped: f64 = sim.void_fraction().iter().map(|e| (1.0 - e) * cell_volume).sum();
    println!(
        "n = {n}, drift {:.3e}, contacts {}, mapped volume error {:.2e}",
        s.momentum_drift,
        sim.dem.stats.pair_contacts,
        (mapped - solid).abs() / solid
    );
    assert!((mapped - solid).abs() < 1e-12 * solid);
    assert!(s.momentum_drift < 0.01, "momentum drift {}", s.momentum_drift);
    assert!(s.fluid.continuity_error < 1e-8);
}

/// Hydrodynamic torque on: a particle spinning in quiescent gas slows at the Stokes
/// rotlet rate, d(omega)/dt = -8 pi mu r^3 omega / I = -(20 pi mu r / m) omega
/// (Re_R = rho omega d^2 / mu = 0.4 < 32), i.e. omega = omega0 exp(-128 t / s).
#[test]
fn hydrodynamic_torque_spins_a_particle_down() {
    let dt = 2e-5;
    let mut sim = lone_particle(dt);
    sim.hydrodynamic_torque = true;
    // spin set in both leapfrog buffers so the synchronized spin is omega0
    sim.dem.particles.angular_velocity[0] = Vector3::new(0.0, 0.0, 1000.0);
    sim.dem.particles.angular_velocity_prev[0] = Vector3::new(0.0, 0.0, 1000.0);
    let m = RHO_P * PI / 6.0 * D.powi(3);
    let rate = 20.0 * PI * GAS.viscosity * (D / 2.0) / m;
    for _ in 0..1000 {
        sim.step();
    }
    let t = sim.dem.time;
    let w = sim.dem.synchronized_angular_velocity(0).z;
    let expected = 1000.0 * (-rate * t).exp();
    println!("omega {w:.4} rad/s at t = {t:.4e} s, expected {expected:.4} (rate {rate:.2}/s)");
    assert!((w - expected).abs() < 0.01 * expected);
    // off: the spin is kept
    let mut off = lone_particle(dt);
    off.dem.particles.angular_velocity[0] = Vector3::new(0.0, 0.0, 1000.0);
    off.dem.particles.angular_velocity_prev[0] = Vector3::new(0.0, 0.0, 1000.0);
    for _ in 0..100 {
        off.step();
    }
    assert_eq!(off.dem.synchronized_angular_velocity(0).z, 1000.0);
}

/// `per_cell` particles per cell and axis, at the centres of the sub-cells: a lattice
/// commensurate with the fluid cells, so every cell holds the same volume.
fn lattice(cells: [usize; 3], h: f64, per_cell: [usize; 3]) -> Vec<Vector3<f64>> {
    let mut pos = Vec::new();
    for k in 0..cells[2] * per_cell[2] {
        for j in 0..cells[1] * per_cell[1] {
            for i in 0..cells[0] * per_cell[0] {
                pos.push(Vector3::new(
                    (i as f64 + 0.5) * h / per_cell[0] as f64,
                    (j as f64 + 0.5) * h / per_cell[1] as f64,
                    (k as f64 + 0.5) * h / per_cell[2] as f64,
                ));
            }
        }
    }
    pos
}

/// Fluctuating drag on. One-way with Schiller-Naumann (no phi dependence, nearly linear in
/// the slip, and the gas cannot cluster the suspension): the particles spread in velocity
/// while the mean slip stays at the terminal velocity within 1% (zero-mean fluctuations). Two-way: the gas receives the reaction of every fluctuation, so gas plus
/// particle momentum stays within 1% of M_p u_t; without the reaction it drifts by the
/// random-walk sum of the fluctuation impulses.
#[test]
fn fluctuating_drag_keeps_momentum_and_mean_slip() {
    let phi = 0.05;
    let h = (4.0 * PI / 6.0 * D.powi(3) / phi).cbrt();
    let cells = [4usize, 8, 4];
    let pos = lattice(cells, h, [2, 1, 2]);
    let fd = foamdem::drag::forces::FluctuatingDrag { relative_intensity: 0.1, correlation_time: 1e-3, seed: 7 };
    let dt = 2e-4;
    let mut one = simulation(pos.clone(), cells, h, "schiller-naumann", CouplingMode::OneWay, dt, Vector3::zeros());
    one.fluctuating_drag = Some(fd);
    let expected = drag::terminal_velocity(&drag::laws::SchillerNaumann, D, RHO_P, &GAS, G).unwrap();
    let mut slips = Vec::new();
    for step in 0..1500 {
        let s = one.step();
        if step >= 500 {
            slips.push(s.slip.y);
        }
    }
    let mean = slips.iter().sum::<f64>() / slips.len() as f64;
    let n = one.dem.particles.len();
    let vy: Vec<f64> = (0..n).map(|i| one.dem.synchronized_velocity(i).y).collect();
    let vm = vy.iter().sum::<f64>() / n as f64;
    let spread = (vy.iter().map(|v| (v - vm).powi(2)).sum::<f64>() / n as f64).sqrt();
    println!("one-way: mean slip {mean:.5} vs {expected:.5}, velocity spread {spread:.3e} m/s");
    assert!(spread > 1e-3 * expected, "fluctuations must spread the particles");
    assert!((mean - expected).abs() < 0.01 * expected, "mean slip {mean}");

    let mut two = simulation(pos, cells, h, "beetstra", CouplingMode::TwoWay, dt, Vector3::zeros());
    two.fluctuating_drag = Some(fd);
    let mut s = two.step();
    for _ in 0..500 {
        s = two.step();
    }
    println!("two-way: drift {:.3e}", s.momentum_drift);
    assert!(s.momentum_drift < 0.01, "drift {}", s.momentum_drift);
}

/// A fixed bed (frozen lattice particles, uniform eps) with an imposed mean pressure
/// gradient G along y and no gravity: the steady gas momentum balance is
/// eps G = phi beta(phi, u) u (model A; the drag excludes the mean-pressure-gradient force),
/// whose root u gives the superficial velocity eps u the drag law predicts. Measured within 2%.
#[test]
fn fixed_bed_superficial_velocity() {
    let phi = 0.3;
    let h = (8.0 * PI / 6.0 * D.powi(3) / phi).cbrt();
    let cells = [4usize, 8, 4];
    let pos = lattice(cells, h, [2, 2, 2]);
    let length = Vector3::new(4.0 * h, 8.0 * h, 4.0 * h);
    let domain = Domain::new(length, [true; 3]);
    let n = pos.len();
    let p = Particles::new(pos, vec![D / 2.0; n], RHO_P);
    let mut dem = Dem::new(
        p,
        domain,
        ContactParams { normal_stiffness: 6.0, ..Default::default() },
        1e-4,
        Vector3::zeros(),
        0.1 * D,
    );
    dem.frozen = true;
    let grad = 2000.0; // Pa/m, gas pushed towards +y
    let settings = NativeSettings {
        density: GAS.density,
        viscosity: GAS.viscosity,
        gravity: Vector3::zeros(),
        mean_pressure_gradient: Vector3::new(0.0, -grad, 0.0),
        ..Default::default()
    };
    let fluid = Box::new(NativeSolver::new(Grid::new(length, cells, [true; 3]), settings));
    for law in ["beetstra", "wen-yu"] {
        let mut sim = CoupledSimulation::new(
            dem.clone(),
            NativeSolver::boxed_like(&fluid),
            Box::new(Quartic),
            drag::law_by_name(law).unwrap(),
            GAS,
            CouplingMode::TwoWay,
            1,
            GAS.density,
            0.2,
        );
        sim.dem.frozen = true;
        let mut s = sim.step();
        for _ in 0..200 {
            s = sim.step();
        }
        let l = drag::law_by_name(law).unwrap();
        // bisection on eps G = phi beta(phi, u) u
        let eps = 1.0 - phi;
        let (mut lo, mut hi) = (1e-9f64, 10.0f64);
        for _ in 0..200 {
            let mid = (lo * hi).sqrt();
            if phi * l.beta(phi, mid, D, &GAS) * mid > eps * grad {
                hi = mid
            } else {
                lo = mid
            }
        }
        let u = (lo * hi).sqrt();
        let superficial = eps * s.gas_velocity.y;
        println!(
            "{law}: superficial velocity {superficial:.6e} m/s, drag-law prediction {:.6e} ({:+.3}%)",
            eps * u,
            100.0 * (superficial - eps * u) / (eps * u)
        );
        assert!((superficial - eps * u).abs() < 0.02 * eps * u);
    }
}

/// A NaN anywhere stops the run at once, naming the fluid step, the particle (or cell) and
/// the quantity, and the last checkpoint is one written before the failure.
#[test]
fn a_nan_stops_the_run_naming_where_and_what() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let set = [
        "time.duration_tstar=0.1".to_string(),
        "output.vtk_interval=1.0".into(),
        "output.checkpoint_interval=0.0003".into(),
        format!("output.directory=\"{}\"", out.display()),
    ];
    let s =
        foamdem::scene::from_str(include_str!("../scenes/default.toml"), std::path::Path::new("default.toml"), &set)
            .unwrap();
    let options = foamdem::pipeline::RunOptions { poison_after: Some(3), ..Default::default() };
    let err = format!("{:#}", foamdem::pipeline::run_with(&s, &options).unwrap_err());
    println!("{err}");
    assert!(err.contains("non-finite value after fluid step 3") && err.contains("velocity = [NaN"), "{err}");
    assert!(err.contains("particle ") && err.contains("(slot 0)"), "{err}");
    assert!(err.contains("(after fluid step 2 of this run), is intact"), "{err}");
    let ck: foamdem::pipeline::RunCheckpoint = foamdem::pipeline::read_checkpoint(&out.join("checkpoint.bin")).unwrap();
    assert!(ck.completed_fluid_steps < 3, "checkpoint of step {}", ck.completed_fluid_steps);
    // a failure before the first checkpoint says that there is none
    let early = dir.path().join("early");
    let mut set = set;
    set[3] = format!("output.directory=\"{}\"", early.display());
    let s =
        foamdem::scene::from_str(include_str!("../scenes/default.toml"), std::path::Path::new("default.toml"), &set)
            .unwrap();
    let options = foamdem::pipeline::RunOptions { poison_after: Some(1), ..Default::default() };
    let err = format!("{:#}", foamdem::pipeline::run_with(&s, &options).unwrap_err());
    assert!(err.contains("no checkpoint was written before fluid step 1: the run must start again"), "{err}");
    assert!(!early.join("checkpoint.bin").exists());
}

/// A randomly filled box at <phi> = 0.05 from rest, four-way, with long fluid steps (600
/// DEM substeps): the splitting of the explicit coupling part makes gas plus particle
/// momentum drift step after step; returning each step's imbalance to the gas (the
/// default) keeps the drift at one step's worth. Both are run, so the test shows that the
/// uncorrected drift is real (it must exceed the corrected one tenfold) and that the
/// corrected one stays below 1e-3 of M_p u_t.
#[test]
fn momentum_correction_bounds_the_long_run_drift() {
    let (h, cells) = (3.33 * D, [6usize, 24, 6]);
    let pos = random_fill(cells, h, 0.05, 11);
    let n = pos.len();
    let mut drifts = Vec::new();
    for correct in [false, true] {
        let mut sim = simulation(pos.clone(), cells, h, "beetstra", CouplingMode::FourWay, 3.3e-7, Vector3::zeros());
        sim.substeps = 600;
        sim.momentum_correction = correct;
        let mut history: Vec<f64> = Vec::new();
        for step in 0..60 {
            let s = sim.step();
            if step % 10 == 9 {
                history.push(s.momentum_drift);
            }
            if step == 59 {
                println!(
                    "correction {correct}: n = {n}, drift every 10 steps {}, returned {:.3e}, slip {:.4} m/s",
                    history.iter().map(|d| format!("{d:.2e}")).collect::<Vec<_>>().join(" "),
                    s.momentum_correction,
                    s.slip.y
                );
                drifts.push((s.momentum_drift, history.iter().cloned().fold(0.0, f64::max), s.momentum_correction));
            }
        }
    }
    let (uncorrected, _, _) = drifts[0];
    let (corrected_end, corrected_max, returned) = drifts[1];
    assert!(corrected_max < 1e-3, "corrected drift {corrected_max}");
    assert!(uncorrected > 10.0 * corrected_end.max(1e-6), "uncorrected {uncorrected} vs corrected {corrected_end}");
    // what was returned is about what the uncorrected run lost (same physics, to the
    // first order of the small correction)
    assert!((returned - uncorrected).abs() < 0.3 * uncorrected, "returned {returned} vs drift {uncorrected}");
}

/// The substeps between two gas updates run in place on one team of threads; the result
/// is bitwise that of one double-buffered substep at a time. A colliding, frictional
/// suspension at <phi> = 0.1, four-way, random velocities of about 0.1 m/s, 2 threads, the
/// gas updated every 10 substeps, 4 fluid steps of 700 substeps (so that in-place runs end
/// both at gas updates and at neighbour rebuilds).
#[test]
fn in_place_substeps_equal_one_at_a_time_bitwise() {
    let (h, cells) = (3.33 * D, [6usize, 12, 6]);
    let pos = random_fill(cells, h, 0.1, 5);
    let run = |in_place: bool| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        pool.install(|| {
            let mut sim =
                simulation(pos.clone(), cells, h, "beetstra", CouplingMode::FourWay, 3.3e-7, Vector3::zeros());
            sim.substeps = 700;
            sim.drag_update_interval = 10;
            sim.in_place_substeps = in_place;
            // random velocities of about 0.1 m/s (a fixed sequence): collisions and rebuilds
            let mut state = 12345u64;
            let mut next = || {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            };
            let p = &mut sim.dem.particles;
            for i in 0..p.len() {
                let v = Vector3::new(next(), next(), next()) * 0.2;
                (p.velocity[i], p.velocity_prev[i]) = (v, v);
            }
            for _ in 0..4 {
                sim.step();
            }
            let d = &sim.dem;
            (d.particles.clone(), d.neighbors.builds, d.stats, sim.fluid_state().velocity.clone())
        })
    };
    let (a, b) = (run(true), run(false));
    println!("{} rebuilds, {} pair contacts at the end", a.1, a.2.pair_contacts);
    assert!(a.1 >= 2 && a.2.pair_contacts > 0, "the case must rebuild and collide");
    assert!(a.0.position == b.0.position, "positions differ");
    assert!(a.0.velocity == b.0.velocity, "velocities differ");
    assert!(a.0.angular_velocity == b.0.angular_velocity, "spins differ");
    assert_eq!((a.1, a.2), (b.1, b.2), "rebuilds or contact statistics differ");
    assert!(a.3 == b.3, "gas velocities differ");
}

/// `coupling.drag_update_interval`: u, grad p, eps at the particles and beta re-evaluated
/// every k DEM substeps (the implicit drag update still every substep). A suspension at
/// <phi> = 0.05 settling from rest, two-way (collisions would make the comparison
/// chaotic), 400 substeps per fluid step, 6 fluid steps: the particle velocities converge
/// to those of k = 1 as k shrinks, at first order (the stale values lag by about k/2
/// substeps), and k = 1 is deterministic (two runs bitwise equal).
#[test]
fn drag_update_interval_converges_at_first_order() {
    let (h, cells) = (3.33 * D, [6usize, 12, 6]);
    let pos = random_fill(cells, h, 0.05, 11);
    let run = |k: usize| {
        let mut sim = simulation(pos.clone(), cells, h, "beetstra", CouplingMode::TwoWay, 3.3e-7, Vector3::zeros());
        sim.substeps = 400;
        sim.drag_update_interval = k;
        for _ in 0..6 {
            sim.step();
        }
        let p = &sim.dem.particles;
        // slot order changes at re-sorts: compare by id
        let mut v = vec![Vector3::zeros(); p.len()];
        for i in 0..p.len() {
            v[p.id[i] as usize] = sim.dem.synchronized_velocity(i);
        }
        v
    };
    let reference = run(1);
    assert_eq!(reference, run(1), "k = 1 is deterministic");
    let scale = (reference.iter().map(|v| v.norm_squared()).sum::<f64>() / reference.len() as f64).sqrt();
    let errors: Vec<f64> = [4usize, 16, 64, 256]
        .iter()
        .map(|&k| {
            let v = run(k);
            let e =
                (v.iter().zip(&reference).map(|(a, b)| (a - b).norm_squared()).sum::<f64>() / v.len() as f64).sqrt();
            println!(
                "k = {k:>2}: rms velocity difference from k = 1: {:.3e} of the rms velocity {scale:.3e} m/s",
                e / scale
            );
            e / scale
        })
        .collect();
    let orders: Vec<f64> = errors.windows(2).map(|w| (w[1] / w[0]).log(4.0)).collect();
    println!("observed orders {orders:?}");
    assert!(errors[0] < 1e-3, "k = 4 should be close to every substep: {errors:?}");
    for o in orders {
        assert!((0.7..1.3).contains(&o), "expected first order, got {o:.2}");
    }
}
