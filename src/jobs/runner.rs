//! [`Runner`]: claims jobs from a [`JobStore`] and runs their recipes on the shared
//! [`ModelWorker`], with heartbeats, cancellation, staged artifacts and graceful shutdown.

use super::staging::{publish, remove_stale_staging, staging_folder};
use super::{Finish, JobId, JobState, JobStore, Lease, StoreError};
use crate::edit::ModelWorker;
use crate::histogram::Histogram;
use crate::limits::{Budget, CancelToken, Limit};
use crate::recipe::{
    self, Artifact, HostError, Limits, Operation, Recipe, RecipeContext, RecipeError,
    RecipeErrorKind, RecipeHost, Sandbox, StoredShape,
};
use serde_json::json;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::runtime::Handle;
use tokio::sync::{Notify, Semaphore, watch};
use tokio::task::JoinSet;
use tracing::Instrument;

/// How a runner claims and runs jobs.
#[derive(Clone, Debug)]
pub struct RunnerConfig {
    /// Worker name recorded with each claim.
    pub owner: String,
    /// Lease length; a job whose worker stops heartbeating is taken over after this.
    pub lease: Duration,
    /// Heartbeat interval (well below `lease`).
    pub heartbeat: Duration,
    /// How often an idle runner looks for work (submissions in the same process wake it).
    pub poll: Duration,
    /// Limits of each recipe run.
    pub limits: Limits,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self {
            owner: format!("{}-{}", host_name(), std::process::id()),
            lease: Duration::from_secs(30),
            heartbeat: Duration::from_secs(5),
            poll: Duration::from_millis(250),
            limits: Limits::default(),
        }
    }
}

/// This host's name (a process id alone repeats across the hosts sharing a store).
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "worker".to_string())
}

/// Why a running job was told to stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StopReason {
    Cancelled,
    LeaseLost,
    Shutdown,
}

#[derive(Default)]
struct RunControl {
    cancel: CancelToken,
    reason: Mutex<Option<StopReason>>,
}

impl RunControl {
    fn stop(&self, reason: StopReason) {
        self.reason
            .lock()
            .expect("not poisoned")
            .get_or_insert(reason);
        self.cancel.cancel();
    }

    fn reason(&self) -> Option<StopReason> {
        *self.reason.lock().expect("not poisoned")
    }
}

/// What this runner's attempts did (for `GET /metrics`).
#[derive(Debug)]
pub struct RunnerMetrics {
    /// Seconds per finished attempt.
    pub durations: Histogram,
    /// Attempts by how they ended: succeeded, failed, cancelled, released, lease lost.
    pub outcomes: [AtomicU64; 5],
}

impl RunnerMetrics {
    /// The outcome names, in [`outcomes`](Self::outcomes)' order.
    pub const OUTCOMES: [&str; 5] = ["succeeded", "failed", "cancelled", "released", "lease_lost"];

    fn record(&self, outcome: &str, seconds: f64) {
        if let Some(i) = Self::OUTCOMES.iter().position(|&o| o == outcome) {
            self.outcomes[i].fetch_add(1, Ordering::Relaxed);
        }
        self.durations.observe(seconds);
    }
}

impl Default for RunnerMetrics {
    fn default() -> Self {
        Self {
            durations: Histogram::new(&[
                0.1, 0.5, 1.0, 5.0, 10.0, 30.0, 60.0, 300.0, 900.0, 3600.0,
            ]),
            outcomes: Default::default(),
        }
    }
}

/// Runs jobs of one store on one model.
pub struct Runner<S: JobStore> {
    store: S,
    worker: ModelWorker,
    config: RunnerConfig,
    wake: Notify,
    running: Mutex<HashMap<JobId, Arc<RunControl>>>,
    metrics: RunnerMetrics,
}

/// The [`RecipeHost`] of one attempt: every report is a fenced write to the store, counted
/// against the budget's events and log bytes.
struct StoreHost<S: JobStore> {
    store: S,
    lease: Lease,
    handle: Handle,
    artifacts: Mutex<Vec<Artifact>>,
    budget: Budget,
    events: AtomicU64,
    log_bytes: AtomicU64,
}

