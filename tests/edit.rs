//! Part operations on the bundled model: inversion of unseen chairs (and its GMM weight),
//! generation, moving a part, swapping legs between chairs, attention interpolation, and
//! coarse-to-fine meshing.

use glam::Vec3;
use spaghetti::data::samples::ShapeSamples;
use spaghetti::edit::{self, Affine, Coloring, PartSet};
use spaghetti::eval::probes;
use spaghetti::geometry::{RefineOptions, TriMesh, marching_cubes};
use spaghetti::limits::CancelToken;
use spaghetti::mesh_io::{read_mesh, write_mesh};
use spaghetti::model::InversionConfig;

mod common;
use common::*;

#[test]
fn inversion_weighs_the_gmm_term_as_training_did_unless_told() {
    let dir = tempfile::tempdir().unwrap();
    let (_, samples) = unseen_chairs(dir.path(), 1);
    let names = vec!["unseen_0".to_string()];
    let short = InversionConfig::new()
        .with_latent_steps(3)
        .with_part_steps(3)
        .with_code_steps(3)
        .with_min_steps(3);
    let tokens = |config: &InversionConfig| {
        let (sets, _) = model()
            .invert(&samples, &names, config, &CancelToken::new(), |_| {})
            .unwrap();
        sets
    };
    let trained = model().config().loss.gmm_weight;
    let unset = tokens(&short);
    assert_eq!(unset, tokens(&short.clone().with_gmm_weight(Some(trained))));
    assert_ne!(unset, tokens(&short.with_gmm_weight(Some(trained * 10.0))));
}

#[test]
fn a_shapes_inversion_does_not_depend_on_its_batch() {
    let dir = tempfile::tempdir().unwrap();
    let (_, samples) = unseen_chairs(dir.path(), 4);
    let short = InversionConfig::new()
        .with_latent_steps(20)
        .with_part_steps(40)
        .with_code_steps(40)
        .with_min_steps(10)
        .with_patience(Some(5));
    let invert = |picked: &[usize]| {
        let batch: Vec<ShapeSamples> = picked.iter().map(|&i| samples[i].clone()).collect();
        let names: Vec<String> = picked.iter().map(|i| format!("unseen_{i}")).collect();
        model()
            .invert(&batch, &names, &short, &CancelToken::new(), |_| {})
            .unwrap()
    };
    let (alone, _) = invert(&[1]);
    let (pair, _) = invert(&[1, 0]);
    let (three, results) = invert(&[2, 3, 1]);
    // Bit for bit: the same chair alone, second of two and last of three.
    assert_eq!(alone[0], pair[0]);
    assert_eq!(alone[0], three[2]);
    assert_eq!(three[2].parts[0].origin.shape, "unseen_1");
    assert_eq!(results.len(), 3);
    assert!(
        results.iter().all(|r| r.steps[1] >= 10),
        "min_steps holds per shape"
    );
}

