//! [`PgStore`]: the [`JobStore`] on PostgreSQL, for a daemon and workers on many hosts sharing
//! one database. Migrations from `migrations/postgres`; the same tables, states and rules as
//! [`SqliteStore`](super::SqliteStore).
//!
//! Where SQLite serialises every write behind one lock, here rows are locked: a claim picks its
//! job with `FOR UPDATE SKIP LOCKED` in the statement that takes it, so claimers never wait on
//! one another; a finish locks its job's row, checks the fence and publishes under that lock;
//! fenced writes share-lock the row they check, so a takeover waits for them or they see it.
//! Event ids must also be committed in order (a feed that reads "after id N" would otherwise
//! skip an event whose transaction committed late): a transaction appends its events last,
//! under one transaction-scoped advisory lock held to its commit. It takes its row locks
//! before that lock, and never `FOR UPDATE` (which would block the foreign-key checks of the
//! event inserts), so no two transactions can wait on each other across it.

use super::shared::{
    Clock, Columns, JOB_COLUMNS, artifact_from_row, events_from_rows, expired_for_good, fenced,
    finish_attempt, job_from_row, ms, reap_sql, reaped_from_row, remove_staging_of, shape_from_row,
    shape_where, shared_reads,
};

use super::{
    ArtifactRow, Event, Finish, Job, JobFilter, JobId, JobState, JobStore, Lease, MAX_ATTEMPTS,
    MAX_CRASHES, NewJob, ShapeRow, StoreError, Submitted,
};
use serde_json::{Value, json};
use sqlx::postgres::{PgConnectOptions, PgConnection, PgPool, PgPoolOptions};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

/// The advisory lock that orders event appends (any constant shared by every process).
const EVENT_ORDER_LOCK: i64 = 0x5350_4147_4854_5449;

/// The job store on PostgreSQL.
#[derive(Clone, Debug)]
pub struct PgStore {
    pool: PgPool,
    data_dir: PathBuf,
    /// First retry delay after a retryable failure (doubles per attempt).
    backoff: Duration,
    /// Where the time comes from.
    pub(super) clock: Clock,
}

/// A store-written event: job, fence, kind, data.
type StoreEvent = (JobId, i64, &'static str, Value);

/// Appends the events of an open transaction, its last writes: under the event order lock,
/// held to its commit. One statement takes the lock and inserts them, so the lock is held for
/// two round trips (this and the commit): every event-writing transaction passes through it.
async fn append_events<K: AsRef<str>>(
    conn: &mut PgConnection,
    at_ms: i64,
    events: &[(JobId, i64, K, Value)],
) -> Result<(), sqlx::Error> {
    let jobs: Vec<JobId> = events.iter().map(|e| e.0).collect();
    let fences: Vec<i64> = events.iter().map(|e| e.1).collect();
    let kinds: Vec<&str> = events.iter().map(|e| e.2.as_ref()).collect();
    let data: Vec<String> = events.iter().map(|e| e.3.to_string()).collect();
    sqlx::query(
        "INSERT INTO events (job_id, fence, at_ms, kind, data) \
         SELECT e.job_id, e.fence, $2, e.kind, e.data \
         FROM (SELECT pg_advisory_xact_lock($1)) AS ordered, \
         UNNEST($3::BIGINT[], $4::BIGINT[], $5::TEXT[], $6::TEXT[]) WITH ORDINALITY \
         AS e(job_id, fence, kind, data, n) ORDER BY e.n",
    )
    .bind(EVENT_ORDER_LOCK)
    .bind(at_ms)
    .bind(jobs)
    .bind(fences)
    .bind(kinds)
    .bind(data)
    .execute(conn)
    .await?;
    Ok(())
}

/// Creates the empty database `name` (lowercase letters, digits, `_`) on the server `url` names
/// (connecting to `url`'s own database) and returns the new database's URL: a fresh store for
/// a benchmark or a test.
pub async fn create_database(url: &str, name: &str) -> Result<String, StoreError> {
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
    {
        return Err(StoreError::Invalid(format!(
            "database name '{name}': use lowercase letters, digits and '_'"
        )));
    }
    let admin = PgPoolOptions::new()
        .max_connections(1)
        .connect_with(PgConnectOptions::from_str(url)?)
        .await?;
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .execute(&admin)
        .await?;
    admin.close().await;
    let (base, query) = url
        .split_once('?')
        .map_or((url, None), |(b, q)| (b, Some(q)));
    let authority = base.find("://").map_or(0, |i| i + 3);
    let server = match base[authority..].find('/') {
        Some(slash) => &base[..authority + slash],
        None => base,
    };
    Ok(match query {
        Some(q) => format!("{server}/{name}?{q}"),
        None => format!("{server}/{name}"),
    })
}

/// Drops the database `name` that [`create_database`] made on the server `url` names, closing
/// its connections.
pub async fn drop_database(url: &str, name: &str) -> Result<(), StoreError> {
    let admin = PgPoolOptions::new()
        .max_connections(1)
        .connect_with(PgConnectOptions::from_str(url)?)
        .await?;
    let quoted = name.replace('"', "\"\"");
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "DROP DATABASE IF EXISTS \"{quoted}\" WITH (FORCE)"
    )))
    .execute(&admin)
    .await?;
    admin.close().await;
    Ok(())
}

