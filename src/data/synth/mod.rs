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

/// Salt of the stream that draws each shape's style.
const STYLE_STREAM: u64 = 0x5354_594c_4553;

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

    /// The named styles of this category, each drawn in proportion to its weight.
    pub fn styles(self) -> &'static [Style] {
        match self {
            Category::Chair => chair::STYLES,
            Category::Table => table::STYLES,
            Category::Airplane => airplane::STYLES,
            Category::Lamp => lamp::STYLES,
        }
    }

    fn style(self, name: &str) -> Option<&'static Style> {
        self.styles().iter().find(|s| s.name == name)
    }
}

/// A named kind of shape within a category (`classic`, `shell`, `office`, ...): what
/// `data synth --styles` and `--exclude-styles` choose, so that a style can be kept out of
/// training and measured as unseen.
#[derive(Debug)]
pub struct Style {
    /// Its name.
    pub name: &'static str,
    /// What it makes.
    pub about: &'static str,
    /// Relative frequency in a data set drawing from every style.
    pub weight: u32,
    build: fn(&mut Builder, &mut SeededRng),
    /// Builds the crossover of two shapes of the style from their streams (base, donor):
    /// the base with the donor's legs made to fit it.
    crossover: Option<fn(&mut Builder, &mut SeededRng, &mut SeededRng)>,
}

impl Style {
    /// Whether shapes of the style have crossovers ([`ProceduralShape::crossover`]).
    pub fn crosses(&self) -> bool {
        self.crossover.is_some()
    }
}

/// Which styles a data set draws from: `only` these (every style when empty), less `exclude`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StyleFilter {
    /// Styles to draw from; empty: all.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub only: Vec<String>,
    /// Styles left out.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub exclude: Vec<String>,
}

impl StyleFilter {
    /// The styles of `category` this filter lets through, or why there are none (a name that
    /// is not one of the category's styles, or every style excluded).
    pub fn styles(&self, category: Category) -> Result<Vec<&'static Style>, String> {
        for name in self.only.iter().chain(&self.exclude) {
            if category.style(name).is_none() {
                let known: Vec<&str> = category.styles().iter().map(|s| s.name).collect();
                return Err(format!(
                    "{} has no style '{name}' (its styles: {})",
                    category.name(),
                    known.join(", ")
                ));
            }
        }
        let chosen: Vec<&Style> = category
            .styles()
            .iter()
            .filter(|s| self.only.is_empty() || self.only.iter().any(|n| n == s.name))
            .filter(|s| !self.exclude.iter().any(|n| n == s.name))
            .collect();
        if chosen.is_empty() {
            return Err(format!("every style of {} is excluded", category.name()));
        }
        Ok(chosen)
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
    /// The named style ([`Category::styles`]).
    pub style_name: String,
    /// Human-readable style summary, e.g. "classic: pedestal legs, slatted back, arms".
    pub style: String,
    /// The primitives, already normalised.
    pub solids: Vec<LabelledSolid>,
}

/// The similarity that normalises a built shape: its bounding box's centre (on the mirror
/// plane) to the origin, its farthest corner at radius 0.9.
struct Frame {
    center: Vec3,
    scale: f32,
}

impl Frame {
    fn of(b: &Builder) -> Self {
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
        Self {
            center,
            scale: 0.9 / far,
        }
    }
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
    /// The named style (records written before styles had names are `classic`).
    #[serde(default = "classic")]
    pub style_name: String,
    /// Style summary.
    pub style: String,
    /// Part names by label.
    pub part_names: Vec<String>,
    /// The convex solids as half-space sets, with their labels.
    pub solids: Vec<RecordSolid>,
}

