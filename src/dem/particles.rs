//! Particle state as structure-of-arrays: one `Vec` per field, indexed by the particle's
//! current slot. Slots are permuted when particles are re-sorted by cell; `id` is the
//! permanent name of a particle and survives the permutation.

use nalgebra::Vector3;
use rayon::prelude::*;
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
        self.permute_live(order, false);
    }

    /// [`Self::permute`], leaving out the buffers of the previous step (`position`,
    /// `velocity_prev`, `angular_velocity_prev`) when `skip_previous`: in a run of in-place
    /// steps they are stale and rewritten whole before anyone reads them.
    ///
    /// One parallel region gathers every array, block by block of `order`.
    pub fn permute_live(&mut self, order: &[u32], skip_previous: bool) {
        let n = self.len();
        assert_eq!(order.len(), n);
        /// The uninitialized storage of a new array, written in disjoint blocks.
        struct Target<T>(*mut T);
        // SAFETY: the blocks written through the pointer are disjoint (below)
        unsafe impl<T: Send> Send for Target<T> {}
        unsafe impl<T: Send> Sync for Target<T> {}
        fn target<T>(v: &mut Vec<T>) -> Target<T> {
            Target(v.as_mut_ptr())
        }
        fn gather<T: Copy>(source: &[T], order: &[u32], base: usize, to: &Target<T>) {
            for (k, &o) in order.iter().enumerate() {
                // SAFETY: base + k < n = the target's capacity; each k is written once, by
                // the one task that owns its block
                unsafe { to.0.add(base + k).write(source[o as usize]) };
            }
        }
        let v3 = || Vec::<Vector3<f64>>::with_capacity(n);
        let (mut id, mut x, mut v, mut w, mut radius, mut inv_mass) = (
            Vec::<u32>::with_capacity(n),
            v3(),
            v3(),
            v3(),
            Vec::<f64>::with_capacity(n),
            Vec::<f64>::with_capacity(n),
        );
        let (mut x_old, mut v_old, mut w_old) =
            if skip_previous { (Vec::new(), Vec::new(), Vec::new()) } else { (v3(), v3(), v3()) };
        {
            let (t_id, t_x, t_v, t_w, t_r, t_m) = (
                target(&mut id),
                target(&mut x),
                target(&mut v),
                target(&mut w),
                target(&mut radius),
                target(&mut inv_mass),
            );
            let (t_xo, t_vo, t_wo) = (target(&mut x_old), target(&mut v_old), target(&mut w_old));
            const BLOCK: usize = 4096;
            order.par_chunks(BLOCK).enumerate().for_each(|(b, order)| {
                let base = b * BLOCK;
                gather(&self.id, order, base, &t_id);
                gather(&self.position_next, order, base, &t_x);
                gather(&self.velocity, order, base, &t_v);
                gather(&self.angular_velocity, order, base, &t_w);
                gather(&self.radius, order, base, &t_r);
                gather(&self.inv_mass, order, base, &t_m);
                if !skip_previous {
                    gather(&self.position, order, base, &t_xo);
                    gather(&self.velocity_prev, order, base, &t_vo);
                    gather(&self.angular_velocity_prev, order, base, &t_wo);
                }
            });
        }
        // SAFETY: the blocks cover 0..n, so every element of each array was written
        unsafe {
            id.set_len(n);
            x.set_len(n);
            v.set_len(n);
            w.set_len(n);
            radius.set_len(n);
            inv_mass.set_len(n);
        }
        (self.id, self.position_next, self.velocity, self.angular_velocity, self.radius, self.inv_mass) =
            (id, x, v, w, radius, inv_mass);
        if !skip_previous {
            // SAFETY: as above
            unsafe {
                x_old.set_len(n);
                v_old.set_len(n);
                w_old.set_len(n);
            }
            (self.position, self.velocity_prev, self.angular_velocity_prev) = (x_old, v_old, w_old);
        }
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
