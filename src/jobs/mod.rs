//! Jobs: recipe runs recorded in a [`JobStore`], executed by a [`Runner`], scheduled by
//! [`pipeline`]s, audited by [`lineage`].
//!
//! A job moves `queued -> running -> succeeded | failed | cancelled` (and back to `queued` on
//! retry, takeover or hand-back). Claiming a job bumps its fencing token; every later write of
//! that attempt (events, saved shapes, heartbeats, completion) names the token and is refused
//! once another attempt has claimed the job. Artifacts are staged in a hidden folder and
//! published (renamed into the job's output folder) inside the transaction that marks the job
//! succeeded, so a crashed attempt leaves nothing visible.

pub mod lineage;
pub mod pipeline;
pub mod postgres;
pub mod preview;
pub mod prune;
pub mod runner;
mod shared;
pub mod sqlite;
mod staging;
pub mod store;
pub mod submit;

pub use postgres::PgStore;
pub use runner::{Runner, RunnerConfig, RunnerMetrics};
pub use shared::Clock;
pub use sqlite::SqliteStore;
pub use store::{Store, StoreUrl};
pub use submit::{JobRequest, prepare_job};

use serde::Serialize;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// A job's identifier.
pub type JobId = i64;

/// Most attempts a job may ask for.
pub const MAX_ATTEMPTS: i64 = 10;

/// Attempts that end with their worker stopped (the process crashed, was killed or aborted)
/// before a job is quarantined, whatever its `max_attempts`: a job that kills its worker would
/// otherwise kill every worker that claims it.
pub const MAX_CRASHES: i64 = 3;

/// Where a job is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// Claimed by a worker holding a live lease.
    Running,
    /// Finished; artifacts published.
    Succeeded,
    /// Finished with an error (see `error`).
    Failed,
    /// Stopped on request.
    Cancelled,
}

impl JobState {
    /// Every state.
    pub const ALL: [JobState; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }

    /// Parses a stored name.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "queued" => Self::Queued,
            "running" => Self::Running,
            "succeeded" => Self::Succeeded,
            "failed" => Self::Failed,
            "cancelled" => Self::Cancelled,
            _ => return None,
        })
    }

    /// Whether the job will not change again without a retry.
    pub fn is_terminal(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

/// A job as stored.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Job {
    /// Identifier.
    pub id: JobId,
    /// Recipe file name.
    pub recipe_name: String,
    /// Recipe text, as run.
    pub recipe_text: String,
    /// Named parameters.
    pub params: serde_json::Map<String, serde_json::Value>,
    /// The model's identifier.
    pub model_id: String,
    /// Folders the recipe may read.
    pub input_roots: Vec<PathBuf>,
    /// Where artifacts are published.
    pub output_dir: PathBuf,
    /// Content fingerprint (recipe, parameters, input hashes, model).
    pub fingerprint: String,
    /// Client idempotency key.
    pub idempotency_key: Option<String>,
    /// Higher runs first.
    pub priority: i64,
    /// State.
    pub state: JobState,
    /// Attempts started.
    pub attempts: i64,
    /// Most attempts before the job fails for good.
    pub max_attempts: i64,
    /// Attempts that ended with their worker stopped (see [`MAX_CRASHES`]).
    pub crashes: i64,
    /// Fencing token of the latest claim.
    pub fence: i64,
    /// Whether a cancel was asked for.
    pub cancel_requested: bool,
    /// The last failure (JSON), if any.
    pub error: Option<serde_json::Value>,
    /// The pipeline that enqueued it.
    pub pipeline: Option<String>,
    /// The job this one replays.
    pub replay_of: Option<JobId>,
    /// Milliseconds since the epoch.
    pub created_ms: i64,
    /// When the latest attempt started.
    pub started_ms: Option<i64>,
    /// When it finished.
    pub finished_ms: Option<i64>,
}

/// A job to enqueue.
#[derive(Clone, Debug, PartialEq)]
pub struct NewJob {
    /// Recipe file name.
    pub recipe_name: String,
    /// Recipe text.
    pub recipe_text: String,
    /// Named parameters.
    pub params: serde_json::Map<String, serde_json::Value>,
    /// The model's identifier.
    pub model_id: String,
    /// Folders the recipe may read.
    pub input_roots: Vec<PathBuf>,
    /// Where artifacts go; `None`: `<data>/jobs/<id>`.
    pub output_dir: Option<PathBuf>,
    /// Content fingerprint.
    pub fingerprint: String,
    /// Input files named by parameters, with their SHA-256.
    pub inputs: Vec<(String, String)>,
    /// Client idempotency key.
    pub idempotency_key: Option<String>,
    /// Priority.
    pub priority: i64,
    /// Most attempts.
    pub max_attempts: i64,
    /// Enqueuing pipeline.
    pub pipeline: Option<String>,
    /// Replayed job.
    pub replay_of: Option<JobId>,
}

