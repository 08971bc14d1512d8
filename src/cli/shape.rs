//! `spaghetti generate | invert | edit`: part sets from the model, written as a part-set file,
//! a part-coloured mesh and a PNG preview each.

use crate::cli::device::DeviceArgs;
use crate::cli::limits::{
    BudgetArgs, finite_f32, finite_f64, finite_non_negative_f32, preview_size,
};
use anyhow::{Context, Result, bail};
use clap::Args;
use glam::Vec3;
use indicatif::{ProgressBar, ProgressStyle};
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::{ModelSource, PART_LABELS_FILE};
use spaghetti::data::prepare::{PrepareOptions, prepare_one};
use spaghetti::edit::{
    self, Affine, Coloring, PartSet, PreparedShape, ShapeModel, select_labelled, select_where,
};
use spaghetti::eval::inversion::occupancy_iou;
use spaghetti::geometry::{FitAxes, MAX_VERTEX_STEPS, RefineOptions};
use spaghetti::limits::CancelToken;
use spaghetti::mesh_io::{write_atomically, write_mesh};
use spaghetti::render;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The mesh formats the shape commands write.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ExportFormat {
    /// Binary glTF with part colours and labels.
    Glb,
    /// Binary PLY with a per-face part property.
    Ply,
    /// Wavefront OBJ, one group per part.
    Obj,
}

/// How `edit --fit` fits swapped-in parts to the region of the parts they replace.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum SwapFit {
    /// Their Gaussians' box onto the replaced parts' box, along every axis.
    Box,
    /// In height only: a donor's legs reach the base's seat and floor at their own footprint.
    Height,
}

impl From<SwapFit> for FitAxes {
    fn from(fit: SwapFit) -> Self {
        match fit {
            SwapFit::Box => FitAxes::All,
            SwapFit::Height => FitAxes::Height,
        }
    }
}

/// Where shapes come from and how meshes are written (shared by the shape commands).
#[derive(Args, Clone)]
pub struct OutputArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: ModelSource,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Mesh format.
    #[arg(long, value_enum, default_value_t = ExportFormat::Glb)]
    pub format: ExportFormat,
    /// Cells per axis of the exported mesh (a power-of-two multiple of --coarse).
    #[arg(long, default_value_t = RefineOptions::default().resolution)]
    pub resolution: u32,
    /// Cells per axis of the first, dense grid.
    #[arg(long, default_value_t = RefineOptions::default().coarse)]
    pub coarse: u32,
    /// Cells of the first grid with an occupancy logit within this distance of 0 are refined
    /// too (half that at each finer level).
    #[arg(long, default_value_t = RefineOptions::default().band,
          value_parser = finite_non_negative_f32)]
    pub band: f32,
    /// Secant steps that move each vertex toward the surface along its grid edge (0: marching
    /// cubes' linear interpolation alone, which shows terraces on thin parts).
    #[arg(long, default_value_t = RefineOptions::default().vertex_steps,
          value_parser = clap::value_parser!(u32).range(0..=i64::from(MAX_VERTEX_STEPS)))]
    pub vertex_steps: u32,
    /// Pieces enclosing less than this fraction of the shape's volume are dropped (0 keeps
    /// every piece).
    #[arg(long, default_value_t = RefineOptions::default().min_piece,
          value_parser = crate::cli::limits::fraction_f32)]
    pub min_piece: f32,
    /// Pixels of the PNG previews (16 to 4096).
    #[arg(long, default_value_t = 512, value_parser = preview_size)]
    pub preview: u32,
    #[command(flatten)]
    pub device: DeviceArgs,
    #[command(flatten)]
    pub budget: BudgetArgs,
    /// Print what was written as JSON (one object with a `shapes` list) instead of lines.
    #[arg(long)]
    pub json: bool,
}

impl OutputArgs {
    fn refine(&self) -> RefineOptions {
        RefineOptions {
            coarse: self.coarse,
            resolution: self.resolution,
            band: self.band,
            vertex_steps: self.vertex_steps,
            min_piece: self.min_piece,
            budget: self.budget.budget(),
            ..RefineOptions::default()
        }
    }

