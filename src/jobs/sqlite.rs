//! [`SqliteStore`]: the embedded [`JobStore`]: one SQLite file in WAL mode, migrations from
//! `migrations/`, every write through a single connection, reads through a small pool.
//!
//! Lock waits between processes (a daemon and a CLI on the same file) go through SQLite's busy
//! handler with a 5-second budget, and a write transaction that still finds the file busy is
//! retried with backoff; transactions that read then write start with `BEGIN IMMEDIATE`, so they
//! take the write lock up front and never fail half-way on upgrade.

use super::shared::{
    Clock, JOB_COLUMNS, artifact_from_row, events_from_rows, expired_for_good, fenced,
    finish_attempt, job_from_row, ms, reap_sql, reaped_from_row, remove_staging_of, shape_from_row,
    shape_where, shared_reads,
};
use super::{
    ArtifactRow, Event, Finish, Job, JobFilter, JobId, JobState, JobStore, Lease, MAX_ATTEMPTS,
    NewJob, ShapeRow, StoreError, Submitted,
};
use serde_json::{Value, json};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use sqlx::{Row, SqliteConnection};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The embedded job store.
#[derive(Clone, Debug)]
pub struct SqliteStore {
    pub(super) writer: SqlitePool,
    pub(super) reader: SqlitePool,
    file: PathBuf,
    data_dir: PathBuf,
    /// First retry delay after a retryable failure (doubles per attempt).
    backoff: Duration,
    /// Where the time comes from.
    pub(super) clock: Clock,
}

/// Appends a store-written event inside an open transaction.
async fn store_event(
    conn: &mut SqliteConnection,
    at_ms: i64,
    job: JobId,
    fence: i64,
    kind: &str,
    data: &Value,
) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT INTO events (job_id, fence, at_ms, kind, data) VALUES (?, ?, ?, ?, ?)")
        .bind(job)
        .bind(fence)
        .bind(at_ms)
        .bind(kind)
        .bind(data.to_string())
        .execute(conn)
        .await?;
    Ok(())
}

impl SqliteStore {
    /// Opens (creating if needed) `DATA_DIR/spaghetti.db` and applies the migrations.
    pub async fn open(data_dir: &Path) -> Result<Self, StoreError> {
        Self::open_file(&data_dir.join("spaghetti.db"), data_dir).await
    }

