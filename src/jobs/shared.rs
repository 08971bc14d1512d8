//! What both stores share: their clock, rows decoded into jobs, events, artifacts and shapes
//! (both schemas keep the same columns with the same meanings: JSON as text, flags as 0 or 1,
//! times in milliseconds, so one decoder per record serves SQLite and PostgreSQL alike), the
//! rules for expired leases, and the SQL text both read (`$N` parameters).

use super::{ArtifactRow, Event, Job, JobId, JobState, Lease, MAX_CRASHES, ShapeRow, StoreError};
use serde_json::Value;
use sqlx::Row;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Where the store reads the time: every lease, deadline, backoff and timestamp comes from
/// it, so tests of expiry and backoff move a [`Clock::manual`] instead of sleeping.
#[derive(Clone, Debug, Default)]
pub struct Clock(Option<Arc<AtomicI64>>);

impl Clock {
    /// The system clock.
    pub fn system() -> Self {
        Self(None)
    }

    /// A clock that stands at `at_ms` until [`Clock::advance`] moves it.
    pub fn manual(at_ms: i64) -> Self {
        Self(Some(Arc::new(AtomicI64::new(at_ms))))
    }

    /// Milliseconds since the Unix epoch.
    pub fn now_ms(&self) -> i64 {
        match &self.0 {
            Some(t) => t.load(Ordering::SeqCst),
            None => SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as i64),
        }
    }

    /// Moves a manual clock on by `by` (every copy of it sees the change).
    ///
    /// # Panics
    /// On the system clock, which only time moves.
    pub fn advance(&self, by: Duration) {
        let t = self
            .0
            .as_ref()
            .expect("only a manual clock can be advanced");
        t.fetch_add(ms(by), Ordering::SeqCst);
    }
}

pub(super) fn ms(d: Duration) -> i64 {
    d.as_millis() as i64
}

/// Removes what the killed last attempts of jobs the store is ending left in their output
/// folders (no attempt will come to clean it up).
pub(super) fn remove_staging_of(reaped: &[(JobId, PathBuf)]) {
    for (id, dir) in reaped {
        if let Err(e) = super::staging::remove_stale_staging(dir, *id) {
            tracing::warn!(job = id, "removing its staging folder: {e}");
        }
    }
}

/// The columns of `jobs` every job read selects.
pub(super) const JOB_COLUMNS: &str = "id, recipe_name, recipe_text, params, model_id, \
    input_roots, output_dir, fingerprint, idempotency_key, priority, state, attempts, \
    max_attempts, crashes, fence, cancel_requested, error, pipeline, replay_of, created_ms, \
    started_ms, finished_ms";

/// The column reads the decoders need, on a row of either database.
pub(super) trait Columns {
    fn text(&self, name: &str) -> Result<String, sqlx::Error>;
    fn text_or_null(&self, name: &str) -> Result<Option<String>, sqlx::Error>;
    fn int(&self, name: &str) -> Result<i64, sqlx::Error>;
    fn int_or_null(&self, name: &str) -> Result<Option<i64>, sqlx::Error>;
    fn bytes(&self, name: &str) -> Result<Vec<u8>, sqlx::Error>;
}

macro_rules! columns {
    ($row:ty) => {
        impl Columns for $row {
            fn text(&self, name: &str) -> Result<String, sqlx::Error> {
                self.try_get(name)
            }
            fn text_or_null(&self, name: &str) -> Result<Option<String>, sqlx::Error> {
                self.try_get(name)
            }
            fn int(&self, name: &str) -> Result<i64, sqlx::Error> {
                self.try_get(name)
            }
            fn int_or_null(&self, name: &str) -> Result<Option<i64>, sqlx::Error> {
                self.try_get(name)
            }
            fn bytes(&self, name: &str) -> Result<Vec<u8>, sqlx::Error> {
                self.try_get(name)
            }
        }
    };
}

columns!(sqlx::sqlite::SqliteRow);
columns!(sqlx::postgres::PgRow);

fn json_column(row: &impl Columns, name: &str) -> Result<Value, sqlx::Error> {
    serde_json::from_str(&row.text(name)?).map_err(|e| sqlx::Error::Decode(Box::new(e)))
}