    fn extension(&self) -> &'static str {
        match self.format {
            ExportFormat::Glb => "glb",
            ExportFormat::Ply => "ply",
            ExportFormat::Obj => "obj",
        }
    }
}

/// Writes `NAME.spgp`, `NAME.<format>` and `NAME.png` for one shape, prints a summary line
/// (unless `--json`) and returns what it wrote.
fn export(
    model: &ShapeModel,
    set: &PartSet,
    prepared: &PreparedShape,
    name: &str,
    o: &OutputArgs,
    coloring: Coloring,
) -> Result<serde_json::Value> {
    let start = Instant::now();
    let (mesh, stats) = model.mesh(prepared, &o.refine(), coloring)?;
    if mesh.faces.is_empty() {
        bail!("{name}: the decoded shape is empty (no surface at level 0)");
    }
    write_atomically(&o.out.join(format!("{name}.spgp")), &set.to_bytes())?;
    let mesh_path = o.out.join(format!("{name}.{}", o.extension()));
    write_mesh(&mesh_path, &mesh)?;
    let png = o.out.join(format!("{name}.png"));
    let image = render::render(&mesh, &render::Camera::default(), o.preview);
    write_atomically(&png, &image.to_png())?;
    let share = (stats.queries + stats.vertex_queries) as f64 / stats.dense_queries as f64;
    let seconds = start.elapsed().as_secs_f64();
    if !o.json {
        println!(
            "{}: {} faces, {} parts, {:.1}% of dense queries, {seconds:.2} s",
            mesh_path.display(),
            mesh.faces.len(),
            set.len(),
            100.0 * share,
        );
    }
    Ok(serde_json::json!({
        "name": name,
        "part_set": o.out.join(format!("{name}.spgp")),
        "mesh": mesh_path,
        "preview": png,
        "faces": mesh.faces.len(),
        "parts": set.len(),
        "pieces": mesh.component_count(),
        "closed": mesh.is_watertight(),
        "dense_query_share": share,
        "seconds": seconds,
    }))
}

/// Prints `--json` output: `fields` with the exported shapes under `shapes`.
fn print_json(mut fields: serde_json::Value, shapes: Vec<serde_json::Value>) -> Result<()> {
    fields["shapes"] = serde_json::Value::Array(shapes);
    println!("{}", serde_json::to_string_pretty(&fields)?);
    Ok(())
}

fn load_model(o: &OutputArgs) -> Result<ShapeModel> {
    o.refine().check()?;
    let device = o.device.device()?;
    let model = ShapeModel::load(&o.model)?.with_device(device);
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    Ok(model)
}

