//! Many-particle checks of the DEM engine: conservation laws, Haff's cooling law, contacts
//! across every periodic face/edge/corner, thread-count independence, and contact history
//! surviving neighbour-list rebuilds and re-sorting.

use foamdem::dem::{insertion, ContactParams, Dem, Domain, Particles};
use nalgebra::Vector3;
use std::f64::consts::PI;

const D: f64 = 75e-6;
const RHO: f64 = 1500.0;

fn mass() -> f64 {
    RHO * PI / 6.0 * D.powi(3)
}

fn tc(k: f64, e: f64) -> f64 {
    ContactParams { normal_stiffness: k, restitution: e, ..Default::default() }.contact_time(mass() / 2.0)
}

/// Random gas in a periodic cube of side `side_d` diameters.
fn gas(n: usize, side_d: f64, params: ContactParams, temperature: f64, seed: u64) -> Dem {
    gas_drifting(n, side_d, params, temperature, seed, Vector3::zeros())
}

/// As `gas`, with a uniform velocity added to every particle.
fn gas_drifting(n: usize, side_d: f64, params: ContactParams, temperature: f64, seed: u64, drift: Vector3<f64>) -> Dem {
    let domain = Domain::new(Vector3::repeat(side_d * D), [true; 3]);
    let radii = vec![D / 2.0; n];
    let pos = insertion::random_positions(&domain, &radii, seed).unwrap();
    let mut p = Particles::new(pos, radii, RHO);
    p.velocity = insertion::thermal_velocities(n, temperature, seed).into_iter().map(|v| v + drift).collect();
    let dt = params.contact_time(mass() / 2.0) / 50.0;
    Dem::new(p, domain, params, dt, Vector3::zeros(), 0.1 * D)
}

fn count_for_phi(phi: f64, side_d: f64) -> usize {
    (phi * side_d.powi(3) / (PI / 6.0)).round() as usize
}

#[test]
fn periodic_gas_conserves_momentum() {
    // friction and damping on: every force is a pair force, equal and opposite bitwise
    let params = ContactParams {
        normal_stiffness: 1.0,
        restitution: 0.7,
        friction: 0.5,
        rolling_friction: 0.05,
        ..Default::default()
    };
    let side = 15.0;
    let n = count_for_phi(0.3, side);
    // a net drift so that the momentum is not trivially zero
    let mut dem = gas_drifting(n, side, params, 0.01, 3, Vector3::new(0.05, -0.02, 0.01));
    let p0 = dem.momentum();
    let scale = dem.particles.momentum_scale();
    let mut max_contacts = 0;
    for _ in 0..3000 {
        dem.step();
        max_contacts = max_contacts.max(dem.stats.pair_contacts);
    }
    let drift = (dem.momentum() - p0).norm() / scale;
    println!(
        "n={n}, contacts up to {max_contacts}, rebuilds {}, momentum drift {drift:.3e} of sum m|v|",
        dem.neighbors.builds
    );
    assert!(max_contacts > n / 10, "the test needs many contacts");
    assert!(drift < 1e-12);
}

/// Max |E(t) - E0| / E0 over `steps` steps of an elastic, frictionless gas, E = kinetic +
/// spring energy. Velocity Verlet is symplectic: the error oscillates (second order in dt)
/// with the number of simultaneous contacts instead of drifting.
fn energy_error(phi: f64, dt_fraction: f64, steps: usize) -> (f64, f64, usize) {
    let params = ContactParams { normal_stiffness: 1.0, restitution: 1.0, friction: 0.0, ..Default::default() };
    let side = 12.0;
    let n = count_for_phi(phi, side);
    let mut dem = gas(n, side, params, 0.01, 5);
    dem.dt = tc(1.0, 1.0) * dt_fraction;
    let e0 = dem.total_energy();
    let mut worst: f64 = 0.0;
    let mut contact_steps = 0;
    for _ in 0..steps {
        dem.step();
        contact_steps += dem.stats.pair_contacts;
        worst = worst.max((dem.total_energy() - e0).abs() / e0);
    }
    let end = (dem.total_energy() - e0).abs() / e0;
    println!("phi={phi} dt=tc*{dt_fraction}: n={n} max |E-E0|/E0 = {worst:.3e}, at end {end:.3e}, contact-steps {contact_steps}");
    assert!(contact_steps > 10 * n, "the test needs collisions");
    (worst, end, n)
}

