//! `spaghetti bench extract`: seconds per edit-to-mesh at 256^3 (coarse-to-fine against dense
//! evaluation in the same run), for a trained model and for the paper preset's sizes.

use anyhow::Result;
use clap::Args;
use spaghetti::edit::{BUNDLED_MODEL, PreparedShape, ShapeModel};
use spaghetti::geometry::{RefineOptions, extract_coarse_to_fine};
use spaghetti::model::train::TrainConfig;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct ExtractArgs {
    /// Trained checkpoint folder.
    #[arg(long, default_value = BUNDLED_MODEL)]
    model: PathBuf,
    /// Preset whose network sizes are timed untrained on the same queries.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper.yaml"))]
    paper: PathBuf,
    /// Final cells per axis.
    #[arg(long, default_value_t = 256)]
    resolution: u32,
    /// Cells per axis of the dense first grid.
    #[arg(long, default_value_t = 32)]
    coarse: u32,
    /// Cells with an occupancy logit within this distance of 0 are refined too.
    #[arg(long, default_value_t = 1.0)]
    band: f32,
    /// Points of the dense-evaluation sample that gives the plain dense rate.
    #[arg(long, default_value_t = 262_144)]
    dense_sample: usize,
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
        ..RefineOptions::default()
    };
    let model = ShapeModel::load(&a.model)?;
    let set = model.training_shape(0)?;
    let res = a.resolution;
    println!(
        "edit-to-mesh at {res}^3 (coarse {}^3), {}",
        a.coarse,
        a.model.display()
    );

    let t = Instant::now();
    let shape = model.prepare(&set)?;
    let prepare_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut queries: Vec<[f32; 3]> = Vec::new();
    let (mesh, stats) = extract_coarse_to_fine(&options, |p| {
        queries.extend_from_slice(p);
        model.occupancy(&shape, p)
    })?;
    let extract_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let labels = model.dominant_parts(&shape, &mesh.positions);
    let label_s = t.elapsed().as_secs_f64();
    assert_eq!(labels.len(), mesh.positions.len());
    let full_s = extract_s + label_s;
    let rate = dense_rate(&model, &shape, a.dense_sample);
    let c2f_rate = stats.queries as f64 / extract_s;
    let dense_s = stats.dense_queries as f64 / rate;
    println!(
        "  trained ({} parameters)",
        burn::module::Module::num_params(model.network())
    );
    println!(
        "    queries          {:>10} of {:>10} dense ({:.2}%), {} surface cells, {} faces",
        stats.queries,
        stats.dense_queries,
        100.0 * stats.queries as f64 / stats.dense_queries as f64,
        stats.surface_cells,
        mesh.faces.len()
    );
    println!(
        "    seconds          prepare {prepare_s:.3}, extract {extract_s:.2}, part labels {label_s:.2}, total {:.2} per mesh",
        prepare_s + full_s
    );
    println!(
        "    queries/s        coarse-to-fine {c2f_rate:.0}, plain dense {rate:.0} (ratio {:.2})",
        c2f_rate / rate
    );
    println!(
        "    dense {res}^3      {dense_s:.1} s estimated from the dense rate: coarse-to-fine is {:.1}x faster",
        dense_s / (prepare_s + full_s)
    );

    let paper = TrainConfig::from_yaml_file(&a.paper)?;
    let big = ShapeModel::untrained(paper, 1);
    let big_set = big.generate(1, 0).remove(0);
    let t = Instant::now();
    let big_shape = big.prepare(&big_set)?;
    let values = big.occupancy(&big_shape, &queries);
    let big_s = t.elapsed().as_secs_f64();
    assert_eq!(values.len(), queries.len());
    let big_rate = dense_rate(&big, &big_shape, a.dense_sample / 4);
    println!(
        "  paper preset, untrained ({} parameters), on the same {} queries",
        burn::module::Module::num_params(big.network()),
        queries.len()
    );
    println!(
        "    seconds          {big_s:.2} per mesh (without labels); {:.0} queries/s, plain dense {big_rate:.0}",
        queries.len() as f64 / big_s
    );

    Ok(())
}
