//! `spaghetti train`: the auto-decoder on a folder of sample files.

use super::device::DeviceArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use spaghetti::checkpoint::{
    CheckpointManifest, ModelSource, load_checkpoint, save_checkpoint, write_part_labels,
};
use spaghetti::data::samples::ShapeSamples;
use spaghetti::edit::ShapeModel;
use spaghetti::model::train::{Crossovers, StepLosses, TrainConfig, Trainer};
use spaghetti::render::line_chart;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct TrainArgs {
    /// Training preset: a YAML file (configs/small.yaml) or a bundled preset's name (small).
    #[arg(long)]
    config: PathBuf,
    /// Folder of `.spgs` sample files (from `spaghetti data prepare`).
    #[arg(long)]
    data: PathBuf,
    /// Output folder: `model/` (final checkpoint), `checkpoints/step-N/`, `loss.csv`, `loss.png`.
    #[arg(long)]
    out: PathBuf,
    /// Override the preset's step count.
    #[arg(long)]
    steps: Option<usize>,
    /// Write a checkpoint every this many steps (0: only at the end).
    #[arg(long, default_value_t = 500)]
    checkpoint_every: usize,
    /// Continue the run in `--out` from its newest checkpoint (weights, Adam state, random
    /// stream), so the result equals an uninterrupted run of the same length.
    #[arg(long)]
    resume: bool,
    /// Folder of crossover samples (`data synth --crossovers`, then `data prepare`), one per
    /// training shape, for a preset whose part-mixing pass learns from them
    /// (`loss.mix_crossovers`).
    #[arg(long)]
    crossovers: Option<PathBuf>,
    #[command(flatten)]
    device: DeviceArgs,
}

/// The `.spgs` sample files of the folder `dir`, sorted by name: their names and contents.
pub fn training_samples(dir: &Path) -> Result<(Vec<String>, Vec<ShapeSamples>)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "spgs"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!(
            "{}: no .spgs sample files (run `spaghetti data prepare` first)",
            dir.display()
        );
    }
    let data = files
        .iter()
        .map(|f| ShapeSamples::read(f))
        .collect::<Result<Vec<_>, _>>()?;
    let names = files
        .iter()
        .map(|f| {
            f.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    Ok((names, data))
}

/// The crossovers in `dir` (`BASE+DONOR.spgs`) of the training shapes `names`, whose samples
/// are `data`: one per shape, each mapped into its base's sample frame (both were generated in
/// the base's frame, then normalised on their own by `data prepare`).
fn read_crossovers(dir: &Path, names: &[String], data: &[ShapeSamples]) -> Result<Crossovers> {
    let (files, samples) = training_samples(dir)?;
    let index: std::collections::HashMap<&str, usize> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.trim_end_matches(".spgs"), i))
        .collect();
    let (mut donors, mut crossed) = (vec![None; names.len()], vec![None; names.len()]);
    for (file, mut x) in files.iter().zip(samples) {
        let path = dir.join(file);
        let stem = file.trim_end_matches(".spgs");
        let Some((base, donor)) = stem.split_once('+') else {
            bail!("{}: not a crossover (BASE+DONOR.spgs)", path.display());
        };
        let (Some(&b), Some(&d)) = (index.get(base), index.get(donor)) else {
            bail!(
                "{}: {base} and {donor} are not both training shapes",
                path.display()
            );
        };
        let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        if x.header.orientation != identity || data[b].header.orientation != identity {
            bail!(
                "{}: crossovers and their bases must be prepared upright (y up, +z front)",
                path.display()
            );
        }
        let (from, to) = (x.header.normalization, data[b].header.normalization);
        for p in x.points.iter_mut().chain(x.interior.iter_mut()) {
            *p = to.apply(from.invert(*p));
        }
        if crossed[b].is_some() {
            bail!("{}: a second crossover of {base}", path.display());
        }
        donors[b] = Some(d);
        crossed[b] = Some(x);
    }
    if let Some(i) = crossed.iter().position(Option::is_none) {
        bail!("{}: no crossover of {}", dir.display(), names[i]);
    }
    let legs = data[0].header.part_names.iter().position(|n| n == "legs");
    let Some(label) = legs else {
        bail!(
            "{}: the training shapes have no part named legs to cross",
            dir.display()
        );
    };
    Ok(Crossovers {
        donors: donors.into_iter().flatten().collect(),
        samples: crossed.into_iter().flatten().collect(),
        label: label as u8,
    })
}