/// The error comes from the step in which a contact starts or ends (the force is only
/// C0 there): O(dt^2) per collision with a random phase. Measured here: at t_c/50 over
/// 1e4 steps 1.3e-4 (phi 0.1), at t_c/100 over 2e4 steps 1.5e-5, at t_c/200 2e-6.
/// The 1e-4 bound is therefore asserted at t_c/100; at t_c/50 the order of convergence is.
#[test]
fn elastic_frictionless_gas_conserves_energy() {
    let (fine, _, _) = energy_error(0.1, 1.0 / 100.0, 10_000);
    assert!(fine < 1e-4);
    // same simulated time at half the step: the error must fall at least as dt^2
    let (coarse, _, _) = energy_error(0.2, 1.0 / 50.0, 5_000);
    let (finer, _, _) = energy_error(0.2, 1.0 / 100.0, 10_000);
    let order = (coarse / finer).log2();
    println!("observed order {order:.2}");
    assert!(order > 1.7, "energy error order {order}");
}

/// Haff's law for a homogeneous cooling granular gas of smooth spheres.
///
/// Derivation (Haff 1983; Brilliantov & Poeschel, Kinetic Theory of Granular Gases, 2004,
/// ch. 6). With T the granular temperature (per-component velocity variance, m^2/s^2):
/// - Enskog collision frequency per particle: omega = 4 sqrt(pi) n d^2 g0 sqrt(T);
/// - a collision of normal closing speed g_n dissipates (1 - e^2) (m/4) g_n^2, and the
///   collision-weighted mean of g_n^2 for Maxwellian velocities is 4T, i.e. (1 - e^2) m T
///   per collision;
/// - n/2 omega collisions per unit volume and time, energy density 3/2 n m T give
///   dT/dt = -(1 - e^2) omega T / 3 = -A T^(3/2), A = 4 sqrt(pi)/3 (1 - e^2) n d^2 g0.
///
/// Solution T(t) = T0 / (1 + t/tau)^2 with 1/tau = A sqrt(T0) / 2
/// = 4 (1 - e^2) phi g0 sqrt(T0) / (sqrt(pi) d)    (using n d^2 = 6 phi / (pi d)),
/// g0 = (1 - phi/2) / (1 - phi)^3 (Carnahan-Starling contact value).
#[test]
fn homogeneous_cooling_follows_haff() {
    let e = 0.9;
    let phi = 0.1;
    // smooth spheres; stiff enough that t_c is far below the collision time (hard-sphere limit)
    let params = ContactParams { normal_stiffness: 10.0, restitution: e, friction: 0.0, ..Default::default() };
    let side = 16.0;
    let n = count_for_phi(phi, side);
    let t0: f64 = 0.01; // m^2/s^2, sqrt(T0) = 0.1 m/s
    let phi_actual = n as f64 * PI / 6.0 / side.powi(3);
    let g0 = (1.0 - phi_actual / 2.0) / (1.0 - phi_actual).powi(3);
    let tau = (PI.sqrt() * D) / (4.0 * (1.0 - e * e) * phi_actual * g0 * t0.sqrt());
    // average over seeds for statistics
    let seeds = [11u64, 12, 13, 14];
    let mut dems: Vec<Dem> = seeds.iter().map(|&s| gas(n, side, params, t0, s)).collect();
    let dt = dems[0].dt;
    let t_end = 3.0 * tau; // T falls by 16x
    let checkpoints = [0.5, 1.0, 2.0, 3.0];
    let mut k = 0;
    let steps = (t_end / dt).ceil() as u64;
    println!("n={n} phi={phi_actual:.4} g0={g0:.4} tau={tau:.4e}s, {steps} steps");
    for step in 1..=steps {
        for dem in &mut dems {
            dem.step();
        }
        let t = step as f64 * dt;
        if k < checkpoints.len() && t >= checkpoints[k] * tau {
            let temp: f64 =
                dems.iter().map(|d| 2.0 * d.particles.translational_energy() / (3.0 * n as f64 * mass())).sum::<f64>()
                    / dems.len() as f64;
            let haff = t0 / (1.0 + t / tau).powi(2);
            let err = (temp - haff) / haff;
            println!("t/tau={:.2}: T={temp:.5e} Haff={haff:.5e} rel.err={err:+.4}", t / tau);
            assert!(err.abs() < 0.05, "Haff deviation {err} at t/tau = {}", t / tau);
            k += 1;
        }
    }
    assert_eq!(k, checkpoints.len());
}

