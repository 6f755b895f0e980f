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
    pub time: f64,
    pub step_count: u64,
    pub stats: ContactStats,
}

impl Dem {
    /// `skin` (m) is the Verlet skin added to the contact distance.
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
        let rolling = (params.rolling_friction > 0.0).then_some(RollingResistance {
            coefficient: params.rolling_friction,
        });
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
        };
        for i in 0..dem.particles.len() {
            dem.particles.position[i] = dem.domain.wrap(dem.particles.position[i]);
        }
        dem.neighbors.rebuild(&mut dem.particles, &dem.domain);
        // The first force pass must not advance the tangential springs: dt = 0.
        dem.stats = compute_forces(
            &mut dem.particles,
            &mut dem.neighbors,
            &dem.domain,
            &dem.law,
            dem.rolling.as_ref(),
            0.0,
        );
        dem
    }

    /// One velocity-Verlet step: half kick, drift, forces at the new positions, half kick.
    pub fn step(&mut self) {
        let h = 0.5 * self.dt;
        let dt = self.dt;
        let g = self.gravity;
        let domain = &self.domain;
        let p = &mut self.particles;
        let max_speed = p
            .position
            .par_iter_mut()
            .zip(p.velocity.par_iter_mut())
            .zip(p.angular_velocity.par_iter_mut())
            .zip(p.force.par_iter())
            .zip(p.torque.par_iter())
            .zip(p.inv_mass.par_iter())
            .zip(p.radius.par_iter())
            .map(|((((((x, v), w), f), t), &im), &r)| {
                *v += (*f * im + g) * h;
                *w += *t * (2.5 * im / (r * r) * h);
                *x = domain.wrap(*x + *v * dt);
                v.norm_squared()
            })
            .reduce(|| 0.0, f64::max)
            .sqrt();
        self.neighbors.drift += max_speed * dt;
        if self.neighbors.needs_rebuild() {
            self.neighbors.rebuild(&mut self.particles, &self.domain);
        }
        self.stats = compute_forces(
            &mut self.particles,
            &mut self.neighbors,
            &self.domain,
            &self.law,
            self.rolling.as_ref(),
            dt,
        );
        let p = &mut self.particles;
        p.velocity
            .par_iter_mut()
            .zip(p.angular_velocity.par_iter_mut())
            .zip(p.force.par_iter())
            .zip(p.torque.par_iter())
            .zip(p.inv_mass.par_iter())
            .zip(p.radius.par_iter())
            .for_each(|(((((v, w), f), t), &im), &r)| {
                *v += (*f * im + g) * h;
                *w += *t * (2.5 * im / (r * r) * h);
            });
        self.time += dt;
        self.step_count += 1;
    }

    pub fn run_steps(&mut self, steps: u64) {
        for _ in 0..steps {
            self.step();
        }
    }

    /// Kinetic (translational + rotational) plus elastic energy (J).
    pub fn total_energy(&self) -> f64 {
        self.particles.translational_energy()
            + self.particles.rotational_energy()
            + self.stats.elastic_energy
    }

    /// Heap bytes of the DEM stage (particles, neighbour list, histories, cells).
    pub fn heap_bytes(&self) -> usize {
        self.particles.heap_bytes() + self.neighbors.heap_bytes()
    }
}

/// Contact forces and torques for every particle, in parallel over the neighbour-list
/// chunks. Each chunk writes only its own particles' forces and histories.
pub fn compute_forces(
    particles: &mut Particles,
    neighbors: &mut neighbor::NeighborList,
    domain: &Domain,
    law: &ContactLaw,
    rolling: Option<&RollingResistance>,
    dt: f64,
) -> ContactStats {
    let Particles {
        position,
        velocity,
        angular_velocity,
        force,
        torque,
        radius,
        inv_mass,
        ..
    } = particles;
    let (position, velocity, spin, radius, inv_mass) = (
        &*position,
        &*velocity,
        &*angular_velocity,
        &*radius,
        &*inv_mass,
    );
    let per_chunk: Vec<(ContactStats, usize, usize)> = force
        .par_chunks_mut(CHUNK)
        .zip(torque.par_chunks_mut(CHUNK))
        .zip(neighbors.chunks.par_iter_mut())
        .map(|((force, torque), chunk)| {
            let mut stats = ContactStats::default();
            let mut overlap_sum = 0.0;
            let mut elastic2 = 0.0; // pairs are seen twice
            let mut elastic_wall = 0.0;
            let mut sliding2 = 0usize; // pairs are seen twice
            let mut sliding_wall = 0usize;
            chunk.history_next.clear();
            for local in 0..force.len() {
                let i = chunk.start + local;
                let (xi, ri, mi) = (position[i], radius[i], inv_mass[i]);
                let (vi, wi) = (velocity[i], spin[i]);
                let mut f = Vector3::zeros();
                let mut t = Vector3::zeros();
                for e in chunk.offsets[local] as usize..chunk.offsets[local + 1] as usize {
                    let j = chunk.neighbors[e];
                    let (kin, wall) = if j < WALL_BASE {
                        let j = j as usize;
                        (
                            PairKinematics {
                                separation: domain.min_image(xi - position[j]),
                                radius_i: ri,
                                radius_j: radius[j],
                                inv_mass_i: mi,
                                inv_mass_j: inv_mass[j],
                                velocity_i: vi,
                                velocity_j: velocity[j],
                                spin_i: wi,
                                spin_j: spin[j],
                            },
                            false,
                        )
                    } else {
                        let w = (j - WALL_BASE) as usize;
                        let axis = w / 2;
                        let mut sep = Vector3::zeros();
                        sep[axis] = if w % 2 == 0 {
                            xi[axis]
                        } else {
                            xi[axis] - domain.length[axis]
                        };
                        (
                            PairKinematics {
                                separation: sep,
                                radius_i: ri,
                                radius_j: 0.0,
                                inv_mass_i: mi,
                                inv_mass_j: 0.0,
                                velocity_i: vi,
                                velocity_j: Vector3::zeros(),
                                spin_i: wi,
                                spin_j: Vector3::zeros(),
                            },
                            true,
                        )
                    };
                    let d2 = kin.separation.norm_squared();
                    let reach = kin.radius_i + kin.radius_j;
                    if d2 >= reach * reach {
                        chunk.history_slot[e] = NO_HISTORY;
                        continue;
                    }
                    let dist = d2.sqrt();
                    let slot = chunk.history_slot[e];
                    let mut xi_t = if slot == NO_HISTORY {
                        Vector3::zeros()
                    } else {
                        chunk.history[slot as usize]
                    };
                    let r = law.force(&kin, dist, &mut xi_t, dt);
                    f += r.force_on_i;
                    t += r.torque_on_i;
                    if let Some(roll) = rolling {
                        let inv_ii = 2.5 * mi / (ri * ri);
                        let inv_ij = if wall {
                            0.0
                        } else {
                            2.5 * kin.inv_mass_j / (kin.radius_j * kin.radius_j)
                        };
                        t += roll.torque(
                            ri,
                            kin.radius_j,
                            inv_ii,
                            inv_ij,
                            wi,
                            kin.spin_j,
                            r.normal_force,
                            dt,
                        );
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
                force[local] = f;
                torque[local] = t;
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
    total.mean_relative_overlap = if contacts > 0 {
        overlap_sum / contacts as f64
    } else {
        0.0
    };
    total
}
