//! `spaghetti bench extract`: seconds per edit-to-mesh at 256^3 (coarse-to-fine against dense
//! evaluation in the same run), for a trained model and for the paper preset's sizes.

use super::device::DeviceArgs;
use anyhow::Result;
use clap::Args;
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::edit::{Coloring, PreparedShape, ShapeModel};
use spaghetti::geometry::{MAX_VERTEX_STEPS, RefineOptions, extract_labelled_coarse_to_fine};
use spaghetti::model::train::TrainConfig;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct ExtractArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Preset whose network sizes are timed untrained on the same queries.
    #[arg(long, default_value = "paper")]
    paper: PathBuf,
    /// Final cells per axis.
    #[arg(long, default_value_t = RefineOptions::default().resolution)]
    resolution: u32,
    /// Cells per axis of the dense first grid.
    #[arg(long, default_value_t = RefineOptions::default().coarse)]
    coarse: u32,
    /// Cells of the first grid with an occupancy logit within this distance of 0 are refined
    /// too (half that at each finer level).
    #[arg(long, default_value_t = RefineOptions::default().band,
          value_parser = crate::cli::limits::finite_non_negative_f32)]
    band: f32,
    /// Secant steps per vertex toward the surface (0: marching cubes' interpolation alone).
    #[arg(long, default_value_t = RefineOptions::default().vertex_steps,
          value_parser = clap::value_parser!(u32).range(0..=i64::from(MAX_VERTEX_STEPS)))]
    vertex_steps: u32,
    /// Training shape whose mesh is extracted.
    #[arg(long, default_value_t = 0)]
    shape: usize,
    /// Points of the dense-evaluation sample that gives the plain dense rate.
    #[arg(long, default_value_t = 262_144)]
    dense_sample: usize,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Dense evaluation rate (queries/s) on `count` grid-ordered points of the cube.
fn dense_rate(model: &ShapeModel, shape: &PreparedShape, count: usize) -> f64 {
    let n = (count as f64).cbrt().round().max(2.0) as u32;
    let grid = spaghetti::geometry::GridSpec::cube(n, 1.0);
    let points: Vec<[f32; 3]> = (0..grid.len() as u32)
        .map(|i| grid.position(i % n, (i / n) % n, i / (n * n)))
        .collect();
    let t = Instant::now();
    let values = model.occupancy(shape, &points);
    assert_eq!(values.len(), points.len());
    points.len() as f64 / t.elapsed().as_secs_f64()
}

