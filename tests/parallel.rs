//! The domain decomposition (src/parallel, docs/parallel.md) against the serial DEM: one
//! process reproduces it bitwise; 2, 3 and 4 processes (threads standing in for MPI
//! processes, the same messages) reproduce it to round-off, with the contact counts,
//! energies and momentum of the serial run.

use foamdem::dem::{Dem, Particles};
use foamdem::io::series::NumericTable;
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
    DemSettings {
        domain: s.domain.clone(),
        contact: s.contact,
        dt: s.dem_step,
        gravity: s.gravity,
        skin: s.skin,
        process_grid: s.process_grid,
    }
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
    // in place but for the last step, as a run steps between its outputs
    for k in 0..steps {
        if k + 1 == steps {
            d.step();
        } else {
            d.step_in_place();
        }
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
        matches_serial(&format!("{n} processes"), diff, totals, &dem);
    }
}

/// A decomposed dry run `who` against the serial `dem`: positions within 1e-12 d (`diff`),
/// contact counts within one, the kinetic energy within 1e-9 and the momentum (zero at
/// the start: thermal velocities about their mean) conserved to 1e-12 of its scale.
fn matches_serial(who: &str, diff: f64, totals: &foamdem::parallel::Totals, dem: &Dem) {
    let sync = dem.synchronized_particles();
    assert!(diff < 1e-12, "{who}: {diff:.3e} d from the serial run");
    assert!(
        (totals.stats.pair_contacts as i64 - dem.stats.pair_contacts as i64).abs() <= 1,
        "{who}: contacts {} vs {}",
        totals.stats.pair_contacts,
        dem.stats.pair_contacts
    );
    assert!((totals.kinetic_energy / dem.kinetic_energy() - 1.0).abs() < 1e-9, "{who}: kinetic energy");
    let scale: f64 = (0..sync.len()).map(|i| sync.velocity[i].norm() / sync.inv_mass[i]).sum();
    assert!(totals.momentum.norm() / scale < 1e-12, "{who}: momentum {:?}", totals.momentum);
}

/// Grids of sub-boxes: cut along x or z alone, along two axes, along all three (2 x 2 x 2:
/// every process is every other's neighbour, across faces, edges and corners, and the
/// two sides of an axis of two processes are one neighbour), and three across x. The
/// particles cross faces, edges and corners between the sub-boxes, and the trajectories stay
/// within round-off of the serial run as on slabs (bitwise here). Sending ghosts across
/// the faces alone (not the edges and corners) puts the 2 x 2 x 1 grid 0.29 d off the
/// serial run after these steps.
#[test]
fn grids_of_sub_boxes_match_the_serial_dem_to_round_off() {
    let s = gas(&[]);
    let dem = serial(&s, STEPS);
    let sync = dem.synchronized_particles();
    for grid in ["[2, 1, 1]", "[1, 1, 3]", "[2, 2, 1]", "[1, 2, 2]", "[2, 2, 2]", "[3, 2, 1]"] {
        let sg = gas(&[&format!("domain.process_grid={grid}")]);
        let n: usize = sg.process_grid.unwrap().iter().product();
        let out = run_ranks(n, |c| {
            let mut d = start(c, &sg).unwrap();
            let neighbours = d.grid.neighbours(c.rank()).len();
            for _ in 0..STEPS {
                d.step();
            }
            (d.gather(), d.totals(), d.traffic.rebuilds, neighbours, d.traffic.ghosts)
        });
        let (all, totals, rebuilds, _, _) = &out[0];
        let diff = largest_difference(&s, &sync, all.as_ref().unwrap());
        let ghosts: usize = out.iter().map(|o| o.4).sum();
        println!(
            "grid {grid} ({n} processes, {} neighbours each): largest difference {diff:.3e} d, {rebuilds} rebuilds, \
             {ghosts} ghosts in all, contacts {} (serial {})",
            out[0].3, totals.stats.pair_contacts, dem.stats.pair_contacts
        );
        assert!(*rebuilds >= 3, "grid {grid}: {rebuilds} rebuilds");
        matches_serial(&format!("grid {grid}"), diff, totals, &dem);
    }
    // 2 x 2 x 2 periodic: seven distinct neighbours
    let sg = gas(&["domain.process_grid=[2, 2, 2]"]);
    let d = run_ranks(8, |c| start(c, &sg).unwrap().grid.neighbours(c.rank()).len());
    assert!(d.iter().all(|&k| k == 7), "{d:?}");
}

