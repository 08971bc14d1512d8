//! Procedural part-labelled shape categories: the embedded default data set and the ground
//! truth for part metrics.
//!
//! Every shape is a union of convex solids, each carrying a part label, mirror-symmetric in x
//! (y is up, the front faces +z), normalised to the unit sphere x 0.9 and fixed by
//! `(category, seed, index)`. Its mesh is the union of the solids' closed meshes (every
//! component watertight; components may overlap), and its exact occupancy is the union of the
//! solids' half-space sets.

mod airplane;
mod chair;
mod lamp;
mod solid;
mod table;

pub use solid::{ConvexSolid, Plane};

use crate::geometry::{SeededRng, TriMesh};
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// A procedural shape category.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    /// Seat, back, legs, arms.
    Chair,
    /// Top, legs, shelf.
    Table,
    /// Fuselage, wings, horizontal tail, fin, engines.
    Airplane,
    /// Base, stem, shade.
    Lamp,
}

impl Category {
    /// Every category.
    pub const ALL: [Category; 4] = [
        Category::Chair,
        Category::Table,
        Category::Airplane,
        Category::Lamp,
    ];

    /// Part names, indexed by label.
    pub fn part_names(self) -> &'static [&'static str] {
        match self {
            Category::Chair => &["seat", "back", "legs", "arms"],
            Category::Table => &["top", "legs", "shelf"],
            Category::Airplane => &["fuselage", "wings", "tail", "fin", "engines"],
            Category::Lamp => &["base", "stem", "shade"],
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Category::Chair => "chair",
            Category::Table => "table",
            Category::Airplane => "airplane",
            Category::Lamp => "lamp",
        }
    }

    /// Whether shapes of this category are mirror-symmetric in x (all of ours are).
    pub fn symmetric(self) -> bool {
        true
    }
}

/// One labelled primitive of a shape.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelledSolid {
    /// Part label (index into [`Category::part_names`]).
    pub part: u16,
    /// The primitive.
    pub solid: ConvexSolid,
}

/// A generated shape: labelled solids plus how it was made.
#[derive(Clone, Debug, PartialEq)]
pub struct ProceduralShape {
    /// Its category.
    pub category: Category,
    /// Data-set seed.
    pub seed: u64,
    /// Index within the data set.
    pub index: u64,
    /// Human-readable style summary, e.g. "pedestal legs, slatted back, arms".
    pub style: String,
    /// The primitives, already normalised.
    pub solids: Vec<LabelledSolid>,
}

/// Collects labelled solids while a category builds a shape.
#[derive(Default)]
pub(crate) struct Builder {
    solids: Vec<LabelledSolid>,
    style: Vec<String>,
}

impl Builder {
    /// Adds a solid that is its own mirror image (centred on x = 0).
    pub fn add(&mut self, part: u16, solid: ConvexSolid) {
        self.solids.push(LabelledSolid { part, solid });
    }

    /// Adds a solid and its mirror image under `x -> -x`.
    pub fn add_pair(&mut self, part: u16, solid: ConvexSolid) {
        let mirror = solid.mirrored_x();
        self.add(part, solid);
        self.add(part, mirror);
    }

    /// Notes a style choice for the summary.
    pub fn style(&mut self, s: impl Into<String>) {
        self.style.push(s.into());
    }
}

/// The record of a shape's primitives written beside its mesh (`*.parts.json`): enough to
/// evaluate exact occupancy and part labels without the generator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrimitiveRecord {
    /// Category name.
    pub category: Category,
    /// Data-set seed.
    pub seed: u64,
    /// Index within the data set.
    pub index: u64,
    /// Style summary.
    pub style: String,
    /// Part names by label.
    pub part_names: Vec<String>,
    /// The convex solids as half-space sets, with their labels.
    pub solids: Vec<RecordSolid>,
}

/// One solid of a [`PrimitiveRecord`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordSolid {
    /// Part label.
    pub part: u16,
    /// Bounding box min, for fast rejection.
    pub lo: [f32; 3],
    /// Bounding box max.
    pub hi: [f32; 3],
    /// The half-spaces whose intersection is the solid.
    pub planes: Vec<Plane>,
}

impl PrimitiveRecord {
    /// The label of the first solid containing `p`, or `None` outside the shape.
    pub fn part_at(&self, p: [f32; 3]) -> Option<u16> {
        let v = Vec3::from(p);
        self.solids
            .iter()
            .find(|s| {
                (0..3).all(|k| p[k] >= s.lo[k] - 1e-6 && p[k] <= s.hi[k] + 1e-6)
                    && solid::contains(&s.planes, v)
            })
            .map(|s| s.part)
    }

