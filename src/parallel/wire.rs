//! What travels between processes: whole particles with their springs (at rebuilds) and
//! the ghosts' state (every step).

use crate::dem::Particles;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// One particle, every field of [`Particles`] (the leapfrog's both time levels).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ParticleRecord {
    pub id: u32,
    pub position: Vector3<f64>,
    pub position_next: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
    pub velocity_prev: Vector3<f64>,
    pub angular_velocity_prev: Vector3<f64>,
    pub radius: f64,
    pub inv_mass: f64,
}

/// A contact spring keyed by its particles' ids (`NeighborList::springs`), and whether it
/// comes from the owner of the pair's lower id (preferred when both owners send it).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct SpringRecord {
    pub key: u64,
    pub spring: Vector3<f64>,
    pub from_lower_owner: bool,
}

/// Particles with the springs of their contacts, as a rebuild moves them, and the values
/// a caller keeps per particle (`super::Carried`: `width` of them per particle, in the
/// particles' order; empty when nothing is carried or for ghosts).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Parcel {
    pub particles: Vec<ParticleRecord>,
    pub springs: Vec<SpringRecord>,
    pub carried: Vec<f64>,
}

impl Parcel {
    pub fn encode(&self) -> Vec<u8> {
        bincode::serialize(self).expect("a parcel serialises")
    }

    pub fn decode(bytes: &[u8]) -> Self {
        bincode::deserialize(bytes).expect("a parcel from a foamdem process of the same build")
    }
}

pub fn record(p: &Particles, i: usize) -> ParticleRecord {
    ParticleRecord {
        id: p.id[i],
        position: p.position[i],
        position_next: p.position_next[i],
        velocity: p.velocity[i],
        angular_velocity: p.angular_velocity[i],
        velocity_prev: p.velocity_prev[i],
        angular_velocity_prev: p.angular_velocity_prev[i],
        radius: p.radius[i],
        inv_mass: p.inv_mass[i],
    }
}

pub fn particles_of(records: &[ParticleRecord]) -> Particles {
    Particles {
        id: records.iter().map(|r| r.id).collect(),
        position: records.iter().map(|r| r.position).collect(),
        position_next: records.iter().map(|r| r.position_next).collect(),
        velocity: records.iter().map(|r| r.velocity).collect(),
        angular_velocity: records.iter().map(|r| r.angular_velocity).collect(),
        velocity_prev: records.iter().map(|r| r.velocity_prev).collect(),
        angular_velocity_prev: records.iter().map(|r| r.angular_velocity_prev).collect(),
        radius: records.iter().map(|r| r.radius).collect(),
        inv_mass: records.iter().map(|r| r.inv_mass).collect(),
    }
}

/// Doubles per ghost in a halo message: what the next force evaluation reads of it
/// (`position_next`, `velocity`, `angular_velocity`).
pub const HALO_VALUES: usize = 9;

pub fn pack_halo(p: &Particles, slots: &[usize]) -> Vec<u8> {
    let mut out = Vec::with_capacity(slots.len() * HALO_VALUES * 8);
    for &i in slots {
        for v in [p.position_next[i], p.velocity[i], p.angular_velocity[i]] {
            for c in v.iter() {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    out
}

pub fn unpack_halo(p: &mut Particles, slots: &[usize], bytes: &[u8]) {
    assert_eq!(bytes.len(), slots.len() * HALO_VALUES * 8, "a halo message of the agreed length");
    let mut values = super::f64s_of(bytes);
    let mut next = || Vector3::new(values.next().unwrap(), values.next().unwrap(), values.next().unwrap());
    for &i in slots {
        p.position_next[i] = next();
        p.velocity[i] = next();
        p.angular_velocity[i] = next();
    }
}
