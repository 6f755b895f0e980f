//! Drag laws, filtered corrections and the extra fluid forces against values worked out
//! independently of the implementation (limits, hand arithmetic shown, published figures).

use approx::assert_relative_eq;
use foamdem::drag::filtered::*;
use foamdem::drag::forces::*;
use foamdem::drag::{self, laws::*, DragLaw, Fluid};
use nalgebra::Vector3;
use std::f64::consts::PI;

const GAS: Fluid = Fluid { density: 1.3, viscosity: 1.8e-5 };
const D: f64 = 75e-6;
const RHO_P: f64 = 1500.0;
const G: f64 = 9.81;

fn all_laws() -> Vec<Box<dyn DragLaw>> {
    drag::LAWS.iter().map(|c| (c.build)()).collect()
}

/// phi -> 0 and Re -> 0: every law tends to Stokes drag, beta = 18 mu / d^2
/// (= 3 pi mu d |w| per particle). Di Felice's Dallavalle Cd tends to 4.8^2/Re = 23.04/Re,
/// i.e. 0.96 of Stokes, as published.
#[test]
fn stokes_limit() {
    let stokes = 18.0 * GAS.viscosity / (D * D);
    for law in all_laws() {
        let beta = law.beta(1e-15, 1e-9, D, &GAS); // Tenneti has a phi^(1/3) term: phi must be tiny
        let expected = if law.name() == "di-felice" { stokes * 23.04 / 24.0 } else { stokes };
        assert_relative_eq!(beta, expected, max_relative = 1e-4);
    }
}

/// Published single-particle terminal velocities of the reference particle (docs/physics.md):
/// 0.2320 m/s for Beetstra, 0.2185 m/s for Wen-Yu and Schiller-Naumann.
#[test]
fn terminal_velocities_match_physics_md() {
    for (name, u) in [("beetstra", 0.2320), ("wen-yu", 0.2185), ("schiller-naumann", 0.2185)] {
        let law = drag::law_by_name(name).unwrap();
        let ut = drag::terminal_velocity(law.as_ref(), D, RHO_P, &GAS, G).unwrap();
        assert!((ut - u).abs() < 0.00006, "{name}: {ut}");
    }
}

