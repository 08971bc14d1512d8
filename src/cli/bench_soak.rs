//! `spaghetti bench soak`: the daemon under load and under kill -9. Thousands of jobs are
//! submitted over HTTP by many clients at once, each with its own idempotency key and retried
//! until the daemon answers; meanwhile the daemon process is killed with SIGKILL and restarted
//! again and again. At the end every job must exist once and have ended once, nothing may be
//! left in the output folders, and pruning must bound the store.

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::{Value, json};
use spaghetti::jobs::prune::PruneRule;
use spaghetti::jobs::{JobFilter, JobState, JobStore, SqliteStore};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct SoakArgs {
    /// Jobs submitted in all.
    #[arg(long, default_value_t = 10_000)]
    jobs: usize,
    /// Clients submitting at once (one thread each).
    #[arg(long, default_value_t = 1000)]
    clients: usize,
    /// Times the daemon is killed with SIGKILL (and restarted) while jobs run.
    #[arg(long, default_value_t = 20)]
    kills: usize,
    /// One job in this many exports a small mesh (so kills find staged files); the rest log.
    #[arg(long, default_value_t = 50)]
    mesh_every: usize,
    /// Jobs the daemon runs at once.
    #[arg(long, default_value_t = 2)]
    concurrency: usize,
    /// Data folder (default: a temporary folder, removed afterwards).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Print the figures as JSON.
    #[arg(long)]
    json: bool,
}

/// One HTTP/1.1 request; `None` when the daemon is not there (refused, reset, cut short).
fn http(
    addr: &str,
    method: &str,
    path: &str,
    key: Option<&str>,
    body: &str,
) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(60))).ok()?;
    let key = key.map_or(String::new(), |k| format!("Idempotency-Key: {k}\r\n"));
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{key}\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(request.as_bytes()).ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let text = String::from_utf8_lossy(&raw).into_owned();
    let status = text.get(9..12)?.parse().ok()?;
    let (_, body) = text.split_once("\r\n\r\n")?;
    Some((status, body.to_string()))
}

/// The daemon: this binary's `serve` on a fixed port.
struct Daemon {
    child: Child,
}

impl Daemon {
    fn start(data: &Path, listen: &str, concurrency: usize) -> Result<(Self, String)> {
        let mut child = Command::new(std::env::current_exe()?)
            .args(["serve", "--listen", listen, "--lease", "2", "--jobs"])
            .arg(concurrency.to_string())
            .arg("--data")
            .arg(data)
            .env("RUST_LOG", "error")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .context("starting the daemon")?;
        let mut line = String::new();
        BufReader::new(child.stdout.take().context("daemon stdout")?).read_line(&mut line)?;
        let Some(addr) = line.trim().strip_prefix("listening on http://") else {
            let _ = child.kill();
            bail!("the daemon did not start: {line:?}");
        };
        let addr = addr.to_string();
        Ok((Self { child }, addr))
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.kill();
    }
}

fn recipe(i: usize, mesh_every: usize) -> String {
    if mesh_every > 0 && i.is_multiple_of(mesh_every) {
        format!(
            "export_mesh(training_shape({}), \"m\", #{{ resolution: 64, preview: false }});",
            i % 8
        )
    } else {
        format!("log(\"soak {i}\");")
    }
}

