//! The network trains: the tiny preset on a handful of procedural chairs, for 1200 steps
//! (half a minute). Each loss term falls, the part metrics are fractions, and the decoder
//! follows its Gaussians (equivariance); how well it reconstructs is the acceptance suite's.

use burn::tensor::{Device, Tensor, TensorData};
use spaghetti::checkpoint::{load_checkpoint, save_checkpoint};
use spaghetti::geometry::SeededRng;
use spaghetti::model::Precision;
use spaghetti::model::decoder::Chunking;
use spaghetti::model::metrics::{PartGroundTruth, PartScores, mean_scores, part_scores};
use spaghetti::model::train::{BatchSizes, StepLosses, TrainConfig, Trainer, sample_batch};
use std::path::Path;

mod common;
use common::tiny_samples;

fn mean(window: &[StepLosses], f: impl Fn(&StepLosses) -> f32) -> f32 {
    window.iter().map(f).sum::<f32>() / window.len() as f32
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

#[test]
fn tiny_model_learns_and_follows_its_gaussians() {
    let data = tiny_samples(4);
    let config =
        TrainConfig::read_preset(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tiny.yaml"))
            .unwrap();
    let steps = config.steps;
    let device = Device::flex().autodiff();
    let mut trainer = Trainer::new(config, data.len(), &device);
    let history: Vec<StepLosses> = (0..steps).map(|_| trainer.train_step(&data)).collect();
    let (first, last) = (&history[..30], &history[steps - 30..]);
    for (name, f) in [
        (
            "occupancy",
            (|s: &StepLosses| s.occupancy) as fn(&StepLosses) -> f32,
        ),
        ("gmm", |s| s.gmm),
        ("disentangle", |s| s.disentangle),
        ("part_move", |s| s.part_move),
        ("mix", |s| s.mix),
        ("total", |s| s.total),
    ] {
        let (a, b) = (mean(first, f), mean(last, f));
        assert!(b < a, "{name} did not fall: {a} -> {b}");
    }

    let model = &trainer.model;

    // Part metrics on the same model: every score is a fraction, reconstruction is learned.
    let scores: Vec<PartScores> = data
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let truth = PartGroundTruth::from_samples(d);
            let (scores, details) = part_scores(
                &trainer.model,
                trainer.latents.select(&[i], &device),
                &truth,
                &device,
            );
            // The breakdown covers each labelled part once, with fractions.
            let mut labelled: Vec<usize> = d.interior_parts.iter().map(|&l| l as usize).collect();
            labelled.sort();
            labelled.dedup();
            assert_eq!(details.iter().map(|p| p.part).collect::<Vec<_>>(), labelled);
            for p in &details {
                for v in [
                    p.attributed,
                    p.inside_full,
                    p.inside_alone,
                    p.correspondence,
                ] {
                    assert!((0.0..=1.0).contains(&v), "{p:?}");
                }
            }
            scores
        })
        .collect();
    let mean = mean_scores(&scores);
    for v in [
        mean.reconstruction,
        mean.cube_reconstruction,
        mean.correspondence,
        mean.coverage,
    ] {
        assert!((0.0..=1.0).contains(&v), "{mean:?}");
    }
    // How well it reconstructs is the acceptance suite's gate (it holds for one run's weights).

    // Equivariance: moving every Gaussian by t moves the decoded occupancy by t.
    let z = trainer.latents.select(&[0], &device);
    let parts = model.decompose(z);
    let contextual = model.mix(parts.codes.clone(), &parts.gaussians, None);
    let shift = [0.15f32, 0.0, 0.1];
    let sim = spaghetti::model::gaussians::Similarity::from_parts(&[(0.0, 1.0, shift)], &device);
    let moved = parts.gaussians.transformed(&sim);
    let moved_contextual = model.mix(parts.codes, &moved, None);
    let d = &data[0];
    let n = d.points.len();
    let flat: Vec<f32> = d.points.iter().flatten().copied().collect();
    let pts = Tensor::<3>::from_data(TensorData::new(flat, [1, n, 3]), &device);
    let before = to_vec(model.occupancy(
        pts.clone(),
        contextual.clone(),
        None,
        Chunking::Balanced,
        Precision::F32,
    ));
    let after_same = to_vec(model.occupancy(
        pts.clone(),
        moved_contextual.clone(),
        None,
        Chunking::Balanced,
        Precision::F32,
    ));
    let after_moved = to_vec(model.occupancy(
        sim.apply(pts),
        moved_contextual,
        None,
        Chunking::Balanced,
        Precision::F32,
    ));
    let agree = |a: &[f32], b: &[f32]| {
        let (mut i, mut u) = (0usize, 0usize);
        for (x, y) in a.iter().zip(b) {
            i += usize::from(*x > 0.0 && *y > 0.0);
            u += usize::from(*x > 0.0 || *y > 0.0);
        }
        i as f64 / u.max(1) as f64
    };
    let followed = agree(&before, &after_moved);

    // A checkpoint folder reloads to the same decoder; a config that does not fit is refused.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("model");
    let names: Vec<String> = data.iter().map(|d| d.header.source.clone()).collect();
    save_checkpoint(&dir, &trainer, &names).unwrap();
    let loaded = load_checkpoint(&dir, &device).unwrap();
    assert_eq!(loaded.shapes, names);
    assert_eq!(loaded.manifest.step, steps);
    let parts = loaded.model.decompose(loaded.latents.select(&[0], &device));
    let loaded_contextual = loaded
        .model
        .mix(parts.codes.clone(), &parts.gaussians, None);
    let pts = Tensor::<3>::from_data(
        TensorData::new(
            d.points.iter().flatten().copied().collect::<Vec<f32>>(),
            [1, n, 3],
        ),
        &device,
    );
    assert_eq!(
        to_vec(loaded.model.occupancy(
            pts,
            loaded_contextual,
            None,
            Chunking::Balanced,
            Precision::F32
        )),
        before,
        "reloaded model decodes differently"
    );
    let config = std::fs::read_to_string(dir.join("config.json")).unwrap();
    std::fs::write(
        dir.join("config.json"),
        config.replace("\"dim_h\": 32", "\"dim_h\": 48"),
    )
    .unwrap();
    let err = load_checkpoint(&dir, &device)
        .err()
        .expect("mismatched weights are refused")
        .to_string();
    assert!(
        err.contains("model.bpk") && err.contains("do not match"),
        "{err}"
    );
    let stayed = agree(&before, &after_same);
    assert!(
        followed > stayed + 0.1,
        "occupancy did not follow the Gaussians: IoU moved {followed}, in place {stayed}"
    );
}

