//! `eval inversion`: meshes the model has not seen, inverted (or part sets inverted before),
//! decoded to meshes and measured against the meshes they came from, as in the paper's
//! Table 2: Chamfer distance on 30,000 points, EMD on 1,024, mesh accuracy, F-scores, normal
//! consistency, IoU against the mesh's occupancy, pieces and closedness.

use super::{EvalError, Summary};
use crate::data::prepare::{PrepareOptions, prepare_one};
use crate::data::samples::ShapeSamples;
use crate::edit::{Coloring, PartSet, PreparedShape, ShapeModel};
use crate::geometry::{ComparisonOptions, RefineOptions, TriMesh, compare_meshes};
use crate::limits::CancelToken;
use crate::mesh_io::read_mesh;
use crate::model::InversionConfig;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What `eval inversion` does per shape.
#[derive(Clone, Debug)]
pub struct InversionEvalOptions {
    /// Point counts, thresholds and seed of the distances.
    pub comparison: ComparisonOptions,
    /// How the result meshes are extracted.
    pub refine: RefineOptions,
    /// The inversion's settings (its seed among them).
    pub inversion: InversionConfig,
    /// How the meshes are sampled for inversion and IoU (normalised as `data prepare` does).
    pub prepare: PrepareOptions,
    /// Meshes inverted together.
    pub batch: usize,
    /// Where part sets inverted before are read (`DIR/STEM.spgp`) instead of inverting.
    pub part_sets: Option<PathBuf>,
}

/// One shape's figures. Distances are in the normalised frame (unit sphere x 0.9), scaled as
/// the paper prints them.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct InvertedShape {
    /// Shape name (the mesh's file stem).
    pub name: String,
    /// The mesh file.
    pub mesh: PathBuf,
    /// Chamfer distance x 1e3.
    pub chamfer_x1e3: f64,
    /// Earth mover's distance x 1e3 (mean matched distance).
    pub emd_x1e3: f64,
    /// Mesh accuracy (90% of result points lie within it of the reference) x 1e3.
    pub accuracy_x1e3: f64,
    /// F-score at each threshold of the options, in order.
    pub f_scores: Vec<f64>,
    /// Mean absolute cosine between nearest neighbours' normals, both ways.
    pub normal_consistency: f64,
    /// IoU of the decoded occupancy against the mesh's at uniform cube points of a draw the
    /// inversion did not see.
    pub iou: f64,
    /// Connected pieces of the result mesh.
    pub pieces: usize,
    /// Whether the result mesh is closed.
    pub closed: bool,
    /// Faces of the result mesh.
    pub faces: usize,
    /// Chamfer distance x 1e3 between two independent draws from the reference itself: the
    /// least a perfect result can score with these point counts.
    pub chamfer_floor_x1e3: f64,
    /// Earth mover's distance x 1e3 between two independent draws from the reference.
    pub emd_floor_x1e3: f64,
}

/// A shape that could not be evaluated, and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FailedShape {
    /// The mesh file.
    pub mesh: PathBuf,
    /// What went wrong.
    pub problem: String,
}

/// Figures over all evaluated shapes.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct InversionSummary {
    /// Shapes evaluated.
    pub shapes: usize,
    /// Chamfer distance x 1e3.
    pub chamfer_x1e3: Summary,
    /// Earth mover's distance x 1e3.
    pub emd_x1e3: Summary,
    /// Mesh accuracy x 1e3.
    pub accuracy_x1e3: Summary,
    /// Mean F-score per threshold.
    pub f_scores: Vec<f64>,
    /// Mean normal consistency.
    pub normal_consistency: f64,
    /// Mean IoU.
    pub iou: f64,
    /// Mean pieces per result.
    pub pieces: f64,
    /// Share of results in one piece.
    pub single_piece: f64,
    /// Share of closed results.
    pub closed: f64,
    /// Mean Chamfer floor x 1e3 (the reference against itself).
    pub chamfer_floor_x1e3: f64,
    /// Mean EMD floor x 1e3.
    pub emd_floor_x1e3: f64,
}