/// Spot values, each worked out by hand from docs/physics.md section 3 (Re = rho d eps w / mu).
#[test]
fn hand_computed_spot_values() {
    // Beetstra, phi = 0.3, w = 0.1 m/s: eps = 0.7, Re = 1.3*75e-6*0.7*0.1/1.8e-5 = 0.379167
    //   10 phi/eps^2 = 6.122449; eps^2 (1 + 1.5 sqrt 0.3) = 0.49*1.821584 = 0.892576
    //   Re term: 0.413*0.379167/(24*0.49) = 0.013316; [1/0.7 + 3*0.7*0.3 + 8.4*Re^-0.343]
    //   = 1.428571 + 0.63 + 11.4938 = 13.5524; / [1 + 10^0.9 * Re^-1.1] = 1 + 7.9433*2.9065 = 24.088
    //   -> 0.007491; F = 7.022641; beta = 18*1.8e-5*0.7*7.022641/75e-6^2 = 283153 kg m^-3 s^-1
    assert_relative_eq!(Beetstra.beta(0.3, 0.1, D, &GAS), 283152.877, max_relative = 1e-6);
    // Wen-Yu, phi = 0.1, w = 0.2: Re = 0.975, Cd = 24/0.975 (1 + 0.15*0.975^0.687) = 28.24403
    //   beta = 0.75*28.24403*1.3*0.2*0.9^-1.65/75e-6 = 73.4345 * 1.18975 / 1e-3 ... = 87377.5
    assert_relative_eq!(WenYu.beta(0.1, 0.2, D, &GAS), 87377.539, max_relative = 1e-6);
    // Tang, phi = 0.4, w = 0.05: Re = 0.1625, F = 11.998255, beta = 18 mu 0.6 F / d^2 = 414660
    assert_relative_eq!(Tang.beta(0.4, 0.05, D, &GAS), 414659.702, max_relative = 1e-6);
    // Tenneti, phi = 0.2, w = 0.1: Re = 0.433333, F = 5.076230, beta = 18 mu 0.64 F / d^2 = 187130
    assert_relative_eq!(Tenneti.beta(0.2, 0.1, D, &GAS), 187130.131, max_relative = 1e-6);
    // Koch-Hill, phi = 0.1, w = 0.1: Re = 0.4875, F0 = 2.823229, F3 = 0.127789,
    //   beta = 18 mu 0.81 (F0 + F3 Re/2) / d^2 = 133174
    assert_relative_eq!(KochHill.beta(0.1, 0.1, D, &GAS), 133173.855, max_relative = 1e-6);
    // Di Felice, phi = 0.2, w = 0.1: Re = 0.433333, Cd = (0.63 + 4.8/sqrt Re)^2 = 62.75370,
    //   chi = 3.585422, beta = 0.75 Cd rho w 0.8^(2-chi) / d = 116205
    assert_relative_eq!(DiFelice.beta(0.2, 0.1, D, &GAS), 116205.308, max_relative = 1e-6);
    // Gidaspow, phi = 0.4 (Ergun branch), w = 0.05:
    //   150*0.4*1.8e-5/(0.6*75e-6^2) + 1.75*1.3*0.05/75e-6 = 320000 + 1516.667 = 321516.67
    assert_relative_eq!(Gidaspow.beta(0.4, 0.05, D, &GAS), 321516.6666667, max_relative = 1e-12);
}

/// Continuity at every switch point of the smooth laws, and the published jumps where the
/// laws themselves are discontinuous (so a misplaced switch fails).
#[test]
fn switch_points() {
    let below = |l: &dyn DragLaw, phi: f64, w: f64| l.beta(phi - 1e-12, w, D, &GAS);
    let above = |l: &dyn DragLaw, phi: f64, w: f64| l.beta(phi + 1e-12, w, D, &GAS);
    // Schiller-Naumann and Wen-Yu: Cd(Re = 1000^-) = 24/1000 (1 + 0.15 1000^0.687) = 0.43827
    // against 0.44 above: a 0.39% jump, as published.
    let w1000 = 1000.0 * GAS.viscosity / (GAS.density * D);
    let sn_jump = SchillerNaumann.beta(0.0, w1000 * (1.0 + 1e-12), D, &GAS)
        / SchillerNaumann.beta(0.0, w1000 * (1.0 - 1e-12), D, &GAS);
    let cd_below = 24.0 / 1000.0 * (1.0 + 0.15 * 1000f64.powf(0.687));
    assert_relative_eq!(sn_jump, 0.44 / cd_below, max_relative = 1e-9);
    // Gidaspow at eps = 0.8 (phi = 0.2), w = 0.05: Ergun 121516.7 below, Wen-Yu 109505.8 above.
    let g = Gidaspow;
    assert_relative_eq!(below(&g, 0.2, 0.05), 109505.83, max_relative = 1e-6); // phi < 0.2: eps > 0.8, Wen-Yu
    assert_relative_eq!(above(&g, 0.2, 0.05), 121516.67, max_relative = 1e-6);
    // Koch-Hill F0 branches at phi = 0.4: 10*0.4/0.6^3 = 18.5185 above; the low-phi fit gives
    // [1 + 3 sqrt(0.2) + 135/64*0.4 ln 0.4 + 6.456]/[1 + 0.2724 - 1.3568 + 0.52224] = 11.18...
    // published jump; checked by value on both sides.
    assert_relative_eq!(KochHill::f0(0.4), 18.518_518_518_518_52, max_relative = 1e-12);
    let low = (1.0 + 3.0 * 0.2f64.sqrt() + 135.0 / 64.0 * 0.4 * 0.4f64.ln() + 16.14 * 0.4)
        / (1.0 + 0.681 * 0.4 - 8.48 * 0.16 + 8.16 * 0.064);
    assert_relative_eq!(KochHill::f0(0.4 - 1e-12), low, max_relative = 1e-9);
    // the smooth laws: no jump anywhere on a fine grid in phi and Re
    for law in [&Beetstra as &dyn DragLaw, &Tang, &Tenneti, &DiFelice] {
        for k in 1..60 {
            let phi = k as f64 * 0.01;
            for w in [1e-3, 0.05, 0.3, 3.0] {
                let (a, b) = (below(law, phi, w), above(law, phi, w));
                assert!((a - b).abs() < 1e-8 * a, "{} jumps at phi {phi}", law.name());
            }
        }
    }
}

