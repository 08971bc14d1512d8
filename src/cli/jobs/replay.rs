//! `spaghetti replay`: a job run again, its artifacts compared byte for byte.

use super::{RunArgs, StoreArgs, print_json, runner, with_store};
use anyhow::{Result, bail};
use clap::Args;
use spaghetti::jobs::{JobId, lineage};

/// `spaghetti replay`.
#[derive(Args)]
pub struct ReplayCommand {
    /// The job to re-run.
    id: JobId,
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
}

/// Re-runs a job and reports whether every artifact is byte-identical.
pub fn replay(a: ReplayCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let runner = runner(store, &a.run)?;
        let report = lineage::replay(&runner, a.id).await?;
        if a.store.json {
            print_json(&report)?;
        } else {
            println!(
                "replay of job {} as job {}: {}",
                report.original,
                report.replay,
                report.state.as_str()
            );
            for c in &report.artifacts {
                let verdict = if c.identical() {
                    "identical"
                } else {
                    "DIFFERENT"
                };
                println!("  {:<10} {}", verdict, c.name);
            }
            for p in &report.changed_inputs {
                println!("  input changed since the original ran: {p}");
            }
        }
        if !report.identical() {
            bail!("job {} was not reproduced byte for byte", a.id);
        }
        if !a.store.json {
            println!(
                "all {} artifacts are byte-identical",
                report.artifacts.len()
            );
        }
        Ok(())
    })
}
