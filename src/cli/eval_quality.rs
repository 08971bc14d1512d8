//! `spaghetti eval inversion`, `eval generation` and `eval edits`: the paper's shape-quality
//! measures (Tables 2, 3 and 5) for a model, printed as tables or JSON and written as reports.

use super::device::DeviceArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::data::prepare::{PrepareOptions, list_meshes};
use spaghetti::edit::ShapeModel;
use spaghetti::eval::edits::{EditEvalOptions, EditSheet, evaluate_edits};
use spaghetti::eval::generation::{GenerationEvalOptions, evaluate_generation};
use spaghetti::eval::inversion::{InversionEvalOptions, evaluate_inversions};
use spaghetti::geometry::{ComparisonOptions, RefineOptions, TriMesh};
use spaghetti::mesh_io::write_atomically;
use spaghetti::render::captioned_contact_sheet;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct InversionArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Meshes to invert: files, folders (their meshes) or glob patterns.
    #[arg(long, required = true, num_args = 1..)]
    meshes: Vec<String>,
    /// Read part sets inverted before from this folder (`STEM.spgp` per mesh) instead of
    /// inverting.
    #[arg(long)]
    part_sets: Option<PathBuf>,
    /// Folder for `inversion.json`, `inversion.csv`, `inversion.png` and the part sets.
    #[arg(long)]
    out: PathBuf,
    /// Surface points per mesh for Chamfer, accuracy, F-score and normal consistency.
    #[arg(long, default_value_t = ComparisonOptions::default().surface_points)]
    surface_points: usize,
    /// Points per mesh for the earth mover's distance.
    #[arg(long, default_value_t = ComparisonOptions::default().emd_points)]
    emd_points: usize,
    /// F-score thresholds, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = ComparisonOptions::default().thresholds)]
    thresholds: Vec<f64>,
    /// Cells per axis of the result meshes.
    #[arg(long, default_value_t = RefineOptions::default().resolution)]
    resolution: u32,
    /// Meshes inverted together.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    #[command(flatten)]
    device: DeviceArgs,
    #[command(flatten)]
    fit: super::fit::FitArgs,
    #[command(flatten)]
    orientation: super::data::OrientationArgs,
    /// Print the report as JSON instead of tables.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct GenerationArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Reference meshes (unseen shapes of the category): files, folders or glob patterns.
    #[arg(long, required = true, num_args = 1..)]
    reference: Vec<String>,
    /// Shapes to generate.
    #[arg(long, default_value_t = GenerationEvalOptions::default().count)]
    count: usize,
    /// Seed of the latent samples and the point draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Surface points per shape (Chamfer distance and JSD).
    #[arg(long, default_value_t = GenerationEvalOptions::default().points)]
    points: usize,
    /// Points per shape for the earth mover's distance.
    #[arg(long, default_value_t = GenerationEvalOptions::default().emd_points)]
    emd_points: usize,
    /// Cells per axis of the generated meshes.
    #[arg(long, default_value_t = GenerationEvalOptions::default().resolution)]
    resolution: u32,
    /// Also write the report here as `generation.json`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct EditsArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Folder with the model's training samples (`.spgs`), for the parts' ground-truth labels.
    #[arg(long)]
    data: PathBuf,
    /// Training shapes edited (the first ones; swaps pair them up).
    #[arg(long, default_value_t = EditEvalOptions::default().shapes)]
    shapes: usize,
    /// Cells per axis of the decoded meshes.
    #[arg(long, default_value_t = EditEvalOptions::default().resolution)]
    resolution: u32,
    /// Seed of the generated shapes and the point draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Pieces enclosing less than this fraction of a mesh's volume are dropped (0 keeps every
    /// piece, to see what the decoder itself leaves).
    #[arg(long, default_value_t = EditEvalOptions::default().min_piece,
          value_parser = crate::cli::limits::fraction_f32)]
    min_piece: f32,
    /// Also write the report here as `edits.json`, and `edits.png`: the first pairs' edits
    /// side by side (a, b, a with b's legs, shade or wings, a stretched, a halfway to b).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the report as JSON instead of tables.
    #[arg(long)]
    json: bool,
}

