//! `spaghetti run | submit | jobs | job | cancel | retry | events | history | replay | serve |
//! pipeline run | demo`: recipes as jobs in the store under `--data`.

use crate::cli::limits::BudgetArgs;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use serde_json::{Value, json};
use spaghetti::edit::{BUNDLED_MODEL, ModelWorker, ShapeModel, model_id};
use spaghetti::jobs::lineage::{self, Lineage};
use spaghetti::jobs::prune::PruneRule;
use spaghetti::jobs::submit::parse_param;
use spaghetti::jobs::{
    Job, JobFilter, JobId, JobRequest, JobState, JobStore, Runner, RunnerConfig, SqliteStore,
    pipeline, prepare_job,
};
use spaghetti::limits::Budget;
use spaghetti::recipe::{Limits, Recipe};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Where the store lives and how results are printed (shared by the job commands).
#[derive(Args, Clone)]
pub struct StoreArgs {
    /// Data folder: the SQLite file `spaghetti.db` and the default job output folders.
    #[arg(long, env = "SPAGHETTI_DATA", default_value = "spaghetti-data")]
    pub data: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// How jobs run here (for commands that run recipes).
#[derive(Args, Clone)]
pub struct RunArgs {
    /// Checkpoint folder of the model.
    #[arg(long, default_value = BUNDLED_MODEL)]
    pub model: PathBuf,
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

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?)
}

async fn open(data: &Path) -> Result<SqliteStore> {
    SqliteStore::open(data)
        .await
        .with_context(|| format!("opening the job store in {}", data.display()))
}