/// Outside the fitted range the laws stay finite and positive: phi above the limit, Re far
/// above 1000, slip exactly zero, phi = 0, NaN inputs.
#[test]
fn finite_everywhere() {
    for law in all_laws() {
        for phi in [0.0, 1e-12, 0.3, 0.6, 0.65, 0.7, 0.9, 1.0, 2.0, -0.5, f64::NAN] {
            for w in [0.0, 1e-300, 1e-6, 0.2, 50.0, 1e4, -0.3, f64::NAN] {
                let b = law.beta(phi, w, D, &GAS);
                assert!(b.is_finite() && b > 0.0, "{}: beta({phi}, {w}) = {b}", law.name());
            }
        }
    }
}

/// Every law evaluated for many particles at once (the coupled substeps' path, SIMD lanes
/// with their own exp and ln for Beetstra) agrees with the one-at-a-time `beta` within
/// `MANY_TOLERANCE` over phi 0-0.7 and Re 1e-12 to 1e5 (slips from 0 to 2000 m/s), with the
/// inputs that clamp (phi < 0 or NaN, zero and NaN slip), in batches of every length 1-9
/// (so the padded last group of four is covered), and a particle's value does not depend
/// on the batch it is in: bitwise the same alone and among others.
#[test]
fn many_at_once_agrees_with_one_at_a_time() {
    let mut phi = Vec::new();
    let mut slip = Vec::new();
    for k in 0..=70 {
        for w in [0.0, 1e-9, 1e-6, 1e-3, 0.01, 0.05, 0.1, 0.23, 0.5, 1.0, 3.0, 10.0, 100.0, 2000.0] {
            phi.push(k as f64 * 0.01);
            slip.push(w);
        }
    }
    phi.extend([-0.5, f64::NAN, 0.9, 0.3, 0.3]);
    slip.extend([0.2, 0.2, 0.2, f64::NAN, -0.4]);
    let diameter: Vec<f64> = (0..phi.len()).map(|i| D * (1.0 + 0.1 * (i % 3) as f64)).collect();
    let (mut worst, mut worst_gas_solid): (f64, f64) = (0.0, 0.0);
    for law in all_laws() {
        let mut many = vec![0.0; phi.len()];
        law.beta_many(&phi, &slip, &diameter, &GAS, &mut many);
        for i in 0..phi.len() {
            let one = law.beta(phi[i], slip[i], diameter[i], &GAS);
            let rel = (many[i] - one).abs() / one;
            worst = worst.max(rel);
            if (0.01..=1.0).contains(&slip[i]) {
                worst_gas_solid = worst_gas_solid.max(rel);
            }
            assert!(
                rel <= drag::MANY_TOLERANCE,
                "{}: phi {} slip {}: many {} one {} (relative {rel:e})",
                law.name(),
                phi[i],
                slip[i],
                many[i],
                one
            );
        }
        for len in 1..=9 {
            for start in [0, 3, 101] {
                let mut part = vec![0.0; len];
                let r = start..start + len;
                law.beta_many(&phi[r.clone()], &slip[r.clone()], &diameter[r.clone()], &GAS, &mut part);
                for (k, i) in r.enumerate() {
                    assert_eq!(part[k].to_bits(), many[i].to_bits(), "{}: batch of {len} at {start}", law.name());
                }
            }
        }
    }
    println!("largest relative difference, many at once vs one at a time: {worst:e} ({worst_gas_solid:e} at slips 0.01-1 m/s)");
}