/// A pair straddling each of the 26 faces/edges/corners of a periodic box feels the same
/// force as the same pair in the middle of the box.
#[test]
fn contacts_across_every_periodic_face_edge_and_corner() {
    let side = 8.0 * D;
    let domain = Domain::new(Vector3::repeat(side), [true; 3]);
    let params = ContactParams { normal_stiffness: 1.0, restitution: 0.8, friction: 0.3, ..Default::default() };
    let sep = Vector3::new(0.6, -0.5, 0.62).normalize() * (0.98 * D);
    let vel = Vector3::new(0.03, 0.01, -0.02);
    let force_for = |centre: Vector3<f64>| {
        let mut p = Particles::new(vec![centre - sep * 0.5, centre + sep * 0.5], vec![D / 2.0; 2], RHO);
        p.velocity[0] = vel;
        p.angular_velocity[1] = Vector3::new(10.0, -20.0, 5.0);
        let dem = Dem::new(p, domain.clone(), params, 1e-7, Vector3::zeros(), 0.1 * D);
        let i0 = dem.particles.id.iter().position(|&id| id == 0).unwrap();
        (dem.contact_force(i0).0, dem.stats.pair_contacts)
    };
    let (reference, contacts) = force_for(Vector3::repeat(side / 2.0));
    assert_eq!(contacts, 1);
    assert!(reference.norm() > 0.0);
    let mut cases = 0;
    for dz in -1..=1 {
        for dy in -1..=1 {
            for dx in -1..=1 {
                if (dx, dy, dz) == (0, 0, 0) {
                    continue;
                }
                // centre on the face/edge/corner: both particles sit on opposite sides of the wrap
                let c = Vector3::new(
                    if dx == 0 {
                        side / 2.0
                    } else if dx < 0 {
                        0.0
                    } else {
                        side
                    },
                    if dy == 0 {
                        side / 2.0
                    } else if dy < 0 {
                        0.0
                    } else {
                        side
                    },
                    if dz == 0 {
                        side / 2.0
                    } else if dz < 0 {
                        0.0
                    } else {
                        side
                    },
                );
                let (f, contacts) = force_for(c);
                assert_eq!(contacts, 1, "case {dx},{dy},{dz}");
                assert!(
                    (f - reference).norm() < 1e-9 * reference.norm(),
                    "case {dx},{dy},{dz}: {f:?} vs {reference:?}"
                );
                cases += 1;
            }
        }
    }
    assert_eq!(cases, 26);
}

fn frictional_gas() -> Dem {
    let params = ContactParams {
        normal_stiffness: 1.0,
        restitution: 0.9,
        friction: 0.3,
        rolling_friction: 0.02,
        ..Default::default()
    };
    let side = 20.0;
    gas(count_for_phi(0.25, side), side, params, 0.01, 21)
}

#[test]
fn results_identical_for_any_thread_count() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut dem = frictional_gas();
            dem.run_steps(1500);
            dem
        })
    };
    let a = run(1);
    let b = run(2);
    let c = run(3);
    assert!(a.neighbors.builds > 5);
    for other in [&b, &c] {
        assert_eq!(a.particles.id, other.particles.id);
        assert_eq!(a.particles.position, other.particles.position, "positions differ bitwise");
        assert_eq!(a.particles.velocity, other.particles.velocity);
        assert_eq!(a.particles.angular_velocity, other.particles.angular_velocity);
    }
}

