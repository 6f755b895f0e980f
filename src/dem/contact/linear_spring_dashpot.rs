//! Linear spring-dashpot normal force with a tangential spring, dashpot and Coulomb
//! slider (Luding-style; docs/physics.md section 2).
//!
//! normal:     F_n = k_n delta - gamma_n m_12 v_n           (along n, from j to i)
//! tangential: F_t = -k_t xi - gamma_t m_12 v_t,  |F_t| <= mu |F_n|
//! xi is the accumulated tangential displacement of the contact, kept across steps,
//! rotated into the current tangent plane each step (magnitude kept), and truncated to
//! the slider's limit while sliding.
//!
//! The normal force is not clipped at zero: the analytic restitution and contact time
//! e = exp(-pi gamma_n / sqrt(4 k_n/m_12 - gamma_n^2)), t_c = pi / sqrt(k_n/m_12 - gamma_n^2/4)
//! hold exactly for the unclipped law, and these are what the scene's `restitution`
//! promises. The short tensile tail near separation is the known price.

use nalgebra::Vector3;
use std::f64::consts::PI;

/// Material parameters of the contact, as the scene gives them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactParams {
    /// k_n (N/m)
    pub normal_stiffness: f64,
    /// e in (0, 1]
    pub restitution: f64,
    /// Coulomb coefficient mu_pp
    pub friction: f64,
    /// k_t / k_n (default 2/7)
    pub tangential_stiffness_ratio: f64,
    /// gamma_t / gamma_n (default 1)
    pub tangential_damping_ratio: f64,
    /// rolling-resistance coefficient mu_r (0 = off)
    pub rolling_friction: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            normal_stiffness: 1.0,
            restitution: 0.9,
            friction: 0.1,
            tangential_stiffness_ratio: 2.0 / 7.0,
            tangential_damping_ratio: 1.0,
            rolling_friction: 0.0,
        }
    }
}

impl ContactParams {
    /// gamma_n / sqrt(k_n / m_12): a pure function of e, so the damping of any pair is
    /// one multiply and one sqrt away.
    pub fn damping_factor(&self) -> f64 {
        let ln_e = self.restitution.ln();
        2.0 * (-ln_e) / (PI * PI + ln_e * ln_e).sqrt()
    }

    /// gamma_n (1/s) for a pair of reduced mass m_12 (kg).
    pub fn normal_damping(&self, reduced_mass: f64) -> f64 {
        self.damping_factor() * (self.normal_stiffness / reduced_mass).sqrt()
    }

    /// Duration of a binary collision for a pair of reduced mass m_12 (s).
    pub fn contact_time(&self, reduced_mass: f64) -> f64 {
        let g = self.normal_damping(reduced_mass);
        PI / (self.normal_stiffness / reduced_mass - 0.25 * g * g).sqrt()
    }
}

/// What the contact law needs to know of one pair, seen from particle i.
/// For a wall, `radius_j = 0`, the wall's velocity and spin are zero and the mass is
/// infinite (`inv_mass_j = 0`).
#[derive(Clone, Copy, Debug)]
pub struct PairKinematics {
    /// x_i - x_j, minimum image (m)
    pub separation: Vector3<f64>,
    pub radius_i: f64,
    pub radius_j: f64,
    pub inv_mass_i: f64,
    pub inv_mass_j: f64,
    pub velocity_i: Vector3<f64>,
    pub velocity_j: Vector3<f64>,
    pub spin_i: Vector3<f64>,
    pub spin_j: Vector3<f64>,
}

#[derive(Clone, Copy, Debug, Default)]
pub struct PairResult {
    pub force_on_i: Vector3<f64>,
    pub torque_on_i: Vector3<f64>,
    /// torque of the tangential force on j (N m; zero for a wall), whose contact point sits
    /// at +r_j n: (r_j / r_i) torque_on_i
    pub torque_on_j: Vector3<f64>,
    /// delta (m), positive in contact
    pub overlap: f64,
    /// |F_n| (N), for rolling resistance and statistics
    pub normal_force: f64,
    /// true when the Coulomb slider is active
    pub sliding: bool,
}

