//! Who owns what: the box cut into equal slabs along y, one per process.

use crate::dem::Domain;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slabs {
    pub ranks: usize,
    /// box side along y (m)
    pub length: f64,
    pub periodic: bool,
    /// how far a ghost copy reaches beyond a slab: the neighbour-list cutoff (m)
    pub reach: f64,
}

impl Slabs {
    /// The slabs of `domain` for `ranks` processes, or why they cannot be cut: a slab must
    /// be at least two reaches thick, so that a particle is a ghost of one neighbour at
    /// most once and a particle moving half a skin between rebuilds moves at most one slab.
    pub fn new(domain: &Domain, ranks: usize, reach: f64) -> Result<Self, String> {
        let length = domain.length[1];
        let slabs = Self { ranks, length, periodic: domain.periodic[1], reach };
        if ranks > 1 && slabs.thickness() < 2.0 * reach {
            return Err(format!(
                "{ranks} processes cut the box's y side ({length:.4e} m) into slabs of {:.4e} m, thinner than \
                 twice the neighbour reach ({:.4e} m, contact distance plus skin): at most {} processes",
                slabs.thickness(),
                2.0 * reach,
                ((length / (2.0 * reach)).floor() as usize).max(1)
            ));
        }
        Ok(slabs)
    }

    pub fn thickness(&self) -> f64 {
        self.length / self.ranks as f64
    }

    /// The owner of a particle at height `y` (m, inside the box).
    pub fn owner(&self, y: f64) -> usize {
        ((y / self.thickness()).floor().max(0.0) as usize).min(self.ranks - 1)
    }

    /// [y_lo, y_hi) of `rank`'s slab (m).
    pub fn bounds(&self, rank: usize) -> (f64, f64) {
        let h = self.thickness();
        (rank as f64 * h, if rank + 1 == self.ranks { self.length } else { (rank + 1) as f64 * h })
    }

    /// The process below `rank` (the slab of lower y), across the periodic wrap.
    pub fn below(&self, rank: usize) -> Option<usize> {
        match (rank, self.periodic) {
            _ if self.ranks == 1 => None,
            (0, true) => Some(self.ranks - 1),
            (0, false) => None,
            (r, _) => Some(r - 1),
        }
    }

    pub fn above(&self, rank: usize) -> Option<usize> {
        match (rank + 1 == self.ranks, self.periodic) {
            _ if self.ranks == 1 => None,
            (true, true) => Some(0),
            (true, false) => None,
            (false, _) => Some(rank + 1),
        }
    }

    /// Whether a particle of `rank` at height `y` is a ghost of the process below (within
    /// `reach` of the slab's lower face) and of the one above.
    pub fn ghost_of(&self, rank: usize, y: f64) -> (bool, bool) {
        let (lo, hi) = self.bounds(rank);
        (self.below(rank).is_some() && y < lo + self.reach, self.above(rank).is_some() && y >= hi - self.reach)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn owners_neighbours_and_ghost_bands() {
        let d = Domain::new(Vector3::new(1.0, 12.0, 1.0), [true; 3]);
        let s = Slabs::new(&d, 3, 1.0).unwrap();
        assert_eq!((s.owner(0.0), s.owner(3.99), s.owner(4.0), s.owner(11.999)), (0, 0, 1, 2));
        assert_eq!((s.below(0), s.above(2), s.below(1), s.above(1)), (Some(2), Some(0), Some(0), Some(2)));
        assert_eq!(s.ghost_of(1, 4.5), (true, false));
        assert_eq!(s.ghost_of(1, 7.5), (false, true));
        assert_eq!(s.ghost_of(1, 6.0), (false, false));
        // 12 / (2 x 1) = 6 slabs at most
        assert!(Slabs::new(&d, 7, 1.0).unwrap_err().contains("at most 6 processes"));
        let mut walled = d.clone();
        walled.periodic[1] = false;
        let w = Slabs::new(&walled, 3, 1.0).unwrap();
        assert_eq!((w.below(0), w.above(2)), (None, None));
        assert_eq!(w.ghost_of(0, 0.5), (false, false));
    }
}
