//! Particle state as structure-of-arrays: one `Vec` per field, indexed by the particle's
//! current slot. Slots are permuted when particles are re-sorted by cell; `id` is the
//! permanent name of a particle and survives the permutation.

use crate::team::Uninit;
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
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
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

    /// The same particles in id order (outputs whose points keep their order over time,
    /// whatever the re-sorts or the processes did); permuted one array at a time, so the
    /// peak is one array more, not a second copy.
    pub fn sorted_by_id(mut self) -> Particles {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_unstable_by_key(|&i| self.id[i]);
        fn permute<T: Copy>(v: &mut Vec<T>, order: &[usize]) {
            *v = order.iter().map(|&i| v[i]).collect();
        }
        permute(&mut self.id, &order);
        permute(&mut self.position, &order);
        permute(&mut self.position_next, &order);
        permute(&mut self.velocity, &order);
        permute(&mut self.angular_velocity, &order);
        permute(&mut self.velocity_prev, &order);
        permute(&mut self.angular_velocity_prev, &order);
        permute(&mut self.radius, &order);
        permute(&mut self.inv_mass, &order);
        self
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

/// The arrays of a re-sort by cell under construction: new slot `k` takes what old slot
/// `order[k]` holds. Blocks of new slots are gathered, by as many threads as there are
/// blocks, into storage of their own, then the arrays are installed in one go.
///
/// When the buffers of the previous step (`position`, `velocity_prev`,
/// `angular_velocity_prev`) are stale (a run of in-place steps, which rewrites them whole
/// before anyone reads them), they are not re-sorted, and their storage receives the
/// current ones (`position_next`, `velocity`, `angular_velocity`), whose old storage then
/// becomes the stale buffers: three quarters of the arrays need no new memory. (New
/// memory is not free: at 50k particles on two threads the fresh pages of every rebuild
/// took 500 page faults.)
pub struct Resorted {
    n: usize,
    skip_previous: bool,
    id: Uninit<u32>,
    position_next: Uninit<Vector3<f64>>,
    velocity: Uninit<Vector3<f64>>,
    angular_velocity: Uninit<Vector3<f64>>,
    radius: Uninit<f64>,
    inv_mass: Uninit<f64>,
    position: Uninit<Vector3<f64>>,
    velocity_prev: Uninit<Vector3<f64>>,
    angular_velocity_prev: Uninit<Vector3<f64>>,
}

impl Resorted {
    /// Storage for a re-sort of `p`; with `skip_previous`, the stale buffers are taken
    /// from `p` for it (they are empty until [`Self::install`]).
    pub fn new(p: &mut Particles, skip_previous: bool) -> Self {
        let n = p.len();
        let (position_next, velocity, angular_velocity, position, velocity_prev, angular_velocity_prev) =
            if skip_previous {
                (
                    Uninit::reusing(std::mem::take(&mut p.position), n),
                    Uninit::reusing(std::mem::take(&mut p.velocity_prev), n),
                    Uninit::reusing(std::mem::take(&mut p.angular_velocity_prev), n),
                    Uninit::new(0),
                    Uninit::new(0),
                    Uninit::new(0),
                )
            } else {
                (Uninit::new(n), Uninit::new(n), Uninit::new(n), Uninit::new(n), Uninit::new(n), Uninit::new(n))
            };
        Self {
            n,
            skip_previous,
            id: Uninit::new(n),
            position_next,
            velocity,
            angular_velocity,
            radius: Uninit::new(n),
            inv_mass: Uninit::new(n),
            position,
            velocity_prev,
            angular_velocity_prev,
        }
    }

    /// Gather the new slots base..base + order.len() from `from`.
    ///
    /// # Safety
    /// No two calls write overlapping blocks at the same time (each block of new slots is
    /// gathered once), and nothing reads a block while it is written.
    pub unsafe fn gather(&self, from: &Particles, order: &[u32], base: usize) {
        assert!(base + order.len() <= self.n && from.len() == self.n);
        self.id.gather(&from.id, order, base);
        self.position_next.gather(&from.position_next, order, base);
        self.velocity.gather(&from.velocity, order, base);
        self.angular_velocity.gather(&from.angular_velocity, order, base);
        self.radius.gather(&from.radius, order, base);
        self.inv_mass.gather(&from.inv_mass, order, base);
        if !self.skip_previous {
            self.position.gather(&from.position, order, base);
            self.velocity_prev.gather(&from.velocity_prev, order, base);
            self.angular_velocity_prev.gather(&from.angular_velocity_prev, order, base);
        }
    }

    /// The new positions (`position_next`), radii and ids, to build the list from.
    ///
    /// # Safety
    /// Every slot is gathered and no gather is under way.
    pub unsafe fn sorted(&self) -> (&[Vector3<f64>], &[f64], &[u32]) {
        (self.position_next.read(), self.radius.read(), self.id.read())
    }

    /// Replace the particles' arrays by the new ones (with `skip_previous`, the old
    /// current ones become the stale buffers).
    ///
    /// # Safety
    /// As for [`Self::sorted`].
    pub unsafe fn install(self, into: &mut Particles) {
        into.id = self.id.into_vec();
        into.radius = self.radius.into_vec();
        into.inv_mass = self.inv_mass.into_vec();
        let x = std::mem::replace(&mut into.position_next, self.position_next.into_vec());
        let v = std::mem::replace(&mut into.velocity, self.velocity.into_vec());
        let w = std::mem::replace(&mut into.angular_velocity, self.angular_velocity.into_vec());
        if self.skip_previous {
            (into.position, into.velocity_prev, into.angular_velocity_prev) = (x, v, w);
        } else {
            into.position = self.position.into_vec();
            into.velocity_prev = self.velocity_prev.into_vec();
            into.angular_velocity_prev = self.angular_velocity_prev.into_vec();
        }
    }
}