fn classic() -> String {
    "classic".to_string()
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
    /// Generates shape `index` of the data set `(category, seed)`, drawing from every style.
    pub fn generate(category: Category, seed: u64, index: u64) -> Self {
        let styles = StyleFilter::default()
            .styles(category)
            .expect("every category has styles");
        Self::generate_from(category, seed, index, &styles)
    }

    /// Generates shape `index` of the data set `(category, seed)` in one of `styles` (drawn
    /// by weight from a stream of its own, so a shape of a style let through is the same
    /// shape whatever else is filtered out).
    pub fn generate_from(category: Category, seed: u64, index: u64, styles: &[&Style]) -> Self {
        let all = category.styles();
        let total: u32 = all.iter().map(|s| s.weight).sum();
        let mut draw = SeededRng::derived(seed ^ ((category as u64) << 56) ^ STYLE_STREAM, index);
        let mut style = None;
        // Redraw until an allowed style comes up (a bounded number of times, then the first
        // allowed one), so allowed styles keep their relative weights.
        for _ in 0..64 {
            let mut x = draw.range(0.0, total as f32);
            let drawn = all
                .iter()
                .find(|s| {
                    x -= s.weight as f32;
                    x < 0.0
                })
                .unwrap_or(&all[all.len() - 1]);
            if styles.iter().any(|s| s.name == drawn.name) {
                style = Some(drawn);
                break;
            }
        }
        let style = style.unwrap_or(styles[0]);
        Self::build(category, seed, index, style)
    }

    /// Shape `index` of the data set `(category, seed)` in the style named `name` (as a
    /// record names it), or `None` for a name the category does not have.
    pub fn regenerate(category: Category, seed: u64, index: u64, name: &str) -> Option<Self> {
        Some(Self::build(category, seed, index, category.style(name)?))
    }

    fn build(category: Category, seed: u64, index: u64, style: &Style) -> Self {
        let mut b = Builder::default();
        (style.build)(&mut b, &mut Self::stream(category, seed, index));
        let frame = Frame::of(&b);
        Self::finish(category, seed, index, style, b, frame)
    }

    /// The shape's random stream.
    fn stream(category: Category, seed: u64, index: u64) -> SeededRng {
        SeededRng::derived(seed ^ ((category as u64) << 56), index)
    }

    /// This shape with `donor`'s legs built to fit it (drawn as the donor draws them, at this
    /// shape's seat), in this shape's frame: the ground
    /// truth of a part swap that attaches. `None` where the style has no crossover or the
    /// shapes are of different styles or categories. A shape crossed with itself is itself.
    pub fn crossover(&self, donor: &Self) -> Option<Self> {
        if donor.category != self.category || donor.style_name != self.style_name {
            return None;
        }
        let style = self.category.style(&self.style_name)?;
        let cross = style.crossover?;
        let mut own = Builder::default();
        (style.build)(
            &mut own,
            &mut Self::stream(self.category, self.seed, self.index),
        );
        let mut b = Builder::default();
        cross(
            &mut b,
            &mut Self::stream(self.category, self.seed, self.index),
            &mut Self::stream(donor.category, donor.seed, donor.index),
        );
        Some(Self::finish(
            self.category,
            self.seed,
            self.index,
            style,
            b,
            Frame::of(&own),
        ))
    }

    fn finish(
        category: Category,
        seed: u64,
        index: u64,
        style: &Style,
        b: Builder,
        frame: Frame,
    ) -> Self {
        let solids = b
            .solids
            .into_iter()
            .map(|s| LabelledSolid {
                part: s.part,
                solid: s.solid.normalized(frame.center, frame.scale),
            })
            .collect();
        let details = b.style.join(", ");
        Self {
            category,
            seed,
            index,
            style_name: style.name.to_string(),
            style: if details.is_empty() {
                style.name.to_string()
            } else {
                format!("{}: {details}", style.name)
            },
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
            style_name: self.style_name.clone(),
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

    /// Closed, normalised, labelled and mirror-symmetric (on random points and on points
    /// near the surface, where an asymmetric polygon would show).
    fn check(shape: &ProceduralShape) {
        assert!((farthest(shape) - 0.9).abs() < 1e-4, "{}", shape.style);
        check_closed_symmetric_labelled(shape);
    }

    fn farthest(shape: &ProceduralShape) -> f32 {
        shape
            .mesh()
            .positions
            .iter()
            .map(|p| Vec3::from(*p).length())
            .fold(0.0f32, f32::max)
    }

    fn check_closed_symmetric_labelled(shape: &ProceduralShape) {
        let what = format!("{:?} {} ({})", shape.category, shape.index, shape.style);
        let mesh = shape.mesh();
        mesh.validate().unwrap();
        assert!(mesh.is_watertight(), "{what}: mesh not closed");
        let record = shape.record();
        let mut rng = SeededRng::new(shape.index);
        // A step off each corner in a direction no face of ours is aligned with (a step along
        // a face's plane would leave the point on it, where rounding decides).
        let near = mesh
            .positions
            .iter()
            .step_by(7)
            .map(|p| [p[0] + 0.0031, p[1] - 0.0043, p[2] + 0.0027]);
        let random: Vec<[f32; 3]> = (0..300)
            .map(|_| {
                [
                    rng.range(-0.9, 0.9),
                    rng.range(-0.9, 0.9),
                    rng.range(-0.9, 0.9),
                ]
            })
            .collect();
        for p in random.into_iter().chain(near) {
            assert_eq!(
                record.contains(p),
                record.contains([-p[0], p[1], p[2]]),
                "{what}: not symmetric at {p:?}"
            );
        }
        assert!(
            shape
                .solids
                .iter()
                .all(|s| (s.part as usize) < shape.category.part_names().len())
        );
    }

    #[test]
    fn a_crossover_keeps_the_base_and_sits_it_on_the_donors_legs() {
        const SEAT: u16 = 0;
        const LEGS: u16 = 2;
        let classic = |index| ProceduralShape::regenerate(Category::Chair, 7, index, "classic");
        let base = classic(3).unwrap();
        assert_eq!(base.crossover(&base).as_ref(), Some(&base));
        let office = ProceduralShape::regenerate(Category::Chair, 7, 4, "office").unwrap();
        assert_eq!(base.crossover(&office), None);
        let legs = |s: &ProceduralShape| -> Vec<LabelledSolid> {
            s.solids
                .iter()
                .filter(|s| s.part == LEGS)
                .cloned()
                .collect()
        };
        let rest = |s: &ProceduralShape| -> Vec<LabelledSolid> {
            s.solids
                .iter()
                .filter(|s| s.part != LEGS)
                .cloned()
                .collect()
        };
        let height = |solids: &[LabelledSolid], pick: fn(f32, f32) -> f32, from: f32| {
            solids
                .iter()
                .flat_map(|s| &s.solid.vertices)
                .map(|v| v.y)
                .fold(from, pick)
        };
        let seat_bottom = |s: &ProceduralShape| {
            let seat: Vec<_> = s
                .solids
                .iter()
                .filter(|s| s.part == SEAT)
                .cloned()
                .collect();
            height(&seat, f32::min, f32::INFINITY)
        };
        let mut gaps = 0;
        for index in 10..20 {
            let donor = classic(index).unwrap();
            let cross = base.crossover(&donor).unwrap();
            // In the base's frame, so not normalised itself, but inside the unit cube.
            check_closed_symmetric_labelled(&cross);
            assert!(farthest(&cross) < 1.0, "donor {index}");
            assert_eq!(rest(&cross), rest(&base), "the base's seat, back and arms");
            assert_ne!(legs(&cross), legs(&base), "donor {index}");
            // Its legs stand on the base's floor (a swivel base's casters dip a little below
            // it) and reach the base's seat.
            let (top, floor) = (
                height(&legs(&cross), f32::max, f32::NEG_INFINITY),
                height(&legs(&cross), f32::min, f32::INFINITY),
            );
            assert!(top >= seat_bottom(&base), "donor {index}");
            let base_floor = height(&legs(&base), f32::min, f32::INFINITY);
            assert!((floor - base_floor).abs() < 0.02, "donor {index}");
            // The donor's own legs, where its frame puts them, would often not.
            if height(&legs(&donor), f32::max, f32::NEG_INFINITY) < seat_bottom(&base) {
                gaps += 1;
            }
        }
        assert!(
            gaps > 0,
            "no donor leaves a gap under the base: a weak test"
        );
    }

    #[test]
    fn every_style_is_deterministic_closed_symmetric_normalised_and_labelled() {
        for category in Category::ALL {
            for style in category.styles() {
                let mut summaries = std::collections::BTreeSet::new();
                for index in 0..12 {
                    let shape = ProceduralShape::generate_from(category, 3, index, &[style]);
                    assert_eq!(shape.style_name, style.name);
                    assert_eq!(
                        shape,
                        ProceduralShape::regenerate(category, 3, index, style.name).unwrap()
                    );
                    check(&shape);
                    summaries.insert(shape.style.clone());
                }
                assert!(
                    summaries.len() >= 2,
                    "{category:?} {}: one summary in 12 shapes",
                    style.name
                );
            }
            assert_ne!(
                ProceduralShape::generate(category, 3, 0),
                ProceduralShape::generate(category, 4, 0)
            );
        }
    }

    #[test]
    fn style_filters_keep_the_shapes_they_let_through() {
        let all = StyleFilter::default().styles(Category::Chair).unwrap();
        let no_shells = StyleFilter {
            exclude: vec!["shell".into(), "office".into()],
            ..StyleFilter::default()
        };
        let some = no_shells.styles(Category::Chair).unwrap();
        let mut drawn = std::collections::BTreeMap::<String, usize>::new();
        for index in 0..200 {
            let free = ProceduralShape::generate_from(Category::Chair, 7, index, &all);
            let kept = ProceduralShape::generate_from(Category::Chair, 7, index, &some);
            assert!(kept.style_name != "shell" && kept.style_name != "office");
            if free.style_name != "shell" && free.style_name != "office" {
                assert_eq!(free, kept, "shape {index} changed by the filter");
            }
            *drawn.entry(free.style_name).or_default() += 1;
        }
        // Every style comes up, the classic one most.
        assert_eq!(drawn.len(), all.len(), "{drawn:?}");
        assert!(drawn.values().all(|&n| n <= drawn["classic"]), "{drawn:?}");
        // Summaries start with the style's name.
        let classic = ProceduralShape::regenerate(Category::Chair, 7, 3, "classic").unwrap();
        assert!(classic.style.starts_with("classic: "), "{}", classic.style);
        let only = StyleFilter {
            only: vec!["classic".into()],
            ..StyleFilter::default()
        };
        assert_eq!(only.styles(Category::Table).unwrap().len(), 1);
        for bad in [
            StyleFilter {
                exclude: vec!["sofa".into()],
                ..StyleFilter::default()
            },
            StyleFilter {
                only: vec!["classic".into()],
                exclude: vec!["classic".into()],
            },
        ] {
            let e = bad.styles(Category::Chair).unwrap_err();
            assert!(e.contains("sofa") || e.contains("excluded"), "{e}");
        }
        assert!(ProceduralShape::regenerate(Category::Lamp, 1, 0, "shell").is_none());
    }
}