/// The staged exchange on a 3 x 3 x 3 periodic grid, where every process has 26 distinct
/// neighbours: what crosses an edge or a corner is relayed across the faces, so each
/// process receives six messages of particles a step (two per axis) and twelve more per
/// rebuild (migrants and ghosts), where a message per neighbour would be 26 and 52. The
/// ghosts it holds are those that the direct rule names (every process across a face,
/// edge or corner the particle is within reach of: `ProcessGrid::ghost_targets`, counted
/// here from the start's particles), and the run is the serial one. Relaying the ghosts
/// of the faces alone at the rebuilds (no ghosts of earlier stages passed on) leaves the
/// edges and corners without theirs: 0.59 d off the serial run after these steps.
#[test]
fn the_staged_exchange_relays_edges_and_corners_in_six_messages_a_step() {
    use foamdem::parallel::metered::{Kind, Metered};
    let steps = 300;
    let s = gas(&[]);
    let dem = serial(&s, steps);
    let sync = dem.synchronized_particles();
    let sg = gas(&["domain.process_grid=[3, 3, 3]"]);
    let out = run_ranks(27, |c| {
        let metered = Metered::new(c);
        let mut d = start(&metered, &sg).unwrap();
        let ghosts_at_start = d.traffic.ghosts;
        let neighbours = d.grid.neighbours(c.rank()).len();
        for _ in 0..steps {
            d.step();
        }
        let messages = metered.received().of(Kind::Particles).1;
        (d.gather(), d.totals(), d.traffic, ghosts_at_start, neighbours, messages)
    });
    let (all, totals, traffic, ..) = &out[0];
    let diff = largest_difference(&sg, &sync, all.as_ref().unwrap());
    // the direct rule's ghosts of the start's particles
    let particles = sg.build_particles().unwrap();
    let r_max = particles.radius.iter().cloned().fold(0.0, f64::max);
    let grid = foamdem::parallel::ProcessGrid::new(&sg.domain, 27, sg.process_grid, 2.0 * r_max + sg.skin).unwrap();
    let mut targets = Vec::new();
    let direct: usize = (0..particles.len())
        .map(|i| {
            let x = sg.domain.wrap(particles.position[i]);
            grid.ghost_targets(grid.owner(&x), &x, &mut targets);
            targets.len()
        })
        .sum();
    let staged: usize = out.iter().map(|o| o.3).sum();
    println!(
        "3 x 3 x 3: {diff:.3e} d from the serial run, {} rebuilds, {staged} ghosts at the start (direct rule {direct}), \
         {} neighbours, {} particle messages received by rank 0",
        traffic.rebuilds, out[0].4, out[0].5
    );
    assert!(out.iter().all(|o| o.4 == 26), "every process has 26 neighbours");
    assert_eq!(staged, direct, "the ghosts of the staged exchange are the direct rule's");
    for (rank, o) in out.iter().enumerate() {
        let (halos, rebuilds) = (o.2.halo_exchanges, o.2.rebuilds);
        // the start's list build, counted among the rebuilds, sends nothing
        let sent = 6 * halos + 12 * (rebuilds - 1);
        assert_eq!(o.5, sent, "rank {rank}: {} messages, {halos} halos, {rebuilds} rebuilds", o.5);
    }
    assert!(traffic.rebuilds >= 3, "{} rebuilds", traffic.rebuilds);
    matches_serial("3 x 3 x 3", diff, totals, &dem);
}

/// Walls along a cut x axis on a 2 x 1 x 2 grid: the sub-boxes next to the walls have no
/// neighbour beyond them, and their particles meet the walls.
#[test]
fn a_grid_with_walls_along_a_cut_axis() {
    let s = gas(&["domain.periodic=[false, true, true]"]);
    let dem = serial(&s, 300);
    let sync = dem.synchronized_particles();
    let sg = gas(&["domain.periodic=[false, true, true]", "domain.process_grid=[2, 1, 2]"]);
    let out = run_ranks(4, |c| decomposed(c, &sg, 300));
    let (all, totals, _) = &out[0];
    let diff = largest_difference(&s, &sync, all.as_ref().unwrap());
    println!("walled x, 2 x 1 x 2: largest difference {diff:.3e} d; wall contacts {}", totals.stats.wall_contacts);
    assert!(dem.stats.wall_contacts > 0, "the walls must be touched");
    assert!(diff < 1e-12, "{diff:.3e} d");
    assert_eq!(totals.stats.wall_contacts, dem.stats.wall_contacts);
}