/// The whole evaluation.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct InversionReport {
    /// The model's id (SHA-256 of its weights).
    pub model: String,
    /// Point counts, F-score thresholds and seed.
    pub comparison: ComparisonOptions,
    /// Cells per axis of the result meshes.
    pub resolution: u32,
    /// Whether part sets were read instead of inverted.
    pub from_part_sets: bool,
    /// Meshes inverted together.
    pub batch: usize,
    /// Per shape, in input order.
    pub shapes: Vec<InvertedShape>,
    /// Shapes that could not be evaluated.
    pub failed: Vec<FailedShape>,
    /// Aggregates over `shapes`.
    pub summary: InversionSummary,
    /// Wall-clock seconds of the whole evaluation.
    pub seconds: f64,
}

/// Mixed into the preparation seed for the held-out draw that IoU is measured on.
const HELD_OUT_STREAM: u64 = 0x4e1d_0017;

/// A reference mesh beside its result and the part set it decoded from.
pub struct ShapePair {
    /// The part set (inverted, or read).
    pub parts: PartSet,
    /// The input mesh, normalised.
    pub reference: TriMesh,
    /// The decoded mesh, part-coloured.
    pub result: TriMesh,
}

/// IoU of a decoded shape's occupancy against the samples' own labels at their uniform cube
/// points (the winding-number occupancy of the mesh the samples came from).
pub fn occupancy_iou(model: &ShapeModel, shape: &PreparedShape, samples: &ShapeSamples) -> f64 {
    let uniform = &samples.points[..samples.header.uniform];
    let truth = &samples.labels[..samples.header.uniform];
    let logits = model.occupancy(shape, uniform);
    let (mut both, mut either) = (0usize, 0usize);
    for (&l, &t) in logits.iter().zip(truth) {
        both += usize::from(l > 0.0 && t == 1);
        either += usize::from(l > 0.0 || t == 1);
    }
    both as f64 / either.max(1) as f64
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned()
}