/// The result of a submission.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Submitted {
    /// The job (new, or the one already holding the idempotency key).
    pub job: Job,
    /// False when the idempotency key matched an existing job.
    pub created: bool,
}

/// A claimed job: the right to run it while the lease lasts.
#[derive(Clone, Debug, PartialEq)]
pub struct Lease {
    /// The job as claimed.
    pub job: Job,
    /// The fencing token every write of this attempt carries.
    pub fence: i64,
    /// The claiming worker.
    pub owner: String,
}

/// One event of a job's log.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Event {
    /// Position in the store's log (increasing).
    pub id: i64,
    /// The job.
    pub job_id: JobId,
    /// The attempt's fence (0 for events the store itself wrote).
    pub fence: i64,
    /// Milliseconds since the epoch.
    pub at_ms: i64,
    /// `state`, `operation`, `log`, `progress`, `artifact`.
    pub kind: String,
    /// Payload.
    pub data: serde_json::Value,
}

/// A published artifact.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ArtifactRow {
    /// The job that made it.
    pub job_id: JobId,
    /// Name relative to the job's output folder.
    pub name: String,
    /// Where it is.
    pub path: PathBuf,
    /// SHA-256, hex.
    pub sha256: String,
    /// Size.
    pub bytes: i64,
    /// Media type.
    pub media_type: String,
}

/// A shape saved by a job.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ShapeRow {
    /// Its name.
    pub name: String,
    /// The job that saved it.
    pub job_id: JobId,
    /// SHA-256 of the `.spgp` bytes.
    pub sha256: String,
}

/// Which jobs to list.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct JobFilter {
    /// Only this state.
    pub state: Option<JobState>,
    /// Only jobs of this pipeline.
    pub pipeline: Option<String>,
    /// Only this recipe name.
    pub recipe: Option<String>,
    /// At most this many (newest first); default 100.
    pub limit: Option<i64>,
    /// Only jobs older than this one (the next page after a page ending at it).
    pub before: Option<JobId>,
    /// Only jobs created at or after this time (ms since the epoch).
    pub created_from_ms: Option<i64>,
    /// Only jobs created before this time (ms since the epoch).
    pub created_until_ms: Option<i64>,
}

/// How a finished attempt ends.
#[derive(Clone, Debug, PartialEq)]
pub enum Finish {
    /// Succeeded: artifacts to publish.
    Succeeded(Vec<crate::recipe::Artifact>),
    /// Failed; `retry` asks for another attempt (with backoff) if any are left.
    Failed {
        /// The failure, as JSON.
        error: serde_json::Value,
        /// Whether the failure may pass on another attempt.
        retry: bool,
    },
    /// Cancelled on request.
    Cancelled,
    /// Given back unfinished (shutdown): queued again, the attempt not counted.
    Released,
}