impl PgStore {
    /// Connects to `url` (`postgres://user@host/db`, or with `?host=/socket/dir`) and applies
    /// the migrations. `data_dir` is the artifact root: default job folders go under
    /// `DATA_DIR/jobs/ID`, so every process sharing the database must mount it at that path.
    pub async fn open(url: &str, data_dir: &Path) -> Result<Self, StoreError> {
        Self::connect(PgConnectOptions::from_str(url)?, data_dir).await
    }

    /// [`PgStore::open`] with the connection already described.
    pub async fn connect(options: PgConnectOptions, data_dir: &Path) -> Result<Self, StoreError> {
        let data_dir = std::path::absolute(data_dir)?;
        std::fs::create_dir_all(&data_dir)?;
        let pool = PgPoolOptions::new()
            .max_connections(8)
            .acquire_timeout(Duration::from_secs(10))
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        Ok(Self {
            pool,
            data_dir,
            backoff: Duration::from_secs(2),
            clock: Clock::system(),
        })
    }

    /// The artifact root.
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// The connection pool (for maintenance and tests that look past the store).
    pub fn pool(&self) -> &PgPool {
        &self.pool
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

    async fn job_in(conn: &mut PgConnection, id: JobId) -> Result<Option<Job>, StoreError> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .fetch_optional(conn)
            .await?;
        Ok(row.as_ref().map(job_from_row).transpose()?)
    }

    /// Locks job `id`'s row for the rest of the transaction and reads it.
    async fn lock_job(conn: &mut PgConnection, id: JobId) -> Result<Job, StoreError> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1 FOR NO KEY UPDATE");
        let row = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .fetch_optional(conn)
            .await?;
        row.as_ref()
            .map(job_from_row)
            .transpose()?
            .ok_or(StoreError::NoSuchJob(id))
    }

    shape_where!(pool);

    /// A transaction no other write to `jobs` runs beside, for [`prune`](Self::prune): it
    /// reads every job to decide what goes, so a retry or claim must not slip in between.
    /// Readers and event appends of running jobs go on.
    pub(super) async fn begin_exclusive(
        &self,
    ) -> Result<sqlx::Transaction<'static, sqlx::Postgres>, StoreError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("LOCK TABLE jobs IN SHARE ROW EXCLUSIVE MODE")
            .execute(&mut *tx)
            .await?;
        Ok(tx)
    }

    /// Bytes of the job tables with their indexes and TOAST.
    pub(super) async fn store_bytes(&self) -> Result<u64, StoreError> {
        let bytes: i64 = sqlx::query_scalar(
            "SELECT CAST(SUM(pg_total_relation_size(c.oid)) AS BIGINT) FROM pg_class c \
             JOIN pg_namespace n ON n.oid = c.relnamespace \
             WHERE n.nspname = current_schema() AND c.relkind = 'r'",
        )
        .fetch_one(&self.pool)
        .await?;
        Ok(bytes.max(0) as u64)
    }

    /// Vacuums the job tables, so removed rows' space is reused (PostgreSQL keeps the files'
    /// size; `VACUUM FULL` would shrink them behind an exclusive lock).
    pub(super) async fn reclaim(&self) -> Result<(), StoreError> {
        sqlx::raw_sql("VACUUM jobs, events, artifacts, shapes, job_inputs")
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Ends the attempts of [`expired_for_good`] (skipping rows another transaction holds).
    /// Returns their folders and events.
    async fn reap(
        conn: &mut PgConnection,
        now: i64,
    ) -> Result<(Vec<(JobId, PathBuf)>, Vec<StoreEvent>), StoreError> {
        let target = format!(
            "id IN (SELECT id FROM jobs WHERE {} FOR NO KEY UPDATE SKIP LOCKED)",
            expired_for_good()
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(reap_sql(&target)))
            .bind(now)
            .fetch_all(&mut *conn)
            .await?;
        let (mut reaped, mut events) = (Vec::new(), Vec::new());
        for r in &rows {
            let (id, fence, folder, data) = reaped_from_row(r)?;
            events.push((id, fence, "state", data));
            reaped.push((id, folder));
        }
        Ok((reaped, events))
    }
}

