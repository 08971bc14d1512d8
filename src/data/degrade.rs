//! Procedural shapes broken the ways real catalog files are broken, with their exact occupancy
//! kept: each kind of damage is written to its own folder (`KIND/NAME.obj` and the primitive
//! record `KIND/NAME.parts.json`), every file in centimetres and z-up as many exports are, so
//! `data prepare --up z` on the result can be checked against the truth kind by kind.

use super::dataset::record_path;
use super::synth::{LabelledSolid, Plane, PrimitiveRecord, ProceduralShape, RecordSolid};
use crate::geometry::{SeededRng, TriMesh};
use crate::mesh_io::{self, MeshIoError};
use glam::{Mat3, Vec3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// A way a mesh file can be broken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Damage {
    /// Nothing but the centimetres and z-up that every kind gets.
    Units,
    /// Thin primitives (at most [`THIN`] across) modelled as one sheet at their middle.
    Sheets,
    /// The downward faces of every primitive missing (cushions without a bottom).
    OpenBottoms,
    /// One face of every primitive missing.
    Holes,
    /// Every face wound the wrong way.
    Flipped,
    /// A third of the faces, at random, wound the wrong way.
    Inconsistent,
    /// Every primitive twice (coincident shells) and a shrunken copy inside some.
    Duplicated,
    /// Loose triangles inside every primitive.
    Internal,
    /// Fins inside every primitive sharing an edge with it: edges of three faces.
    NonManifold,
    /// No shared vertices: three per face.
    Soup,
}

impl Damage {
    /// Every kind.
    pub const ALL: [Damage; 10] = [
        Damage::Units,
        Damage::Sheets,
        Damage::OpenBottoms,
        Damage::Holes,
        Damage::Flipped,
        Damage::Inconsistent,
        Damage::Duplicated,
        Damage::Internal,
        Damage::NonManifold,
        Damage::Soup,
    ];

    /// Folder name.
    pub fn name(self) -> &'static str {
        match self {
            Damage::Units => "units",
            Damage::Sheets => "sheets",
            Damage::OpenBottoms => "open-bottoms",
            Damage::Holes => "holes",
            Damage::Flipped => "flipped",
            Damage::Inconsistent => "inconsistent",
            Damage::Duplicated => "duplicated",
            Damage::Internal => "internal",
            Damage::NonManifold => "non-manifold",
            Damage::Soup => "soup",
        }
    }
}

/// Primitives at most this thick (in the normalised frame) become sheets under
/// [`Damage::Sheets`].
pub const THIN: f32 = 0.03;

/// Centimetres per normalised unit in the written files.
pub const CENTIMETRES: f32 = 100.0;

/// Our frame to the files': `(x, y, z) -> (x, -z, y)` scaled to centimetres (z up), the
/// inverse of `data prepare --up z`'s turn.
fn to_file_frame() -> Mat3 {
    Mat3::from_cols(Vec3::X, Vec3::Z, -Vec3::Y) * CENTIMETRES
}

