//! Sample preparation for any folder of meshes (nested folders too, ShapeNet's layout among
//! them): turn to y-up and front +z, normalise, make solid ([`Solid`]: closed meshes by the fast
//! winding number, open ones repaired and their sheets thickened), draw interior, uniform and
//! near-surface points, label them, and store one `.spgs` file per shape. Parallel over
//! shapes, resumable (finished shapes are skipped), and a mesh that cannot be used is reported
//! and skipped.

use super::dataset::record_path;
use super::samples::{SampleHeader, ShapeSamples, UNKNOWN_PART};
use super::synth::PrimitiveRecord;
use crate::geometry::sampling::{SurfaceSampler, perturb, rejection_interior, uniform_cube};
use crate::geometry::{SeededRng, Solid, SolidifyOptions, TriMesh, WindingNumberTree};
use crate::limits::{Budget, CancelToken};
use crate::mesh_io::{self, MeshFormat};
use glam::{Mat3, Vec3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How many points of each kind to draw per shape.
#[derive(Clone, Debug, PartialEq)]
pub struct PrepareOptions {
    /// Interior points (for the GMM loss).
    pub interior: usize,
    /// Uniform points in `[-1, 1]^3`.
    pub uniform: usize,
    /// Near-surface points per sigma.
    pub near: usize,
    /// Near-surface standard deviations (the paper uses 0.01 and 0.02).
    pub sigmas: Vec<f32>,
    /// Seed; each shape's stream is derived from it and the file name.
    pub seed: u64,
    /// The files' up axis (turned to y).
    pub up: UpAxis,
    /// The direction the files' shapes face (turned to +z about the up axis).
    pub front: Front,
    /// How open meshes are made solid.
    pub solidify: SolidifyOptions,
    /// What the point buffers may take (checked before sampling).
    pub budget: Budget,
    /// Stops the preparation between its stages (reading, solidifying, labelling, sampling the
    /// interior) when cancelled.
    pub cancel: CancelToken,
}

/// A mesh file's up axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum UpAxis {
    /// y up (ours, ShapeNet's).
    #[default]
    Y,
    /// z up (most CAD and DCC exports).
    Z,
}

/// The direction a mesh file's shapes face, after the up axis is turned to y.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Front {
    /// +z (ours).
    #[default]
    #[value(name = "+z")]
    PlusZ,
    /// -z.
    #[value(name = "-z")]
    MinusZ,
    /// +x.
    #[value(name = "+x")]
    PlusX,
    /// -x.
    #[value(name = "-x")]
    MinusX,
}

impl PrepareOptions {
    /// The rotation from file coordinates to ours: up to y, then front to +z about y.
    pub fn orientation(&self) -> Mat3 {
        let up = match self.up {
            UpAxis::Y => Mat3::IDENTITY,
            // (x, y, z) -> (x, z, -y): z up becomes y up, and y (depth) becomes -z.
            UpAxis::Z => Mat3::from_cols(Vec3::X, -Vec3::Z, Vec3::Y),
        };
        let quarter = std::f32::consts::FRAC_PI_2;
        let turn = match self.front {
            Front::PlusZ => Mat3::IDENTITY,
            Front::MinusZ => Mat3::from_rotation_y(2.0 * quarter),
            Front::PlusX => Mat3::from_rotation_y(-quarter),
            Front::MinusX => Mat3::from_rotation_y(quarter),
        };
        turn * up
    }
}

impl Default for PrepareOptions {
    /// Counts sized for CPU training: 8192 of each kind.
    fn default() -> Self {
        Self {
            interior: 8192,
            uniform: 8192,
            near: 8192,
            sigmas: vec![0.01, 0.02],
            seed: 0,
            up: UpAxis::Y,
            front: Front::PlusZ,
            solidify: SolidifyOptions::default(),
            budget: Budget::default(),
            cancel: CancelToken::new(),
        }
    }
}

/// Bytes a sample point takes while it is made: position, occupancy, label, and the candidate
/// it was drawn from.
const BYTES_PER_POINT: u64 = 32;

