//! Writing a procedural data set to a folder: one binary PLY mesh (with face part labels) and
//! one `*.parts.json` primitive record per shape, a `manifest.json`, and a contact sheet PNG.

use super::synth::{Category, ProceduralShape, StyleFilter};
use crate::geometry::SeededRng;
use crate::mesh_io::{self, MeshIoError};
use crate::render;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Failure to write a data set.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or folder could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A mesh could not be written.
    #[error(transparent)]
    Mesh(#[from] MeshIoError),
    /// The style filter names a style the category does not have, or leaves none.
    #[error("{0}")]
    Styles(String),
}

/// What a synthesised folder holds (`manifest.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Category.
    pub category: Category,
    /// Data-set seed.
    pub seed: u64,
    /// Index of the first shape.
    #[serde(default)]
    pub first: u64,
    /// Number of shapes.
    pub count: u64,
    /// Part names by label.
    pub part_names: Vec<String>,
    /// Mesh file names, in index order.
    pub meshes: Vec<String>,
    /// Style summary per shape.
    pub styles: Vec<String>,
    /// The styles drawn from (all when empty).
    #[serde(default)]
    pub filter: StyleFilter,
    /// Whether the meshes are crossovers (`BASE+DONOR.ply`: each base on its donor's legs).
    #[serde(default)]
    pub crossovers: bool,
}

/// File stem of shape `index`.
pub fn shape_stem(category: Category, index: u64) -> String {
    format!("{}_{index:05}", category.name())
}

/// The primitive record path that belongs to a mesh path (`x.ply` -> `x.parts.json`).
pub fn record_path(mesh: &Path) -> PathBuf {
    mesh.with_extension("parts.json")
}

/// Salt of the stream that draws each crossover's donor.
const DONOR_STREAM: u64 = 0x444f_4e4f_5253;

/// How many draws a crossover gets to find a donor of its base's style.
const DONOR_DRAWS: usize = 64;

/// Generates shapes `first..first + count` of `category` with `seed`, in the styles `filter`
/// lets through, into `out` (created if missing), with a contact sheet of the first `sheet` of
/// them. With `crossovers`, each shape is written on the legs of another shape of the set
/// instead ([`ProceduralShape::crossover`], the donor drawn from the seed; named
/// `BASE+DONOR.ply`), and a shape whose style has no crossover, or that finds no donor of
/// its style, is left out. Returns the manifest.
#[allow(clippy::too_many_arguments)]
pub fn write_dataset(
    category: Category,
    first: u64,
    count: u64,
    seed: u64,
    filter: &StyleFilter,
    out: &Path,
    sheet: usize,
    crossovers: bool,
) -> Result<Manifest, DatasetError> {
    let styles = filter.styles(category).map_err(DatasetError::Styles)?;
    if crossovers && !styles.iter().any(|s| s.crosses()) {
        let crossing: Vec<String> = Category::ALL
            .iter()
            .flat_map(|c| {
                c.styles()
                    .iter()
                    .filter(|s| s.crosses())
                    .map(move |s| (c, s))
            })
            .map(|(c, s)| format!("{} {}", s.name, c.name()))
            .collect();
        return Err(DatasetError::Styles(format!(
            "no style of the set has crossovers (only {} shapes do)",
            crossing.join(", ")
        )));
    }
    let generate = |index| ProceduralShape::generate_from(category, seed, index, &styles);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DatasetError::Io { path, source }
    };
    // The shape to write for `index` and its file stem, if any.
    let shape_for = |index: u64| -> Option<(String, ProceduralShape)> {
        let shape = generate(index);
        let stem = shape_stem(category, index);
        if !crossovers {
            return Some((stem, shape));
        }
        let mut draw = SeededRng::derived(seed ^ DONOR_STREAM, index);
        (0..DONOR_DRAWS).find_map(|_| {
            let donor = first + u64::from(draw.int(0, (count - 1) as u32));
            let crossed = (donor != index).then(|| shape.crossover(&generate(donor)))??;
            Some((format!("{stem}+{}", shape_stem(category, donor)), crossed))
        })
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let shapes: Vec<(String, ProceduralShape)> = (first..first + count)
        .into_par_iter()
        .filter_map(shape_for)
        .map(|(stem, shape)| {
            let name = format!("{stem}.ply");
            let mesh_path = out.join(&name);
            mesh_io::write_mesh(&mesh_path, &shape.mesh())?;
            let record = serde_json::to_vec_pretty(&shape.record()).expect("records serialise");
            let rp = record_path(&mesh_path);
            mesh_io::write_atomically(&rp, &record).map_err(io(&rp))?;
            Ok((name, shape))
        })
        .collect::<Result<_, DatasetError>>()?;
    let manifest = Manifest {
        category,
        seed,
        first,
        count: shapes.len() as u64,
        part_names: category
            .part_names()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        meshes: shapes.iter().map(|(n, _)| n.clone()).collect(),
        styles: shapes.iter().map(|(_, s)| s.style.clone()).collect(),
        filter: filter.clone(),
        crossovers,
    };
    let path = out.join("manifest.json");
    mesh_io::write_atomically(
        &path,
        &serde_json::to_vec_pretty(&manifest).expect("manifest serialises"),
    )
    .map_err(io(&path))?;
    if sheet > 0 && !shapes.is_empty() {
        let meshes: Vec<_> = shapes.iter().take(sheet).map(|(_, s)| s.mesh()).collect();
        let columns = (meshes.len() as f64).sqrt().ceil() as u32;
        let path = out.join("contact_sheet.png");
        render::contact_sheet(&meshes, columns, 256)
            .save_png(&path)
            .map_err(io(&path))?;
    }
    Ok(manifest)
}