    /// Exact occupancy: inside any solid.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        self.part_at(p).is_some()
    }
}

impl ProceduralShape {
    /// Generates shape `index` of the data set `(category, seed)`.
    pub fn generate(category: Category, seed: u64, index: u64) -> Self {
        let mut rng = SeededRng::derived(seed ^ ((category as u64) << 56), index);
        let mut b = Builder::default();
        match category {
            Category::Chair => chair::build(&mut b, &mut rng),
            Category::Table => table::build(&mut b, &mut rng),
            Category::Airplane => airplane::build(&mut b, &mut rng),
            Category::Lamp => lamp::build(&mut b, &mut rng),
        }
        // Normalise: bounding-box centre to the origin, farthest corner at radius 0.9.
        let (lo, hi) = b
            .solids
            .iter()
            .flat_map(|s| &s.solid.vertices)
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(*v), hi.max(*v))
            });
        let center = Vec3::new(0.0, (lo.y + hi.y) * 0.5, (lo.z + hi.z) * 0.5);
        let far = b
            .solids
            .iter()
            .flat_map(|s| &s.solid.vertices)
            .map(|v| (*v - center).length())
            .fold(0.0f32, f32::max);
        let scale = 0.9 / far;
        let solids = b
            .solids
            .into_iter()
            .map(|s| LabelledSolid {
                part: s.part,
                solid: s.solid.normalized(center, scale),
            })
            .collect();
        Self {
            category,
            seed,
            index,
            style: b.style.join(", "),
            solids,
        }
    }

    /// The union of the solids' meshes with per-face part labels and names.
    pub fn mesh(&self) -> TriMesh {
        let mut mesh = TriMesh::default();
        for s in &self.solids {
            let mut m = s.solid.mesh();
            m.face_parts = Some(vec![s.part; m.faces.len()]);
            mesh.append(&m);
        }
        mesh.part_names = self
            .category
            .part_names()
            .iter()
            .map(|s| s.to_string())
            .collect();
        mesh
    }

    /// The record written beside the mesh.
    pub fn record(&self) -> PrimitiveRecord {
        PrimitiveRecord {
            category: self.category,
            seed: self.seed,
            index: self.index,
            style: self.style.clone(),
            part_names: self
                .category
                .part_names()
                .iter()
                .map(|s| s.to_string())
                .collect(),
            solids: self
                .solids
                .iter()
                .map(|s| {
                    let (lo, hi) = s
                        .solid
                        .vertices
                        .iter()
                        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), v| {
                            (lo.min(*v), hi.max(*v))
                        });
                    RecordSolid {
                        part: s.part,
                        lo: lo.to_array(),
                        hi: hi.to_array(),
                        planes: s.solid.planes.clone(),
                    }
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_are_deterministic_symmetric_normalised_and_labelled() {
        for category in Category::ALL {
            let mut styles = std::collections::BTreeSet::new();
            for index in 0..24 {
                let shape = ProceduralShape::generate(category, 3, index);
                assert_eq!(
                    shape,
                    ProceduralShape::generate(category, 3, index),
                    "{category:?} {index} not deterministic"
                );
                let mesh = shape.mesh();
                mesh.validate().unwrap();
                let far = mesh
                    .positions
                    .iter()
                    .map(|p| Vec3::from(*p).length())
                    .fold(0.0f32, f32::max);
                assert!((far - 0.9).abs() < 1e-4);
                assert!(mesh.is_watertight(), "{category:?} {index} mesh not closed");
                let record = shape.record();
                let mut rng = SeededRng::new(index);
                for _ in 0..300 {
                    let p = [
                        rng.range(-0.9, 0.9),
                        rng.range(-0.9, 0.9),
                        rng.range(-0.9, 0.9),
                    ];
                    assert_eq!(
                        record.contains(p),
                        record.contains([-p[0], p[1], p[2]]),
                        "{category:?} {index} not symmetric at {p:?}"
                    );
                }
                let labels: std::collections::BTreeSet<u16> =
                    shape.solids.iter().map(|s| s.part).collect();
                assert!(
                    labels
                        .iter()
                        .all(|&l| (l as usize) < category.part_names().len())
                );
                styles.insert(shape.style.clone());
            }
            assert!(
                styles.len() >= 6,
                "{category:?}: only {} distinct styles in 24 shapes",
                styles.len()
            );
            assert_ne!(
                ProceduralShape::generate(category, 3, 0),
                ProceduralShape::generate(category, 4, 0)
            );
        }
    }
}