/// A store error as the recipe sees it: a lost lease stops the run, anything else is the store's
/// failure, not the recipe's.
fn host_error(e: StoreError) -> HostError {
    match e {
        StoreError::LeaseLost(_) => HostError::LeaseLost,
        other => HostError::Store(other.to_string()),
    }
}

/// The newest shape saved under `name` by a succeeded job or by job `by`, as a recipe host
/// hands it over (the attempts' hosts and the scratch runs' share it).
pub(super) fn load_saved_shape<S: JobStore>(
    handle: &Handle,
    store: &S,
    name: &str,
    by: JobId,
) -> Result<StoredShape, HostError> {
    match handle.block_on(store.load_shape(name, by)) {
        Ok(Some((row, bytes))) => Ok(StoredShape {
            bytes,
            sha256: row.sha256,
        }),
        Ok(None) => Err(HostError::NoSuchShape(name.into())),
        Err(e) => Err(host_error(e)),
    }
}

impl<S: JobStore> StoreHost<S> {
    fn append(&self, kind: &str, data: serde_json::Value) -> Result<(), HostError> {
        let events = self.events.fetch_add(1, Ordering::Relaxed) + 1;
        self.budget
            .check(Limit::Events, "this job attempt's event log", events)?;
        self.handle
            .block_on(self.store.append(&self.lease, kind, &data))
            .map_err(host_error)
    }
}

impl<S: JobStore> RecipeHost for StoreHost<S> {
    fn operation(&self, op: &Operation) -> Result<(), HostError> {
        self.append("operation", json!(op))
    }

    fn log(&self, message: &str) -> Result<(), HostError> {
        let bytes = self
            .log_bytes
            .fetch_add(message.len() as u64, Ordering::Relaxed)
            + message.len() as u64;
        self.budget
            .check(Limit::LogBytes, "this job attempt's log", bytes)?;
        self.append("log", json!({ "message": message }))
    }

    fn progress(&self, fraction: f64, message: &str) -> Result<(), HostError> {
        self.append(
            "progress",
            json!({ "fraction": fraction, "message": message }),
        )
    }

    fn artifact(&self, artifact: &Artifact) -> Result<(), HostError> {
        self.append("artifact", json!(artifact))?;
        let mut all = self.artifacts.lock().expect("not poisoned");
        all.retain(|a| a.name != artifact.name);
        all.push(artifact.clone());
        Ok(())
    }

    fn load_shape(&self, name: &str) -> Result<StoredShape, HostError> {
        load_saved_shape(&self.handle, &self.store, name, self.lease.job.id)
    }

    fn save_shape(&self, name: &str, shape: &StoredShape) -> Result<(), HostError> {
        self.handle
            .block_on(
                self.store
                    .save_shape(&self.lease, name, &shape.sha256, &shape.bytes),
            )
            .map_err(host_error)
    }
}

impl<S: JobStore> Runner<S> {
    /// A runner over `store` using `worker`.
    pub fn new(store: S, worker: ModelWorker, config: RunnerConfig) -> Self {
        Self {
            store,
            worker,
            config,
            wake: Notify::new(),
            running: Mutex::new(HashMap::new()),
            metrics: RunnerMetrics::default(),
        }
    }

    /// What this runner's attempts did.
    pub fn metrics(&self) -> &RunnerMetrics {
        &self.metrics
    }

    /// The name this runner's claims record.
    pub fn owner(&self) -> &str {
        &self.config.owner
    }

    /// The store.
    pub fn store(&self) -> &S {
        &self.store
    }

    /// The model worker.
    pub fn worker(&self) -> &ModelWorker {
        &self.worker
    }

    /// The limits of each recipe run.
    pub fn limits(&self) -> Limits {
        self.config.limits
    }

    /// Wakes an idle [`serve`](Self::serve) loop (after a submission in this process).
    pub fn wake(&self) {
        self.wake.notify_one();
    }

    /// Jobs this runner is running now.
    pub fn running(&self) -> Vec<JobId> {
        self.running
            .lock()
            .expect("not poisoned")
            .keys()
            .copied()
            .collect()
    }

