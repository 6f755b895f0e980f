//! The OpenFOAM co-simulation: foamdemFoam (openfoam-case/solver) as a child process,
//! driven step by step through an [`exchange::Exchange`], behind the same
//! [`FluidSolver`] trait as the native solver. foamdem writes the case from the template
//! ([`case`]), runs blockMesh, starts the solver, and each fluid step sends eps, K and S
//! and receives U, grad p and p_dyn ([`wire`]).
//!
//! In parallel (`coupling.openfoam_processes` = M > 1) foamdem decomposes the case
//! (decomposePar, slabs along the longest axis), starts `mpirun -np M foamdemFoam
//! -parallel`, and talks to every processor through its own exchange, each carrying that
//! processor's cells in its local order ([`case::decompose`] reads the addressing).
//!
//! Failure handling: a peer that exits, stalls past the timeout or answers in another
//! format version makes the step report a failure naming the step and the cause (the
//! coupled loop then stops before writing a checkpoint); OpenFOAM's log stays in the case
//! folder (log.foamdemFoam).

pub mod case;
pub mod exchange;
mod state_map;
pub mod wire;

use super::native::{NativeCheckpoint, NativeSettings};
use super::{FluidInput, FluidSolver, FluidState, StepReport};
use crate::mapping::Grid;
use exchange::{Exchange, FileExchange, ShmExchange, Side, Transport};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use wire::{Kind, Message};

/// Where the built solver is and the OpenFOAM share folder it needs at run time.
#[derive(Clone, Debug)]
pub struct Installation {
    pub solver: PathBuf,
    /// WM_PROJECT_DIR: the package's share folder with etc/controlDict
    pub project_dir: PathBuf,
}

fn read_env_file(path: &Path) -> Option<Installation> {
    let text = std::fs::read_to_string(path).ok()?;
    let get = |k: &str| text.lines().find_map(|l| l.strip_prefix(&format!("{k}=")).map(PathBuf::from));
    Some(Installation { solver: get("FOAMDEM_OPENFOAM_SOLVER")?, project_dir: get("WM_PROJECT_DIR")? })
}

/// FOAMDEM_OPENFOAM_SOLVER (with WM_PROJECT_DIR), else the env file that
/// scripts/install-openfoam.sh writes under target/openfoam/ (next to this executable, or
/// in the source tree it was built from).
pub fn find_installation() -> Result<Installation, String> {
    if let Some(s) = std::env::var_os("FOAMDEM_OPENFOAM_SOLVER") {
        let project_dir =
            std::env::var_os("WM_PROJECT_DIR").map(PathBuf::from).unwrap_or_else(|| "/usr/share/openfoam".into());
        return Ok(Installation { solver: s.into(), project_dir });
    }
    let mut candidates = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(3) {
            candidates.push(dir.join("openfoam/env"));
        }
    }
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("target/openfoam/env"));
    for c in &candidates {
        if let Some(i) = read_env_file(c) {
            if i.solver.is_file() {
                return Ok(i);
            }
        }
    }
    Err("the OpenFOAM solver foamdemFoam is not built: run scripts/install-openfoam.sh \
         (or set FOAMDEM_OPENFOAM_SOLVER to its path)"
        .into())
}

/// The first bytes of an OpenFOAM solver's checkpoint (then its bincode).
const CHECKPOINT_TAG: &[u8; 8] = b"FDOFCK01";
/// The same for a solver run over processors: one piece of foamdemFoam's state per
/// processor (version 1: no whole-mesh state, so it resumes on as many processors only).
const PARALLEL_CHECKPOINT_TAG_V1: &[u8; 8] = b"FDOFPK01";
/// Version 2: the pieces and the whole mesh's state made from them.
const PARALLEL_CHECKPOINT_TAG: &[u8; 8] = b"FDOFPK02";