impl JobStore for PgStore {
    async fn submit(&self, new: &NewJob) -> Result<Submitted, StoreError> {
        if !(1..=MAX_ATTEMPTS).contains(&new.max_attempts) {
            return Err(StoreError::Invalid(format!(
                "max_attempts {} must lie in 1..={MAX_ATTEMPTS}",
                new.max_attempts
            )));
        }
        let now = self.clock.now_ms();
        let mut tx = self.pool.begin().await?;
        // A concurrent submit with the same key waits here for this one's commit.
        let inserted = sqlx::query(
            "INSERT INTO jobs (recipe_name, recipe_text, params, model_id, input_roots, \
             output_dir, fingerprint, idempotency_key, priority, max_attempts, run_after_ms, \
             pipeline, replay_of, created_ms) \
             VALUES ($1, $2, $3, $4, $5, '', $6, $7, $8, $9, $10, $11, $12, $10) \
             ON CONFLICT (idempotency_key) DO NOTHING RETURNING id",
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
        .fetch_optional(&mut *tx)
        .await?;
        let Some(inserted) = inserted else {
            let key = new.idempotency_key.clone().unwrap_or_default();
            let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE idempotency_key = $1");
            let row = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(&key)
                .fetch_one(&mut *tx)
                .await?;
            let job = job_from_row(&row)?;
            tx.commit().await?;
            let same = job.fingerprint == new.fingerprint
                && job.recipe_name == new.recipe_name
                && job.priority == new.priority
                && job.max_attempts == new.max_attempts;
            if !same {
                return Err(StoreError::KeyReused { key, job: job.id });
            }
            return Ok(Submitted {
                job,
                created: false,
            });
        };
        let id = inserted.int("id")?;
        let output = new
            .output_dir
            .clone()
            .unwrap_or_else(|| self.data_dir.join("jobs").join(id.to_string()));
        sqlx::query("UPDATE jobs SET output_dir = $1 WHERE id = $2")
            .bind(output.to_string_lossy().into_owned())
            .bind(id)
            .execute(&mut *tx)
            .await?;
        for (path, sha) in &new.inputs {
            sqlx::query(
                "INSERT INTO job_inputs (job_id, path, sha256) VALUES ($1, $2, $3) \
                 ON CONFLICT DO NOTHING",
            )
            .bind(id)
            .bind(path)
            .bind(sha)
            .execute(&mut *tx)
            .await?;
        }
        append_events(
            &mut tx,
            now,
            &[(id, 0, "state", json!({ "state": "queued" }))],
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
        let mut tx = self.pool.begin().await?;
        let (reaped, mut events) = Self::reap(&mut tx, now).await?;
        // Before the commit, so that a job seen ended has no staging folder left; should the
        // commit fail, the next claim reaps the job again and removing is idempotent.
        remove_staging_of(&reaped);
        // The job comes back with every column. An expired attempt the reap skipped (another
        // transaction held its row) is not taken over if it should end for good.
        let picked = sqlx::query(
            "WITH picked AS (SELECT id, state FROM jobs WHERE cancel_requested = 0 \
             AND ($2::BIGINT IS NULL OR id = $2) AND model_id = $5 \
             AND ((state = 'queued' AND run_after_ms <= $1) \
                  OR (state = 'running' AND lease_until_ms < $1 AND crashes + 1 < $6 \
                      AND attempts < max_attempts)) \
             ORDER BY priority DESC, id LIMIT 1 FOR NO KEY UPDATE SKIP LOCKED) \
             UPDATE jobs j SET state = 'running', fence = j.fence + 1, \
             attempts = j.attempts + 1, \
             crashes = j.crashes + CASE WHEN picked.state = 'running' THEN 1 ELSE 0 END, \
             lease_owner = $3, lease_until_ms = $4, started_ms = $1, finished_ms = NULL \
             FROM picked WHERE j.id = picked.id RETURNING j.*, picked.state AS was",
        )
        .bind(now)
        .bind(only)
        .bind(owner)
        .bind(now + ms(lease))
        .bind(model)
        .bind(MAX_CRASHES)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(picked) = picked else {
            if !events.is_empty() {
                append_events(&mut tx, now, &events).await?;
            }
            tx.commit().await?;
            return Ok(None);
        };
        let (job, was) = (job_from_row(&picked)?, picked.text("was")?);
        let id = job.id;
        // Shapes saved by an attempt that never finished are not part of any result (a first
        // attempt has none).
        if job.attempts > 1 {
            sqlx::query("DELETE FROM shapes WHERE job_id = $1 AND fence < $2")
                .bind(id)
                .bind(job.fence)
                .execute(&mut *tx)
                .await?;
        }
        let data = json!({
            "state": "running",
            "attempt": job.attempts,
            "worker": owner,
            "took_over": was == "running",
        });
        events.push((id, job.fence, "state", data));
        append_events(&mut tx, now, &events).await?;
        tx.commit().await?;
        Ok(Some(Lease {
            fence: job.fence,
            job,
            owner: owner.into(),
        }))
    }

    async fn heartbeat(&self, lease: &Lease, extend: Duration) -> Result<bool, StoreError> {
        let row = sqlx::query(
            "UPDATE jobs SET lease_until_ms = $1 WHERE id = $2 AND fence = $3 \
             AND state = 'running' RETURNING cancel_requested",
        )
        .bind(self.clock.now_ms() + ms(extend))
        .bind(lease.job.id)
        .bind(lease.fence)
        .fetch_optional(&self.pool)
        .await?;
        match row {
            Some(r) => Ok(r.int("cancel_requested")? != 0),
            None => Err(StoreError::LeaseLost(lease.job.id)),
        }
    }

    async fn append(&self, lease: &Lease, kind: &str, data: &Value) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        let held = sqlx::query(
            "SELECT 1 FROM jobs WHERE id = $1 AND fence = $2 AND state = 'running' FOR SHARE",
        )
        .bind(lease.job.id)
        .bind(lease.fence)
        .fetch_optional(&mut *tx)
        .await?;
        if held.is_none() {
            return Err(StoreError::LeaseLost(lease.job.id));
        }
        let event = (lease.job.id, lease.fence, kind, data.clone());
        append_events(&mut tx, self.clock.now_ms(), &[event]).await?;
        tx.commit().await?;
        Ok(())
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
             SELECT $1, $2, $3, $4, $5, $6 WHERE EXISTS \
             (SELECT 1 FROM jobs WHERE id = $2 AND fence = $3 AND state = 'running' FOR SHARE)",
        )
        .bind(name)
        .bind(lease.job.id)
        .bind(lease.fence)
        .bind(sha256)
        .bind(bytes)
        .bind(self.clock.now_ms())
        .execute(&self.pool)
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
        let mut tx = self.pool.begin().await?;
        let held = Self::lock_job(&mut tx, id).await?;
        if held.fence != lease.fence || held.state != JobState::Running {
            return Err(StoreError::LeaseLost(id));
        }
        let data = finish_attempt!(tx, lease, finish, publish, now, self.backoff);
        append_events(&mut tx, now, &[(id, lease.fence, "state", data)]).await?;
        tx.commit().await?;
        Ok(())
    }

