//! `eval edits`: a fixed, seeded battery of edits on a model's training shapes (a part swapped
//! between pairs, a part stretched, the back moved, halfway attention interpolation, generated
//! shapes), each decoded to a mesh and measured beside the unedited training shapes' own
//! decodes: pieces, closedness, mirror-symmetry error,
//! and for the swaps the paper's mixing measures (Table 5): the Jensen-Shannon divergence of
//! the area shares of the ground-truth parts against the input parts', and the area error.
//! Which parts are swapped and stretched follows the category ([`EditPlan`]). Also the
//! consistency of the part indices across the training shapes.

use super::EvalError;
use super::generation::jensen_shannon;
use crate::data::samples::ShapeSamples;
use crate::data::synth::Category;
use crate::edit::{
    Affine, Coloring, PartSet, PreparedShape, ShapeModel, interpolation_target, replace,
    select_labelled, transform,
};
use crate::geometry::closest::TriangleTree;
use crate::geometry::{FitAxes, OrientedPoints, RefineOptions, SeededRng, TriMesh};
use glam::Vec3;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// What `eval edits` runs.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EditEvalOptions {
    /// Training shapes used (the first ones; pairs are (0, 1), (2, 3), ...).
    pub shapes: usize,
    /// Cells per axis of the decoded meshes.
    pub resolution: u32,
    /// Surface points per mesh for the mirror-symmetry error.
    pub symmetry_points: usize,
    /// Factor of the stretch (legs and stems in height, wings in span).
    pub stretch: f32,
    /// How far the back moves backwards (-z).
    pub back_shift: f32,
    /// Seed of the generated shapes and the point draws.
    pub seed: u64,
    /// Pieces under this fraction of the volume are dropped from the meshes
    /// ([`RefineOptions::min_piece`]).
    pub min_piece: f32,
    /// Pairs shown on the contact sheet ([`EditSheet`]), from the first.
    pub sheet_pairs: usize,
}

impl Default for EditEvalOptions {
    fn default() -> Self {
        Self {
            shapes: 8,
            resolution: 128,
            symmetry_points: 10_000,
            stretch: 1.3,
            back_shift: 0.1,
            seed: 0,
            min_piece: RefineOptions::default().min_piece,
            sheet_pairs: 4,
        }
    }
}

/// The battery's edits of the first pairs as a user sees them: a row per pair `(a, b)` of
/// shape `a`, shape `b`, `a` with `b`'s swapped parts, `a` stretched, and `a` interpolated
/// halfway to `b`, [`EditSheet::COLUMNS`] tiles a row, coloured by part.
#[derive(Clone, Debug, Default)]
pub struct EditSheet {
    /// The meshes, row by row (an empty mesh where an edit did not apply).
    pub tiles: Vec<TriMesh>,
    /// Caption lines under each tile.
    pub captions: Vec<Vec<String>>,
}

impl EditSheet {
    /// Tiles a row.
    pub const COLUMNS: usize = 5;
}

/// The parts the battery swaps and stretches in a category, so that each edit reads as the
/// object it is: a chair's or a table's legs, a lamp's shade and stem, an airplane's wings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EditPlan {
    /// Label of the parts swapped between the shapes of a pair.
    pub swapped: &'static str,
    /// Label of the parts stretched.
    pub stretched: &'static str,
    /// How they are stretched.
    pub stretch: Stretch,
}

/// How [`EditPlan::stretched`] parts are stretched by [`EditEvalOptions::stretch`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stretch {
    /// In height, about their top: legs grow down to the floor under a seat or top that stays.
    DownFromTop,
    /// In height, about the part nearest the `base` parts, the `carried` parts moved with the
    /// part nearest them: a stem grows away from its base and takes the shade along (up for a
    /// floor lamp, down for a pendant).
    AwayFromBase {
        /// Label of the parts that stay.
        base: &'static str,
        /// Label of the parts carried to the stretched end.
        carried: &'static str,
    },
    /// In span, about the mirror plane, the `carried` parts stretched with them.
    Span {
        /// Label of the parts stretched along (engines under the wings).
        carried: &'static str,
    },
}

