//! `spaghetti eval parts`: the part metrics of the paper's Table 4 for trained models.

use anyhow::{Context, Result};
use burn::tensor::Device;
use clap::{Args, Subcommand};
use spaghetti::checkpoint::load_checkpoint;
use spaghetti::data::samples::ShapeSamples;
use spaghetti::model::metrics::{PartGroundTruth, mean_scores, part_scores};
use std::path::PathBuf;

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
}

pub fn run(command: EvalCommand) -> Result<()> {
    let EvalCommand::Parts(a) = command;
    let device = Device::flex();
    println!("| model | shapes | IoU | Cor. | Cov. |");
    println!("|---|---|---|---|---|");
    for dir in &a.models {
        let ckpt = load_checkpoint(dir, &device)?;
        let mut scores = Vec::new();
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
            scores.push(part_scores(
                &ckpt.model,
                ckpt.latents.select(&[i], &device),
                &truth,
                &device,
            ));
        }
        let m = mean_scores(&scores);
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} |",
            dir.display(),
            scores.len(),
            m.reconstruction,
            m.correspondence,
            m.coverage
        );
    }
    Ok(())
}
