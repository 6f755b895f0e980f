//! The particle phase: soft-sphere DEM with a full Verlet neighbour list, per-contact
//! tangential history and velocity-Verlet (kick-drift-kick) time integration.
//!
//! Public face: [`Dem`] (the stage that owns particles and advances them), [`Particles`],
//! [`Domain`], the contact laws in [`contact`], insertion in [`insertion`].

pub mod contact;
pub mod domain;
pub mod insertion;
pub mod neighbor;
pub mod particles;

pub use contact::{ContactLaw, ContactParams, RollingResistance};
pub use domain::Domain;
pub use neighbor::NeighborList;
pub use particles::Particles;

use contact::PairKinematics;
use nalgebra::Vector3;
use neighbor::{CHUNK, NO_HISTORY, WALL_BASE};
use rayon::prelude::*;

/// Per-step contact statistics, reduced in chunk order (deterministic).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactStats {
    /// particle-particle contacts (each pair once)
    pub pair_contacts: usize,
    pub wall_contacts: usize,
    pub sliding_contacts: usize,
    /// largest overlap over particle radius
    pub max_relative_overlap: f64,
    /// mean overlap over radius, over the contacts
    pub mean_relative_overlap: f64,
    /// energy stored in the springs (J)
    pub elastic_energy: f64,
}

impl ContactStats {
    /// Mean number of particle contacts per particle.
    pub fn coordination_number(&self, n: usize) -> f64 {
        if n == 0 {
            0.0
        } else {
            2.0 * self.pair_contacts as f64 / n as f64
        }
    }
}

/// The DEM stage.
///
/// Time integration is velocity Verlet in its leapfrog form, fused for memory traffic:
/// one pass computes the contact forces at x^n from the velocities v^(n-1/2) and kicks
/// v^(n+1/2) = v^(n-1/2) + dt a^n into a second buffer; a second pass drifts
/// x^(n+1) = x^n + dt v^(n+1/2). The synchronized velocity v^n = (v^(n-1/2) + v^(n+1/2))/2
/// is exactly the one of the kick-drift-kick form. Forces are never stored.
#[derive(Clone, Debug)]
pub struct Dem {
    pub particles: Particles,
    pub domain: Domain,
    pub law: ContactLaw,
    pub rolling: Option<RollingResistance>,
    pub neighbors: NeighborList,
    /// s
    pub dt: f64,
    /// m/s^2
    pub gravity: Vector3<f64>,
    /// time of the positions (s)
    pub time: f64,
    pub step_count: u64,
    /// contact statistics at the positions' time
    pub stats: ContactStats,
    /// wall time per stage of `step` (s), for the run's timing breakdown
    pub timing: StageTiming,
}

#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTiming {
    pub drift: f64,
    pub neighbor_rebuild: f64,
    pub contact_forces: f64,
}

impl Dem {
    /// `skin` (m) is the Verlet skin added to the contact distance. The particles'
    /// velocities are taken as the velocities at t = 0.
    pub fn new(
        particles: Particles,
        domain: Domain,
        params: ContactParams,
        dt: f64,
        gravity: Vector3<f64>,
        skin: f64,
    ) -> Self {
        let max_radius = particles.radius.iter().cloned().fold(0.0, f64::max);
        let neighbors = NeighborList::new(&domain, max_radius, skin);
        let rolling =
            (params.rolling_friction > 0.0).then_some(RollingResistance { coefficient: params.rolling_friction });
        let mut dem = Self {
            particles,
            domain,
            law: ContactLaw::new(params),
            rolling,
            neighbors,
            dt,
            gravity,
            time: 0.0,
            step_count: 0,
            stats: ContactStats::default(),
            timing: StageTiming::default(),
        };
        for i in 0..dem.particles.len() {
            dem.particles.position[i] = dem.domain.wrap(dem.particles.position[i]);
        }
        dem.neighbors.rebuild(&mut dem.particles, &dem.domain);
        // Start the leapfrog: v^(1/2) = v^0 + dt/2 a^0 (springs not advanced), and
        // v^(-1/2) = 2 v^0 - v^(1/2) so that the synchronized velocity at t = 0 is v^0.
        dem.force_kick(0.5 * dt, 0.0);
        let p = &mut dem.particles;
        for i in 0..p.len() {
            let (v_half, w_half) = (p.velocity_prev[i], p.angular_velocity_prev[i]);
            p.velocity_prev[i] = p.velocity[i] * 2.0 - v_half;
            p.angular_velocity_prev[i] = p.angular_velocity[i] * 2.0 - w_half;
            p.velocity[i] = v_half;
            p.angular_velocity[i] = w_half;
        }
        dem
    }

    /// Forces at the current positions, kicked into the `_prev` buffers with step `kick`;
    /// `history_dt` advances the tangential springs. Buffers are not swapped here.
    fn force_kick(&mut self, kick: f64, history_dt: f64) {
        self.stats = force_kick(
            &mut self.particles,
            &mut self.neighbors,
            &self.domain,
            &self.law,
            self.rolling.as_ref(),
            self.gravity,
            kick,
            history_dt,
        );
    }

