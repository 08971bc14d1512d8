//! `spaghetti eval parts`: the part metrics of the paper's Table 4 for trained models;
//! `spaghetti eval transforms`: how closely a model's decodes follow moved Gaussians;
//! `spaghetti eval moves`: how closely a part's region follows its Gaussian moved alone.

use anyhow::{Context, Result};
use burn::tensor::Device;
use clap::{Args, Subcommand};
use glam::Vec3;
use spaghetti::checkpoint::{ModelSource, load_model};
use spaghetti::data::samples::ShapeSamples;
use spaghetti::edit::{Affine, ShapeModel};
use spaghetti::eval::probes::{self, PartMove};
use spaghetti::model::metrics::{PartDetail, PartGroundTruth, mean_scores, part_scores};
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Reconstruction IoU, part correspondence (Cor.) and coverage (Cov.) on training shapes.
    Parts(PartsArgs),
    /// How closely decodes follow Gaussians moved, scaled or rotated together (equivariance),
    /// on training shapes.
    Transforms(TransformsArgs),
    /// How closely a part's region follows its Gaussian moved on its own (sideways and
    /// forward), on training shapes: the largest leg part and the largest part of each.
    Moves(MovesArgs),
    /// Meshes inverted and measured against themselves (the paper's Table 2: Chamfer, EMD,
    /// accuracy, F-score, IoU, normal consistency, pieces, closedness).
    Inversion(Box<super::eval_quality::InversionArgs>),
    /// Generated shapes against reference meshes (the paper's Table 3: JSD, MMD, COV, 1-NNA).
    Generation(super::eval_quality::GenerationArgs),
    /// A fixed battery of edits on training shapes: pieces, closedness, symmetry, the mixing
    /// measures of the paper's Table 5, and part consistency across shapes.
    Edits(super::eval_quality::EditsArgs),
}

