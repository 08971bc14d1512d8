//! `spaghetti pipeline run | submit`: a YAML pipeline's jobs, run here or left to the daemon
//! and workers.

use super::{RunArgs, StoreArgs, params, print_json, runner, summary, with_store};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use serde_json::json;
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::jobs::{JobState, JobStore, pipeline};
use std::path::PathBuf;
use std::time::Instant;

/// `spaghetti pipeline`.
#[derive(Subcommand)]
pub enum PipelineCommand {
    /// Enqueue one job per input and run them here, skipping inputs that already succeeded.
    Run(PipelineRunArgs),
    /// Enqueue one job per input for the daemon and workers on the store, and return: the run
    /// goes on without this terminal (`spaghetti jobs --pipeline FILE` follows it).
    Submit(PipelineSubmitArgs),
}

/// What both pipeline commands take.
#[derive(Args)]
pub struct PipelineArgs {
    /// Pipeline file (YAML).
    file: PathBuf,
    #[command(flatten)]
    store: StoreArgs,
    /// Override or add a parameter for every job.
    #[arg(long = "param", short = 'p', value_name = "KEY=VALUE")]
    params: Vec<String>,
    /// Override the output folder.
    #[arg(long)]
    output: Option<PathBuf>,
}

impl PipelineArgs {
    fn load(&self) -> Result<pipeline::LoadedPipeline> {
        let mut loaded = pipeline::load(&self.file)?;
        loaded.pipeline.parameters.extend(params(&self.params)?);
        if let Some(o) = &self.output {
            loaded.pipeline.output = std::path::absolute(o)?;
        }
        Ok(loaded)
    }
}

/// `spaghetti pipeline run`.
#[derive(Args)]
pub struct PipelineRunArgs {
    #[command(flatten)]
    pipeline: PipelineArgs,
    #[command(flatten)]
    run: RunArgs,
}

/// `spaghetti pipeline submit`.
#[derive(Args)]
pub struct PipelineSubmitArgs {
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Model the jobs need: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
}

/// Runs a pipeline command.
pub fn pipeline(c: PipelineCommand) -> Result<()> {
    match c {
        PipelineCommand::Run(a) => run(a),
        PipelineCommand::Submit(a) => submit(a),
    }
}

/// Enqueues a pipeline's jobs and prints them.
fn submit(a: PipelineSubmitArgs) -> Result<()> {
    let loaded = a.pipeline.load()?;
    let model = a.model.id()?;
    with_store(&a.pipeline.store, async |store| {
        let items = loaded.enqueue(&store, &model).await?;
        if a.pipeline.store.json {
            return print_json(&json!({ "items": items }));
        }
        for i in &items {
            let job = store.get(i.job).await?.context("job vanished")?;
            let note = if i.skipped {
                "  (skipped: succeeded before)"
            } else {
                ""
            };
            println!("{}  {}{note}", summary(&job), i.input);
        }
        let queued = items.iter().filter(|i| !i.skipped).count();
        eprintln!(
            "{}: {} inputs, {queued} jobs for the daemon and workers on {}",
            a.pipeline.file.display(),
            items.len(),
            a.pipeline.store.url()
        );
        Ok(())
    })
}

/// Runs a pipeline here.
fn run(a: PipelineRunArgs) -> Result<()> {
    let loaded = a.pipeline.load()?;
    with_store(&a.pipeline.store, async |store| {
        let runner = runner(store, &a.run)?;
        let items = loaded
            .enqueue(runner.store(), runner.worker().model().id())
            .await?;
        let skipped = items.iter().filter(|i| i.skipped).count();
        eprintln!(
            "{}: {} inputs, {} already succeeded, running {} ({} at a time)",
            a.pipeline.file.display(),
            items.len(),
            skipped,
            items.len() - skipped,
            loaded.pipeline.concurrency
        );
        let start = Instant::now();
        let bar = indicatif::ProgressBar::new(items.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} jobs {elapsed}")
                .expect("valid template"),
        );
        bar.set_position(skipped as u64);
        let results = pipeline::run_items(
            runner.clone(),
            &items,
            loaded.pipeline.concurrency,
            |done, total, id, state| {
                let line = format!(
                    "[{done}/{total}] job {id} {} ({:.1} s)",
                    state.as_str(),
                    start.elapsed().as_secs_f64()
                );
                // A hidden bar (stderr is not a terminal) prints nothing; log the line instead.
                if bar.is_hidden() {
                    eprintln!("{line}");
                } else {
                    bar.println(line);
                }
                bar.set_position(done as u64);
            },
        )
        .await?;
        bar.finish_and_clear();
        let failed = results
            .iter()
            .filter(|(_, s)| *s != JobState::Succeeded)
            .count();
        if a.pipeline.store.json {
            print_json(&json!({ "items": items, "failed": failed }))?;
        } else {
            for i in &items {
                let job = runner.store().get(i.job).await?.context("job vanished")?;
                let note = if i.skipped {
                    "  (skipped: succeeded before)"
                } else {
                    ""
                };
                println!("{}{note}", summary(&job));
            }
        }
        if failed > 0 {
            bail!("{failed} of {} jobs did not succeed", items.len());
        }
        Ok(())
    })
}
