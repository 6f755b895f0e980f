//! The `foamdem` command line: parses arguments and calls the library.

use clap::{Parser, Subcommand};
use foamdem::{bench, drag, pipeline, post, scene, study};
use std::path::PathBuf;
use std::process::ExitCode;

/// The scene `foamdem run` uses when none is given.
const DEFAULT_SCENE: &str = include_str!("../scenes/default.toml");
const DEFAULT_SCENE_NAME: &str = "scenes/default.toml (embedded)";

#[derive(Parser)]
#[command(name = "foamdem", version, about = "CFD-DEM simulator for dense gas-particle flows")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene (the embedded default when none is given).
    Run {
        scene: Option<PathBuf>,
        /// Override a scene key, e.g. --set particles.count=1000 (repeatable)
        #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
        set: Vec<String>,
        /// Worker threads (default: all cores)
        #[arg(long)]
        threads: Option<usize>,
        /// No progress bar
        #[arg(long)]
        quiet: bool,
        /// Print the run summary as JSON
        #[arg(long)]
        json: bool,
        /// Gas solver: native or openfoam (sets coupling.fluid_solver)
        #[arg(long, value_parser = ["native", "openfoam"])]
        fluid: Option<String>,
        /// OpenFOAM exchange transport: file or shm (sets coupling.exchange)
        #[arg(long, value_parser = ["file", "shm"])]
        exchange: Option<String>,
        /// Continue the coupled run whose output folder is DIR (from DIR/checkpoint.bin)
        /// (with --set, only output.* and the run length may change)
        #[arg(long, value_name = "DIR", conflicts_with_all = ["scene"])]
        resume: Option<PathBuf>,
    },
    /// Check a scene and print what the run will contain; non-zero exit on a bad scene.
    Check {
        scene: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
        set: Vec<String>,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Run a coupled scene with the native and with the OpenFOAM gas solver from the same
    /// initial state and report both side by side (into OUT/native and OUT/openfoam).
    Compare {
        scene: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
        set: Vec<String>,
        /// OpenFOAM exchange transport
        #[arg(long, value_parser = ["file", "shm"], default_value = "shm")]
        exchange: String,
        /// s between the snapshots whose fields are compared (default: 5 per run)
        #[arg(long)]
        snapshot_interval: Option<f64>,
        /// t* where the window statistics (mean slip and eps variance with block errors)
        /// start (default: half the run)
        #[arg(long)]
        from_tstar: Option<f64>,
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long)]
        quiet: bool,
        #[arg(long)]
        json: bool,
    },
    /// Run a coupled scene over a grid of parameter values and report each run's wall time
    /// and the error of its slip and void-fraction variance against a reference; CSV, JSON
    /// and a plot of error against wall time with the Pareto front.
    Study {
        scene: Option<PathBuf>,
        /// key.path=V1,V2,... (repeatable; list values coarse to fine; all combinations run)
        #[arg(long = "vary", value_name = "KEY.PATH=V1,V2,...", required = true)]
        vary: Vec<String>,
        /// Override a scene key for every run (repeatable)
        #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
        set: Vec<String>,
        /// analytic (homogeneous-suspension force balance), finest (the run with the last
        /// value of every --vary list) or a JSON file of reference values
        #[arg(long, default_value = "finest")]
        reference: String,
        /// the observable that ranks the runs: slip or variance
        #[arg(long, default_value = "slip")]
        observable: String,
        /// study folder (default: the scene's output directory with -study appended)
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long)]
        quiet: bool,
        #[arg(long)]
        json: bool,
    },
    /// Filtered statistics of a run's snapshots: binned filtered slip and drag per filter
    /// size, time-averaged, fitted to the Radl-Sundaresan form; CSV, JSON and PNG/SVG plots.
    Filter {
        /// the run's output folder (with snapshot_*.fdsnap)
        run_dir: PathBuf,
        /// comma-separated filter sizes: cells ("3") or particle diameters ("10d")
        #[arg(long, value_delimiter = ',', default_values_t = vec!["3".to_string(), "5".into(), "8".into(), "16".into()])]
        filters: Vec<String>,
        /// volume-fraction bins on [0, phi_max)
        #[arg(long, default_value_t = 100)]
        bins: usize,
        #[arg(long, default_value_t = 0.64)]
        phi_max: f64,
        /// skip snapshots before this t* (development time)
        #[arg(long, default_value_t = 15.0)]
        from_tstar: f64,
        /// contiguous time blocks for the statistical uncertainty
        #[arg(long, default_value_t = 5)]
        blocks: usize,
        /// bins with fewer samples are marked sparse and not fitted
        #[arg(long, default_value_t = 100)]
        min_samples: u64,
        /// microscopic drag law for the normalisation (default: the run's)
        #[arg(long)]
        law: Option<String>,
        /// output folder (default RUN_DIR/filter)
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long)]
        json: bool,
    },
    /// Time averages of a coupled run's series.csv over t* >= FROM with block standard
    /// errors (default: the slip along gravity over u_t and the void-fraction variance).
    Average {
        /// one or several run folders
        #[arg(required = true)]
        run_dirs: Vec<PathBuf>,
        #[arg(long, default_value_t = 15.0)]
        from_tstar: f64,
        #[arg(long, default_value_t = 10)]
        blocks: usize,
        /// comma-separated series columns
        #[arg(long, value_delimiter = ',', default_values_t = vec!["slip_along_gravity_over_terminal".to_string(), "void_fraction_variance".into()])]
        columns: Vec<String>,
        #[arg(long)]
        json: bool,
        /// write STEM.png and STEM.svg: the first column against t* for every run, with
        /// its window mean
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// The filtered statistics of several runs side by side (their RUN/filter/ tables):
    /// normalised filtered drag and filtered slip against filtered phi in one plot each,
    /// and every bin in STEM.csv.
    FilterCompare {
        /// two or more run folders (each with filter/summary.json and bins_Ncells.csv)
        #[arg(required = true, num_args = 1..)]
        run_dirs: Vec<PathBuf>,
        /// comma-separated filter sizes in cells
        #[arg(long, value_delimiter = ',', default_values_t = vec![3usize, 5])]
        filters: Vec<usize>,
        /// writes STEM.csv, STEM_drag.png/.svg and STEM_slip.png/.svg
        #[arg(long)]
        out: PathBuf,
    },
    /// The filtered statistics of several runs pooled bin by bin (the master curve): their
    /// RUN/filter/summary.json tables summed per bin of filtered phi for each filter width
    /// they share (matched in diameters), fitted to the Radl-Sundaresan form; writes
    /// summary.json (the runs pooled, every bin, the critical phi per filter),
    /// bins_<W>d.csv, fit.csv, fitted_radl_sundaresan.json and drag/slip plots into OUT.
    FilterPool {
        /// two or more run folders of one drag law and particle (each with filter/summary.json)
        #[arg(required = true, num_args = 2..)]
        run_dirs: Vec<PathBuf>,
        /// comma-separated filter widths in particle diameters (default: those all runs have)
        #[arg(long, value_delimiter = ',')]
        widths: Option<Vec<f64>>,
        /// pooled bins with fewer samples are marked sparse and not fitted
        #[arg(long, default_value_t = 100)]
        min_samples: u64,
        /// leave out a run's bin whose normalised drag has a larger standard error
        #[arg(long)]
        max_error: Option<f64>,
        #[arg(long)]
        out: PathBuf,
    },
    /// The seed study's domain-averaged slip against <phi> beside the homogeneous slip, from
    /// docs/data/seed_study/summary.json (scripts/seed-study-publish.sh writes it): OUT.png
    /// and OUT.svg.
    PlotSlips {
        summary: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// A PNG (and SVG) picture of a snapshot: the z-averaged solid fraction and the particles
    /// of a one-cell slab, to see clusters.
    Picture {
        snapshot: PathBuf,
        /// default: the snapshot's name with .png
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Terminal velocity and homogeneous-suspension slip of a drag law.
    Drag {
        #[arg(long, default_value = "beetstra")]
        law: String,
        /// Comma-separated volume fractions
        #[arg(long, value_delimiter = ',', default_values_t = vec![0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5])]
        phi: Vec<f64>,
        /// Use the particles and gas of a scene instead of the reference particle
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Fluid steps of the coupled periodic box (the embedded default scene scaled to the cells).
    Coupled {
        /// NXxNYxNZ cells of 3.33 d (the box size); the particle count follows from --phi
        #[arg(long, default_value = "16x64x16", value_parser = parse_cells)]
        cells: [usize; 3],
        /// <phi> of the scaled default scene
        #[arg(long, default_value_t = 0.05)]
        phi: f64,
        /// scene overrides, e.g. coupling.drag_update_interval=10
        #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
        set: Vec<String>,
        /// start from the checkpoint of a run folder (a developed state) instead of the
        /// scaled default scene; --cells and --phi are then the run's
        #[arg(long, value_name = "DIR", conflicts_with_all = ["cells", "phi"])]
        from: Option<PathBuf>,
        #[arg(long, default_value_t = 3)]
        steps: usize,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long)]
        json: bool,
    },
    /// Round trip of one coupling step through the OpenFOAM exchange, with an echo peer.
    Exchange {
        /// cell count, or NXxNYxNZ
        #[arg(long, default_value = "16x64x16", value_parser = parse_cell_count)]
        cells: usize,
        #[arg(long, value_parser = ["file", "shm"], default_value = "shm")]
        transport: String,
        #[arg(long, default_value_t = 1000)]
        round_trips: usize,
        #[arg(long)]
        json: bool,
    },
    /// (internal) random particle positions for scripts/bench-dpmfoam.sh
    #[command(hide = true)]
    DpmfoamPositions {
        #[arg(long, default_value_t = 48_668)]
        particles: usize,
        #[arg(long, default_value = "16x64x16", value_parser = parse_cells)]
        cells: [usize; 3],
        #[arg(long)]
        out: PathBuf,
    },
    /// (internal) the echo peer of `bench exchange`
    #[command(hide = true)]
    ExchangePeer {
        #[arg(long)]
        transport: String,
        #[arg(long)]
        cells: usize,
        #[arg(long)]
        address: PathBuf,
    },
    /// Filtered statistics of one synthetic snapshot (random particles and fields).
    Filter {
        #[arg(long, default_value_t = 1_000_000)]
        particles: usize,
        /// NXxNYxNZ, cells 3.33 d wide
        #[arg(long, default_value = "64x256x64", value_parser = parse_cells)]
        cells: [usize; 3],
        /// how many of the sizes 3, 5, 8, 16, 24, 32 cells
        #[arg(long, default_value_t = 4)]
        filters: usize,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// The native gas solver on a periodic box with the reference PIMPLE settings.
    Fluid {
        /// NXxNYxNZ, cells 250 um wide
        #[arg(long, default_value = "16x64x16", value_parser = parse_cells)]
        cells: [usize; 3],
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long)]
        json: bool,
    },
    /// Particle-to-grid deposition of eps, K, S and interpolation of u, grad p back.
    Mapping {
        #[arg(long, default_value_t = 1_000_000)]
        particles: usize,
        /// NXxNYxNZ, cells 3.33 d wide
        #[arg(long, default_value = "16x64x16", value_parser = parse_cells)]
        cells: [usize; 3],
        #[arg(long, default_value = "quartic")]
        kernel: String,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// timed repetitions; the fastest is reported
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// DEM on a fully periodic box of the reference particles (see docs/benchmarks.md).
    Dem {
        #[arg(long, default_value_t = 50_653)]
        particles: usize,
        #[arg(long, default_value_t = 0.1)]
        phi: f64,
        #[arg(long, default_value_t = 1000)]
        steps: u64,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Verlet skin in particle diameters
        #[arg(long, default_value_t = 0.1)]
        skin: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        json: bool,
        /// Write the initial state as a LIGGGHTS data file and exit (for scripts/bench-liggghts.sh)
        #[arg(long, value_name = "FILE")]
        write_liggghts_data: Option<PathBuf>,
    },
}

/// Why a command failed, and so its exit code (docs/reliability.md): bad input found
/// before any work (2), a failure during the work (1), a run a signal stopped (128 + the
/// signal: 130 for SIGINT, 143 for SIGTERM).
enum Failure {
    Input(String),
    Run(String),
    Interrupted(pipeline::Interrupted),
    /// a failure rank 0 of a decomposed run has reported; every process exits with its
    /// code and prints nothing more
    #[cfg_attr(not(feature = "mpi"), allow(dead_code))]
    ReportedByRoot(u8),
}

type Outcome = Result<(), Failure>;

impl Failure {
    fn exit_code(&self) -> u8 {
        match self {
            Failure::Input(_) => 2,
            Failure::Run(_) => 1,
            Failure::Interrupted(i) => i.exit_code(),
            Failure::ReportedByRoot(code) => *code,
        }
    }

    /// A failure of the work itself, unless it is a stop or bad input found on the way.
    fn of_run(e: anyhow::Error) -> Self {
        if let Some(i) = e.downcast_ref::<pipeline::Interrupted>() {
            return Failure::Interrupted(i.clone());
        }
        if let Some(s) = e.downcast_ref::<scene::SceneError>() {
            return Failure::Input(s.to_string());
        }
        if let Some(b) = e.downcast_ref::<foamdem::io::lock::Busy>() {
            return Failure::Input(b.to_string());
        }
        Failure::Run(format!("{e:#}"))
    }

    fn input(e: impl std::fmt::Display) -> Self {
        Failure::Input(e.to_string())
    }
}

impl From<scene::SceneError> for Failure {
    fn from(e: scene::SceneError) -> Self {
        Failure::Input(e.to_string())
    }
}

/// A result as pretty JSON or as its text.
fn emit<T: serde::Serialize + std::fmt::Display>(value: &T, json: bool) {
    if json {
        println!("{}", serde_json::to_string_pretty(value).expect("results serialise"));
    } else {
        println!("{value}");
    }
}

/// A benchmark's result as pretty JSON or as its debug text.
fn emit_debug<T: serde::Serialize + std::fmt::Debug>(value: &T, json: bool) {
    if json {
        println!("{}", serde_json::to_string_pretty(value).expect("results serialise"));
    } else {
        println!("{value:#?}");
    }
}

/// `--threads N`: the size of rayon's global pool (default: all cores).
fn set_threads(threads: Option<usize>) -> Outcome {
    if let Some(t) = threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .map_err(|e| Failure::Input(format!("--threads {t}: {e}")))?;
    }
    Ok(())
}