/// Runs the soak and prints lost, doubled, leftover and the store's size around the prune.
pub fn run(a: SoakArgs) -> Result<()> {
    let temp = std::env::temp_dir().join(format!("spaghetti-soak-{}", std::process::id()));
    let data = a.data.clone().unwrap_or_else(|| temp.join("data"));
    let start = Instant::now();
    let (daemon, addr) = Daemon::start(&data, "127.0.0.1:0", a.concurrency)?;
    let daemon = Arc::new(std::sync::Mutex::new(daemon));
    let submitted = Arc::new(AtomicUsize::new(0));
    let retries = Arc::new(AtomicUsize::new(0));
    let clients: Vec<_> = (0..a.clients.max(1))
        .map(|c| {
            let (addr, submitted, retries) = (addr.clone(), submitted.clone(), retries.clone());
            let (jobs, clients, mesh_every) = (a.jobs, a.clients.max(1), a.mesh_every);
            std::thread::spawn(move || {
                for i in (c..jobs).step_by(clients) {
                    let body =
                        json!({ "recipe_text": recipe(i, mesh_every), "recipe_name": "soak.rhai" })
                            .to_string();
                    let key = format!("soak-{i}");
                    let mut pause = Duration::from_millis(50);
                    loop {
                        match http(&addr, "POST", "/jobs", Some(&key), &body) {
                            Some((200 | 201, _)) => break,
                            _ => {
                                retries.fetch_add(1, Ordering::Relaxed);
                                std::thread::sleep(pause);
                                pause = (pause * 2).min(Duration::from_secs(2));
                            }
                        }
                    }
                    submitted.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();

    // The killer: half the kills at evenly spaced fractions of the submissions, half at evenly
    // spaced fractions of the finished jobs.
    let done = Arc::new(AtomicBool::new(false));
    let store = runtime()?.block_on(SqliteStore::open(&data))?;
    let killer = {
        let (daemon, data, addr, done) = (daemon.clone(), data.clone(), addr.clone(), done.clone());
        let submitted = submitted.clone();
        let (kills, total, concurrency) = (a.kills, a.jobs, a.concurrency);
        std::thread::spawn(move || -> Result<usize> {
            let rt = runtime()?;
            let store = rt.block_on(SqliteStore::open(&data))?;
            let during_submissions = kills / 2;
            let mut killed = 0;
            while killed < kills && !done.load(Ordering::Relaxed) {
                let progress = if killed < during_submissions {
                    let target = (killed + 1) * total / (during_submissions + 1);
                    (submitted.load(Ordering::Relaxed), target)
                } else {
                    let k = killed - during_submissions;
                    let target = (k + 1) * total / (kills - during_submissions + 1);
                    let finished = rt
                        .block_on(store.state_counts())?
                        .0
                        .iter()
                        .filter(|(s, _)| s.is_terminal())
                        .map(|(_, n)| *n as usize)
                        .sum::<usize>();
                    (finished, target)
                };
                if progress.0 < progress.1 {
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                let mut d = daemon.lock().expect("not poisoned");
                d.kill();
                killed += 1;
                *d = Daemon::start(&data, &addr, concurrency)?.0;
            }
            Ok(killed)
        })
    };
    for c in clients {
        c.join()
            .map_err(|_| anyhow::anyhow!("a client thread panicked"))?;
    }
    let submit_seconds = start.elapsed().as_secs_f64();
    let rt = runtime()?;
    let all_filter = JobFilter {
        limit: Some(i64::MAX),
        ..JobFilter::default()
    };
    loop {
        let (counts, _) = rt.block_on(store.state_counts())?;
        let open: i64 = counts
            .iter()
            .filter(|(s, _)| !s.is_terminal())
            .map(|(_, n)| n)
            .sum();
        if open == 0 {
            break;
        }
        if start.elapsed() > Duration::from_secs(3600) {
            bail!("{open} jobs still open after an hour");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    done.store(true, Ordering::Relaxed);
    let killed = killer
        .join()
        .map_err(|_| anyhow::anyhow!("the killer thread panicked"))??;
    let run_seconds = start.elapsed().as_secs_f64();
    daemon.lock().expect("not poisoned").kill();

    let jobs = rt.block_on(store.list(&all_filter))?;
    let mut keys: Vec<&str> = jobs
        .iter()
        .filter_map(|j| j.idempotency_key.as_deref())
        .collect();
    keys.sort_unstable();
    keys.dedup();
    let lost = a.jobs - keys.len();
    let doubled = jobs.len() - keys.len();
    let mut ended_twice = 0;
    let mut by_state = std::collections::BTreeMap::<&str, usize>::new();
    let mut failures = std::collections::BTreeMap::<String, usize>::new();
    for j in &jobs {
        *by_state.entry(j.state.as_str()).or_default() += 1;
        if let Some(e) = &j.error {
            let message = e["message"]
                .as_str()
                .map_or_else(|| e.to_string(), String::from);
            *failures.entry(message).or_default() += 1;
        }
        let events = rt.block_on(store.events(j.id, 0))?;
        let ends = events
            .iter()
            .filter(|e| {
                e.kind == "state"
                    && e.data["state"]
                        .as_str()
                        .and_then(JobState::parse)
                        .is_some_and(JobState::is_terminal)
            })
            .count();
        ended_twice += usize::from(ends != 1);
    }
    let leftovers = leftovers(&data.join("jobs"));
    let meshes_expected = jobs
        .iter()
        .filter(|j| j.state == JobState::Succeeded && j.recipe_text.starts_with("export_mesh"))
        .count();
    let meshes = count_files(&data.join("jobs"), "m.glb");
    let report = rt.block_on(store.prune(
        PruneRule {
            before_ms: None,
            keep: Some(0),
        },
        false,
    ))?;
    let figures = json!({
        "machine": machine(),
        "jobs": a.jobs,
        "clients": a.clients,
        "kills": killed,
        "submit_retries": retries.load(Ordering::Relaxed),
        "states": by_state,
        "failures": failures,
        "lost": lost,
        "doubled": doubled,
        "not_ended_exactly_once": ended_twice,
        "leftover_staging": leftovers,
        "meshes": [meshes, meshes_expected],
        "store_bytes_before_prune": report.store_bytes[0],
        "store_bytes_after_prune": report.store_bytes[1],
        "pruned": report.removed,
        "kept_for_lineage": report.kept_for_lineage,
        "submit_seconds": submit_seconds,
        "run_seconds": run_seconds,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        println!(
            "soak: {} jobs from {} clients, daemon killed {killed} times ({} submit retries), {:.0} s to submit, {:.0} s to finish\n\
             states {by_state:?}, failures {failures:?}\n\
             lost {lost}, doubled {doubled}, not ended exactly once {ended_twice}, leftover staging {leftovers}, meshes {meshes} of {meshes_expected}\n\
             store {:.1} MB, after prune --keep 0 {:.1} MB ({} jobs removed, {} kept for lineage)",
            a.jobs,
            a.clients,
            retries.load(Ordering::Relaxed),
            submit_seconds,
            run_seconds,
            report.store_bytes[0] as f64 / 1e6,
            report.store_bytes[1] as f64 / 1e6,
            report.removed,
            report.kept_for_lineage
        );
    }
    if a.data.is_none() {
        let _ = std::fs::remove_dir_all(&temp);
    }
    let clean = lost == 0 && doubled == 0 && ended_twice == 0 && leftovers == 0;
    if !clean || meshes != meshes_expected {
        bail!("the soak found lost, doubled, unfinished or leftover work: {figures}");
    }
    Ok(())
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// Staging folders under the job folders.
fn leftovers(jobs: &Path) -> usize {
    let Ok(dirs) = std::fs::read_dir(jobs) else {
        return 0;
    };
    dirs.flatten()
        .filter_map(|d| std::fs::read_dir(d.path()).ok())
        .flat_map(|inner| inner.flatten())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".staging-"))
        .count()
}

fn count_files(jobs: &Path, name: &str) -> usize {
    let Ok(dirs) = std::fs::read_dir(jobs) else {
        return 0;
    };
    dirs.flatten()
        .filter(|d| d.path().join(name).is_file())
        .count()
}

pub(super) fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| {
                l.strip_prefix("model name")
                    .map(|r| r.trim_start_matches([' ', '\t', ':']).to_string())
            })
        })
        .unwrap_or_default();
    json!({ "cpu": cpu, "threads": std::thread::available_parallelism().map_or(0, |n| n.get()) })
}
