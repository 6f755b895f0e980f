//! The domain decomposition (src/parallel, docs/parallel.md) against the serial DEM: one
//! process reproduces it bitwise; 2, 3 and 4 processes (threads standing in for MPI
//! processes, the same messages) reproduce it to round-off, with the contact counts,
//! energies and momentum of the serial run.

use foamdem::dem::{Dem, Particles};
use foamdem::parallel::threads::run_ranks;
use foamdem::parallel::{Communicator, DecomposedDem, DemSettings, Single};
use foamdem::scene::{self, Scene};
use std::path::Path;

/// A dense frictional granular gas in a tall periodic box (12 x 48 x 12 d, phi 0.2,
/// rms speed 0.3 m/s): particles cross slab faces and the lists rebuild many times.
fn gas(extra: &[&str]) -> Scene {
    let text = std::fs::read_to_string("scenes/granular_gas.toml").unwrap();
    let mut set: Vec<String> = [
        "domain.size_in_diameters=[12.0, 48.0, 12.0]",
        "particles.volume_fraction=0.2",
        "particles.temperature=0.1",
        "contact.friction=0.3",
        "output.vtk_interval=1.0",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    set.extend(extra.iter().map(|s| s.to_string()));
    scene::from_str(&text, Path::new("scenes/granular_gas.toml"), &set).unwrap()
}

fn serial(s: &Scene, steps: usize) -> Dem {
    let mut dem = s.build_dem().unwrap();
    for _ in 0..steps {
        dem.step();
    }
    dem
}

/// The scene's particles decomposed over the processes of `comm`.
/// The DEM settings of scene `s`, as every process builds its DEM with them.
fn settings(s: &Scene) -> DemSettings {
    DemSettings { domain: s.domain.clone(), contact: s.contact, dt: s.dem_step, gravity: s.gravity, skin: s.skin }
}

fn start<'c, C: Communicator>(comm: &'c C, s: &Scene) -> Result<DecomposedDem<'c, C>, String> {
    DecomposedDem::new(comm, s.build_particles().unwrap(), settings(s))
}

fn decomposed<C: Communicator>(
    comm: &C,
    s: &Scene,
    steps: usize,
) -> (Option<Particles>, foamdem::parallel::Totals, u64) {
    let mut d = start(comm, s).unwrap();
    for _ in 0..steps {
        d.step();
    }
    (d.gather(), d.totals(), d.traffic.rebuilds)
}

/// Largest |x_a - x_b| over particles matched by id, over the diameter (minimum image).
fn largest_difference(s: &Scene, a: &Particles, b: &Particles) -> f64 {
    let by_id = |p: &Particles| {
        let mut v: Vec<usize> = (0..p.len()).collect();
        v.sort_by_key(|&i| p.id[i]);
        v
    };
    let (ia, ib) = (by_id(a), by_id(b));
    assert_eq!(ia.len(), ib.len(), "every particle once");
    ia.iter()
        .zip(&ib)
        .map(|(&i, &j)| {
            assert_eq!(a.id[i], b.id[j]);
            s.domain.min_image(a.position[i] - b.position[j]).norm()
        })
        .fold(0.0, f64::max)
        / s.particles.mean_diameter
}

const STEPS: usize = 600;

#[test]
fn one_process_is_the_serial_dem_bitwise() {
    let s = gas(&[]);
    let dem = serial(&s, STEPS);
    let (all, totals, rebuilds) = decomposed(&Single, &s, STEPS);
    let all = all.unwrap();
    let sync = dem.synchronized_particles();
    assert!(rebuilds >= 3, "{rebuilds} rebuilds: the test must cross several");
    assert_eq!(largest_difference(&s, &sync, &all), 0.0);
    let mut v_serial: Vec<_> = (0..sync.len()).map(|i| (sync.id[i], sync.velocity[i])).collect();
    v_serial.sort_by_key(|p| p.0);
    assert!(v_serial.iter().zip(&all.velocity).all(|(a, b)| a.1 == *b), "velocities bitwise");
    assert_eq!(totals.stats.pair_contacts, dem.stats.pair_contacts);
    assert_eq!(totals.stats.elastic_energy, dem.stats.elastic_energy);
}