impl Stretch {
    /// The axis it stretches along (0 = x, 1 = y).
    fn axis(self) -> usize {
        match self {
            Stretch::Span { .. } => 0,
            Stretch::DownFromTop | Stretch::AwayFromBase { .. } => 1,
        }
    }
}

impl EditPlan {
    /// The plan of a category.
    pub fn of(category: Category) -> Self {
        match category {
            Category::Chair | Category::Table => EditPlan {
                swapped: "legs",
                stretched: "legs",
                stretch: Stretch::DownFromTop,
            },
            Category::Lamp => EditPlan {
                swapped: "shade",
                stretched: "stem",
                stretch: Stretch::AwayFromBase {
                    base: "base",
                    carried: "shade",
                },
            },
            Category::Airplane => EditPlan {
                swapped: "wings",
                stretched: "wings",
                stretch: Stretch::Span { carried: "engines" },
            },
        }
    }

    /// The plan of the first category whose part names hold every label of `sets` (the
    /// chair's where none does).
    pub fn for_labels(sets: &[PartSet]) -> Self {
        let labels: Vec<&str> = sets
            .iter()
            .flat_map(|s| s.parts.iter().filter_map(|p| p.origin.label.as_deref()))
            .collect();
        let category = Category::ALL
            .into_iter()
            .find(|c| labels.iter().all(|l| c.part_names().contains(l)))
            .unwrap_or(Category::Chair);
        Self::of(category)
    }

    fn swap_edit(&self) -> String {
        format!("swap {}", self.swapped)
    }

    /// The swap's name, marked when the donated parts are fitted to the region they replace.
    fn swap_edit_fitted(&self, fit: Option<FitAxes>) -> String {
        match fit {
            None => self.swap_edit(),
            Some(FitAxes::All) => format!("{}, fitted", self.swap_edit()),
            Some(FitAxes::Height) => format!("{}, fitted in height", self.swap_edit()),
        }
    }

    fn stretch_edit(&self) -> String {
        format!("stretch {}", self.stretched)
    }

    /// `set` with the stretch applied, or `None` where it has no parts to stretch.
    fn stretched(&self, set: &PartSet, factor: f32) -> Result<Option<PartSet>, EvalError> {
        let parts = select_labelled(set, self.stretched);
        if parts.is_empty() {
            return Ok(None);
        }
        let centre = |j: usize| Vec3::from(set.parts[j].gaussian.mu);
        let mean = |of: &[usize]| of.iter().map(|&j| centre(j)).sum::<Vec3>() / of.len() as f32;
        let nearest = |to: Vec3| {
            parts
                .iter()
                .map(|&j| centre(j))
                .min_by(|a, b| a.distance(to).total_cmp(&b.distance(to)))
                .unwrap_or(to)
        };
        let mut out = set.clone();
        match self.stretch {
            Stretch::DownFromTop => {
                let top = parts.iter().map(|&j| centre(j).y).fold(f32::MIN, f32::max);
                let map = Affine::scale(Vec3::new(1.0, factor, 1.0), Vec3::new(0.0, top, 0.0));
                transform(&mut out, &parts, &map, false)?;
            }
            Stretch::AwayFromBase { base, carried } => {
                let (base, carried) = (select_labelled(set, base), select_labelled(set, carried));
                // Without a base the stem grows up from its lowest part.
                let anchor = if base.is_empty() {
                    parts.iter().map(|&j| centre(j).y).fold(f32::MAX, f32::min)
                } else {
                    nearest(mean(&base)).y
                };
                let map = Affine::scale(Vec3::new(1.0, factor, 1.0), Vec3::new(0.0, anchor, 0.0));
                transform(&mut out, &parts, &map, false)?;
                if !carried.is_empty() {
                    let end = nearest(mean(&carried)).y;
                    let lift =
                        Affine::translate(Vec3::new(0.0, (end - anchor) * (factor - 1.0), 0.0));
                    transform(&mut out, &carried, &lift, false)?;
                }
            }
            Stretch::Span { carried } => {
                let mut all = parts.clone();
                all.extend(select_labelled(set, carried));
                let map = Affine::scale(Vec3::new(factor, 1.0, 1.0), Vec3::ZERO);
                transform(&mut out, &all, &map, false)?;
            }
        }
        Ok(Some(out))
    }
}