pub(super) fn job_from_row(row: &impl Columns) -> Result<Job, sqlx::Error> {
    let state = row.text("state")?;
    let params = match json_column(row, "params")? {
        Value::Object(m) => m,
        _ => serde_json::Map::new(),
    };
    let roots: Vec<PathBuf> = serde_json::from_value(json_column(row, "input_roots")?)
        .map_err(|e| sqlx::Error::Decode(Box::new(e)))?;
    Ok(Job {
        id: row.int("id")?,
        recipe_name: row.text("recipe_name")?,
        recipe_text: row.text("recipe_text")?,
        params,
        model_id: row.text("model_id")?,
        input_roots: roots,
        output_dir: PathBuf::from(row.text("output_dir")?),
        fingerprint: row.text("fingerprint")?,
        idempotency_key: row.text_or_null("idempotency_key")?,
        priority: row.int("priority")?,
        state: JobState::parse(&state)
            .ok_or_else(|| sqlx::Error::Decode(format!("unknown job state {state}").into()))?,
        attempts: row.int("attempts")?,
        max_attempts: row.int("max_attempts")?,
        crashes: row.int("crashes")?,
        fence: row.int("fence")?,
        cancel_requested: row.int("cancel_requested")? != 0,
        error: row
            .text_or_null("error")?
            .map(|e| serde_json::from_str(&e).unwrap_or(Value::String(e))),
        pipeline: row.text_or_null("pipeline")?,
        replay_of: row.int_or_null("replay_of")?,
        created_ms: row.int("created_ms")?,
        started_ms: row.int_or_null("started_ms")?,
        finished_ms: row.int_or_null("finished_ms")?,
    })
}

pub(super) fn artifact_from_row(row: &impl Columns) -> Result<ArtifactRow, sqlx::Error> {
    Ok(ArtifactRow {
        job_id: row.int("job_id")?,
        name: row.text("name")?,
        path: PathBuf::from(row.text("path")?),
        sha256: row.text("sha256")?,
        bytes: row.int("bytes")?,
        media_type: row.text("media_type")?,
    })
}

pub(super) fn shape_from_row(row: &impl Columns) -> Result<ShapeRow, sqlx::Error> {
    Ok(ShapeRow {
        name: row.text("name")?,
        job_id: row.int("job_id")?,
        sha256: row.text("sha256")?,
    })
}

pub(super) fn events_from_rows(rows: &[impl Columns]) -> Result<Vec<Event>, StoreError> {
    rows.iter()
        .map(|r| {
            Ok(Event {
                id: r.int("id")?,
                job_id: r.int("job_id")?,
                fence: r.int("fence")?,
                at_ms: r.int("at_ms")?,
                kind: r.text("kind")?,
                data: json_column(r, "data")?,
            })
        })
        .collect::<Result<_, sqlx::Error>>()
        .map_err(StoreError::from)
}

/// A fenced write that changed no row was refused: another attempt holds the job.
pub(super) fn fenced(rows: u64, lease: &Lease) -> Result<(), StoreError> {
    if rows == 0 {
        return Err(StoreError::LeaseLost(lease.job.id));
    }
    Ok(())
}

/// The attempts whose lease expired (their worker stopped mid-attempt: a crash) and that end
/// for good, as SQL over `jobs` with `$1` the time: cancelled if a cancel was asked,
/// quarantined after [`MAX_CRASHES`] crashes (a job that takes its worker down would otherwise
/// take down every worker that claims it), failed if out of attempts. Any other expired
/// attempt stays running until a claim takes it over.
pub(super) fn expired_for_good() -> String {
    format!(
        "state = 'running' AND lease_until_ms < $1 AND (cancel_requested = 1 \
         OR crashes + 1 >= {MAX_CRASHES} OR attempts >= max_attempts)"
    )
}

/// The one statement that ends the attempts of [`expired_for_good`] that `target` (SQL over
/// `jobs`) selects, in that order of outcomes, returning what [`reaped_from_row`] reads.
pub(super) fn reap_sql(target: &str) -> String {
    format!(
        "UPDATE jobs SET state = CASE WHEN cancel_requested = 1 THEN 'cancelled' ELSE 'failed' END, \
         error = CASE WHEN cancel_requested = 1 THEN error \
         WHEN crashes + 1 >= {MAX_CRASHES} THEN '{{\"message\":\"quarantined: the worker running \
         this job stopped {MAX_CRASHES} times (a job that crashes its worker is not tried \
         again)\"}}' \
         ELSE '{{\"message\":\"the worker stopped and no attempts are left\"}}' END, \
         finished_ms = $1, lease_owner = NULL, lease_until_ms = NULL, crashes = crashes + 1 \
         WHERE {target} RETURNING id, fence, output_dir, state, crashes"
    )
}

