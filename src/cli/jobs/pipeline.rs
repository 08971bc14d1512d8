//! `spaghetti pipeline run`: a YAML pipeline's jobs, run here.

use super::{RunArgs, StoreArgs, params, print_json, runner, summary, with_store};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use serde_json::json;
use spaghetti::jobs::{JobState, JobStore, pipeline};
use std::path::PathBuf;
use std::time::Instant;

/// `spaghetti pipeline`.
#[derive(Subcommand)]
pub enum PipelineCommand {
    /// Enqueue one job per input and run them, skipping inputs that already succeeded.
    Run(PipelineRunArgs),
}

/// `spaghetti pipeline run`.
#[derive(Args)]
pub struct PipelineRunArgs {
    /// Pipeline file (YAML).
    file: PathBuf,
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
    /// Override or add a parameter for every job.
    #[arg(long = "param", short = 'p', value_name = "KEY=VALUE")]
    params: Vec<String>,
    /// Override the output folder.
    #[arg(long)]
    output: Option<PathBuf>,
}

/// Runs a pipeline here.
pub fn pipeline(c: PipelineCommand) -> Result<()> {
    let PipelineCommand::Run(a) = c;
    let mut loaded = pipeline::load(&a.file)?;
    loaded.pipeline.parameters.extend(params(&a.params)?);
    if let Some(o) = &a.output {
        loaded.pipeline.output = std::path::absolute(o)?;
    }
    with_store(&a.store.data, async |store| {
        let runner = runner(store, &a.run)?;
        let items = loaded
            .enqueue(runner.store(), runner.worker().model().id())
            .await?;
        let skipped = items.iter().filter(|i| i.skipped).count();
        eprintln!(
            "{}: {} inputs, {} already succeeded, running {} ({} at a time)",
            a.file.display(),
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
        if a.store.json {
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