/// [`OpenFoamCheckpoint`] of a decomposed case: each processor's "checkpoint" layout, in
/// processor order, which resumes bitwise on as many processors (the decomposition is a
/// function of the grid and that count), and in version 2 the whole mesh's layout made
/// from them through decomposePar's addressing, which resumes on any number.
#[derive(serde::Serialize, serde::Deserialize)]
struct ParallelCheckpoint {
    time: f64,
    steps: u64,
    previous_step: Option<f64>,
    eps: Vec<f64>,
    pieces: Vec<Vec<f64>>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ParallelCheckpointV2 {
    time: f64,
    steps: u64,
    previous_step: Option<f64>,
    eps: Vec<f64>,
    pieces: Vec<Vec<f64>>,
    /// the serial "checkpoint" layout of the whole mesh
    whole: Vec<f64>,
}

/// Above this disagreement (relative to the largest face flux) between the two
/// processors holding a face of their common patch, the addressing is taken for broken.
const SIDE_MISMATCH_LIMIT: f64 = 1e-8;

/// The gas of an OpenFOAM-coupled run in foamdem's checkpoint: foamdem's view of the solver
/// and foamdemFoam's complete time-level state (openfoam-case/solver/checkpoint.H), so a
/// resumed run continues bitwise in a new foamdemFoam process.
#[derive(serde::Serialize, serde::Deserialize)]
struct OpenFoamCheckpoint {
    time: f64,
    steps: u64,
    previous_step: Option<f64>,
    /// the void fraction of the last step (the gas momentum is weighted with it)
    eps: Vec<f64>,
    /// the "checkpoint" layout of foamdemFoam
    foam: Vec<f64>,
}

/// The f64 count of foamdemFoam's checkpoint on `grid` (checkpoint.H): time, index, dt,
/// face count, three levels of eps and U, p, three levels of the face flux. A block mesh
/// stores (n_a + 1) faces per line of cells along each axis a, periodic or walled.
pub fn checkpoint_values(grid: &Grid) -> usize {
    4 + 13 * grid.n_cells() + 3 * whole_faces(grid)
}

/// The faces foamdemFoam stores for the block mesh of `grid`: internal and boundary.
fn whole_faces(grid: &Grid) -> usize {
    let [nx, ny, nz] = grid.dims;
    3 * nx * ny * nz + ny * nz + nx * nz + nx * ny
}

#[derive(Clone, Debug)]
pub struct OpenFoamOptions {
    pub transport: Transport,
    /// the case folder foamdem creates (log.foamdemFoam, time folders)
    pub case_dir: PathBuf,
    /// give up when the peer is silent this long
    pub timeout: Duration,
    /// s between OpenFOAM's own field writes
    pub write_interval: f64,
    pub installation: Installation,
    /// how foamdemFoam's face fluxes are interpolated (docs/openfoam.md, "Sub-grid forcing")
    pub momentum_interpolation: MomentumInterpolation,
    /// OpenFOAM processors (1: serial foamdemFoam; more: decomposePar and mpirun)
    pub processes: usize,
}

/// foamdemFoam's momentum interpolation: the face momentum of the staggered grid (the
/// native solver's discretisation on collocated storage), or pimpleFoam's Rhie-Chow form.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum MomentumInterpolation {
    /// face-interpolated diagonal and H, exact face ddtCorr, cell velocity reconstructed
    /// from the face velocities
    #[default]
    Face,
    /// interpolate(1/A) and the cell's own velocity correction (pimpleFoam)
    Cell,
}

impl MomentumInterpolation {
    pub const NAMES: [&'static str; 2] = ["face", "cell"];

    pub fn name(self) -> &'static str {
        match self {
            MomentumInterpolation::Face => "face",
            MomentumInterpolation::Cell => "cell",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "face" => Some(MomentumInterpolation::Face),
            "cell" => Some(MomentumInterpolation::Cell),
            _ => None,
        }
    }
}

pub struct OpenFoamSolver {
    grid: Grid,
    settings: NativeSettings,
    /// shared with the watcher thread, which notices a dead solver while foamdem is busy
    /// with the DEM substeps (between exchanges)
    child: Arc<Mutex<Child>>,
    watcher: Option<std::thread::JoinHandle<()>>,
    stop_watching: Arc<AtomicBool>,
    /// set by the watcher: how the solver ended, if it did
    died: Arc<Mutex<Option<String>>>,
    /// the fluid step in progress, for the watcher's message
    current_step: Arc<AtomicU64>,
    /// one per processor (one for a serial solver)
    exchanges: Vec<Box<dyn Exchange>>,
    /// per processor, the whole grid's cell of each local cell (None: serial)
    pieces: Option<Vec<Vec<usize>>>,
    /// per processor, the whole mesh's face of each local face (+1, negative if flipped)
    face_addressing: Option<Vec<Vec<i64>>>,
    /// the options it was started with (a decomposed solver starts a serial one beside
    /// it to load a native state)
    options: OpenFoamOptions,
    /// per stored face of the whole mesh, the native face velocity it carries
    /// (`state_map::native_faces`): a checkpoint holds the gas in the native form too
    native_faces: Vec<i64>,
    /// the shared-memory folder of a parallel run, removed with the solver
    shm_folder: Option<PathBuf>,
    log: PathBuf,
    state: FluidState,
    eps: Vec<f64>,
    time: f64,
    steps: u64,
    previous_step: Option<f64>,
    failure: Option<String>,
    buf: Vec<f64>,
    /// the last answer (its buffers reused every step)
    reply: Message,
    /// the processors' pieces of the last answer that was not a cell field (a checkpoint)
    reply_pieces: Vec<Vec<f64>>,
}

/// Receive an answer to step `step` into `reply` and check it is a state of `cells`
/// cells, with the peer watched while waiting.
fn receive_checked(
    exchange: &mut dyn Exchange,
    child: &Mutex<Child>,
    log: &Path,
    step: u64,
    cells: usize,
    reply: &mut Message,
) -> Result<(), String> {
    let mut alive = || match child.lock().unwrap().try_wait() {
        Ok(Some(status)) => Err(exit_message(status, step, log)),
        Ok(None) => Ok(()),
        Err(e) => Err(format!("cannot watch foamdemFoam: {e}")),
    };
    exchange.receive_into(&mut alive, reply).map_err(|e| format!("fluid step {step}: {e}"))?;
    if reply.kind == Kind::Error {
        return Err(format!("foamdemFoam failed at fluid step {step}: {}", reply.text));
    }
    if reply.kind != Kind::State || reply.step != step || reply.cells != cells as u64 {
        return Err(format!(
            "fluid step {step}: unexpected answer (kind {:?}, step {}, {} cells)",
            reply.kind, reply.step, reply.cells
        ));
    }
    Ok(())
}

/// The per-cell widths of the blocks of a message's cell fields (wire.rs layouts), checked
/// against its length; no blocks for a message without cell fields.
fn layout_widths(layout: &str, values: usize, n: usize) -> Result<Vec<usize>, String> {
    let widths: Vec<usize> = match layout {
        "eps" => vec![1],
        "eps,K,S3" => vec![1, 1, 3],
        "" | "checkpoint" => vec![],
        other => return Err(format!("layout {other:?} does not split over processors")),
    };
    let per_cell: usize = widths.iter().sum();
    if !widths.is_empty() && per_cell * n != values {
        return Err(format!("layout {layout:?}: {values} values for {n} cells"));
    }
    Ok(widths)
}