/// A job [`reap_sql`] ended: id, fence, output folder, and its `state` event's data.
pub(super) fn reaped_from_row(
    row: &impl Columns,
) -> Result<(JobId, i64, PathBuf, serde_json::Value), sqlx::Error> {
    let state = row.text("state")?;
    let reason = if state == "failed" && row.int("crashes")? >= MAX_CRASHES {
        "quarantined"
    } else {
        "lease expired"
    };
    Ok((
        row.int("id")?,
        row.int("fence")?,
        PathBuf::from(row.text("output_dir")?),
        serde_json::json!({ "state": state, "reason": reason }),
    ))
}

/// The writes that end an attempt, after the store checked its fence inside transaction `$tx`
/// (the same SQL on both stores): publishes and records the artifacts of a success, requeues
/// a retryable failure with backoff, and so on. Evaluates to the `state` event's data.
macro_rules! finish_attempt {
    ($tx:ident, $lease:ident, $finish:ident, $publish:ident, $now:ident, $backoff:expr) => {{
        let id = $lease.job.id;
        match &$finish {
            Finish::Succeeded(artifacts) => {
                $publish()?;
                for a in artifacts {
                    let path = $lease.job.output_dir.join(&a.name);
                    sqlx::query(
                        "INSERT INTO artifacts (job_id, name, path, sha256, bytes, media_type, \
                         created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7) \
                         ON CONFLICT (job_id, name) DO UPDATE SET path = excluded.path, \
                         sha256 = excluded.sha256, bytes = excluded.bytes, \
                         media_type = excluded.media_type, created_ms = excluded.created_ms",
                    )
                    .bind(id)
                    .bind(&a.name)
                    .bind(path.to_string_lossy().into_owned())
                    .bind(&a.sha256)
                    .bind(a.bytes as i64)
                    .bind(&a.media_type)
                    .bind($now)
                    .execute(&mut *$tx)
                    .await?;
                }
                sqlx::query(
                    "UPDATE jobs SET state = 'succeeded', error = NULL, finished_ms = $1, \
                     lease_owner = NULL, lease_until_ms = NULL WHERE id = $2",
                )
                .bind($now)
                .bind(id)
                .execute(&mut *$tx)
                .await?;
                json!({ "state": "succeeded", "artifacts": artifacts.len() })
            }
            Finish::Failed { error, retry } => {
                let again = *retry && $lease.job.attempts < $lease.job.max_attempts;
                let delay = ($backoff.as_millis() as i64) << ($lease.job.attempts - 1).clamp(0, 16);
                let state = if again { "queued" } else { "failed" };
                sqlx::query(
                    "UPDATE jobs SET state = $1, error = $2, run_after_ms = $3, \
                     finished_ms = CASE WHEN $1 = 'failed' THEN $4 END, \
                     lease_owner = NULL, lease_until_ms = NULL WHERE id = $5",
                )
                .bind(state)
                .bind(error.to_string())
                .bind($now + delay)
                .bind($now)
                .bind(id)
                .execute(&mut *$tx)
                .await?;
                if again {
                    json!({ "state": "queued", "retry_in_ms": delay, "error": error })
                } else {
                    json!({ "state": "failed", "error": error })
                }
            }
            Finish::Cancelled => {
                sqlx::query(
                    "UPDATE jobs SET state = 'cancelled', finished_ms = $1, lease_owner = NULL, \
                     lease_until_ms = NULL WHERE id = $2",
                )
                .bind($now)
                .bind(id)
                .execute(&mut *$tx)
                .await?;
                json!({ "state": "cancelled" })
            }
            Finish::Released => {
                sqlx::query(
                    "UPDATE jobs SET state = 'queued', attempts = attempts - 1, \
                     lease_owner = NULL, lease_until_ms = NULL WHERE id = $1",
                )
                .bind(id)
                .execute(&mut *$tx)
                .await?;
                json!({ "state": "queued", "reason": "handed back at shutdown" })
            }
        }
    }};
}
pub(super) use finish_attempt;

