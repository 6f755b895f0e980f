//! The DEM state a checkpoint holds, and its restore.

use super::{neighbor, ContactStats, Dem, Particles};

/// Everything needed to continue a DEM run exactly where it stopped.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DemCheckpoint {
    pub particles: Particles,
    pub chunks: Vec<neighbor::Chunk>,
    pub drift: f64,
    pub builds: u64,
    pub time: f64,
    pub step_count: u64,
    pub stats: ContactStats,
}

impl Dem {
    pub fn checkpoint(&self) -> DemCheckpoint {
        let (chunks, drift, builds) = self.neighbors.checkpoint();
        DemCheckpoint {
            particles: self.particles.clone(),
            chunks,
            drift,
            builds,
            time: self.time,
            step_count: self.step_count,
            stats: self.stats,
        }
    }

    /// Restore into a Dem built from the same scene.
    pub fn restore(&mut self, c: DemCheckpoint) {
        self.particles = c.particles;
        self.neighbors.restore(c.chunks, c.drift, c.builds);
        self.time = c.time;
        self.step_count = c.step_count;
        self.stats = c.stats;
    }
}
