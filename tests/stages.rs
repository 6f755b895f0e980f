//! Scenes build only what they need, and `foamdem check` says what that costs: the heap a
//! run really takes (counted by a global allocator in this test binary) against the memory
//! the scene summary announces, per stage; a dry scene allocates no fluid fields; a stage
//! turned off leaves no time in the run's breakdown.
//!
//! One test function: the allocation counter is global to the process, so the cases run one
//! after another rather than on parallel test threads.

use foamdem::scene;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

struct Counting;
static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = CURRENT.fetch_add(layout.size(), Relaxed) + layout.size();
            PEAK.fetch_max(now, Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Relaxed);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size > layout.size() {
                let now = CURRENT.fetch_add(new_size - layout.size(), Relaxed) + new_size - layout.size();
                PEAK.fetch_max(now, Relaxed);
            } else {
                CURRENT.fetch_sub(layout.size() - new_size, Relaxed);
            }
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Peak heap above the level at the call of `f` (bytes), and f's result.
fn peak_of<T>(f: impl FnOnce() -> T) -> (usize, T) {
    let base = CURRENT.load(Relaxed);
    PEAK.store(base, Relaxed);
    let r = f();
    (PEAK.load(Relaxed) - base, r)
}

const DEFAULT: &str = include_str!("../scenes/default.toml");

fn scene_with(set: &[&str], out: &Path) -> scene::Scene {
    let mut o: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    o.push(format!("output.directory=\"{}\"", out.display()));
    o.push("output.vtk_interval=1e9".into()); // one VTK pair at the start: small next to the run
    scene::from_str(DEFAULT, Path::new("default.toml"), &o).unwrap()
}

#[test]
fn memory_per_stage_and_stages_that_are_off_cost_nothing() {
    let dir = tempfile::tempdir().unwrap();
    // the same build in one thread, so per-thread buffers do not blur the count
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().ok();

    // --- a dry granular scene: no fluid grid, no mapping ------------------------------
    let dry = scene::from_str(
        include_str!("../scenes/granular_gas.toml"),
        Path::new("granular_gas.toml"),
        &[
            format!("output.directory=\"{}\"", dir.path().join("dry").display()),
            "output.vtk_interval=1e9".into(),
            "time.duration=2e-4".into(),
            "domain.size_in_diameters=[40.0, 40.0, 40.0]".into(),
        ],
    )
    .unwrap();
    let est = dry.memory_estimate();
    assert!(dry.coupling.is_none());
    assert_eq!((est.fluid, est.coupling), (0.0, 0.0), "a dry scene announces no fluid or coupling memory");
    let summary = dry.summary();
    assert!(summary.contains("fluid      none") && !summary.contains("  coupling "), "{summary}");
    let (peak, report) = peak_of(|| foamdem::pipeline::run(&dry, false).unwrap());
    let n = dry.particle_count();
    println!(
        "dry: {n} particles, peak heap {:.2} MB vs estimate {:.2} MB ({:+.1}%)",
        peak as f64 / 1e6,
        est.total() / 1e6,
        100.0 * (peak as f64 / est.total() - 1.0)
    );
    assert!((peak as f64 - est.total()).abs() < 0.25 * est.total(), "dry peak {peak} vs {}", est.total());
    // the dry loop ran (DEM only), not the coupled one with its fluid and mapping stages
    assert!(matches!(report, foamdem::pipeline::RunReport::Dry(_)), "a dry scene must run the DEM-only loop");

    // --- coupled: the default box and the same particles on a finer grid -------------
    for (label, set) in [
        ("default 10x40x10", vec!["time.duration_tstar=0.01"]),
        ("finer 20x80x20", vec!["time.duration_tstar=0.01", "coupling.cell_size_in_diameters=1.665"]),
    ] {
        let s = scene_with(&set, &dir.path().join("coupled"));
        let est = s.memory_estimate();
        let (peak, _) = peak_of(|| foamdem::pipeline::run(&s, false).unwrap());
        println!(
            "{label}: peak heap {:.2} MB vs estimate {:.2} MB ({:+.1}%): DEM {:.2}, fluid {:.2}, coupling {:.2} MB",
            peak as f64 / 1e6,
            est.total() / 1e6,
            100.0 * (peak as f64 / est.total() - 1.0),
            est.dem / 1e6,
            est.fluid / 1e6,
            est.coupling / 1e6
        );
        assert!((peak as f64 - est.total()).abs() < 0.25 * est.total(), "{label}: peak {peak} vs {}", est.total());
    }

    // --- a stage turned off leaves no time in the breakdown ---------------------------
    let summary = |set: &[&str]| {
        let s = scene_with(set, &dir.path().join("timing"));
        match foamdem::pipeline::run(&s, false).unwrap() {
            foamdem::pipeline::RunReport::Coupled(c) => c,
            _ => unreachable!(),
        }
    };
    let off = summary(&["time.duration_tstar=0.01"]);
    let on = summary(&["time.duration_tstar=0.01", "coupling.hydrodynamic_torque=true"]);
    println!("optional forces: off {:.3e} s, on {:.3e} s", off.timing.optional_forces, on.timing.optional_forces);
    assert_eq!(off.timing.optional_forces, 0.0, "torque off must not run");
    assert!(on.timing.optional_forces > 0.0);
    // in-run filtered statistics: no [filter], no time; with one, its time is reported
    let filtered = summary(&[
        "time.duration_tstar=0.01",
        "filter.from_tstar=0.0",
        "filter.interval=1e-4",
        "filter.filters=[\"3\"]",
    ]);
    println!("filter stage: off {:.3e} s, on {:.3e} s", off.filter_seconds, filtered.filter_seconds);
    assert_eq!(off.filter_seconds, 0.0);
    assert!(filtered.filter_seconds > 0.0 && filtered.filter_directory.is_some());

    // --- frictionless particles keep no tangential history ----------------------------
    for friction in [0.0, 0.3] {
        let s = scene::from_str(
            include_str!("../scenes/granular_gas.toml"),
            Path::new("granular_gas.toml"),
            &[
                "particles.volume_fraction=0.3".to_string(),
                format!("contact.friction={friction}"),
                "output.directory=\"out/unused\"".into(),
            ],
        )
        .unwrap();
        let mut dem = s.build_dem().unwrap();
        dem.run_steps(300);
        let (contacts, histories) = (dem.stats.pair_contacts, dem.neighbors.contact_count());
        println!("friction {friction}: {contacts} contacts, {histories} stored tangential springs");
        assert!(contacts > 0);
        if friction == 0.0 {
            assert_eq!(histories, 0, "frictionless contacts must not store springs");
            assert!(s.summary().contains("frictionless: no tangential history"));
        } else {
            // a half neighbour list: one spring per contact, kept by the pair's lower slot
            assert_eq!(histories, contacts, "one spring per contact");
        }
    }
}