/// The read-only half of [`JobStore`](super::JobStore), the same SQL on both stores (`$N`
/// parameters, which both read), run on `self.$pool`. Expands to methods inside each store's
/// `impl JobStore`.
macro_rules! shared_reads {
    ($pool:ident) => {
        async fn load_shape(
            &self,
            name: &str,
            by: JobId,
        ) -> Result<Option<(ShapeRow, Vec<u8>)>, StoreError> {
            let row = sqlx::query(
                "SELECT s.name, s.job_id, s.sha256, s.data FROM shapes s \
                 JOIN jobs j ON j.id = s.job_id \
                 WHERE s.name = $1 AND (j.state = 'succeeded' OR s.job_id = $2) \
                 ORDER BY s.id DESC LIMIT 1",
            )
            .bind(name)
            .bind(by)
            .fetch_optional(&self.$pool)
            .await?;
            Ok(row
                .map(|r| -> Result<_, sqlx::Error> {
                    Ok((shape_from_row(&r)?, $crate::jobs::shared::Columns::bytes(&r, "data")?))
                })
                .transpose()?)
        }

        async fn get(&self, id: JobId) -> Result<Option<Job>, StoreError> {
            let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
            let row = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(id)
                .fetch_optional(&self.$pool)
                .await?;
            Ok(row.as_ref().map(job_from_row).transpose()?)
        }

        async fn list(&self, filter: &JobFilter) -> Result<Vec<Job>, StoreError> {
            let sql = format!(
                "SELECT {JOB_COLUMNS} FROM jobs WHERE (CAST($1 AS TEXT) IS NULL OR state = $1) \
                 AND (CAST($2 AS TEXT) IS NULL OR pipeline = $2) \
                 AND (CAST($3 AS TEXT) IS NULL OR recipe_name = $3) \
                 AND (CAST($5 AS BIGINT) IS NULL OR id < $5) \
                 AND (CAST($6 AS BIGINT) IS NULL OR created_ms >= $6) \
                 AND (CAST($7 AS BIGINT) IS NULL OR created_ms < $7) \
                 ORDER BY id DESC LIMIT $4"
            );
            let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(filter.state.map(JobState::as_str))
                .bind(&filter.pipeline)
                .bind(&filter.recipe)
                .bind(filter.limit.unwrap_or(100).clamp(1, 100_000))
                .bind(filter.before)
                .bind(filter.created_from_ms)
                .bind(filter.created_until_ms)
                .fetch_all(&self.$pool)
                .await?;
            Ok(rows.iter().map(job_from_row).collect::<Result<_, _>>()?)
        }

        async fn by_fingerprint(&self, fingerprint: &str) -> Result<Vec<Job>, StoreError> {
            let sql =
                format!("SELECT {JOB_COLUMNS} FROM jobs WHERE fingerprint = $1 ORDER BY id DESC");
            let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(fingerprint)
                .fetch_all(&self.$pool)
                .await?;
            Ok(rows.iter().map(job_from_row).collect::<Result<_, _>>()?)
        }

        async fn events(&self, id: JobId, after: i64) -> Result<Vec<Event>, StoreError> {
            let rows = sqlx::query(
                "SELECT id, job_id, fence, at_ms, kind, data FROM events \
                 WHERE job_id = $1 AND id > $2 ORDER BY id",
            )
            .bind(id)
            .bind(after)
            .fetch_all(&self.$pool)
            .await?;
            events_from_rows(&rows)
        }

        async fn events_after(&self, after: i64, limit: i64) -> Result<Vec<Event>, StoreError> {
            let rows = sqlx::query(
                "SELECT id, job_id, fence, at_ms, kind, data FROM events WHERE id > $1 \
                 ORDER BY id LIMIT $2",
            )
            .bind(after)
            .bind(limit.clamp(1, 10_000))
            .fetch_all(&self.$pool)
            .await?;
            events_from_rows(&rows)
        }

        async fn last_event_id(&self) -> Result<i64, StoreError> {
            let id: Option<i64> = sqlx::query_scalar("SELECT MAX(id) FROM events")
                .fetch_one(&self.$pool)
                .await?;
            Ok(id.unwrap_or(0))
        }

        async fn artifacts(&self, id: JobId) -> Result<Vec<ArtifactRow>, StoreError> {
            let rows = sqlx::query(
                "SELECT job_id, name, path, sha256, bytes, media_type FROM artifacts \
                 WHERE job_id = $1 ORDER BY name",
            )
            .bind(id)
            .fetch_all(&self.$pool)
            .await?;
            Ok(rows
                .iter()
                .map(artifact_from_row)
                .collect::<Result<_, _>>()?)
        }

        async fn find_artifacts(&self, key: &str) -> Result<Vec<ArtifactRow>, StoreError> {
            let rows = sqlx::query(
                "SELECT job_id, name, path, sha256, bytes, media_type FROM artifacts \
                 WHERE sha256 = $1 OR path = $1 OR name = $1 ORDER BY id DESC",
            )
            .bind(key)
            .fetch_all(&self.$pool)
            .await?;
            Ok(rows
                .iter()
                .map(artifact_from_row)
                .collect::<Result<_, _>>()?)
        }

        async fn find_shape(&self, sha256: &str) -> Result<Option<ShapeRow>, StoreError> {
            self.shape_where("s.sha256 = $1", sha256).await
        }

        async fn shape_named(&self, name: &str) -> Result<Option<ShapeRow>, StoreError> {
            self.shape_where("s.name = $1", name).await
        }

        async fn saved_shapes(&self, limit: i64) -> Result<Vec<ShapeRow>, StoreError> {
            let rows = sqlx::query(
                "SELECT s.name, s.job_id, s.sha256 FROM shapes s JOIN jobs j ON j.id = s.job_id \
                 WHERE j.state = 'succeeded' AND s.id = (SELECT MAX(t.id) FROM shapes t \
                 JOIN jobs k ON k.id = t.job_id WHERE t.name = s.name AND k.state = 'succeeded') \
                 ORDER BY s.id DESC LIMIT $1",
            )
            .bind(limit.clamp(1, 100_000))
            .fetch_all(&self.$pool)
            .await?;
            Ok(rows.iter().map(shape_from_row).collect::<Result<_, _>>()?)
        }

        async fn inputs(&self, id: JobId) -> Result<Vec<(String, String)>, StoreError> {
            let rows = sqlx::query(
                "SELECT path, sha256 FROM job_inputs WHERE job_id = $1 ORDER BY path",
            )
            .bind(id)
            .fetch_all(&self.$pool)
            .await?;
            rows.iter()
                .map(|r| Ok(($crate::jobs::shared::Columns::text(r, "path")?, $crate::jobs::shared::Columns::text(r, "sha256")?)))
                .collect::<Result<_, sqlx::Error>>()
                .map_err(StoreError::from)
        }

        async fn state_counts(&self) -> Result<(Vec<(JobState, i64)>, i64), StoreError> {
            let rows = sqlx::query(
                "SELECT state, COUNT(*) AS n, \
                 COUNT(*) FILTER (WHERE state = 'queued' AND run_after_ms <= $1) AS due \
                 FROM jobs GROUP BY state",
            )
            .bind(self.clock.now_ms())
            .fetch_all(&self.$pool)
            .await?;
            let mut counts: Vec<(JobState, i64)> = JobState::ALL.iter().map(|&s| (s, 0)).collect();
            let mut due = 0;
            for r in &rows {
                let state = $crate::jobs::shared::Columns::text(r, "state")?;
                if let Some(c) = counts.iter_mut().find(|(s, _)| s.as_str() == state) {
                    c.1 = $crate::jobs::shared::Columns::int(r, "n")?;
                }
                due += $crate::jobs::shared::Columns::int(r, "due")?;
            }
            Ok((counts, due))
        }
    };
}
pub(super) use shared_reads;

/// The newest shape saved by a succeeded job where `cond` holds (one `$1` parameter), on
/// `self.$pool`: an inherent method of each store, for [`shared_reads`].
macro_rules! shape_where {
    ($pool:ident) => {
        async fn shape_where(&self, cond: &str, key: &str) -> Result<Option<ShapeRow>, StoreError> {
            let sql = format!(
                "SELECT s.name, s.job_id, s.sha256 FROM shapes s JOIN jobs j ON j.id = s.job_id \
                 WHERE {cond} AND j.state = 'succeeded' ORDER BY s.id DESC LIMIT 1"
            );
            let row = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(key)
                .fetch_optional(&self.$pool)
                .await?;
            Ok(row.as_ref().map(shape_from_row).transpose()?)
        }
    };
}
pub(super) use shape_where;
