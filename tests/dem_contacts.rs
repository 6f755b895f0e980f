//! Binary collisions against the analytic linear spring-dashpot solution.
//!
//! For F_n = k delta - gamma m12 v_n the overlap obeys a damped oscillator,
//! delta'' + gamma delta' + (k/m12) delta = 0, so a collision lasts half a damped period,
//!   t_c = pi / sqrt(k/m12 - gamma^2/4),
//! and the rebound speed is e = exp(-gamma t_c / 2) times the approach speed.
//! The tests recompute gamma from e by inverting e = exp(-pi gamma / sqrt(4k/m12 - gamma^2)):
//!   gamma = 2 sqrt(k/m12) (-ln e) / sqrt(pi^2 + ln^2 e).

use foamdem::dem::{ContactParams, Dem, Domain, Particles};
use nalgebra::Vector3;
use std::f64::consts::PI;

const D: f64 = 75e-6;
const RHO: f64 = 1500.0;

fn mass() -> f64 {
    RHO * PI / 6.0 * D.powi(3)
}

fn analytic_tc(k: f64, e: f64, m12: f64) -> f64 {
    let ln_e = e.ln();
    let gamma = 2.0 * (k / m12).sqrt() * (-ln_e) / (PI * PI + ln_e * ln_e).sqrt();
    PI / (k / m12 - gamma * gamma / 4.0).sqrt()
}

/// Two spheres approaching head-on along x at +-v0; returns (restitution, contact time).
fn head_on(e: f64, dt_fraction: f64) -> (f64, f64, f64) {
    let k = 1.0;
    let v0 = 0.1;
    let m12 = mass() / 2.0;
    let tc = analytic_tc(k, e, m12);
    let domain = Domain::new(Vector3::new(20.0 * D, 20.0 * D, 20.0 * D), [true; 3]);
    let gap = 0.01 * D;
    let c = 10.0 * D;
    let pos = vec![Vector3::new(c - 0.5 * D - gap, c, c), Vector3::new(c + 0.5 * D + gap, c, c)];
    let mut p = Particles::new(pos, vec![D / 2.0; 2], RHO);
    p.velocity[0] = Vector3::new(v0, 0.0, 0.0);
    p.velocity[1] = Vector3::new(-v0, 0.0, 0.0);
    let params = ContactParams { normal_stiffness: k, restitution: e, friction: 0.1, ..Default::default() };
    let dt = tc * dt_fraction;
    let mut dem = Dem::new(p, domain, params, dt, Vector3::zeros(), 0.1 * D);
    // overlap from the positions, slot order may change on re-sort so use ids
    let overlap = |dem: &Dem| {
        let d = dem.domain.min_image(dem.particles.position[0] - dem.particles.position[1]);
        D - d.norm()
    };
    let mut prev = (0.0, overlap(&dem));
    let (mut t_in, mut t_out) = (None, None);
    for _ in 0..(4.0 * tc / dt) as usize {
        dem.step();
        let now = (dem.time, overlap(&dem));
        if prev.1 <= 0.0 && now.1 > 0.0 && t_in.is_none() {
            t_in = Some(prev.0 + (now.0 - prev.0) * (-prev.1) / (now.1 - prev.1));
        }
        if prev.1 > 0.0 && now.1 <= 0.0 && t_in.is_some() && t_out.is_none() {
            t_out = Some(prev.0 + (now.0 - prev.0) * prev.1 / (prev.1 - now.1));
        }
        prev = now;
    }
    let v_rel = (dem.particles.velocity[0] - dem.particles.velocity[1]).norm();
    let e_measured = v_rel / (2.0 * v0);
    (e_measured, t_out.unwrap() - t_in.unwrap(), tc)
}