/// Each process sums a particle's contact forces in the order of its own list, so the
/// trajectories could part from the serial ones by round-off; here they stay within
/// 1e-12 d (they come out bitwise equal). A decomposition that drops a ghost, a contact or
/// a spring is off by a fraction of an overlap instead: without the ghost update the
/// difference is 3.5e-3 d after these 600 steps.
#[test]
fn two_three_and_four_processes_match_the_serial_dem_to_round_off() {
    let s = gas(&[]);
    let dem = serial(&s, STEPS);
    let sync = dem.synchronized_particles();
    let serial_ke = dem.kinetic_energy();
    for n in [2, 3, 4] {
        let out = run_ranks(n, |c| decomposed(c, &s, STEPS));
        let (all, totals, rebuilds) = &out[0];
        let diff = largest_difference(&s, &sync, all.as_ref().unwrap());
        println!(
            "{n} processes: largest difference {diff:.3e} d, {rebuilds} rebuilds, contacts {} (serial {}), \
             kinetic energy {:.15e} (serial {serial_ke:.15e})",
            totals.stats.pair_contacts, dem.stats.pair_contacts, totals.kinetic_energy
        );
        assert!(diff < 1e-12, "{n} processes: {diff:.3e} d from the serial run");
        assert!(
            (totals.stats.pair_contacts as i64 - dem.stats.pair_contacts as i64).abs() <= 1,
            "contacts {} vs {}",
            totals.stats.pair_contacts,
            dem.stats.pair_contacts
        );
        assert!((totals.kinetic_energy / serial_ke - 1.0).abs() < 1e-9, "kinetic energy");
        // momentum: zero at the start (thermal velocities about their mean) and conserved
        let scale: f64 = (0..sync.len()).map(|i| sync.velocity[i].norm() / sync.inv_mass[i]).sum();
        assert!(totals.momentum.norm() / scale < 1e-12, "momentum {:?}", totals.momentum);
    }
}

/// A walled y axis: the first and last slabs have one neighbour each, and their particles
/// meet the walls.
#[test]
fn walls_along_the_cut_axis() {
    let s = gas(&["domain.periodic=[true, false, true]"]);
    let dem = serial(&s, 300);
    let sync = dem.synchronized_particles();
    let out = run_ranks(3, |c| decomposed(c, &s, 300));
    let (all, totals, _) = &out[0];
    let diff = largest_difference(&s, &sync, all.as_ref().unwrap());
    println!("walled y, 3 processes: largest difference {diff:.3e} d; wall contacts {}", totals.stats.wall_contacts);
    assert!(diff < 1e-12, "{diff:.3e} d");
    assert_eq!(totals.stats.wall_contacts, dem.stats.wall_contacts);
}

#[test]
fn too_many_processes_for_the_box_are_refused_with_the_limit() {
    let s = gas(&[]);
    let err = run_ranks(40, |c| start(c, &s).err());
    let e = err[0].clone().expect("refused");
    assert!(e.contains("40 processes") && e.contains("at most"), "{e}");
}

/// The state of a run on 2 processes (as a checkpoint holds it: every particle and every
/// spring once, through bincode) continued on 3 and on 1 ends where the uninterrupted
/// serial run ends.
#[test]
fn a_state_written_by_two_processes_continues_on_three_and_on_one() {
    use foamdem::parallel::DecomposedState;
    let s = gas(&[]);
    let half = STEPS / 2;
    let dem = serial(&s, STEPS);
    let sync = dem.synchronized_particles();
    let states = run_ranks(2, |c| {
        let mut d = start(c, &s).unwrap();
        for _ in 0..half {
            d.step();
        }
        d.state()
    });
    let bytes = bincode::serialize(states[0].as_ref().expect("rank 0 holds the state")).unwrap();
    let state: DecomposedState = bincode::deserialize(&bytes).unwrap();
    assert_eq!(state.particles.len(), sync.len());
    assert!(!state.springs.is_empty(), "a frictional gas has springs to carry");
    for n in [3, 1] {
        let out = run_ranks(n, |c| {
            let mut d = DecomposedDem::from_state(c, &state, settings(&s)).unwrap();
            for _ in half..STEPS {
                d.step();
            }
            (d.gather(), d.totals(), d.dem.step_count)
        });
        let (all, totals, steps) = &out[0];
        let diff = largest_difference(&s, &sync, all.as_ref().unwrap());
        println!(
            "2 processes for {half} steps, then {n}: largest difference {diff:.3e} d, contacts {} (serial {})",
            totals.stats.pair_contacts, dem.stats.pair_contacts
        );
        assert_eq!(*steps, STEPS as u64);
        assert!(diff < 1e-12, "continued on {n}: {diff:.3e} d from the serial run");
        assert_eq!(totals.stats.pair_contacts, dem.stats.pair_contacts);
    }
}