    async fn cancel(&self, id: JobId) -> Result<Job, StoreError> {
        let now = self.clock.now_ms();
        let mut tx = self.pool.begin().await?;
        let job = Self::lock_job(&mut tx, id).await?;
        match job.state {
            JobState::Queued => {
                sqlx::query(
                    "UPDATE jobs SET state = 'cancelled', cancel_requested = 1, \
                     finished_ms = $1 WHERE id = $2",
                )
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                let data = json!({ "state": "cancelled" });
                append_events(&mut tx, now, &[(id, 0, "state", data)]).await?;
            }
            JobState::Running => {
                sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = $1")
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                append_events(&mut tx, now, &[(id, 0, "cancel_requested", json!({}))]).await?;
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
        let now = self.clock.now_ms();
        let mut tx = self.pool.begin().await?;
        let job = Self::lock_job(&mut tx, id).await?;
        if !matches!(job.state, JobState::Failed | JobState::Cancelled) {
            return Err(StoreError::WrongState {
                id,
                state: job.state.as_str(),
                why: "only failed or cancelled jobs can be retried",
            });
        }
        sqlx::query(
            "UPDATE jobs SET state = 'queued', cancel_requested = 0, run_after_ms = $1, \
             finished_ms = NULL, max_attempts = GREATEST(max_attempts, attempts + 1) \
             WHERE id = $2",
        )
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        let data = json!({ "state": "queued", "reason": "retry" });
        append_events(&mut tx, now, &[(id, 0, "state", data)]).await?;
        let job = Self::job_in(&mut tx, id)
            .await?
            .ok_or(StoreError::NoSuchJob(id))?;
        tx.commit().await?;
        Ok(job)
    }

    shared_reads!(pool);
}