/// One edited shape's figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EditedShape {
    /// The edit (`swap legs`, `stretch legs`, `move back`, `interpolate 0.5`, `generate`; a
    /// lamp's swap is `swap shade`, an airplane's `swap wings`: [`EditPlan`]).
    pub edit: String,
    /// The shapes it started from.
    pub inputs: Vec<String>,
    /// Connected pieces of the mesh.
    pub pieces: usize,
    /// Whether it was decoded from half the grid and mirrored.
    pub mirrored: bool,
    /// Whether the mesh is closed.
    pub closed: bool,
    /// Chamfer distance x 1e3 between the mesh and its mirror image under `x -> -x`.
    pub symmetry_x1e3: f64,
    /// Swaps: JSD x 1e2 of the area shares per ground-truth part against the input parts'.
    pub seg_x1e2: Option<f64>,
    /// Swaps: |area - input parts' area| / input parts' area, in percent.
    pub area_error_percent: Option<f64>,
    /// Stretches: how much of the stretch the mesh follows ([`stretch_followed`]).
    pub stretch_followed: Option<f64>,
}

/// Means over the shapes of one edit.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EditSummary {
    /// The edit.
    pub edit: String,
    /// Shapes.
    pub count: usize,
    /// Mean pieces.
    pub pieces: f64,
    /// Share in one piece.
    pub single_piece: f64,
    /// Share in at most two pieces.
    pub at_most_two: f64,
    /// Share decoded from half the grid and mirrored (the parts still in mirror pairs).
    pub mirrored: f64,
    /// Share closed.
    pub closed: f64,
    /// Mean mirror-symmetry error x 1e3.
    pub symmetry_x1e3: f64,
    /// Mean Seg. x 1e2 (swaps).
    pub seg_x1e2: Option<f64>,
    /// Mean area error in percent (swaps).
    pub area_error_percent: Option<f64>,
    /// Mean share of the stretch followed (stretches).
    pub stretch_followed: Option<f64>,
}

/// Part index consistency across training shapes.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PartConsistency {
    /// Per part index: its most common ground-truth label and the share of shapes where it
    /// has that label (parts explaining no labelled point count as disagreeing).
    pub per_index: Vec<(Option<String>, f64)>,
    /// Mean share over the indices.
    pub mean: f64,
    /// Shapes counted.
    pub shapes: usize,
}

/// The whole evaluation.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EditReport {
    /// The model's id.
    pub model: String,
    /// Options used.
    pub options: EditEvalOptions,
    /// Every edited shape.
    pub shapes: Vec<EditedShape>,
    /// Per edit, in battery order.
    pub summary: Vec<EditSummary>,
    /// Part index consistency over the training shapes that have samples.
    pub consistency: PartConsistency,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Area of a mesh's faces per ground-truth label of the part each face belongs to (faces of
/// unlabelled parts under `None`).
fn area_by_label(mesh: &TriMesh, set: &PartSet) -> BTreeMap<Option<String>, f64> {
    let mut areas = BTreeMap::new();
    let Some(parts) = &mesh.face_parts else {
        return areas;
    };
    for (f, &p) in parts.iter().enumerate() {
        let label = set
            .parts
            .get(usize::from(p))
            .and_then(|p| p.origin.label.clone());
        *areas.entry(label).or_insert(0.0) += f64::from(mesh.face_area(f));
    }
    areas
}

/// Seg. (JSD x 1e2 over labels) and area error (%) of `result` against `expected` areas.
fn mixing_measures(
    result: &BTreeMap<Option<String>, f64>,
    expected: &BTreeMap<Option<String>, f64>,
) -> (f64, f64) {
    let labels: Vec<&Option<String>> = result.keys().chain(expected.keys()).collect();
    let mut labels = labels;
    labels.sort();
    labels.dedup();
    let p: Vec<f64> = labels
        .iter()
        .map(|l| *result.get(*l).unwrap_or(&0.0))
        .collect();
    let q: Vec<f64> = labels
        .iter()
        .map(|l| *expected.get(*l).unwrap_or(&0.0))
        .collect();
    let (a, b) = (p.iter().sum::<f64>(), q.iter().sum::<f64>());
    (
        1e2 * jensen_shannon(&p, &q),
        100.0 * (a - b).abs() / b.max(f64::MIN_POSITIVE),
    )
}