fn parse_cells(s: &str) -> Result<[usize; 3], String> {
    let v: Vec<usize> =
        s.split('x').map(|p| p.trim().parse::<usize>()).collect::<Result<_, _>>().map_err(|e| format!("{s:?}: {e}"))?;
    match v[..] {
        [a, b, c] if a > 0 && b > 0 && c > 0 => Ok([a, b, c]),
        _ => Err(format!("{s:?}: expected NXxNYxNZ with positive counts, e.g. 16x64x16")),
    }
}

fn parse_cell_count(s: &str) -> Result<usize, String> {
    if s.contains('x') {
        parse_cells(s).map(|c| c.iter().product())
    } else {
        s.trim()
            .parse::<usize>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| format!("{s:?}: a positive cell count or NXxNYxNZ"))
    }
}

fn load_scene(path: &Option<PathBuf>, set: &[String]) -> Result<scene::Scene, scene::SceneError> {
    match path {
        Some(p) => scene::load(p, set),
        None => scene::from_str(DEFAULT_SCENE, std::path::Path::new(DEFAULT_SCENE_NAME), set),
    }
}

/// The number of processes mpirun started this one among (OpenMPI, or MPICH's PMI); 1
/// when started alone.
fn launched_processes() -> usize {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"].iter().find_map(|k| std::env::var(k).ok()?.parse().ok()).unwrap_or(1)
}

