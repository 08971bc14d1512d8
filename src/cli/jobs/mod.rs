//! The job commands: recipes as jobs in the store under `--data`. One file per family; this
//! one holds what they share (store, run and recipe arguments, the runtime and store helper,
//! printing).

mod inspect;
mod pipeline;
mod prune;
mod replay;
mod run;
mod serve;
mod worker;

pub use inspect::{
    EventsCommand, HistoryCommand, JobAction, JobCommand, JobsCommand, events, history, job, jobs,
};
pub use pipeline::{PipelineCommand, pipeline};
pub use prune::{PruneCommand, prune};
pub use replay::{ReplayCommand, replay};
pub use run::{
    DemoCommand, ExamplesCommand, RunCommand, SubmitCommand, demo, examples, run, submit,
};
pub use serve::{ServeCommand, serve};
pub use worker::{WorkerCommand, worker};

use crate::cli::device::DeviceArgs;
use crate::cli::limits::BudgetArgs;
use anyhow::{Context, Result};
use clap::Args;
use serde_json::{Value, json};
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::edit::{ModelWorker, ShapeModel};
use spaghetti::jobs::lineage::{self, Lineage};
use spaghetti::jobs::submit::parse_param;
use spaghetti::jobs::{
    Job, JobId, JobRequest, JobState, JobStore, Runner, RunnerConfig, Store, StoreUrl,
};
use spaghetti::limits::Budget;
use spaghetti::recipe::{Limits, Recipe};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Where the store lives and how results are printed (shared by the job commands).
#[derive(Args, Clone)]
pub struct StoreArgs {
    /// Data folder: the artifact root (default job output folders, archives, replays) and,
    /// unless `--store` names another, the SQLite file `spaghetti.db`. Every process sharing a
    /// store must see it at the same path.
    #[arg(long, env = "SPAGHETTI_DATA", default_value = "spaghetti-data")]
    pub data: PathBuf,
    /// Job store: `sqlite://FILE` or `postgres://USER[:PASSWORD]@HOST[:PORT]/DATABASE`
    /// (default: `sqlite://DATA/spaghetti.db`).
    #[arg(long, env = "SPAGHETTI_STORE", value_name = "URL")]
    pub store: Option<StoreUrl>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// How jobs run here (for commands that run recipes).
#[derive(Args, Clone)]
pub struct RunArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: ModelSource,
    /// Wall-clock limit per job, in seconds.
    #[arg(long, default_value_t = 3600, value_parser = clap::value_parser!(u64).range(1..))]
    pub time_limit: u64,
    /// Lease length in seconds (a crashed worker's job is taken over after this).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..))]
    pub lease: u64,
    #[command(flatten)]
    pub budget: BudgetArgs,
    /// Most bytes of log messages per job attempt.
    #[arg(long, default_value_t = Budget::default().max_log_bytes)]
    pub max_log_bytes: u64,
    /// Most events (logs, progress reports, operations, artifacts) per job attempt.
    #[arg(long, default_value_t = Budget::default().max_events)]
    pub max_events: u64,
    #[command(flatten)]
    pub device: DeviceArgs,
}

impl RunArgs {
    fn config(&self) -> RunnerConfig {
        let lease = Duration::from_secs(self.lease);
        RunnerConfig {
            lease,
            heartbeat: (lease / 3).max(Duration::from_millis(200)),
            limits: Limits {
                wall_clock: Duration::from_secs(self.time_limit),
                budget: Budget {
                    max_log_bytes: self.max_log_bytes,
                    max_events: self.max_events,
                    ..self.budget.budget()
                },
                ..Limits::default()
            },
            ..RunnerConfig::default()
        }
    }
}

/// A recipe and its parameters.
#[derive(Args, Clone)]
pub struct RecipeArgs {
    /// Recipe file (`.rhai`).
    pub recipe: PathBuf,
    /// Named parameter `KEY=VALUE` (numbers, true/false, JSON arrays and maps, else text).
    #[arg(long = "param", short = 'p', value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// Folder the recipe may read (repeatable; default: the current folder).
    #[arg(long = "input-root", value_name = "DIR")]
    pub input_roots: Vec<PathBuf>,
    /// Output folder (default: DATA/jobs/ID).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Higher runs first.
    #[arg(long, default_value_t = 0)]
    pub priority: i64,
}

fn params(list: &[String]) -> Result<serde_json::Map<String, Value>> {
    list.iter()
        .map(|p| parse_param(p).map_err(anyhow::Error::msg))
        .collect()
}