    /// Claims job `id` and runs it here; `None` if another worker holds it, it is not
    /// runnable, or it needs another model than this runner's.
    pub async fn run_one(&self, id: JobId) -> Result<Option<JobState>, StoreError> {
        match self
            .store
            .claim(
                &self.config.owner,
                self.worker.model().id(),
                self.config.lease,
                Some(id),
            )
            .await?
        {
            Some(lease) => self.execute(lease).await.map(Some),
            None => Ok(None),
        }
    }

    /// Runs one claimed attempt to its end and records how it ended.
    pub async fn execute(&self, lease: Lease) -> Result<JobState, StoreError> {
        let job = lease.job.clone();
        let control = Arc::new(RunControl::default());
        self.running
            .lock()
            .expect("not poisoned")
            .insert(job.id, control.clone());
        let start = std::time::Instant::now();
        let span = tracing::info_span!("job", id = job.id, attempt = job.attempts);
        let result = self.attempt(&lease, &control).instrument(span).await;
        let outcome = match &result {
            Ok(JobState::Succeeded) => "succeeded",
            Ok(JobState::Failed) => "failed",
            Ok(JobState::Cancelled) => "cancelled",
            Ok(_) => "released",
            Err(_) => "lease_lost",
        };
        self.metrics.record(outcome, start.elapsed().as_secs_f64());
        self.running.lock().expect("not poisoned").remove(&job.id);
        result
    }

    async fn attempt(
        &self,
        lease: &Lease,
        control: &Arc<RunControl>,
    ) -> Result<JobState, StoreError> {
        let job = &lease.job;
        let no_publish =
            || -> Box<dyn FnOnce() -> std::io::Result<()> + Send> { Box::new(|| Ok(())) };
        let staging: PathBuf = staging_folder(&job.output_dir, job.id, lease.fence);
        let setup = remove_stale_staging(&job.output_dir, job.id)
            .map_err(|e| e.to_string())
            .and_then(|()| Sandbox::new(&job.input_roots, &staging).map_err(|e| e.to_string()));
        let sandbox = match setup {
            Ok(s) => s,
            Err(message) => {
                let finish = Finish::Failed {
                    error: json!({ "message": message }),
                    retry: true,
                };
                self.store.finish(lease, finish, no_publish()).await?;
                return Ok(JobState::Failed);
            }
        };
        let host = Arc::new(StoreHost {
            store: self.store.clone(),
            lease: lease.clone(),
            handle: Handle::current(),
            artifacts: Mutex::new(Vec::new()),
            budget: self.config.limits.budget,
            events: AtomicU64::new(0),
            log_bytes: AtomicU64::new(0),
        });
        let heartbeat = {
            let (store, lease, control) = (self.store.clone(), lease.clone(), control.clone());
            let (every, extend) = (self.config.heartbeat, self.config.lease);
            tokio::spawn(async move {
                loop {
                    tokio::time::sleep(every).await;
                    match store.heartbeat(&lease, extend).await {
                        Ok(true) => control.stop(StopReason::Cancelled),
                        Ok(false) => {}
                        Err(StoreError::LeaseLost(_)) => {
                            control.stop(StopReason::LeaseLost);
                            return;
                        }
                        Err(e) => tracing::warn!(job = lease.job.id, "heartbeat failed: {e}"),
                    }
                }
            })
        };
        let recipe = Recipe {
            name: job.recipe_name.clone(),
            text: job.recipe_text.clone(),
        };
        let ctx = RecipeContext {
            worker: self.worker.clone(),
            sandbox,
            host: host.clone(),
            params: job.params.clone(),
            limits: self.config.limits,
            cancel: control.cancel.clone(),
        };
        tracing::info!(job = job.id, attempt = job.attempts, recipe = %job.recipe_name, "running");
        let span = tracing::Span::current();
        let outcome = tokio::task::spawn_blocking(move || {
            let _in_job = span.enter();
            recipe::run(&recipe, ctx)
        })
        .await;
        heartbeat.abort();
        let discard = |staging: &Path| {
            let _ = std::fs::remove_dir_all(staging);
        };
        let (finish, state) = match (outcome, control.reason()) {
            (Ok(Ok(_)), _) => {
                let artifacts = host.artifacts.lock().expect("not poisoned").clone();
                let (from, to, list) = (staging.clone(), job.output_dir.clone(), artifacts.clone());
                let publish_files: Box<dyn FnOnce() -> std::io::Result<()> + Send> =
                    Box::new(move || publish(&from, &to, &list));
                let done = self
                    .store
                    .finish(lease, Finish::Succeeded(artifacts), publish_files)
                    .await;
                if done.is_err() {
                    discard(&staging);
                }
                done?;
                tracing::info!(job = job.id, "succeeded");
                return Ok(JobState::Succeeded);
            }
            (_, Some(StopReason::LeaseLost))
            | (
                Ok(Err(RecipeError {
                    kind: RecipeErrorKind::LeaseLost,
                    ..
                })),
                _,
            ) => {
                discard(&staging);
                tracing::warn!(job = job.id, "lease lost; another worker owns the job now");
                return Err(StoreError::LeaseLost(job.id));
            }
            (_, Some(StopReason::Shutdown)) => (Finish::Released, JobState::Queued),
            (_, Some(StopReason::Cancelled)) => (Finish::Cancelled, JobState::Cancelled),
            (Ok(Err(e)), None) => (
                Finish::Failed {
                    retry: e.kind == RecipeErrorKind::Store,
                    error: json!(e),
                },
                JobState::Failed,
            ),
            (Err(panic), None) => {
                // The panic's text is for the daemon's log; the user sees what happened.
                tracing::error!(job = job.id, "the recipe run panicked: {panic}");
                (
                    Finish::Failed {
                        error: json!({
                            "message": "internal error: the run stopped on a bug (the daemon's \
                                        log has the details); other jobs are not affected"
                        }),
                        retry: false,
                    },
                    JobState::Failed,
                )
            }
        };
        discard(&staging);
        self.store.finish(lease, finish, no_publish()).await?;
        tracing::info!(job = job.id, state = state.as_str(), "finished");
        Ok(state)
    }