/// The homogeneous-suspension solver satisfies beta w = (1 - phi)(rho_p - rho_f) g to
/// round-off, and slip falls monotonically with phi (hindered settling).
#[test]
fn homogeneous_slip_balances_the_weight() {
    for law in all_laws() {
        let mut last = f64::INFINITY;
        for phi in [0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5] {
            let w = drag::homogeneous_slip(law.as_ref(), phi, D, RHO_P, &GAS, G).unwrap();
            let lhs = law.beta(phi, w, D, &GAS) * w;
            let rhs = (1.0 - phi) * (RHO_P - GAS.density) * G;
            assert_relative_eq!(lhs, rhs, max_relative = 1e-11);
            if law.name() != "schiller-naumann" {
                assert!(w < last, "{}: slip must fall with phi", law.name());
            }
            last = w;
        }
    }
}

fn rs(variant: RadlSundaresanVariant, filter: f64) -> RadlSundaresan {
    RadlSundaresan::new(RadlSundaresanCoefficients::published(variant), D, 65.0, filter)
}

/// h(phi) and a(phi) of Radl & Sundaresan: continuous at every switch point (to the
/// rounding of the published coefficients, 2e-3) except a at phi = 0.016, where the
/// published fit jumps from 21.51 to 2.465; the alternative a-coefficient jumps at 0.40.
#[test]
fn radl_sundaresan_coefficients() {
    let c = RadlSundaresanCoefficients::published(RadlSundaresanVariant::Continuous);
    for &p in &c.h.breakpoints() {
        let (l, r) = (c.h.eval(p - 1e-12), c.h.eval(p + 1e-12));
        assert!((l - r).abs() < 2e-3, "h jumps at {p}: {l} {r}");
    }
    assert!(c.h.eval(0.6).abs() < 1e-3 && c.h.eval(0.61) == 0.0);
    for &p in &c.a.breakpoints() {
        let (l, r) = (c.a.eval(p - 1e-12), c.a.eval(p + 1e-12));
        if p == 0.016 {
            // 1.96 + 29.40*0.016 + 164.91*0.016^2 - 1923*0.016^3
            // = 1.96 + 0.4704 + 0.042217 - 0.007877 = 2.464740
            assert_relative_eq!(l, 21.51);
            assert_relative_eq!(r, 2.464740, max_relative = 1e-5);
        } else {
            assert!((l - r).abs() < 6e-3, "a jumps at {p}: {l} {r}");
        }
    }
    let alt = RadlSundaresanCoefficients::published(RadlSundaresanVariant::Alternative);
    // 2.68 - 8.20*0.15 + 2.18*0.15^2 + 112.33*0.15^3 = 1.87815 against 1.79 above
    assert_relative_eq!(alt.a.eval(0.4 - 1e-12), 1.878152, max_relative = 1e-5);
    assert!(alt.source.contains("-8.2"));
    // coefficients are data: they round-trip through JSON
    let json = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<RadlSundaresanCoefficients>(&json).unwrap(), c);
}

