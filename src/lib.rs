//! spaghetti: part-aware neural implicit shape editing.
//!
//! Modules follow the data flow, each depending only on those before it:
//! [`limits`] (the budget every layer checks) → [`geometry`] (meshes, Gaussians, winding numbers, marching cubes) → [`mesh_io`] (reading and
//! writing mesh files) → [`render`] (CPU previews) → [`data`] (procedural shapes and training
//! samples). The `spaghetti` binary's `cli` sits on top.
#![deny(missing_docs)]

pub mod checkpoint;
pub mod data;
pub mod edit;
pub mod eval;
pub mod geometry;
pub mod histogram;
pub mod jobs;
pub mod limits;
pub mod mesh_io;
pub mod model;
pub mod peers;
pub mod recipe;
pub mod render;
pub mod server;