/// Whether mpirun started this process (even alone: `mpirun -np 1 foamdem bench fluid`
/// measures the step as a run over processes takes it).
fn under_mpirun() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"].iter().any(|k| std::env::var(k).is_ok())
}

/// `mpirun -np N foamdem run SCENE`: the scene over N processes (docs/parallel.md).
#[cfg(feature = "mpi")]
fn run_decomposed(a: RunArgs) -> Outcome {
    use foamdem::parallel::{mpi as mpi_run, Communicator};
    let (_universe, comm) = mpi_run::initialize().ok_or_else(|| Failure::Run("MPI is already initialised".into()))?;
    let (rank, size) = (comm.rank(), comm.size());
    // a process that panics takes the others down at once, naming itself, instead of
    // leaving them waiting for its messages
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        eprintln!("foamdem: process {rank} of {size} failed; stopping all processes");
        default_hook(info);
        mpi_run::abort_all(101);
    }));
    // every process checks the same input and they agree on the outcome before any of
    // them leaves, so that rank 0 alone says what is wrong and every process exits alike
    let prepared = (|| -> Result<(scene::Scene, Option<ResumeOverProcesses>), Failure> {
        set_threads(a.threads)?;
        let (s, resume) = match &a.resume {
            Some(dir) if pipeline::decomposed_coupled::is_checkpoint(&dir.join("checkpoint.bin")) => {
                let (s, c) =
                    pipeline::decomposed_coupled::load_resume(dir, &a.set, rank, size).map_err(Failure::input)?;
                (s, Some(ResumeOverProcesses::Coupled(Box::new(c))))
            }
            Some(dir) => {
                let (s, c) = pipeline::decomposed::load_resume(dir, &a.set, rank, size).map_err(Failure::input)?;
                (s, Some(ResumeOverProcesses::Dry(Box::new(c))))
            }
            None => (load_scene(&a.scene, &a.set)?, None),
        };
        s.check_output_directory()?;
        Ok((s, resume))
    })();
    let code = prepared.as_ref().err().map_or(0, Failure::exit_code);
    let worst = comm.max(&[code as f64])[0] as u8;
    if worst != 0 {
        if rank == 0 {
            match &prepared {
                Err(Failure::Input(m) | Failure::Run(m)) => eprintln!("error: {m}"),
                _ => eprintln!("error: another process could not read the scene or write its output directory"),
            }
        }
        comm.max(&[0.0]); // rank 0 has said it before anyone leaves
        return Err(Failure::ReportedByRoot(worst));
    }
    let (s, resume) = prepared.unwrap_or_else(|_| unreachable!("every process prepared its scene"));
    let interrupt = interrupt_flag()?;
    if rank == 0 && !a.json {
        print!("{}", s.summary());
    }
    // from here on the processes wait for each other: one that fails stops them all
    let outcome = match resume {
        _ if s.coupling.is_some() => {
            let resume = match resume {
                Some(ResumeOverProcesses::Coupled(c)) => Some(*c),
                _ => None,
            };
            pipeline::decomposed_coupled::run(&s, &comm, resume, Some(&interrupt))
                .map(|r| r.map(|summary| emit(&summary, a.json)))
        }
        Some(ResumeOverProcesses::Dry(c)) => pipeline::decomposed::run_dry(&s, &comm, Some(*c), Some(&interrupt))
            .map(|r| r.map(|summary| emit(&summary, a.json))),
        _ => pipeline::decomposed::run_dry(&s, &comm, None, Some(&interrupt))
            .map(|r| r.map(|summary| emit(&summary, a.json))),
    };
    match outcome {
        Ok(_) => {}
        // a stop every process agreed on: rank 0 says how to go on
        Err(e) if e.is::<pipeline::Interrupted>() => {
            let f = Failure::of_run(e);
            return Err(if rank == 0 { f } else { Failure::ReportedByRoot(f.exit_code()) });
        }
        Err(e) => {
            let f = Failure::of_run(e);
            if let Failure::Input(m) | Failure::Run(m) = &f {
                eprintln!("error: process {rank} of {size}: {m}");
            }
            comm.abort(f.exit_code() as i32);
        }
    }
    Ok(())
}