/// The values of `cells` (whole-grid numbers, in a processor's local order) out of
/// consecutive blocks of `widths[b]` values per cell of an `n`-cell grid.
fn split(data: &[f64], widths: &[usize], cells: &[usize], n: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(cells.len() * widths.iter().sum::<usize>());
    let mut offset = 0;
    for &w in widths {
        for &c in cells {
            out.extend_from_slice(&data[offset + w * c..offset + w * (c + 1)]);
        }
        offset += w * n;
    }
    out
}

/// The inverse of [`split`]: a processor's blocks written back into the whole grid's.
fn merge(part: &[f64], widths: &[usize], cells: &[usize], whole: &mut [f64]) {
    let n = whole.len() / widths.iter().sum::<usize>();
    let (mut offset, mut at) = (0, 0);
    for &w in widths {
        for &c in cells {
            whole[offset + w * c..offset + w * (c + 1)].copy_from_slice(&part[at..at + w]);
            at += w;
        }
        offset += w * n;
    }
}

/// The variables by which OpenMPI's launcher (and PMIx) tell a process it is part of a
/// job, e.g. OMPI_COMM_WORLD_RANK, PMIX_RANK.
fn is_mpi_launch_variable(name: &std::ffi::OsStr) -> bool {
    let n = name.to_string_lossy();
    ["OMPI_", "PMIX_", "OPAL_", "PRTE_", "ORTE_"].iter().any(|p| n.starts_with(p))
}

/// What a foamdemFoam on `processes` processors needs and does not find on PATH
/// (decomposePar, mpirun), said with the key and the fix; `None` when all is there.
pub fn missing_parallel_tools(processes: usize) -> Option<String> {
    let missing: Vec<&str> = ["decomposePar", "mpirun"].into_iter().filter(|t| which(t).is_none()).collect();
    (!missing.is_empty()).then(|| {
        format!(
            "coupling.openfoam_processes = {processes} needs {}, not on PATH: install OpenFOAM with \
             scripts/install-openfoam.sh (it brings OpenMPI)",
            missing.join(" and ")
        )
    })
}

/// The first `name` on PATH.
fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|p| std::env::split_paths(&p).map(|d| d.join(name)).find(|f| f.is_file()))
}

/// OpenMPI's mpirun refuses root without --allow-run-as-root.
fn running_as_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find_map(|l| l.strip_prefix("Uid:").map(|r| r.split_whitespace().next() == Some("0"))))
        .unwrap_or(false)
}

/// The last lines of the solver's log, for error messages.
/// How a dead solver is reported, by the watcher thread and by a waiting exchange alike.
fn exit_message(status: std::process::ExitStatus, step: u64, log: &Path) -> String {
    format!("foamdemFoam exited ({status}) during fluid step {step}; its log {}: {}", log.display(), log_tail(log))
}

fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(6)..].join(" | ")
}

