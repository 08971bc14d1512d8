//! Helpers shared by the integration tests of the bundled model (`edit.rs`, `model.rs`) and
//! the opt-in acceptance suite (`acceptance.rs`). Each test binary uses some of them.
#![allow(dead_code)]

use spaghetti::data::dataset::{record_path, write_dataset};
use spaghetti::data::prepare::{PrepareOptions, list_meshes, prepare_one};
use spaghetti::data::samples::ShapeSamples;
use spaghetti::data::synth::{Category, ProceduralShape, StyleFilter};
use spaghetti::edit::{self, PartSet, PreparedShape, ShapeModel, select_where};
use spaghetti::geometry::GridSpec;
use spaghetti::mesh_io::write_mesh;
use std::sync::OnceLock;

/// The bundled model, loaded once per test binary.
pub fn model() -> &'static ShapeModel {
    static MODEL: OnceLock<ShapeModel> = OnceLock::new();
    MODEL.get_or_init(|| ShapeModel::bundled().expect("the bundled model loads"))
}

pub fn iou(a: &[bool], b: &[bool]) -> f64 {
    let i = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let u = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if u == 0 { 1.0 } else { i as f64 / u as f64 }
}

/// A regular grid of points over the shape's bounding cube.
pub fn grid_points(n: u32) -> Vec<[f32; 3]> {
    let g = GridSpec::cube(n, 1.0);
    let mut points = Vec::with_capacity(g.len());
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                points.push(g.position(i, j, k));
            }
        }
    }
    points
}

pub fn inside(shape: &PreparedShape, points: &[[f32; 3]]) -> Vec<bool> {
    model()
        .occupancy(shape, points)
        .into_iter()
        .map(|l| l > 0.0)
        .collect()
}

/// For each point, its dominant part where it is inside the shape (one pass of the model).
pub fn owners(shape: &PreparedShape, points: &[[f32; 3]]) -> Vec<Option<usize>> {
    let (logits, parts) = model().occupancy_and_parts(shape, points);
    logits
        .iter()
        .zip(parts)
        .map(|(&l, j)| (l > 0.0).then_some(j as usize))
        .collect()
}

/// The points (by their [`owners`]) inside the shape whose dominant part is one of `parts`.
pub fn region(owners: &[Option<usize>], parts: &[usize]) -> Vec<bool> {
    owners
        .iter()
        .map(|o| o.is_some_and(|j| parts.contains(&j)))
        .collect()
}

pub fn prepare(set: &PartSet) -> PreparedShape {
    model().prepare(set).unwrap()
}

/// The first `count` chairs far beyond the 1,024 training shapes of the bundled model's data
/// set, written as meshes with their records and prepared as `unseen_{i}` (with the sample
/// counts `spaghetti invert` and recipes use).
pub fn unseen_chairs(
    dir: &std::path::Path,
    count: u64,
) -> (Vec<ProceduralShape>, Vec<ShapeSamples>) {
    let options = PrepareOptions::default();
    let shapes: Vec<ProceduralShape> = (0..count)
        .map(|i| ProceduralShape::regenerate(Category::Chair, 7, 5000 + i, "classic").unwrap())
        .collect();
    let samples = shapes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let path = dir.join(format!("unseen_{i}.ply"));
            write_mesh(&path, &s.mesh()).unwrap();
            let record = serde_json::to_vec(&s.record()).unwrap();
            std::fs::write(record_path(&path), record).unwrap();
            prepare_one(&path, &options).unwrap()
        })
        .collect();
    (shapes, samples)
}

/// `count` procedural chairs prepared with the small sample counts the training tests use.
pub fn tiny_samples(count: u64) -> Vec<ShapeSamples> {
    let dir = tempfile::tempdir().unwrap();
    let classic = StyleFilter {
        only: vec!["classic".into()],
        ..StyleFilter::default()
    };
    write_dataset(Category::Chair, 0, count, 3, &classic, dir.path(), 0, false).unwrap();
    let options = PrepareOptions {
        interior: 2000,
        uniform: 3000,
        near: 3000,
        ..Default::default()
    };
    list_meshes(dir.path())
        .unwrap()
        .iter()
        .map(|p| prepare_one(p, &options).unwrap())
        .collect()
}

/// Training shape 0 given the parts below the seat of training shape 9, decoded on a 56^3
/// grid: how its regions compare with the two chairs'.
pub struct LegSwap {
    /// The mixed part set.
    pub mixed: PartSet,
    /// Index in `mixed` of the first donated part.
    pub first_donated: usize,
    /// Whether the donated parts own any region of the mixed chair.
    pub donated_region: bool,
    /// IoU of the donated parts' region with the donor's legs' region.
    pub legs: f64,
    /// IoU of the donated parts' region with the recipient's own legs' region.
    pub recipient: f64,
    /// IoU of the kept parts' region with the same parts' region before the swap.
    pub rest: f64,
}

pub fn swap_legs() -> LegSwap {
    let (a, b) = (
        model().training_shape(0).unwrap(),
        model().training_shape(9).unwrap(),
    );
    let below = |s: &PartSet| select_where(s, |g| g.mu[1] < -0.2);
    let (legs_a, legs_b) = (below(&a), below(&b));
    assert!(!legs_a.is_empty() && !legs_b.is_empty());
    let mut mixed = a.clone();
    edit::replace(&mut mixed, &legs_a, &b, &legs_b, None).unwrap();
    assert_eq!(mixed.len(), a.len() - legs_a.len() + legs_b.len());
    let kept_in_mixed: Vec<usize> = (0..a.len() - legs_a.len()).collect();
    let donor_in_mixed: Vec<usize> = (a.len() - legs_a.len()..mixed.len()).collect();
    let kept_in_a: Vec<usize> = (0..a.len()).filter(|j| !legs_a.contains(j)).collect();
    let points = grid_points(56);
    let (in_mixed, in_a, in_b) = (
        owners(&prepare(&mixed), &points),
        owners(&prepare(&a), &points),
        owners(&prepare(&b), &points),
    );
    let donated = region(&in_mixed, &donor_in_mixed);
    LegSwap {
        first_donated: donor_in_mixed[0],
        donated_region: donated.iter().any(|&x| x),
        legs: iou(&donated, &region(&in_b, &legs_b)),
        recipient: iou(&donated, &region(&in_a, &legs_a)),
        rest: iou(
            &region(&in_mixed, &kept_in_mixed),
            &region(&in_a, &kept_in_a),
        ),
        mixed,
    }
}
