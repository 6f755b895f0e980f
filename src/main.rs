//! The `foamdem` command line: parses arguments and calls the library.

use clap::{Parser, Subcommand};
use foamdem::{bench, coupling, drag, post, scene, study};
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

/// Print a run's summary (text or JSON), or its error.
/// A result as pretty JSON or as its text; an error on stderr with a failure exit.
fn report<T: serde::Serialize + std::fmt::Display>(result: anyhow::Result<T>, json: bool) -> ExitCode {
    match result {
        Ok(summary) if json => {
            println!("{}", serde_json::to_string_pretty(&summary).unwrap());
            ExitCode::SUCCESS
        }
        Ok(summary) => {
            println!("{summary}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `--threads N`: the size of rayon's global pool (default: all cores).
fn set_threads(threads: Option<usize>) -> Result<(), ExitCode> {
    if let Some(t) = threads {
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(t).build_global() {
            eprintln!("error: --threads {t}: {e}");
            return Err(ExitCode::from(2));
        }
    }
    Ok(())
}

/// Print a benchmark's result (JSON or debug text), or its error with exit code 2.
fn print_result<T: serde::Serialize + std::fmt::Debug>(r: Result<T, String>, json: bool) -> ExitCode {
    match r {
        Ok(r) if json => println!("{}", serde_json::to_string_pretty(&r).unwrap()),
        Ok(r) => println!("{r:#?}"),
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    }
    ExitCode::SUCCESS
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Check { scene, set } => match load_scene(&scene, &set) {
            Ok(s) => {
                print!("{}", s.summary());
                println!("ok");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Command::Run { scene, mut set, threads, quiet, json, fluid, exchange, resume } => {
            if let Some(f) = fluid {
                set.push(format!("coupling.fluid_solver=\"{f}\""));
            }
            if let Some(x) = exchange {
                set.push(format!("coupling.exchange=\"{x}\""));
            }
            if let Err(code) = set_threads(threads) {
                return code;
            }
            if let Some(dir) = resume {
                return report(coupling::resume(&dir, &set, !quiet && !json), json);
            }
            let s = match load_scene(&scene, &set) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            if !json {
                print!("{}", s.summary());
            }
            report(coupling::run(&s, !quiet && !json), json)
        }
        Command::Bench { which } => match which {
            BenchCommand::Coupled { cells, phi, set, steps, threads, json } => {
                let input = bench::coupled::CoupledBenchInput { cells, phi, overrides: &set };
                match bench::coupled::run(DEFAULT_SCENE, &input, steps, threads) {
                    Ok(r) if json => {
                        println!("{}", serde_json::to_string_pretty(&r).unwrap());
                        ExitCode::SUCCESS
                    }
                    Ok(r) => {
                        println!("{r:#?}");
                        ExitCode::SUCCESS
                    }
                    Err(e) => {
                        eprintln!("error: {e:#}");
                        ExitCode::FAILURE
                    }
                }
            }
            BenchCommand::Exchange { cells, transport, round_trips, json } => {
                let t = foamdem::fluid::openfoam::exchange::Transport::parse(&transport).unwrap();
                print_result(bench::exchange::run(cells, t, round_trips), json)
            }
            BenchCommand::DpmfoamPositions { particles, cells, out } => {
                match bench::coupled::openfoam_positions(particles, cells)
                    .and_then(|t| foamdem::io::atomic::write(&out, t.as_bytes()).map_err(|e| e.to_string()))
                {
                    Ok(()) => ExitCode::SUCCESS,
                    Err(e) => {
                        eprintln!("error: {e}");
                        ExitCode::FAILURE
                    }
                }
            }
            BenchCommand::ExchangePeer { transport, cells, address } => {
                let t = foamdem::fluid::openfoam::exchange::Transport::parse(&transport).unwrap();
                match bench::exchange::peer(t, &address, cells) {
                    Ok(()) => ExitCode::SUCCESS,
                    Err(e) => {
                        eprintln!("error: exchange peer: {e}");
                        ExitCode::FAILURE
                    }
                }
            }
            BenchCommand::Filter { particles, cells, filters, threads, repeats, json } => {
                print_result(bench::filter::run(particles, cells, filters, threads, repeats), json)
            }
            BenchCommand::Fluid { cells, steps, threads, json } => {
                let r = bench::fluid::run(cells, steps, threads);
                if json {
                    println!("{}", serde_json::to_string_pretty(&r).unwrap());
                } else {
                    println!("{r:#?}");
                }
                ExitCode::SUCCESS
            }
            BenchCommand::Mapping { particles, cells, kernel, threads, repeats, json } => print_result(
                bench::mapping::run(&bench::mapping::MappingBenchConfig { particles, cells, kernel, threads, repeats }),
                json,
            ),
            BenchCommand::Dem { particles, phi, steps, threads, skin, seed, json, write_liggghts_data } => {
                let cfg = bench::dem::DemBenchConfig { particles, phi, steps, threads, skin, seed };
                if let Some(path) = write_liggghts_data {
                    return match foamdem::io::atomic::write(&path, bench::dem::liggghts_data(&cfg).as_bytes()) {
                        Ok(()) => ExitCode::SUCCESS,
                        Err(e) => {
                            eprintln!("error: {}: {e}", path.display());
                            ExitCode::FAILURE
                        }
                    };
                }
                let r = bench::dem::run(&cfg);
                if json {
                    println!("{}", serde_json::to_string_pretty(&r).unwrap());
                } else {
                    println!("{r:#?}");
                }
                ExitCode::SUCCESS
            }
        },
        Command::Compare { scene, mut set, exchange, snapshot_interval, from_tstar, threads, quiet, json } => {
            if let Err(code) = set_threads(threads) {
                return code;
            }
            set.push("coupling.fluid_solver=\"openfoam\"".into());
            set.push(format!("coupling.exchange=\"{exchange}\""));
            let s = match load_scene(&scene, &set) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let interval = snapshot_interval.unwrap_or(s.steps as f64 * s.dem_step / 5.0);
            report(coupling::compare::compare(&s, interval, from_tstar, !quiet && !json), json)
        }
        Command::Study { scene, vary, set, reference, observable, out, threads, quiet, json } => {
            if let Err(code) = set_threads(threads) {
                return code;
            }
            let variations: Result<Vec<_>, String> = vary.iter().map(|v| study::Variation::parse(v)).collect();
            let plan = variations
                .and_then(|v| Ok((v, study::Observable::parse(&observable)?)))
                .map_err(anyhow::Error::msg)
                .and_then(|(variations, observable)| {
                    let (text, path) = match &scene {
                        Some(p) => (
                            std::fs::read_to_string(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
                            p.clone(),
                        ),
                        None => (DEFAULT_SCENE.to_string(), PathBuf::from(DEFAULT_SCENE_NAME)),
                    };
                    study::plan(&text, &path, &set, variations, study::Reference::parse(&reference), observable, out)
                });
            let plan = match plan {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    return ExitCode::from(2);
                }
            };
            if !json {
                println!("study of {}: {} runs into {}", plan.scene_name, plan.runs.len(), plan.out.display());
            }
            let total = plan.runs.len();
            let result = study::run(&plan, !quiet && !json, |r, reused| {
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
            });
            report(result, json)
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
        } => {
            if let Err(code) = set_threads(threads) {
                return code;
            }
            let filters = match filters.iter().map(|f| post::FilterSize::parse(f)).collect::<Result<Vec<_>, _>>() {
                Ok(f) => f,
                Err(e) => {
                    eprintln!("error: --filters: {e}");
                    return ExitCode::from(2);
                }
            };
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
            match post::filter_run(&run_dir, &settings, out.as_deref()) {
                Ok((r, files)) => {
                    if json {
                        println!("{}", serde_json::to_string_pretty(&r).unwrap());
                    } else {
                        print!("{}", post::report::text(&r));
                        for f in files {
                            println!("wrote        {}", f.display());
                        }
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Average { run_dirs, from_tstar, blocks, columns, json, plot } => {
            let cols: Vec<&str> = columns.iter().map(String::as_str).collect();
            let mut all = Vec::new();
            for dir in &run_dirs {
                match post::series::window_average(dir, &cols, from_tstar, blocks) {
                    Ok(a) => all.push(a),
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                }
            }
            if json {
                let out: Vec<_> = run_dirs
                    .iter()
                    .zip(&all)
                    .map(|(d, a)| serde_json::json!({ "run": d.display().to_string(), "averages": a }))
                    .collect();
                println!("{}", serde_json::to_string_pretty(&out).unwrap());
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
                if let Err(e) = post::series::plot_runs(&runs, &stem) {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
                if !json {
                    println!("wrote {}.png and .svg", stem.display());
                }
            }
            ExitCode::SUCCESS
        }
        Command::Picture { snapshot, out } => {
            let s = match foamdem::io::snapshot::Snapshot::read(&snapshot) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let out = out.unwrap_or_else(|| snapshot.with_extension("png"));
            let g = (s.gravity[0].powi(2) + s.gravity[1].powi(2) + s.gravity[2].powi(2)).sqrt();
            let title = format!(
                "t = {:.4} s, t* = {:.2}, {} particles",
                s.time,
                s.time * g / s.terminal_velocity,
                s.position.len()
            );
            match post::plot::snapshot_picture(&s, &out, &title) {
                Ok(()) => {
                    println!("wrote {}", out.display());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Drag { law, phi, scene, json } => {
            let Some(l) = drag::law_by_name(&law) else {
                eprintln!("error: --law {law:?}: unknown drag law; one of {}", drag::LAW_NAMES.join(", "));
                return ExitCode::from(2);
            };
            let (d, rho_p, fluid, g) = match &scene {
                None => (75e-6, 1500.0, drag::Fluid { density: 1.3, viscosity: 1.8e-5 }, 9.81),
                Some(p) => match scene::load(p, &[]) {
                    Ok(s) => match &s.fluid {
                        Some(f) => (s.particles.mean_diameter, s.particles.density, f.fluid, s.gravity.norm()),
                        None => {
                            eprintln!("error: {}: the scene has no [fluid]", p.display());
                            return ExitCode::from(2);
                        }
                    },
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                },
            };
            if let Some(bad) = phi.iter().find(|p| !(0.0..0.74).contains(*p)) {
                eprintln!("error: --phi {bad}: volume fractions must be in [0, 0.74)");
                return ExitCode::from(2);
            }
            match drag::suspension_table(l.as_ref(), &phi, d, rho_p, &fluid, g) {
                Ok(t) => {
                    if json {
                        println!("{}", serde_json::to_string_pretty(&t).unwrap());
                    } else {
                        print!("{t}");
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