impl OpenFoamSolver {
    /// Write the case, mesh it, start foamdemFoam. Fails with a clear message before any
    /// step when OpenFOAM is missing or the case does not mesh.
    pub fn new(grid: Grid, settings: NativeSettings, o: OpenFoamOptions) -> Result<Self, String> {
        let case_dir = &o.case_dir;
        let absolute = std::path::absolute(case_dir).unwrap_or_else(|_| case_dir.clone());
        if let Some(bad) = case::unusable_path_character(&absolute) {
            return Err(format!(
                "{}: the OpenFOAM case would be in a folder whose path has {bad:?}, which OpenFOAM drops from \
                 file names; choose an output.directory without whitespace, quotes, ';', '{{', '}}' or '$'",
                absolute.display()
            ));
        }
        if case_dir.exists() {
            std::fs::remove_dir_all(case_dir).map_err(|e| format!("{}: {e}", case_dir.display()))?;
        }
        case::write_case(case_dir, &grid, &settings, o.write_interval, o.momentum_interpolation)?;
        case::block_mesh(case_dir, &o.installation.project_dir)?;
        let native_faces = {
            let mesh = case_dir.join("constant/polyMesh");
            let list = |name: &str| -> Result<Vec<usize>, String> {
                let file = mesh.join(name);
                let bytes = std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))?;
                case::read_label_list(&bytes).map_err(|e| format!("{}: {e}", file.display()))
            };
            state_map::native_faces(&grid, &list("owner")?, &list("neighbour")?)?
        };
        let pieces = if o.processes > 1 {
            if let Some(why) = missing_parallel_tools(o.processes) {
                return Err(why);
            }
            Some(case::decompose(case_dir, &o.installation.project_dir, &grid, o.processes)?)
        } else {
            None
        };
        let face_addressing = match &pieces {
            Some(_) => Some(case::face_addressing(case_dir, o.processes, whole_faces(&grid))?),
            None => None,
        };
        let shm_base = || {
            let base = if Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { case_dir.clone() };
            base.join(format!("foamdem-{}-{:x}.shm", std::process::id(), fastrand_suffix(case_dir)))
        };
        let mut exchanges: Vec<Box<dyn Exchange>> = Vec::new();
        let mut shm_folder = None;
        let address = match &pieces {
            None => {
                exchanges.push(match o.transport {
                    Transport::File => {
                        Box::new(FileExchange::new(&case_dir.join("exchange"), Side::Foamdem, o.timeout)?)
                    }
                    Transport::Shm => {
                        Box::new(ShmExchange::create(&shm_base(), grid.n_cells(), checkpoint_values(&grid), o.timeout)?)
                    }
                });
                exchanges[0].address().to_path_buf()
            }
            Some(pieces) => {
                // PATH/processorN for every processor (foamdemFoam.C names them so)
                let folder = match o.transport {
                    Transport::File => case_dir.join("exchange"),
                    Transport::Shm => shm_base(),
                };
                std::fs::create_dir_all(&folder).map_err(|e| format!("{}: {e}", folder.display()))?;
                for (p, cells) in pieces.iter().enumerate() {
                    let at = folder.join(format!("processor{p}"));
                    exchanges.push(match o.transport {
                        Transport::File => Box::new(FileExchange::new(&at, Side::Foamdem, o.timeout)?),
                        // a processor's stored faces are at most six per cell
                        Transport::Shm => Box::new(ShmExchange::create(
                            &at,
                            cells.len(),
                            4 + 13 * cells.len() + 3 * 6 * cells.len(),
                            o.timeout,
                        )?),
                    });
                }
                if o.transport == Transport::Shm {
                    shm_folder = Some(folder.clone());
                }
                folder
            }
        };
        let log = case_dir.join("log.foamdemFoam");
        let out = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
        let err = out.try_clone().map_err(|e| e.to_string())?;
        // its own process group: a Ctrl-C at the terminal reaches foamdem only, which then
        // finishes the fluid step with its peer before it stops
        use std::os::unix::process::CommandExt;
        let mut command = match &pieces {
            None => Command::new(&o.installation.solver),
            Some(_) => {
                let mut c = Command::new("mpirun");
                c.args(["-np", &o.processes.to_string(), "--oversubscribe"]);
                if running_as_root() {
                    c.arg("--allow-run-as-root");
                }
                c.arg(&o.installation.solver).arg("-parallel");
                c
            }
        };
        let child = command
            .process_group(0)
            .arg("-case")
            .arg(case_dir)
            .args(["-transport", o.transport.name(), "-exchange"])
            .arg(&address)
            .args(["-timeout", &format!("{}", o.timeout.as_secs_f64())])
            // under mpirun foamdem is not the parent: the processors watch this pid
            .args(["-parent", &std::process::id().to_string()])
            // foamdem may itself be an MPI process (rank 0 of a run over processes): its
            // launcher's variables would make foamdemFoam's mpirun a part of that job
            .env_clear()
            .envs(std::env::vars_os().filter(|(k, _)| !is_mpi_launch_variable(k)))
            .env("WM_PROJECT_DIR", &o.installation.project_dir)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", o.installation.solver.display()))?;
        let n = grid.n_cells();
        let child = Arc::new(Mutex::new(child));
        let stop_watching = Arc::new(AtomicBool::new(false));
        let died = Arc::new(Mutex::new(None));
        let current_step = Arc::new(AtomicU64::new(0));
        let watcher = {
            let (child, stop, died, step, log) =
                (child.clone(), stop_watching.clone(), died.clone(), current_step.clone(), log.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(Some(status)) = child.lock().unwrap().try_wait() {
                        *died.lock().unwrap() = Some(exit_message(status, step.load(Ordering::Relaxed), &log));
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
            })
        };
        Ok(Self {
            grid,
            settings,
            child,
            watcher: Some(watcher),
            stop_watching,
            died,
            current_step,
            exchanges,
            pieces,
            shm_folder,
            log,
            state: FluidState {
                velocity: vec![Vector3::zeros(); n],
                pressure_gradient: vec![Vector3::zeros(); n],
                pressure: vec![0.0; n],
            },
            eps: vec![1.0; n],
            time: 0.0,
            steps: 0,
            previous_step: None,
            failure: None,
            buf: Vec::new(),
            reply: Message::new(Kind::Stop, 0, 0, "", Vec::new()),
            reply_pieces: Vec::new(),
            face_addressing,
            options: o.clone(),
            native_faces,
        })
    }

    pub fn log_path(&self) -> &Path {
        &self.log
    }

    pub fn child_id(&self) -> u32 {
        self.child.lock().unwrap().id()
    }

    /// OpenFOAM processors (1: serial).
    pub fn processes(&self) -> usize {
        self.exchanges.len()
    }

    /// One request and its answer, with the peer watched while waiting (the low-level
    /// path that `advance` uses; public for the failure tests, serial solvers only).
    pub fn request(&mut self, m: &Message) -> Result<Message, String> {
        self.serial_only("request")?;
        self.round_trip(m, None).map(|()| self.reply.clone())
    }

    /// As [`Self::request`] with the bytes on the wire replaced (corruption tests).
    pub fn request_raw(&mut self, m: &Message, bytes: &[u8]) -> Result<Message, String> {
        self.serial_only("request_raw")?;
        self.round_trip(m, Some(bytes)).map(|()| self.reply.clone())
    }

    fn serial_only(&self, what: &str) -> Result<(), String> {
        match self.pieces {
            None => Ok(()),
            Some(_) => Err(format!("{what}: a single message goes to a serial foamdemFoam only")),
        }
    }

    /// Send `m` (or `raw` bytes in its place) and receive the answer into `self.reply`:
    /// to the one serial solver, or split over the processors by the per-cell widths of
    /// its layout (eps,K,S3: 1, 1, 3), and the answers' cell fields merged back into the
    /// whole grid's order.
    fn round_trip(&mut self, m: &Message, raw: Option<&[u8]>) -> Result<(), String> {
        if self.pieces.is_some() {
            return self.round_trip_pieces(m, None);
        }
        match raw {
            Some(b) => self.exchanges[0].send_bytes(b)?,
            None => self.exchanges[0].send(m)?,
        }
        self.current_step.store(m.step, Ordering::Relaxed);
        let reply = &mut self.reply;
        receive_checked(&mut *self.exchanges[0], &self.child, &self.log, m.step, m.cells as usize, reply)
    }

    /// [`Self::round_trip`] over processors. The cell fields of a message are blocks of
    /// 1 or 3 values per cell ([`layout_widths`]); a checkpoint load carries each
    /// processor's own piece instead (`per_processor`).
    fn round_trip_pieces(&mut self, m: &Message, per_processor: Option<Vec<Vec<f64>>>) -> Result<(), String> {
        let pieces = self.pieces.as_ref().expect("a decomposed case");
        let widths = layout_widths(&m.layout, m.data.len(), self.grid.n_cells())?;
        let mut own = per_processor.map(|v| v.into_iter());
        for (exchange, cells) in self.exchanges.iter_mut().zip(pieces) {
            let data = match own.as_mut() {
                Some(it) => it.next().ok_or("fewer checkpoint pieces than processors")?,
                None => split(&m.data, &widths, cells, self.grid.n_cells()),
            };
            let mut part = Message::new(m.kind, m.step, cells.len(), &m.layout, data);
            part.time = m.time;
            part.dt = m.dt;
            exchange.send(&part)?;
        }
        self.current_step.store(m.step, Ordering::Relaxed);
        let mut replies = Vec::with_capacity(pieces.len());
        for (exchange, cells) in self.exchanges.iter_mut().zip(pieces) {
            let mut reply = Message::new(Kind::Stop, 0, 0, "", Vec::new());
            receive_checked(&mut **exchange, &self.child, &self.log, m.step, cells.len(), &mut reply)?;
            replies.push(reply);
        }
        let n = self.grid.n_cells();
        let layout = replies[0].layout.clone();
        let data = if layout == "U3,gradp3,p" {
            let widths = [3, 3, 1];
            let mut whole = vec![0.0; 7 * n];
            for (reply, cells) in replies.iter().zip(pieces) {
                if reply.data.len() != 7 * cells.len() || reply.layout != layout {
                    return Err(format!(
                        "fluid step {}: a processor answered {} values in layout {:?}, expected {}",
                        m.step,
                        reply.data.len(),
                        reply.layout,
                        7 * cells.len()
                    ));
                }
                merge(&reply.data, &widths, cells, &mut whole);
            }
            whole
        } else {
            // the answers' own pieces (a checkpoint), kept in processor order
            self.reply_pieces = replies.iter_mut().map(|r| std::mem::take(&mut r.data)).collect();
            Vec::new()
        };
        let mut first = replies.swap_remove(0);
        first.cells = n as u64;
        first.data = data;
        self.reply = first;
        Ok(())
    }

    /// U, grad p and p_dyn from the last answer.
    fn read_state(&mut self, step: u64) -> Result<(), String> {
        let n = self.grid.n_cells();
        if self.reply.data.len() != 7 * n {
            return Err(format!(
                "fluid step {step}: {} values in the state, expected {}",
                self.reply.data.len(),
                7 * n
            ));
        }
        let d = &self.reply.data;
        for c in 0..n {
            self.state.velocity[c] = Vector3::new(d[3 * c], d[3 * c + 1], d[3 * c + 2]);
            self.state.pressure_gradient[c] =
                Vector3::new(d[3 * n + 3 * c], d[3 * n + 3 * c + 1], d[3 * n + 3 * c + 2]);
            self.state.pressure[c] = d[6 * n + c];
        }
        Ok(())
    }

    fn fail(&mut self, why: String) -> StepReport {
        self.failure.get_or_insert(why.clone());
        StepReport { time: self.time, failure: Some(why), ..Default::default() }
    }
}