/// A grid the box cannot take, or one whose product is not the process count, is
/// refused before any work, naming the key.
#[test]
fn a_process_grid_that_does_not_fit_is_refused() {
    let s = gas(&["domain.process_grid=[2, 2, 1]"]);
    let e = run_ranks(3, |c| start(c, &s).err())[0].clone().expect("refused");
    assert!(e.contains("domain.process_grid = [2, 2, 1] makes 4 processes, but the run has 3"), "{e}");
    // 12 d / 6 = 2 d, under twice the reach (2.2 d)
    let s = gas(&["domain.process_grid=[6, 1, 1]"]);
    let e = run_ranks(6, |c| start(c, &s).err())[0].clone().expect("refused");
    assert!(e.contains("along x") && e.contains("at most 5"), "{e}");
    let text = std::fs::read_to_string("scenes/granular_gas.toml").unwrap();
    let e = scene::from_str(&text, Path::new("g.toml"), &["domain.process_grid=[0, 2, 1]".to_string()]).unwrap_err();
    assert!(e.to_string().contains("domain.process_grid"), "{e}");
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

/// A state written on a 2 x 2 x 1 grid continues on a 3 x 1 x 1 grid and on 1 x 2 x 2 to
/// the serial run's end (the checkpoint does not remember the grid).
#[test]
fn a_state_written_on_a_grid_continues_on_other_grids() {
    let s = gas(&[]);
    let half = STEPS / 2;
    let dem = serial(&s, STEPS);
    let sync = dem.synchronized_particles();
    let written = gas(&["domain.process_grid=[2, 2, 1]"]);
    let states = run_ranks(4, |c| {
        let mut d = start(c, &written).unwrap();
        for _ in 0..half {
            d.step();
        }
        d.state()
    });
    let state = states[0].clone().expect("rank 0 holds the state");
    for grid in ["[3, 1, 1]", "[1, 2, 2]"] {
        let sg = gas(&[&format!("domain.process_grid={grid}")]);
        let n: usize = sg.process_grid.unwrap().iter().product();
        let out = run_ranks(n, |c| {
            let mut d = DecomposedDem::from_state(c, &state, settings(&sg)).unwrap();
            for _ in half..STEPS {
                d.step();
            }
            (d.gather(), d.totals())
        });
        let (all, totals) = &out[0];
        let diff = largest_difference(&s, &sync, all.as_ref().unwrap());
        println!("2 x 2 x 1 for {half} steps, then {grid}: largest difference {diff:.3e} d");
        assert!(diff < 1e-12, "continued on {grid}: {diff:.3e} d from the serial run");
        assert_eq!(totals.stats.pair_contacts, dem.stats.pair_contacts);
    }
}

/// A small four-way coupled box (the embedded default's physics in 20 x 80 x 20 d, 6 x 24 x
/// 6 cells, about 3,000 particles) with a granular temperature, so that the lists rebuild
/// and particles migrate between slabs while the gas acts on them.
fn coupled_box() -> Scene {
    coupled_box_with(&[])
}

/// [`coupled_box`] with `extra` overrides.
fn coupled_box_with(extra: &[&str]) -> Scene {
    let text = std::fs::read_to_string("scenes/default.toml").unwrap();
    let set: Vec<String> = [
        "domain.size_in_diameters=[20.0, 80.0, 20.0]",
        "particles.velocity=\"random\"",
        "particles.temperature=0.01",
        "output.snapshot_interval=1e9",
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect();
    scene::from_str(&text, Path::new("scenes/default.toml"), &set).unwrap()
}

const FLUID_STEPS: usize = 4;
const SUBSTEPS: usize = 150;

/// Per fluid step the slip and the momentum drift, and the particles at the end (synchronized
/// velocities, id order).
type CoupledTrace = (Vec<[f64; 4]>, Option<Particles>, u64);

fn trace(s: &foamdem::coupling::coupled::CoupledSample) -> [f64; 4] {
    [s.slip.x, s.slip.y, s.slip.z, s.momentum_drift]
}

fn serial_coupled(s: &Scene) -> CoupledTrace {
    let spec = s.coupling.as_ref().unwrap();
    let (mut sim, _, _) = foamdem::pipeline::build_simulation(s, spec).unwrap();
    sim.substeps = SUBSTEPS;
    let rows = (0..FLUID_STEPS).map(|_| trace(&sim.step())).collect();
    (rows, Some(sim.dem.synchronized_particles().sorted_by_id()), sim.dem.neighbors.builds)
}

fn decomposed_coupled<C: Communicator>(comm: &C, s: &Scene) -> CoupledTrace {
    let spec = s.coupling.as_ref().unwrap();
    let (mut sim, _) = foamdem::pipeline::decomposed_coupled::build(s, spec, comm).unwrap();
    sim.substeps = SUBSTEPS;
    let rows = (0..FLUID_STEPS).map(|_| trace(&sim.step())).collect();
    (rows, sim.dd.gather(), sim.dd.traffic.rebuilds)
}

/// The coupled loop over processes (the DEM in slabs, the gas on each, its step split) against
/// the serial loop: on one process the positions are bitwise the serial ones and the
/// velocities and domain averages within round-off (the process sums the momentum that the
/// correction returns to the gas over its own slot order); on 2 and 3 within round-off of
/// the sums' order (1e-14 d here). A particle whose gas values were lost at a migration
/// (arriving as zeros, as a ghost's are: no drag until the next evaluation) puts the run
/// 1e-4 d off after these 4 fluid steps.
#[test]
fn coupled_loop_over_processes_matches_the_serial_loop() {
    coupled_over_processes_matches_the_serial_loop(&coupled_box(), "", 0.0, SLABS);
}

/// As above with the optional forces on: the hydrodynamic torque (from the vorticity at
/// each particle) and the fluctuating drag (an Ornstein-Uhlenbeck force drawn by particle
/// id and substep, whose state travels with a particle that migrates), at 30% of the mean
/// drag with a correlation time of 20 substeps, so that both move the particles well
/// beyond the tolerances: the serial loop's spins and velocities again.
#[test]
fn the_torque_and_the_fluctuating_drag_over_processes_match_the_serial_loop() {
    let mut s = coupled_box();
    let c = s.coupling.as_mut().unwrap();
    c.hydrodynamic_torque = true;
    c.fluctuating_drag = Some(foamdem::drag::forces::FluctuatingDrag {
        relative_intensity: 0.3,
        correlation_time: 20.0 * s.dem_step,
        seed: 5,
    });
    // how far the optional forces move the run, so that the tolerances below mean something
    let plain = serial_coupled(&coupled_box()).1.unwrap();
    let with = serial_coupled(&s).1.unwrap();
    let speed = with.velocity.iter().map(|v| v.norm()).fold(0.0, f64::max);
    let moved = largest_velocity_difference(&plain, &with) / speed;
    let spun = largest_spin_difference(&plain, &with);
    println!("the optional forces move the velocities by {moved:.3e} of the fastest, the spins by {spun:.3e} rad/s");
    assert!(moved > 1e-6 && spun > 1e-3, "the optional forces must act: {moved:.3e}, {spun:.3e}");
    // one process sums the momentum returned to the gas over its own slot order: here that
    // round-off reaches the positions (an ulp of a position of 20 d is 3.6e-15 d)
    coupled_over_processes_matches_the_serial_loop(&s, "with the torque and the fluctuating drag, ", 1e-14, SLABS);
}

/// Slabs along y on 2 and 3 processes.
const SLABS: &[(usize, Option<[usize; 3]>)] = &[(2, None), (3, None)];

/// The coupled loop with the DEM on grids of sub-boxes: 2 x 2 x 1 (the split gas's planes,
/// cut over the ranks in rank order, inside each process's y-slab) and 1 x 1 x 2 (not cut
/// along y: each process's particles span the whole height, so it reads every plane of
/// the gas, while the gas is still split along y).
#[test]
fn the_coupled_loop_on_grids_of_sub_boxes_matches_the_serial_loop() {
    let cases = [(4, Some([2, 2, 1])), (2, Some([1, 1, 2]))];
    coupled_over_processes_matches_the_serial_loop(&coupled_box(), "grid, ", 0.0, &cases);
}

/// More processes than the gas has pairs of y-planes (8 planes: at most 4 processes split
/// one gas): 5 processes compute two copies of the gas, split over ranks 0-1 and 2-4, and 9
/// processes three copies over groups of three; the loop is the serial loop's as when one
/// gas is split over all the processes (each copy the same bits as one process computes).
/// Taking the deposit from the owners of its own group (who summed only their group's
/// particles) instead of the first group's puts 5 processes 2.6e-3 d off.
#[test]
fn more_processes_than_pairs_of_planes_split_copies_of_the_gas() {
    let s = coupled_box_with(&["coupling.cell_size_in_diameters=10.0"]);
    assert_eq!(s.coupling.as_ref().unwrap().cells, [2, 8, 2]);
    let held = run_ranks(5, |c| {
        let spec = s.coupling.as_ref().unwrap();
        let (sim, _) = foamdem::pipeline::decomposed_coupled::build(&s, spec, c).unwrap();
        sim.held_planes()
    });
    let want = [Some(0..4), Some(4..8), Some(0..2), Some(2..5), Some(5..8)];
    assert_eq!(held, want, "two copies of the gas, each split over its group");
    coupled_over_processes_matches_the_serial_loop(&s, "copies of the gas, ", 0.0, &[(5, None), (9, None)]);
}

/// `one_process_positions`: how far (d) one process's positions may lie from the serial
/// run's (0: bitwise).
/// `cases`: the process counts, each with its grid (`None`: slabs along y).
fn coupled_over_processes_matches_the_serial_loop(
    s: &Scene,
    what: &str,
    one_process_positions: f64,
    cases: &[(usize, Option<[usize; 3]>)],
) {
    let (rows, particles, builds) = serial_coupled(s);
    let particles = particles.unwrap();
    assert!(builds >= 3, "{builds} list builds: the test must cross several");
    let speed = particles.velocity.iter().map(|v| v.norm()).fold(0.0, f64::max);
    let spin = particles.angular_velocity.iter().map(|v| v.norm()).fold(0.0, f64::max);
    let (one_rows, one_particles, _) = decomposed_coupled(&Single, s);
    let one_particles = one_particles.unwrap();
    let d1 = largest_difference(s, &particles, &one_particles);
    assert!(d1 <= one_process_positions, "{what}one process: positions {d1:.3e} d from the serial run");
    let dv = largest_velocity_difference(&particles, &one_particles);
    println!("{what}one process: velocities {:.3e} of the fastest from the serial run", dv / speed);
    assert!(dv < 1e-12 * speed, "{what}one process: velocities {dv:.3e} m/s from the serial run");
    let dw = largest_spin_difference(&particles, &one_particles);
    assert!(dw <= 1e-12 * spin, "{what}one process: spins {dw:.3e} rad/s from the serial run (largest {spin:.3e})");
    close(&rows, &one_rows, &format!("{what}one process"));
    for (n, grid) in cases {
        let mut s = s.clone();
        s.process_grid = *grid;
        let s = &s;
        let n = *n;
        let out = run_ranks(n, |c| decomposed_coupled(c, s));
        let (got, all, rebuilds) = &out[0];
        let all = all.as_ref().unwrap();
        let diff = largest_difference(s, &particles, all);
        let dv = largest_velocity_difference(&particles, all);
        let dw = largest_spin_difference(&particles, all);
        println!(
            "{what}{n} processes: {rebuilds} rebuilds, largest difference {diff:.3e} d, velocity {:.3e} of the \
             fastest, spin {:.3e} of the fastest",
            dv / speed,
            dw / spin.max(f64::MIN_POSITIVE)
        );
        assert!(*rebuilds >= 3, "{what}{n} processes: {rebuilds} rebuilds");
        assert!(diff < 1e-10, "{what}{n} processes: positions {diff:.3e} d from the serial run");
        assert!(dv < 1e-9 * speed, "{what}{n} processes: velocities {dv:.3e} m/s from the serial run");
        assert!(dw <= 1e-9 * spin, "{what}{n} processes: spins {dw:.3e} rad/s from the serial run");
        close(&rows, got, &format!("{what}{n} processes"));
    }
}

/// Largest |omega_a - omega_b| over particles in id order (rad/s).
fn largest_spin_difference(a: &Particles, b: &Particles) -> f64 {
    assert_eq!(a.id, b.id, "the same particles in id order");
    a.angular_velocity.iter().zip(&b.angular_velocity).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max)
}

/// Largest |v_a - v_b| over particles in id order (both sorted by id) (m/s).
fn largest_velocity_difference(a: &Particles, b: &Particles) -> f64 {
    assert_eq!(a.id, b.id, "the same particles in id order");
    a.velocity.iter().zip(&b.velocity).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max)
}

