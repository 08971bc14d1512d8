//! Retention: [`SqliteStore::prune`] and [`PgStore::prune`] remove finished jobs that nothing
//! kept depends on, with their events, artifact records, inputs, saved shapes and job folders,
//! then give the space back.
//!
//! What stays is whole: a job stays when a kept job loaded a shape it saved or replays it, and
//! when it saved the newest shape under some name (recipes load shapes by name). Events stay
//! append-only for every job that remains: the trigger lets a delete through only for jobs
//! listed in `pruned_jobs`, and each prune is a row of `prunes` naming its archive, a JSON-lines
//! file with every removed job, its events, artifacts and inputs.

use super::shared::Columns;
use super::{JobId, PgStore, SqliteStore, StoreError};
use crate::mesh_io::write_atomically;
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::{HashMap, HashSet};
use std::path::PathBuf;

/// Which finished jobs a prune may remove (both rules hold when both are given).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PruneRule {
    /// Jobs that finished before this time (milliseconds since the Unix epoch).
    pub before_ms: Option<i64>,
    /// Keep this many of the newest finished jobs.
    pub keep: Option<u64>,
}

/// What a prune removed and reclaimed.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PruneReport {
    /// The prune's row in `prunes` (absent for a dry run or when nothing matched).
    pub prune: Option<i64>,
    /// Finished jobs the rule matched.
    pub matched: usize,
    /// Of those, jobs kept because a kept job depends on them.
    pub kept_for_lineage: usize,
    /// Jobs removed.
    pub removed: usize,
    /// Events removed (and archived).
    pub events: u64,
    /// Saved shapes removed.
    pub shapes: u64,
    /// Job folders removed.
    pub folders: usize,
    /// The archive of what was removed.
    pub archive: Option<PathBuf>,
    /// Bytes of the database before and after (SQLite: the file and its write-ahead log;
    /// PostgreSQL: the job tables and their indexes).
    pub store_bytes: [u64; 2],
}

/// The ids to remove: `matched` less everything a kept job depends on, transitively.
/// `depends` maps a job to the jobs it depends on; `pinned` jobs stay whatever the rule says.
fn removable(
    all: &[JobId],
    matched: &HashSet<JobId>,
    depends: &HashMap<JobId, Vec<JobId>>,
    pinned: &HashSet<JobId>,
) -> HashSet<JobId> {
    let mut kept: Vec<JobId> = all
        .iter()
        .copied()
        .filter(|id| !matched.contains(id) || pinned.contains(id))
        .collect();
    let mut keep: HashSet<JobId> = kept.iter().copied().collect();
    while let Some(id) = kept.pop() {
        for &d in depends.get(&id).into_iter().flatten() {
            if keep.insert(d) {
                kept.push(d);
            }
        }
    }
    matched.difference(&keep).copied().collect()
}