/// A per-run suffix for the shared-memory name (no extra crate: the clock and the path).
fn fastrand_suffix(p: &Path) -> u64 {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    wire::fnv1a(format!("{t}{}", p.display()).as_bytes())
}

impl FluidSolver for OpenFoamSolver {
    fn grid(&self) -> &Grid {
        &self.grid
    }

    fn advance(&mut self, input: &FluidInput, dt: f64) -> StepReport {
        if let Some(f) = &self.failure {
            return StepReport { time: self.time, failure: Some(f.clone()), ..Default::default() };
        }
        let n = self.grid.n_cells();
        self.buf.clear();
        self.buf.extend_from_slice(input.void_fraction);
        self.buf.extend_from_slice(input.implicit);
        for s in input.explicit {
            self.buf.extend_from_slice(&[s.x, s.y, s.z]);
        }
        let mut m = Message::new(Kind::Step, self.steps + 1, n, "eps,K,S3", std::mem::take(&mut self.buf));
        m.time = self.time + dt;
        m.dt = dt;
        let result = self.round_trip(&m, None);
        self.buf = m.data;
        if let Err(e) = result {
            return self.fail(e);
        }
        if let Err(e) = self.read_state(m.step) {
            return self.fail(e);
        }
        self.eps.copy_from_slice(input.void_fraction);
        self.time += dt;
        self.steps += 1;
        self.previous_step = Some(dt);
        let h = self.grid.cell.x.min(self.grid.cell.y).min(self.grid.cell.z);
        let u_max = self.state.velocity.iter().fold(0.0f64, |a, u| a.max(u.norm()));
        let stats = self.reply.stats;
        StepReport {
            time: self.time,
            dt,
            courant: u_max * dt / h,
            outer_iterations: self.settings.outer_correctors,
            // OpenFOAM reports the total over the step's solves: spread it evenly
            pressure_iterations: {
                let solves = (stats[3] as usize).max(1);
                vec![(stats[1] / solves as f64).round() as usize; solves]
            },
            pressure_residuals: vec![stats[2]],
            momentum_iterations: vec![],
            continuity_error: stats[0],
            pressure_rhs_mean: 0.0,
            failure: None,
        }
    }

