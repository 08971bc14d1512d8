//! Shape quality as the paper measures it: inversion of meshes the model has not seen
//! (Chamfer, EMD, accuracy, F-score, IoU, normal consistency, pieces, closedness; Table 2),
//! generation against a reference set (JSD, MMD, COV, 1-NNA with CD and EMD; Table 3) and a
//! battery of edits (pieces, closedness, symmetry, the mixing measures of Table 5, part
//! consistency); and probes of how decodes follow their Gaussians (`probes`). Reports are plain serialisable values; the CLI writes them.

pub mod edits;
pub mod generation;
pub mod inversion;
pub mod probes;

use crate::checkpoint::CheckpointError;
use crate::edit::{EditError, PartSetFileError};
use crate::mesh_io::MeshIoError;

/// Why an evaluation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Nothing to evaluate.
    #[error("no shapes to evaluate")]
    NoShapes,
    /// Bad options; the message names the option.
    #[error("{0}")]
    Options(String),
    /// A mesh could not be read.
    #[error(transparent)]
    Mesh(#[from] MeshIoError),
    /// A part set file could not be read.
    #[error(transparent)]
    PartSet(#[from] PartSetFileError),
    /// Loading the model failed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Decoding failed.
    #[error(transparent)]
    Edit(#[from] EditError),
    /// An inversion did not finish.
    #[error(transparent)]
    Inversion(#[from] crate::edit::WorkerError),
}

/// Mean and median of a set of values.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Arithmetic mean (0 for no values).
    pub mean: f64,
    /// Median (the mean of the two middle values for an even count; 0 for no values).
    pub median: f64,
}

impl Summary {
    /// Summarises `values`.
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self {
                mean: 0.0,
                median: 0.0,
            };
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        Self {
            mean: values.iter().sum::<f64>() / n as f64,
            median,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summaries_of_odd_even_and_empty_sets() {
        assert_eq!(
            Summary::of(&[3.0, 1.0, 2.0]),
            Summary {
                mean: 2.0,
                median: 2.0
            }
        );
        assert_eq!(Summary::of(&[4.0, 1.0, 2.0, 9.0]).median, 3.0);
        assert_eq!(Summary::of(&[4.0, 1.0, 2.0, 9.0]).mean, 4.0);
        assert_eq!(Summary::of(&[]).mean, 0.0);
    }
}