/// H = h/(1 + a L_c/Delta): -> h for Delta >> L_c, -> 0 for Delta -> 0, and one spot value.
#[test]
fn radl_sundaresan_correction() {
    let l_c = D * 65f64.cbrt(); // 65^(1/3) = 4.020726 d_p
    let phi = 0.2;
    // h(0.2) = 0.887 + 1.03*0.02 - 5.17*0.0004 + 5.99*8e-6 = 0.905580
    // a(0.2) = 3.52 - 17.99*0.02 + 128.8*0.0004 - 603*8e-6 = 3.206896
    // H = 0.905580 / (1 + 3.206896 * 0.4020726) = 0.395553 for Delta = 10 d_p
    let (h, a) = (0.905580, 3.206896);
    let filter = 10.0 * D;
    let expected = 1.0 - h / (1.0 + a * l_c / filter);
    let r = rs(RadlSundaresanVariant::Continuous, filter);
    assert_relative_eq!(r.factor(phi, 0.1), expected, max_relative = 1e-6);
    assert_relative_eq!(rs(RadlSundaresanVariant::Continuous, 1e9).h_total(phi), h, max_relative = 1e-6);
    assert!(rs(RadlSundaresanVariant::Continuous, 1e-12).h_total(phi) < 1e-6);
    // as a wrapper of any law
    let f = Filtered::new(Box::new(Beetstra), Box::new(r.clone()));
    assert_eq!(f.name(), "radl-sundaresan(beetstra)");
    assert_relative_eq!(
        f.beta(phi, 0.1, D, &GAS),
        r.factor(phi, 0.1) * Beetstra.beta(phi, 0.1, D, &GAS),
        max_relative = 1e-15
    );
    // filtered drag never exceeds microscopic drag and is finite at phi = 0 and slip = 0
    for k in 0..=70 {
        let p = k as f64 * 0.01;
        let fac = r.factor(p, 0.0);
        assert!((0.0..=1.0).contains(&fac), "factor {fac} at {p}");
    }
}

#[test]
fn igci_and_sarkar() {
    let v_t = stokes_settling_velocity(D, RHO_P, &GAS, G);
    // (1500 - 1.3)*9.81*75e-6^2/(18*1.8e-5) = 14702.247*5.625e-9/3.24e-4 = 0.2552473 m/s
    assert_relative_eq!(v_t, 0.2552473, max_relative = 1e-6);
    let filter = 10.0 * D;
    let ig = Igci2012::new(filter, v_t, G);
    // Delta* = 7.5e-4*9.81/0.2552473^2 = 0.1129296; D*^1.6 = exp(1.6 ln 0.1129296) = 0.030508
    // f = 0.030508 / (0.030508 + 0.4) = 0.070877
    assert_relative_eq!(ig.filter_size_star, 0.1129296, max_relative = 1e-5);
    assert_relative_eq!(ig.f(), 0.0708771, max_relative = 1e-4);
    // G is continuous at 0.18 to the rounding of its fit: 0.18^0.24 (1.48 + e^-3.24) = 1.0066
    assert_relative_eq!(Igci2012::g(0.18 - 1e-12), 1.00664, max_relative = 1e-4);
    // h at phi = 0.1 (third branch): 0.868 e^-0.038 - 0.176 e^-11.92 = 0.835635
    assert_relative_eq!(Igci2012::h(0.1), 0.835635, max_relative = 1e-5);
    // h pieces meet within 1% at 0.0012, 0.014, 0.25, 0.455 and reach 0 at 0.59
    for p in [0.0012, 0.014, 0.25, 0.455] {
        let (l, r) = (Igci2012::h(p - 1e-12), Igci2012::h(p + 1e-12));
        assert!((l - r).abs() < 0.01 * l.max(r), "Igci h jumps at {p}: {l} {r}");
    }
    assert!(Igci2012::h(0.59).abs() < 1e-12 && Igci2012::h(0.6) == 0.0);

    let sk = Sarkar2016::new(filter, v_t, G);
    // phi = 0.2, V* = 1: Delta* floored at 0.5, c = 0.049 (2 - 1) = 0.049,
    // H = (0.9506 + 0.1708) 0.2^(0.049 + 0.3358) = 1.1214 * 0.538166 = 0.603499
    assert_relative_eq!(sk.h(0.2, v_t), 1.1214 * 0.2f64.powf(0.3848), max_relative = 1e-9);
    assert_eq!(sk.h(0.2, 0.0), 0.0);
    assert!(sk.h(0.9, 10.0 * v_t) <= 0.97);
    let f = Filtered::with_wen_yu(Box::new(sk));
    assert_eq!(f.name(), "sarkar-2016(wen-yu)");
    assert!(f.beta(0.3, 0.0, D, &GAS).is_finite());
}

