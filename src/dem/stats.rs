//! Contact statistics: the run's totals ([`ContactStats`]) and the per-chunk sums they are
//! merged from in chunk order, so that they do not depend on the thread count.

use serde::{Deserialize, Serialize};

/// Per-step contact statistics, reduced in chunk order (deterministic).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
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

/// Per-chunk sums, merged in chunk order so the totals do not depend on the threads.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct ChunkTally {
    pub(super) pairs: usize,
    pub(super) wall: usize,
    pub(super) sliding_pairs: usize,
    pub(super) sliding_wall: usize,
    pub(super) max_overlap: f64,
    /// sum over pairs of the mean of delta/r_i and delta/r_j
    pub(super) overlap_pairs: f64,
    pub(super) overlap_wall: f64,
    pub(super) elastic_pairs: f64,
    pub(super) elastic_wall: f64,
}

impl ChunkTally {
    #[inline]
    pub(super) fn add_pair(&mut self, overlap: f64, radius_i: f64, radius_j: f64, sliding: bool, elastic: f64) {
        let (rel_i, rel_j) = (overlap / radius_i, overlap / radius_j);
        self.max_overlap = self.max_overlap.max(rel_i.max(rel_j));
        self.pairs += 1;
        self.sliding_pairs += sliding as usize;
        self.overlap_pairs += 0.5 * (rel_i + rel_j);
        self.elastic_pairs += elastic;
    }

    #[inline]
    pub(super) fn add_wall(&mut self, relative_overlap: f64, sliding: bool, elastic: f64) {
        self.max_overlap = self.max_overlap.max(relative_overlap);
        self.wall += 1;
        self.sliding_wall += sliding as usize;
        self.overlap_wall += relative_overlap;
        self.elastic_wall += elastic;
    }

    pub(super) fn stats(&self) -> ContactStats {
        let contacts = self.pairs + self.wall;
        ContactStats {
            pair_contacts: self.pairs,
            wall_contacts: self.wall,
            sliding_contacts: self.sliding_pairs + self.sliding_wall,
            max_relative_overlap: self.max_overlap,
            mean_relative_overlap: if contacts > 0 {
                (self.overlap_pairs + self.overlap_wall) / contacts as f64
            } else {
                0.0
            },
            elastic_energy: self.elastic_pairs + self.elastic_wall,
        }
    }

    pub(super) fn merge(&mut self, o: &ChunkTally) {
        self.pairs += o.pairs;
        self.wall += o.wall;
        self.sliding_pairs += o.sliding_pairs;
        self.sliding_wall += o.sliding_wall;
        self.max_overlap = self.max_overlap.max(o.max_overlap);
        self.overlap_pairs += o.overlap_pairs;
        self.overlap_wall += o.overlap_wall;
        self.elastic_pairs += o.elastic_pairs;
        self.elastic_wall += o.elastic_wall;
    }
}