/// Why a store call failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The attempt's lease was taken over; it may no longer write.
    #[error("job {0}: the lease was lost to another attempt (fencing token is stale)")]
    LeaseLost(JobId),
    /// No such job.
    #[error("no job {0}")]
    NoSuchJob(JobId),
    /// The job is in a state that does not allow the request.
    #[error("job {id} is {state}: {why}")]
    WrongState {
        /// The job.
        id: JobId,
        /// Its state.
        state: &'static str,
        /// What was refused.
        why: &'static str,
    },
    /// An idempotency key sent again with a different request.
    #[error(
        "idempotency key '{key}' already belongs to job {job}, submitted with a different \
         request (recipe, parameters, inputs, priority or attempts); use a new key"
    )]
    KeyReused {
        /// The key.
        key: String,
        /// The job that holds it.
        job: JobId,
    },
    /// A request field out of its range.
    #[error("{0}")]
    Invalid(String),
    /// The database failed.
    #[error("job store: {0}")]
    Database(#[from] sqlx::Error),
    /// Migrations failed.
    #[error("job store migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// Publishing files failed.
    #[error("publishing artifacts: {0}")]
    Io(#[from] std::io::Error),
}

/// Durable job storage. SQLite ([`SqliteStore`]) is the embedded default; the operations are
/// chosen so a PostgreSQL store can implement them with `FOR UPDATE SKIP LOCKED` claims.
pub trait JobStore: Clone + Send + Sync + 'static {
    /// Enqueues a job, or returns the job that already holds its idempotency key.
    fn submit(&self, job: &NewJob) -> impl Future<Output = Result<Submitted, StoreError>> + Send;

    /// Claims the best runnable job (queued and due, or running with an expired lease) for
    /// `model` (a model id: a worker runs only jobs for the model it has, and leaves the rest
    /// to workers that have theirs), or exactly job `only` when given and for `model`.
    fn claim(
        &self,
        owner: &str,
        model: &str,
        lease: Duration,
        only: Option<JobId>,
    ) -> impl Future<Output = Result<Option<Lease>, StoreError>> + Send;

    /// Extends a lease; says whether a cancel was requested.
    fn heartbeat(
        &self,
        lease: &Lease,
        extend: Duration,
    ) -> impl Future<Output = Result<bool, StoreError>> + Send;

    /// Appends an event for the attempt holding `lease`.
    fn append(
        &self,
        lease: &Lease,
        kind: &str,
        data: &serde_json::Value,
    ) -> impl Future<Output = Result<(), StoreError>> + Send;

    /// Saves a shape under `name` for the attempt holding `lease`.
    fn save_shape(
        &self,
        lease: &Lease,
        name: &str,
        sha256: &str,
        bytes: &[u8],
    ) -> impl Future<Output = Result<(), StoreError>> + Send;

    /// The newest shape named `name` saved by a succeeded job, or by job `by` itself.
    fn load_shape(
        &self,
        name: &str,
        by: JobId,
    ) -> impl Future<Output = Result<Option<(ShapeRow, Vec<u8>)>, StoreError>> + Send;

    /// Ends an attempt. For success, `publish` moves the staged files into place; it runs
    /// while the store holds the write lock, after the fencing token was checked.
    fn finish(
        &self,
        lease: &Lease,
        finish: Finish,
        publish: Box<dyn FnOnce() -> std::io::Result<()> + Send>,
    ) -> impl Future<Output = Result<(), StoreError>> + Send;

    /// Cancels a queued job at once, or asks a running one to stop.
    fn cancel(&self, id: JobId) -> impl Future<Output = Result<Job, StoreError>> + Send;

    /// Queues a failed or cancelled job again.
    fn retry(&self, id: JobId) -> impl Future<Output = Result<Job, StoreError>> + Send;

    /// One job.
    fn get(&self, id: JobId) -> impl Future<Output = Result<Option<Job>, StoreError>> + Send;

    /// Jobs matching `filter`, newest first.
    fn list(&self, filter: &JobFilter)
    -> impl Future<Output = Result<Vec<Job>, StoreError>> + Send;

    /// Jobs with this fingerprint, newest first.
    fn by_fingerprint(
        &self,
        fingerprint: &str,
    ) -> impl Future<Output = Result<Vec<Job>, StoreError>> + Send;

    /// Events of a job after event `after`, oldest first.
    fn events(
        &self,
        id: JobId,
        after: i64,
    ) -> impl Future<Output = Result<Vec<Event>, StoreError>> + Send;

    /// At most `limit` events of any job after event `after`, oldest first: the feed a
    /// dashboard follows.
    fn events_after(
        &self,
        after: i64,
        limit: i64,
    ) -> impl Future<Output = Result<Vec<Event>, StoreError>> + Send;

    /// The newest event's id (0 when there is none): where a feed that starts now begins.
    fn last_event_id(&self) -> impl Future<Output = Result<i64, StoreError>> + Send;

    /// Published artifacts of a job.
    fn artifacts(
        &self,
        id: JobId,
    ) -> impl Future<Output = Result<Vec<ArtifactRow>, StoreError>> + Send;

    /// Published artifacts whose name, path or SHA-256 is `key`.
    fn find_artifacts(
        &self,
        key: &str,
    ) -> impl Future<Output = Result<Vec<ArtifactRow>, StoreError>> + Send;

    /// The saved shape with these bytes (SHA-256), newest first.
    fn find_shape(
        &self,
        sha256: &str,
    ) -> impl Future<Output = Result<Option<ShapeRow>, StoreError>> + Send;

    /// The newest shape named `name` saved by a succeeded job.
    fn shape_named(
        &self,
        name: &str,
    ) -> impl Future<Output = Result<Option<ShapeRow>, StoreError>> + Send;

    /// The newest shape of each name saved by a succeeded job, newest first, at most `limit`.
    fn saved_shapes(
        &self,
        limit: i64,
    ) -> impl Future<Output = Result<Vec<ShapeRow>, StoreError>> + Send;

    /// The input files a job was submitted with (path, SHA-256).
    fn inputs(
        &self,
        id: JobId,
    ) -> impl Future<Output = Result<Vec<(String, String)>, StoreError>> + Send;

    /// Jobs per state, every state listed, and the queued jobs due now (the queue's depth).
    fn state_counts(
        &self,
    ) -> impl Future<Output = Result<(Vec<(JobState, i64)>, i64), StoreError>> + Send;
}