/// `mpirun -np N foamdem bench fluid`: the native gas with its step split over
/// the N processes; rank 0 reports (its own timing).
#[cfg(feature = "mpi")]
fn bench_fluid_over_processes(cells: [usize; 3], steps: usize, threads: usize, json: bool) -> Outcome {
    use foamdem::parallel::{mpi as mpi_run, Communicator};
    let (_universe, comm) = mpi_run::initialize().ok_or_else(|| Failure::Run("MPI is already initialised".into()))?;
    if threads > 1 && !comm.threads_may_call() {
        return Err(Failure::Run("this MPI does not provide MPI_THREAD_SERIALIZED: use --threads 1".into()));
    }
    set_threads(Some(threads))?;
    let r = bench::fluid::run_spread(cells, steps, Some(&comm));
    if comm.rank() == 0 {
        emit_debug(&r, json);
    }
    Ok(())
}

#[cfg(not(feature = "mpi"))]
fn bench_fluid_over_processes(_: [usize; 3], _: usize, _: usize, _: bool) -> Outcome {
    Err(without_mpi())
}

/// The checkpoint a run over processes resumes from.
#[cfg(feature = "mpi")]
enum ResumeOverProcesses {
    Dry(Box<pipeline::decomposed::DecomposedCheckpoint>),
    Coupled(Box<pipeline::decomposed_coupled::CoupledProcessesCheckpoint>),
}