fn runner(store: SqliteStore, r: &RunArgs) -> Result<Arc<Runner<SqliteStore>>> {
    let model = ShapeModel::load(&r.model)?;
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
async fn tail(store: SqliteStore, id: JobId, done: Arc<std::sync::atomic::AtomicBool>) {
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
async fn run_here(runner: &Runner<SqliteStore>, id: JobId, quiet: bool) -> Result<Job> {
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

async fn print_outcome(store: &SqliteStore, job: &Job, json_out: bool) -> Result<()> {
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
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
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
    /// Checkpoint folder of the model the job needs.
    #[arg(long, default_value = BUNDLED_MODEL)]
    model: PathBuf,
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
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
        let mut request = a.recipe.request(&model_id(&a.model)?)?;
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
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
        let filter = JobFilter {
            state: a.state,
            pipeline: a.pipeline,
            recipe: a.recipe,
            limit: Some(a.limit),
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
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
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
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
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

fn print_lineage(l: &Lineage, json_out: bool) -> Result<()> {
    if json_out {
        return print_json(l);
    }
    print!("{}", lineage::render(l));
    Ok(())
}

/// Prints the lineage tree of an artifact, shape or job.
pub fn history(a: HistoryCommand) -> Result<()> {
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
        let key = match std::path::absolute(&a.key) {
            Ok(p) if p.exists() => p.to_string_lossy().into_owned(),
            _ => a.key.clone(),
        };
        print_lineage(&lineage::lineage_of(&store, &key).await?, a.store.json)
    })
}

/// `spaghetti prune`.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("rule").required(true).multiple(true).args(["before", "keep"])))]
pub struct PruneCommand {
    /// Remove finished jobs that finished before this UTC time: `YYYY-MM-DD` or
    /// `YYYY-MM-DDTHH:MM[:SS]`.
    #[arg(long, value_parser = parse_utc_ms)]
    before: Option<i64>,
    /// Keep the newest N finished jobs.
    #[arg(long)]
    keep: Option<u64>,
    /// Count what would go, remove nothing.
    #[arg(long)]
    dry_run: bool,
    #[command(flatten)]
    store: StoreArgs,
}

/// Milliseconds since the Unix epoch of a UTC date (`YYYY-MM-DD`) or time
/// (`YYYY-MM-DDTHH:MM[:SS]`, optionally ending in `Z`).
fn parse_utc_ms(s: &str) -> Result<i64, String> {
    let bad = || format!("'{s}': expected YYYY-MM-DD or YYYY-MM-DDTHH:MM[:SS] (UTC)");
    let (date, time) = s
        .trim_end_matches('Z')
        .split_once('T')
        .unwrap_or((s, "00:00"));
    let d: Vec<i64> = date
        .split('-')
        .map(|x| x.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let t: Vec<i64> = time
        .split(':')
        .map(|x| x.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let ([y, m, day], [hh, mm, ss]) = (
        <[i64; 3]>::try_from(d).map_err(|_| bad())?,
        match t.as_slice() {
            [hh, mm] => [*hh, *mm, 0],
            [hh, mm, ss] => [*hh, *mm, *ss],
            _ => return Err(bad()),
        },
    );
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) || hh > 23 || mm > 59 || ss > 60 {
        return Err(bad());
    }
    // Days from the civil date (Howard Hinnant's algorithm).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * ((m + 9) % 12) + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Ok(((days * 24 + hh) * 60 + mm) * 60_000 + ss * 1000)
}

/// Removes finished jobs (and what only they need), archives them, reclaims space.
pub fn prune(a: PruneCommand) -> Result<()> {
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
        let rule = PruneRule {
            before_ms: a.before,
            keep: a.keep,
        };
        let r = store.prune(rule, a.dry_run).await?;
        if a.store.json {
            return print_json(&r);
        }
        let verb = if a.dry_run { "would remove" } else { "removed" };
        println!(
            "{verb} {} of {} matching finished jobs ({} kept: jobs that remain depend on them), \
             {} events, {} saved shapes, {} job folders",
            r.removed, r.matched, r.kept_for_lineage, r.events, r.shapes, r.folders
        );
        if let Some(archive) = &r.archive {
            println!(
                "archived to {}; store {:.1} MB -> {:.1} MB",
                archive.display(),
                r.store_bytes[0] as f64 / 1e6,
                r.store_bytes[1] as f64 / 1e6
            );
        }
        Ok(())
    })
}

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
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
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

/// `spaghetti serve`.
#[derive(Args)]
pub struct ServeCommand {
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
    /// Address of the HTTP API (port 0 picks a free one; the address is printed).
    #[arg(long, default_value = "127.0.0.1:7878")]
    listen: SocketAddr,
    /// Jobs run at once (1 to 64).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=64))]
    jobs: u64,
    /// Bearer token (required when listening on a non-loopback address).
    #[arg(long, env = "SPAGHETTI_TOKEN")]
    token: Option<String>,
    /// Folder of recipes that `{"recipe": NAME}` submissions name.
    #[arg(long, default_value = "scripts")]
    recipes: PathBuf,
    /// Folder jobs may read (repeatable; default: the current folder).
    #[arg(long = "input-root", value_name = "DIR")]
    input_roots: Vec<PathBuf>,
    /// Seconds running jobs get to finish after SIGTERM/SIGINT before they are handed back.
    #[arg(long, default_value_t = 30)]
    grace: u64,
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("installing the SIGTERM handler");
    tokio::select! {
        _ = ctrl_c => {}
        _ = term.recv() => {}
    }
}

/// Runs the daemon: the job runner and the HTTP API.
pub fn serve(a: ServeCommand) -> Result<()> {
    if a.token.as_deref().is_some_and(|t| t.trim().is_empty()) {
        bail!("--token: an empty token would lock every client out; give a secret or no --token");
    }
    if !a.listen.ip().is_loopback() && a.token.is_none() {
        bail!(
            "--listen {}: a bearer token (--token or SPAGHETTI_TOKEN) is required off loopback",
            a.listen
        );
    }
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
        let runner = runner(store, &a.run)?;
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("binding {}", a.listen))?;
        let roots = if a.input_roots.is_empty() {
            vec![std::env::current_dir()?]
        } else {
            a.input_roots.clone()
        };
        let state = Arc::new(spaghetti::server::ApiState {
            runner: runner.clone(),
            recipes: a.recipes.clone(),
            input_roots: roots,
            token: a.token.clone(),
        });
        println!("listening on http://{}", listener.local_addr()?);
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let mut http_stopped = stopped.clone();
        let http = tokio::spawn(spaghetti::server::serve(state, listener, async move {
            let _ = http_stopped.wait_for(|s| *s).await;
        }));
        let jobs = tokio::spawn(runner.clone().serve(
            a.jobs as usize,
            stopped,
            Duration::from_secs(a.grace),
        ));
        shutdown_signal().await;
        tracing::info!("signal received: stopping");
        let _ = stop.send(true);
        jobs.await?;
        // Open event streams of jobs that were handed back never end by themselves.
        match tokio::time::timeout(Duration::from_secs(5), http).await {
            Ok(served) => served??,
            Err(_) => tracing::info!("closing the remaining HTTP connections"),
        }
        Ok(())
    })
}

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
    runtime()?.block_on(async {
        let mut loaded = pipeline::load(&a.file)?;
        loaded.pipeline.parameters.extend(params(&a.params)?);
        if let Some(o) = &a.output {
            loaded.pipeline.output = std::path::absolute(o)?;
        }
        let store = open(&a.store.data).await?;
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

/// The main job: `scripts/demo.rhai` through the job system on the bundled model, then the
/// outputs and the lineage of the mixed chair.
pub fn demo(a: DemoCommand) -> Result<()> {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    let recipe = Recipe {
        name: "demo.rhai".into(),
        text: include_str!("../../scripts/demo.rhai").into(),
    };
    runtime()?.block_on(async {
        let store = open(&a.store.data).await?;
        let runner = runner(store.clone(), &a.run)?;
        let mut request = JobRequest::new(recipe, runner.worker().model().id(), vec![examples]);
        request.params = params(&a.params)?;
        let job = store.submit(&prepare_job(request)?).await?.job;
        println!(
            "job {} queued in {}",
            job.id,
            a.store.data.join("spaghetti.db").display()
        );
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