/// Extent along `axis` of the faces of `mesh` that belong to `parts` (`None` without any).
fn extent_of_parts(mesh: &TriMesh, parts: &[usize], axis: usize) -> Option<f32> {
    let labels = mesh.face_parts.as_ref()?;
    let (mut low, mut high) = (f32::MAX, f32::MIN);
    for (face, &p) in mesh.faces.iter().zip(labels) {
        if parts.contains(&usize::from(p)) {
            for &v in face {
                let x = mesh.positions[v as usize][axis];
                (low, high) = (low.min(x), high.max(x));
            }
        }
    }
    (low <= high).then_some(high - low)
}

/// How much of a stretch by `factor` along `axis` a decode follows: the growth of the extent
/// of the stretched `parts`' faces from the unedited mesh `before` to the edited `after`, as a
/// share of the growth the map asks for: 1 where it grows by `factor`, 0 where it stays
/// (`None` where either mesh has no face of those parts).
pub fn stretch_followed(
    before: &TriMesh,
    after: &TriMesh,
    parts: &[usize],
    axis: usize,
    factor: f32,
) -> Option<f64> {
    let (from, to) = (
        extent_of_parts(before, parts, axis)?,
        extent_of_parts(after, parts, axis)?,
    );
    let asked = f64::from(from) * f64::from(factor - 1.0);
    (asked.abs() > f64::from(f32::EPSILON)).then(|| f64::from(to - from) / asked)
}

/// How far a mesh is from mirror-symmetric under `x -> -x`, on the Chamfer scale (x 1e3): the
/// mean squared distance from the mirror images of `points` surface samples to the surface
/// itself (two-sided by symmetry: the mirrored surface has the same samples mirrored). 0 up to
/// rounding for a mesh that is its own mirror image, without the sampling floor a Chamfer
/// distance between two point sets has.
pub fn mirror_error(mesh: &TriMesh, points: usize, seed: u64) -> f64 {
    let drawn = OrientedPoints::sample(mesh, points, &mut SeededRng::new(seed)).points;
    if drawn.is_empty() {
        return f64::NAN;
    }
    let tree = TriangleTree::new((0..mesh.faces.len()).map(|f| mesh.triangle(f)).collect());
    let mirrored: Vec<[f32; 3]> = drawn.iter().map(|p| [-p[0], p[1], p[2]]).collect();
    let distances = tree.distances(&mirrored);
    1e3 * distances.iter().map(|&d| f64::from(d).powi(2)).sum::<f64>() / distances.len() as f64
}

/// The part consistency of `sets` (labelled): per index, the share of sets where it carries
/// its most common label.
pub fn part_consistency(sets: &[PartSet]) -> PartConsistency {
    let parts = sets.iter().map(PartSet::len).max().unwrap_or(0);
    let per_index: Vec<(Option<String>, f64)> = (0..parts)
        .map(|j| {
            let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
            for s in sets {
                if let Some(l) = s.parts.get(j).and_then(|p| p.origin.label.as_deref()) {
                    *counts.entry(l).or_default() += 1;
                }
            }
            let top = counts.into_iter().max_by_key(|&(_, c)| c);
            match top {
                Some((label, c)) => (Some(label.to_string()), c as f64 / sets.len() as f64),
                None => (None, 0.0),
            }
        })
        .collect();
    let mean = per_index.iter().map(|(_, s)| s).sum::<f64>() / per_index.len().max(1) as f64;
    PartConsistency {
        per_index,
        mean,
        shapes: sets.len(),
    }
}

/// The swaps made of each pair: as taken, and fitted to the region they replace.
const SWAP_FITS: [Option<FitAxes>; 3] = [None, Some(FitAxes::All), Some(FitAxes::Height)];

/// The row of the training shapes decoded as they are, beside the edits made from them.
const UNEDITED: &str = "unedited";

