//! Particle state as structure-of-arrays: one `Vec` per field, indexed by the particle's
//! current slot. Slots are permuted when particles are re-sorted by cell; `id` is the
//! permanent name of a particle and survives the permutation.

use nalgebra::Vector3;
use std::f64::consts::PI;

#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Particles {
    /// Permanent particle number (0..n), stable across re-sorting.
    pub id: Vec<u32>,
    /// m, at the DEM stage's current time t^n
    pub position: Vec<Vector3<f64>>,
    /// m, x^(n+1) = x^n + dt v^(n+1/2): where the next force evaluation happens
    pub position_next: Vec<Vector3<f64>>,
    /// m/s. Inside a run this is the leapfrog velocity v^(n+1/2) that carries `position`
    /// to `position_next`; [`crate::dem::Dem::synchronized_velocity`] gives v^n.
    pub velocity: Vec<Vector3<f64>>,
    /// rad/s, leapfrog like `velocity`
    pub angular_velocity: Vec<Vector3<f64>>,
    /// v^(n-1/2); also the buffer the integration stage writes the new velocities into
    pub velocity_prev: Vec<Vector3<f64>>,
    pub angular_velocity_prev: Vec<Vector3<f64>>,
    /// m
    pub radius: Vec<f64>,
    /// 1/kg
    pub inv_mass: Vec<f64>,
}

impl Particles {
    pub fn len(&self) -> usize {
        self.position.len()
    }

    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Spheres of the given radii and density at rest at the given positions.
    pub fn new(position: Vec<Vector3<f64>>, radius: Vec<f64>, density: f64) -> Self {
        let n = position.len();
        assert_eq!(radius.len(), n);
        Self {
            id: (0..n as u32).collect(),
            velocity: vec![Vector3::zeros(); n],
            angular_velocity: vec![Vector3::zeros(); n],
            velocity_prev: vec![Vector3::zeros(); n],
            position_next: position.clone(),
            angular_velocity_prev: vec![Vector3::zeros(); n],
            inv_mass: radius.iter().map(|&r| 1.0 / sphere_mass(r, density)).collect(),
            radius,
            position,
        }
    }

    #[inline(always)]
    pub fn mass(&self, i: usize) -> f64 {
        1.0 / self.inv_mass[i]
    }

    /// Inverse moment of inertia of a solid sphere, 1/(2/5 m r^2); derived, not stored.
    #[inline(always)]
    pub fn inv_inertia(&self, i: usize) -> f64 {
        2.5 * self.inv_mass[i] / (self.radius[i] * self.radius[i])
    }

    pub fn volume(&self, i: usize) -> f64 {
        sphere_volume(self.radius[i])
    }

    /// Reorder every array so that slot `k` holds what was in slot `order[k]`.
    pub fn permute(&mut self, order: &[u32]) {
        fn apply<T: Copy + Send + Sync>(v: &mut Vec<T>, order: &[u32]) {
            use rayon::prelude::*;
            let new: Vec<T> = order.par_iter().map(|&o| v[o as usize]).collect();
            *v = new;
        }
        apply(&mut self.id, order);
        apply(&mut self.position, order);
        apply(&mut self.position_next, order);
        apply(&mut self.velocity, order);
        apply(&mut self.angular_velocity, order);
        apply(&mut self.velocity_prev, order);
        apply(&mut self.angular_velocity_prev, order);
        apply(&mut self.radius, order);
        apply(&mut self.inv_mass, order);
    }

    /// Heap bytes held by the particle arrays.
    pub fn heap_bytes(&self) -> usize {
        let v3 = std::mem::size_of::<Vector3<f64>>();
        self.id.capacity() * 4
            + (self.position.capacity()
                + self.position_next.capacity()
                + self.velocity.capacity()
                + self.angular_velocity.capacity()
                + self.velocity_prev.capacity()
                + self.angular_velocity_prev.capacity())
                * v3
            + (self.radius.capacity() + self.inv_mass.capacity()) * 8
    }

    pub fn total_momentum(&self) -> Vector3<f64> {
        (0..self.len()).fold(Vector3::zeros(), |acc, i| acc + self.velocity[i] * self.mass(i))
    }

    /// Sum of m|v| (kg m/s): the scale against which momentum drift is judged.
    pub fn momentum_scale(&self) -> f64 {
        (0..self.len()).map(|i| self.mass(i) * self.velocity[i].norm()).sum()
    }

    pub fn translational_energy(&self) -> f64 {
        (0..self.len()).map(|i| 0.5 * self.mass(i) * self.velocity[i].norm_squared()).sum()
    }

    pub fn rotational_energy(&self) -> f64 {
        (0..self.len()).map(|i| 0.5 * self.angular_velocity[i].norm_squared() / self.inv_inertia(i)).sum()
    }

    pub fn solid_volume(&self) -> f64 {
        self.radius.iter().map(|&r| sphere_volume(r)).sum()
    }
}

pub fn sphere_volume(radius: f64) -> f64 {
    4.0 / 3.0 * PI * radius.powi(3)
}

pub fn sphere_mass(radius: f64, density: f64) -> f64 {
    density * sphere_volume(radius)
}
