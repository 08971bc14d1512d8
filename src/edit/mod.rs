//! Part editing: the editable [`PartSet`], a loaded [`ShapeModel`] that decodes, generates and
//! inverts part sets, the part operations (transforms, mixing, interpolation targets), and the
//! [`ModelWorker`] that shares one model between concurrent jobs.
//!
//! Architecture invariant: reads checkpoints and part-set files but writes nothing; callers
//! decide where part sets and meshes go.

pub mod decode;
pub mod error;
mod lanes;
pub mod ops;
pub mod part_set;
pub mod shape_model;
pub mod sources;
pub mod worker;

pub use decode::{Coloring, PreparedShape};
pub use error::{EditError, WorkerError};
pub use ops::{
    Affine, MIRROR_TWIN_TOLERANCE, add, centroid, interpolation_target, remove, replace,
    select_labelled, select_where, transform, twin,
};
pub use part_set::{Part, PartOrigin, PartSet, PartSetFileError};
pub use shape_model::ShapeModel;
pub use worker::{ModelWorker, WorkerStats};