#[cfg(not(feature = "mpi"))]
fn run_decomposed(_: RunArgs) -> Outcome {
    Err(without_mpi())
}

#[cfg(not(feature = "mpi"))]
fn without_mpi() -> Failure {
    Failure::Input(format!(
        "started as one of {} processes (mpirun), but this foamdem was built without MPI: build it with \
         `cargo build --release --features mpi` (docs/parallel.md)",
        launched_processes()
    ))
}

/// SIGINT, SIGTERM and SIGUSR1 ask a run to stop at the end of its fluid step with a
/// checkpoint; a second SIGINT or SIGTERM ends the process at once. (mpirun forwards
/// SIGUSR1 to every process of a run and lets it finish; on SIGTERM it sends SIGKILL soon
/// after, unless `--mca odls_base_sigkill_timeout` gives the processes longer.)
fn interrupt_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicUsize>, Failure> {
    use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let fail = |e: std::io::Error| Failure::Run(format!("cannot install the signal handlers: {e}"));
    for sig in [SIGINT, SIGTERM] {
        let seen = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, seen.clone()).map_err(fail)?;
        signal_hook::flag::register(sig, seen).map_err(fail)?;
        signal_hook::flag::register_usize(sig, flag.clone(), sig as usize).map_err(fail)?;
    }
    signal_hook::flag::register_usize(SIGUSR1, flag.clone(), SIGUSR1 as usize).map_err(fail)?;
    Ok(flag)
}

fn check(scene: &Option<PathBuf>, set: &[String]) -> Outcome {
    let s = load_scene(scene, set)?;
    s.check_output_directory()?;
    print!("{}", s.summary());
    if let Some(scene::FluidChoice::OpenFoam { processes, .. }) = s.coupling.as_ref().map(|c| &c.fluid_solver) {
        let tools = (*processes > 1).then(|| foamdem::fluid::openfoam::missing_parallel_tools(*processes)).flatten();
        match (foamdem::fluid::openfoam::find_installation(), tools) {
            (Err(e), _) => println!("openfoam     NOT READY: {e}"),
            (Ok(_), Some(why)) => println!("openfoam     NOT READY: {why}"),
            (Ok(i), None) if *processes > 1 => {
                println!("openfoam     solver {} on {processes} processors (decomposePar, mpirun)", i.solver.display())
            }
            (Ok(i), None) => println!("openfoam     solver {}", i.solver.display()),
        }
    }
    println!("ok");
    Ok(())
}