/// The body of both stores' `prune`, in SQL both read. Each store brings `begin_exclusive`
/// (a transaction no other write runs beside), `store_bytes` and `reclaim` (give the space of
/// removed rows back).
macro_rules! prune {
    ($self:ident, $rule:ident, $dry_run:ident) => {{
        let before_bytes = $self.store_bytes().await?;
        let mut tx = $self.begin_exclusive().await?;
        let rows = sqlx::query(
            "SELECT id, state, finished_ms, replay_of, output_dir FROM jobs ORDER BY id DESC",
        )
        .fetch_all(&mut *tx)
        .await?;
        let mut all = Vec::new();
        let mut matched = HashSet::new();
        let mut depends: HashMap<JobId, Vec<JobId>> = HashMap::new();
        let mut folders: HashMap<JobId, PathBuf> = HashMap::new();
        let mut finished_seen = 0u64;
        for r in &rows {
            let id = r.int("id")?;
            let state = r.text("state")?;
            let finished = r.int_or_null("finished_ms")?;
            all.push(id);
            folders.insert(id, PathBuf::from(r.text("output_dir")?));
            if let Some(of) = r.int_or_null("replay_of")? {
                depends.entry(id).or_default().push(of);
            }
            if !matches!(state.as_str(), "succeeded" | "failed" | "cancelled") {
                continue;
            }
            finished_seen += 1;
            let old = $rule
                .before_ms
                .is_none_or(|b| finished.is_some_and(|f| f < b));
            let beyond_keep = $rule.keep.is_none_or(|k| finished_seen > k);
            if old && beyond_keep {
                matched.insert(id);
            }
        }
        // A job depends on the jobs whose saved shapes it loaded (the shape's SHA-256 is the
        // `load_shape` operation's first input).
        let makers = sqlx::query("SELECT sha256, job_id FROM shapes")
            .fetch_all(&mut *tx)
            .await?;
        let mut made_by: HashMap<String, Vec<JobId>> = HashMap::new();
        for r in &makers {
            made_by.entry(r.text("sha256")?).or_default().push(r.int("job_id")?);
        }
        let loads = sqlx::query(
            "SELECT job_id, data FROM events WHERE kind = 'operation' AND data LIKE '%load_shape%'",
        )
        .fetch_all(&mut *tx)
        .await?;
        for r in &loads {
            let data: Value = serde_json::from_str(&r.text("data")?).unwrap_or_default();
            if data["name"] != "load_shape" {
                continue;
            }
            let loaded = data["inputs"][0].as_str().and_then(|sha| made_by.get(sha));
            depends
                .entry(r.int("job_id")?)
                .or_default()
                .extend(loaded.into_iter().flatten());
        }
        let newest = sqlx::query(
            "SELECT DISTINCT job_id FROM shapes WHERE id IN (SELECT MAX(id) FROM shapes GROUP BY name)",
        )
        .fetch_all(&mut *tx)
        .await?;
        let pinned: HashSet<JobId> = newest
            .iter()
            .map(|r| r.int("job_id"))
            .collect::<Result<_, _>>()?;
        let mut remove: Vec<JobId> = removable(&all, &matched, &depends, &pinned)
            .into_iter()
            .collect();
        // Newest first: a replay names the job it replays, so it goes before it.
        remove.sort_unstable_by(|a, b| b.cmp(a));
        let mut report = PruneReport {
            prune: None,
            matched: matched.len(),
            kept_for_lineage: matched.len() - remove.len(),
            removed: remove.len(),
            events: 0,
            shapes: 0,
            folders: 0,
            archive: None,
            store_bytes: [before_bytes, before_bytes],
        };
        if $dry_run || remove.is_empty() {
            tx.rollback().await?;
            return Ok(report);
        }

        let prune: i64 = sqlx::query(
            "INSERT INTO prunes (at_ms, rule, jobs, events) VALUES ($1, $2, $3, 0) RETURNING id",
        )
        .bind($self.clock.now_ms())
        .bind(json!($rule).to_string())
        .bind(remove.len() as i64)
        .fetch_one(&mut *tx)
        .await?
        .int("id")?;
        let archive = $self
            .data_dir()
            .join("archive")
            .join(format!("prune-{prune}.jsonl"));
        let mut lines = String::new();
        for &id in &remove {
            let job = sqlx::query(
                "SELECT recipe_name, recipe_text, params, model_id, state, attempts, error, \
                 created_ms, finished_ms, output_dir FROM jobs WHERE id = $1",
            )
            .bind(id)
            .fetch_one(&mut *tx)
            .await?;
            let events = sqlx::query(
                "SELECT id, fence, at_ms, kind, data FROM events WHERE job_id = $1 ORDER BY id",
            )
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
            let artifacts = sqlx::query(
                "SELECT name, path, sha256, bytes, media_type FROM artifacts WHERE job_id = $1",
            )
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
            let shapes = sqlx::query("SELECT name, sha256 FROM shapes WHERE job_id = $1")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
            let event_values: Vec<Value> = events
                .iter()
                .map(|e| -> Result<Value, sqlx::Error> {
                    let data = e.text("data")?;
                    Ok(json!({
                        "id": e.int("id")?,
                        "fence": e.int("fence")?,
                        "at_ms": e.int("at_ms")?,
                        "kind": e.text("kind")?,
                        "data": serde_json::from_str::<Value>(&data).unwrap_or(Value::String(data)),
                    }))
                })
                .collect::<Result<_, _>>()?;
            report.events += event_values.len() as u64;
            report.shapes += shapes.len() as u64;
            let line = json!({
                "job": {
                    "id": id,
                    "recipe_name": job.text("recipe_name")?,
                    "recipe_text": job.text("recipe_text")?,
                    "params": job.text("params")?,
                    "model_id": job.text("model_id")?,
                    "state": job.text("state")?,
                    "attempts": job.int("attempts")?,
                    "error": job.text_or_null("error")?,
                    "created_ms": job.int("created_ms")?,
                    "finished_ms": job.int_or_null("finished_ms")?,
                    "output_dir": job.text("output_dir")?,
                },
                "events": event_values,
                "artifacts": artifacts.iter().map(|a| -> Result<Value, sqlx::Error> {
                    Ok(json!({
                        "name": a.text("name")?,
                        "path": a.text("path")?,
                        "sha256": a.text("sha256")?,
                        "bytes": a.int("bytes")?,
                        "media_type": a.text("media_type")?,
                    }))
                }).collect::<Result<Vec<_>, _>>()?,
                "shapes": shapes.iter().map(|s| -> Result<Value, sqlx::Error> {
                    Ok(json!({ "name": s.text("name")?, "sha256": s.text("sha256")? }))
                }).collect::<Result<Vec<_>, _>>()?,
            });
            lines.push_str(&line.to_string());
            lines.push('\n');
            sqlx::query("INSERT INTO pruned_jobs (job_id, prune_id) VALUES ($1, $2)")
                .bind(id)
                .bind(prune)
                .execute(&mut *tx)
                .await?;
            for table in ["events", "artifacts", "shapes", "job_inputs"] {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "DELETE FROM {table} WHERE job_id = $1"
                )))
                .bind(id)
                .execute(&mut *tx)
                .await?;
            }
            sqlx::query("DELETE FROM jobs WHERE id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        // The archive is complete before the rows are gone for good.
        if let Some(dir) = archive.parent() {
            std::fs::create_dir_all(dir)?;
        }
        write_atomically(&archive, lines.as_bytes())?;
        sqlx::query("UPDATE prunes SET events = $1, archive = $2 WHERE id = $3")
            .bind(report.events as i64)
            .bind(archive.to_string_lossy().into_owned())
            .bind(prune)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;

        let owned = $self.data_dir().join("jobs");
        for id in &remove {
            let dir = &folders[id];
            if dir.starts_with(&owned) && dir.exists() {
                std::fs::remove_dir_all(dir)?;
                report.folders += 1;
            }
        }
        $self.reclaim().await?;
        report.prune = Some(prune);
        report.archive = Some(archive);
        report.store_bytes[1] = $self.store_bytes().await?;
        Ok(report)
    }};
}

