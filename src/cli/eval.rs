//! `spaghetti eval parts`: the part metrics of the paper's Table 4 for trained models.

use anyhow::{Context, Result};
use burn::tensor::Device;
use clap::{Args, Subcommand};
use spaghetti::checkpoint::load_checkpoint;
use spaghetti::data::samples::ShapeSamples;
use spaghetti::model::metrics::{PartDetail, PartGroundTruth, mean_scores, part_scores};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Reconstruction IoU, part correspondence (Cor.) and coverage (Cov.) on training shapes.
    Parts(PartsArgs),
}

#[derive(Args)]
pub struct PartsArgs {
    /// Checkpoint folders (one table row each).
    #[arg(long = "model", required = true)]
    models: Vec<PathBuf>,
    /// Folder with the training shapes' `.spgs` files.
    #[arg(long)]
    data: PathBuf,
    /// Evaluate at most this many shapes per model.
    #[arg(long)]
    limit: Option<usize>,
    /// After the table, one per model and ground-truth part of what limits Cor.: the
    /// Gaussians mapped to the part, the share of its points they are most likely for, and how
    /// much of it the full decode and the decode from its Gaussians alone put inside.
    #[arg(long)]
    per_part: bool,
}

/// Means of [`PartDetail`] fields over the shapes that have one part name.
#[derive(Default)]
struct PartSummary {
    shapes: usize,
    gaussians: f64,
    attributed: f64,
    inside_full: f64,
    inside_alone: f64,
    correspondence: f64,
}

impl PartSummary {
    fn add(&mut self, d: &PartDetail) {
        self.shapes += 1;
        self.gaussians += d.gaussians as f64;
        self.attributed += d.attributed;
        self.inside_full += d.inside_full;
        self.inside_alone += d.inside_alone;
        self.correspondence += d.correspondence;
    }
}

fn print_parts(model: &Path, parts: &BTreeMap<String, PartSummary>) {
    println!();
    println!("{}:", model.display());
    println!();
    println!("| part | shapes | Gaussians | attributed | inside (full) | inside (alone) | Cor. |");
    println!("|---|---|---|---|---|---|---|");
    for (name, p) in parts {
        let n = p.shapes.max(1) as f64;
        println!(
            "| {name} | {} | {:.1} | {:.3} | {:.3} | {:.3} | {:.3} |",
            p.shapes,
            p.gaussians / n,
            p.attributed / n,
            p.inside_full / n,
            p.inside_alone / n,
            p.correspondence / n
        );
    }
}

pub fn run(command: EvalCommand) -> Result<()> {
    let EvalCommand::Parts(a) = command;
    let device = Device::flex();
    println!("| model | shapes | IoU | Cor. | Cov. | IoU (cube) |");
    println!("|---|---|---|---|---|---|");
    let mut breakdowns = Vec::new();
    for dir in &a.models {
        let ckpt = load_checkpoint(dir, &device)?;
        let mut scores = Vec::new();
        let mut parts: BTreeMap<String, PartSummary> = BTreeMap::new();
        for (i, name) in ckpt
            .shapes
            .iter()
            .enumerate()
            .take(a.limit.unwrap_or(usize::MAX))
        {
            let path = a.data.join(name);
            let s =
                ShapeSamples::read(&path).with_context(|| format!("reading training shape {i}"))?;
            let truth = PartGroundTruth::from_samples(&s);
            let (shape, details) = part_scores(
                &ckpt.model,
                ckpt.latents.select(&[i], &device),
                &truth,
                &device,
            );
            scores.push(shape);
            for d in &details {
                let name = s.header.part_names.get(d.part).cloned();
                let name = name.unwrap_or_else(|| format!("part {}", d.part));
                parts.entry(name).or_default().add(d);
            }
        }
        let m = mean_scores(&scores);
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            dir.display(),
            scores.len(),
            m.reconstruction,
            m.correspondence,
            m.coverage,
            m.cube_reconstruction
        );
        breakdowns.push((dir, parts));
    }
    if a.per_part {
        for (dir, parts) in &breakdowns {
            print_parts(dir, parts);
        }
    }
    Ok(())
}