struct RunArgs {
    scene: Option<PathBuf>,
    set: Vec<String>,
    threads: Option<usize>,
    quiet: bool,
    json: bool,
    fluid: Option<String>,
    exchange: Option<String>,
    resume: Option<PathBuf>,
}

fn run(mut a: RunArgs) -> Outcome {
    if let Some(f) = a.fluid.take() {
        a.set.push(format!("coupling.fluid_solver=\"{f}\""));
    }
    if let Some(x) = a.exchange.take() {
        a.set.push(format!("coupling.exchange=\"{x}\""));
    }
    if launched_processes() > 1 {
        return run_decomposed(a);
    }
    let set = a.set;
    set_threads(a.threads)?;
    let options = pipeline::RunOptions {
        progress: !a.quiet && !a.json,
        interrupt: Some(interrupt_flag()?),
        ..Default::default()
    };
    let report = match a.resume {
        Some(dir) => {
            let plan = pipeline::ResumePlan::load(&dir, &set).map_err(Failure::input)?;
            plan.scene.check_output_directory()?;
            plan.run(&options).map_err(Failure::of_run)?
        }
        None => {
            let s = load_scene(&a.scene, &set)?;
            s.check_output_directory()?;
            if !a.json {
                print!("{}", s.summary());
            }
            pipeline::run_with(&s, &options).map_err(Failure::of_run)?
        }
    };
    emit(&report, a.json);
    Ok(())
}

fn bench_command(which: BenchCommand) -> Outcome {
    match which {
        BenchCommand::Coupled { cells, phi, set, from, steps, threads, json } => {
            let r = match from {
                Some(dir) => bench::coupled::run_from(&dir, &set, steps, threads).map_err(Failure::of_run)?,
                None => {
                    let input = bench::coupled::CoupledBenchInput { cells, phi, overrides: &set };
                    bench::coupled::run(DEFAULT_SCENE, &input, steps, threads).map_err(Failure::of_run)?
                }
            };
            emit_debug(&r, json);
        }
        BenchCommand::Exchange { cells, transport, round_trips, json } => {
            let t = foamdem::fluid::openfoam::exchange::Transport::parse(&transport).expect("clap checked it");
            emit_debug(&bench::exchange::run(cells, t, round_trips).map_err(Failure::input)?, json);
        }
        BenchCommand::DpmfoamPositions { particles, cells, out } => {
            let text = bench::coupled::openfoam_positions(particles, cells).map_err(Failure::input)?;
            foamdem::io::atomic::write(&out, text.as_bytes()).map_err(|e| Failure::Run(e.to_string()))?;
        }
        BenchCommand::ExchangePeer { transport, cells, address } => {
            let t = foamdem::fluid::openfoam::exchange::Transport::parse(&transport).expect("clap checked it");
            bench::exchange::peer(t, &address, cells).map_err(|e| Failure::Run(format!("exchange peer: {e}")))?;
        }
        BenchCommand::Filter { particles, cells, filters, threads, repeats, json } => {
            emit_debug(&bench::filter::run(particles, cells, filters, threads, repeats).map_err(Failure::input)?, json);
        }
        BenchCommand::Fluid { cells, steps, threads, json } if under_mpirun() => {
            bench_fluid_over_processes(cells, steps, threads, json)?
        }
        BenchCommand::Fluid { cells, steps, threads, json } => {
            emit_debug(&bench::fluid::run(cells, steps, threads), json)
        }
        BenchCommand::Mapping { particles, cells, kernel, threads, repeats, json } => {
            let cfg = bench::mapping::MappingBenchConfig { particles, cells, kernel, threads, repeats };
            emit_debug(&bench::mapping::run(&cfg).map_err(Failure::input)?, json);
        }
        BenchCommand::Dem { particles, phi, steps, threads, skin, seed, json, write_liggghts_data } => {
            let cfg = bench::dem::DemBenchConfig { particles, phi, steps, threads, skin, seed };
            match write_liggghts_data {
                Some(path) => foamdem::io::atomic::write(&path, bench::dem::liggghts_data(&cfg).as_bytes())
                    .map_err(|e| Failure::Run(e.to_string()))?,
                None => emit_debug(&bench::dem::run(&cfg), json),
            }
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn compare(
    scene: &Option<PathBuf>,
    mut set: Vec<String>,
    exchange: String,
    snapshot_interval: Option<f64>,
    from_tstar: Option<f64>,
    threads: Option<usize>,
    quiet: bool,
    json: bool,
) -> Outcome {
    set_threads(threads)?;
    set.push("coupling.fluid_solver=\"openfoam\"".into());
    set.push(format!("coupling.exchange=\"{exchange}\""));
    let s = load_scene(scene, &set)?;
    s.check_output_directory()?;
    let interval = snapshot_interval.unwrap_or(s.steps as f64 * s.dem_step / 5.0);
    let r = pipeline::compare::compare(&s, interval, from_tstar, !quiet && !json).map_err(Failure::of_run)?;
    emit(&r, json);
    Ok(())
}

struct StudyArgs {
    scene: Option<PathBuf>,
    vary: Vec<String>,
    set: Vec<String>,
    reference: String,
    observable: String,
    out: Option<PathBuf>,
    threads: Option<usize>,
    quiet: bool,
    json: bool,
}

fn study_command(a: StudyArgs) -> Outcome {
    set_threads(a.threads)?;
    let variations = a.vary.iter().map(|v| study::Variation::parse(v)).collect::<Result<Vec<_>, String>>();
    let observable = study::Observable::parse(&a.observable);
    let (text, path) = match &a.scene {
        Some(p) => {
            (std::fs::read_to_string(p).map_err(|e| Failure::Input(format!("{}: {e}", p.display())))?, p.clone())
        }
        None => (DEFAULT_SCENE.to_string(), PathBuf::from(DEFAULT_SCENE_NAME)),
    };
    let plan = study::plan(
        &text,
        &path,
        &a.set,
        variations.map_err(Failure::Input)?,
        study::Reference::parse(&a.reference),
        observable.map_err(Failure::Input)?,
        a.out,
    )
    .map_err(|e| Failure::Input(format!("{e:#}")))?;
    if !a.json {
        println!("study of {}: {} runs into {}", plan.scene_name, plan.runs.len(), plan.out.display());
    }
    let total = plan.runs.len();
    let json = a.json;
    let result = study::run(&plan, !a.quiet && !json, |r, reused| {
        if !json {
            println!(
                "  run {}/{total} ({}){}: {:.1} s, slip {:.4} +- {:.4} u_t",
                r.index + 1,
                study::describe(&r.settings),
                if reused { " (from an earlier attempt)" } else { "" },
                r.wall_seconds,
                r.slip,
                r.slip_standard_error
            );
        }
    })
    .map_err(Failure::of_run)?;
    emit(&result, json);
    Ok(())
}

fn filter_command(
    run_dir: &std::path::Path,
    settings: &post::FilterSettings,
    out: Option<&std::path::Path>,
    json: bool,
) -> Outcome {
    let (r, files) = post::filter_run(run_dir, settings, out).map_err(Failure::Run)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r).expect("results serialise"));
    } else {
        print!("{}", post::report::text(&r));
        for f in files {
            println!("wrote        {}", f.display());
        }
    }
    Ok(())
}