/// Slips within 1e-9 of the largest component and drifts within 1e-9 of M_p u_t: the
/// domain sums run over each process's slots in its own order.
fn close(a: &[[f64; 4]], b: &[[f64; 4]], who: &str) {
    for (step, (a, b)) in a.iter().zip(b).enumerate() {
        let scale = a[..3].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() <= 1e-9 * scale, "{who}, fluid step {step}: slip {a:?} vs {b:?}");
        }
        assert!((a[3] - b[3]).abs() <= 1e-9, "{who}, fluid step {step}: drift {} vs {}", a[3], b[3]);
    }
}

/// A clustered gas problem on `cells` (eps 0.45-0.99 from cell to cell, a drag K and a
/// source S that vary with it, a swirl to start from), `steps` fluid steps of the real gas
/// (air, 75 um particles' scales: h = 0.25 mm, dt = 1e-4 s) with the default PIMPLE
/// settings: the velocities and pressure after them, and the iteration counts.
fn clustered_gas(
    cells: [usize; 3],
    periodic: [bool; 3],
    steps: usize,
    spread: Option<&dyn Communicator>,
) -> (Vec<Vec<f64>>, Vec<usize>) {
    use foamdem::fluid::native::{NativeSettings, NativeSolver};
    use foamdem::fluid::FluidInput;
    use foamdem::mapping::Grid;
    use nalgebra::Vector3;
    let h = 2.5e-4;
    let length = Vector3::new(cells[0] as f64 * h, cells[1] as f64 * h, cells[2] as f64 * h);
    let grid = Grid::new(length, cells, periodic);
    let n = grid.n_cells();
    let mut solver =
        NativeSolver::new(grid, NativeSettings { mixture_density: Some(30.0), ..NativeSettings::default() });
    let mut seed = 7u64;
    let mut rnd = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let eps: Vec<f64> = (0..n).map(|_| 0.45 + 0.54 * rnd()).collect();
    let k: Vec<f64> = eps.iter().map(|e| 2.0e4 * (1.0 - e) / e).collect();
    let s: Vec<Vector3<f64>> = eps.iter().map(|e| Vector3::new(0.0, 40.0 * (1.0 - e), 5.0 * (0.7 - e))).collect();
    solver.set_void_fraction(&eps);
    solver.set_face_velocity(|d, x| match d {
        0 => 0.05 * (x.y / length.y * std::f64::consts::TAU).sin(),
        1 => 0.1 * (x.z / length.z * std::f64::consts::TAU).cos(),
        _ => 0.05 * (x.x / length.x * std::f64::consts::TAU).sin(),
    });
    let mut iterations = Vec::new();
    for _ in 0..steps {
        let r = solver.step(&FluidInput { void_fraction: &eps, implicit: &k, explicit: &s }, 1e-4, spread);
        iterations.extend(r.pressure_iterations);
        iterations.extend(r.momentum_iterations);
    }
    // a spread step leaves each process its own planes (and the planes next to them)
    if let Some(c) = spread {
        solver.gather_state(c);
    }
    let mut out: Vec<Vec<f64>> = solver.u.to_vec();
    out.push(solver.p.clone());
    (out, iterations)
}