    /// One step: drift with v^(n+1/2), rebuild the neighbour list if needed, forces at
    /// x^(n+1) and the kick to v^(n+3/2).
    pub fn step(&mut self) {
        let t0 = std::time::Instant::now();
        let dt = self.dt;
        let domain = &self.domain;
        let p = &mut self.particles;
        let max_speed2 = p
            .position
            .par_chunks_mut(CHUNK)
            .zip(p.velocity.par_chunks(CHUNK))
            .map(|(x, v)| {
                let mut vmax2: f64 = 0.0;
                for k in 0..x.len() {
                    x[k] = domain.wrap(x[k] + v[k] * dt);
                    vmax2 = vmax2.max(v[k].norm_squared());
                }
                vmax2
            })
            .reduce(|| 0.0, f64::max);
        self.neighbors.drift += max_speed2.sqrt() * dt;
        self.time += dt;
        self.step_count += 1;
        let t1 = std::time::Instant::now();
        self.timing.drift += (t1 - t0).as_secs_f64();
        if self.neighbors.needs_rebuild() {
            self.neighbors.rebuild(&mut self.particles, &self.domain);
        }
        let t2 = std::time::Instant::now();
        self.timing.neighbor_rebuild += (t2 - t1).as_secs_f64();
        self.force_kick(dt, dt);
        self.timing.contact_forces += t2.elapsed().as_secs_f64();
        let p = &mut self.particles;
        std::mem::swap(&mut p.velocity, &mut p.velocity_prev);
        std::mem::swap(&mut p.angular_velocity, &mut p.angular_velocity_prev);
    }

    pub fn run_steps(&mut self, steps: u64) {
        for _ in 0..steps {
            self.step();
        }
    }

    /// Velocity of particle slot i at the positions' time.
    #[inline]
    pub fn synchronized_velocity(&self, i: usize) -> Vector3<f64> {
        (self.particles.velocity[i] + self.particles.velocity_prev[i]) * 0.5
    }

    #[inline]
    pub fn synchronized_angular_velocity(&self, i: usize) -> Vector3<f64> {
        (self.particles.angular_velocity[i] + self.particles.angular_velocity_prev[i]) * 0.5
    }

    /// Translational kinetic energy at the positions' time (J).
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.particles.len())
            .map(|i| 0.5 * self.particles.mass(i) * self.synchronized_velocity(i).norm_squared())
            .sum()
    }

    pub fn rotational_energy(&self) -> f64 {
        (0..self.particles.len())
            .map(|i| 0.5 * self.synchronized_angular_velocity(i).norm_squared() / self.particles.inv_inertia(i))
            .sum()
    }

    /// Total momentum at the positions' time (kg m/s).
    pub fn momentum(&self) -> Vector3<f64> {
        (0..self.particles.len())
            .fold(Vector3::zeros(), |acc, i| acc + self.synchronized_velocity(i) * self.particles.mass(i))
    }

    /// Kinetic (translational + rotational) plus elastic energy (J).
    pub fn total_energy(&self) -> f64 {
        self.kinetic_energy() + self.rotational_energy() + self.stats.elastic_energy
    }

    /// Heap bytes of the DEM stage (particles, neighbour list, histories, cells).
    pub fn heap_bytes(&self) -> usize {
        self.particles.heap_bytes() + self.neighbors.heap_bytes()
    }
}