#[derive(Args)]
pub struct MovesArgs {
    /// Models, checkpoint folders or bundled names (rows of the table).
    #[arg(long = "model", required = true)]
    models: Vec<ModelSource>,
    /// Training shapes per model (the first ones).
    #[arg(long, default_value_t = 32)]
    shapes: usize,
    /// Grid points per axis over `[-1, 1]^3`.
    #[arg(long, default_value_t = 48)]
    resolution: u32,
    /// How far each part moves, along x and along z.
    #[arg(long, default_value_t = 0.15, value_parser = crate::cli::limits::finite_f32)]
    distance: f32,
    /// Also print every move.
    #[arg(long)]
    each: bool,
    /// Print the table as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct TransformsArgs {
    /// Models, checkpoint folders or bundled names (one table row each).
    #[arg(long = "model", required = true)]
    models: Vec<ModelSource>,
    /// Training shapes per model (the first ones).
    #[arg(long, default_value_t = 12)]
    shapes: usize,
    /// Grid points per axis over `[-1, 1]^3`.
    #[arg(long, default_value_t = 48)]
    resolution: u32,
    /// Print the table as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct PartsArgs {
    /// Models, checkpoint folders or bundled names (one table row each).
    #[arg(long = "model", required = true)]
    models: Vec<ModelSource>,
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
    /// Print the table (and the per-part breakdown) as JSON.
    #[arg(long)]
    json: bool,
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

fn print_parts(model: &ModelSource, parts: &BTreeMap<String, PartSummary>) {
    println!();
    println!("{model}:");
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
    match command {
        EvalCommand::Parts(a) => parts(a),
        EvalCommand::Transforms(a) => transforms(a),
        EvalCommand::Moves(a) => moves(a),
        EvalCommand::Inversion(a) => super::eval_quality::inversion(*a),
        EvalCommand::Generation(a) => super::eval_quality::generation(a),
        EvalCommand::Edits(a) => super::eval_quality::edits(a),
    }
}

/// The maps `eval transforms` applies to every Gaussian of a shape, with their column names.
fn similarity_maps() -> Vec<(&'static str, Affine)> {
    vec![
        ("x + 0.1", Affine::translate(Vec3::new(0.1, 0.0, 0.0))),
        ("y + 0.15", Affine::translate(Vec3::new(0.0, 0.15, 0.0))),
        ("scale 1.15", Affine::scale(Vec3::splat(1.15), Vec3::ZERO)),
        ("scale 0.85", Affine::scale(Vec3::splat(0.85), Vec3::ZERO)),
        (
            "turn 20° about y",
            Affine::rotate(Vec3::Y, 20f32.to_radians(), Vec3::ZERO),
        ),
    ]
}

fn transforms(a: TransformsArgs) -> Result<()> {
    let maps = similarity_maps();
    let names: Vec<&str> = maps.iter().map(|(n, _)| *n).collect();
    if !a.json {
        println!("| model | shapes | {} |", names.join(" | "));
        println!("|---|---|{}", "---|".repeat(maps.len()));
    }
    let mut rows = Vec::new();
    for dir in &a.models {
        let model = ShapeModel::load(dir)?;
        let shapes = (0..a.shapes.min(model.training_shapes().len()))
            .map(|i| model.training_shape(i))
            .collect::<Result<Vec<_>, _>>()?;
        let mut means = Vec::new();
        for (_, map) in &maps {
            let mut sum = 0.0;
            for set in &shapes {
                sum += probes::transform_agreement(&model, set, map, a.resolution)?;
            }
            means.push(sum / shapes.len().max(1) as f64);
        }
        if a.json {
            let agreement: BTreeMap<&str, f64> = names.iter().copied().zip(means).collect();
            rows.push(serde_json::json!({
                "model": dir.to_string(), "shapes": shapes.len(), "agreement": agreement,
            }));
            continue;
        }
        let means: Vec<String> = means.iter().map(|m| format!("{m:.3}")).collect();
        println!("| {} | {} | {} |", dir, shapes.len(), means.join(" | "));
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    }
    Ok(())
}

fn parts(a: PartsArgs) -> Result<()> {
    let device = Device::flex();
    if !a.json {
        println!("| model | shapes | IoU | Cor. | Cov. | IoU (cube) |");
        println!("|---|---|---|---|---|---|");
    }
    let mut breakdowns = Vec::new();
    let mut rows = Vec::new();
    for dir in &a.models {
        let ckpt = load_model(dir, &device)?;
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
        if a.json {
            let per_part: BTreeMap<&String, serde_json::Value> = parts
                .iter()
                .map(|(name, p)| {
                    let n = p.shapes.max(1) as f64;
                    (name, serde_json::json!({
                        "shapes": p.shapes, "gaussians": p.gaussians / n,
                        "attributed": p.attributed / n, "inside_full": p.inside_full / n,
                        "inside_alone": p.inside_alone / n, "correspondence": p.correspondence / n,
                    }))
                })
                .collect();
            rows.push(serde_json::json!({
                "model": dir.to_string(), "shapes": scores.len(), "iou": m.reconstruction,
                "correspondence": m.correspondence, "coverage": m.coverage,
                "iou_cube": m.cube_reconstruction,
                "per_part": if a.per_part { serde_json::to_value(per_part)? } else { serde_json::Value::Null },
            }));
            continue;
        }
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            dir,
            scores.len(),
            m.reconstruction,
            m.correspondence,
            m.coverage,
            m.cube_reconstruction
        );
        breakdowns.push((dir, parts));
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else if a.per_part {
        for (dir, parts) in &breakdowns {
            print_parts(dir, parts);
        }
    }
    Ok(())
}

/// Means of [`PartMove`]s of one kind of part, the distances relative to the shift.
#[derive(Default)]
struct MoveSummary {
    moves: usize,
    followed: usize,
    along: f64,
    across: f64,
    kept: f64,
    rest: f64,
}

impl MoveSummary {
    fn add(&mut self, m: &PartMove, distance: f32) {
        self.moves += 1;
        self.followed += usize::from(m.followed(distance));
        self.along += f64::from(m.along / distance);
        self.across += f64::from(m.across / distance);
        self.kept += m.kept;
        self.rest += m.rest;
    }
}

fn moves(a: MovesArgs) -> Result<()> {
    let shifts = [
        ("x", Vec3::new(a.distance, 0.0, 0.0)),
        ("z", Vec3::new(0.0, 0.0, a.distance)),
    ];
    let mut rows = Vec::new();
    for dir in &a.models {
        let model = ShapeModel::load(dir)?;
        let (mut legs, mut largest) = (MoveSummary::default(), MoveSummary::default());
        for i in 0..a.shapes.min(model.training_shapes().len()) {
            let set = model.training_shape(i)?;
            let sizes = probes::region_sizes(&model, &set, a.resolution)?;
            let biggest = |candidates: &mut dyn Iterator<Item = usize>| {
                candidates
                    .max_by_key(|&j| sizes[j])
                    .filter(|&j| sizes[j] > 0)
            };
            let leg = biggest(&mut (0..set.len()).filter(|&j| set.parts[j].gaussian.mu[1] < -0.2));
            let top = biggest(&mut (0..set.len()));
            for (kind, part, summary) in [("leg", leg, &mut legs), ("largest", top, &mut largest)] {
                let Some(part) = part else { continue };
                let moves =
                    probes::part_moves(&model, &set, part, &shifts.map(|(_, s)| s), a.resolution)?;
                for ((axis, _), m) in shifts.iter().zip(&moves) {
                    if a.each && !a.json {
                        println!(
                            "shape {i} {kind} part {part} {axis} + {}: along {:.3}, across {:.3}, size {:.2}, rest {:.3}{}",
                            a.distance,
                            m.along,
                            m.across,
                            m.kept,
                            m.rest,
                            if m.followed(a.distance) {
                                ""
                            } else {
                                " (not followed)"
                            }
                        );
                    }
                    summary.add(m, a.distance);
                }
            }
        }
        rows.push((dir.clone(), legs, largest));
    }
    if a.json {
        let mut out = Vec::new();
        for (dir, legs, largest) in &rows {
            for (kind, s) in [("largest leg", legs), ("largest", largest)] {
                let n = s.moves.max(1) as f64;
                out.push(serde_json::json!({
                    "model": dir.to_string(), "part": kind, "moves": s.moves,
                    "followed": s.followed as f64 / n, "along": s.along / n,
                    "across": s.across / n, "size_kept": s.kept / n, "rest_iou": s.rest / n,
                }));
            }
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "| model | part | moves | followed | along / distance | across / distance | size kept | rest IoU |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (dir, legs, largest) in &rows {
        for (kind, s) in [("largest leg", legs), ("largest", largest)] {
            if s.moves == 0 {
                println!("| {} | {kind} | 0 | - | - | - | - | - |", dir);
                continue;
            }
            let n = s.moves as f64;
            println!(
                "| {} | {kind} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} |",
                dir,
                s.moves,
                s.followed as f64 / n,
                s.along / n,
                s.across / n,
                s.kept / n,
                s.rest / n
            );
        }
    }
    Ok(())
}
