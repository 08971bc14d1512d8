//! Part metrics of the paper's ablation (section 4.4, Table 4): reconstruction IoU,
//! latent-to-part correspondence (Cor.) and coverage (Cov.), from ground-truth part labels.

use super::decoder::Chunking;
use super::kernels::Precision;
use super::network::Spaghetti;
use crate::data::samples::ShapeSamples;
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Ground truth for one shape: labelled interior points and labelled cube points.
pub struct PartGroundTruth<'a> {
    /// Points inside the shape.
    pub interior: &'a [[f32; 3]],
    /// Part label per interior point (values >= `parts` are unknown and skipped).
    pub interior_parts: &'a [u8],
    /// Uniform points in the cube.
    pub uniform: &'a [[f32; 3]],
    /// Inside (1) or outside (0) per uniform point.
    pub uniform_labels: &'a [u8],
    /// Number of ground-truth parts.
    pub parts: usize,
}

impl<'a> PartGroundTruth<'a> {
    /// The ground truth stored in a sample file: its interior points with part labels and its
    /// uniform cube points.
    pub fn from_samples(s: &'a ShapeSamples) -> Self {
        Self {
            interior: &s.interior,
            interior_parts: &s.interior_parts,
            uniform: &s.points[..s.header.uniform],
            uniform_labels: &s.labels[..s.header.uniform],
            parts: s.header.part_names.len(),
        }
    }
}

/// What limits one ground-truth part's correspondence in one shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartDetail {
    /// The ground-truth part's index.
    pub part: usize,
    /// Gaussians mapped to the part.
    pub gaussians: usize,
    /// Fraction of the part's interior points whose most likely Gaussian is mapped to it.
    pub attributed: f64,
    /// Fraction of the part's interior points that the full decode puts inside.
    pub inside_full: f64,
    /// Fraction of the part's interior points that the decode from its Gaussians alone puts
    /// inside.
    pub inside_alone: f64,
    /// IoU of the decode from its Gaussians alone against the part (its share of Cor.).
    pub correspondence: f64,
}

/// The three scores for one shape (or averaged over shapes).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PartScores {
    /// IoU of the full decode against the shape, over the interior and the cube points (the
    /// paper's protocol, which samples the inside far more densely than the outside).
    pub reconstruction: f64,
    /// IoU of the full decode against the shape over the cube points alone: inside and outside
    /// weighed by volume alike.
    pub cube_reconstruction: f64,
    /// Mean over ground-truth parts of the IoU of the decode restricted to that part's
    /// Gaussians against the part.
    pub correspondence: f64,
    /// IoU of the union of the per-part decodes against the full decode.
    pub coverage: f64,
}

/// Intersection over union of two masks (1 when both are empty).
pub fn iou(pred: &[bool], truth: &[bool]) -> f64 {
    let (mut i, mut u) = (0usize, 0usize);
    for (&p, &t) in pred.iter().zip(truth) {
        i += usize::from(p && t);
        u += usize::from(p || t);
    }
    if u == 0 { 1.0 } else { i as f64 / u as f64 }
}

fn tensor_points(points: &[[f32; 3]], device: &Device) -> Tensor<3> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [1, points.len(), 3]), device)
}

fn fraction(count: usize, of: usize) -> f64 {
    if of == 0 {
        0.0
    } else {
        count as f64 / of as f64
    }
}

