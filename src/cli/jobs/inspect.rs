//! `spaghetti jobs | job | cancel | retry | events | history`: what the store knows.

use super::{StoreArgs, print_json, print_lineage, print_outcome, summary, with_store};
use anyhow::{Context, Result};
use clap::Args;
use serde_json::{Value, json};
use spaghetti::jobs::{JobFilter, JobId, JobState, JobStore, lineage};
use std::time::Duration;

/// `spaghetti jobs`.
#[derive(Args)]
pub struct JobsCommand {
    #[command(flatten)]
    store: StoreArgs,
    /// Only jobs in this state.
    #[arg(long, value_enum)]
    state: Option<JobState>,
    /// Only jobs of this pipeline file.
    #[arg(long)]
    pipeline: Option<String>,
    /// Only this recipe name.
    #[arg(long)]
    recipe: Option<String>,
    /// At most this many, newest first.
    #[arg(long, default_value_t = 50)]
    limit: i64,
}

/// Lists jobs.
pub fn jobs(a: JobsCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let filter = JobFilter {
            state: a.state,
            pipeline: a.pipeline,
            recipe: a.recipe,
            limit: Some(a.limit),
            ..JobFilter::default()
        };
        let jobs = store.list(&filter).await?;
        if a.store.json {
            return print_json(&jobs);
        }
        for j in &jobs {
            println!("{}", summary(j));
        }
        Ok(())
    })
}

/// A command on one job.
#[derive(Args)]
pub struct JobCommand {
    /// Job id.
    id: JobId,
    #[command(flatten)]
    store: StoreArgs,
}

/// What to do with one job.
#[derive(Clone, Copy)]
pub enum JobAction {
    /// Show it.
    Show,
    /// Cancel it.
    Cancel,
    /// Retry it.
    Retry,
}

/// `spaghetti job | cancel | retry`.
pub fn job(a: JobCommand, action: JobAction) -> Result<()> {
    with_store(&a.store, async |store| {
        let job = match action {
            JobAction::Show => store
                .get(a.id)
                .await?
                .with_context(|| format!("no job {}", a.id))?,
            JobAction::Cancel => store.cancel(a.id).await?,
            JobAction::Retry => store.retry(a.id).await?,
        };
        if !matches!(action, JobAction::Show) {
            if a.store.json {
                return print_json(&job);
            }
            println!("{}", summary(&job));
            return Ok(());
        }
        print_outcome(&store, &job, a.store.json).await?;
        if !a.store.json {
            println!("  params  {}", Value::Object(job.params.clone()));
            println!("  model   {}", job.model_id);
            println!("  output  {}", job.output_dir.display());
        }
        Ok(())
    })
}

/// `spaghetti events`.
#[derive(Args)]
pub struct EventsCommand {
    /// Job id.
    id: JobId,
    #[command(flatten)]
    store: StoreArgs,
    /// Keep printing new events until the job ends.
    #[arg(long)]
    follow: bool,
}

/// Prints a job's event log.
pub fn events(a: EventsCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        store
            .get(a.id)
            .await?
            .with_context(|| format!("no job {}", a.id))?;
        let mut after = 0;
        loop {
            for e in store.events(a.id, after).await? {
                after = e.id;
                if a.store.json {
                    println!("{}", json!(e));
                } else {
                    println!("{:>6} fence {} {:<10} {}", e.id, e.fence, e.kind, e.data);
                }
            }
            let job = store.get(a.id).await?.context("job vanished")?;
            if !a.follow || (job.state.is_terminal() && store.events(a.id, after).await?.is_empty())
            {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    })
}

/// `spaghetti history`.
#[derive(Args)]
pub struct HistoryCommand {
    /// An artifact (name, path or SHA-256), a saved shape name, or a job id.
    key: String,
    #[command(flatten)]
    store: StoreArgs,
}

/// Prints the lineage tree of an artifact, shape or job.
pub fn history(a: HistoryCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let key = match std::path::absolute(&a.key) {
            Ok(p) if p.exists() => p.to_string_lossy().into_owned(),
            _ => a.key.clone(),
        };
        print_lineage(&lineage::lineage_of(&store, &key).await?, a.store.json)
    })
}