impl PrepareOptions {
    /// Checks the options: at least one interior point, every sigma a positive, finite
    /// standard deviation, and the points within the memory budget.
    pub fn check(&self) -> Result<(), String> {
        if self.interior == 0 {
            return Err(
                "--interior: at least one interior point is needed (for the GMM loss)".into(),
            );
        }
        let thickness = self.solidify.sheet_thickness;
        if !(thickness.is_finite() && thickness > 0.0 && thickness < 0.5) {
            return Err(format!(
                "--sheet-thickness: {thickness} is not a thickness between 0 and 0.5"
            ));
        }
        if let Some(bad) = self.sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(format!(
                "--sigmas: {bad} is not a positive standard deviation"
            ));
        }
        let points = [self.interior, self.uniform]
            .into_iter()
            .chain(self.sigmas.iter().map(|_| self.near))
            .fold(0u64, |sum, n| sum.saturating_add(n as u64));
        self.budget
            .check_buffer(
                "--interior, --uniform and --near (the points of one shape)",
                points,
                BYTES_PER_POINT,
            )
            .map_err(|e| e.to_string())
    }
}

/// The outcome for one input mesh.
#[derive(Clone, Debug, PartialEq)]
pub enum ShapeOutcome {
    /// Prepared in this run.
    Prepared(SampleHeader),
    /// Already prepared by an earlier run.
    Skipped(SampleHeader),
    /// Could not be used; the message names the file and the problem.
    Failed(String),
}

/// A mesh file found under an input folder, with the shape's name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MeshInput {
    /// The file.
    pub path: PathBuf,
    /// Path relative to the input folder (what the shape's random stream derives from).
    pub relative: String,
    /// The shape's name: the file stem for a file directly in the folder; in a ShapeNet
    /// layout (`ID/models/model_normalized.obj`, or `ID/model.obj`) the folder `ID`;
    /// otherwise the relative path without extension, folders joined by `-`.
    pub name: String,
}

/// Why a folder of meshes cannot be listed.
#[derive(Debug, thiserror::Error)]
pub enum ListError {
    /// A folder could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Two files would give shapes of one name.
    #[error("{first} and {second} would both be shape '{name}'")]
    SameName {
        /// The name.
        name: String,
        /// One file.
        first: PathBuf,
        /// The other.
        second: PathBuf,
    },
}

/// Mesh files under `root`, at any depth (sorted by relative path; sidecar files, unknown
/// extensions, hidden entries and links to folders ignored), named as [`MeshInput::name`].
pub fn find_meshes(root: &Path) -> Result<Vec<MeshInput>, ListError> {
    let mut found = Vec::new();
    let mut folders = vec![root.to_path_buf()];
    while let Some(dir) = folders.pop() {
        let entries = std::fs::read_dir(&dir).map_err(|source| ListError::Io {
            path: dir.clone(),
            source,
        })?;
        for entry in entries.filter_map(|e| e.ok()) {
            let path = entry.path();
            let hidden = entry.file_name().to_string_lossy().starts_with('.');
            let Ok(kind) = entry.file_type() else {
                continue;
            };
            if hidden {
                continue;
            }
            if kind.is_dir() {
                folders.push(path);
            } else if path.is_file() && MeshFormat::from_path(&path).is_some() {
                found.push(path);
            }
        }
    }
    let mut inputs: Vec<MeshInput> = found
        .into_iter()
        .map(|path| {
            let relative: Vec<String> = path
                .strip_prefix(root)
                .unwrap_or(&path)
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let n = relative.len();
            let name = if n >= 3 && relative[n - 2] == "models" && stem == "model_normalized" {
                relative[n - 3].clone()
            } else if n >= 2 && stem == "model" {
                relative[n - 2].clone()
            } else {
                let mut parts = relative[..n - 1].to_vec();
                parts.push(stem);
                parts.join("-")
            };
            MeshInput {
                path,
                relative: relative.join("/"),
                name,
            }
        })
        .collect();
    inputs.sort_by(|a, b| a.relative.cmp(&b.relative));
    let mut seen: std::collections::HashMap<String, PathBuf> = Default::default();
    for input in &inputs {
        if let Some(first) = seen.insert(input.name.clone(), input.path.clone()) {
            return Err(ListError::SameName {
                name: input.name.clone(),
                first,
                second: input.path.clone(),
            });
        }
    }
    Ok(inputs)
}

