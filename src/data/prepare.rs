//! Sample preparation for any folder of meshes: normalise, draw interior, uniform and
//! near-surface points, label them by the fast winding number, and store one `.spgs` file per
//! shape. Parallel over shapes, resumable (finished shapes are skipped), and a mesh that cannot
//! be used is reported and skipped.

use super::dataset::record_path;
use super::samples::{SampleHeader, ShapeSamples, UNKNOWN_PART};
use super::synth::PrimitiveRecord;
use crate::geometry::sampling::{SurfaceSampler, perturb, rejection_interior, uniform_cube};
use crate::geometry::{SeededRng, TriMesh, WindingNumberTree};
use crate::mesh_io::{self, MeshFormat};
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
        }
    }
}

impl PrepareOptions {
    /// Checks the options: at least one interior point, and every sigma a positive, finite
    /// standard deviation.
    pub fn check(&self) -> Result<(), String> {
        if self.interior == 0 {
            return Err(
                "interior: at least one interior point is needed (for the GMM loss)".into(),
            );
        }
        match self.sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            Some(bad) => Err(format!(
                "sigmas: {bad} is not a positive standard deviation"
            )),
            None => Ok(()),
        }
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

/// Input meshes in a folder (sorted; sidecar files and unknown extensions ignored).
pub fn list_meshes(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && MeshFormat::from_path(p).is_some())
        .collect();
    files.sort();
    Ok(files)
}

/// Path of the sample file for an input mesh.
pub fn sample_path(out: &Path, mesh: &Path) -> PathBuf {
    let stem = mesh
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.join(format!("{stem}.spgs"))
}

/// Stable 64-bit hash of a name (FNV-1a), to derive per-shape seeds independent of order.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Prepares every mesh in `inputs` into `out`, calling `progress` after each shape.
pub fn prepare_all(
    inputs: &[PathBuf],
    out: &Path,
    options: &PrepareOptions,
    progress: impl Fn(&Path, &ShapeOutcome) + Sync,
) -> Vec<ShapeOutcome> {
    inputs
        .par_iter()
        .with_max_len(1)
        .map(|path| {
            let target = sample_path(out, path);
            let outcome = match ShapeSamples::read_header(&target) {
                Ok(header) => ShapeOutcome::Skipped(header),
                Err(_) => match prepare_one(path, options) {
                    Ok(samples) => match mesh_io::write_atomically(&target, &samples.to_bytes()) {
                        Ok(()) => ShapeOutcome::Prepared(samples.header),
                        Err(e) => ShapeOutcome::Failed(format!("{}: {e}", target.display())),
                    },
                    Err(message) => ShapeOutcome::Failed(message),
                },
            };
            progress(path, &outcome);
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

/// Prepares one mesh; the error message names the file and the problem (or the option, when
/// [`PrepareOptions::check`] fails).
pub fn prepare_one(path: &Path, options: &PrepareOptions) -> Result<ShapeSamples, String> {
    options.check()?;
    let start = Instant::now();
    let mut mesh = mesh_io::read_mesh(path).map_err(|e| e.to_string())?;
    let record: Option<PrimitiveRecord> = match std::fs::read(record_path(path)) {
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
    let seed = options.seed ^ name_hash(&name);
    let mut rng = SeededRng::new(seed);
    let tree = WindingNumberTree::new(&mesh);

    let mut points = uniform_cube(options.uniform, 1.0, &mut rng);
    let sampler = SurfaceSampler::new(&mesh);
    for &sigma in &options.sigmas {
        let mut near = sampler.points(options.near, &mut rng);
        perturb(&mut near, sigma, &mut rng);
        points.extend(near);
    }
    let labels: Vec<u8> = tree.inside(&points).into_iter().map(u8::from).collect();

    let (lo, hi) = mesh.bounds().expect("a validated mesh has vertices");
    let interior = rejection_interior(
        options.interior,
        lo,
        hi,
        &mut rng,
        options.interior.max(1000) * 2000,
        |c| tree.inside(c),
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
                .map(|&p| {
                    r.part_at(normalization.invert(p))
                        .map_or(UNKNOWN_PART, |l| l as u8)
                })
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
            .filter(|(p, l)| r.contains(normalization.invert(**p)) == (**l == 1))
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
            assert!(options.check().unwrap_err().starts_with("sigmas: "));
        }
        let options = PrepareOptions {
            interior: 0,
            ..PrepareOptions::default()
        };
        assert!(options.check().unwrap_err().starts_with("interior: "));
        let err = prepare_one(Path::new("examples/chairs/chair_00000.ply"), &options).unwrap_err();
        assert!(err.starts_with("interior: "), "{err}");
    }
}