impl RecipeArgs {
    fn request(&self, model: &str) -> Result<JobRequest> {
        let recipe = Recipe::read(&self.recipe)
            .with_context(|| format!("reading {}", self.recipe.display()))?;
        let roots = if self.input_roots.is_empty() {
            vec![std::env::current_dir()?]
        } else {
            self.input_roots.clone()
        };
        let mut r = JobRequest::new(recipe, model, roots);
        r.params = params(&self.params)?;
        r.output_dir = self.out.as_ref().map(std::path::absolute).transpose()?;
        r.priority = self.priority;
        Ok(r)
    }
}

impl StoreArgs {
    /// The store's URL: `--store`, or the SQLite file in `--data`.
    fn url(&self) -> StoreUrl {
        self.store
            .clone()
            .unwrap_or_else(|| StoreUrl::in_data_dir(&self.data))
    }
}

/// Runs `work` on a fresh runtime with the store `args` names open: how every job command
/// starts.
fn with_store<T>(args: &StoreArgs, work: impl AsyncFnOnce(Store) -> Result<T>) -> Result<T> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let url = args.url();
    runtime.block_on(async {
        let store = Store::open(&url, &args.data)
            .await
            .with_context(|| format!("opening the job store {url}"))?;
        work(store).await
    })
}

fn runner(store: Store, r: &RunArgs) -> Result<Arc<Runner<Store>>> {
    let device = r.device.device()?;
    let model = ShapeModel::load(&r.model)?.with_device(device);
    Ok(Arc::new(Runner::new(
        store,
        ModelWorker::start(model),
        r.config(),
    )))
}

fn print_json(v: &impl serde::Serialize) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

fn error_text(job: &Job) -> String {
    match &job.error {
        Some(Value::Object(e)) => match (&e.get("recipe"), e.get("line"), e.get("column")) {
            (Some(Value::String(r)), Some(Value::Number(l)), Some(Value::Number(c))) => format!(
                "{r}:{l}:{c}: {}",
                e.get("message").and_then(Value::as_str).unwrap_or("")
            ),
            _ => e
                .get("message")
                .and_then(Value::as_str)
                .map_or_else(|| Value::Object(e.clone()).to_string(), String::from),
        },
        Some(v) => v.to_string(),
        None => String::new(),
    }
}

fn summary(job: &Job) -> String {
    let mut s = format!(
        "job {:<5} {:<10} {:<22} attempt {}/{}",
        job.id,
        job.state.as_str(),
        job.recipe_name,
        job.attempts,
        job.max_attempts
    );
    if let (Some(a), Some(b)) = (job.started_ms, job.finished_ms) {
        s.push_str(&format!("  {:.1} s", (b - a) as f64 / 1e3));
    }
    if job.state == JobState::Failed {
        s.push_str(&format!("  {}", error_text(job)));
    }
    s
}

/// Prints log and progress events of a job as they arrive, until `done` is set.
async fn tail(store: Store, id: JobId, done: Arc<std::sync::atomic::AtomicBool>) {
    let mut after = 0;
    loop {
        let finished = done.load(std::sync::atomic::Ordering::SeqCst);
        if let Ok(events) = store.events(id, after).await {
            for e in events {
                after = e.id;
                match e.kind.as_str() {
                    "log" => eprintln!("  log: {}", e.data["message"].as_str().unwrap_or("")),
                    "progress" => eprintln!(
                        "  {:>3.0}% {}",
                        100.0 * e.data["fraction"].as_f64().unwrap_or(0.0),
                        e.data["message"].as_str().unwrap_or("")
                    ),
                    "operation" => eprintln!(
                        "  {} ({:.0} ms)",
                        e.data["name"].as_str().unwrap_or("?"),
                        e.data["millis"].as_f64().unwrap_or(0.0)
                    ),
                    _ => {}
                }
            }
        }
        if finished {
            return;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
}

/// Runs job `id` here (or waits for the worker that holds it) while printing its events.
async fn run_here(runner: &Runner<Store>, id: JobId, quiet: bool) -> Result<Job> {
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let printer = (!quiet).then(|| tokio::spawn(tail(runner.store().clone(), id, done.clone())));
    let job = loop {
        runner.run_one(id).await?;
        let job = runner
            .store()
            .get(id)
            .await?
            .with_context(|| format!("job {id} vanished"))?;
        if job.state.is_terminal() {
            break job;
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    if let Some(p) = printer {
        p.await?;
    }
    Ok(job)
}

async fn print_outcome(store: &Store, job: &Job, json_out: bool) -> Result<()> {
    let artifacts = store.artifacts(job.id).await?;
    if json_out {
        return print_json(&json!({ "job": job, "artifacts": artifacts }));
    }
    println!("{}", summary(job));
    for a in &artifacts {
        println!("  {} ({} bytes)", a.path.display(), a.bytes);
    }
    Ok(())
}

fn print_lineage(l: &Lineage, json_out: bool) -> Result<()> {
    if json_out {
        return print_json(l);
    }
    print!("{}", lineage::render(l));
    Ok(())
}