#[test]
fn every_preset_loads_and_bad_configs_are_refused() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    for preset in [
        "tiny",
        "small",
        "paper",
        "small-no-enc",
        "small-no-dis",
        "small-half-augmentation",
        "small-stretch",
    ] {
        let c = TrainConfig::read_preset(&dir.join(format!("{preset}.yaml"))).unwrap();
        assert!(c.steps > 0 && c.model.parts > 0, "{preset}");
        assert_eq!(c.model.mixing, preset != "small-no-enc", "{preset}");
        assert_eq!(c.loss.disentangle, preset != "small-no-dis", "{preset}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let odd = tmp.path().join("odd.yaml");
    let text = std::fs::read_to_string(dir.join("tiny.yaml"))
        .unwrap()
        .replace("parts: 8", "parts: 7");
    std::fs::write(&odd, text).unwrap();
    let err = TrainConfig::read_preset(&odd).unwrap_err().to_string();
    assert!(
        err.contains("odd.yaml") && err.contains("even part count"),
        "{err}"
    );
    let asymmetric = tmp.path().join("asymmetric.yaml");
    let text = std::fs::read_to_string(dir.join("tiny.yaml"))
        .unwrap()
        .replace("symmetric: true", "symmetric: false")
        .replace("dis_fraction:", "dis_subsets: MirrorPairs\n  dis_fraction:");
    std::fs::write(&asymmetric, text).unwrap();
    let err = TrainConfig::read_preset(&asymmetric)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("asymmetric.yaml") && err.contains("MirrorPairs"),
        "{err}"
    );
    let share = tmp.path().join("share.yaml");
    let text =
        std::fs::read_to_string(dir.join("tiny.yaml")).unwrap() + "occupancy_interior: 1.5\n";
    std::fs::write(&share, text).unwrap();
    let err = TrainConfig::read_preset(&share).unwrap_err().to_string();
    assert!(
        err.contains("share.yaml") && err.contains("occupancy_interior"),
        "{err}"
    );
    let dis_share = tmp.path().join("dis-share.yaml");
    let text = std::fs::read_to_string(dir.join("tiny.yaml"))
        .unwrap()
        .replace("dis_fraction:", "dis_interior: -0.25\n  dis_fraction:");
    std::fs::write(&dis_share, text).unwrap();
    let err = TrainConfig::read_preset(&dis_share)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("dis-share.yaml") && err.contains("dis_interior -0.25"),
        "{err}"
    );
    for (setting, value) in [
        ("move_fraction", "-0.5"),
        ("dis_fraction", "1.5"),
        ("mix_fraction", "0"),
    ] {
        let path = tmp.path().join(format!("{setting}.yaml"));
        let text = std::fs::read_to_string(dir.join("tiny.yaml"))
            .unwrap()
            .replace(&format!("{setting}: "), &format!("{setting}: {value} #"));
        std::fs::write(&path, text).unwrap();
        let err = TrainConfig::read_preset(&path).unwrap_err().to_string();
        assert!(
            err.contains(&format!("{setting}.yaml")) && err.contains(&format!("{setting} {value}")),
            "{err}"
        );
    }
    let tiny = std::fs::read_to_string(dir.join("tiny.yaml")).unwrap();
    for (name, from, to, problem) in [
        (
            "no-move",
            "move_shift: 0.1",
            "move_shift: 0.0",
            "needs the part-move pass",
        ),
        (
            "negative",
            "move_stretch: 0.5",
            "move_stretch: -0.5",
            "move_stretch -0.5",
        ),
        (
            "crossovers-alone",
            "mix_fraction: 0.25",
            "mix_crossovers: true",
            "mix_crossovers needs the part-mixing pass",
        ),
    ] {
        let path = tmp.path().join(format!("{name}.yaml"));
        std::fs::write(&path, tiny.replace(from, to)).unwrap();
        let err = TrainConfig::read_preset(&path).unwrap_err().to_string();
        assert!(
            err.contains(&format!("{name}.yaml")) && err.contains(problem),
            "{err}"
        );
    }
    let broken = tmp.path().join("broken.yaml");
    std::fs::write(&broken, "model:\n  dim_z: [unclosed\n").unwrap();
    let err = TrainConfig::read_preset(&broken).unwrap_err().to_string();
    assert!(err.contains("broken.yaml") && err.contains("line"), "{err}");
}