    /// Opens (creating if needed) the database `file` and applies the migrations, with
    /// `data_dir` as the artifact root. The folder is made absolute, so the paths the store
    /// records (job folders, artifacts) name the same files from any working directory.
    pub async fn open_file(file: &Path, data_dir: &Path) -> Result<Self, StoreError> {
        let data_dir = &std::path::absolute(data_dir)?;
        std::fs::create_dir_all(data_dir)?;
        let file = std::path::absolute(file)?;
        if let Some(parent) = file.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let options = SqliteConnectOptions::new()
            .filename(&file)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(5))
            .foreign_keys(true);
        let writer = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options.clone())
            .await?;
        sqlx::migrate!("./migrations/sqlite").run(&writer).await?;
        let reader = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options.read_only(true))
            .await?;
        Ok(Self {
            writer,
            reader,
            file,
            data_dir: data_dir.to_path_buf(),
            backoff: Duration::from_secs(2),
            clock: Clock::system(),
        })
    }

    /// The data folder (default job outputs, replays, archives).
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// Sets the first retry delay.
    pub fn with_backoff(mut self, backoff: Duration) -> Self {
        self.backoff = backoff;
        self
    }

    /// Reads the time from `clock` (tests use a manual one).
    pub fn with_clock(mut self, clock: Clock) -> Self {
        self.clock = clock;
        self
    }

    async fn job_in(conn: &mut SqliteConnection, id: JobId) -> Result<Option<Job>, StoreError> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?");
        let row = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .fetch_optional(conn)
            .await?;
        Ok(row.as_ref().map(job_from_row).transpose()?)
    }

    shape_where!(reader);

    /// Starts a write transaction, retrying while another process holds the write lock past
    /// the busy handler's budget (SQLITE_BUSY), with growing pauses.
    pub(super) async fn begin(
        &self,
    ) -> Result<sqlx::Transaction<'static, sqlx::Sqlite>, StoreError> {
        let mut pause = Duration::from_millis(50);
        for _ in 0..5 {
            match self.writer.begin_with("BEGIN IMMEDIATE").await {
                Err(sqlx::Error::Database(e))
                    if e.code().is_some_and(|c| c == "5" || c == "517") =>
                {
                    tracing::warn!("job store busy; retrying in {pause:?}");
                    tokio::time::sleep(pause).await;
                    pause *= 2;
                }
                other => return Ok(other?),
            }
        }
        Ok(self.writer.begin_with("BEGIN IMMEDIATE").await?)
    }

    /// A write transaction, for [`prune`](Self::prune) (SQLite has one writer anyway).
    pub(super) async fn begin_exclusive(
        &self,
    ) -> Result<sqlx::Transaction<'static, sqlx::Sqlite>, StoreError> {
        self.begin().await
    }

    /// Bytes of the database file and its write-ahead log.
    pub(super) async fn store_bytes(&self) -> Result<u64, StoreError> {
        let mut wal = self.file.clone().into_os_string();
        wal.push("-wal");
        Ok([self.file.as_os_str(), &wal]
            .iter()
            .filter_map(|f| std::fs::metadata(f).ok())
            .map(|m| m.len())
            .sum())
    }

    /// Shrinks the file to its rows: checkpoints the log, vacuums, truncates the log.
    pub(super) async fn reclaim(&self) -> Result<(), StoreError> {
        for step in [
            "PRAGMA wal_checkpoint(TRUNCATE)",
            "VACUUM",
            "PRAGMA wal_checkpoint(TRUNCATE)",
        ] {
            sqlx::query(step).execute(&self.writer).await?;
        }
        Ok(())
    }

    /// Checks, inside a transaction, that `lease` still holds its job.
    async fn check_fence(conn: &mut SqliteConnection, lease: &Lease) -> Result<(), StoreError> {
        let held =
            sqlx::query("SELECT 1 FROM jobs WHERE id = ? AND fence = ? AND state = 'running'")
                .bind(lease.job.id)
                .bind(lease.fence)
                .fetch_optional(conn)
                .await?;
        held.map(drop).ok_or(StoreError::LeaseLost(lease.job.id))
    }
}