pub fn edits(a: EditsArgs) -> Result<()> {
    let model = ShapeModel::load(&a.model)?;
    let options = EditEvalOptions {
        shapes: a.shapes,
        resolution: a.resolution,
        seed: a.seed,
        min_piece: a.min_piece,
        ..EditEvalOptions::default()
    };
    let (report, sheet) =
        evaluate_edits(&model, &a.data, &options, |stage| tracing::info!("{stage}"))?;
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        write_atomically(&out.join("edits.json"), json.as_bytes())?;
        if !sheet.tiles.is_empty() {
            captioned_contact_sheet(
                &sheet.tiles,
                &sheet.captions,
                EditSheet::COLUMNS as u32,
                256,
            )
            .save_png(&out.join("edits.png"))?;
        }
    }
    if a.json {
        println!("{json}");
        return Ok(());
    }
    println!(
        "| edit | shapes | pieces | one piece % | at most two % | closed % | mirrored % | symmetry x1e3 | Seg. x1e2 | area % | followed % |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let opt = |x: Option<f64>, digits: usize| x.map_or("-".into(), |x| format!("{x:.digits$}"));
    for s in &report.summary {
        println!(
            "| {} | {} | {:.2} | {:.0} | {:.0} | {:.0} | {:.0} | {:.3} | {} | {} | {} |",
            s.edit,
            s.count,
            s.pieces,
            100.0 * s.single_piece,
            100.0 * s.at_most_two,
            100.0 * s.closed,
            100.0 * s.mirrored,
            s.symmetry_x1e3,
            opt(s.seg_x1e2, 2),
            opt(s.area_error_percent, 1),
            opt(s.stretch_followed.map(|f| 100.0 * f), 0)
        );
    }
    let c = &report.consistency;
    println!();
    println!(
        "part consistency over {} training shapes: {:.3} (per index: {})",
        c.shapes,
        c.mean,
        c.per_index
            .iter()
            .enumerate()
            .map(|(j, (l, s))| format!("{j} {} {s:.2}", l.as_deref().unwrap_or("-")))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("{:.1} s", report.seconds);
    Ok(())
}

/// Mesh files named by files, folders and glob patterns, in the order given (each folder's
/// and pattern's sorted); an argument that names nothing is an error.
fn expand_meshes(args: &[String]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for arg in args {
        let path = Path::new(arg);
        if path.is_dir() {
            let found = list_meshes(path).with_context(|| format!("reading {arg}"))?;
            if found.is_empty() {
                bail!("{arg}: no mesh files (.obj, .ply, .off, .glb, .gltf)");
            }
            out.extend(found);
        } else if path.exists() {
            out.push(path.to_path_buf());
        } else {
            let mut found: Vec<PathBuf> = glob::glob(arg)
                .with_context(|| format!("{arg}: not a file, folder or valid pattern"))?
                .filter_map(|p| p.ok())
                .filter(|p| p.is_file())
                .collect();
            if found.is_empty() {
                bail!("{arg}: no such file, folder or matching mesh");
            }
            found.sort();
            out.extend(found);
        }
    }
    Ok(out)
}

pub fn inversion(a: InversionArgs) -> Result<()> {
    let meshes = expand_meshes(&a.meshes)?;
    let device = a.device.device()?;
    let model = ShapeModel::load(&a.model)?.with_device(device);
    let options = InversionEvalOptions {
        comparison: ComparisonOptions {
            surface_points: a.surface_points,
            emd_points: a.emd_points,
            thresholds: a.thresholds,
            seed: a.fit.seed,
        },
        refine: RefineOptions {
            resolution: a.resolution,
            ..RefineOptions::default()
        },
        inversion: a.fit.config(),
        prepare: PrepareOptions {
            seed: a.fit.seed,
            up: a.orientation.up,
            front: a.orientation.front,
            ..PrepareOptions::default()
        },
        batch: a.batch,
        part_sets: a.part_sets.clone(),
    };
    if options.comparison.surface_points == 0 {
        bail!("--surface-points: at least 1");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let total = meshes.len();
    let mut done = 0;
    let (report, pairs) = evaluate_inversions(&model, &meshes, &options, |name| {
        done += 1;
        tracing::info!("{done}/{total} {name}");
    })?;
    if a.part_sets.is_none() {
        // Keep the inversions, so a rerun with `--part-sets OUT` measures them again.
        for (shape, pair) in report.shapes.iter().zip(&pairs) {
            write_atomically(
                &a.out.join(format!("{}.spgp", shape.name)),
                &pair.parts.to_bytes(),
            )?;
        }
    }
    let json = serde_json::to_string_pretty(&report)?;
    write_atomically(&a.out.join("inversion.json"), json.as_bytes())?;
    write_atomically(&a.out.join("inversion.csv"), report.to_csv().as_bytes())?;
    let mut tiles: Vec<TriMesh> = Vec::new();
    let mut captions = Vec::new();
    for (shape, pair) in report.shapes.iter().zip(pairs) {
        tiles.push(pair.reference);
        captions.push(vec![shape.name.clone(), "REFERENCE".into()]);
        tiles.push(pair.result);
        captions.push(report.caption(shape));
    }
    if !tiles.is_empty() {
        captioned_contact_sheet(&tiles, &captions, 4, 256)
            .save_png(&a.out.join("inversion.png"))?;
    }
    if a.json {
        println!("{json}");
        return Ok(());
    }
    let t = &report.comparison.thresholds;
    let f_heads: Vec<String> = t.iter().map(|t| format!("F@{t}")).collect();
    println!(
        "| shape | CD x1e3 | EMD x1e3 | ACC x1e3 | {} | NC | IoU | pieces | closed |",
        f_heads.join(" | ")
    );
    println!(
        "|---|---|---|---|{}---|---|---|---|",
        "---|".repeat(t.len())
    );
    for s in &report.shapes {
        let f: Vec<String> = s.f_scores.iter().map(|f| format!("{f:.3}")).collect();
        println!(
            "| {} | {:.3} | {:.2} | {:.2} | {} | {:.3} | {:.3} | {} | {} |",
            s.name,
            s.chamfer_x1e3,
            s.emd_x1e3,
            s.accuracy_x1e3,
            f.join(" | "),
            s.normal_consistency,
            s.iou,
            s.pieces,
            if s.closed { "yes" } else { "no" }
        );
    }
    let m = &report.summary;
    let f: Vec<String> = m.f_scores.iter().map(|f| format!("{f:.3}")).collect();
    println!();
    println!(
        "{} shapes: CD x1e3 {:.3} / {:.3} (mean / median), EMD x1e3 {:.2} / {:.2}, ACC x1e3 {:.2}, F {}, NC {:.3}, IoU {:.3}, pieces {:.2} (one piece {:.0}%), closed {:.0}%, {:.1} s",
        m.shapes,
        m.chamfer_x1e3.mean,
        m.chamfer_x1e3.median,
        m.emd_x1e3.mean,
        m.emd_x1e3.median,
        m.accuracy_x1e3.mean,
        f.join(" / "),
        m.normal_consistency,
        m.iou,
        m.pieces,
        100.0 * m.single_piece,
        100.0 * m.closed,
        report.seconds
    );
    println!(
        "floor (two draws from each reference itself): CD x1e3 {:.3}, EMD x1e3 {:.2}",
        m.chamfer_floor_x1e3, m.emd_floor_x1e3
    );
    for f in &report.failed {
        println!("not evaluated: {}: {}", f.mesh.display(), f.problem);
    }
    println!(
        "report: {} (also .csv, .png)",
        a.out.join("inversion.json").display()
    );
    Ok(())
}

pub fn generation(a: GenerationArgs) -> Result<()> {
    let references = expand_meshes(&a.reference)?;
    let model = ShapeModel::load(&a.model)?;
    let options = GenerationEvalOptions {
        count: a.count,
        seed: a.seed,
        points: a.points,
        emd_points: a.emd_points,
        resolution: a.resolution,
        ..GenerationEvalOptions::default()
    };
    let report = evaluate_generation(&model, &references, &options, |stage| {
        tracing::info!("{stage}");
    })?;
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        write_atomically(&out.join("generation.json"), json.as_bytes())?;
    }
    if a.json {
        println!("{json}");
        return Ok(());
    }
    println!(
        "{} generated against {} reference shapes ({} points, EMD on {}), {:.1} s",
        options.count,
        report.references.len(),
        options.points,
        options.emd_points,
        report.seconds
    );
    println!(
        "| JSD x1e2 | MMD-CD x1e3 | MMD-EMD x1e2 | COV-CD % | COV-EMD % | 1-NNA-CD % | 1-NNA-EMD % |"
    );
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| {:.2} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} |",
        report.jsd_x1e2,
        report.cd.mmd,
        report.emd.mmd,
        100.0 * report.cd.cov,
        100.0 * report.emd.cov,
        100.0 * report.cd.nna,
        100.0 * report.emd.nna
    );
    if report.empty > 0 {
        println!("{} generated shapes decoded to nothing", report.empty);
    }
    for (path, why) in &report.skipped {
        println!("skipped reference {}: {why}", path.display());
    }
    Ok(())
}