/// Evaluates `meshes` (inverted `options.batch` at a time, or read from `options.part_sets`),
/// calling `progress` with each finished shape's name. Meshes that cannot be prepared or
/// decode to nothing are listed in [`InversionReport::failed`]; the pairs are in the order of
/// [`InversionReport::shapes`].
pub fn evaluate_inversions(
    model: &ShapeModel,
    meshes: &[PathBuf],
    options: &InversionEvalOptions,
    mut progress: impl FnMut(&str),
) -> Result<(InversionReport, Vec<ShapePair>), EvalError> {
    if meshes.is_empty() {
        return Err(EvalError::NoShapes);
    }
    if options.batch == 0 {
        return Err(EvalError::Options(
            "batch: at least one mesh per batch".into(),
        ));
    }
    options.prepare.check().map_err(EvalError::Options)?;
    options
        .refine
        .check()
        .map_err(crate::edit::EditError::from)?;
    let start = Instant::now();
    let mut shapes = Vec::new();
    let mut pairs = Vec::new();
    let mut failed = Vec::new();
    for batch in meshes.chunks(options.batch) {
        let mut ready = Vec::new();
        for path in batch {
            // IoU is measured at the uniform points of a second draw (the inversion fits the
            // first), so that draw makes no near-surface points and a single interior one.
            let held_out = PrepareOptions {
                seed: options.prepare.seed ^ HELD_OUT_STREAM,
                interior: 1,
                near: 0,
                sigmas: Vec::new(),
                ..options.prepare.clone()
            };
            match prepare_one(path, &options.prepare).and_then(|s| {
                let h = prepare_one(path, &held_out)?;
                Ok((s, h))
            }) {
                Ok((samples, held_out)) => {
                    // The mesh in the samples' frame: turned as prepared, then normalised.
                    let mut reference = read_mesh(path)?;
                    let turn =
                        glam::Mat3::from_cols_array_2d(&samples.header.orientation).transpose();
                    for p in &mut reference.positions {
                        let turned = (turn * glam::Vec3::from(*p)).to_array();
                        *p = samples.header.normalization.apply(turned);
                    }
                    ready.push((path, samples, held_out, reference));
                }
                Err(problem) => failed.push(FailedShape {
                    mesh: path.clone(),
                    problem,
                }),
            }
        }
        if ready.is_empty() {
            continue;
        }
        let names: Vec<String> = ready.iter().map(|(p, ..)| stem(p)).collect();
        let sets: Vec<PartSet> = match &options.part_sets {
            Some(dir) => names
                .iter()
                .map(|n| PartSet::read(&dir.join(format!("{n}.spgp"))))
                .collect::<Result<_, _>>()?,
            None => {
                let samples: Vec<ShapeSamples> = ready.iter().map(|(_, s, ..)| s.clone()).collect();
                model
                    .invert(
                        &samples,
                        &names,
                        &options.inversion,
                        &CancelToken::new(),
                        |_| {},
                    )?
                    .0
            }
        };
        for ((name, set), (path, _, held_out, reference)) in names.iter().zip(sets).zip(ready) {
            let shape = model.prepare(&set)?;
            let iou = occupancy_iou(model, &shape, &held_out);
            let (result, _) = model.mesh(&shape, &options.refine, Coloring::Parts)?;
            let comparisons = compare_meshes(&result, &reference, &options.comparison)
                .zip(compare_meshes(&reference, &reference, &options.comparison));
            let Some((c, floor)) = comparisons else {
                failed.push(FailedShape {
                    mesh: path.clone(),
                    problem: "the decoded shape is empty (no surface at level 0)".into(),
                });
                continue;
            };
            shapes.push(InvertedShape {
                name: name.clone(),
                mesh: path.clone(),
                chamfer_x1e3: 1e3 * c.surface.chamfer,
                emd_x1e3: 1e3 * c.emd,
                accuracy_x1e3: 1e3 * c.surface.accuracy,
                f_scores: c.surface.f_scores.iter().map(|f| f.f_score).collect(),
                normal_consistency: c.surface.normal_consistency,
                iou,
                pieces: c.pieces,
                closed: c.closed,
                faces: result.faces.len(),
                chamfer_floor_x1e3: 1e3 * floor.surface.chamfer,
                emd_floor_x1e3: 1e3 * floor.emd,
            });
            pairs.push(ShapePair {
                parts: set,
                reference,
                result,
            });
            progress(name);
        }
    }
    let summary = summarise(&shapes, options.comparison.thresholds.len());
    Ok((
        InversionReport {
            model: model.id().to_string(),
            comparison: options.comparison.clone(),
            resolution: options.refine.resolution,
            from_part_sets: options.part_sets.is_some(),
            batch: options.batch,
            shapes,
            failed,
            summary,
            seconds: start.elapsed().as_secs_f64(),
        },
        pairs,
    ))
}

fn summarise(shapes: &[InvertedShape], thresholds: usize) -> InversionSummary {
    let column = |f: &dyn Fn(&InvertedShape) -> f64| shapes.iter().map(f).collect::<Vec<_>>();
    let mean = |f: &dyn Fn(&InvertedShape) -> f64| Summary::of(&column(f)).mean;
    InversionSummary {
        shapes: shapes.len(),
        chamfer_x1e3: Summary::of(&column(&|s| s.chamfer_x1e3)),
        emd_x1e3: Summary::of(&column(&|s| s.emd_x1e3)),
        accuracy_x1e3: Summary::of(&column(&|s| s.accuracy_x1e3)),
        f_scores: (0..thresholds).map(|t| mean(&|s| s.f_scores[t])).collect(),
        normal_consistency: mean(&|s| s.normal_consistency),
        iou: mean(&|s| s.iou),
        pieces: mean(&|s| s.pieces as f64),
        single_piece: mean(&|s| f64::from(u8::from(s.pieces == 1))),
        closed: mean(&|s| f64::from(u8::from(s.closed))),
        chamfer_floor_x1e3: mean(&|s| s.chamfer_floor_x1e3),
        emd_floor_x1e3: mean(&|s| s.emd_floor_x1e3),
    }
}