fn average(
    run_dirs: &[PathBuf],
    from_tstar: f64,
    blocks: usize,
    columns: &[String],
    json: bool,
    plot: Option<PathBuf>,
) -> Outcome {
    let cols: Vec<&str> = columns.iter().map(String::as_str).collect();
    let all = run_dirs
        .iter()
        .map(|dir| post::series::window_average(dir, &cols, from_tstar, blocks))
        .collect::<Result<Vec<_>, _>>()
        .map_err(Failure::input)?;
    if json {
        let out: Vec<_> = run_dirs
            .iter()
            .zip(&all)
            .map(|(d, a)| serde_json::json!({ "run": d.display().to_string(), "averages": a }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&out).expect("results serialise"));
    } else {
        for (dir, a) in run_dirs.iter().zip(&all) {
            let run = if run_dirs.len() > 1 { format!("{}: ", dir.display()) } else { String::new() };
            for w in a {
                println!(
                    "{run}{}: {:.6e} +- {:.2e} over t* {:.2}..{:.2} ({} rows, {} blocks)",
                    w.column, w.mean, w.standard_error, w.from_tstar, w.to_tstar, w.rows, w.blocks
                );
            }
        }
    }
    if let Some(stem) = plot {
        let runs: Vec<_> = run_dirs.iter().map(PathBuf::as_path).zip(all.iter().map(|a| &a[0])).collect();
        post::series::plot_runs(&runs, &stem).map_err(Failure::input)?;
        if !json {
            println!("wrote {}.png and .svg", stem.display());
        }
    }
    Ok(())
}