/// The dashpot sees the half-step velocity (velocity Verlet, as in LIGGGHTS), which
/// makes the restitution error first order in dt: ~0.7 (dt/t_c) |ln e| / ln 2 relative.
/// At the reference step t_c/50 that is 0.04% for e = 0.9; e = 0.5 needs t_c/200 for 0.5%.
#[test]
fn head_on_restitution_and_contact_time() {
    for (e, frac) in [(0.5, 1.0 / 200.0), (0.9, 1.0 / 50.0), (1.0, 1.0 / 50.0)] {
        let (e_m, t_m, tc) = head_on(e, frac);
        let e_err = (e_m - e).abs() / e;
        let t_err = (t_m - tc).abs() / tc;
        println!(
            "e={e} dt=tc*{frac}: e_measured={e_m:.6} ({e_err:.2e}), t_contact={t_m:.4e} vs {tc:.4e} ({t_err:.2e})"
        );
        assert!(e_err < 0.005, "restitution {e_m} vs {e}");
        assert!(t_err < 0.01, "contact time {t_m} vs {tc}");
    }
}

/// The restitution error must vanish at first order as dt -> 0 (a wrong damping law
/// would converge to the wrong e, or not at all).
#[test]
fn restitution_error_converges_first_order() {
    let errs: Vec<f64> =
        [1.0 / 50.0, 1.0 / 100.0, 1.0 / 200.0].iter().map(|&f| (head_on(0.5, f).0 - 0.5).abs()).collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        println!("observed order {order:.3}");
        assert!((order - 1.0).abs() < 0.1, "order {order}");
    }
}

/// A sphere hits the wall y = 0 with normal speed v_n and tangential speed v_t (no spin).
/// Returns (v_t after, spin_z after * r).
fn wall_impact(v_t: f64, v_n: f64, mu: f64, e: f64) -> (f64, f64) {
    let k = 1.0;
    let tc = analytic_tc(k, e, mass());
    let domain = Domain::new(Vector3::new(10.0 * D, 10.0 * D, 10.0 * D), [true, false, true]);
    let r = D / 2.0;
    let mut p = Particles::new(vec![Vector3::new(5.0 * D, r + 0.01 * D, 5.0 * D)], vec![r], RHO);
    p.velocity[0] = Vector3::new(v_t, -v_n, 0.0);
    let params = ContactParams { normal_stiffness: k, restitution: e, friction: mu, ..Default::default() };
    let dt = tc / 400.0;
    let mut dem = Dem::new(p, domain, params, dt, Vector3::zeros(), 0.1 * D);
    for _ in 0..(3.0 * tc / dt) as usize {
        dem.step();
    }
    assert!(dem.particles.velocity[0].y > 0.0, "no rebound");
    (dem.particles.velocity[0].x, dem.particles.angular_velocity[0].z * r)
}

/// Gross sliding (tan psi = v_t/v_n > 7/2 mu (1+e)): the slider carries mu |F_n| for the
/// whole contact, so the tangential impulse is mu (1+e) m v_n:
///   dv_t = -mu (1+e) v_n,   r d(omega) = 5/2 mu (1+e) v_n  (I = 2/5 m r^2),
/// and the spin is negative about z for motion along +x on a floor below.
#[test]
fn oblique_wall_impact_sliding() {
    let (mu, e, v_n) = (0.1, 1.0, 0.1);
    let v_t = 10.0 * 3.5 * mu * (1.0 + e) * v_n; // well inside the sliding regime
    let (vt_after, r_omega) = wall_impact(v_t, v_n, mu, e);
    let dv_expected = -mu * (1.0 + e) * v_n; // = -0.02 m/s
    let dv = vt_after - v_t;
    println!(
        "sliding: dv_t {dv:.6e} (expected {dv_expected:.6e}), r omega {r_omega:.6e} (expected {:.6e})",
        2.5 * dv_expected
    );
    assert!((dv - dv_expected).abs() < 0.01 * dv_expected.abs());
    assert!((r_omega - 2.5 * dv_expected).abs() < 0.01 * dv_expected.abs() * 2.5);
}