/// Contact forces and torques for every particle, in parallel over the neighbour-list
/// chunks, and the kick of each particle's velocity into the `_prev` buffers. A chunk
/// reads everyone's current velocities and writes only its own particles' new
/// velocities and histories.
#[allow(clippy::too_many_arguments)]
fn force_kick(
    particles: &mut Particles,
    neighbors: &mut neighbor::NeighborList,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    gravity: Vector3<f64>,
    kick: f64,
    dt: f64,
) -> ContactStats {
    let Particles {
        position, velocity, angular_velocity, velocity_prev, angular_velocity_prev, radius, inv_mass, ..
    } = particles;
    let (position, velocity, spin, radius, inv_mass) =
        (&*position, &*velocity, &*angular_velocity, &*radius, &*inv_mass);
    let per_chunk: Vec<(ContactStats, usize, usize)> = velocity_prev
        .par_chunks_mut(CHUNK)
        .zip(angular_velocity_prev.par_chunks_mut(CHUNK))
        .zip(neighbors.chunks.par_iter_mut())
        .map(|((v_new, w_new), chunk)| {
            let mut stats = ContactStats::default();
            let mut overlap_sum = 0.0;
            let mut elastic2 = 0.0; // pairs are seen twice
            let mut elastic_wall = 0.0;
            let mut sliding2 = 0usize; // pairs are seen twice
            let mut sliding_wall = 0usize;
            chunk.history_next.clear();
            for local in 0..v_new.len() {
                let i = chunk.start + local;
                let (xi, ri, mi) = (position[i], radius[i], inv_mass[i]);
                let (vi, wi) = (velocity[i], spin[i]);
                let mut f = Vector3::zeros();
                let mut t = Vector3::zeros();
                for e in chunk.offsets[local] as usize..chunk.offsets[local + 1] as usize {
                    let j = chunk.neighbors[e];
                    // distance first: most list entries are not in contact, and only
                    // contacts need the partner's velocity, spin and mass
                    let (separation, radius_j, wall) = if j < WALL_BASE {
                        (domain.min_image(xi - position[j as usize]), radius[j as usize], false)
                    } else {
                        let w = (j - WALL_BASE) as usize;
                        let axis = w / 2;
                        let mut sep = Vector3::zeros();
                        sep[axis] = if w % 2 == 0 { xi[axis] } else { xi[axis] - domain.length[axis] };
                        (sep, 0.0, true)
                    };
                    let d2 = separation.norm_squared();
                    let reach = ri + radius_j;
                    if d2 >= reach * reach {
                        chunk.history_slot[e] = NO_HISTORY;
                        continue;
                    }
                    let kin = if wall {
                        PairKinematics {
                            separation,
                            radius_i: ri,
                            radius_j,
                            inv_mass_i: mi,
                            inv_mass_j: 0.0,
                            velocity_i: vi,
                            velocity_j: Vector3::zeros(),
                            spin_i: wi,
                            spin_j: Vector3::zeros(),
                        }
                    } else {
                        let j = j as usize;
                        PairKinematics {
                            separation,
                            radius_i: ri,
                            radius_j,
                            inv_mass_i: mi,
                            inv_mass_j: inv_mass[j],
                            velocity_i: vi,
                            velocity_j: velocity[j],
                            spin_i: wi,
                            spin_j: spin[j],
                        }
                    };
                    let dist = d2.sqrt();
                    let slot = chunk.history_slot[e];
                    let mut xi_t = if slot == NO_HISTORY { Vector3::zeros() } else { chunk.history[slot as usize] };
                    let r = law.force(&kin, dist, &mut xi_t, dt);
                    f += r.force_on_i;
                    t += r.torque_on_i;
                    if let Some(roll) = rolling {
                        let inv_ii = 2.5 * mi / (ri * ri);
                        let inv_ij = if wall { 0.0 } else { 2.5 * kin.inv_mass_j / (kin.radius_j * kin.radius_j) };
                        t += roll.torque(ri, kin.radius_j, inv_ii, inv_ij, wi, kin.spin_j, r.normal_force, dt);
                    }
                    if law.params.friction > 0.0 {
                        chunk.history_slot[e] = chunk.history_next.len() as u32;
                        chunk.history_next.push(xi_t);
                    } else {
                        chunk.history_slot[e] = NO_HISTORY;
                    }
                    let rel = r.overlap / ri;
                    stats.max_relative_overlap = stats.max_relative_overlap.max(rel);
                    let energy = law.elastic_energy(r.overlap, &xi_t);
                    if wall {
                        sliding_wall += r.sliding as usize;
                        stats.wall_contacts += 1;
                        overlap_sum += rel;
                        elastic_wall += energy;
                    } else {
                        sliding2 += r.sliding as usize;
                        stats.pair_contacts += 1; // counted twice, halved below
                        overlap_sum += 0.5 * rel;
                        elastic2 += energy;
                    }
                }
                v_new[local] = vi + (f * mi + gravity) * kick;
                w_new[local] = wi + t * (2.5 * mi / (ri * ri) * kick);
            }
            std::mem::swap(&mut chunk.history, &mut chunk.history_next);
            stats.mean_relative_overlap = overlap_sum; // a sum until reduced
            stats.elastic_energy = 0.5 * elastic2 + elastic_wall;
            (stats, sliding2, sliding_wall)
        })
        .collect();

    let mut total = ContactStats::default();
    let mut overlap_sum = 0.0;
    let (mut sliding2, mut sliding_wall) = (0, 0);
    for (s, s2, sw) in &per_chunk {
        sliding2 += s2;
        sliding_wall += sw;
        total.pair_contacts += s.pair_contacts;
        total.wall_contacts += s.wall_contacts;
        total.max_relative_overlap = total.max_relative_overlap.max(s.max_relative_overlap);
        total.elastic_energy += s.elastic_energy;
        overlap_sum += s.mean_relative_overlap;
    }
    total.pair_contacts /= 2;
    total.sliding_contacts = sliding2 / 2 + sliding_wall;
    let contacts = total.pair_contacts + total.wall_contacts;
    total.mean_relative_overlap = if contacts > 0 { overlap_sum / contacts as f64 } else { 0.0 };
    total
}