/// Inversions of different callers share the model's lanes: one that arrives while another
/// runs starts at once on a free lane instead of waiting for it, each caller gets what it
/// would have got alone, bit for bit, and a caller that cancels (waiting for a lane or
/// running) gets `Cancelled` and leaves the others' results as they were.
#[test]
fn a_latecomer_inversion_runs_beside_a_running_one_and_keeps_its_result() {
    use spaghetti::edit::{ShapeModel, WorkerError};
    use std::sync::atomic::{AtomicBool, Ordering::SeqCst};
    let dir = tempfile::tempdir().unwrap();
    let (_, samples) = unseen_chairs(dir.path(), 3);
    let short = InversionConfig::new()
        .with_latent_steps(3)
        .with_part_steps(3)
        .with_code_steps(3)
        .with_min_steps(3);
    let model = ShapeModel::bundled().unwrap().with_inversion_lanes(2);
    let name = |i: usize| vec![format!("unseen_{i}")];
    let invert = |i: usize, config: &InversionConfig, cancel: &CancelToken| {
        let one = std::slice::from_ref(&samples[i]);
        model.invert(one, &name(i), config, cancel, |_| {})
    };
    let first_alone = invert(1, &short, &CancelToken::new()).unwrap().0;
    let second_alone = invert(2, &short, &CancelToken::new()).unwrap().0;

    // A long inversion holds one lane; the latecomers take the other, one after another, and
    // all are done before the long one ends.
    let long = InversionConfig::new()
        .with_latent_steps(60)
        .with_part_steps(60)
        .with_code_steps(60)
        .with_min_steps(60);
    let long_started = AtomicBool::new(false);
    let latecomers_done = AtomicBool::new(false);
    let cancelled = CancelToken::new();
    std::thread::scope(|scope| {
        let holder = scope.spawn(|| {
            let one = std::slice::from_ref(&samples[0]);
            let mut done_before_the_end = false;
            let result = model.invert(one, &name(0), &long, &CancelToken::new(), |p| {
                long_started.store(true, SeqCst);
                if p.stage == 3 && p.step + 1 == p.steps {
                    done_before_the_end = latecomers_done.load(SeqCst);
                }
            });
            (result, done_before_the_end)
        });
        while !long_started.load(SeqCst) {
            std::thread::yield_now();
        }
        // The first latecomer alone must find the free lane.
        assert_eq!(
            invert(1, &short, &CancelToken::new()).unwrap().0,
            first_alone
        );
        let gone = scope.spawn(|| invert(1, &short, &cancelled));
        let second = scope.spawn(|| invert(2, &short, &CancelToken::new()));
        cancelled.cancel();
        assert!(matches!(gone.join().unwrap(), Err(WorkerError::Cancelled)));
        assert_eq!(second.join().unwrap().unwrap().0, second_alone);
        latecomers_done.store(true, SeqCst);
        let (result, done_before_the_end) = holder.join().unwrap();
        assert!(result.is_ok());
        assert!(
            done_before_the_end,
            "the latecomers waited for the long inversion to end"
        );
    });
    assert_eq!(
        model.idle_inversion_lanes(),
        2,
        "every lane was handed back"
    );
}

#[test]
fn part_moves_measure_one_part_and_refuse_a_missing_one() {
    // The measurement behind `eval moves` (how closely a part's region follows its Gaussian:
    // the acceptance suite holds the bundled model to a count of followed moves).
    let set = model().training_shape(0).unwrap();
    let sizes = probes::region_sizes(model(), &set, 16).unwrap();
    assert_eq!(sizes.len(), set.len());
    let largest = (0..sizes.len()).max_by_key(|&j| sizes[j]).unwrap();
    let measured = probes::part_moves(
        model(),
        &set,
        largest,
        &[Vec3::X * 0.15, Vec3::Z * 0.15],
        16,
    )
    .unwrap();
    assert_eq!(measured.len(), 2);
    for m in &measured {
        assert!(
            m.along.is_finite() && m.across.is_finite() && m.kept.is_finite(),
            "{m:?}"
        );
        assert!((0.0..=1.0).contains(&m.rest), "{m:?}");
    }
    // A part that is not there (or moved by nothing) is an error or no move, not a panic.
    assert!(probes::part_moves(model(), &set, 99, &[Vec3::X], 16).is_err());
    let still = probes::part_moves(model(), &set, largest, &[Vec3::ZERO], 16).unwrap()[0];
    assert_eq!(
        (still.along, still.across, still.kept, still.rest),
        (0.0, 0.0, 1.0, 1.0)
    );
}

#[test]
fn transform_agreement_is_a_fraction_and_refuses_singular_maps() {
    // The measurement behind `eval transforms` (the acceptance suite holds the bundled model to
    // its agreement).
    let set = model().training_shape(0).unwrap();
    let moved = Affine::translate(Vec3::new(0.1, 0.0, 0.0));
    let agreement = probes::transform_agreement(model(), &set, &moved, 16).unwrap();
    assert!((0.0..=1.0).contains(&agreement), "{agreement}");
    let none =
        probes::transform_agreement(model(), &set, &Affine::translate(Vec3::ZERO), 16).unwrap();
    assert_eq!(none, 1.0, "the identity agrees everywhere");
    let flat = Affine::scale(Vec3::new(1.0, 0.0, 1.0), Vec3::ZERO);
    assert!(matches!(
        probes::transform_agreement(model(), &set, &flat, 8),
        Err(edit::EditError::Singular(_))
    ));
}