/// The native gas step split over 2, 3 and 4 processes (each with
/// one thread, and 2 processes of 2 threads) against the same solve on one: bitwise the
/// same velocities, pressure and iteration counts, on a periodic box and on one walled
/// along z, the cut axis. On 16 x 32 x 16 cells the fine level and the first coarse one
/// (8 x 16 x 8) are split, the coarser ones run whole on every process.
#[test]
fn the_native_gas_spread_over_processes_is_the_one_process_solve_bitwise() {
    for periodic in [[true; 3], [true, true, false]] {
        let (serial, its) = clustered_gas([16, 32, 16], periodic, 3, None);
        assert!(its.iter().all(|&i| i > 0), "every solve iterated: {its:?}");
        for (n, threads) in [(2, 1), (3, 1), (4, 1), (2, 2)] {
            let out = foamdem::parallel::threads::run_ranks_threaded(n, threads, |c| {
                clustered_gas([16, 32, 16], periodic, 3, Some(c as &dyn Communicator))
            });
            for (rank, (fields, its_r)) in out.iter().enumerate() {
                assert_eq!(its_r, &its, "{n} processes x {threads} threads, rank {rank}, walls {periodic:?}");
                for (f, (a, b)) in fields.iter().zip(&serial).enumerate() {
                    let differ = a.iter().zip(b).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                    assert_eq!(differ, 0, "{n} x {threads}, rank {rank}, field {f}: {differ} values differ");
                }
            }
        }
    }
}

/// A dry run checkpointed in parallel on 4 processes: one piece per process beside the
/// index, holding every particle once. Resumed on 6 (each reading only the pieces near
/// its slab) and on 1, it ends where the uninterrupted 4-process run ends; the older
/// checkpoint's pieces go once the new index is written, a piece left by a checkpoint cut
/// short is ignored, and a missing piece is refused naming its file.
#[test]
fn a_checkpoint_in_pieces_written_on_four_processes_resumes_on_six_and_on_one() {
    use foamdem::parallel::pieces;
    use foamdem::pipeline::decomposed::{load_resume, read_checkpoint, run_dry};
    let tmp = tempfile::tempdir().unwrap();
    let dir = |name: &str| tmp.path().join(name);
    let scene_in = |d: &Path, duration: &str| {
        let out = format!("output.directory={:?}", d.display().to_string());
        gas(&[duration, "output.series_interval=6e-6", "output.checkpoint_interval=1.0", out.as_str()])
    };
    let whole = scene_in(&dir("whole"), "time.duration=0.0006");
    run_ranks(4, |c| run_dry(&whole, c, None, None).map(|_| ()).map_err(|e| e.to_string()))
        .into_iter()
        .for_each(|r| r.unwrap());
    let first = scene_in(&dir("first"), "time.duration=0.0003");
    run_ranks(4, |c| run_dry(&first, c, None, None).map(|_| ()).map_err(|e| e.to_string()))
        .into_iter()
        .for_each(|r| r.unwrap());
    let index = read_checkpoint(&dir("first").join("checkpoint.bin")).unwrap();
    let n = whole.build_particles().unwrap().len();
    assert_eq!(index.pieces.pieces.len(), 4, "one piece per process");
    assert_eq!(index.pieces.particles(), n, "every particle once");
    assert_eq!(index.state.particles.len(), 0, "no particle in the index");
    let names = |d: &Path| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|f| f.starts_with("checkpoint_"))
            .collect();
        v.sort();
        v
    };
    assert_eq!(names(&dir("first")), index.pieces.pieces.iter().map(|p| p.file.clone()).collect::<Vec<_>>());
    let copy = |to: &str| {
        std::fs::create_dir_all(dir(to)).unwrap();
        for f in std::fs::read_dir(dir("first")).unwrap() {
            let f = f.unwrap();
            std::fs::copy(f.path(), dir(to).join(f.file_name())).unwrap();
        }
    };
    let rest = ["time.duration=0.0006".to_string()];
    for (m, to) in [(6, "on6"), (1, "on1")] {
        copy(to);
        // a piece of a later checkpoint that was cut short before its index: not named, ignored
        std::fs::write(dir(to).join(pieces::file_name(999_999, 0)), b"cut short").unwrap();
        let got = run_ranks(m, |c| {
            let (s, checkpoint) = load_resume(&dir(to), &rest, c.rank(), c.size()).map_err(|e| e.to_string())?;
            let read = checkpoint.state.particles.len();
            run_dry(&s, c, Some(checkpoint), None).map_err(|e| e.to_string())?;
            Ok::<usize, String>(read)
        });
        let read: Vec<usize> = got.into_iter().map(|r| r.unwrap()).collect();
        println!("resumed on {m}: particles read per process {read:?} of {n}");
        if m == 6 {
            // a process of 6 needs half the box (its slab and two neighbours'): 2 or 3 of
            // the 4 pieces, never all
            assert!(read.iter().all(|&r| r < n), "{read:?} of {n}");
        }
        let (pa, pb) = (dir("whole").join("series.csv"), dir(to).join("series.csv"));
        let (a, b) = (NumericTable::read(&pa).unwrap(), NumericTable::read(&pb).unwrap());
        assert_eq!(a.rows.len(), b.rows.len(), "resumed on {m}: the series continues where the checkpoint was");
        let col = |name: &str| a.column(name, &pa).unwrap();
        for (x, y) in a.rows.iter().zip(&b.rows) {
            assert_eq!(x[col("contacts")], y[col("contacts")], "resumed on {m}, t = {}", x[0]);
            let (u, v) = (x[col("kinetic_energy")], y[col("kinetic_energy")]);
            assert!((u - v).abs() <= 1e-9 * u, "resumed on {m}, t = {}: kinetic energy {u} vs {v}", x[0]);
        }
        // the end's checkpoint is in m pieces; the 4 older ones and the stray one are gone
        let end = read_checkpoint(&dir(to).join("checkpoint.bin")).unwrap();
        assert_eq!(end.pieces.pieces.len(), m);
        assert_eq!(end.pieces.particles(), n);
        assert_eq!(names(&dir(to)), end.pieces.pieces.iter().map(|p| p.file.clone()).collect::<Vec<_>>());
    }
    // a missing piece is refused before any work, naming the file
    copy("lost");
    let lost = &index.pieces.pieces[2].file;
    std::fs::remove_file(dir("lost").join(lost)).unwrap();
    let err = load_resume(&dir("lost"), &rest, 0, 1).err().expect("refused").to_string();
    assert!(err.contains(lost.as_str()) && err.contains("cannot read"), "{err}");
}