impl JobStore for SqliteStore {
    async fn submit(&self, new: &NewJob) -> Result<Submitted, StoreError> {
        if !(1..=MAX_ATTEMPTS).contains(&new.max_attempts) {
            return Err(StoreError::Invalid(format!(
                "max_attempts {} must lie in 1..={MAX_ATTEMPTS}",
                new.max_attempts
            )));
        }
        let mut tx = self.begin().await?;
        if let Some(key) = &new.idempotency_key {
            let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE idempotency_key = ?");
            if let Some(row) = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(key)
                .fetch_optional(&mut *tx)
                .await?
            {
                let job = job_from_row(&row)?;
                tx.commit().await?;
                let same = job.fingerprint == new.fingerprint
                    && job.recipe_name == new.recipe_name
                    && job.priority == new.priority
                    && job.max_attempts == new.max_attempts;
                if !same {
                    return Err(StoreError::KeyReused {
                        key: key.clone(),
                        job: job.id,
                    });
                }
                return Ok(Submitted {
                    job,
                    created: false,
                });
            }
        }
        let now = self.clock.now_ms();
        let id: JobId = sqlx::query(
            "INSERT INTO jobs (recipe_name, recipe_text, params, model_id, input_roots, \
             output_dir, fingerprint, idempotency_key, priority, max_attempts, run_after_ms, \
             pipeline, replay_of, created_ms) \
             VALUES (?, ?, ?, ?, ?, '', ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(&new.recipe_name)
        .bind(&new.recipe_text)
        .bind(Value::Object(new.params.clone()).to_string())
        .bind(&new.model_id)
        .bind(json!(new.input_roots).to_string())
        .bind(&new.fingerprint)
        .bind(&new.idempotency_key)
        .bind(new.priority)
        .bind(new.max_attempts)
        .bind(now)
        .bind(&new.pipeline)
        .bind(new.replay_of)
        .bind(now)
        .fetch_one(&mut *tx)
        .await?
        .try_get("id")?;
        let output = new
            .output_dir
            .clone()
            .unwrap_or_else(|| self.data_dir.join("jobs").join(id.to_string()));
        sqlx::query("UPDATE jobs SET output_dir = ? WHERE id = ?")
            .bind(output.to_string_lossy().into_owned())
            .bind(id)
            .execute(&mut *tx)
            .await?;
        for (path, sha) in &new.inputs {
            sqlx::query("INSERT OR IGNORE INTO job_inputs (job_id, path, sha256) VALUES (?, ?, ?)")
                .bind(id)
                .bind(path)
                .bind(sha)
                .execute(&mut *tx)
                .await?;
        }
        store_event(
            &mut tx,
            self.clock.now_ms(),
            id,
            0,
            "state",
            &json!({ "state": "queued" }),
        )
        .await?;
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        tx.commit().await?;
        Ok(Submitted { job, created: true })
    }

    async fn claim(
        &self,
        owner: &str,
        model: &str,
        lease: Duration,
        only: Option<JobId>,
    ) -> Result<Option<Lease>, StoreError> {
        let now = self.clock.now_ms();
        let mut tx = self.begin().await?;
        let mut reaped = Vec::new();
        let rows = sqlx::query(sqlx::AssertSqlSafe(reap_sql(&expired_for_good())))
            .bind(now)
            .fetch_all(&mut *tx)
            .await?;
        for r in &rows {
            let (id, fence, folder, data) = reaped_from_row(r)?;
            store_event(&mut tx, now, id, fence, "state", &data).await?;
            reaped.push((id, folder));
        }
        // Before the commit, so that a job seen ended has no staging folder left; should the
        // commit fail, the next claim reaps the job again and removing is idempotent.
        remove_staging_of(&reaped);
        let picked: Option<SqliteRow> = sqlx::query(
            "SELECT id, state FROM jobs WHERE cancel_requested = 0 AND (?2 IS NULL OR id = ?2) \
             AND model_id = ?3 AND ((state = 'queued' AND run_after_ms <= ?1) \
                  OR (state = 'running' AND lease_until_ms < ?1)) \
             ORDER BY priority DESC, id LIMIT 1",
        )
        .bind(now)
        .bind(only)
        .bind(model)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(picked) = picked else {
            tx.commit().await?;
            return Ok(None);
        };
        let (id, was): (JobId, String) = (picked.try_get("id")?, picked.try_get("state")?);
        sqlx::query(
            "UPDATE jobs SET state = 'running', fence = fence + 1, attempts = attempts + 1, \
             crashes = crashes + (state = 'running'), lease_owner = ?, lease_until_ms = ?, \
             started_ms = ?, finished_ms = NULL WHERE id = ?",
        )
        .bind(owner)
        .bind(now + ms(lease))
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        // Shapes saved by an attempt that never finished are not part of any result.
        sqlx::query("DELETE FROM shapes WHERE job_id = ? AND fence < ?")
            .bind(id)
            .bind(job.fence)
            .execute(&mut *tx)
            .await?;
        let data = json!({
            "state": "running",
            "attempt": job.attempts,
            "worker": owner,
            "took_over": was == "running",
        });
        store_event(&mut tx, self.clock.now_ms(), id, job.fence, "state", &data).await?;
        tx.commit().await?;
        Ok(Some(Lease {
            fence: job.fence,
            job,
            owner: owner.into(),
        }))
    }

    async fn heartbeat(&self, lease: &Lease, extend: Duration) -> Result<bool, StoreError> {
        let row = sqlx::query(
            "UPDATE jobs SET lease_until_ms = ? WHERE id = ? AND fence = ? AND state = 'running' \
             RETURNING cancel_requested",
        )
        .bind(self.clock.now_ms() + ms(extend))
        .bind(lease.job.id)
        .bind(lease.fence)
        .fetch_optional(&self.writer)
        .await?;
        match row {
            Some(r) => Ok(r.try_get::<i64, _>("cancel_requested")? != 0),
            None => Err(StoreError::LeaseLost(lease.job.id)),
        }
    }

    async fn append(&self, lease: &Lease, kind: &str, data: &Value) -> Result<(), StoreError> {
        let done = sqlx::query(
            "INSERT INTO events (job_id, fence, at_ms, kind, data) \
             SELECT ?1, ?2, ?3, ?4, ?5 WHERE EXISTS \
             (SELECT 1 FROM jobs WHERE id = ?1 AND fence = ?2 AND state = 'running')",
        )
        .bind(lease.job.id)
        .bind(lease.fence)
        .bind(self.clock.now_ms())
        .bind(kind)
        .bind(data.to_string())
        .execute(&self.writer)
        .await?;
        fenced(done.rows_affected(), lease)
    }

    async fn save_shape(
        &self,
        lease: &Lease,
        name: &str,
        sha256: &str,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        let done = sqlx::query(
            "INSERT INTO shapes (name, job_id, fence, sha256, data, created_ms) \
             SELECT ?1, ?2, ?3, ?4, ?5, ?6 WHERE EXISTS \
             (SELECT 1 FROM jobs WHERE id = ?2 AND fence = ?3 AND state = 'running')",
        )
        .bind(name)
        .bind(lease.job.id)
        .bind(lease.fence)
        .bind(sha256)
        .bind(bytes)
        .bind(self.clock.now_ms())
        .execute(&self.writer)
        .await?;
        fenced(done.rows_affected(), lease)
    }

    async fn finish(
        &self,
        lease: &Lease,
        finish: Finish,
        publish: Box<dyn FnOnce() -> std::io::Result<()> + Send>,
    ) -> Result<(), StoreError> {
        let id = lease.job.id;
        let now = self.clock.now_ms();
        let mut tx = self.begin().await?;
        Self::check_fence(&mut tx, lease).await?;
        let data = finish_attempt!(tx, lease, finish, publish, now, self.backoff);
        store_event(
            &mut tx,
            self.clock.now_ms(),
            id,
            lease.fence,
            "state",
            &data,
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn cancel(&self, id: JobId) -> Result<Job, StoreError> {
        let mut tx = self.begin().await?;
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        match job.state {
            JobState::Queued => {
                sqlx::query(
                    "UPDATE jobs SET state = 'cancelled', cancel_requested = 1, finished_ms = ? \
                     WHERE id = ?",
                )
                .bind(self.clock.now_ms())
                .bind(id)
                .execute(&mut *tx)
                .await?;
                store_event(
                    &mut tx,
                    self.clock.now_ms(),
                    id,
                    0,
                    "state",
                    &json!({ "state": "cancelled" }),
                )
                .await?;
            }
            JobState::Running => {
                sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = ?")
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                store_event(
                    &mut tx,
                    self.clock.now_ms(),
                    id,
                    0,
                    "cancel_requested",
                    &json!({}),
                )
                .await?;
            }
            s => {
                return Err(StoreError::WrongState {
                    id,
                    state: s.as_str(),
                    why: "only queued or running jobs can be cancelled",
                });
            }
        }
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        tx.commit().await?;
        Ok(job)
    }

    async fn retry(&self, id: JobId) -> Result<Job, StoreError> {
        let mut tx = self.begin().await?;
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        if !matches!(job.state, JobState::Failed | JobState::Cancelled) {
            return Err(StoreError::WrongState {
                id,
                state: job.state.as_str(),
                why: "only failed or cancelled jobs can be retried",
            });
        }
        sqlx::query(
            "UPDATE jobs SET state = 'queued', cancel_requested = 0, run_after_ms = ?, \
             finished_ms = NULL, max_attempts = MAX(max_attempts, attempts + 1) WHERE id = ?",
        )
        .bind(self.clock.now_ms())
        .bind(id)
        .execute(&mut *tx)
        .await?;
        store_event(
            &mut tx,
            self.clock.now_ms(),
            id,
            0,
            "state",
            &json!({ "state": "queued", "reason": "retry" }),
        )
        .await?;
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        tx.commit().await?;
        Ok(job)
    }

    shared_reads!(reader);
}