#[test]
fn swapped_legs_come_from_the_donor_and_are_marked_edited() {
    let swap = swap_legs();
    // The decoded regions of the donated parts exist; how well they match the donor's legs is
    // the bundled model's quality (the acceptance suite).
    assert!(swap.donated_region, "the donated parts own a region");
    assert!((0.0..=1.0).contains(&swap.legs) && (0.0..=1.0).contains(&swap.rest));
    assert!(swap.mixed.parts[swap.first_donated].edited && !swap.mixed.parts[0].edited);
}

#[test]
fn attention_interpolation_reproduces_its_endpoints() {
    let (a, b) = (
        model().training_shape(1).unwrap(),
        model().training_shape(2).unwrap(),
    );
    let all: Vec<usize> = (0..a.len()).collect();
    let target = edit::interpolation_target(&a, &b, &all).unwrap();
    let points = grid_points(24);
    let at = |alpha: f64| {
        let p = model()
            .prepare_blend(&[(&a, 1.0 - alpha), (&target, alpha)])
            .unwrap();
        model().occupancy(&p, &points)
    };
    let (ends_a, ends_b) = (
        model().occupancy(&prepare(&a), &points),
        model().occupancy(&prepare(&b), &points),
    );
    assert!(at(0.0) == ends_a, "alpha 0 is the first shape");
    assert!(at(1.0) == ends_b, "alpha 1 is the second shape");
    let middle = at(0.5);
    let diff = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| (p - q).abs()).sum::<f32>();
    assert!(diff(&middle, &ends_a) > 1.0 && diff(&middle, &ends_b) > 1.0);
    // Continuous in alpha: a tiny step changes the logits a tiny amount.
    assert!(diff(&at(1e-4), &ends_a) < 1e-2 * diff(&middle, &ends_a));
}

#[test]
fn coarse_to_fine_meshes_equal_dense_marching_cubes() {
    let set = model().training_shape(4).unwrap();
    let shape = prepare(&set);
    let options = RefineOptions {
        resolution: 128,
        vertex_steps: 0,
        min_piece: 0.0,
        ..RefineOptions::default()
    };
    let (mesh, stats) = model().mesh(&shape, &options, Coloring::None).unwrap();
    // A training shape's parts come in mirror pairs, so the half x <= 0 is extracted and
    // mirrored: the reference is the same function made symmetric, x -> -|x|.
    assert!(stats.mirrored, "{stats:?}");
    let symmetric = |points: &[[f32; 3]]| -> Vec<[f32; 3]> {
        points.iter().map(|p| [-p[0].abs(), p[1], p[2]]).collect()
    };
    let grid = options.grid();
    let dense_points = symmetric(&grid_points(grid.dims[0]));
    let dense = marching_cubes(&model().occupancy(&shape, &dense_points), &grid, 0.0);
    // Every vertex the refinement produced lies on the dense mesh (the same cells; values can
    // differ in the last bits between batch sizes); what it can miss are small pieces of
    // surface away from every refined cell.
    let voxel = grid.spacing;
    let cell = |p: &[f32; 3]| p.map(|c| (c / voxel).floor() as i32);
    let mut buckets: std::collections::HashMap<[i32; 3], Vec<[f32; 3]>> = Default::default();
    for p in &dense.positions {
        buckets.entry(cell(p)).or_default().push(*p);
    }
    let nearest = |p: &[f32; 3]| {
        let c = cell(p);
        let mut best = f32::INFINITY;
        for d in 0..27 {
            let key = [c[0] + d % 3 - 1, c[1] + (d / 3) % 3 - 1, c[2] + d / 9 - 1];
            for q in buckets.get(&key).into_iter().flatten() {
                best = best.min(Vec3::from(*p).distance(Vec3::from(*q)));
            }
        }
        best
    };
    let worst = mesh.positions.iter().map(nearest).fold(0.0f32, f32::max);
    assert!(
        worst < 0.1 * voxel,
        "a vertex {worst} away from the dense mesh"
    );
    let covered = mesh.area() / dense.area();
    eprintln!(
        "coarse-to-fine: {} of {} dense faces, {covered:.4} of the area, {:?}",
        mesh.faces.len(),
        dense.faces.len(),
        stats
    );
    assert!(covered > 0.98, "{covered:.4} of the dense area");
    assert!(mesh.is_watertight());
    assert!(stats.queries * 10 < stats.dense_queries, "{stats:?}");
    assert!(mesh.face_parts.is_some() && mesh.colors.is_none());

    // The default vertex step keeps the faces and every vertex within a cell of the dense
    // mesh, and puts the vertices nearer the decoded surface (logits nearer 0).
    let stepped = RefineOptions {
        vertex_steps: 1,
        ..options
    };
    let (settled, settled_stats) = model().mesh(&shape, &stepped, Coloring::None).unwrap();
    assert_eq!(settled.faces, mesh.faces);
    assert_eq!(settled_stats.queries, stats.queries);
    assert!(settled_stats.vertex_queries > 0, "{settled_stats:?}");
    let worst = settled.positions.iter().map(nearest).fold(0.0f32, f32::max);
    assert!(
        worst < voxel,
        "a settled vertex {worst} away from the dense mesh"
    );
    let off_surface = |m: &TriMesh| {
        let logits = model().occupancy(&shape, &symmetric(&m.positions));
        logits.iter().map(|l| l.abs()).sum::<f32>() / logits.len() as f32
    };
    let (before, after) = (off_surface(&mesh), off_surface(&settled));
    eprintln!("mean |logit| at the vertices: {before:.4} interpolated, {after:.4} settled");
    assert!(after < 0.5 * before, "{after} against {before}");
}

