//! `spaghetti run | submit | demo`: recipes into the store, run here or left for the daemon.

use super::{
    RecipeArgs, RunArgs, StoreArgs, params, print_json, print_lineage, print_outcome, run_here,
    runner, summary, with_store,
};
use anyhow::{Context, Result, bail};
use clap::Args;
use spaghetti::bundled::{self, DEFAULT_MODEL};
use spaghetti::checkpoint::ModelSource;
use spaghetti::jobs::{JobRequest, JobState, JobStore, lineage, prepare_job};
use spaghetti::recipe::Recipe;
use std::path::{Path, PathBuf};

/// `spaghetti run`.
#[derive(Args)]
pub struct RunCommand {
    #[command(flatten)]
    recipe: RecipeArgs,
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
}

/// Submits a recipe and runs it here, through the store (no daemon needed).
pub fn run(a: RunCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let runner = runner(store.clone(), &a.run)?;
        let request = a.recipe.request(runner.worker().model().id())?;
        let job = store.submit(&prepare_job(request)?).await?.job;
        let job = run_here(&runner, job.id, a.store.json).await?;
        print_outcome(&store, &job, a.store.json).await?;
        if job.state != JobState::Succeeded {
            bail!("job {} {}", job.id, job.state.as_str());
        }
        Ok(())
    })
}

/// `spaghetti submit`.
#[derive(Args)]
pub struct SubmitCommand {
    #[command(flatten)]
    recipe: RecipeArgs,
    #[command(flatten)]
    store: StoreArgs,
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// One job per key: submitting the same key again returns the first job.
    #[arg(long)]
    idempotency_key: Option<String>,
    /// Most attempts (1 to 10).
    #[arg(long, default_value_t = 3,
          value_parser = clap::value_parser!(i64).range(1..=spaghetti::jobs::MAX_ATTEMPTS))]
    max_attempts: i64,
}

/// Enqueues a recipe for a daemon (`spaghetti serve`) to run.
pub fn submit(a: SubmitCommand) -> Result<()> {
    with_store(&a.store, async |store| {
        let mut request = a.recipe.request(&a.model.id()?)?;
        request.idempotency_key = a.idempotency_key;
        request.max_attempts = a.max_attempts;
        let s = store.submit(&prepare_job(request)?).await?;
        if a.store.json {
            return print_json(&s);
        }
        let verb = if s.created { "queued" } else { "exists:" };
        println!("{verb} {}", summary(&s.job));
        Ok(())
    })
}

/// `spaghetti demo`.
#[derive(Args)]
pub struct DemoCommand {
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
    /// Override a parameter of `scripts/demo.rhai`.
    #[arg(long = "param", short = 'p', value_name = "KEY=VALUE")]
    params: Vec<String>,
}

/// The main job: `scripts/demo.rhai` through the job system on the bundled model, reading the
/// example chairs the binary carries (written to `DATA/examples`), then the outputs and the
/// lineage of the mixed chair.
pub fn demo(a: DemoCommand) -> Result<()> {
    let recipe = Recipe {
        name: "demo.rhai".into(),
        text: bundled::script("demo.rhai")
            .context("demo.rhai is bundled")?
            .into(),
    };
    with_store(&a.store, async |store| {
        let examples = std::path::absolute(a.store.data.join("examples"))?;
        write_examples(&examples)?;
        let runner = runner(store.clone(), &a.run)?;
        let mut request = JobRequest::new(recipe, runner.worker().model().id(), vec![examples]);
        request.params = params(&a.params)?;
        let job = store.submit(&prepare_job(request)?).await?.job;
        println!("job {} queued in {}", job.id, a.store.url());
        let job = run_here(&runner, job.id, a.store.json).await?;
        print_outcome(&store, &job, a.store.json).await?;
        if job.state != JobState::Succeeded {
            bail!("the demo job {} {}", job.id, job.state.as_str());
        }
        let artifacts = store.artifacts(job.id).await?;
        let mixed = artifacts
            .iter()
            .find(|x| x.name == "mixed_tall.glb")
            .context("the demo wrote no mixed_tall.glb")?;
        if !a.store.json {
            println!("\nlineage of {}:", mixed.path.display());
        }
        print_lineage(
            &lineage::lineage_of(&store, &mixed.sha256).await?,
            a.store.json,
        )
    })
}

/// Writes the example inputs to `dir` (keeping files already there), saying which of them
/// differ from the bundled copies.
fn write_examples(dir: &Path) -> Result<()> {
    let report = bundled::write_files(bundled::EXAMPLES, dir, None)
        .with_context(|| format!("writing the examples to {}", dir.display()))?;
    for kept in &report.kept {
        eprintln!("kept {} (it differs from the bundled copy)", kept.display());
    }
    Ok(())
}

/// `spaghetti examples`.
#[derive(Args)]
pub struct ExamplesCommand {
    /// Folder to write them to.
    #[arg(long, default_value = "spaghetti-examples")]
    out: PathBuf,
}

/// Writes the example recipes (`scripts/`) and inputs (`chairs/`, `parts/`) that the binary
/// carries, so `spaghetti run scripts/invert.rhai` works from that folder.
pub fn examples(a: ExamplesCommand) -> Result<()> {
    let scripts = bundled::write_files(bundled::SCRIPTS, &a.out, Some("scripts"))
        .with_context(|| format!("writing the example recipes to {}", a.out.display()))?;
    write_examples(&a.out)?;
    let recipes: Vec<&str> = bundled::SCRIPTS.iter().map(|s| s.name()).collect();
    println!(
        "{}: recipes in scripts/ ({}), inputs in chairs/ and parts/",
        a.out.display(),
        recipes.join(", ")
    );
    for kept in &scripts.kept {
        eprintln!("kept {} (it differs from the bundled copy)", kept.display());
    }
    Ok(())
}
