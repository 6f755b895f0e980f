//! `[output]`: where a run writes and how often (series, VTK, snapshots, checkpoints).

use super::file::OutputFile;
use super::{positive, OutputSpec, SceneError, Source};
use std::path::PathBuf;

pub(super) fn resolve(o: &OutputFile, src: &Source, steps: u64, dem_step: f64) -> Result<OutputSpec, SceneError> {
    let stem = src.file.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "scene".into());
    let directory = match &o.directory {
        None => PathBuf::from("out").join(stem),
        Some(d) if d.trim().is_empty() => {
            return Err(src.error(
                "output.directory",
                format!("{d:?}"),
                "must name a directory (\".\" for the current one)",
            ))
        }
        Some(d) => PathBuf::from(d),
    };
    let vtk_interval = o.vtk_interval.map(|v| positive(src, "output.vtk_interval", v)).transpose()?;
    let checkpoint_interval = match o.checkpoint_interval {
        Some(v) => positive(src, "output.checkpoint_interval", v)?,
        None => (steps as f64 * dem_step / 10.0).max(dem_step),
    };
    let series_interval = match o.series_interval {
        Some(v) => positive(src, "output.series_interval", v)?,
        None => (steps as f64 * dem_step / 100.0).max(dem_step),
    };
    let snapshot_interval = o.snapshot_interval.map(|v| positive(src, "output.snapshot_interval", v)).transpose()?;
    Ok(OutputSpec { directory, vtk_interval, series_interval, checkpoint_interval, snapshot_interval })
}

impl super::Scene {
    /// The output directory must be one a run can write: an existing directory, or one
    /// that can be created under the nearest existing directory. Checked by writing (and
    /// removing) a temporary file there, so permissions, read-only mounts and a path
    /// through a file are found before any work starts, naming the path and the key.
    pub fn check_output_directory(&self) -> Result<(), SceneError> {
        let dir = &self.output.directory;
        let err = |message: String| SceneError {
            file: self.source.clone(),
            key: Some("output.directory".into()),
            value: Some(super::error::shown(&format!("{:?}", dir.display().to_string()))),
            location: None,
            message,
        };
        let mut existing = dir.as_path();
        while !existing.as_os_str().is_empty() && std::fs::symlink_metadata(existing).is_err() {
            existing = existing.parent().unwrap_or(std::path::Path::new(""));
        }
        let existing = if existing.as_os_str().is_empty() { std::path::Path::new(".") } else { existing };
        let meta =
            std::fs::metadata(existing).map_err(|e| err(format!("cannot inspect {}: {e}", existing.display())))?;
        if !meta.is_dir() {
            return Err(err(if existing == dir.as_path() {
                format!("{} is a file, not a directory", existing.display())
            } else {
                format!("lies under {}, which is a file, not a directory", existing.display())
            }));
        }
        tempfile::tempfile_in(existing).map(drop).map_err(|e| {
            err(if existing == dir.as_path() {
                format!("cannot write in {}: {e}", existing.display())
            } else {
                format!("cannot be created: cannot write in {}: {e}", existing.display())
            })
        })
    }
}
