//! Retention: [`SqliteStore::prune`] removes finished jobs that nothing kept depends on, with
//! their events, artifact records, inputs, saved shapes and job folders, then reclaims the
//! space.
//!
//! What stays is whole: a job stays when a kept job loaded a shape it saved or replays it, and
//! when it saved the newest shape under some name (recipes load shapes by name). Events stay
//! append-only for every job that remains: the trigger lets a delete through only for jobs
//! listed in `pruned_jobs`, and each prune is a row of `prunes` naming its archive, a JSON-lines
//! file with every removed job, its events, artifacts and inputs.

use super::sqlite::SqliteStore;
use super::{JobId, StoreError};
use crate::mesh_io::write_atomically;
use serde::Serialize;
use serde_json::{Value, json};
use sqlx::Row;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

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
    /// Bytes of the database (with its write-ahead log) before and after.
    pub store_bytes: [u64; 2],
}

/// Bytes of the database file and its write-ahead log.
pub fn store_bytes(data_dir: &Path) -> u64 {
    ["spaghetti.db", "spaghetti.db-wal"]
        .iter()
        .filter_map(|f| std::fs::metadata(data_dir.join(f)).ok())
        .map(|m| m.len())
        .sum()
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

impl SqliteStore {
    /// Removes the finished jobs `rule` matches that nothing kept depends on (see the module
    /// docs), archives them under `DATA/archive/`, removes their default job folders
    /// (`DATA/jobs/ID`; files published to a folder the submitter chose stay), then vacuums the
    /// database. `dry_run` only counts.
    pub async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError> {
        let before_bytes = store_bytes(self.data_dir());
        let mut tx = self.begin().await?;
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
            let id: JobId = r.try_get("id")?;
            let state: String = r.try_get("state")?;
            let finished: Option<i64> = r.try_get("finished_ms")?;
            all.push(id);
            folders.insert(id, PathBuf::from(r.try_get::<String, _>("output_dir")?));
            if let Some(of) = r.try_get::<Option<JobId>, _>("replay_of")? {
                depends.entry(id).or_default().push(of);
            }
            if !matches!(state.as_str(), "succeeded" | "failed" | "cancelled") {
                continue;
            }
            finished_seen += 1;
            let old = rule
                .before_ms
                .is_none_or(|b| finished.is_some_and(|f| f < b));
            let beyond_keep = rule.keep.is_none_or(|k| finished_seen > k);
            if old && beyond_keep {
                matched.insert(id);
            }
        }
        // A job depends on the jobs whose saved shapes it loaded.
        let loads = sqlx::query(
            "SELECT DISTINCT e.job_id AS user, s.job_id AS maker FROM events e \
             JOIN shapes s ON s.sha256 = json_extract(e.data, '$.inputs[0]') \
             WHERE e.kind = 'operation' AND json_extract(e.data, '$.name') = 'load_shape'",
        )
        .fetch_all(&mut *tx)
        .await?;
        for r in &loads {
            let (user, maker): (JobId, JobId) = (r.try_get("user")?, r.try_get("maker")?);
            depends.entry(user).or_default().push(maker);
        }
        let newest = sqlx::query(
            "SELECT DISTINCT job_id FROM shapes WHERE id IN (SELECT MAX(id) FROM shapes GROUP BY name)",
        )
        .fetch_all(&mut *tx)
        .await?;
        let pinned: HashSet<JobId> = newest
            .iter()
            .map(|r| r.try_get("job_id"))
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
        if dry_run || remove.is_empty() {
            tx.rollback().await?;
            return Ok(report);
        }

        let at = self.clock.now_ms();
        let prune: i64 = sqlx::query(
            "INSERT INTO prunes (at_ms, rule, jobs, events) VALUES (?, ?, ?, 0) RETURNING id",
        )
        .bind(at)
        .bind(json!(rule).to_string())
        .bind(remove.len() as i64)
        .fetch_one(&mut *tx)
        .await?
        .try_get("id")?;
        let archive = self
            .data_dir()
            .join("archive")
            .join(format!("prune-{prune}.jsonl"));
        let mut lines = String::new();
        for &id in &remove {
            let job = sqlx::query("SELECT * FROM jobs WHERE id = ?")
                .bind(id)
                .fetch_one(&mut *tx)
                .await?;
            let events = sqlx::query(
                "SELECT id, fence, at_ms, kind, data FROM events WHERE job_id = ? ORDER BY id",
            )
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
            let artifacts = sqlx::query(
                "SELECT name, path, sha256, bytes, media_type FROM artifacts WHERE job_id = ?",
            )
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
            let shapes = sqlx::query("SELECT name, sha256 FROM shapes WHERE job_id = ?")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
            let event_values: Vec<Value> = events
                .iter()
                .map(|e| -> Result<Value, sqlx::Error> {
                    let data: String = e.try_get("data")?;
                    Ok(json!({
                        "id": e.try_get::<i64, _>("id")?,
                        "fence": e.try_get::<i64, _>("fence")?,
                        "at_ms": e.try_get::<i64, _>("at_ms")?,
                        "kind": e.try_get::<String, _>("kind")?,
                        "data": serde_json::from_str::<Value>(&data).unwrap_or(Value::String(data)),
                    }))
                })
                .collect::<Result<_, _>>()?;
            report.events += event_values.len() as u64;
            report.shapes += shapes.len() as u64;
            let line = json!({
                "job": {
                    "id": id,
                    "recipe_name": job.try_get::<String, _>("recipe_name")?,
                    "recipe_text": job.try_get::<String, _>("recipe_text")?,
                    "params": job.try_get::<String, _>("params")?,
                    "model_id": job.try_get::<String, _>("model_id")?,
                    "state": job.try_get::<String, _>("state")?,
                    "attempts": job.try_get::<i64, _>("attempts")?,
                    "error": job.try_get::<Option<String>, _>("error")?,
                    "created_ms": job.try_get::<i64, _>("created_ms")?,
                    "finished_ms": job.try_get::<Option<i64>, _>("finished_ms")?,
                    "output_dir": job.try_get::<String, _>("output_dir")?,
                },
                "events": event_values,
                "artifacts": artifacts.iter().map(|a| -> Result<Value, sqlx::Error> {
                    Ok(json!({
                        "name": a.try_get::<String, _>("name")?,
                        "path": a.try_get::<String, _>("path")?,
                        "sha256": a.try_get::<String, _>("sha256")?,
                        "bytes": a.try_get::<i64, _>("bytes")?,
                        "media_type": a.try_get::<String, _>("media_type")?,
                    }))
                }).collect::<Result<Vec<_>, _>>()?,
                "shapes": shapes.iter().map(|s| -> Result<Value, sqlx::Error> {
                    Ok(json!({
                        "name": s.try_get::<String, _>("name")?,
                        "sha256": s.try_get::<String, _>("sha256")?,
                    }))
                }).collect::<Result<Vec<_>, _>>()?,
            });
            lines.push_str(&line.to_string());
            lines.push('\n');
            sqlx::query("INSERT INTO pruned_jobs (job_id, prune_id) VALUES (?, ?)")
                .bind(id)
                .bind(prune)
                .execute(&mut *tx)
                .await?;
            for table in ["events", "artifacts", "shapes", "job_inputs"] {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "DELETE FROM {table} WHERE job_id = ?"
                )))
                .bind(id)
                .execute(&mut *tx)
                .await?;
            }
            sqlx::query("DELETE FROM jobs WHERE id = ?")
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        // The archive is complete before the rows are gone for good.
        if let Some(dir) = archive.parent() {
            std::fs::create_dir_all(dir)?;
        }
        write_atomically(&archive, lines.as_bytes())?;
        sqlx::query("UPDATE prunes SET events = ?, archive = ? WHERE id = ?")
            .bind(report.events as i64)
            .bind(archive.to_string_lossy().into_owned())
            .bind(prune)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;

        let owned = self.data_dir().join("jobs");
        for id in &remove {
            let dir = &folders[id];
            if dir.starts_with(&owned) && dir.exists() {
                std::fs::remove_dir_all(dir)?;
                report.folders += 1;
            }
        }
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)")
            .execute(&self.writer)
            .await?;
        sqlx::query("VACUUM").execute(&self.writer).await?;
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)")
            .execute(&self.writer)
            .await?;
        report.prune = Some(prune);
        report.archive = Some(archive);
        report.store_bytes[1] = store_bytes(self.data_dir());
        Ok(report)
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