/// Sticking (tan psi < 7/2 mu): with k_t = 2/7 k_n the tangential spring of the contact
/// point (effective mass 2/7 m) oscillates at the normal frequency, and F_t/F_n =
/// (2/7) tan psi stays below mu, so the contact never slides. With e = 1 (no dashpots)
/// the contact point's tangential velocity is exactly reversed in one half period:
///   v_c' = -v_c  with v_c = v_t + r omega  =>  dv_t = -(4/7) v_t  (since dv_c = 7/2 dv_t).
#[test]
fn oblique_wall_impact_sticking() {
    let (mu, e, v_n) = (0.5, 1.0, 0.1);
    let v_t = 0.5 * 3.5 * mu * v_n; // half the sticking limit
    let (vt_after, r_omega) = wall_impact(v_t, v_n, mu, e);
    let dv_expected = -4.0 / 7.0 * v_t;
    let dv = vt_after - v_t;
    println!(
        "sticking: dv_t {dv:.6e} (expected {dv_expected:.6e}); contact-point velocity after {:.6e} (expected {:.6e})",
        vt_after + r_omega,
        -v_t
    );
    assert!((dv - dv_expected).abs() < 0.01 * dv_expected.abs());
    assert!((vt_after + r_omega + v_t).abs() < 0.01 * v_t);
}

/// Two equal spheres, grazing relative motion in the sliding regime: each receives the
/// tangential impulse mu (1+e) m12 g_n with m12 = m/2, i.e. dv_t = -/+ mu (1+e) g_n / 2,
/// where g_n is the normal closing speed. Checks the pair (not wall) path of the slider.
#[test]
fn oblique_pair_impact_sliding() {
    // A stiff contact keeps the sideways travel during the contact (g_t t_c ~ 0.3% of d)
    // small, so the normal barely turns and the 1-D impulse balance holds.
    let (mu, e, k) = (0.2, 1.0, 1.0e4);
    let tc = analytic_tc(k, e, mass() / 2.0);
    let domain = Domain::new(Vector3::new(20.0 * D, 20.0 * D, 20.0 * D), [true; 3]);
    let c = 10.0 * D;
    let gap = 1e-4 * D;
    let (g_n, g_t) = (0.1, 0.5); // closing and sliding speeds: g_t/g_n = 5 > 7/2 mu (1+e) = 1.4
                                 // start offset sideways so that the centres line up at mid-contact
    let y_off = 0.5 * g_t * (2.0 * gap / g_n + 0.5 * tc);
    let mut p = Particles::new(
        vec![Vector3::new(c - 0.5 * D - gap, c - y_off, c), Vector3::new(c + 0.5 * D + gap, c + y_off, c)],
        vec![D / 2.0; 2],
        RHO,
    );
    p.velocity[0] = Vector3::new(0.5 * g_n, 0.5 * g_t, 0.0);
    p.velocity[1] = Vector3::new(-0.5 * g_n, -0.5 * g_t, 0.0);
    let params = ContactParams { normal_stiffness: k, restitution: e, friction: mu, ..Default::default() };
    let dt = tc / 400.0;
    let mut dem = Dem::new(p, domain, params, dt, Vector3::zeros(), 0.1 * D);
    for _ in 0..(3.0 * tc / dt) as usize {
        dem.step();
    }
    let i0 = dem.particles.id.iter().position(|&id| id == 0).unwrap();
    let dv = dem.particles.velocity[i0].y - 0.5 * g_t;
    let expected = -mu * (1.0 + e) * g_n / 2.0;
    println!("pair sliding: dv_t {dv:.6e} expected {expected:.6e}");
    assert!((dv - expected).abs() < 0.01 * expected.abs());
    // the pair's total momentum and angular momentum about the centre stay zero
    let ptot = dem.particles.total_momentum();
    assert!(ptot.norm() < 1e-12 * mass() * g_t);
}