    fn state(&self) -> FluidState {
        self.state.clone()
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn previous_step(&self) -> Option<f64> {
        self.previous_step
    }

    fn momentum(&self) -> Vector3<f64> {
        let v = self.grid.cell_volume() * self.settings.density;
        self.state.velocity.iter().zip(&self.eps).map(|(u, e)| u * (e * v)).sum()
    }

    fn initialize_void_fraction(&mut self, eps: &[f64]) {
        let m = Message::new(Kind::Init, 0, self.grid.n_cells(), "eps", eps.to_vec());
        match self.round_trip(&m, None) {
            Ok(_) => self.eps.copy_from_slice(eps),
            Err(e) => {
                self.failure = Some(e);
            }
        }
    }

    fn checkpoint(&mut self) -> Result<Vec<u8>, String> {
        if let Some(f) = &self.failure {
            return Err(f.clone());
        }
        let m = Message::new(Kind::Save, self.steps, self.grid.n_cells(), "", vec![]);
        self.round_trip(&m, None)?;
        if self.pieces.is_some() {
            return self.parallel_checkpoint();
        }
        let expected = checkpoint_values(&self.grid);
        if self.reply.layout != "checkpoint" || self.reply.data.len() != expected {
            return Err(format!(
                "foamdemFoam answered the checkpoint request with {} values in layout {:?}, expected {expected} \
                 in \"checkpoint\"",
                self.reply.data.len(),
                self.reply.layout
            ));
        }
        let ck = OpenFoamCheckpoint {
            time: self.time,
            steps: self.steps,
            previous_step: self.previous_step,
            eps: self.eps.clone(),
            foam: std::mem::take(&mut self.reply.data),
        };
        let native = self.native_form(&ck.foam)?;
        let mut bytes = CHECKPOINT_TAG.to_vec();
        bytes.extend(bincode::serialize(&ck).map_err(|e| e.to_string())?);
        Ok(crate::fluid::with_native(&bytes, &native))
    }

    /// Either solver's gas state: foamdemFoam's own checkpoint (the run continues bitwise)
    /// or the native solver's (the run continues from the same gas state in foamdemFoam).
    fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        // its own state, when the native form is beside it
        let bytes = crate::fluid::split_with_native(bytes).map_or(bytes, |(own, _)| own);
        resumes_on(bytes, self.processes())?;
        if let Some(body) = bytes.strip_prefix(PARALLEL_CHECKPOINT_TAG_V1.as_slice()) {
            return self.restore_parallel(body);
        }
        if let Some(body) = bytes.strip_prefix(PARALLEL_CHECKPOINT_TAG.as_slice()) {
            let ck: ParallelCheckpointV2 =
                bincode::deserialize(body).map_err(|e| format!("OpenFOAM gas state (processors): {e}"))?;
            let own = OpenFoamCheckpoint {
                time: ck.time,
                steps: ck.steps,
                previous_step: ck.previous_step,
                eps: ck.eps,
                foam: ck.whole,
            };
            // on as many processors: their own pieces, bitwise
            if ck.pieces.len() == self.processes() {
                return self.restore_pieces(own, Some(ck.pieces));
            }
            return self.restore_whole(own);
        }
        match bytes.strip_prefix(CHECKPOINT_TAG.as_slice()) {
            Some(body) => {
                let ck: OpenFoamCheckpoint =
                    bincode::deserialize(body).map_err(|e| format!("OpenFOAM gas state: {e}"))?;
                self.restore_whole(ck)
            }
            None if self.pieces.is_some() => self.restore_native_decomposed(bytes),
            None => self.restore_native(bytes),
        }
    }

    fn exchange_seconds(&self) -> f64 {
        self.exchanges.iter().map(|e| e.busy_seconds()).sum()
    }

    fn peer_failure(&self) -> Option<String> {
        self.died.lock().unwrap().clone()
    }
}

/// Is `bytes` (a gas state from [`FluidSolver::checkpoint`]) an OpenFOAM solver's?
pub fn is_openfoam_gas_state(bytes: &[u8]) -> bool {
    let bytes = crate::fluid::split_with_native(bytes).map_or(bytes, |(own, _)| own);
    bytes.starts_with(CHECKPOINT_TAG.as_slice())
        || bytes.starts_with(PARALLEL_CHECKPOINT_TAG.as_slice())
        || bytes.starts_with(PARALLEL_CHECKPOINT_TAG_V1.as_slice())
}