/// Stores each training shape's part labels, from its sample files `names` read as `data`, in
/// the checkpoint folder `dir`, so that `train:N` parts can be chosen by name. False (nothing
/// stored) when the samples are unlabelled.
pub fn store_part_labels(dir: &Path, names: &[String], data: &[ShapeSamples]) -> Result<bool> {
    let model = ShapeModel::load(&ModelSource::from(dir))?;
    if names != model.training_shapes() {
        bail!(
            "the sample files are not the training shapes of {}",
            dir.join("shapes.json").display()
        );
    }
    if let Some(labels) = model
        .label_training_shapes(data)
        .with_context(|| format!("labelling the parts of {}", dir.display()))?
    {
        write_part_labels(dir, &labels)?;
        return Ok(true);
    }
    Ok(false)
}

/// The checkpoint with the most steps under `out` (`model/` or `checkpoints/step-N/`).
fn newest_checkpoint(out: &Path) -> Result<PathBuf> {
    let mut candidates = vec![out.join("model")];
    if let Ok(entries) = std::fs::read_dir(out.join("checkpoints")) {
        candidates.extend(entries.filter_map(|e| e.ok().map(|e| e.path())));
    }
    let step = |dir: &Path| -> Option<usize> {
        let bytes = std::fs::read(dir.join("checkpoint.json")).ok()?;
        serde_json::from_slice::<CheckpointManifest>(&bytes)
            .ok()
            .map(|m| m.step)
    };
    candidates
        .into_iter()
        .filter_map(|d| step(&d).map(|s| (s, d)))
        .max_by_key(|(s, _)| *s)
        .map(|(_, d)| d)
        .with_context(|| format!("{}: no checkpoint to resume from", out.display()))
}