/// Mesh files under `root` at any depth, sorted ([`find_meshes`] without the names).
pub fn list_meshes(root: &Path) -> Result<Vec<PathBuf>, ListError> {
    Ok(find_meshes(root)?.into_iter().map(|m| m.path).collect())
}

/// Path of the sample file for a shape name.
pub fn sample_path(out: &Path, name: &str) -> PathBuf {
    out.join(format!("{name}.spgs"))
}

/// Stable 64-bit hash of a name (FNV-1a), to derive per-shape seeds independent of order.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Prepares every mesh in `inputs` into `out`, calling `progress` after each shape.
pub fn prepare_all(
    inputs: &[MeshInput],
    out: &Path,
    options: &PrepareOptions,
    progress: impl Fn(&MeshInput, &ShapeOutcome) + Sync,
) -> Vec<ShapeOutcome> {
    inputs
        .par_iter()
        .with_max_len(1)
        .map(|input| {
            let target = sample_path(out, &input.name);
            let outcome = match ShapeSamples::read_header(&target) {
                Ok(header) => ShapeOutcome::Skipped(header),
                Err(_) => match prepare_shape(&input.path, &input.relative, options) {
                    Ok(samples) => match mesh_io::write_atomically(&target, &samples.to_bytes()) {
                        Ok(()) => ShapeOutcome::Prepared(samples.header),
                        Err(e) => ShapeOutcome::Failed(format!("{}: {e}", target.display())),
                    },
                    Err(message) => ShapeOutcome::Failed(message),
                },
            };
            progress(input, &outcome);
            outcome
        })
        .collect()
}