/// The precomputed law used in the force loop.
#[derive(Clone, Copy, Debug)]
pub struct ContactLaw {
    pub params: ContactParams,
    damping_factor: f64,
    tangential_stiffness: f64,
    /// 1 / k_t (m/N), 0 without a tangential spring
    tangential_compliance: f64,
}

impl ContactLaw {
    pub fn new(params: ContactParams) -> Self {
        let k_t = params.tangential_stiffness_ratio * params.normal_stiffness;
        Self {
            damping_factor: params.damping_factor(),
            tangential_stiffness: k_t,
            tangential_compliance: if k_t > 0.0 { 1.0 / k_t } else { 0.0 },
            params,
        }
    }

    /// Force and torque on i, updating the pair's tangential history `xi` (m).
    /// Call only when the pair overlaps (`overlap > 0`); `dist` = |separation|.
    #[inline(always)]
    pub fn force(&self, p: &PairKinematics, dist: f64, xi: &mut Vector3<f64>, dt: f64) -> PairResult {
        let overlap = p.radius_i + p.radius_j - dist;
        // one division where the formulas have several: the force loop is bound by their
        // latency
        let n = p.separation * (1.0 / dist);
        // m_12 = 1/(1/m_i + 1/m_j): symmetric under i <-> j
        let reduced_mass = 1.0 / (p.inv_mass_i + p.inv_mass_j);
        let k_n = self.params.normal_stiffness;
        // gamma_n m_12 = c sqrt(k_n / m_12) m_12 = c sqrt(k_n m_12) (N s/m)
        let normal_damping = self.damping_factor * (k_n * reduced_mass).sqrt();

        let v_rel = p.velocity_i - p.velocity_j;
        let spin_sum = p.spin_i * p.radius_i + p.spin_j * p.radius_j;
        // velocity of i's contact point relative to j's
        let v_contact = v_rel - spin_sum.cross(&n);
        let v_n = v_rel.dot(&n);
        let f_n = k_n * overlap - normal_damping * v_n;
        let v_t = v_contact - n * v_contact.dot(&n);

        let mut force = n * f_n;
        let mut torque = Vector3::zeros();
        let mut torque_j = Vector3::zeros();
        let mut sliding = false;

        if self.params.friction > 0.0 && self.tangential_stiffness > 0.0 {
            // rotate the stored displacement into the current tangent plane, keeping its length
            let old_len2 = xi.norm_squared();
            if old_len2 > 0.0 {
                let projected = *xi - n * xi.dot(&n);
                let new_len2 = projected.norm_squared();
                *xi = if new_len2 > 0.0 { projected * (old_len2 / new_len2).sqrt() } else { Vector3::zeros() };
            }
            *xi += v_t * dt;
            // gamma_t m_12 (N s/m)
            let tangential_damping = self.params.tangential_damping_ratio * normal_damping;
            let k_t = self.tangential_stiffness;
            let mut f_t = -(*xi * k_t) - v_t * tangential_damping;
            let limit = self.params.friction * f_n.abs();
            let f_t_len2 = f_t.norm_squared();
            if f_t_len2 > limit * limit {
                sliding = true;
                let f_t_len = f_t_len2.sqrt();
                f_t *= limit / f_t_len;
                // spring stretched only as far as the slider allows (Luding 2008, eq. 12)
                *xi = -(f_t + v_t * tangential_damping) * self.tangential_compliance;
            }
            force += f_t;
            // contact point of i sits at -r_i n from its centre
            torque = (n * (-p.radius_i)).cross(&f_t);
            // j's contact point at +r_j n, and the force on j is -f_t
            torque_j = (n * (-p.radius_j)).cross(&f_t);
        }

        PairResult {
            force_on_i: force,
            torque_on_i: torque,
            torque_on_j: torque_j,
            overlap,
            normal_force: f_n.abs(),
            sliding,
        }
    }

    /// Elastic energy stored in a contact (J): normal and tangential springs.
    pub fn elastic_energy(&self, overlap: f64, xi: &Vector3<f64>) -> f64 {
        0.5 * self.params.normal_stiffness * overlap * overlap + 0.5 * self.tangential_stiffness * xi.norm_squared()
    }
}
