//! The DEM benchmark: a fully periodic cube of the reference particles (d = 75 um,
//! rho_p = 1500 kg/m^3), k_n = 1 N/m, e = 0.9, mu = 0.1, dt = t_c/50, random velocities
//! of rms speed 0.1 m/s, lattice start. scripts/bench-liggghts.sh runs the same case.

use crate::dem::{insertion, ContactParams, Dem, Domain, Particles};
use nalgebra::Vector3;
use std::f64::consts::PI;
use std::time::Instant;

pub const DIAMETER: f64 = 75e-6;
pub const DENSITY: f64 = 1500.0;
pub const RMS_SPEED: f64 = 0.1;

#[derive(Clone, Debug)]
pub struct DemBenchConfig {
    pub particles: usize,
    pub phi: f64,
    pub steps: u64,
    pub threads: usize,
    /// Verlet skin in diameters
    pub skin: f64,
    pub seed: u64,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct DemBenchResult {
    pub benchmark: &'static str,
    pub particles: usize,
    pub phi: f64,
    pub box_side_m: f64,
    pub steps: u64,
    pub threads: usize,
    pub skin_diameters: f64,
    pub dt_s: f64,
    pub contact_time_s: f64,
    pub wall_seconds: f64,
    pub setup_seconds: f64,
    pub ns_per_particle_step: f64,
    /// heap bytes of the DEM stage (particles, lists, histories, cells) per particle
    pub bytes_per_particle: f64,
    /// peak resident set of the whole process per particle (includes the binary, rayon)
    pub peak_rss_bytes_per_particle: Option<f64>,
    pub neighbor_rebuilds: u64,
    pub contacts_end: usize,
    pub kinetic_energy_ratio: f64,
    /// seconds per stage over the timed steps
    pub timing: crate::dem::StageTiming,
}

/// Box side for n spheres of the reference diameter at volume fraction phi.
pub fn box_side(n: usize, phi: f64) -> f64 {
    (n as f64 * PI / 6.0 * DIAMETER.powi(3) / phi).cbrt()
}

pub fn setup(cfg: &DemBenchConfig) -> Dem {
    let side = box_side(cfg.particles, cfg.phi);
    let domain = Domain::new(Vector3::repeat(side), [true; 3]);
    let params = ContactParams { normal_stiffness: 1.0, restitution: 0.9, friction: 0.1, ..Default::default() };
    let mass = DENSITY * PI / 6.0 * DIAMETER.powi(3);
    let dt = params.contact_time(mass / 2.0) / 50.0;
    let pos = insertion::lattice_positions(&domain, cfg.particles, DIAMETER / 2.0).expect("lattice fits");
    let mut p = Particles::new(pos, vec![DIAMETER / 2.0; cfg.particles], DENSITY);
    p.velocity = insertion::thermal_velocities(cfg.particles, RMS_SPEED * RMS_SPEED / 3.0, cfg.seed);
    Dem::new(p, domain, params, dt, Vector3::zeros(), cfg.skin * DIAMETER)
}

pub fn run(cfg: &DemBenchConfig) -> DemBenchResult {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cfg.threads).build().expect("thread pool");
    pool.install(|| {
        let t0 = Instant::now();
        let mut dem = setup(cfg);
        let setup_seconds = t0.elapsed().as_secs_f64();
        let ke0 = dem.kinetic_energy();
        let t1 = Instant::now();
        dem.run_steps(cfg.steps);
        let wall = t1.elapsed().as_secs_f64();
        let n = cfg.particles;
        let mass = DENSITY * PI / 6.0 * DIAMETER.powi(3);
        DemBenchResult {
            benchmark: "dem",
            particles: n,
            phi: cfg.phi,
            box_side_m: dem.domain.length.x,
            steps: cfg.steps,
            threads: cfg.threads,
            skin_diameters: cfg.skin,
            dt_s: dem.dt,
            contact_time_s: dem.law.params.contact_time(mass / 2.0),
            wall_seconds: wall,
            setup_seconds,
            ns_per_particle_step: wall * 1e9 / (cfg.steps as f64 * n as f64),
            bytes_per_particle: dem.heap_bytes() as f64 / n as f64,
            peak_rss_bytes_per_particle: super::peak_rss_bytes().map(|b| b as f64 / n as f64),
            neighbor_rebuilds: dem.neighbors.builds,
            contacts_end: dem.stats.pair_contacts,
            kinetic_energy_ratio: dem.kinetic_energy() / ke0,
            timing: dem.timing,
        }
    })
}

/// The benchmark's initial state as a LAMMPS/LIGGGHTS data file (atom_style granular:
/// `id type diameter density x y z`; velocities `id vx vy vz wx wy wz`), so that the
/// peer starts from exactly the particles foamdem starts from.
pub fn liggghts_data(cfg: &DemBenchConfig) -> String {
    use std::fmt::Write;
    let side = box_side(cfg.particles, cfg.phi);
    let domain = Domain::new(Vector3::repeat(side), [true; 3]);
    let pos = insertion::lattice_positions(&domain, cfg.particles, DIAMETER / 2.0).expect("lattice fits");
    let vel = insertion::thermal_velocities(cfg.particles, RMS_SPEED * RMS_SPEED / 3.0, cfg.seed);
    let mut s = String::new();
    let _ = writeln!(s, "foamdem bench dem initial state: {} particles, phi {}\n", cfg.particles, cfg.phi);
    let _ = writeln!(s, "{} atoms\n1 atom types\n", cfg.particles);
    let _ = writeln!(s, "0 {side:.17e} xlo xhi\n0 {side:.17e} ylo yhi\n0 {side:.17e} zlo zhi\n");
    let _ = writeln!(s, "Atoms\n");
    for (i, x) in pos.iter().enumerate() {
        let _ = writeln!(s, "{} 1 {DIAMETER:e} {DENSITY} {:.17e} {:.17e} {:.17e}", i + 1, x.x, x.y, x.z);
    }
    let _ = writeln!(s, "\nVelocities\n");
    for (i, v) in vel.iter().enumerate() {
        let _ = writeln!(s, "{} {:.17e} {:.17e} {:.17e} 0 0 0", i + 1, v.x, v.y, v.z);
    }
    s
}
