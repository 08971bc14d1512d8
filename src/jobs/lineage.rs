//! Audit: the lineage of an artifact, a saved shape or a job (which job made it, with which
//! recipe, parameters, model, seeds and inputs, and the lineage of the shapes it loaded), and
//! replaying a job to check that it reproduces its artifacts byte for byte.

use super::{ArtifactRow, Job, JobId, JobState, JobStore, Runner, StoreError, submit};
use crate::recipe::sandbox::resolve_input;
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::fmt::Write;

/// Deepest chain of loaded shapes followed.
const MAX_DEPTH: usize = 16;

/// Where a job's inputs came from.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum InputLineage {
    /// A file read under the input roots.
    File {
        /// The path as the recipe named it.
        path: String,
        /// Its SHA-256 when read.
        sha256: String,
    },
    /// A shape saved by an earlier job.
    Shape {
        /// Its name.
        name: String,
        /// Its SHA-256.
        sha256: String,
        /// The lineage of the job that saved it.
        made_by: Option<Box<Lineage>>,
    },
}

/// A job and everything it was made from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Lineage {
    /// The job.
    pub job: JobId,
    /// Its state.
    pub state: JobState,
    /// Recipe name.
    pub recipe: String,
    /// SHA-256 of the recipe text.
    pub recipe_sha256: String,
    /// Parameters.
    pub params: Value,
    /// Model identifier.
    pub model: String,
    /// Seeds the recipe used (generation and inversion).
    pub seeds: Vec<Value>,
    /// Inputs.
    pub inputs: Vec<InputLineage>,
    /// Published artifacts.
    pub artifacts: Vec<ArtifactRow>,
    /// The job this one replayed.
    pub replay_of: Option<JobId>,
}

/// Why lineage or replay could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum LineageError {
    /// Nothing matches the key.
    #[error("'{0}' is not a job id, an artifact (name, path or SHA-256) or a saved shape")]
    Unknown(String),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The replay could not be submitted.
    #[error(transparent)]
    Recipe(#[from] crate::recipe::RecipeError),
    /// The job was made with another model than the one loaded here.
    #[error(
        "job {job} was made with model {needs}; this process has model {has} \
         (replay it with that model: --model NAME or a checkpoint folder)"
    )]
    OtherModel {
        /// The job.
        job: JobId,
        /// Its model's id.
        needs: String,
        /// The loaded model's id.
        has: String,
    },
}

/// Resolves `key` (a job id, `job:ID`, an artifact name, path or SHA-256, or a saved shape
/// name) to the job that made it, and returns that job's lineage.
pub async fn lineage_of<S: JobStore>(store: &S, key: &str) -> Result<Lineage, LineageError> {
    let id = key.strip_prefix("job:").unwrap_or(key);
    if let Ok(id) = id.parse::<JobId>()
        && store.get(id).await?.is_some()
    {
        return job_lineage(store, id).await;
    }
    if let Some(a) = store.find_artifacts(key).await?.first() {
        return job_lineage(store, a.job_id).await;
    }
    if let Some(s) = store.shape_named(key).await? {
        return job_lineage(store, s.job_id).await;
    }
    Err(LineageError::Unknown(key.into()))
}

/// The lineage of job `id`.
pub async fn job_lineage<S: JobStore>(store: &S, id: JobId) -> Result<Lineage, LineageError> {
    Box::pin(lineage_at(store, id, 0)).await
}