    /// Claims and runs up to `concurrency` jobs at a time until `shutdown` turns true; then
    /// stops claiming, lets running jobs finish for `grace`, and hands the rest back.
    pub async fn serve(
        self: Arc<Self>,
        concurrency: usize,
        mut shutdown: watch::Receiver<bool>,
        grace: Duration,
    ) {
        let slots = Arc::new(Semaphore::new(concurrency.max(1)));
        let mut tasks = JoinSet::new();
        while !*shutdown.borrow() {
            let permit = tokio::select! {
                p = slots.clone().acquire_owned() => p.expect("semaphore open"),
                _ = shutdown.changed() => break,
            };
            match self
                .store
                .claim(
                    &self.config.owner,
                    self.worker.model().id(),
                    self.config.lease,
                    None,
                )
                .await
            {
                Ok(Some(lease)) => {
                    let me = self.clone();
                    tasks.spawn(async move {
                        let _slot = permit;
                        let id = lease.job.id;
                        if let Err(e) = me.execute(lease).await {
                            tracing::warn!(job = id, "{e}");
                        }
                    });
                }
                Ok(None) => {
                    drop(permit);
                    tokio::select! {
                        () = tokio::time::sleep(self.config.poll) => {}
                        () = self.wake.notified() => {}
                        _ = shutdown.changed() => break,
                    }
                }
                Err(e) => {
                    drop(permit);
                    tracing::warn!("claiming: {e}");
                    tokio::time::sleep(self.config.poll).await;
                }
            }
            while tasks.try_join_next().is_some() {}
        }
        tracing::info!(running = tasks.len(), "shutting down: no new jobs");
        let drained =
            tokio::time::timeout(grace, async { while tasks.join_next().await.is_some() {} }).await;
        if drained.is_err() {
            let controls: Vec<_> = self
                .running
                .lock()
                .expect("not poisoned")
                .values()
                .cloned()
                .collect();
            tracing::info!(
                jobs = controls.len(),
                "grace period over: handing jobs back"
            );
            for c in controls {
                c.stop(StopReason::Shutdown);
            }
            while tasks.join_next().await.is_some() {}
        }
    }
}
