//! `spaghetti data ...`: procedural shapes and training samples.

use crate::cli::limits::{BudgetArgs, finite_f32, finite_non_negative_f32};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use spaghetti::data::dataset::write_dataset;
use spaghetti::data::degrade::{Damage, write_degraded};
use spaghetti::data::prepare::{
    Front, PrepareOptions, ShapeOutcome, UpAxis, find_meshes, prepare_all,
};
use spaghetti::data::synth::{Category, StyleFilter};
use spaghetti::geometry::SolidifyOptions;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// How mesh files are turned into our frame (`data prepare`, `eval inversion`).
#[derive(Args)]
pub struct OrientationArgs {
    /// The files' up axis (turned to y).
    #[arg(long, value_enum, default_value = "y")]
    pub up: UpAxis,
    /// The direction the files' shapes face once up is y (turned to +z).
    #[arg(long, value_enum, default_value = "+z", allow_hyphen_values = true)]
    pub front: Front,
}

#[derive(Subcommand)]
pub enum DataCommand {
    /// Generate procedural part-labelled shapes (PLY + primitive records + contact sheet).
    Synth(SynthArgs),
    /// List each category's named styles (what `data synth --styles` and
    /// `--exclude-styles` take), with their share of a data set drawing from all of them.
    Styles,
    /// Draw labelled training samples for every mesh in a folder.
    Prepare(PrepareArgs),
    /// Break procedural shapes the ways real files are broken (one folder per kind, each
    /// file in centimetres and z-up, with its exact occupancy), to check `data prepare --up z`.
    Degrade(DegradeArgs),
}

#[derive(Args)]
pub struct DegradeArgs {
    /// A `data synth` folder.
    #[arg(long = "in")]
    input: PathBuf,
    /// Output folder (one subfolder per kind).
    #[arg(long)]
    out: PathBuf,
    /// Kinds of damage, comma-separated (default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    kinds: Vec<Damage>,
    /// Seed of the random damage (which faces, which primitives).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args)]
pub struct SynthArgs {
    /// Shape category.
    #[arg(long, value_enum)]
    category: Category,
    /// Number of shapes.
    #[arg(long, default_value_t = 64)]
    count: u64,
    /// Index of the first shape (shapes `first..first + count`: a model trained on 0..1024
    /// has not seen 9000 onwards).
    #[arg(long, default_value_t = 0)]
    first: u64,
    /// Data-set seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Shapes on the contact sheet (0: none).
    #[arg(long, default_value_t = 16)]
    sheet: usize,
    /// Draw only from these styles (comma-separated; `spaghetti data styles` lists them).
    #[arg(long, value_delimiter = ',')]
    styles: Vec<String>,
    /// Leave these styles out (comma-separated), e.g. to measure a model on kinds of shape it
    /// has never seen.
    #[arg(long, value_delimiter = ',')]
    exclude_styles: Vec<String>,
    /// Write each shape on the legs of another shape of the set instead (`BASE+DONOR.ply`,
    /// the donor's kind of legs built to the base's seat): the ground truth of leg swaps that
    /// attach. Classic chairs only; shapes of other styles are left out.
    #[arg(long)]
    crossovers: bool,
}

#[derive(Args)]
pub struct PrepareArgs {
    /// Folder of meshes (.obj, .ply, .off, .glb, .gltf), searched at any depth; a ShapeNet
    /// layout (`ID/models/model_normalized.obj`) gives one shape per folder, named `ID`.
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
    #[arg(long, value_delimiter = ',', default_values_t = PrepareOptions::default().sigmas,
          value_parser = finite_f32)]
    sigmas: Vec<f32>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    orientation: OrientationArgs,
    #[command(flatten)]
    budget: BudgetArgs,
    /// Thickness given to open sheets (single-sided seats, loose panels), in the normalised
    /// frame where the shape fits the sphere of radius 0.9.
    #[arg(long, default_value_t = SolidifyOptions::default().sheet_thickness,
          value_parser = finite_non_negative_f32)]
    sheet_thickness: f32,
    /// Print the summary and every shape as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Synth(a) => synth(&a),
        DataCommand::Styles => {
            for category in Category::ALL {
                let styles = category.styles();
                let total: u32 = styles.iter().map(|s| s.weight).sum();
                println!("{}:", category.name());
                for s in styles {
                    println!(
                        "  {:<11} {:>3.0}%  {}",
                        s.name,
                        100.0 * f64::from(s.weight) / f64::from(total),
                        s.about
                    );
                }
            }
            Ok(())
        }
        DataCommand::Degrade(a) => {
            let kinds = if a.kinds.is_empty() {
                Damage::ALL.to_vec()
            } else {
                a.kinds
            };
            let n = write_degraded(&a.input, &a.out, &kinds, a.seed)?;
            let names: Vec<&str> = kinds.iter().map(|k| k.name()).collect();
            println!(
                "wrote {n} shapes x {} kinds ({}) to {}, in centimetres with z up: prepare with `data prepare --in {} --out DIR --up z`",
                kinds.len(),
                names.join(", "),
                a.out.display(),
                a.out.display()
            );
            Ok(())
        }
        DataCommand::Prepare(a) => {
            let options = PrepareOptions {
                interior: a.interior,
                uniform: a.uniform,
                near: a.near,
                sigmas: a.sigmas,
                seed: a.seed,
                up: a.orientation.up,
                front: a.orientation.front,
                solidify: SolidifyOptions {
                    sheet_thickness: a.sheet_thickness,
                    ..SolidifyOptions::default()
                },
                budget: a.budget.budget(),
                ..PrepareOptions::default()
            };
            options.check().map_err(anyhow::Error::msg)?;
            prepare(&a.input, &a.out, &options, a.json)
        }
    }
}