/// Rebuilding the list every step (tiny skin: re-sorts particles and carries the
/// tangential springs by id each time) must give the same trajectory as rarely rebuilding.
/// Summation order changes with the sort, so agreement is to round-off, not bitwise.
#[test]
fn contact_history_survives_rebuilds_and_resorting() {
    let mut rare = frictional_gas();
    let mut often = frictional_gas();
    rare.neighbors.set_skin(&rare.domain, 1.0 * D);
    often.neighbors.set_skin(&often.domain, 1e-9 * D);
    let mut sticking = 0;
    for _ in 0..300 {
        rare.step();
        often.step();
        sticking += rare.stats.pair_contacts - rare.stats.sliding_contacts;
    }
    assert!(often.neighbors.builds >= 290, "often rebuilt {} times", often.neighbors.builds);
    assert!(rare.neighbors.builds < 10);
    assert!(sticking > 100, "the test needs sticking contacts with tangential history");
    let order = |dem: &Dem| {
        let mut idx: Vec<usize> = (0..dem.particles.len()).collect();
        idx.sort_by_key(|&i| dem.particles.id[i]);
        idx
    };
    let (ra, oa) = (order(&rare), order(&often));
    let mut worst: f64 = 0.0;
    for (&i, &j) in ra.iter().zip(&oa) {
        let dv = (rare.particles.angular_velocity[i] - often.particles.angular_velocity[j]).norm();
        worst = worst.max(dv / rare.particles.angular_velocity[i].norm().max(1.0));
        let dx = (rare.particles.velocity[i] - often.particles.velocity[j]).norm();
        worst = worst.max(dx / 0.1);
    }
    println!("worst relative difference {worst:.3e}");
    assert!(worst < 1e-10);
}

/// Skipping the tests of particles whose pairs cannot touch yet (the list's gate) changes
/// nothing: a dense frictional gas with rolling resistance runs bitwise the same with the
/// gate off (every entry tested every step), while the gate does skip particles.
#[test]
fn skipping_distant_pairs_changes_nothing() {
    let mut gated = frictional_gas();
    let mut every = frictional_gas();
    every.neighbors.skip_distant = false;
    let (mut skipped, mut seen) = (0usize, 0usize);
    for _ in 0..1500 {
        gated.step();
        every.step();
        let now = foamdem::dem::neighbor::Gate::new(&gated.neighbors).now;
        for chunk in &gated.neighbors.chunks {
            skipped += chunk.gate.iter().filter(|&&g| g > now).count();
            seen += chunk.gate.len();
        }
    }
    assert!(gated.neighbors.builds > 5 && gated.stats.pair_contacts > 0);
    let share = skipped as f64 / seen as f64;
    println!("skipped {share:.3} of the particle tests");
    assert!(share > 0.2, "the gate must skip tests: {share}");
    assert_eq!(gated.particles.position, every.particles.position, "positions differ bitwise");
    assert_eq!(gated.particles.velocity, every.particles.velocity);
    assert_eq!(gated.particles.angular_velocity, every.particles.angular_velocity);
    assert_eq!(gated.stats, every.stats);
}

/// The in-place steps of `run_steps` (each chunk's velocities and positions written over
/// the ones the other chunks' contact stages still read, in an order that lets no stage
/// see a value of the same step) give the double-buffered trajectory bitwise, on one
/// thread and on three (three blocks of the eight chunks: the second pass for the chunks
/// whose reactions come from another block), every buffer and spring included; without
/// gravity (only the particles in contact are kicked) and with it (every one is).
#[test]
fn in_place_steps_match_double_buffered() {
    for (threads, g) in [(1, 0.0), (3, 0.0), (3, 9.81)] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let gas = || {
            let mut dem = frictional_gas();
            dem.gravity = Vector3::new(0.0, 0.0, -g);
            dem
        };
        let (fast, reference) = pool.install(|| {
            let mut fast = gas();
            fast.run_steps(1500);
            let mut reference = gas();
            for _ in 0..1500 {
                reference.step();
            }
            (fast, reference)
        });
        assert!(fast.neighbors.chunks.len() >= 6 && fast.neighbors.builds > 5 && fast.stats.pair_contacts > 0);
        let (a, b) = (&fast.particles, &reference.particles);
        assert_eq!(a.id, b.id);
        assert_eq!(a.position, b.position, "positions differ bitwise ({threads} threads, g = {g})");
        assert_eq!(a.position_next, b.position_next);
        assert_eq!(a.velocity, b.velocity);
        assert_eq!(a.velocity_prev, b.velocity_prev);
        assert_eq!(a.angular_velocity, b.angular_velocity);
        assert_eq!(a.angular_velocity_prev, b.angular_velocity_prev);
        assert_eq!(fast.stats, reference.stats);
        assert_eq!((fast.time, fast.step_count), (reference.time, reference.step_count));
        for (x, y) in fast.neighbors.chunks.iter().zip(&reference.neighbors.chunks) {
            assert_eq!(x.history, y.history, "springs differ");
        }
    }
}

