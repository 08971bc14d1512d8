//! `spaghetti bench network`: the network against its PyTorch peer (`benches/peers/network.py`)
//! on the same sizes and batch, in one run: decoder inference queries/s and seconds per
//! training step (forward, backward, Adam), with ratios (greater than 1: we are faster); our
//! training steps at f32 and at bf16 products, alternating, so both see the same machine. With
//! `--device gpu` both sides run on the GPU (burn's wgpu backend, PyTorch's CUDA).

use super::device::{DeviceArg, DeviceArgs};
use anyhow::{Context, Result};
use clap::Args;
use spaghetti::data::prepare::PrepareOptions;
use spaghetti::edit::ShapeModel;
use spaghetti::geometry::SeededRng;
use spaghetti::model::Precision;
use spaghetti::model::train::{TrainConfig, Trainer};
use spaghetti::peers;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct NetworkArgs {
    /// Presets to compare.
    #[arg(long = "preset", default_values = ["small", "paper"])]
    presets: Vec<PathBuf>,
    /// Decoder queries timed for inference.
    #[arg(long, default_value_t = 65_536)]
    queries: usize,
    /// Shapes per training step (overrides the presets; the paper's 18 x 6000 points is a GPU
    /// batch).
    #[arg(long, default_value_t = 4)]
    batch_shapes: usize,
    /// Occupancy points per shape and step (overrides the presets).
    #[arg(long, default_value_t = 6000)]
    occupancy_points: usize,
    /// Interior points per shape and step (overrides the presets).
    #[arg(long, default_value_t = 3000)]
    interior_points: usize,
    /// Timed training steps per side (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    steps: usize,
    #[command(flatten)]
    device: DeviceArgs,
}

pub fn run(a: NetworkArgs) -> Result<()> {
    let device = a.device.device()?;
    let peer_device = match a.device.kind {
        DeviceArg::Cpu => "cpu",
        DeviceArg::Gpu => "cuda",
    };
    let options = PrepareOptions {
        interior: a.interior_points,
        uniform: a.occupancy_points,
        near: a.occupancy_points,
        ..PrepareOptions::default()
    };
    let data = super::bench_chairs::prepared_chairs(1, 0, a.batch_shapes, &options)?;
    let dir = std::env::temp_dir().join(format!("spaghetti-bench-net-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;

    for preset in &a.presets {
        let mut config = TrainConfig::read_preset(preset)?;
        config.batch_shapes = a.batch_shapes;
        config.occupancy_points = a.occupancy_points;
        config.interior_points = a.interior_points;
        let json = dir.join("config.json");
        std::fs::write(&json, serde_json::to_vec(&config)?)?;

        // Ours: inference on one shape with keys/values computed once, then training steps.
        let model = ShapeModel::untrained(config.clone(), 0).with_device(device.clone());
        let shape = model.prepare(&model.generate(1, 0).remove(0))?;
        let mut rng = SeededRng::new(1);
        let points = spaghetti::geometry::sampling::uniform_cube(a.queries, 1.0, &mut rng);
        model.occupancy(&shape, &points[..a.queries.min(8192)]);
        let t = Instant::now();
        model.occupancy(&shape, &points);
        let ours_inference = a.queries as f64 / t.elapsed().as_secs_f64();
        let precisions = [Precision::F32, Precision::Bf16];
        let mut trainers = precisions.map(|p| {
            let config = TrainConfig {
                precision: Some(p),
                ..config.clone()
            };
            let mut trainer = Trainer::new(config, data.len(), &device.clone().autodiff());
            trainer.train_step(&data);
            trainer
        });
        let mut seconds = [0.0f64; 2];
        for _ in 0..a.steps {
            for (trainer, total) in trainers.iter_mut().zip(&mut seconds) {
                let t = Instant::now();
                trainer.train_step(&data);
                *total += t.elapsed().as_secs_f64();
            }
        }
        let [ours_f32, ours_bf16] = seconds.map(|s| s / a.steps as f64);
        let ours_step = match config.precision.unwrap_or_default().on_this_cpu() {
            Precision::F32 => ours_f32,
            Precision::Bf16 => ours_bf16,
        };

        let peer = peers::run_peer_in(
            ".venv-torch",
            "network.py",
            &[
                json.display().to_string(),
                "--queries".into(),
                a.queries.to_string(),
                "--steps".into(),
                a.steps.to_string(),
                "--device".into(),
                peer_device.into(),
            ],
        )?;
        let num = |k: &str| peer[k].as_f64().unwrap_or(f64::NAN);
        let (torch_inference, torch_step) = (num("inference_queries_per_s"), num("train_step_s"));
        println!(
            "{} on {peer_device}: {} parameters (PyTorch {} on {} threads: {})",
            preset.display(),
            burn::module::Module::num_params(model.network()),
            peer["torch"].as_str().unwrap_or("?"),
            num("threads"),
            num("parameters")
        );
        println!(
            "  decoder inference  ours {ours_inference:>9.0} queries/s  PyTorch {torch_inference:>9.0} queries/s  ratio {:.2}x",
            ours_inference / torch_inference
        );
        println!(
            "  training step      ours {ours_step:>9.3} s          PyTorch {torch_step:>9.3} s          ratio {:.2}x  ({} shapes x {} + {} points)",
            torch_step / ours_step,
            a.batch_shapes,
            a.occupancy_points,
            a.interior_points
        );
        println!(
            "  our training step  f32 {ours_f32:>9.3} s          bf16 {ours_bf16:>9.3} s          ratio {:.2}x{}",
            ours_f32 / ours_bf16,
            if Precision::Bf16.on_this_cpu() == Precision::Bf16 {
                ""
            } else {
                "  (no AVX-512 BF16 here: both f32)"
            }
        );
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