pub fn run(a: TrainArgs) -> Result<()> {
    let device = a.device.device()?.autodiff();
    let mut config = TrainConfig::read_preset(&a.config)?;
    if let Some(steps) = a.steps {
        config.steps = steps;
    }
    let (names, data) = training_samples(&a.data)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let steps = config.steps;
    let mut csv = String::from("step,total,occupancy,gmm,disentangle,latent,part_move,mix\n");
    let trainer = if a.resume {
        let dir = newest_checkpoint(&a.out)?;
        let mut ckpt = load_checkpoint(&dir, &device)?;
        if ckpt.config.model != config.model || ckpt.config.loss != config.loss {
            bail!(
                "{}: the model or loss settings differ from {}",
                a.config.display(),
                dir.join("config.json").display()
            );
        }
        if ckpt.shapes != names {
            bail!(
                "{}: the sample files differ from the run's shapes.json",
                a.data.display()
            );
        }
        ckpt.config.steps = config.steps;
        let resumed_at = ckpt.manifest.step;
        // Keep the loss curve of the steps already taken.
        if let Ok(old) = std::fs::read_to_string(a.out.join("loss.csv")) {
            for line in old.lines().skip(1) {
                if line
                    .split(',')
                    .next()
                    .and_then(|s| s.parse::<usize>().ok())
                    .is_some_and(|s| s < resumed_at)
                {
                    csv.push_str(line);
                    // Lines from before the mixing pass had no column for it: it was off.
                    if line.split(',').count() == 7 {
                        csv.push_str(",0");
                    }
                    csv.push('\n');
                }
            }
        }
        tracing::info!(from = %dir.display(), step = resumed_at, "resuming");
        ckpt.into_trainer(&device)
            .with_context(|| format!("{}: has no training state to resume", dir.display()))?
    } else {
        Trainer::new(config, data.len(), &device)
    };
    let mut trainer = match (&a.crossovers, trainer.config().loss.mixes_crossovers()) {
        (Some(dir), true) => trainer.with_crossovers(read_crossovers(dir, &names, &data)?),
        (None, false) => trainer,
        (Some(dir), false) => bail!(
            "--crossovers {}: {} does not train on crossovers (loss.mix_crossovers)",
            dir.display(),
            a.config.display()
        ),
        (None, true) => bail!(
            "{}: its part-mixing pass learns from crossovers: name their samples with --crossovers",
            a.config.display()
        ),
    };
    tracing::info!(
        shapes = data.len(),
        steps,
        parameters = burn::module::Module::num_params(&trainer.model),
        "training"
    );
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed} eta {eta} {msg}")
            .expect("valid template"),
    );
    let mut history: Vec<StepLosses> = Vec::with_capacity(steps);
    bar.set_position(trainer.step as u64);
    for step in trainer.step..steps {
        let l = trainer.train_step(&data);
        let _ = writeln!(
            csv,
            "{step},{},{},{},{},{},{},{}",
            l.total, l.occupancy, l.gmm, l.disentangle, l.latent, l.part_move, l.mix
        );
        history.push(l);
        if step % 10 == 0 {
            bar.set_message(format!(
                "occ {:.4} gmm {:.4} dis {:.4} move {:.4} mix {:.4}",
                l.occupancy, l.gmm, l.disentangle, l.part_move, l.mix
            ));
        }
        // indicatif hides the bar when stderr is not a terminal, so progress is logged too.
        if (step + 1) % 100 == 0 {
            bar.suspend(|| {
                tracing::info!(
                    step = step + 1,
                    total = l.total,
                    occupancy = l.occupancy,
                    gmm = l.gmm,
                    disentangle = l.disentangle,
                    part_move = l.part_move,
                    mix = l.mix,
                    "loss"
                )
            });
        }
        bar.inc(1);
        if a.checkpoint_every > 0 && (step + 1) % a.checkpoint_every == 0 && step + 1 < steps {
            let dir = a
                .out
                .join("checkpoints")
                .join(format!("step-{:06}", step + 1));
            save_checkpoint(&dir, &trainer, &names)?;
            store_part_labels(&dir, &names, &data)?;
        }
    }
    bar.finish_and_clear();
    let final_dir = a.out.join("model");
    save_checkpoint(&final_dir, &trainer, &names)?;
    store_part_labels(&final_dir, &names, &data)?;
    std::fs::write(a.out.join("loss.csv"), &csv)
        .with_context(|| format!("writing {}", a.out.join("loss.csv").display()))?;
    // Plot the whole run from the CSV, so a resumed run shows its earlier steps too.
    let column = |k: usize| -> Vec<f32> {
        csv.lines()
            .skip(1)
            .filter_map(|l| l.split(',').nth(k)?.parse().ok())
            .collect()
    };
    let (total, occupancy) = (column(1), column(2));
    line_chart(
        &[(&total, [30, 90, 200]), (&occupancy, [220, 80, 40])],
        800,
        400,
    )
    .save_png(&a.out.join("loss.png"))?;
    let tail = &history[history.len().saturating_sub(50)..];
    let mean =
        |f: fn(&StepLosses) -> f32| tail.iter().map(f).sum::<f32>() / tail.len().max(1) as f32;
    println!(
        "trained {steps} steps on {} shapes: occupancy {:.4}, gmm {:.4}, disentangle {:.4}, part move {:.4}, mix {:.4} (mean of the last {} steps)",
        data.len(),
        mean(|l| l.occupancy),
        mean(|l| l.gmm),
        mean(|l| l.disentangle),
        mean(|l| l.part_move),
        mean(|l| l.mix),
        tail.len()
    );
    println!(
        "model: {}; loss curve: {}",
        final_dir.display(),
        a.out.join("loss.png").display()
    );
    Ok(())
}
