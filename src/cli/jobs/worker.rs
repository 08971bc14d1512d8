//! `spaghetti worker`: a job runner without the HTTP API, for more hosts (or processes) on
//! one shared store.

use super::serve::{RunnerArgs, run_until_signal};
use super::{RunArgs, StoreArgs, runner, with_store};
use anyhow::Result;
use clap::Args;
use spaghetti::jobs::JobStore;
use tokio::sync::watch;

/// `spaghetti worker`.
#[derive(Args)]
pub struct WorkerCommand {
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    runner: RunnerArgs,
}

/// Claims and runs jobs for its model until SIGTERM or SIGINT.
pub fn worker(a: WorkerCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let runner = runner(store, &a.run)?;
        let (_, due) = runner.store().state_counts().await?;
        println!(
            "worker {} running jobs for model {} ({due} due now)",
            runner.owner(),
            runner.worker().model().id()
        );
        run_until_signal(runner, &a.runner, watch::channel(false).0).await
    })
}