/// Labels for interior points from the mesh's face labels: the part whose faces wind around
/// the point most.
fn interior_parts_from_faces(mesh: &TriMesh, points: &[[f32; 3]]) -> Vec<u8> {
    let parts: Vec<(u16, WindingNumberTree)> = mesh
        .split_by_part()
        .into_iter()
        .map(|(label, sub)| (label, WindingNumberTree::new(&sub)))
        .collect();
    points
        .par_iter()
        .map(|&p| {
            parts
                .iter()
                .map(|(label, tree)| (*label, tree.winding_number(p)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map_or(UNKNOWN_PART, |(l, _)| l.min(254) as u8)
        })
        .collect()
}

/// Prepares one mesh, its random stream derived from its file name; the error message names
/// the file and the problem (or the option, when [`PrepareOptions::check`] fails).
pub fn prepare_one(path: &Path, options: &PrepareOptions) -> Result<ShapeSamples, String> {
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    prepare_shape(path, &name, options)
}

/// Prepares one mesh whose random stream derives from `key` (its path relative to the input
/// folder; for a file directly in it, the file name).
pub fn prepare_shape(
    path: &Path,
    key: &str,
    options: &PrepareOptions,
) -> Result<ShapeSamples, String> {
    options.check()?;
    let stopped = || {
        if options.cancel.is_cancelled() {
            Err(format!("{}: stopped (cancelled)", path.display()))
        } else {
            Ok(())
        }
    };
    let start = Instant::now();
    let mut mesh = mesh_io::read_mesh(path).map_err(|e| e.to_string())?;
    stopped()?;
    let orientation = options.orientation();
    if orientation != Mat3::IDENTITY {
        for p in &mut mesh.positions {
            *p = (orientation * Vec3::from(*p)).to_array();
        }
    }
    let record: Option<PrimitiveRecord> = match mesh_io::read_regular_file(&record_path(path)) {
        Ok(bytes) => Some(
            serde_json::from_slice(&bytes)
                .map_err(|e| format!("{}: {e}", record_path(path).display()))?,
        ),
        Err(_) => None,
    };
    let watertight = mesh.is_watertight();
    let normalization = mesh.normalize(0.9);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let seed = options.seed ^ name_hash(key);
    let mut rng = SeededRng::new(seed);
    let solid = Solid::new(&mesh, &options.solidify);
    stopped()?;
    // Sample coordinates back to the file's: undo the normalisation, then the turn.
    let to_source =
        |p: [f32; 3]| (orientation.transpose() * Vec3::from(normalization.invert(p))).to_array();

    let mut points = uniform_cube(options.uniform, 1.0, &mut rng);
    let sampler = SurfaceSampler::new(&mesh);
    for &sigma in &options.sigmas {
        let mut near = sampler.points(options.near, &mut rng);
        perturb(&mut near, sigma, &mut rng);
        points.extend(near);
    }
    let labels: Vec<u8> = solid.inside(&points).into_iter().map(u8::from).collect();
    stopped()?;

    let (lo, hi) = mesh.bounds().expect("a validated mesh has vertices");
    let interior = rejection_interior(
        options.interior,
        lo,
        hi,
        &mut rng,
        options.interior.max(1000) * 2000,
        |c| solid.inside(c),
    )
    .ok_or_else(|| {
        format!(
            "{}: no interior found (the mesh encloses no volume)",
            path.display()
        )
    })?;
    let (interior_parts, part_names) = match (&record, &mesh.face_parts) {
        (Some(r), _) => (
            interior
                .iter()
                .map(|&p| r.part_at(to_source(p)).map_or(UNKNOWN_PART, |l| l as u8))
                .collect(),
            r.part_names.clone(),
        ),
        (None, Some(_)) => (
            interior_parts_from_faces(&mesh, &interior),
            mesh.part_names.clone(),
        ),
        (None, None) => (vec![UNKNOWN_PART; interior.len()], Vec::new()),
    };
    let exact_agreement = record.as_ref().map(|r| {
        let agree = points
            .par_iter()
            .zip(&labels)
            .filter(|(p, l)| r.contains(to_source(**p)) == (**l == 1))
            .count();
        agree as f64 / points.len().max(1) as f64
    });
    let inside_fraction = labels[..options.uniform]
        .iter()
        .filter(|&&l| l == 1)
        .count() as f64
        / options.uniform.max(1) as f64;
    let header = SampleHeader {
        version: 1,
        source: name,
        normalization,
        orientation: orientation.transpose().to_cols_array_2d(),
        repairs: solid.repairs,
        interior: interior.len(),
        uniform: options.uniform,
        near: vec![options.near; options.sigmas.len()],
        sigmas: options.sigmas.clone(),
        part_names,
        seed,
        faces: mesh.faces.len(),
        watertight,
        inside_fraction,
        exact_agreement,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok(ShapeSamples {
        header,
        interior,
        interior_parts,
        points,
        labels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_without_interior_or_with_a_bad_sigma_are_rejected() {
        assert_eq!(PrepareOptions::default().check(), Ok(()));
        for sigmas in [vec![0.0], vec![0.01, f32::NAN], vec![-0.02]] {
            let options = PrepareOptions {
                sigmas,
                ..PrepareOptions::default()
            };
            assert!(options.check().unwrap_err().starts_with("--sigmas: "));
        }
        let options = PrepareOptions {
            interior: 0,
            ..PrepareOptions::default()
        };
        assert!(options.check().unwrap_err().starts_with("--interior: "));
        let err = prepare_one(Path::new("examples/chairs/chair_00000.ply"), &options).unwrap_err();
        assert!(err.starts_with("--interior: "), "{err}");
    }

    #[test]
    fn a_cancelled_preparation_stops() {
        let options = PrepareOptions::default();
        options.cancel.cancel();
        let err = prepare_one(Path::new("examples/chairs/chair_00000.ply"), &options).unwrap_err();
        assert!(err.contains("stopped (cancelled)"), "{err}");
    }

    #[test]
    fn point_counts_over_the_memory_budget_are_refused_before_sampling() {
        // 1e11 interior points aborted the process on allocation.
        let options = PrepareOptions {
            interior: 100_000_000_000,
            ..PrepareOptions::default()
        };
        let err = prepare_one(Path::new("examples/chairs/chair_00000.ply"), &options).unwrap_err();
        assert!(err.contains("--max-memory-mb"), "{err}");
    }
}