/// Rotational drag: T = 8 pi mu r^3 Omega in the Stokes limit (Re_R < 32), and the
/// Dennis et al. branch meets it at Re_R = 32 (64 pi/32 = 6.2832 vs 12.9/sqrt 32 + 128.4/32 = 6.2929).
#[test]
fn hydrodynamic_torque_limits() {
    let spin = Vector3::new(0.0, 0.0, 100.0);
    let t = hydrodynamic_torque(D, spin, Vector3::zeros(), &GAS);
    let stokes = -8.0 * PI * GAS.viscosity * (D / 2.0).powi(3) * 100.0;
    assert_relative_eq!(t.z, stokes, max_relative = 1e-12);
    assert_eq!(hydrodynamic_torque(D, spin, spin * 2.0, &GAS), Vector3::zeros());
    let (a, b) = (rotational_drag_coefficient(32.0), rotational_drag_coefficient(32.0 + 1e-9));
    assert!((a - b).abs() / a < 0.002);
}

/// The OU fluctuating drag has zero mean, the requested variance and autocorrelation
/// e^(-lag/tau), and its draws do not depend on the order of evaluation.
#[test]
fn fluctuating_drag_statistics() {
    let fd = FluctuatingDrag { relative_intensity: 0.2, correlation_time: 1e-3, seed: 42 };
    let (mean_drag, dt) = (1e-9, 1e-4);
    let n = 200_000u64;
    let mut f = Vector3::zeros();
    let mut xs = Vec::with_capacity(n as usize);
    for step in 0..n {
        f = fd.advance(f, mean_drag, 7, step, dt);
        xs.push(f.x / (0.2 * mean_drag));
    }
    let xs = &xs[1000..];
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64;
    let lag = 10; // = tau
    let cov = xs.windows(lag + 1).map(|w| (w[0] - m) * (w[lag] - m)).sum::<f64>() / (xs.len() - lag) as f64;
    // correlated samples: about n dt / (2 tau) = 1e4 independent ones -> errors ~1-3%
    assert!(m.abs() < 0.05, "mean {m}");
    assert!((var - 1.0).abs() < 0.05, "variance {var}");
    assert!((cov / var - (-1.0f64).exp()).abs() < 0.05, "autocorrelation {}", cov / var);
    assert_eq!(normals(42, 7, 5), normals(42, 7, 5));
    assert_ne!(normals(42, 7, 5), normals(42, 8, 5));
}

/// `foamdem drag --json`: the documented keys, and rows that satisfy the force balance.
#[test]
fn drag_command_json() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_foamdem"))
        .args(["drag", "--law", "wen-yu", "--phi", "0.05,0.25", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["law"], "wen-yu");
    let ut = v["terminal_velocity"].as_f64().unwrap();
    assert!((ut - 0.2185).abs() < 1e-4);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        let (phi, w) = (r["phi"].as_f64().unwrap(), r["slip"].as_f64().unwrap());
        assert_relative_eq!(r["slip_over_terminal"].as_f64().unwrap(), w / ut, max_relative = 1e-12);
        assert_relative_eq!(
            WenYu.beta(phi, w, D, &GAS) * w,
            (1.0 - phi) * (RHO_P - GAS.density) * G,
            max_relative = 1e-10
        );
    }
    let bad =
        std::process::Command::new(env!("CARGO_BIN_EXE_foamdem")).args(["drag", "--law", "stokes"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("beetstra"));
}