/// Scores shape code `z_a` `[1, dim_z]` against its ground truth, with a [`PartDetail`] for
/// every ground-truth part the shape has. Each interior point is attributed to its most likely
/// Gaussian; each Gaussian is mapped to the ground-truth part most of its points carry; each
/// part is then decoded from its Gaussians alone.
pub fn part_scores(
    model: &Spaghetti,
    z_a: Tensor<2>,
    truth: &PartGroundTruth,
    device: &Device,
) -> (PartScores, Vec<PartDetail>) {
    let parts = model.decompose(z_a);
    let m = parts.gaussians.dims()[1];
    let interior = tensor_points(truth.interior, device);
    let owner: Tensor<3, Int> = parts.gaussians.log_weighted_density(interior).argmax(1);
    let owner: Vec<i64> = owner
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("int owners");
    let mut votes = vec![vec![0usize; truth.parts]; m];
    for (&j, &label) in owner.iter().zip(truth.interior_parts) {
        if (label as usize) < truth.parts {
            votes[j as usize][label as usize] += 1;
        }
    }
    let gaussian_part: Vec<Option<usize>> = votes
        .iter()
        .map(|v| {
            v.iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .max_by_key(|(_, c)| **c)
                .map(|(k, _)| k)
        })
        .collect();

    let points: Vec<[f32; 3]> = truth
        .interior
        .iter()
        .chain(truth.uniform)
        .copied()
        .collect();
    let full_truth: Vec<bool> = truth
        .interior
        .iter()
        .map(|_| true)
        .chain(truth.uniform_labels.iter().map(|&l| l == 1))
        .collect();
    let query = tensor_points(&points, device);
    let decode = |keep: Option<Vec<f32>>| -> Vec<bool> {
        let keep = keep.map(|k| Tensor::<2>::from_data(TensorData::new(k, [1, m]), device));
        let contextual = model.mix(parts.codes.clone(), &parts.gaussians, keep.clone());
        let logits: Vec<f32> = model
            .occupancy(
                query.clone(),
                contextual,
                keep,
                Chunking::Balanced,
                Precision::F32,
            )
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 logits");
        logits.into_iter().map(|l| l > 0.0).collect()
    };
    let full = decode(None);
    let reconstruction = iou(&full, &full_truth);
    let cube = truth.interior.len()..points.len();
    let cube_reconstruction = iou(&full[cube.clone()], &full_truth[cube]);

    // Cube points inside the shape have no part label: they are left out of Cor.
    let counted: Vec<bool> = truth
        .interior
        .iter()
        .map(|_| true)
        .chain(truth.uniform_labels.iter().map(|&l| l == 0))
        .collect();
    let mut union = vec![false; points.len()];
    let mut details = Vec::new();
    for k in 0..truth.parts {
        let members: Vec<usize> = (0..truth.interior.len())
            .filter(|&i| truth.interior_parts[i] as usize == k)
            .collect();
        if members.is_empty() {
            continue;
        }
        let attributed = members
            .iter()
            .filter(|&&i| gaussian_part[owner[i] as usize] == Some(k))
            .count();
        let inside_full = members.iter().filter(|&&i| full[i]).count();
        let mut detail = PartDetail {
            part: k,
            gaussians: gaussian_part.iter().filter(|g| **g == Some(k)).count(),
            attributed: fraction(attributed, members.len()),
            inside_full: fraction(inside_full, members.len()),
            inside_alone: 0.0,
            correspondence: 0.0,
        };
        let part_truth: Vec<bool> = truth
            .interior_parts
            .iter()
            .map(|&l| l as usize == k)
            .chain(truth.uniform.iter().map(|_| false))
            .collect();
        let keep: Vec<f32> = gaussian_part
            .iter()
            .map(|p| if *p == Some(k) { 1.0 } else { 0.0 })
            .collect();
        if detail.gaussians == 0 {
            details.push(detail);
            continue;
        }
        let pred = decode(Some(keep));
        detail.inside_alone = fraction(members.iter().filter(|&&i| pred[i]).count(), members.len());
        for (u, &p) in union.iter_mut().zip(&pred) {
            *u |= p;
        }
        let (p, t): (Vec<bool>, Vec<bool>) = pred
            .iter()
            .zip(&part_truth)
            .zip(&counted)
            .filter(|(_, c)| **c)
            .map(|((p, t), _)| (*p, *t))
            .unzip();
        detail.correspondence = iou(&p, &t);
        details.push(detail);
    }
    let correspondence =
        details.iter().map(|d| d.correspondence).sum::<f64>() / details.len().max(1) as f64;
    let scores = PartScores {
        reconstruction,
        cube_reconstruction,
        correspondence,
        coverage: iou(&union, &full),
    };
    (scores, details)
}

/// Mean of per-shape scores.
pub fn mean_scores(scores: &[PartScores]) -> PartScores {
    let n = scores.len().max(1) as f64;
    PartScores {
        reconstruction: scores.iter().map(|s| s.reconstruction).sum::<f64>() / n,
        cube_reconstruction: scores.iter().map(|s| s.cube_reconstruction).sum::<f64>() / n,
        correspondence: scores.iter().map(|s| s.correspondence).sum::<f64>() / n,
        coverage: scores.iter().map(|s| s.coverage).sum::<f64>() / n,
    }
}