/// The native gas as a run over processes has it (`SpreadNative`: split along y, the axis
/// the DEM is cut along, on the grid with y and z exchanged), on 12 x 32 x 8 cells of a
/// clustered gas under gravity with a mixture density and a mean pressure gradient along
/// z, periodic and walled along y: on 2, 3 and 4 processes bitwise what it gives on one;
/// against the plain solver on the box's own grid the same flow to round-off (the
/// exchanged grid adds some sums in another order); its checkpoint is in the box's order
/// (the plain solver continues it bitwise) and it continues the plain solver's.
#[test]
fn the_gas_split_along_y_is_one_flow_on_any_number_of_processes_and_the_plain_solvers() {
    use foamdem::fluid::native::spread::SpreadNative;
    use foamdem::fluid::native::{NativeSettings, NativeSolver};
    use foamdem::fluid::{FluidInput, FluidSolver, FluidState};
    use foamdem::mapping::Grid;
    use nalgebra::Vector3;
    let cells = [12, 32, 8];
    let h = 2.5e-4;
    let length = Vector3::new(cells[0] as f64 * h, cells[1] as f64 * h, cells[2] as f64 * h);
    let settings = NativeSettings {
        mixture_density: Some(30.0),
        mean_pressure_gradient: Vector3::new(0.0, 0.0, 40.0),
        ..NativeSettings::default()
    };
    let n = cells.iter().product::<usize>();
    let mut seed = 11u64;
    let mut rnd = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let eps: Vec<f64> = (0..n).map(|_| 0.45 + 0.54 * rnd()).collect();
    let k: Vec<f64> = eps.iter().map(|e| 2.0e4 * (1.0 - e) / e).collect();
    let s: Vec<Vector3<f64>> =
        eps.iter().map(|e| Vector3::new(3.0 * (e - 0.7), 40.0 * (1.0 - e), 5.0 * (0.7 - e))).collect();
    let input = FluidInput { void_fraction: &eps, implicit: &k, explicit: &s };
    let flat = |st: &FluidState| -> Vec<f64> {
        st.velocity
            .iter()
            .chain(&st.pressure_gradient)
            .flat_map(|v| [v.x, v.y, v.z])
            .chain(st.pressure.iter().copied())
            .collect()
    };
    for periodic in [[true; 3], [true, false, true]] {
        let grid = Grid::new(length, cells, periodic);
        // the plain solver from a swirl with the void fraction's history set
        let mut plain = NativeSolver::new(grid.clone(), settings.clone());
        plain.set_void_fraction(&eps);
        plain.set_face_velocity(|d, x| match d {
            0 => 0.05 * (x.y / length.y * std::f64::consts::TAU).sin(),
            1 if periodic[1] => 0.1 * (x.z / length.z * std::f64::consts::TAU).cos(),
            1 => 0.0,
            _ => 0.05 * (x.x / length.x * std::f64::consts::TAU).sin(),
        });
        let start = plain.checkpoint().unwrap();
        for _ in 0..3 {
            plain.advance(&input, 1e-4);
        }
        let reference = flat(&plain.state());
        let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let spread = |c: &dyn Communicator| {
            let mut g = SpreadNative::new(grid.clone(), settings.clone(), c);
            g.restore(&start).unwrap();
            // a split gas reads its fields on its own y-planes and INPUT_HALO either side
            // only: NaN everywhere else must not reach it
            let (mut eps, mut k, mut s) = (eps.clone(), k.clone(), s.clone());
            if let Some(own) = g.held_planes() {
                let ny = cells[1] as i64;
                let halo = foamdem::fluid::INPUT_HALO as i64;
                let held = |j: i64| (own.start as i64 - halo..own.end as i64 + halo).any(|h| h.rem_euclid(ny) == j);
                for c in 0..n {
                    if !held(((c / cells[0]) % cells[1]) as i64) {
                        (eps[c], k[c], s[c]) = (f64::NAN, f64::NAN, Vector3::repeat(f64::NAN));
                    }
                }
            }
            let input = FluidInput { void_fraction: &eps, implicit: &k, explicit: &s };
            let mut its = Vec::new();
            for _ in 0..3 {
                let r = g.advance(&input, 1e-4);
                its.extend(r.pressure_iterations.iter().chain(&r.momentum_iterations).copied());
            }
            (flat(&g.state()), its, g.momentum(), g.checkpoint().unwrap(), g.splits())
        };
        let (alone, its, momentum, checkpoint, _) = spread(&Single);
        let worst = alone.iter().zip(&reference).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        println!(
            "walls {periodic:?}: split along y vs the plain solver: largest difference {:.2e} of {scale:.3e}",
            worst
        );
        assert!(worst <= 1e-9 * scale, "{worst:.3e} against {scale:.3e}");
        let pm = plain.momentum();
        assert!((momentum - pm).norm() <= 1e-7 * pm.norm(), "momentum {momentum:?} vs {pm:?}");
        // its checkpoint, in the box's order, continues in the plain solver as the same gas
        let mut continued = NativeSolver::new(grid.clone(), settings.clone());
        continued.restore(&checkpoint).unwrap();
        assert!(flat(&continued.state()).iter().zip(&alone).all(|(a, b)| a.to_bits() == b.to_bits()));
        for p in [2, 3, 4] {
            let out = run_ranks(p, |c| spread(c as &dyn Communicator));
            for (rank, (fields, its_r, _, _, splits)) in out.iter().enumerate() {
                assert!(splits, "32 y-planes split over {p}");
                assert_eq!(its_r, &its, "{p} processes, rank {rank}, walls {periodic:?}");
                let differ = fields.iter().zip(&alone).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
                assert_eq!(differ, 0, "{p} processes, rank {rank}, walls {periodic:?}: {differ} values differ");
            }
        }
    }
}