fn synth(a: &SynthArgs) -> Result<()> {
    let filter = StyleFilter {
        only: a.styles.clone(),
        exclude: a.exclude_styles.clone(),
    };
    let manifest = write_dataset(
        a.category,
        a.first,
        a.count,
        a.seed,
        &filter,
        &a.out,
        a.sheet,
        a.crossovers,
    )?;
    let distinct: std::collections::BTreeSet<&String> = manifest.styles.iter().collect();
    println!(
        "wrote {} {} {} ({} distinct styles) to {}",
        manifest.count,
        a.category.name(),
        if a.crossovers { "crossovers" } else { "shapes" },
        distinct.len(),
        a.out.display()
    );
    if a.sheet > 0 && manifest.count > 0 {
        println!(
            "contact sheet: {}",
            a.out.join("contact_sheet.png").display()
        );
    }
    Ok(())
}

fn prepare(input: &Path, out: &Path, options: &PrepareOptions, json: bool) -> Result<()> {
    let inputs = find_meshes(input).with_context(|| format!("reading {}", input.display()))?;
    if inputs.is_empty() {
        bail!(
            "{}: no mesh files (.obj, .ply, .off, .glb, .gltf) at any depth",
            input.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let bar = ProgressBar::new(inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} shapes {elapsed} eta {eta} {msg}")
            .expect("valid template"),
    );
    let outcomes = prepare_all(&inputs, out, options, |input, outcome| {
        let name = &input.name;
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
        "shape\tfile\tstatus\tfaces\twatertight\tpath\trepairs\tinside_fraction\texact_agreement\tseconds\tproblem\n",
    );
    let (mut prepared, mut skipped, mut failed) = (0, 0, 0);
    // Agreement with exact occupancy, weighted by points: over all, and per top folder.
    let mut agreement: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut shapes = Vec::new();
    for (input, outcome) in inputs.iter().zip(&outcomes) {
        let (name, file) = (&input.name, &input.relative);
        match outcome {
            ShapeOutcome::Prepared(h) | ShapeOutcome::Skipped(h) => {
                let status = if matches!(outcome, ShapeOutcome::Prepared(_)) {
                    prepared += 1;
                    "prepared"
                } else {
                    skipped += 1;
                    "done-before"
                };
                let exact = h
                    .exact_agreement
                    .map_or(String::from("-"), |a| format!("{a:.5}"));
                if let Some(a) = h.exact_agreement {
                    let folder = file.split_once('/').map_or("", |(f, _)| f).to_string();
                    for key in [String::new(), folder] {
                        let e = agreement.entry(key).or_default();
                        e.0 += a * h.points_total() as f64;
                        e.1 += h.points_total();
                    }
                }
                let (path, repairs) = match &h.repairs {
                    None => ("closed", String::from("-")),
                    Some(r) => ("repaired", r.to_string()),
                };
                report.push_str(&format!(
                    "{name}\t{file}\t{status}\t{}\t{}\t{path}\t{repairs}\t{:.4}\t{exact}\t{:.2}\t\n",
                    h.faces, h.watertight, h.inside_fraction, h.seconds
                ));
                shapes.push(serde_json::json!({
                    "shape": name, "file": file, "status": status, "faces": h.faces,
                    "watertight": h.watertight, "path": path, "repairs": h.repairs,
                    "inside_fraction": h.inside_fraction, "exact_agreement": h.exact_agreement,
                }));
            }
            ShapeOutcome::Failed(e) => {
                failed += 1;
                report.push_str(&format!(
                    "{name}\t{file}\tfailed\t\t\t\t\t\t\t\t{}\n",
                    e.replace(['\t', '\n'], " ")
                ));
                shapes.push(serde_json::json!({
                    "shape": name, "file": file, "status": "failed", "problem": e,
                }));
            }
        }
    }
    let report_path = out.join("report.tsv");
    std::fs::File::create(&report_path)
        .and_then(|mut f| f.write_all(report.as_bytes()))
        .with_context(|| format!("writing {}", report_path.display()))?;
    let share = |(sum, n): &(f64, usize)| sum / (*n).max(1) as f64;
    if json {
        let folders: BTreeMap<&String, f64> = agreement
            .iter()
            .filter(|(k, _)| !k.is_empty())
            .map(|(k, v)| (k, share(v)))
            .collect();
        let summary = serde_json::json!({
            "prepared": prepared, "done_before": skipped, "failed": failed,
            "report": report_path, "exact_agreement": agreement.get("").map(share),
            "exact_agreement_per_folder": folders, "shapes": shapes,
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!(
        "{prepared} prepared, {skipped} already done, {failed} skipped as unusable; report: {}",
        report_path.display()
    );
    if let Some(all) = agreement.get("") {
        println!(
            "labels agree with exact primitive occupancy on {:.3}% of {} occupancy samples",
            100.0 * share(all),
            all.1
        );
    }
    for (folder, v) in agreement.iter().filter(|(k, _)| !k.is_empty()) {
        println!("  {folder}: {:.3}% of {}", 100.0 * share(v), v.1);
    }
    Ok(())
}