/// Every position stays in the periodic box: the integration wraps only the particles that
/// were within a skin of a face at the last build (the others cannot reach a face before
/// the next rebuild), and all of them after a step that moved some particle most of a skin.
#[test]
fn positions_stay_in_the_box() {
    // a dilute gas streaming diagonally: at 0.3 m/s every particle crosses the faces of a
    // 20 d box (1.5 mm) about every 5 ms, i.e. every 6000 steps of 0.81 us; 20000 steps
    // cross each particle's faces a few times, in- and double-buffered alike
    let params = ContactParams { normal_stiffness: 1.0, restitution: 0.9, friction: 0.1, ..Default::default() };
    let side = 20.0;
    let mut dem = gas_drifting(count_for_phi(0.05, side), side, params, 0.01, 5, Vector3::new(0.3, -0.2, 0.25));
    let length = dem.domain.length;
    let inside = |dem: &Dem| {
        dem.particles
            .position
            .iter()
            .chain(&dem.particles.position_next)
            .all(|x| (0..3).all(|k| x[k] >= 0.0 && x[k] < length[k]))
    };
    let mut crossings = 0usize;
    let mut before = dem.particles.position.clone();
    let mut ids = dem.particles.id.clone();
    for batch in 0..1000 {
        if batch % 2 == 0 {
            dem.run_steps(19);
        } else {
            dem.step();
        }
        assert!(inside(&dem), "a position left the box after batch {batch}");
        // a jump of more than half a box along an axis is a crossing
        let mut old = vec![Vector3::zeros(); before.len()];
        for (slot, &id) in ids.iter().enumerate() {
            old[id as usize] = before[slot];
        }
        for (slot, &id) in dem.particles.id.iter().enumerate() {
            let d = dem.particles.position[slot] - old[id as usize];
            crossings += (0..3).filter(|&k| d[k].abs() > 0.5 * length[k]).count();
        }
        before.clone_from(&dem.particles.position);
        ids.clone_from(&dem.particles.id);
    }
    let n = dem.particles.len();
    assert!(crossings > 3 * n, "{crossings} face crossings by {n} particles");

    // one particle a skin and a fifth from the low x face, moving 1.5 skins toward it in the
    // first drift (inside `Dem::new`): it was not near a face at the build, so only the
    // wrap-everyone rule brings it back, to L - 0.3 skin
    let skin = 0.1 * D;
    let domain = Domain::new(Vector3::repeat(side * D), [true; 3]);
    let half = 0.5 * side * D;
    let positions = vec![Vector3::new(1.2 * skin, half, half), Vector3::new(half, half, half)];
    let mut p = Particles::new(positions, vec![D / 2.0; 2], RHO);
    let dt = tc(1.0, 0.9) / 50.0;
    p.velocity[0] = Vector3::new(-1.5 * skin / dt, 0.0, 0.0);
    let dem = Dem::new(p, domain, params, dt, Vector3::zeros(), skin);
    let slot = dem.particles.id.iter().position(|&id| id == 0).unwrap();
    let x = dem.particles.position_next[slot].x;
    let want = side * D - 0.3 * skin;
    assert!((x - want).abs() < 1e-12 * side * D, "x = {x}, want L - 0.3 skin = {want}");
}