/// A snapshot of a coupled run over 3 processes written in pieces (a piece per process,
/// an index with the gas from rank 0) reads back as the gathered snapshot, bitwise: the
/// particles merged in id order. A missing piece is refused naming its file.
#[test]
fn a_snapshot_in_pieces_reads_back_as_the_gathered_one() {
    use foamdem::io::snapshot::{piece_name, Snapshot};
    let s = coupled_box();
    let spec = s.coupling.as_ref().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let u_t = s.fluid.as_ref().unwrap().terminal_velocity;
    let gathered = run_ranks(3, |c| {
        let (mut sim, _) = foamdem::pipeline::decomposed_coupled::build(&s, spec, c).unwrap();
        sim.substeps = SUBSTEPS;
        sim.step();
        sim.write_snapshot_pieces(tmp.path(), "snapshot_000000", u_t).unwrap();
        sim.snapshot(u_t)
    });
    let gathered = gathered[0].clone().expect("rank 0 gathers");
    let index = tmp.path().join("snapshot_000000.fdsnap");
    let read = Snapshot::read(&index).unwrap();
    assert_eq!(read.position.len(), s.build_particles().unwrap().len());
    assert!(read == gathered, "the snapshot in pieces is the gathered snapshot");
    std::fs::remove_file(tmp.path().join(piece_name("snapshot_000000", 1))).unwrap();
    let err = Snapshot::read(&index).unwrap_err();
    assert!(err.contains("snapshot_000000_p0001.fdsnap-piece") && err.contains("cannot read"), "{err}");
}

/// The in-run filtered statistics over 3 processes without a gather (each filters and bins
/// its own particles against the whole gas, rank 0 merges the bins) against the same
/// sample from the gathered snapshot: every bin's count the same, its sums within 1e-9
/// (the same samples added in another order: the sums of squared drag ratios, with their
/// few large terms, move by up to 1e-11), the domain slip and the start's mean diameter
/// and volume fraction within 1e-12. Filters of 3 cells and of 10 diameters (the
/// latter sized by the mean diameter over every process).
#[test]
fn the_in_run_filter_over_processes_bins_what_the_gathered_snapshot_bins() {
    use foamdem::post::{Accumulated, FilterSettings, FilterSize, SamplePart};
    let s = coupled_box();
    let spec = s.coupling.as_ref().unwrap();
    let u_t = s.fluid.as_ref().unwrap().terminal_velocity;
    let fs = FilterSettings {
        filters: vec![FilterSize::Cells(3.0), FilterSize::Diameters(10.0)],
        from_tstar: 0.0,
        ..Default::default()
    };
    let out = run_ranks(3, |c| {
        let (mut sim, _) = foamdem::pipeline::decomposed_coupled::build(&s, spec, c).unwrap();
        sim.substeps = SUBSTEPS;
        sim.step();
        let (own, part, d, solid) = sim.filter_part(&fs, u_t).unwrap();
        let parts = c.gather(bincode::serialize(&part).unwrap());
        let merged = parts.map(|parts| {
            let parts: Vec<SamplePart> = parts.iter().map(|b| bincode::deserialize(b).unwrap()).collect();
            let mut a = Accumulated::start_with(&own, &fs, d, solid).unwrap();
            a.add_parts(&own, &parts).unwrap();
            a
        });
        (merged, sim.snapshot(u_t))
    });
    let (merged, gathered) = (out[0].0.as_ref().unwrap(), out[0].1.as_ref().unwrap());
    let mut whole = Accumulated::start(gathered, &fs).unwrap();
    whole.add(gathered).unwrap();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-300);
    assert!(close(merged.diameter, whole.diameter) && close(merged.mean_phi, whole.mean_phi));
    assert!(close(merged.domain_slip[0], whole.domain_slip[0]), "{:?} {:?}", merged.domain_slip, whole.domain_slip);
    let mut filled = 0;
    for (m, w) in merged.filters.iter().zip(&whole.filters) {
        assert!(close(m.width, w.width));
        let (a, b) = (&m.per_snapshot[0], &w.per_snapshot[0]);
        assert_eq!((a.out_of_range, a.undefined), (b.out_of_range, b.undefined));
        for (x, y) in a.bins.iter().zip(&b.bins) {
            assert_eq!(x.count, y.count);
            filled += (x.count > 0) as usize;
            for (u, v) in [(x.phi, y.phi), (x.slip, y.slip), (x.force, y.force), (x.ratio_sq, y.ratio_sq)] {
                assert!((u - v).abs() <= 1e-9 * u.abs().max(v.abs()), "bin sums {u} vs {v}");
            }
        }
    }
    println!("{filled} filled bins over the two filter sizes, each as the gathered snapshot's");
    assert!(filled >= 6, "{filled} filled bins");
}