/// The default extraction finds no surface in draw 1 of the table model's seed 59 (with no
/// point of its coarse grid inside): draw 4 takes its place.
#[test]
fn generation_replaces_draws_that_decode_to_nothing() {
    let tables = edit::ShapeModel::load(&"table".parse().unwrap()).unwrap();
    let sets = tables.generate(4, 59);
    let names: Vec<&str> = sets
        .iter()
        .map(|s| s.parts[0].origin.shape.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "generated-s59-0",
            "generated-s59-2",
            "generated-s59-3",
            "generated-s59-4"
        ]
    );
    for (set, name) in sets.iter().zip(&names) {
        let shape = tables.prepare(set).unwrap();
        let (mesh, _) = tables
            .mesh(&shape, &RefineOptions::default(), Coloring::None)
            .unwrap();
        assert!(!mesh.faces.is_empty(), "{name} decodes to nothing");
    }
}

#[test]
fn generation_is_seeded_and_part_sets_round_trip_through_files() {
    let a = model().generate(2, 5);
    assert_eq!(a, model().generate(2, 5));
    assert_ne!(a, model().generate(2, 6));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.spgp");
    std::fs::write(&path, a[0].to_bytes()).unwrap();
    assert_eq!(PartSet::read(&path).unwrap(), a[0]);

    // Meshes carry one colour per part and survive a GLB round trip.
    let options = RefineOptions {
        coarse: 16,
        resolution: 64,
        ..RefineOptions::default()
    };
    let (mesh, _) = model()
        .mesh(&prepare(&a[0]), &options, Coloring::Parts)
        .unwrap();
    let glb = dir.path().join("g.glb");
    write_mesh(&glb, &mesh).unwrap();
    let back = read_mesh(&glb).unwrap();
    assert_eq!(back.faces.len(), mesh.faces.len());
    assert!(back.colors.is_some());
    // GLB stores one part per vertex, so faces on a part boundary may read back with the label
    // of a neighbouring part.
    let (read, written) = (back.face_parts.unwrap(), mesh.face_parts.unwrap());
    let same = read.iter().zip(&written).filter(|(x, y)| x == y).count();
    assert!(same * 10 > 9 * written.len(), "{same} of {}", written.len());

    let mut foreign = a[0].clone();
    foreign.model = "another model".into();
    assert!(matches!(
        model().prepare(&foreign),
        Err(edit::EditError::ModelMismatch { .. })
    ));
}
