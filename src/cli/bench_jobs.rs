//! `spaghetti bench jobs`: what the job system costs. The same mesh exports run directly on
//! the model, then as jobs one at a time through the SQLite store, then as concurrent jobs
//! sharing the model worker; and trivial recipes measure the store and engine alone.

use anyhow::{Result, bail};
use clap::Args;
use serde_json::json;
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::edit::{Coloring, ModelWorker, ShapeModel};
use spaghetti::geometry::RefineOptions;
use spaghetti::jobs::{
    JobRequest, JobState, JobStore, Runner, RunnerConfig, SqliteStore, prepare_job,
};
use spaghetti::mesh_io::{MeshFormat, encode_mesh, write_atomically};
use spaghetti::recipe::Recipe;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct JobsArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Training shapes exported (one job each).
    #[arg(long, default_value_t = 8)]
    shapes: usize,
    /// Cells per axis of each mesh.
    #[arg(long, default_value_t = 128)]
    resolution: u32,
    /// Jobs at once in the concurrent run.
    #[arg(long, default_value_t = 4)]
    concurrency: usize,
    /// Trivial jobs (store and engine overhead alone).
    #[arg(long, default_value_t = 200)]
    trivial: usize,
}

const EXPORT: &str = "let s = training_shape(param(\"i\"));\n\
    export_mesh(s, \"m\", #{ resolution: param(\"resolution\"), preview: false, part_set: false });";

fn request(
    runner: &Runner<SqliteStore>,
    text: &str,
    params: serde_json::Value,
) -> Result<JobRequest> {
    let recipe = Recipe {
        name: "bench.rhai".into(),
        text: text.into(),
    };
    let mut r = JobRequest::new(recipe, runner.worker().model().id(), vec![]);
    r.params = params.as_object().cloned().unwrap_or_default();
    Ok(r)
}

async fn submit_all(
    runner: &Runner<SqliteStore>,
    text: &str,
    params: &[serde_json::Value],
) -> Result<Vec<i64>> {
    let mut ids = Vec::new();
    for p in params {
        let job = prepare_job(request(runner, text, p.clone())?)?;
        ids.push(runner.store().submit(&job).await?.job.id);
    }
    Ok(ids)
}

/// Runs the benchmark and prints seconds and ratios.
pub fn run(a: JobsArgs) -> Result<()> {
    let dir = tempfile_dir()?;
    let model = ShapeModel::load(&a.model)?;
    let options = RefineOptions {
        resolution: a.resolution,
        ..RefineOptions::default()
    };
    // Warm-up (page faults, caches), then direct: the same work with no store, no recipe, no
    // worker queue.
    let warm = model.training_shape(0)?;
    model.mesh(&model.prepare(&warm)?, &options, Coloring::Parts)?;
    let start = Instant::now();
    for i in 0..a.shapes {
        let set = model.training_shape(i)?;
        let (mesh, _) = model.mesh(&model.prepare(&set)?, &options, Coloring::Parts)?;
        let bytes = encode_mesh(MeshFormat::Glb, &mesh)?;
        write_atomically(&dir.join(format!("direct_{i}.glb")), &bytes)?;
    }
    let direct = start.elapsed().as_secs_f64();

    let worker = ModelWorker::start(model);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let store = SqliteStore::open(&dir.join("data")).await?;
        let runner = Arc::new(Runner::new(store, worker, RunnerConfig::default()));
        let params: Vec<_> = (0..a.shapes)
            .map(|i| json!({ "i": i, "resolution": a.resolution }))
            .collect();

        let ids = submit_all(&runner, EXPORT, &params).await?;
        let start = Instant::now();
        for &id in &ids {
            if runner.run_one(id).await? != Some(JobState::Succeeded) {
                bail!("benchmark job {id} did not succeed");
            }
        }
        let sequential = start.elapsed().as_secs_f64();

        let ids = submit_all(&runner, EXPORT, &params).await?;
        let before = runner.worker().stats().snapshot();
        let start = Instant::now();
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let serving = tokio::spawn(runner.clone().serve(a.concurrency, stopped, Duration::ZERO));
        loop {
            let mut done = 0;
            for &id in &ids {
                if runner.store().get(id).await?.is_some_and(|j| j.state.is_terminal()) {
                    done += 1;
                }
            }
            if done == ids.len() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let concurrent = start.elapsed().as_secs_f64();
        let _ = stop.send(true);
        serving.await?;
        let after = runner.worker().stats().snapshot();

        let trivial: Vec<_> = (0..a.trivial).map(|i| json!({ "i": i })).collect();
        let start = Instant::now();
        let ids = submit_all(&runner, "log(`job ${param(\"i\")}`);", &trivial).await?;
        let submitted = start.elapsed().as_secs_f64();
        let start = Instant::now();
        for &id in &ids {
            runner.run_one(id).await?;
        }
        let ran = start.elapsed().as_secs_f64();

        let n = a.shapes as f64;
        println!("{} meshes at {}^3 (bundled model unless --model):", a.shapes, a.resolution);
        println!("  direct (model only)          {direct:>7.2} s  {:>6.1} ms/mesh", 1e3 * direct / n);
        println!(
            "  jobs, one at a time          {sequential:>7.2} s  {:>6.1} ms/job; ratio direct/jobs {:.2}x (overhead {:.1} ms/job)",
            1e3 * sequential / n,
            direct / sequential,
            1e3 * (sequential - direct) / n
        );
        let (requests, batches) = (after.0 - before.0, after.1 - before.1);
        println!(
            "  jobs, {} at a time            {concurrent:>7.2} s  {:>6.1} ms/job; ratio sequential/concurrent {:.2}x; \
             worker: {requests} requests in {batches} batches ({:.2} per batch)",
            a.concurrency,
            1e3 * concurrent / n,
            sequential / concurrent,
            requests as f64 / batches.max(1) as f64
        );
        println!(
            "{} trivial jobs: submit {:.2} ms/job, run {:.2} ms/job (claim, recipe, events, finish)",
            a.trivial,
            1e3 * submitted / a.trivial as f64,
            1e3 * ran / a.trivial as f64
        );
        Ok(())
    })?;
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("spaghetti-bench-jobs-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
