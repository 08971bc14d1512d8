//! The acceptance suite: quality gates that hold for one set of weights (the bundled model,
//! the tiny preset's training run), run before a model is bundled, not in CI:
//! `bash tools/acceptance` (`cargo nextest run --features acceptance --test acceptance`). CI
//! runs fast behavioural tests of the same code paths (`tests/edit.rs`, `tests/model.rs`).

use burn::tensor::{Device, Tensor, TensorData};
use glam::Vec3;
use spaghetti::data::synth::PrimitiveRecord;
use spaghetti::edit::{Affine, select_where};
use spaghetti::eval::probes;
use spaghetti::geometry::SeededRng;
use spaghetti::limits::CancelToken;
use spaghetti::model::InversionConfig;
use spaghetti::model::Precision;
use spaghetti::model::decoder::Chunking;
use spaghetti::model::metrics::{PartGroundTruth, PartScores, mean_scores, part_scores};
use spaghetti::model::train::{TrainConfig, Trainer};
use std::path::Path;
use std::process::Command;

mod common;
use common::*;

#[test]
fn unseen_chairs_invert_to_their_exact_occupancy() {
    // Sixteen held-out chairs in one batch with the default settings, as `spaghetti invert`
    // runs them; the settings were chosen on other chairs (`bench invert`'s 9000..9016).
    let count = 16;
    let dir = tempfile::tempdir().unwrap();
    let (shapes, samples) = unseen_chairs(dir.path(), count);
    let names: Vec<String> = (0..count).map(|i| format!("unseen_{i}")).collect();
    let (sets, results) = model()
        .invert(
            &samples,
            &names,
            &InversionConfig::new(),
            &CancelToken::new(),
            |_| {},
        )
        .unwrap();
    for r in &results {
        assert!(r.steps.iter().all(|&n| n > 0), "{:?}", r.steps);
    }
    let mut rng = SeededRng::new(11);
    let mut scores = Vec::new();
    for ((set, shape), s) in sets.iter().zip(&shapes).zip(&samples) {
        let record: PrimitiveRecord = shape.record();
        let points: Vec<[f32; 3]> = (0..30_000)
            .map(|_| {
                [
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                ]
            })
            .collect();
        let truth: Vec<bool> = points
            .iter()
            .map(|&p| record.contains(s.header.normalization.invert(p)))
            .collect();
        let score = iou(&inside(&prepare(set), &points), &truth);
        eprintln!("inversion {}: IoU {score:.3}", set.parts[0].origin.shape);
        assert_eq!(
            set.parts[0].origin.shape,
            s.header.source.trim_end_matches(".ply")
        );
        scores.push(score);
    }
    let mean = scores.iter().sum::<f64>() / scores.len() as f64;
    eprintln!("inversion: mean IoU {mean:.3}");
    // The target; docs/models.md gives the measured figures.
    assert!(mean >= 0.85, "mean IoU {mean:.3} of {scores:.3?}");
    // Even the hardest chair (a slatted back filled in) keeps its shape.
    assert!(
        scores.iter().all(|&x| x >= 0.6),
        "every chair fits: {scores:.3?}"
    );
}

#[test]
fn moved_legs_are_followed_and_the_rest_stays() {
    // The largest leg part (centre below the seat) of each of the first eight training chairs,
    // moved 0.15 sideways and 0.15 forward on its own. Legs are one to three cells thick here
    // and stay joined to the seat (the mixing network bends them rather than cut them off), so
    // a region is followed by its centroid (`PartMove::followed`: more than half the way, its
    // size and the rest of the chair kept). The bundled model follows 15 of these 16 moves;
    // the miss (chair 4, along z) drifts 0.10 sideways and keeps half its leg's size.
    let distance = 0.15;
    let mut moves = Vec::new();
    for i in 0..8 {
        let set = model().training_shape(i).unwrap();
        let sizes = probes::region_sizes(model(), &set, 48).unwrap();
        let leg = select_where(&set, |g| g.mu[1] < -0.2)
            .into_iter()
            .max_by_key(|&j| sizes[j])
            .unwrap();
        let shifts = [Vec3::X * distance, Vec3::Z * distance];
        let measured = probes::part_moves(model(), &set, leg, &shifts, 48).unwrap();
        for (shift, m) in shifts.iter().zip(measured) {
            eprintln!("chair {i}, leg {leg}, {shift}: {m:?}");
            assert!(
                m.along > 0.4 * distance,
                "chair {i}: the leg stays behind: {m:?}"
            );
            assert!(m.rest > 0.75, "chair {i}: the other parts change: {m:?}");
            moves.push(m);
        }
    }
    let followed = moves.iter().filter(|m| m.followed(distance)).count();
    eprintln!("{followed} of 16 moves followed");
    assert!(followed >= 12, "{followed} of 16 moves followed");
}

