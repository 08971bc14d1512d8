//! `spaghetti bench invert`: seconds per shape and IoU against the exact occupancy for the
//! inversion of procedural chairs (each on its own, two at a time).

use super::device::DeviceArgs;
use anyhow::Result;
use clap::Args;
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::data::prepare::PrepareOptions;
use spaghetti::data::synth::{Category, ProceduralShape};
use spaghetti::edit::ShapeModel;
use spaghetti::geometry::SeededRng;
use spaghetti::limits::CancelToken;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct InvertArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Seed of the procedural data set the chairs come from (the bundled model's is 7).
    #[arg(long, default_value_t = 7)]
    data_seed: u64,
    /// Index of the first chair; the bundled model was trained on 0..1024.
    #[arg(long, default_value_t = 9000)]
    first: u64,
    /// Chairs inverted (each on its own, side by side).
    #[arg(long, default_value_t = 4)]
    count: usize,
    #[command(flatten)]
    fit: super::fit::FitArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// Writes a contact sheet here: the chairs (top row) and their inversions (bottom row).
    #[arg(long)]
    sheet: Option<PathBuf>,
    /// Uniform points of the cube at which IoU is measured.
    #[arg(long, default_value_t = 30_000)]
    iou_points: usize,
}

pub fn run(a: InvertArgs) -> Result<()> {
    let device = a.device.device()?;
    let model = ShapeModel::load(&a.model)?.with_device(device);
    let config = a.fit.config();
    let samples = super::bench_chairs::prepared_chairs(
        a.data_seed,
        a.first,
        a.count,
        &PrepareOptions::default(),
    )?;
    let names: Vec<String> = (0..a.count).map(|i| format!("chair_{i}")).collect();
    println!(
        "inversion of chairs {}..{} of data set {}, each on its own, {}",
        a.first,
        a.first + a.count as u64,
        a.data_seed,
        a.model
    );
    let t = Instant::now();
    // When each stage reported its first step.
    let mut first_step: [Option<f64>; 3] = [None; 3];
    let (sets, results) = model.invert(&samples, &names, &config, &CancelToken::new(), |p| {
        first_step[usize::from(p.stage - 1)].get_or_insert_with(|| t.elapsed().as_secs_f64());
    })?;
    let s = t.elapsed().as_secs_f64();
    let mean_steps = |stage: usize| {
        results.iter().map(|r| r.steps[stage]).sum::<usize>() as f64 / results.len().max(1) as f64
    };
    println!(
        "  seconds          {s:.1} in all, {:.2} per shape (mean steps {:.0} + {:.0} + {:.0})",
        s / a.count as f64,
        mean_steps(0),
        mean_steps(1),
        mean_steps(2)
    );
    if let [Some(one), Some(two), Some(three)] = first_step {
        println!(
            "  of which         {one:.1} to the first shape's stage 1 (starting codes), then {:.1} to its stage 2 and {:.1} to its stage 3, {:.1} to the end of the last shape",
            two - one,
            three - two,
            s - three
        );
    }
    let mut rng = SeededRng::new(11);
    let points = spaghetti::geometry::sampling::uniform_cube(a.iou_points, 1.0, &mut rng);
    let chairs: Vec<ProceduralShape> = (a.first..a.first + a.count as u64)
        .map(|i| // The bundled model's style.
            ProceduralShape::regenerate(Category::Chair, a.data_seed, i, "classic")
                .expect("chairs have the classic style"))
        .collect();
    let mut scores = Vec::with_capacity(sets.len());
    for ((set, s), chair) in sets.iter().zip(&samples).zip(&chairs) {
        let record = chair.record();
        let logits = model.occupancy(&model.prepare(set)?, &points);
        let (mut both, mut either) = (0usize, 0usize);
        for (p, l) in points.iter().zip(logits) {
            let truth = record.contains(s.header.normalization.invert(*p));
            both += usize::from(truth && l > 0.0);
            either += usize::from(truth || l > 0.0);
        }
        scores.push(both as f64 / either.max(1) as f64);
    }
    if let Some(path) = &a.sheet {
        let options = spaghetti::geometry::RefineOptions {
            resolution: 128,
            ..Default::default()
        };
        let mut meshes = Vec::with_capacity(2 * sets.len());
        for (s, chair) in samples.iter().zip(&chairs) {
            let mut mesh = chair.mesh();
            for p in &mut mesh.positions {
                *p = s.header.normalization.apply(*p);
            }
            meshes.push(mesh);
        }
        for set in &sets {
            let shape = model.prepare(set)?;
            meshes.push(
                model
                    .mesh(&shape, &options, spaghetti::edit::Coloring::Parts)?
                    .0,
            );
        }
        spaghetti::render::contact_sheet(&meshes, sets.len() as u32, 256).save_png(path)?;
    }
    let listed: Vec<String> = scores.iter().map(|x| format!("{x:.3}")).collect();
    println!(
        "  IoU              {} (mean {:.3}; exact occupancy, {} uniform points)",
        listed.join(" "),
        scores.iter().sum::<f64>() / scores.len() as f64,
        a.iou_points
    );
    Ok(())
}