/// Runs the battery on the model's first `options.shapes` training shapes, labelled from
/// their sample files in `data` (as `data prepare` wrote them for training).
pub fn evaluate_edits(
    model: &ShapeModel,
    data: &Path,
    options: &EditEvalOptions,
    mut progress: impl FnMut(&str),
) -> Result<(EditReport, EditSheet), EvalError> {
    let count = options.shapes.min(model.training_shapes().len());
    if count < 2 {
        return Err(EvalError::Options(format!(
            "shapes: at least 2 training shapes for the swaps (the model has {})",
            model.training_shapes().len()
        )));
    }
    let refine = RefineOptions {
        resolution: options.resolution,
        min_piece: options.min_piece,
        ..RefineOptions::default()
    };
    refine.check().map_err(crate::edit::EditError::from)?;
    let start = Instant::now();
    let mut sets = Vec::with_capacity(count);
    for i in 0..count {
        let mut set = model.training_shape(i)?;
        let path = data.join(&model.training_shapes()[i]);
        let samples = ShapeSamples::read(&path)
            .map_err(|e| EvalError::Options(format!("data: {}: {e}", path.display())))?;
        set.assign_labels(&samples);
        sets.push(set);
    }
    let plan = EditPlan::for_labels(&sets);
    let decode = |shape: &PreparedShape| -> Result<(TriMesh, bool), EvalError> {
        let (mesh, stats) = model.mesh(shape, &refine, Coloring::Parts)?;
        Ok((mesh, stats.mirrored))
    };
    let measure =
        |edit: &str, inputs: Vec<String>, (mesh, mirrored): &(TriMesh, bool)| EditedShape {
            edit: edit.to_string(),
            inputs,
            pieces: mesh.component_count(),
            mirrored: *mirrored,
            closed: mesh.is_watertight(),
            symmetry_x1e3: mirror_error(mesh, options.symmetry_points, options.seed),
            seg_x1e2: None,
            area_error_percent: None,
            stretch_followed: None,
        };
    let name = |s: &PartSet| s.parts[0].origin.shape.clone();
    let mut shapes = Vec::new();
    let decoded: Vec<(TriMesh, bool)> = sets
        .iter()
        .map(|s| decode(&model.prepare(s)?))
        .collect::<Result<_, EvalError>>()?;
    // The training shapes as decoded, unedited: what each edit starts from (an edit of a base
    // that is already in pieces keeps them).
    for (set, mesh) in sets.iter().zip(&decoded) {
        shapes.push(measure(UNEDITED, vec![name(set)], mesh));
    }
    let originals: Vec<TriMesh> = decoded.into_iter().map(|(mesh, _)| mesh).collect();
    let sheet_pairs = options.sheet_pairs.min(count / 2);
    let mut sheet = vec![None; sheet_pairs * EditSheet::COLUMNS];
    let mut show = |pair: usize, column: usize, caption: &str, mesh: &TriMesh| {
        if pair < sheet_pairs {
            sheet[pair * EditSheet::COLUMNS + column] = Some((caption.to_string(), mesh.clone()));
        }
    };
    for pair in 0..sheet_pairs {
        show(pair, 0, "", &originals[2 * pair]);
        show(pair, 1, "", &originals[2 * pair + 1]);
    }
    progress("swaps");
    for pair in (0..count - 1).step_by(2) {
        for (a, b) in [(pair, pair + 1), (pair + 1, pair)] {
            let (base, donor) = (&sets[a], &sets[b]);
            let (own, taken) = (
                select_labelled(base, plan.swapped),
                select_labelled(donor, plan.swapped),
            );
            if own.is_empty() || taken.is_empty() {
                continue;
            }
            // The input parts: the base's decode without its swapped parts, the donor's.
            let swapped = Some(plan.swapped.to_string());
            let mut expected = area_by_label(&originals[a], base);
            expected.remove(&swapped);
            if let Some(area) = area_by_label(&originals[b], donor).get(&swapped) {
                expected.insert(swapped, *area);
            }
            for fit in SWAP_FITS {
                let mut mixed = base.clone();
                replace(&mut mixed, &own, donor, &taken, fit)?;
                let mesh = decode(&model.prepare(&mixed)?)?;
                let (seg, area) = mixing_measures(&area_by_label(&mesh.0, &mixed), &expected);
                if a % 2 == 0 && fit.is_none() {
                    show(a / 2, 2, &plan.swap_edit().to_uppercase(), &mesh.0);
                }
                shapes.push(EditedShape {
                    seg_x1e2: Some(seg),
                    area_error_percent: Some(area),
                    ..measure(
                        &plan.swap_edit_fitted(fit),
                        vec![name(base), name(donor)],
                        &mesh,
                    )
                });
            }
        }
    }
    progress("stretches and moves");
    for (i, set) in sets.iter().enumerate() {
        if let Some(stretched) = plan.stretched(set, options.stretch)? {
            let mesh = decode(&model.prepare(&stretched)?)?;
            if i % 2 == 0 {
                show(i / 2, 3, &plan.stretch_edit().to_uppercase(), &mesh.0);
            }
            let followed = stretch_followed(
                &originals[i],
                &mesh.0,
                &select_labelled(set, plan.stretched),
                plan.stretch.axis(),
                options.stretch,
            );
            shapes.push(EditedShape {
                stretch_followed: followed,
                ..measure(&plan.stretch_edit(), vec![name(set)], &mesh)
            });
        }
        let back = select_labelled(set, "back");
        if !back.is_empty() {
            let mut moved = set.clone();
            let map = Affine::translate(Vec3::new(0.0, 0.0, -options.back_shift));
            transform(&mut moved, &back, &map, false)?;
            let mesh = decode(&model.prepare(&moved)?)?;
            shapes.push(measure("move back", vec![name(set)], &mesh));
        }
    }
    progress("interpolations");
    for pair in (0..count - 1).step_by(2) {
        let (a, b) = (&sets[pair], &sets[pair + 1]);
        let all: Vec<usize> = (0..a.len()).collect();
        let target = interpolation_target(a, b, &all)?;
        let mesh = decode(&model.prepare_blend(&[(a, 0.5), (&target, 0.5)])?)?;
        show(pair / 2, 4, "INTERPOLATE 0.5", &mesh.0);
        shapes.push(measure("interpolate 0.5", vec![name(a), name(b)], &mesh));
    }
    progress("generation");
    for set in model.generate(count, options.seed) {
        let mesh = decode(&model.prepare(&set)?)?;
        shapes.push(measure("generate", vec![name(&set)], &mesh));
    }
    let summary = std::iter::once(UNEDITED.to_string())
        .chain(SWAP_FITS.map(|fit| plan.swap_edit_fitted(fit)))
        .chain([
            plan.stretch_edit(),
            "move back".into(),
            "interpolate 0.5".into(),
            "generate".into(),
        ])
        .map(|edit| summarise(&edit, &shapes))
        .filter(|s| s.count > 0)
        .collect();
    let mut tiles = EditSheet::default();
    for (k, tile) in sheet.into_iter().enumerate() {
        let (pair, column) = (k / EditSheet::COLUMNS, k % EditSheet::COLUMNS);
        let (edit, mesh) = tile.unwrap_or_else(|| ("NOT APPLICABLE".into(), TriMesh::default()));
        let shape = if column == 1 { 2 * pair + 1 } else { 2 * pair };
        tiles.tiles.push(mesh);
        tiles.captions.push(
            [name(&sets[shape]), edit]
                .into_iter()
                .filter(|line| !line.is_empty())
                .collect(),
        );
    }
    let report = EditReport {
        model: model.id().to_string(),
        options: options.clone(),
        shapes,
        summary,
        consistency: part_consistency(&sets),
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((report, tiles))
}

fn summarise(edit: &str, shapes: &[EditedShape]) -> EditSummary {
    let of: Vec<&EditedShape> = shapes.iter().filter(|s| s.edit == edit).collect();
    let n = of.len().max(1) as f64;
    let mean = |f: &dyn Fn(&EditedShape) -> f64| of.iter().map(|s| f(s)).sum::<f64>() / n;
    let optional = |f: &dyn Fn(&EditedShape) -> Option<f64>| {
        let v: Vec<f64> = of.iter().filter_map(|s| f(s)).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    EditSummary {
        edit: edit.to_string(),
        count: of.len(),
        pieces: mean(&|s| s.pieces as f64),
        single_piece: mean(&|s| f64::from(u8::from(s.pieces == 1))),
        at_most_two: mean(&|s| f64::from(u8::from(s.pieces <= 2))),
        mirrored: mean(&|s| f64::from(u8::from(s.mirrored))),
        closed: mean(&|s| f64::from(u8::from(s.closed))),
        symmetry_x1e3: mean(&|s| s.symmetry_x1e3),
        seg_x1e2: optional(&|s| s.seg_x1e2),
        area_error_percent: optional(&|s| s.area_error_percent),
        stretch_followed: optional(&|s| s.stretch_followed),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::{Part, PartOrigin};
    use crate::geometry::Gaussian;

    fn labelled(labels: &[Option<&str>]) -> PartSet {
        PartSet {
            model: "m".into(),
            dim_h: 1,
            parts: labels
                .iter()
                .enumerate()
                .map(|(j, l)| Part {
                    code: vec![0.0],
                    gaussian: Gaussian::from_canonical(&[0.0; 16]),
                    origin: PartOrigin {
                        shape: "s".into(),
                        index: j,
                        label: l.map(str::to_string),
                    },
                    edited: false,
                })
                .collect(),
        }
    }

    /// Parts at `(x, y)` with their labels, in an unrotated frame.
    fn placed(parts: &[(&str, f32, f32)]) -> PartSet {
        let mut set = labelled(&parts.iter().map(|p| Some(p.0)).collect::<Vec<_>>());
        for (part, &(_, x, y)) in set.parts.iter_mut().zip(parts) {
            part.gaussian = Gaussian {
                mu: [x, y, 0.0],
                axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                phi: 0.0,
                lambda: [0.01, 0.04, 0.02],
            };
        }
        set
    }

    fn centres(set: &PartSet) -> Vec<[f32; 2]> {
        let round = |v: f32| (v * 1e4).round() / 1e4;
        set.parts
            .iter()
            .map(|p| [round(p.gaussian.mu[0]), round(p.gaussian.mu[1])])
            .collect()
    }

    #[test]
    fn the_plan_follows_the_category_of_the_labels() {
        let plan = |labels: &[&str]| {
            EditPlan::for_labels(&[placed(
                &labels.iter().map(|&l| (l, 0.0, 0.0)).collect::<Vec<_>>(),
            )])
        };
        assert_eq!(plan(&["seat", "legs"]).swapped, "legs");
        assert_eq!(plan(&["top", "shelf"]), EditPlan::of(Category::Table));
        assert_eq!(plan(&["base", "stem", "shade"]).swapped, "shade");
        assert_eq!(plan(&["fuselage", "wings"]).stretched, "wings");
        assert_eq!(plan(&["wheel"]), EditPlan::of(Category::Chair));
    }

    #[test]
    fn a_stem_grows_away_from_its_base_and_carries_the_shade() {
        let lamp = EditPlan::of(Category::Lamp);
        let floor = placed(&[
            ("base", 0.0, -0.4),
            ("stem", 0.0, -0.3),
            ("stem", 0.0, 0.0),
            ("stem", 0.0, 0.3),
            ("shade", 0.0, 0.45),
        ]);
        let tall = lamp.stretched(&floor, 1.5).unwrap().unwrap();
        let expected = [
            [0.0, -0.4],
            [0.0, -0.3],
            [0.0, 0.15],
            [0.0, 0.6],
            [0.0, 0.75],
        ];
        assert_eq!(centres(&tall), expected);
        // A pendant hangs from its base: the stem grows down and the shade goes with it.
        let pendant = placed(&[
            ("base", 0.0, 0.45),
            ("stem", 0.0, 0.3),
            ("stem", 0.0, -0.3),
            ("shade", 0.0, -0.45),
        ]);
        let long = lamp.stretched(&pendant, 1.5).unwrap().unwrap();
        assert_eq!(
            centres(&long),
            [[0.0, 0.45], [0.0, 0.3], [0.0, -0.6], [0.0, -0.75]]
        );
        assert!(
            lamp.stretched(&placed(&[("base", 0.0, 0.0)]), 1.5)
                .unwrap()
                .is_none()
        );
        // No base labelled: the stem grows up from its lowest part.
        let baseless = placed(&[
            ("stem", 0.0, 0.3),
            ("stem", 0.0, -0.3),
            ("shade", 0.0, 0.45),
        ]);
        let grown = lamp.stretched(&baseless, 1.5).unwrap().unwrap();
        assert_eq!(centres(&grown), [[0.0, 0.6], [0.0, -0.3], [0.0, 0.75]]);
    }

    #[test]
    fn wings_and_their_engines_stretch_in_span_about_the_mirror_plane() {
        let plane = placed(&[
            ("fuselage", 0.0, 0.0),
            ("wings", 0.3, 0.0),
            ("wings", -0.3, 0.0),
            ("engines", 0.2, -0.05),
            ("engines", -0.2, -0.05),
        ]);
        let wide = EditPlan::of(Category::Airplane)
            .stretched(&plane, 1.5)
            .unwrap()
            .unwrap();
        let expected = [
            [0.0, 0.0],
            [0.45, 0.0],
            [-0.45, 0.0],
            [0.3, -0.05],
            [-0.3, -0.05],
        ];
        assert_eq!(centres(&wide), expected);
        assert!(wide.mirror_twins().is_some(), "still in mirror pairs");
    }

    #[test]
    fn consistency_counts_the_most_common_label_per_index() {
        let sets = [
            labelled(&[Some("legs"), Some("seat")]),
            labelled(&[Some("legs"), Some("back")]),
            labelled(&[Some("seat"), None]),
            labelled(&[Some("legs"), Some("back")]),
        ];
        let c = part_consistency(&sets);
        assert_eq!(c.per_index[0], (Some("legs".into()), 0.75));
        assert_eq!(c.per_index[1], (Some("back".into()), 0.5));
        assert_eq!(c.mean, 0.625);
    }

    #[test]
    fn mixing_measures_are_zero_for_equal_areas_and_grow_with_difference() {
        let areas = |legs: f64, seat: f64| {
            BTreeMap::from([
                (Some("legs".to_string()), legs),
                (Some("seat".to_string()), seat),
            ])
        };
        assert_eq!(
            mixing_measures(&areas(1.0, 2.0), &areas(1.0, 2.0)),
            (0.0, 0.0)
        );
        let (seg, area) = mixing_measures(&areas(2.0, 2.0), &areas(1.0, 2.0));
        assert!(seg > 0.0);
        assert!((area - 100.0 / 3.0).abs() < 1e-9, "{area}");
    }

    #[test]
    fn a_symmetric_mesh_mirrors_onto_itself_and_a_shifted_one_does_not() {
        let square = |x0: f32| {
            TriMesh::new(
                vec![
                    [x0, 0.0, 0.0],
                    [x0 + 1.0, 0.0, 0.0],
                    [x0 + 1.0, 1.0, 0.0],
                    [x0, 1.0, 0.0],
                ],
                vec![[0, 1, 2], [0, 2, 3]],
            )
        };
        let centred = mirror_error(&square(-0.5), 4000, 1);
        let shifted = mirror_error(&square(0.0), 4000, 1);
        assert!(centred < 1e-9, "{centred}");
        assert!(shifted > 100.0, "{shifted} against {centred}");
    }

    #[test]
    fn a_stretch_is_followed_in_the_share_its_parts_grow() {
        // Part 0 a leg from y = 0 to `height`, part 1 a seat above it that never moves.
        let chair = |height: f32| {
            let mut mesh = TriMesh::new(
                vec![
                    [0.0, 0.0, 0.0],
                    [0.1, 0.0, 0.0],
                    [0.0, height, 0.0],
                    [0.0, 1.0, 0.0],
                    [1.0, 1.0, 0.0],
                    [0.0, 1.1, 0.0],
                ],
                vec![[0, 1, 2], [3, 4, 5]],
            );
            mesh.face_parts = Some(vec![0, 1]);
            mesh
        };
        let before = chair(0.5);
        let followed = |after: f32| stretch_followed(&before, &chair(after), &[0], 1, 1.5);
        assert_eq!(followed(0.75), Some(1.0));
        assert_eq!(followed(0.5), Some(0.0));
        assert_eq!(followed(0.625), Some(0.5));
        assert_eq!(
            stretch_followed(&before, &chair(0.75), &[0], 0, 1.5),
            Some(0.0)
        );
        assert_eq!(stretch_followed(&before, &chair(0.75), &[2], 1, 1.5), None);
        assert_eq!(stretch_followed(&before, &chair(0.75), &[0], 1, 1.0), None);
    }
}
