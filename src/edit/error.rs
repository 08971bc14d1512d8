//! [`EditError`]: what the edit operations and the decoder refuse, shared by `ops` and
//! `shape_model` (neither depends on the other for it); [`WorkerError`]: why a call that may
//! be cancelled (inversion, meshing through the model worker) did not finish.

/// Why an edit or decode cannot run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EditError {
    /// The part set was made with another model.
    #[error("part set belongs to model {found}, not to the loaded model {expected}")]
    ModelMismatch {
        /// The loaded model.
        expected: String,
        /// The part set's model.
        found: String,
    },
    /// A part set without parts cannot be decoded.
    #[error("part set has no parts")]
    Empty,
    /// Surface codes of the wrong width.
    #[error("part codes have width {found}, the model expects {expected}")]
    CodeWidth {
        /// The model's `dim_h`.
        expected: usize,
        /// The part set's width.
        found: usize,
    },
    /// Blended part sets must have the same number of parts.
    #[error("attention blend needs equal part counts, got {0:?}")]
    BlendMismatch(Vec<usize>),
    /// An index outside the part set or training set.
    #[error("index {index} is out of range (there are {len})")]
    OutOfRange {
        /// The bad index.
        index: usize,
        /// How many there are.
        len: usize,
    },
    /// A map without an inverse where one is needed.
    #[error("the map is singular (determinant {0})")]
    Singular(f32),
    /// Training samples that do not fit the model's training shapes.
    #[error("training samples: {0}")]
    Samples(String),
    /// Invalid extraction options.
    #[error(transparent)]
    Refine(#[from] crate::geometry::extraction::RefineOptionsError),
}

/// Why a call that may be cancelled did not finish.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The caller's token was cancelled.
    #[error("cancelled")]
    Cancelled,
    /// The operation itself failed.
    #[error(transparent)]
    Edit(#[from] EditError),
    /// The model could not be loaded for inversion.
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
    /// The operation panicked (a bug); the process goes on.
    #[error("{0}")]
    Panicked(String),
}