impl SqliteStore {
    /// Removes the finished jobs `rule` matches that nothing kept depends on (see the module
    /// docs), archives them under `DATA/archive/`, removes their default job folders
    /// (`DATA/jobs/ID`; files published to a folder the submitter chose stay), then gives the
    /// space back. `dry_run` only counts.
    pub async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError> {
        prune!(self, rule, dry_run)
    }
}

impl PgStore {
    /// [`SqliteStore::prune`] on PostgreSQL.
    pub async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError> {
        prune!(self, rule, dry_run)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_that_kept_jobs_depend_on_stay() {
        // 5 loaded a shape of 3, which replays 1; 2 saved the newest shape under a name.
        let all = vec![5, 4, 3, 2, 1];
        let matched: HashSet<JobId> = [1, 2, 3, 4].into();
        let depends = HashMap::from([(5, vec![3]), (3, vec![1])]);
        let pinned = HashSet::from([2]);
        assert_eq!(
            removable(&all, &matched, &depends, &pinned),
            HashSet::from([4])
        );
        // Once 5 goes too, only the pinned job stays.
        let matched: HashSet<JobId> = [1, 2, 3, 4, 5].into();
        assert_eq!(
            removable(&all, &matched, &depends, &pinned),
            HashSet::from([1, 3, 4, 5])
        );
    }
}