/// `spaghetti generate`.
#[derive(Args)]
pub struct GenerateArgs {
    #[command(flatten)]
    output: OutputArgs,
    /// Number of shapes.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..))]
    count: u64,
    /// Seed of the latent samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Samples new shapes around the model's training codes.
pub fn generate(a: GenerateArgs) -> Result<()> {
    a.output
        .budget
        .check_shapes("generate --count", a.count as usize)?;
    let model = load_model(&a.output)?;
    let mut shapes = Vec::new();
    for set in model.generate(a.count as usize, a.seed) {
        let name = set.parts[0].origin.shape.clone();
        shapes.push(export(
            &model,
            &set,
            &model.prepare(&set)?,
            &name,
            &a.output,
            Coloring::Parts,
        )?);
    }
    if a.output.json {
        print_json(
            serde_json::json!({"model": model.id(), "seed": a.seed}),
            shapes,
        )?;
    }
    Ok(())
}

/// `spaghetti invert`.
#[derive(Args)]
pub struct InvertArgs {
    /// Meshes to fit (OBJ, PLY, OFF, GLB); each is fitted on its own, two at a time.
    #[arg(required = true)]
    meshes: Vec<PathBuf>,
    #[command(flatten)]
    output: OutputArgs,
    #[command(flatten)]
    fit: super::fit::FitArgs,
    #[command(flatten)]
    orientation: super::data::OrientationArgs,
}

/// Fits part sets to unseen meshes.
pub fn invert(a: InvertArgs) -> Result<()> {
    a.output.budget.check_shapes("invert", a.meshes.len())?;
    let model = load_model(&a.output)?;
    let options = PrepareOptions {
        seed: a.fit.seed,
        up: a.orientation.up,
        front: a.orientation.front,
        ..PrepareOptions::default()
    };
    let samples = a
        .meshes
        .iter()
        .map(|m| prepare_one(m, &options).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let names: Vec<String> = a
        .meshes
        .iter()
        .map(|m| {
            m.file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    let config = a.fit.config();
    let bar = ProgressBar::new((config.total_steps() * samples.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed} {msg}")
            .expect("valid template"),
    );
    let start = Instant::now();
    let (sets, results) = model.invert(&samples, &names, &config, &CancelToken::new(), |p| {
        bar.set_position(config.position(&p) as u64);
        bar.set_message(format!(
            "shape {} stage {} loss {:.4}",
            p.shape + 1,
            p.stage,
            p.loss
        ));
    })?;
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    if !a.output.json {
        println!("inverted {} shapes in {seconds:.1} s", sets.len());
    }
    let mut shapes = Vec::new();
    for (((set, name), s), result) in sets.iter().zip(&names).zip(&samples).zip(&results) {
        let prepared = model.prepare(set)?;
        let iou = occupancy_iou(&model, &prepared, s);
        if !a.output.json {
            let stages: Vec<String> = (0..3)
                .map(|i| {
                    format!(
                        "stage {}: {} steps, loss {:.4}",
                        i + 1,
                        result.steps[i],
                        result.losses[i]
                    )
                })
                .collect();
            println!(
                "{name}: {}; IoU {iou:.3} against the mesh's occupancy at {} cube points",
                stages.join("; "),
                s.header.uniform
            );
        }
        let mut shape = export(&model, set, &prepared, name, &a.output, Coloring::Parts)?;
        shape["iou"] = iou.into();
        shape["steps"] = serde_json::to_value(result.steps)?;
        shape["losses"] = serde_json::to_value(result.losses)?;
        shape["repairs"] = serde_json::to_value(s.header.repairs)?;
        shapes.push(shape);
    }
    if a.output.json {
        print_json(
            serde_json::json!({"model": model.id(), "seconds": seconds}),
            shapes,
        )?;
    }
    Ok(())
}

/// `spaghetti edit`.
#[derive(Args)]
pub struct EditArgs {
    /// The shape to edit: `train:INDEX` (a training shape of the model) or a `.spgp` file.
    base: String,
    #[command(flatten)]
    output: OutputArgs,
    /// Another shape (same forms as the base) for --swap-below, --swap-label and --interpolate.
    #[arg(long)]
    donor: Option<String>,
    /// Replace the base's parts centred below this height by the donor's parts below it.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "swap_label",
          value_parser = finite_f32)]
    swap_below: Option<f32>,
    /// Replace the base's parts with this ground-truth label (e.g. `legs`) by the donor's
    /// parts with it: part sets inverted from meshes with part records carry labels, and a
    /// label follows a part where one height does not fit both seats.
    #[arg(long)]
    swap_label: Option<String>,
    /// Fit the swapped-in parts to the region of the parts they replace (a per-axis scale
    /// and shift of their Gaussians' box, at most 2x either way), so a donor's legs reach the
    /// base's seat and floor; `eval edits` measures both against the plain swap.
    #[arg(long, value_enum)]
    fit: Option<SwapFit>,
    /// Stretch the parts centred below this height vertically, away from this plane.
    #[arg(long, allow_hyphen_values = true, value_parser = finite_f32)]
    stretch_below: Option<f32>,
    /// Vertical factor of --stretch-below.
    #[arg(long, default_value_t = 1.3, value_parser = finite_f32)]
    factor: f32,
    /// Move the base towards the donor by attention interpolation (0: base, 1: donor).
    #[arg(long, value_parser = finite_f64)]
    interpolate: Option<f64>,
    /// Output name.
    #[arg(long, default_value = "edited")]
    name: String,
}

fn load_shape(model: &ShapeModel, spec: &str) -> Result<PartSet> {
    if let Some(index) = spec.strip_prefix("train:") {
        let index: usize = index
            .parse()
            .with_context(|| format!("{spec}: expected train:INDEX"))?;
        return Ok(model.training_shape(index)?);
    }
    Ok(PartSet::read(Path::new(spec))?)
}

/// Replaces the parts `own` of `set` by the parts `taken` of `donor` (fitted to their region
/// with `fit`) and says so (unless `quiet`).
fn swap(
    set: &mut PartSet,
    own: &[usize],
    (donor, taken): (&PartSet, &[usize]),
    fit: Option<SwapFit>,
    quiet: bool,
) -> Result<()> {
    edit::replace(set, own, donor, taken, fit.map(FitAxes::from))?;
    if !quiet {
        println!(
            "swapped {} parts for {} of the donor{}",
            own.len(),
            taken.len(),
            if fit.is_some() {
                ", fitted to their region"
            } else {
                ""
            }
        );
    }
    Ok(())
}

/// Mixes, stretches and interpolates part sets, writing the inputs and the result.
pub fn edit(a: EditArgs) -> Result<()> {
    let o = &a.output;
    let model = load_model(o)?;
    let base = load_shape(&model, &a.base)?;
    let donor = a
        .donor
        .as_deref()
        .map(|d| load_shape(&model, d))
        .transpose()?;
    let swaps = a.swap_below.is_some() || a.swap_label.is_some();
    if a.fit.is_some() && !swaps {
        bail!("--fit fits the parts a swap takes: give --swap-label or --swap-below");
    }
    let need_donor = swaps || a.interpolate.is_some();
    let donor = match (donor, need_donor) {
        (None, true) => bail!("--swap-below, --swap-label and --interpolate need --donor"),
        (d, _) => d,
    };
    // Every edit is checked before anything is written.
    let mut set = base.clone();
    if let (Some(y), Some(d)) = (a.swap_below, &donor) {
        let own = select_where(&set, |g| g.mu[1] < y);
        let taken = select_where(d, |g| g.mu[1] < y);
        if taken.is_empty() {
            bail!("--swap-below {y}: the donor has no parts centred below {y}");
        }
        swap(&mut set, &own, (d, &taken), a.fit, o.json)?;
    }
    if let (Some(label), Some(d)) = (&a.swap_label, &donor) {
        let labelled = |s: &PartSet, who: &str| {
            let chosen = select_labelled(s, label);
            if chosen.is_empty() {
                let why = if s.parts.iter().all(|p| p.origin.label.is_none()) {
                    " (its parts carry no labels: only inverted labelled meshes and the \
                     training shapes of labelled models have them; choose the parts with \
                     --swap-below)"
                } else {
                    ""
                };
                bail!("--swap-label {label}: the {who} has no part labelled '{label}'{why}");
            }
            Ok(chosen)
        };
        let (own, taken) = (labelled(&set, "base")?, labelled(d, "donor")?);
        swap(&mut set, &own, (d, &taken), a.fit, o.json)?;
    }
    if let Some(y) = a.stretch_below {
        let chosen = select_where(&set, |g| g.mu[1] < y);
        let pivot = Vec3::new(0.0, y, 0.0);
        let map = Affine::scale(Vec3::new(1.0, a.factor, 1.0), pivot);
        edit::transform(&mut set, &chosen, &map, false)?;
        if !o.json {
            println!("stretched {} parts by {}", chosen.len(), a.factor);
        }
    }
    let prepared = match (a.interpolate, &donor) {
        (Some(alpha), Some(d)) => {
            if !(0.0..=1.0).contains(&alpha) {
                bail!("--interpolate {alpha}: alpha must lie in [0, 1]");
            }
            let all: Vec<usize> = (0..set.len()).collect();
            let target = edit::interpolation_target(&set, d, &all)?;
            model.prepare_blend(&[(&set, 1.0 - alpha), (&target, alpha)])?
        }
        _ => model.prepare(&set)?,
    };
    let mut shapes = vec![export(
        &model,
        &base,
        &model.prepare(&base)?,
        "base",
        o,
        Coloring::Parts,
    )?];
    if let Some(d) = &donor {
        shapes.push(export(
            &model,
            d,
            &model.prepare(d)?,
            "donor",
            o,
            Coloring::Parts,
        )?);
    }
    shapes.push(export(
        &model,
        &set,
        &prepared,
        &a.name,
        o,
        Coloring::HighlightEdited,
    )?);
    if o.json {
        let edited: Vec<usize> = (0..set.len()).filter(|&j| set.parts[j].edited).collect();
        print_json(
            serde_json::json!({"model": model.id(), "edited_parts": edited}),
            shapes,
        )?;
    }
    Ok(())
}

/// `spaghetti model`.
#[derive(Args)]
pub struct ModelArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Print the description as JSON.
    #[arg(long)]
    json: bool,
    /// Label the training shapes' parts from the folder of sample files the model was trained
    /// on, and store the labels in the checkpoint folder (`train` does this itself), so that
    /// `--swap-label` and `parts_labelled` work on `train:N`.
    #[arg(long, value_name = "DATA")]
    label_from: Option<PathBuf>,
}

/// Loads a model for editing and prints what it is (after labelling its training shapes'
/// parts, with `--label-from`).
pub fn model_info(a: ModelArgs) -> Result<()> {
    if let Some(data) = &a.label_from {
        let ModelSource::Folder(dir) = &a.model else {
            bail!(
                "--label-from: {} is bundled in the binary; label its checkpoint folder",
                a.model
            );
        };
        let (names, samples) = crate::cli::train::training_samples(data)?;
        if !crate::cli::train::store_part_labels(dir, &names, &samples)? {
            bail!("{}: the sample files carry no part names", data.display());
        }
        eprintln!(
            "labelled the parts of {} training shapes in {}",
            names.len(),
            dir.join(PART_LABELS_FILE).display()
        );
    }
    let model = ShapeModel::load(&a.model)?;
    let c = model.config();
    if a.json {
        let info = serde_json::json!({
            "model": a.model.to_string(),
            "id": model.id(),
            "parameters": burn::module::Module::num_params(model.network()),
            "parts": c.model.parts,
            "symmetric": c.model.symmetric,
            "dim_h": c.model.dim_h,
            "dim_z": c.model.dim_z,
            "training_shapes": model.training_shapes().len(),
            "training_shapes_labelled": model.training_shapes_labelled(),
            "mixing": c.model.mixing,
            "disentangle": c.loss.disentangle,
            "part_move_shift": c.loss.part_move_shift(),
            "part_move_stretch": c.loss.part_move_stretch(),
            "part_mix_fraction": c.loss.mix_fraction,
            "part_mix_crossovers": c.loss.mixes_crossovers(),
        });
        println!("{}", serde_json::to_string_pretty(&info)?);
        return Ok(());
    }
    println!("{}", a.model);
    println!("  id               {}", model.id());
    println!(
        "  parameters       {}",
        burn::module::Module::num_params(model.network())
    );
    println!(
        "  parts            {} (symmetric: {}), part codes {}, shape codes {}",
        c.model.parts, c.model.symmetric, c.model.dim_h, c.model.dim_z
    );
    println!(
        "  training shapes  {} ({} ...), parts {}",
        model.training_shapes().len(),
        model.training_shapes().first().map_or("", String::as_str),
        if model.training_shapes_labelled() {
            "labelled"
        } else {
            "unlabelled"
        }
    );
    println!(
        "  switches         mixing {}, disentangle {}, part moves {}, part mixing {}",
        c.model.mixing,
        c.loss.disentangle,
        match (c.loss.part_move_shift(), c.loss.part_move_stretch()) {
            (None, _) => "off".to_string(),
            (Some(t), None) => format!("+/- {t}"),
            (Some(t), Some(s)) => format!("+/- {t}, stretched up to x{}", 1.0 + s),
        },
        c.loss.mix_fraction.map_or("off".to_string(), |f| format!(
            "on {f} of the points{}",
            if c.loss.mixes_crossovers() {
                ", against crossovers"
            } else {
                ""
            }
        )),
    );
    Ok(())
}