#[test]
fn occupancy_batches_hold_the_configured_interior_share_in_every_prefix() {
    let data = tiny_samples(2);
    let device = Device::flex();
    let sizes = |f| BatchSizes {
        occupancy: 400,
        interior: 10,
        occupancy_interior: f,
    };
    let draw = |f| {
        let batch = sample_batch(&data, &[0, 1], sizes(f), &mut SeededRng::new(5), &device);
        (to_vec(batch.points), to_vec(batch.labels))
    };
    for f in [0.0, 0.25, 1.0] {
        let (points, labels) = draw(f);
        for (s, shape) in data.iter().enumerate() {
            let from_interior: Vec<bool> = (0..400)
                .map(|k| {
                    let p = &points[3 * (400 * s + k)..3 * (400 * s + k) + 3];
                    shape.interior.iter().any(|q| q[..] == *p)
                })
                .collect();
            for prefix in [40, 100, 400] {
                let count = from_interior[..prefix].iter().filter(|&&x| x).count();
                let expected = (prefix as f64 * f).floor() as usize;
                assert_eq!(count, expected, "share {f}, prefix {prefix}");
            }
            for (k, &inner) in from_interior.iter().enumerate() {
                if inner {
                    assert_eq!(labels[400 * s + k], 1.0, "an interior point is inside");
                }
            }
        }
    }
}

#[test]
fn a_seeded_run_is_reproducible_and_resumes_exactly() {
    let data = tiny_samples(3);
    let mut config =
        TrainConfig::read_preset(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tiny.yaml"))
            .unwrap();
    config.steps = 24;
    config.warmup = 4;
    let device = Device::flex().autodiff();
    let run = |config: &TrainConfig| {
        let mut t = Trainer::new(config.clone(), data.len(), &device);
        (0..config.steps)
            .map(|_| t.train_step(&data).total)
            .collect::<Vec<f32>>()
    };
    let straight = run(&config);
    assert_eq!(run(&config), straight, "same seed, different run");
    let mut other = config.clone();
    other.seed += 1;
    assert_ne!(run(&other), straight, "the seed has no effect");

    // Half the run, a checkpoint, then the rest from the reloaded folder.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("half");
    let names: Vec<String> = (0..data.len()).map(|i| format!("s{i}.spgs")).collect();
    let mut first = Trainer::new(config.clone(), data.len(), &device);
    let mut resumed: Vec<f32> = (0..12).map(|_| first.train_step(&data).total).collect();
    save_checkpoint(&dir, &first, &names).unwrap();
    drop(first);
    let mut second = load_checkpoint(&dir, &device)
        .unwrap()
        .into_trainer(&device)
        .expect("training state saved");
    assert_eq!(second.step, 12);
    resumed.extend((12..24).map(|_| second.train_step(&data).total));
    assert_eq!(
        resumed, straight,
        "a resumed run differs from an uninterrupted one"
    );
}