/// The thinnest width of a convex solid across its face planes, and that plane's normal.
fn thinnest(s: &LabelledSolid) -> (f32, Vec3) {
    s.solid
        .planes
        .iter()
        .map(|p| {
            let n = Vec3::from(p.normal);
            let (lo, hi) = s
                .solid
                .vertices
                .iter()
                .fold((f32::MAX, f32::MIN), |(lo, hi), v| {
                    (lo.min(n.dot(*v)), hi.max(n.dot(*v)))
                });
            (hi - lo, n)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((f32::MAX, Vec3::Y))
}

fn face_normal(m: &TriMesh, f: [u32; 3]) -> Vec3 {
    let [a, b, c] = f.map(|v| Vec3::from(m.positions[v as usize]));
    (b - a).cross(c - a).normalize_or_zero()
}

/// One primitive's mesh under `damage`, in our frame.
fn damaged_solid(s: &LabelledSolid, damage: Damage, rng: &mut SeededRng) -> TriMesh {
    let mut m = s.solid.mesh();
    let centroid = s.solid.vertices.iter().copied().sum::<Vec3>() / s.solid.vertices.len() as f32;
    match damage {
        Damage::Units | Damage::Soup => {}
        Damage::Sheets => {
            let (width, n) = thinnest(s);
            if width <= THIN {
                // Keep the faces on one side, moved to the middle: a single sheet.
                let top: Vec<[u32; 3]> = m
                    .faces
                    .iter()
                    .copied()
                    .filter(|&f| face_normal(&m, f).dot(n) > 0.99)
                    .collect();
                for p in &mut m.positions {
                    let v = Vec3::from(*p);
                    *p = (v - n * (0.5 * width)).to_array();
                }
                m.faces = top;
            }
        }
        Damage::OpenBottoms => {
            let keep: Vec<[u32; 3]> = m
                .faces
                .iter()
                .copied()
                .filter(|&f| face_normal(&m, f).y > -0.9)
                .collect();
            m.faces = keep;
        }
        Damage::Holes => {
            let k = rng.int(0, m.faces.len() as u32 - 1) as usize;
            m.faces.remove(k);
        }
        Damage::Flipped => m.faces.iter_mut().for_each(|f| f.swap(1, 2)),
        Damage::Inconsistent => {
            for f in &mut m.faces {
                if rng.chance(1.0 / 3.0) {
                    f.swap(1, 2);
                }
            }
        }
        Damage::Duplicated => {
            let copy = m.clone();
            m.append(&copy);
            if rng.chance(0.5) {
                let mut inner = copy;
                for p in &mut inner.positions {
                    *p = (centroid + (Vec3::from(*p) - centroid) * 0.8).to_array();
                }
                m.append(&inner);
            }
        }
        Damage::Internal => {
            // Triangles between the centroid and corners pulled halfway in: inside by
            // convexity, sharing no vertex with the shell.
            for _ in 0..2 {
                let pick = |rng: &mut SeededRng| {
                    let v = *rng.pick(&s.solid.vertices);
                    (centroid + (v - centroid) * 0.5).to_array()
                };
                let base = m.positions.len() as u32;
                let (a, b) = (pick(rng), pick(rng));
                m.positions.extend([centroid.to_array(), a, b]);
                m.faces.push([base, base + 1, base + 2]);
            }
        }
        Damage::NonManifold => {
            // A fin from one edge of a face to the centroid: that edge now has three faces.
            let c = m.positions.len() as u32;
            m.positions.push(centroid.to_array());
            let f = *rng.pick(&m.faces);
            m.faces.push([f[0], f[1], c]);
        }
    }
    m
}

/// A whole shape under `damage`, in the files' frame (centimetres, z up).
pub fn damaged_mesh(shape: &ProceduralShape, damage: Damage, seed: u64) -> TriMesh {
    let mut rng = SeededRng::derived(seed ^ 0xdeca7, shape.index);
    let mut mesh = TriMesh::default();
    for s in &shape.solids {
        mesh.append(&damaged_solid(s, damage, &mut rng));
    }
    let frame = to_file_frame();
    for p in &mut mesh.positions {
        *p = (frame * Vec3::from(*p)).to_array();
    }
    if damage == Damage::Soup {
        mesh.positions = mesh
            .faces
            .iter()
            .flatten()
            .map(|&v| mesh.positions[v as usize])
            .collect();
        mesh.faces = (0..mesh.faces.len() as u32)
            .map(|f| [3 * f, 3 * f + 1, 3 * f + 2])
            .collect();
    }
    mesh
}

/// The shape's primitive record in the files' frame: the exact occupancy of the undamaged
/// shape, so it stays the truth for every kind.
pub fn file_frame_record(shape: &ProceduralShape) -> PrimitiveRecord {
    let frame = to_file_frame();
    // n . x <= d in ours is (R n) . x' <= s d for x' = s R x (R a rotation).
    let rotation = frame * (1.0 / CENTIMETRES);
    let mut record = shape.record();
    for solid in &mut record.solids {
        for p in &mut solid.planes {
            *p = Plane {
                normal: (rotation * Vec3::from(p.normal)).to_array(),
                offset: p.offset * CENTIMETRES,
            };
        }
        let corners = (0..8).map(|i| {
            Vec3::from([0, 1, 2].map(|k| {
                if (i >> k) & 1 == 1 {
                    solid.hi[k]
                } else {
                    solid.lo[k]
                }
            }))
        });
        let (lo, hi) = corners
            .map(|c| frame * c)
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), c| {
                (lo.min(c), hi.max(c))
            });
        *solid = RecordSolid {
            lo: lo.to_array(),
            hi: hi.to_array(),
            ..solid.clone()
        };
    }
    record
}

