//! [`RecipeHost`]: what a running recipe reports to, and the shapes it can load and save by
//! name. The job layer implements it over its store; the recipe layer knows nothing of SQL.

use crate::limits::LimitError;
use serde::Serialize;

/// One operation a recipe ran, for the audit log.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Operation {
    /// The recipe function (`invert`, `translate`, `export`, ...).
    pub name: String,
    /// Its arguments (selections, vectors, seeds, options, file paths).
    pub args: serde_json::Value,
    /// Content hashes (SHA-256) of the shapes and files it read.
    pub inputs: Vec<String>,
    /// Content hashes of the shapes and files it produced.
    pub outputs: Vec<String>,
    /// Wall-clock milliseconds.
    pub millis: f64,
}

/// A finished output file in the job's output folder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Artifact {
    /// Name relative to the output folder (`mixed.glb`).
    pub name: String,
    /// SHA-256 of the bytes, hex.
    pub sha256: String,
    /// Size in bytes.
    pub bytes: u64,
    /// Media type (`model/gltf-binary`, `image/png`, ...).
    pub media_type: String,
}

/// A shape stored under a name by an earlier recipe.
#[derive(Clone, Debug)]
pub struct StoredShape {
    /// The `.spgp` bytes.
    pub bytes: Vec<u8>,
    /// Their SHA-256, hex.
    pub sha256: String,
}

/// Why the host refused a report or a request.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// This attempt no longer owns its job (the lease expired and another attempt took it
    /// over): the run stops, and what happens to the job is the new owner's business, not a
    /// failure of the recipe.
    #[error("this attempt lost its lease on the job")]
    LeaseLost,
    /// The attempt reached a limit of its budget (events, log bytes): the recipe's failure.
    #[error(transparent)]
    Limit(#[from] LimitError),
    /// No shape is saved under the name: the recipe's failure.
    #[error("no shape is saved under the name '{0}'")]
    NoSuchShape(String),
    /// The store could not record it (a full disk, a broken database): not the recipe's
    /// failure, so the job may be tried again.
    #[error("the job store failed: {0}")]
    Store(String),
}

/// The recipe's outside world. Every method may refuse ([`HostError`]); the recipe then stops.
pub trait RecipeHost: Send + Sync {
    /// Records an operation.
    fn operation(&self, op: &Operation) -> Result<(), HostError>;
    /// Records a log line (also what the script prints).
    fn log(&self, message: &str) -> Result<(), HostError>;
    /// Records progress in `[0, 1]` with a message.
    fn progress(&self, fraction: f64, message: &str) -> Result<(), HostError>;
    /// Records a finished artifact.
    fn artifact(&self, artifact: &Artifact) -> Result<(), HostError>;
    /// Loads the newest shape saved under `name`.
    fn load_shape(&self, name: &str) -> Result<StoredShape, HostError>;
    /// Saves a shape (`.spgp` bytes) under `name`; its lineage is this job.
    fn save_shape(&self, name: &str, shape: &StoredShape) -> Result<(), HostError>;
}
