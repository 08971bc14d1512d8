//! spaghetti: part-aware neural implicit shape editing.
//!
//! Modules follow the data flow, each depending only on those before it (ARCHITECTURE.md has
//! the map): [`limits`] and [`bundled`] (what every layer checks, what the binary carries) →
//! [`geometry`] → [`mesh_io`] → [`render`] → [`data`] → [`model`] → [`checkpoint`] → [`edit`]
//! → [`eval`] → [`recipe`] → [`jobs`] → [`server`]. The `spaghetti` binary's `cli` sits on top.
#![deny(missing_docs)]

pub mod bundled;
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