/// Whether a gas state `bytes` (a checkpoint's) can go on in foamdemFoam on `processes`
/// processors, and why not: foamdemFoam's own goes on in any number (a decomposed one
/// through the whole mesh's state it holds, bitwise on as many processors), except a
/// version-1 decomposed one (no whole-mesh state: as many processors only); the native
/// solver's goes on in any number (a decomposed solver has a serial one load it first).
pub fn resumes_on(bytes: &[u8], processes: usize) -> Result<(), String> {
    let bytes = crate::fluid::split_with_native(bytes).map_or(bytes, |(own, _)| own);
    let written = gas_state_processes(bytes);
    let fits = match written {
        Some(w) if bytes.starts_with(PARALLEL_CHECKPOINT_TAG_V1.as_slice()) => w == processes,
        _ => true,
    };
    if fits {
        return Ok(());
    }
    let w = written.unwrap_or(1);
    Err(format!(
        "the gas state was written by {}; resume it with coupling.openfoam_processes = {w} (the run asks for {processes})",
        format_args!("foamdemFoam on {w} processors (an older checkpoint that resumes on as many only)")
    ))
}

/// On how many processors foamdemFoam wrote a gas state (None: not foamdemFoam's).
pub fn gas_state_processes(bytes: &[u8]) -> Option<usize> {
    let bytes = crate::fluid::split_with_native(bytes).map_or(bytes, |(own, _)| own);
    if bytes.starts_with(CHECKPOINT_TAG.as_slice()) {
        return Some(1);
    }
    if let Some(body) = bytes.strip_prefix(PARALLEL_CHECKPOINT_TAG.as_slice()) {
        let ck: ParallelCheckpointV2 = bincode::deserialize(body).ok()?;
        return Some(ck.pieces.len());
    }
    let body = bytes.strip_prefix(PARALLEL_CHECKPOINT_TAG_V1.as_slice())?;
    let ck: ParallelCheckpoint = bincode::deserialize(body).ok()?;
    Some(ck.pieces.len())
}

impl OpenFoamSolver {
    /// The native solver's checkpoint of the whole mesh's state `whole`, so that a run
    /// made with foamdemFoam can go on in the native solver.
    fn native_form(&self, whole: &[f64]) -> Result<Vec<u8>, String> {
        let dt_old = self.previous_step.unwrap_or(whole[2]);
        let c = state_map::native(whole, &self.native_faces, &self.grid, (self.steps, dt_old, self.settings.density))?;
        bincode::serialize(&c).map_err(|e| e.to_string())
    }

    /// The processors' answers to a save request, each checked against its own cell count
    /// (its face count is the piece's own fourth value), as one gas state.
    fn parallel_checkpoint(&mut self) -> Result<Vec<u8>, String> {
        let pieces = std::mem::take(&mut self.reply_pieces);
        let cells = self.pieces.as_ref().expect("a decomposed case").iter().map(Vec::len);
        for (p, (piece, n)) in pieces.iter().zip(cells).enumerate() {
            let faces = piece.get(3).copied().unwrap_or(-1.0);
            if self.reply.layout != "checkpoint" || faces < 0.0 || piece.len() != 4 + 13 * n + 3 * faces as usize {
                return Err(format!(
                    "processor {p} answered the checkpoint request with {} values in layout {:?}, expected \
                     4 + 13 x {n} cells + 3 x its faces",
                    piece.len(),
                    self.reply.layout
                ));
            }
        }
        let (cells, faces) =
            (self.pieces.as_ref().expect("decomposed"), self.face_addressing.as_ref().expect("decomposed"));
        let (whole, mismatch) = state_map::whole(&pieces, cells, faces, self.grid.n_cells(), whole_faces(&self.grid))?;
        if mismatch > SIDE_MISMATCH_LIMIT {
            return Err(format!(
                "the processors' face fluxes on their common patches disagree by {mismatch:.2e} of the largest: \
                 the decomposition's face addressing does not fit their states"
            ));
        }
        let native = self.native_form(&whole)?;
        let ck = ParallelCheckpointV2 {
            time: self.time,
            steps: self.steps,
            previous_step: self.previous_step,
            eps: self.eps.clone(),
            pieces,
            whole,
        };
        let mut bytes = PARALLEL_CHECKPOINT_TAG.to_vec();
        bytes.extend(bincode::serialize(&ck).map_err(|e| e.to_string())?);
        Ok(crate::fluid::with_native(&bytes, &native))
    }

    /// A whole mesh's state, into the serial solver or split over this solver's processors.
    fn restore_whole(&mut self, ck: OpenFoamCheckpoint) -> Result<(), String> {
        if self.pieces.is_none() {
            return self.restore_own(ck);
        }
        let n = self.grid.n_cells();
        let (cells, faces) =
            (self.pieces.as_ref().expect("decomposed"), self.face_addressing.as_ref().expect("decomposed"));
        let pieces = cells
            .iter()
            .zip(faces)
            .map(|(c, f)| state_map::split(&ck.foam, c, f, n))
            .collect::<Result<Vec<_>, String>>()?;
        self.restore_pieces(ck, Some(pieces))
    }

    /// Each processor's own "checkpoint" layout, loaded.
    fn restore_pieces(&mut self, ck: OpenFoamCheckpoint, pieces: Option<Vec<Vec<f64>>>) -> Result<(), String> {
        if ck.eps.len() != self.grid.n_cells() {
            return Err(format!("OpenFOAM gas state of {} cells, the grid has {}", ck.eps.len(), self.grid.n_cells()));
        }
        let m = Message::new(Kind::Load, ck.steps, self.grid.n_cells(), "checkpoint", vec![]);
        self.round_trip_pieces(&m, pieces)?;
        self.loaded(ck.steps, ck.time, ck.previous_step, ck.eps)
    }