fn picture(snapshot: &std::path::Path, out: Option<PathBuf>) -> Outcome {
    let s = foamdem::io::snapshot::Snapshot::read(snapshot).map_err(Failure::input)?;
    let out = out.unwrap_or_else(|| snapshot.with_extension("png"));
    let g = (s.gravity[0].powi(2) + s.gravity[1].powi(2) + s.gravity[2].powi(2)).sqrt();
    let title =
        format!("t = {:.4} s, t* = {:.2}, {} particles", s.time, s.time * g / s.terminal_velocity, s.position.len());
    post::plot::snapshot_picture(&s, &out, &title).map_err(Failure::Run)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn drag_table(law: &str, phi: &[f64], scene: &Option<PathBuf>, json: bool) -> Outcome {
    let l = drag::law_by_name(law).ok_or_else(|| {
        Failure::Input(format!("--law {law:?}: unknown drag law; one of {}", drag::law_names().join(", ")))
    })?;
    let (d, rho_p, fluid, g) = match scene {
        None => (75e-6, 1500.0, drag::Fluid { density: 1.3, viscosity: 1.8e-5 }, 9.81),
        Some(p) => {
            let s = scene::load(p, &[])?;
            let f =
                s.fluid.as_ref().ok_or_else(|| Failure::Input(format!("{}: the scene has no [fluid]", p.display())))?;
            (s.particles.mean_diameter, s.particles.density, f.fluid, s.gravity.norm())
        }
    };
    if let Some(bad) = phi.iter().find(|p| !(0.0..0.74).contains(*p)) {
        return Err(Failure::Input(format!("--phi {bad}: volume fractions must be in [0, 0.74)")));
    }
    let t = drag::suspension_table(l.as_ref(), phi, d, rho_p, &fluid, g).map_err(|e| Failure::Run(e.to_string()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&t).expect("results serialise"));
    } else {
        print!("{t}");
    }
    Ok(())
}

fn main() -> ExitCode {
    // a closed pipe (`foamdem check | head`) ends the process quietly, as it does other
    // Unix tools, instead of a panic in println!
    // SAFETY: restoring the default disposition of one signal before any thread starts
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Check { scene, set } => check(&scene, &set),
        Command::Run { scene, set, threads, quiet, json, fluid, exchange, resume } => {
            run(RunArgs { scene, set, threads, quiet, json, fluid, exchange, resume })
        }
        Command::Bench { which } => bench_command(which),
        Command::Compare { scene, set, exchange, snapshot_interval, from_tstar, threads, quiet, json } => {
            compare(&scene, set, exchange, snapshot_interval, from_tstar, threads, quiet, json)
        }
        Command::Study { scene, vary, set, reference, observable, out, threads, quiet, json } => {
            study_command(StudyArgs { scene, vary, set, reference, observable, out, threads, quiet, json })
        }
        Command::Filter {
            run_dir,
            filters,
            bins,
            phi_max,
            from_tstar,
            blocks,
            min_samples,
            law,
            out,
            threads,
            json,
        } => set_threads(threads).and_then(|()| {
            let filters = filters
                .iter()
                .map(|f| post::FilterSize::parse(f))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| Failure::Input(format!("--filters: {e}")))?;
            let settings = post::FilterSettings {
                filters,
                bins,
                phi_max,
                from_tstar,
                blocks,
                min_samples,
                law,
                brute_force: false,
            };
            filter_command(&run_dir, &settings, out.as_deref(), json)
        }),
        Command::Average { run_dirs, from_tstar, blocks, columns, json, plot } => {
            average(&run_dirs, from_tstar, blocks, &columns, json, plot)
        }
        Command::FilterCompare { run_dirs, filters, out } => post::compare::write(&run_dirs, &filters, &out)
            .map(|files| {
                for f in files {
                    println!("wrote {}", f.display());
                }
            })
            .map_err(Failure::Input),
        Command::PlotSlips { summary, out } => post::slips::plot_slips(&summary, &out)
            .map(|n| println!("{n} runs: wrote {} and .svg", out.with_extension("png").display()))
            .map_err(Failure::Input),
        Command::FilterPool { run_dirs, widths, min_samples, max_error, out } => {
            post::pool::pool(&run_dirs, widths.as_deref(), min_samples, max_error)
                .and_then(|r| post::pool::write(&r, &out).map(|files| (r, files)))
                .map(|(r, files)| {
                    for f in &r.filters {
                        let crit = f.critical_phi.map_or("not within the data".to_string(), |p| format!("{p:.4}"));
                        println!(
                            "{:.1} d: the normalised drag rises through 1 at filtered phi {crit}",
                            f.width_diameters
                        );
                    }
                    for f in files {
                        println!("wrote {}", f.display());
                    }
                })
                .map_err(Failure::Input)
        }
        Command::Picture { snapshot, out } => picture(&snapshot, out),
        Command::Drag { law, phi, scene, json } => drag_table(&law, &phi, &scene, json),
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            // one write each: under mpirun, a message written piece by piece interleaves
            // with mpirun's own notice of the exit
            let said = match &f {
                Failure::Input(m) | Failure::Run(m) => format!("error: {m}\n"),
                Failure::Interrupted(i) => format!("foamdem: {i}\n"),
                Failure::ReportedByRoot(_) => String::new(),
            };
            let _ = std::io::Write::write_all(&mut std::io::stderr().lock(), said.as_bytes());
            ExitCode::from(f.exit_code())
        }
    }
}