impl InversionReport {
    /// The per-shape table as CSV (a header line, then one line per shape).
    pub fn to_csv(&self) -> String {
        let thresholds: Vec<String> = self
            .comparison
            .thresholds
            .iter()
            .map(|t| format!("f_score_{t}"))
            .collect();
        let mut out = format!(
            "name,mesh,chamfer_x1e3,emd_x1e3,accuracy_x1e3,{},normal_consistency,iou,pieces,closed,faces,chamfer_floor_x1e3,emd_floor_x1e3\n",
            thresholds.join(",")
        );
        for s in &self.shapes {
            let f: Vec<String> = s.f_scores.iter().map(|f| format!("{f:.4}")).collect();
            out.push_str(&format!(
                "{},{},{:.4},{:.3},{:.3},{},{:.4},{:.4},{},{},{},{:.4},{:.3}\n",
                csv_field(&s.name),
                csv_field(&s.mesh.display().to_string()),
                s.chamfer_x1e3,
                s.emd_x1e3,
                s.accuracy_x1e3,
                f.join(","),
                s.normal_consistency,
                s.iou,
                s.pieces,
                s.closed,
                s.faces,
                s.chamfer_floor_x1e3,
                s.emd_floor_x1e3
            ));
        }
        out
    }

    /// Caption lines for one shape's result on a contact sheet (at most 21 characters, the
    /// width of a 256-pixel tile).
    pub fn caption(&self, s: &InvertedShape) -> Vec<String> {
        let f: Vec<String> = self
            .comparison
            .thresholds
            .iter()
            .zip(&s.f_scores)
            .map(|(t, f)| format!("F{} {f:.2}", t.to_string().trim_start_matches('0')))
            .collect();
        vec![
            format!("CD {:.3} EMD {:.1}", s.chamfer_x1e3, s.emd_x1e3),
            f.join(" "),
            format!("IOU {:.2} NC {:.2}", s.iou, s.normal_consistency),
            format!(
                "{} PIECE{} {}",
                s.pieces,
                if s.pieces == 1 { "" } else { "S" },
                if s.closed { "CLOSED" } else { "OPEN" }
            ),
        ]
    }
}

/// A CSV field, quoted when it holds a comma, quote or line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(name: &str, chamfer: f64, pieces: usize, closed: bool) -> InvertedShape {
        InvertedShape {
            name: name.into(),
            mesh: PathBuf::from(format!("in/{name}.obj")),
            chamfer_x1e3: chamfer,
            emd_x1e3: 10.0,
            accuracy_x1e3: 5.0,
            f_scores: vec![0.5, 0.8],
            normal_consistency: 0.9,
            iou: 0.7,
            pieces,
            closed,
            faces: 100,
            chamfer_floor_x1e3: 0.1,
            emd_floor_x1e3: 40.0,
        }
    }

    #[test]
    fn the_summary_counts_pieces_and_closed_shapes() {
        let shapes = [shape("a", 1.0, 1, true), shape("b", 3.0, 3, false)];
        let s = summarise(&shapes, 2);
        assert_eq!(s.shapes, 2);
        assert_eq!(s.chamfer_x1e3.mean, 2.0);
        assert_eq!(s.pieces, 2.0);
        assert_eq!(s.single_piece, 0.5);
        assert_eq!(s.closed, 0.5);
        assert_eq!(s.f_scores, vec![0.5, 0.8]);
    }

    #[test]
    fn csv_has_one_line_per_shape_and_quotes_awkward_names() {
        let report = InversionReport {
            model: "m".into(),
            comparison: ComparisonOptions::default(),
            resolution: 64,
            from_part_sets: false,
            batch: 8,
            shapes: vec![shape("a", 1.0, 1, true), shape("b,\"c\"", 2.0, 2, false)],
            failed: Vec::new(),
            summary: summarise(&[], 2),
            seconds: 0.0,
        };
        let csv = report.to_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(
            lines[0].contains("f_score_0.01,f_score_0.02"),
            "{}",
            lines[0]
        );
        assert!(lines[2].starts_with("\"b,\"\"c\"\"\","), "{}", lines[2]);
        assert_eq!(lines[1].split(',').count(), lines[0].split(',').count());
        let caption = report.caption(&report.shapes[1]);
        assert_eq!(caption[1], "F.01 0.50 F.02 0.80");
        assert_eq!(caption[3], "2 PIECES OPEN");
        assert!(caption.iter().all(|l| l.len() <= 21), "{caption:?}");
    }
}