    /// The native solver's state into a decomposed foamdemFoam: a serial foamdemFoam started
    /// beside it (in CASE/serial-load) loads it in the staggered layout and saves it in
    /// the whole mesh's "checkpoint" layout, which is split for the processors. The same
    /// state a serial foamdemFoam would continue from.
    fn restore_native_decomposed(&mut self, bytes: &[u8]) -> Result<(), String> {
        let o = OpenFoamOptions {
            processes: 1,
            case_dir: self.options.case_dir.join("serial-load"),
            ..self.options.clone()
        };
        let mut serial = OpenFoamSolver::new(self.grid.clone(), self.settings.clone(), o)
            .map_err(|e| format!("the serial foamdemFoam that loads the native state: {e}"))?;
        serial.restore_native(bytes)?;
        let saved = serial.checkpoint()?;
        drop(serial);
        let _ = std::fs::remove_dir_all(self.options.case_dir.join("serial-load"));
        let own = crate::fluid::split_with_native(&saved).map_or(saved.as_slice(), |(own, _)| own);
        let body = own.strip_prefix(CHECKPOINT_TAG.as_slice()).ok_or("the serial foamdemFoam saved no checkpoint")?;
        let ck: OpenFoamCheckpoint = bincode::deserialize(body).map_err(|e| format!("OpenFOAM gas state: {e}"))?;
        self.restore_whole(ck)
    }

    /// A version-1 decomposed state (its pieces only), on as many processors.
    fn restore_parallel(&mut self, body: &[u8]) -> Result<(), String> {
        let ck: ParallelCheckpoint =
            bincode::deserialize(body).map_err(|e| format!("OpenFOAM gas state (processors): {e}"))?;
        let own = OpenFoamCheckpoint {
            time: ck.time,
            steps: ck.steps,
            previous_step: ck.previous_step,
            eps: ck.eps,
            foam: vec![],
        };
        self.restore_pieces(own, Some(ck.pieces))
    }

    /// After a load: the state it answered with, and foamdem's view of the solver.
    fn loaded(&mut self, steps: u64, time: f64, previous_step: Option<f64>, eps: Vec<f64>) -> Result<(), String> {
        self.read_state(steps)?;
        self.time = time;
        self.steps = steps;
        self.previous_step = previous_step;
        self.eps = eps;
        Ok(())
    }

    fn restore_own(&mut self, ck: OpenFoamCheckpoint) -> Result<(), String> {
        let n = self.grid.n_cells();
        if ck.eps.len() != n || ck.foam.len() != checkpoint_values(&self.grid) {
            return Err(format!(
                "OpenFOAM gas state of {} cells and {} values, the grid has {n} cells and needs {}",
                ck.eps.len(),
                ck.foam.len(),
                checkpoint_values(&self.grid)
            ));
        }
        let m = Message::new(Kind::Load, ck.steps, n, "checkpoint", ck.foam);
        self.round_trip(&m, None)?;
        self.loaded(ck.steps, ck.time, ck.previous_step, ck.eps)
    }

    /// The native solver's staggered state in foamdemFoam's "staggered" load layout
    /// (openfoam-case/solver/checkpoint.H): its face velocities become the face fluxes
    /// eps_f u_f A of all three time levels, so the next step's time derivative and the
    /// face momentum interpolation see the same state the native solver would.
    fn restore_native(&mut self, bytes: &[u8]) -> Result<(), String> {
        let c = NativeCheckpoint::read(bytes)
            .map_err(|e| format!("the gas state is neither an OpenFOAM solver's nor the native solver's: {e}"))?;
        let n = self.grid.n_cells();
        let fits = c.p.len() == n
            && c.eps.iter().all(|e| e.len() == n)
            && [&c.u, &c.u_old, &c.u_old2].iter().all(|u| u.iter().all(|f| f.len() == n));
        if !fits {
            return Err(format!("native gas state of {} cells, the grid has {n}", c.p.len()));
        }
        let mut data = Vec::with_capacity(3 + 13 * n);
        data.extend([c.time, c.steps as f64, c.dt_old]);
        for e in &c.eps {
            data.extend_from_slice(e);
        }
        for level in [&c.u, &c.u_old, &c.u_old2] {
            for component in level {
                data.extend_from_slice(component);
            }
        }
        data.extend_from_slice(&c.p);
        let m = Message::new(Kind::Load, c.steps, n, "staggered", data);
        self.round_trip(&m, None)?;
        let [eps, _, _] = c.eps;
        self.loaded(c.steps, c.time, (c.steps > 0).then_some(c.dt_old), eps)
    }
}

impl Drop for OpenFoamSolver {
    fn drop(&mut self) {
        self.stop_watching.store(true, Ordering::Relaxed);
        if let Some(w) = self.watcher.take() {
            let _ = w.join();
        }
        let mut child = self.child.lock().unwrap();
        if let Some(folder) = self.shm_folder.take() {
            // the mapped files live on until the exchanges unmap them
            let _ = std::fs::remove_dir_all(folder);
        }
        if child.try_wait().ok().flatten().is_none() {
            let stop = Message::new(Kind::Stop, self.steps + 1, self.grid.n_cells(), "", vec![]);
            for exchange in &mut self.exchanges {
                let _ = exchange.send(&stop);
            }
            let t0 = std::time::Instant::now();
            while t0.elapsed() < Duration::from_secs(5) {
                if child.try_wait().ok().flatten().is_some() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
