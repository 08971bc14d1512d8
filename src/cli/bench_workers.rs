//! `spaghetti bench workers`: `spaghetti worker` processes on one store. Trivial jobs measure
//! how fast a store's jobs are claimed and completed (SQLite, and PostgreSQL with
//! `--postgres`); inversion jobs measure jobs/s and CPU use with one worker process and with
//! two. The jobs are submitted first; the timed span starts once every worker has loaded its
//! model and ends when the last job ends, and counts the jobs that ended within it.

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::{Value, json};
use spaghetti::bundled::{self, DEFAULT_MODEL};
use spaghetti::checkpoint::ModelSource;
use spaghetti::jobs::{
    JobFilter, JobRequest, JobState, JobStore, Store, StoreUrl, postgres, prepare_job,
};
use spaghetti::recipe::Recipe;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct WorkersArgs {
    /// A PostgreSQL server to measure as well (`tools/bench-workers` starts a throwaway one); a
    /// database is created on it for each run.
    #[arg(long, value_name = "URL")]
    postgres: Option<String>,
    /// Trivial jobs (one log line each) per store.
    #[arg(long, default_value_t = 2000)]
    trivial: usize,
    /// Worker processes in the trivial runs.
    #[arg(long, default_value_t = 2)]
    claimers: usize,
    /// Jobs at once in each worker of the trivial runs.
    #[arg(long, default_value_t = 4)]
    claimer_jobs: u64,
    /// Inversion jobs (one example chair each, in turn) per run; 0 skips the inversion runs.
    #[arg(long, default_value_t = 8)]
    inversions: usize,
    /// Inversion jobs at once in all, split over the worker processes (so one process runs
    /// this many, and each of two half of it).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(2..=64))]
    inversion_slots: u64,
    /// Cells per axis of each inverted chair's mesh.
    #[arg(long, default_value_t = 128)]
    resolution: u32,
    /// Only the inversion run with this many worker processes (1 or 2; both unless given).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=2))]
    processes: Option<u64>,
    /// Most steps of the inversions' stages 2 and 3 each (`invert.rhai`'s 500 unless given):
    /// fewer make a long pipeline short enough to measure.
    #[arg(long, value_name = "N")]
    stage_steps: Option<u32>,
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// A `spaghetti worker` process.
struct Worker {
    child: Child,
}

impl Worker {
    /// Starts a worker and returns once it has loaded its model.
    fn start(store: &StoreUrl, data: &Path, jobs: u64, model: &ModelSource) -> Result<Self> {
        let mut child = Command::new(std::env::current_exe()?)
            .args(["-q", "worker", "--store", &store_arg(store), "--data"])
            .arg(data)
            .args(["--jobs", &jobs.to_string(), "--model", &model_arg(model)])
            .stdout(Stdio::piped())
            .spawn()
            .context("starting a worker")?;
        let mut line = String::new();
        BufReader::new(child.stdout.take().context("worker stdout")?).read_line(&mut line)?;
        let worker = Self { child };
        if !line.starts_with("worker ") {
            worker.stop()?;
            bail!("a worker did not start: {line:?}");
        }
        Ok(worker)
    }

    fn signal(&self, signal: libc::c_int) -> Result<()> {
        // SAFETY: kill(2) on a child this process started and has not reaped.
        if unsafe { libc::kill(self.child.id() as libc::pid_t, signal) } != 0 {
            bail!(
                "signalling worker {}: {}",
                self.child.id(),
                std::io::Error::last_os_error()
            );
        }
        Ok(())
    }

    /// CPU seconds the process used so far (all its threads, user and system).
    fn cpu_seconds(&self) -> Result<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id()))?;
        let fields: Vec<&str> = stat
            .rsplit_once(')')
            .context("/proc stat")?
            .1
            .split_whitespace()
            .collect();
        let ticks: u64 = fields[11].parse::<u64>()? + fields[12].parse::<u64>()?;
        // SAFETY: sysconf reads a constant of the system.
        let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        Ok(ticks as f64 / per_second as f64)
    }

    fn stop(mut self) -> Result<()> {
        self.signal(libc::SIGTERM)?;
        self.child.wait()?;
        Ok(())
    }
}

/// `--model` for a worker.
fn model_arg(model: &ModelSource) -> String {
    match model {
        ModelSource::Folder(dir) => dir.display().to_string(),
        ModelSource::Bundled(m) => m.name.to_string(),
    }
}

/// The URL to hand a worker: `Display` hides passwords, which the worker needs.
fn store_arg(store: &StoreUrl) -> String {
    match store {
        StoreUrl::Sqlite(file) => format!("sqlite://{}", file.display()),
        StoreUrl::Postgres(url) => url.clone(),
    }
}

