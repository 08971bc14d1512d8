//! `spaghetti data ...`: procedural shapes and training samples.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use spaghetti::data::dataset::write_dataset;
use spaghetti::data::prepare::{PrepareOptions, ShapeOutcome, list_meshes, prepare_all};
use spaghetti::data::synth::Category;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum DataCommand {
    /// Generate procedural part-labelled shapes (PLY + primitive records + contact sheet).
    Synth(SynthArgs),
    /// Draw labelled training samples for every mesh in a folder.
    Prepare(PrepareArgs),
}

#[derive(Args)]
pub struct SynthArgs {
    /// Shape category.
    #[arg(long, value_enum)]
    category: Category,
    /// Number of shapes.
    #[arg(long, default_value_t = 64)]
    count: u64,
    /// Data-set seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Shapes on the contact sheet (0: none).
    #[arg(long, default_value_t = 16)]
    sheet: usize,
}

#[derive(Args)]
pub struct PrepareArgs {
    /// Folder of meshes (.obj, .ply, .off, .glb, .gltf).
    #[arg(long = "in")]
    input: PathBuf,
    /// Output folder for `.spgs` sample files and `report.tsv`.
    #[arg(long)]
    out: PathBuf,
    /// Interior points per shape.
    #[arg(long, default_value_t = PrepareOptions::default().interior)]
    interior: usize,
    /// Uniform cube points per shape.
    #[arg(long, default_value_t = PrepareOptions::default().uniform)]
    uniform: usize,
    /// Near-surface points per shape and sigma.
    #[arg(long, default_value_t = PrepareOptions::default().near)]
    near: usize,
    /// Standard deviations of the near-surface perturbations, comma-separated (the paper's
    /// 0.01 and 0.02 by default).
    #[arg(long, value_delimiter = ',', default_values_t = PrepareOptions::default().sigmas)]
    sigmas: Vec<f32>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Synth(a) => synth(&a),
        DataCommand::Prepare(a) => {
            let options = PrepareOptions {
                interior: a.interior,
                uniform: a.uniform,
                near: a.near,
                sigmas: a.sigmas,
                seed: a.seed,
            };
            options.check().map_err(|e| anyhow::anyhow!("--{e}"))?;
            prepare(&a.input, &a.out, &options)
        }
    }
}

fn synth(a: &SynthArgs) -> Result<()> {
    let manifest = write_dataset(a.category, a.count, a.seed, &a.out, a.sheet)?;
    let distinct: std::collections::BTreeSet<&String> = manifest.styles.iter().collect();
    println!(
        "wrote {} {} shapes ({} distinct styles) to {}",
        manifest.count,
        a.category.name(),
        distinct.len(),
        a.out.display()
    );
    if a.sheet > 0 && a.count > 0 {
        println!(
            "contact sheet: {}",
            a.out.join("contact_sheet.png").display()
        );
    }
    Ok(())
}

fn prepare(input: &Path, out: &Path, options: &PrepareOptions) -> Result<()> {
    let inputs = list_meshes(input).with_context(|| format!("reading {}", input.display()))?;
    if inputs.is_empty() {
        bail!(
            "{}: no mesh files (.obj, .ply, .off, .glb, .gltf)",
            input.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let bar = ProgressBar::new(inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} shapes {elapsed} eta {eta} {msg}")
            .expect("valid template"),
    );
    let outcomes = prepare_all(&inputs, out, options, |path, outcome| {
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        match outcome {
            ShapeOutcome::Prepared(h) => {
                tracing::debug!(shape = %name, seconds = h.seconds, "prepared")
            }
            ShapeOutcome::Skipped(_) => tracing::debug!(shape = %name, "already prepared"),
            ShapeOutcome::Failed(e) => bar.suspend(|| tracing::warn!("skipping {e}")),
        }
        bar.inc(1);
    });
    bar.finish_and_clear();
    // The report: one line per input, rebuilt on every run from the sample headers.
    let mut report = String::from(
        "shape\tstatus\tfaces\twatertight\tinside_fraction\texact_agreement\tseconds\tproblem\n",
    );
    let (mut prepared, mut skipped, mut failed) = (0, 0, 0);
    let (mut agree_sum, mut agree_n) = (0.0, 0usize);
    for (path, outcome) in inputs.iter().zip(&outcomes) {
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        match outcome {
            ShapeOutcome::Prepared(h) | ShapeOutcome::Skipped(h) => {
                let status = if matches!(outcome, ShapeOutcome::Prepared(_)) {
                    prepared += 1;
                    "prepared"
                } else {
                    skipped += 1;
                    "done-before"
                };
                let agreement = h
                    .exact_agreement
                    .map_or(String::from("-"), |a| format!("{a:.5}"));
                if let Some(a) = h.exact_agreement {
                    agree_sum += a * h.points_total() as f64;
                    agree_n += h.points_total();
                }
                report.push_str(&format!(
                    "{name}\t{status}\t{}\t{}\t{:.4}\t{agreement}\t{:.2}\t\n",
                    h.faces, h.watertight, h.inside_fraction, h.seconds
                ));
            }
            ShapeOutcome::Failed(e) => {
                failed += 1;
                report.push_str(&format!(
                    "{name}\tfailed\t\t\t\t\t\t{}\n",
                    e.replace(['\t', '\n'], " ")
                ));
            }
        }
    }
    let report_path = out.join("report.tsv");
    std::fs::File::create(&report_path)
        .and_then(|mut f| f.write_all(report.as_bytes()))
        .with_context(|| format!("writing {}", report_path.display()))?;
    println!(
        "{prepared} prepared, {skipped} already done, {failed} skipped as unusable; report: {}",
        report_path.display()
    );
    if agree_n > 0 {
        println!(
            "winding-number labels agree with exact primitive occupancy on {:.3}% of {agree_n} occupancy samples",
            100.0 * agree_sum / agree_n as f64
        );
    }
    Ok(())
}