/// The split gas exchanges planes, never whole grids: the coupled box at twice its height
/// (20 x 160 x 20 d on 6 x 48 x 6 cells against 20 x 80 x 20 d on 6 x 24 x 6, twice the
/// cells and the particles) costs each of 2 and 3 processes about the same bytes per
/// fluid step in the coupling's gas exchanges (the deposit summed into the planes'
/// owners, the planes read next to a slab) and in the tree sums: planes of the
/// cross-section, whose count does not grow with the grid. The whole-grid tree sum of the
/// deposit that these replaced received 5 log2 P doubles per cell and fluid step, and
/// doubled with the grid.
#[test]
fn the_split_gas_traffic_per_process_does_not_grow_with_the_grid() {
    use foamdem::parallel::metered::{Kind, Metered};
    let box_of = |height: f64| {
        let text = std::fs::read_to_string("scenes/default.toml").unwrap();
        let set = [
            format!("domain.size_in_diameters=[20.0, {height}, 20.0]"),
            "particles.velocity=\"random\"".into(),
            "particles.temperature=0.01".into(),
            "output.snapshot_interval=1e9".into(),
        ];
        scene::from_str(&text, Path::new("scenes/default.toml"), &set).unwrap()
    };
    for n in [2, 3] {
        let mut per_step = Vec::new();
        for height in [80.0, 160.0] {
            let s = box_of(height);
            let spec = s.coupling.as_ref().unwrap();
            let cells: usize = spec.cells.iter().product();
            let out = run_ranks(n, |c| {
                let metered = Metered::new(c);
                let (mut sim, _) = foamdem::pipeline::decomposed_coupled::build(&s, spec, &metered).unwrap();
                sim.substeps = SUBSTEPS;
                let before = metered.received();
                for _ in 0..FLUID_STEPS {
                    sim.step();
                }
                let got = metered.received().since(&before);
                let sums = got.bytes[foamdem::parallel::Tag::Sum as usize];
                ((got.of(Kind::GasPlanes).0 + sums) as f64 / FLUID_STEPS as f64, got.of(Kind::GasPlanes).0)
            });
            let most = out.iter().map(|o| o.0).fold(0.0, f64::max);
            assert!(out.iter().all(|o| o.1 > 0), "every process exchanges planes of the split gas");
            println!(
                "{n} processes, {:?} cells: at most {most:.0} B per process and fluid step in the gas planes and tree sums \
                 ({:.3} doubles per cell)",
                spec.cells,
                most / 8.0 / cells as f64
            );
            per_step.push((most, cells));
        }
        let (short, tall) = (per_step[0], per_step[1]);
        assert_eq!(tall.1, 2 * short.1, "the taller box has twice the cells");
        assert!(
            tall.0 <= 1.4 * short.0,
            "{n} processes: {:.0} B against {:.0} B: the gas traffic grows with the grid",
            tall.0,
            short.0
        );
        // below what a whole-grid tree sum of the deposit alone receives
        let tree = 5.0 * 8.0 * tall.1 as f64 * (n as f64).log2().ceil();
        assert!(tall.0 < 0.6 * tree, "{n} processes: {:.0} B against the whole grid's {tree:.0} B", tall.0);
    }
}

/// The coupled loop over processes with walls along the cut axis (the settling column:
/// walls at y = 0 and the top, 20 x 200 x 20 d on 5 x 50 x 5 cells of 4 d, about 7,600
/// particles with a granular temperature): the split gas's planes end at the walls, the
/// deposit's and the halos' windows do not wrap, and 2 and 3 processes stay within
/// round-off of the serial loop (positions 1e-10 d, the slips 1e-9 of u_t).
#[test]
fn the_coupled_loop_over_processes_with_walls_along_the_cut_axis_matches_the_serial_loop() {
    let text = std::fs::read_to_string("scenes/settling_column.toml").unwrap();
    let set: Vec<String> =
        ["particles.velocity=\"random\"", "particles.temperature=0.01", "output.snapshot_interval=1e9"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let s = scene::from_str(&text, Path::new("scenes/settling_column.toml"), &set).unwrap();
    assert!(!s.domain.periodic[1], "walls along y");
    let (rows, particles, _) = serial_coupled(&s);
    let particles = particles.unwrap();
    let u_t = s.fluid.as_ref().unwrap().terminal_velocity;
    for n in [2, 3] {
        let out = run_ranks(n, |c| {
            let spec = s.coupling.as_ref().unwrap();
            let (sim, _) = foamdem::pipeline::decomposed_coupled::build(&s, spec, c).unwrap();
            let split = sim.fluid.held_planes().is_some();
            (decomposed_coupled(c, &s), split)
        });
        let ((got, all, _), split) = &out[0];
        assert!(*split, "{n} processes split the 50 y-planes");
        let diff = largest_difference(&s, &particles, all.as_ref().unwrap());
        println!("walls along y, {n} processes: positions {diff:.3e} d from the serial run");
        assert!(diff < 1e-10, "{n} processes: positions {diff:.3e} d from the serial run");
        for (step, (a, b)) in rows.iter().zip(got).enumerate() {
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() <= 1e-9 * u_t, "{n} processes, fluid step {step}: slip {a:?} vs {b:?}");
            }
            assert!(a[3].is_nan() && b[3].is_nan(), "walls take momentum: no drift to compare");
        }
    }
}