/// One timed run: the jobs that ended in it, how long it took, and the workers' CPU seconds.
struct Run {
    jobs: usize,
    processes: usize,
    seconds: f64,
    cpu_seconds: f64,
}

impl Run {
    fn jobs_per_second(&self) -> f64 {
        self.jobs as f64 / self.seconds
    }

    /// Busy cores: CPU seconds per second of the run.
    fn busy_cores(&self) -> f64 {
        self.cpu_seconds / self.seconds
    }

    fn to_json(&self, cores: usize) -> Value {
        json!({
            "jobs": self.jobs,
            "processes": self.processes,
            "seconds": self.seconds,
            "jobs_per_second": self.jobs_per_second(),
            "cpu_utilisation": self.busy_cores() / cores as f64,
            "jobs_per_busy_core_second": self.jobs_per_second() / self.busy_cores(),
        })
    }
}

/// Jobs of `store` that have ended.
async fn ended(store: &Store) -> Result<usize> {
    let (counts, _) = store.state_counts().await?;
    let n: i64 = counts
        .iter()
        .filter(|(s, _)| s.is_terminal())
        .map(|(_, n)| n)
        .sum();
    Ok(n as usize)
}

/// Submits `requests` to a fresh `store`, starts `processes` workers of `jobs` slots on it, and
/// times them from when the last one is ready until every job has ended. Also returns the
/// seconds the submissions took.
async fn timed_run(
    store_url: &StoreUrl,
    data: &Path,
    processes: usize,
    jobs: u64,
    model: &ModelSource,
    requests: Vec<JobRequest>,
) -> Result<(Run, f64)> {
    let store = Store::open(store_url, data).await?;
    let n = requests.len();
    let submitting = Instant::now();
    for r in requests {
        store.submit(&prepare_job(r)?).await?;
    }
    let submit_seconds = submitting.elapsed().as_secs_f64();
    let mut workers = Vec::new();
    for _ in 0..processes {
        workers.push(Worker::start(store_url, data, jobs, model)?);
    }
    let start = Instant::now();
    let ended_before = ended(&store).await?;
    let cpu_before: f64 = workers
        .iter()
        .map(Worker::cpu_seconds)
        .sum::<Result<f64>>()?;
    while ended(&store).await? < n {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let seconds = start.elapsed().as_secs_f64();
    let cpu_after: f64 = workers
        .iter()
        .map(Worker::cpu_seconds)
        .sum::<Result<f64>>()?;
    for w in workers {
        w.stop()?;
    }
    let (counts, _) = store.state_counts().await?;
    let succeeded = counts
        .iter()
        .find(|(s, _)| s.as_str() == "succeeded")
        .map_or(0, |c| c.1);
    if succeeded as usize != n {
        let failed = JobFilter {
            state: Some(JobState::Failed),
            limit: Some(1),
            ..JobFilter::default()
        };
        let first = store.list(&failed).await?.into_iter().next();
        bail!(
            "{} of {n} benchmark jobs did not succeed ({counts:?}); the first failure: {:?}",
            n - succeeded as usize,
            first.and_then(|j| j.error)
        );
    }
    let run = Run {
        jobs: n - ended_before,
        processes,
        seconds,
        cpu_seconds: cpu_after - cpu_before,
    };
    Ok((run, submit_seconds))
}

fn request(
    model_id: &str,
    name: &str,
    text: &str,
    roots: Vec<PathBuf>,
    params: Value,
) -> JobRequest {
    let recipe = Recipe {
        name: name.into(),
        text: text.into(),
    };
    let mut r = JobRequest::new(recipe, model_id, roots);
    r.params = params.as_object().cloned().unwrap_or_default();
    r
}

/// Runs the benchmark and prints jobs/s, CPU use and ratios.
pub fn run(a: WorkersArgs) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("spaghetti-bench-workers-{}", std::process::id()));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let model_id = a.model.id()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let trivial = |_| {
        (0..a.trivial)
            .map(|i| {
                request(
                    &model_id,
                    "trivial.rhai",
                    "log(`job ${param(\"i\")}`);",
                    vec![],
                    json!({ "i": i }),
                )
            })
            .collect::<Vec<_>>()
    };
    let result = rt.block_on(async {
        let mut claims = Vec::new();
        let data = dir.join("sqlite");
        let sqlite = StoreUrl::in_data_dir(&data);
        let run = timed_run(
            &sqlite,
            &data,
            a.claimers,
            a.claimer_jobs,
            &a.model,
            trivial(()),
        )
        .await?;
        claims.push(("sqlite", run.0, run.1));
        if let Some(server) = &a.postgres {
            let name = format!("bench_workers_{}", std::process::id());
            let url = StoreUrl::Postgres(postgres::create_database(server, &name).await?);
            let data = dir.join("postgres");
            let run = timed_run(
                &url,
                &data,
                a.claimers,
                a.claimer_jobs,
                &a.model,
                trivial(()),
            )
            .await;
            postgres::drop_database(server, &name).await?;
            let (run, submit_seconds) = run?;
            claims.push(("postgres", run, submit_seconds));
        }

        let mut inversions = Vec::new();
        if a.inversions > 0 {
            let examples = dir.join("examples");
            bundled::write_files(bundled::EXAMPLES, &examples, None)?;
            let text = bundled::script("invert.rhai").context("invert.rhai is bundled")?;
            let mut chairs: Vec<String> = std::fs::read_dir(examples.join("chairs"))?
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|f| f.ends_with(".ply"))
                .map(|f| format!("chairs/{f}"))
                .collect();
            chairs.sort();
            for processes in [1, 2]
                .into_iter()
                .filter(|&p| a.processes.is_none_or(|only| only == p as u64))
            {
                let data = dir.join(format!("invert-{processes}"));
                let requests = (0..a.inversions)
                    .map(|i| {
                        let mesh = &chairs[i % chairs.len()];
                        let mut params = json!({ "mesh": mesh, "resolution": a.resolution });
                        if let Some(n) = a.stage_steps {
                            params["part_steps"] = json!(n);
                            params["code_steps"] = json!(n);
                        }
                        request(
                            &model_id,
                            "invert.rhai",
                            text,
                            vec![examples.clone()],
                            params,
                        )
                    })
                    .collect();
                let store = StoreUrl::in_data_dir(&data);
                let slots = (a.inversion_slots / processes as u64).max(1);
                let (run, _) =
                    timed_run(&store, &data, processes, slots, &a.model, requests).await?;
                inversions.push(run);
            }
        }
        anyhow::Ok((claims, inversions))
    });
    std::fs::remove_dir_all(&dir).ok();
    let (claims, inversions) = result?;

    let machine = super::bench_soak::machine();
    if a.json {
        let figures = json!({
            "machine": machine,
            "claims": claims.iter().map(|(store, r, submit)| json!({
                "store": store,
                "run": r.to_json(cores),
                "submissions_per_second": a.trivial as f64 / submit,
            })).collect::<Vec<_>>(),
            "inversions": inversions.iter().map(|r| r.to_json(cores)).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&figures)?);
        return Ok(());
    }
    println!(
        "{} ({cores} threads)",
        machine["cpu"].as_str().unwrap_or("?")
    );
    println!(
        "trivial jobs ({} worker processes x {} jobs at a time): claimed, run and completed",
        a.claimers, a.claimer_jobs
    );
    for (store, r, submit) in &claims {
        println!(
            "  {store:<9} {:>6} jobs in {:>6.2} s: {:>6.0} jobs/s, worker CPU {:>3.0}%; submitted at {:>6.0} jobs/s",
            r.jobs,
            r.seconds,
            r.jobs_per_second(),
            100.0 * r.busy_cores() / cores as f64,
            a.trivial as f64 / submit
        );
    }
    if a.postgres.is_none() {
        println!("  postgres  not measured (give --postgres URL, or run tools/bench-workers)");
    }
    if !inversions.is_empty() {
        println!(
            "inversion jobs (one chair each, {}^3 mesh, {} steps in stages 2 and 3), {} at once over the worker processes:",
            a.resolution,
            a.stage_steps.map_or("500".into(), |n| n.to_string()),
            a.inversion_slots
        );
        for r in &inversions {
            println!(
                "  {} process{}: {} jobs in {:>6.1} s: {:.3} jobs/s, {:.1} s/job, CPU {:>3.0}%, {:.4} jobs per busy core-second",
                r.processes,
                if r.processes == 1 { "  " } else { "es" },
                r.jobs,
                r.seconds,
                r.jobs_per_second(),
                r.seconds / r.jobs as f64,
                100.0 * r.busy_cores() / cores as f64,
                r.jobs_per_second() / r.busy_cores()
            );
        }
    }
    if let [one, two] = inversions.as_slice() {
        let per_core = |r: &Run| r.jobs_per_second() / r.busy_cores();
        println!(
            "  ratio two/one: throughput {:.2}x, per busy core {:.2}x",
            two.jobs_per_second() / one.jobs_per_second(),
            per_core(two) / per_core(one)
        );
    }
    Ok(())
}