#[test]
fn whole_chairs_moved_or_scaled_decode_moved_or_scaled() {
    // Training moves and scales Gaussians and points together (the bundled preset: translations
    // up to 0.15, scales 0.9 to 1.1), so the decoder follows its Gaussians rather than fixed
    // positions.
    let cases = [
        ("x + 0.1", Affine::translate(Vec3::new(0.1, 0.0, 0.0))),
        ("scale 1.1", Affine::scale(Vec3::splat(1.1), Vec3::ZERO)),
    ];
    for (name, map) in cases {
        let agreement: Vec<f64> = (0..4)
            .map(|i| {
                let set = model().training_shape(i).unwrap();
                probes::transform_agreement(model(), &set, &map, 32).unwrap()
            })
            .collect();
        let mean = agreement.iter().sum::<f64>() / agreement.len() as f64;
        eprintln!("{name}: {agreement:.3?}");
        assert!(mean > 0.85, "{name}: mean agreement {mean:.3}");
    }
}

#[test]
fn swapped_legs_match_the_donor_and_the_rest_stays() {
    let LegSwap {
        legs,
        recipient,
        rest,
        ..
    } = swap_legs();
    // The legs are one to three cells thick on this grid, so a one-cell shift halves their
    // IoU: require a clear match with the donor's legs and a clear mismatch with the
    // recipient's own.
    eprintln!("legs {legs:.3} (recipient's {recipient:.3}), rest {rest:.3}");
    assert!(
        legs > 0.25 && legs > 2.0 * recipient,
        "legs come from the donor: IoU {legs:.3}, with the recipient's {recipient:.3}"
    );
    assert!(rest > 0.7, "the rest of the chair stays: IoU {rest:.3}");
}

#[test]
fn the_tiny_preset_reconstructs_its_training_shapes() {
    // 1200 steps of the tiny preset on four chairs (tests/model.rs trains the same run and
    // checks that every loss falls and the decoder follows its Gaussians).
    let data = tiny_samples(4);
    let config = TrainConfig::read_preset(Path::new("tiny")).unwrap();
    let steps = config.steps;
    let device = Device::flex().autodiff();
    let mut trainer = Trainer::new(config, data.len(), &device);
    for _ in 0..steps {
        trainer.train_step(&data);
    }
    let model = &trainer.model;
    let (mut inter, mut union) = (0usize, 0usize);
    for (i, d) in data.iter().enumerate() {
        let z = trainer.latents.select(&[i], &device);
        let parts = model.decompose(z);
        let contextual = model.mix(parts.codes.clone(), &parts.gaussians, None);
        let n = d.points.len();
        let flat: Vec<f32> = d.points.iter().flatten().copied().collect();
        let pts = Tensor::<3>::from_data(TensorData::new(flat, [1, n, 3]), &device);
        let logits: Vec<f32> = model
            .occupancy(pts, contextual, None, Chunking::Balanced, Precision::F32)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        for (l, &y) in logits.iter().zip(&d.labels) {
            let (p, y) = (*l > 0.0, y == 1);
            inter += usize::from(p && y);
            union += usize::from(p || y);
        }
    }
    let iou = inter as f64 / union as f64;
    // Seeds 1 to 4 reach 0.48 to 0.54 here on a CPU without AVX-512, whose kernels round
    // differently (seeds 1, 2 and 4: 0.70 to 0.73 and 0.39 to 0.60 below); at 600 steps they
    // scattered from 0.10 to 0.27, too near chance for a threshold to hold on every CPU.
    assert!(iou > 0.35, "reconstruction IoU {iou}");
    let scores: Vec<PartScores> = data
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let truth = PartGroundTruth::from_samples(d);
            part_scores(
                model,
                trainer.latents.select(&[i], &device),
                &truth,
                &device,
            )
            .0
        })
        .collect();
    let mean = mean_scores(&scores);
    assert!(mean.reconstruction > 0.5, "{mean:?}");
    assert!(mean.cube_reconstruction > 0.2, "{mean:?}");
}

#[test]
fn eval_moves_finds_the_bundled_models_legs_followed() {
    let out = Command::new(env!("CARGO_BIN_EXE_spaghetti"))
        .args([
            "eval",
            "moves",
            "--model",
            "chairs-small",
            "--shapes",
            "2",
            "--resolution",
            "32",
        ])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    let legs: Vec<&str> = table
        .lines()
        .find(|l| l.contains("| largest leg |"))
        .expect("a row for the legs")
        .trim_matches('|')
        .split('|')
        .map(str::trim)
        .collect();
    let followed: f64 = legs[3].parse().unwrap();
    let rest: f64 = legs[7].parse().unwrap();
    assert!(followed >= 0.5 && rest > 0.75, "{table}");
}