pub fn run(a: ExtractArgs) -> Result<()> {
    let options = RefineOptions {
        coarse: a.coarse,
        resolution: a.resolution,
        band: a.band,
        vertex_steps: a.vertex_steps,
        ..RefineOptions::default()
    };
    let device = a.device.device()?;
    let model = ShapeModel::load(&a.model)?.with_device(device.clone());
    let set = model.training_shape(a.shape)?;
    let res = a.resolution;
    println!(
        "edit-to-mesh at {res}^3 (coarse {}^3), {}",
        a.coarse, a.model
    );

    let t = Instant::now();
    let shape = model.prepare(&set)?;
    let prepare_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut queries: Vec<[f32; 3]> = Vec::new();
    let mut eval_s = 0.0;
    let mut batches = 0usize;
    let (mesh, labels, stats) =
        extract_labelled_coarse_to_fine(&options, shape.mirror_twins(), |p| {
            queries.extend_from_slice(p);
            batches += 1;
            let t = Instant::now();
            let answer = model.occupancy_and_parts(&shape, p);
            eval_s += t.elapsed().as_secs_f64();
            answer
        })?;
    let extract_s = t.elapsed().as_secs_f64();
    let faces = mesh.faces.len();
    let t = Instant::now();
    let vertex_labels = model.dominant_parts(&shape, &mesh.positions);
    let vertex_label_s = t.elapsed().as_secs_f64();
    let agree = labels
        .iter()
        .zip(&vertex_labels)
        .filter(|(a, b)| a == b)
        .count();
    let t = Instant::now();
    let coloured = shape.label_mesh(mesh, &labels, Coloring::Parts);
    let colour_s = t.elapsed().as_secs_f64();
    assert_eq!(coloured.faces.len(), faces);
    let full_s = extract_s + colour_s;
    let rate = dense_rate(&model, &shape, a.dense_sample);
    let t = Instant::now();
    let again = model.occupancy(&shape, &queries);
    let one_batch_s = t.elapsed().as_secs_f64();
    assert_eq!(again.len(), queries.len());
    let c2f_rate = (stats.queries + stats.vertex_queries) as f64 / extract_s;
    let dense_s = stats.dense_queries as f64 / rate;
    println!(
        "  trained ({} parameters)",
        burn::module::Module::num_params(model.network())
    );
    println!(
        "    queries          {:>10} of {:>10} dense ({:.2}%), {} surface cells, {faces} faces",
        stats.queries,
        stats.dense_queries,
        100.0 * stats.queries as f64 / stats.dense_queries as f64,
        stats.surface_cells,
    );
    println!(
        "    vertex steps     {} x {} vertices: {} queries more ({:.2}% of dense in all)",
        options.vertex_steps,
        labels.len(),
        stats.vertex_queries,
        100.0 * (stats.queries + stats.vertex_queries) as f64 / stats.dense_queries as f64,
    );
    println!(
        "    seconds          prepare {prepare_s:.3}, extract with part labels {extract_s:.2} (network {eval_s:.2} in {batches} batches, bookkeeping and marching cubes {:.2}), colours {colour_s:.3}, total {:.2} per mesh",
        extract_s - eval_s,
        prepare_s + full_s
    );
    println!(
        "    part labels      from the samples; a separate pass at the {} vertices would take {vertex_label_s:.2} s and agrees on {:.1}% of them",
        labels.len(),
        100.0 * agree as f64 / labels.len().max(1) as f64
    );
    println!(
        "    queries/s        coarse-to-fine with labels {c2f_rate:.0}, the same queries in one batch without labels {:.0}, plain dense {rate:.0} (ratio {:.2})",
        queries.len() as f64 / one_batch_s,
        c2f_rate / rate
    );
    println!(
        "    dense {res}^3      {dense_s:.1} s estimated from the dense rate: coarse-to-fine is {:.1}x faster",
        dense_s / (prepare_s + full_s)
    );

    if stats.mirrored {
        let t = Instant::now();
        let (whole, _, whole_stats) = extract_labelled_coarse_to_fine(&options, None, |p| {
            model.occupancy_and_parts(&shape, p)
        })?;
        let whole_s = t.elapsed().as_secs_f64();
        println!(
            "    mirror pairs     half the grid extracted and mirrored: {} queries against {} for the whole grid ({:.2}), {extract_s:.2} s against {whole_s:.2} s ({:.2}x faster; {} faces against {})",
            stats.queries + stats.vertex_queries,
            whole_stats.queries + whole_stats.vertex_queries,
            (stats.queries + stats.vertex_queries) as f64
                / (whole_stats.queries + whole_stats.vertex_queries) as f64,
            whole_s / extract_s,
            faces,
            whole.faces.len(),
        );
    } else {
        println!("    mirror pairs     none (an edit broke them): the whole grid extracted");
    }

    let paper = TrainConfig::read_preset(&a.paper)?;
    let big = ShapeModel::untrained(paper, 1).with_device(device);
    let big_set = big.generate(1, 0).remove(0);
    let t = Instant::now();
    let big_shape = big.prepare(&big_set)?;
    let (values, parts) = big.occupancy_and_parts(&big_shape, &queries);
    let big_s = t.elapsed().as_secs_f64();
    assert_eq!((values.len(), parts.len()), (queries.len(), queries.len()));
    let big_rate = dense_rate(&big, &big_shape, a.dense_sample / 4);
    println!(
        "  paper preset, untrained ({} parameters), on the same {} queries",
        burn::module::Module::num_params(big.network()),
        queries.len()
    );
    println!(
        "    seconds          {big_s:.2} per mesh (network with part labels); {:.0} queries/s, plain dense {big_rate:.0}",
        queries.len() as f64 / big_s
    );

    Ok(())
}
