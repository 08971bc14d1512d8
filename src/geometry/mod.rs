//! Geometry kernel: meshes, Gaussians, sampling, winding numbers, marching cubes and the
//! distances between shapes.
//!
//! Architecture invariant: no IO and no neural-network code here; everything is plain data in,
//! plain data out, so every later layer can rely on it.

pub mod closest;
pub mod extraction;
pub mod gaussian;
pub mod marching_cubes;
pub mod mesh;
pub mod rng;
pub mod sampling;
pub mod solidify;
pub mod surface_distance;
pub mod winding;

pub use extraction::{
    ExtractionStats, MAX_VERTEX_STEPS, RefineOptions, extract_coarse_to_fine,
    extract_labelled_coarse_to_fine,
};
pub use gaussian::{BoxFit, FitAxes, Gaussian, mixture_log_likelihood};
pub use marching_cubes::{GridSpec, extract_cells, marching_cubes};
pub use mesh::{MeshError, Normalization, TriMesh, part_color};
pub use rng::SeededRng;
pub use solidify::{Repairs, Solid, SolidifyOptions};
pub use surface_distance::{
    ComparisonOptions, MeshComparison, OrientedPoints, SurfaceDistances, chamfer, compare_meshes,
    earth_movers, surface_distances,
};
pub use winding::WindingNumberTree;