async fn lineage_at<S: JobStore>(
    store: &S,
    id: JobId,
    depth: usize,
) -> Result<Lineage, LineageError> {
    let job = store.get(id).await?.ok_or(StoreError::NoSuchJob(id))?;
    let events = store.events(id, 0).await?;
    // Only the attempt that finished counts.
    let ops: Vec<&Value> = events
        .iter()
        .filter(|e| e.kind == "operation" && e.fence == job.fence)
        .map(|e| &e.data)
        .collect();
    let mut seeds = Vec::new();
    let mut inputs: Vec<InputLineage> = store
        .inputs(id)
        .await?
        .into_iter()
        .map(|(path, sha256)| InputLineage::File { path, sha256 })
        .collect();
    for op in ops {
        let name = op["name"].as_str().unwrap_or_default();
        let args = &op["args"];
        if let Some(seed) = args.get("seed") {
            seeds.push(serde_json::json!({ "operation": name, "seed": seed }));
        }
        let hashes: Vec<String> = op["inputs"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|h| h.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        match name {
            "invert" | "read_part_set" => {
                let paths: Vec<String> = match args.get("paths") {
                    Some(Value::Array(a)) => a
                        .iter()
                        .filter_map(|p| p.as_str().map(String::from))
                        .collect(),
                    _ => args["path"]
                        .as_str()
                        .map(String::from)
                        .into_iter()
                        .collect(),
                };
                for (path, sha256) in paths.into_iter().zip(hashes) {
                    let file = InputLineage::File { path, sha256 };
                    if !inputs.contains(&file) {
                        inputs.push(file);
                    }
                }
            }
            "load_shape" => {
                let sha256 = hashes.into_iter().next().unwrap_or_default();
                let made_by = match store.find_shape(&sha256).await? {
                    Some(s) if depth < MAX_DEPTH && s.job_id != id => Some(Box::new(
                        Box::pin(lineage_at(store, s.job_id, depth + 1)).await?,
                    )),
                    _ => None,
                };
                inputs.push(InputLineage::Shape {
                    name: args["name"].as_str().unwrap_or_default().into(),
                    sha256,
                    made_by,
                });
            }
            _ => {}
        }
    }
    Ok(Lineage {
        job: id,
        state: job.state,
        recipe: job.recipe_name.clone(),
        recipe_sha256: hex::encode(Sha256::digest(job.recipe_text.as_bytes())),
        params: Value::Object(job.params.clone()),
        model: job.model_id.clone(),
        seeds,
        inputs,
        artifacts: store.artifacts(id).await?,
        replay_of: job.replay_of,
    })
}

/// The lineage as an indented tree.
pub fn render(l: &Lineage) -> String {
    let mut out = String::new();
    render_into(l, 0, &mut out);
    out
}

fn render_into(l: &Lineage, depth: usize, out: &mut String) {
    let pad = "  ".repeat(depth);
    let _ = writeln!(
        out,
        "{pad}job {} ({}) recipe {} [sha256 {}]",
        l.job,
        l.state.as_str(),
        l.recipe,
        &l.recipe_sha256[..12]
    );
    let _ = writeln!(out, "{pad}  model   {}", l.model);
    let _ = writeln!(out, "{pad}  params  {}", l.params);
    for s in &l.seeds {
        let _ = writeln!(
            out,
            "{pad}  seed    {} = {}",
            s["operation"].as_str().unwrap_or("?"),
            s["seed"]
        );
    }
    if let Some(r) = l.replay_of {
        let _ = writeln!(out, "{pad}  replays job {r}");
    }
    for i in &l.inputs {
        match i {
            InputLineage::File { path, sha256 } => {
                let _ = writeln!(
                    out,
                    "{pad}  input   file {path} [sha256 {}]",
                    &sha256[..12.min(sha256.len())]
                );
            }
            InputLineage::Shape {
                name,
                sha256,
                made_by,
            } => {
                let _ = writeln!(
                    out,
                    "{pad}  input   shape '{name}' [sha256 {}]",
                    &sha256[..12.min(sha256.len())]
                );
                if let Some(m) = made_by {
                    render_into(m, depth + 2, out);
                }
            }
        }
    }
    for a in &l.artifacts {
        let _ = writeln!(
            out,
            "{pad}  output  {} ({} bytes) [sha256 {}]",
            a.path.display(),
            a.bytes,
            &a.sha256[..12]
        );
    }
}

/// One artifact compared between a job and its replay.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ArtifactComparison {
    /// Artifact name.
    pub name: String,
    /// SHA-256 in the original job.
    pub original: Option<String>,
    /// SHA-256 in the replay.
    pub replay: Option<String>,
}

impl ArtifactComparison {
    /// Whether both exist and are byte-identical.
    pub fn identical(&self) -> bool {
        self.original.is_some() && self.original == self.replay
    }
}

/// What a replay found.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ReplayReport {
    /// The replayed job.
    pub original: JobId,
    /// The new job.
    pub replay: JobId,
    /// How the new job ended.
    pub state: JobState,
    /// Per artifact name, both hashes.
    pub artifacts: Vec<ArtifactComparison>,
    /// Input files whose content changed since the original ran (or that are gone).
    pub changed_inputs: Vec<String>,
}

impl ReplayReport {
    /// Whether the replay succeeded and every artifact is byte-identical.
    pub fn identical(&self) -> bool {
        self.state == JobState::Succeeded
            && !self.artifacts.is_empty()
            && self.artifacts.iter().all(ArtifactComparison::identical)
    }
}

/// Re-runs job `id` (same recipe text, parameters, inputs and model) as a new job on `runner`
/// and compares its artifacts with the original's.
pub async fn replay<S: JobStore>(
    runner: &Runner<S>,
    id: JobId,
) -> Result<ReplayReport, LineageError> {
    let store = runner.store();
    let job: Job = store.get(id).await?.ok_or(StoreError::NoSuchJob(id))?;
    let has = runner.worker().model().id();
    if job.model_id != has {
        return Err(LineageError::OtherModel {
            job: id,
            needs: job.model_id,
            has: has.to_string(),
        });
    }
    let mut changed = Vec::new();
    for (path, sha) in store.inputs(id).await? {
        let now = resolve_input(&job.input_roots, &path)
            .ok()
            .and_then(|p| std::fs::read(p).ok())
            .map(|b| hex::encode(Sha256::digest(&b)));
        if now.as_deref() != Some(sha.as_str()) {
            changed.push(path);
        }
    }
    let mut request = submit::JobRequest::new(
        crate::recipe::Recipe {
            name: job.recipe_name.clone(),
            text: job.recipe_text.clone(),
        },
        &job.model_id,
        job.input_roots.clone(),
    );
    request.params = job.params.clone();
    request.replay_of = Some(id);
    request.max_attempts = 1;
    let new = store.submit(&submit::prepare_job(request)?).await?.job;
    let state = match runner.run_one(new.id).await? {
        Some(s) => s,
        None => store
            .get(new.id)
            .await?
            .map_or(JobState::Failed, |j| j.state),
    };
    let (before, after) = (store.artifacts(id).await?, store.artifacts(new.id).await?);
    let mut names: Vec<String> = before
        .iter()
        .chain(&after)
        .map(|a| a.name.clone())
        .collect();
    names.sort();
    names.dedup();
    let find =
        |list: &[ArtifactRow], n: &str| list.iter().find(|a| a.name == n).map(|a| a.sha256.clone());
    Ok(ReplayReport {
        original: id,
        replay: new.id,
        state,
        artifacts: names
            .into_iter()
            .map(|n| ArtifactComparison {
                original: find(&before, &n),
                replay: find(&after, &n),
                name: n,
            })
            .collect(),
        changed_inputs: changed,
    })
}