/// Why a degraded set could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DegradeError {
    /// A record could not be read or parsed.
    #[error("{path}: {message}")]
    Record {
        /// The record.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// No procedural shapes in the input.
    #[error("{0}: no procedural shapes (no *.parts.json records)")]
    Empty(PathBuf),
    /// Writing failed.
    #[error(transparent)]
    Mesh(#[from] MeshIoError),
    /// Writing a record failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Writes every procedural shape of `input` (a `data synth` folder: its records name the
/// shapes) under each of `kinds` to `out/KIND/`. Returns the number of shapes.
pub fn write_degraded(
    input: &Path,
    out: &Path,
    kinds: &[Damage],
    seed: u64,
) -> Result<usize, DegradeError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DegradeError::Io { path, source }
    };
    let mut records: Vec<PathBuf> = std::fs::read_dir(input)
        .map_err(io(input))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with(".parts.json"))
        .collect();
    records.sort();
    if records.is_empty() {
        return Err(DegradeError::Empty(input.to_path_buf()));
    }
    let shapes = records
        .iter()
        .map(|path| {
            let fail = |message: String| DegradeError::Record {
                path: path.clone(),
                message,
            };
            let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
            let r: PrimitiveRecord =
                serde_json::from_slice(&bytes).map_err(|e| fail(e.to_string()))?;
            ProceduralShape::regenerate(r.category, r.seed, r.index, &r.style_name).ok_or_else(
                || {
                    fail(format!(
                        "{} has no style '{}'",
                        r.category.name(),
                        r.style_name
                    ))
                },
            )
        })
        .collect::<Result<Vec<_>, DegradeError>>()?;
    for &kind in kinds {
        let dir = out.join(kind.name());
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        shapes.par_iter().try_for_each(|shape| {
            let stem = super::dataset::shape_stem(shape.category, shape.index);
            let mesh_path = dir.join(format!("{stem}.obj"));
            mesh_io::write_mesh(&mesh_path, &damaged_mesh(shape, kind, seed))?;
            let rp = record_path(&mesh_path);
            let record = serde_json::to_vec(&file_frame_record(shape)).expect("records serialise");
            mesh_io::write_atomically(&rp, &record).map_err(io(&rp))
        })?;
    }
    Ok(shapes.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::Category;

    #[test]
    fn the_file_frame_record_holds_the_moved_shape() {
        let shape = ProceduralShape::generate(Category::Chair, 7, 3);
        let (ours, theirs) = (shape.record(), file_frame_record(&shape));
        let frame = to_file_frame();
        let mut rng = SeededRng::new(1);
        let mut inside = 0;
        for _ in 0..2000 {
            let p = Vec3::new(
                rng.range(-0.9, 0.9),
                rng.range(-0.9, 0.9),
                rng.range(-0.9, 0.9),
            );
            let truth = ours.contains(p.to_array());
            inside += usize::from(truth);
            assert_eq!(theirs.contains((frame * p).to_array()), truth, "{p}");
        }
        assert!(inside > 20);
    }

    #[test]
    fn every_kind_breaks_the_mesh_it_names() {
        let shape = ProceduralShape::generate(Category::Chair, 7, 3);
        let mesh = |kind| damaged_mesh(&shape, kind, 0);
        let units = mesh(Damage::Units);
        assert!(units.is_watertight());
        let size = units.bounds().map(|(lo, hi)| hi[2] - lo[2]).unwrap();
        assert!(size > 50.0, "centimetres, z up: height {size}");
        for kind in Damage::ALL.into_iter().filter(|k| *k != Damage::Units) {
            let m = mesh(kind);
            if kind == Damage::Sheets {
                // Only some chairs have parts thin enough; the first of 0..20 that does.
                let sheeted = (0..20)
                    .map(|i| ProceduralShape::generate(Category::Chair, 7, i))
                    .find(|s| s.solids.iter().any(|p| thinnest(p).0 <= THIN))
                    .expect("a chair with a thin part");
                let m = damaged_mesh(&sheeted, kind, 0);
                assert!(!m.is_watertight());
                assert!(m.faces.len() < damaged_mesh(&sheeted, Damage::Units, 0).faces.len());
            } else if kind == Damage::Flipped {
                assert!(m.is_watertight() && m.signed_volume() < 0.0);
            } else if kind == Damage::Duplicated {
                assert!(m.faces.len() >= 2 * units.faces.len());
            } else {
                assert!(!m.is_watertight(), "{kind:?} left the mesh closed");
            }
        }
        assert_eq!(mesh(Damage::Soup).positions.len(), 3 * units.faces.len());
    }
}
