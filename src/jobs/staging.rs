//! Staging folders: an attempt writes its artifacts into `OUTPUT/.staging-JOB-FENCE/`, and they
//! move into `OUTPUT` only when the job succeeds. The runner makes, publishes and discards
//! them; the store removes the ones a killed last attempt left.

use super::JobId;
use crate::recipe::Artifact;
use std::path::{Path, PathBuf};

/// The staging folder of attempt `fence` of `job`.
pub(super) fn staging_folder(output: &Path, job: JobId, fence: i64) -> PathBuf {
    output.join(format!("{}{fence}", staging_prefix(job)))
}

fn staging_prefix(job: JobId) -> String {
    format!(".staging-{job}-")
}

/// Removes staging folders that earlier attempts of `job` left behind (the next attempt does
/// this, and so does the store when it fails or cancels a job whose worker stopped).
pub(super) fn remove_stale_staging(output: &Path, job: JobId) -> std::io::Result<()> {
    let Ok(entries) = std::fs::read_dir(output) else {
        return Ok(());
    };
    for e in entries {
        let e = e?;
        if e.file_name()
            .to_string_lossy()
            .starts_with(&staging_prefix(job))
        {
            std::fs::remove_dir_all(e.path())?;
        }
    }
    Ok(())
}

/// Moves every staged artifact into the output folder, then removes the staging folder.
pub(super) fn publish(
    staging: &Path,
    output: &Path,
    artifacts: &[Artifact],
) -> std::io::Result<()> {
    for a in artifacts {
        let to = output.join(&a.name);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::rename(staging.join(&a.name), &to)?;
    }
    // A run that wrote nothing made no staging folder.
    match std::fs::remove_dir_all(staging) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}
