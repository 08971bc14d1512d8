//! Pipelines: YAML files that enqueue one job per input (dataset-scale inversions, parameter
//! sweeps). Running one again skips the inputs whose jobs already succeeded.
//!
//! ```yaml
//! recipe: ../scripts/invert.rhai     # relative paths are relative to this file
//! inputs:
//!   glob: ../examples/chairs/*.ply   # or `list: [a.ply, b.ply]`, or `values: [0.25, 0.5]`
//! parameter: mesh                    # the parameter each input is passed as (default: input)
//! parameters: { steps: 100 }         # passed to every job
//! concurrency: 2
//! retries: 1
//! output: ../spaghetti-data/pipelines/invert-folder
//! ```

use super::submit::{JobRequest, prepare_job};
use super::{JobId, JobState, JobStore, Runner, StoreError};
use crate::recipe::{Recipe, RecipeError};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Where the inputs come from.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum Inputs {
    /// Files matching a glob pattern, in sorted order.
    Glob(String),
    /// Listed files.
    List(Vec<String>),
    /// Plain values (numbers, strings), one job each.
    Values(Vec<serde_json::Value>),
}

/// A pipeline file.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pipeline {
    /// The recipe to run per input.
    pub recipe: PathBuf,
    /// The inputs.
    pub inputs: Inputs,
    /// Parameter name each input is passed as.
    #[serde(default = "default_parameter")]
    pub parameter: String,
    /// Parameters passed to every job.
    #[serde(default)]
    pub parameters: serde_json::Map<String, Value>,
    /// Jobs run at once.
    #[serde(default = "default_concurrency")]
    pub concurrency: usize,
    /// Extra attempts after a retryable failure.
    #[serde(default)]
    pub retries: u32,
    /// Output folder; each job writes into a subfolder named after its input.
    pub output: PathBuf,
    /// Priority of the jobs.
    #[serde(default)]
    pub priority: i64,
}

fn default_parameter() -> String {
    "input".into()
}

fn default_concurrency() -> usize {
    1
}

/// Why a pipeline cannot run.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The file cannot be read.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// What failed.
        message: String,
    },
    /// The YAML is malformed or does not match the schema (message carries line and column).
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong, and where.
        message: String,
    },
    /// The recipe does not parse.
    #[error(transparent)]
    Recipe(#[from] RecipeError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// One input's job.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PipelineItem {
    /// The input as given to the job.
    pub input: Value,
    /// Its job.
    pub job: JobId,
    /// Whether an earlier run already succeeded (nothing enqueued).
    pub skipped: bool,
}

/// A pipeline loaded from a file, with paths resolved against the file's folder.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedPipeline {
    /// The file.
    pub path: PathBuf,
    /// Its contents.
    pub pipeline: Pipeline,
    /// The recipe.
    pub recipe: Recipe,
    /// The inputs, one job each.
    pub inputs: Vec<Value>,
    /// Folders the jobs may read (the pipeline's folder and the inputs' folders).
    pub roots: Vec<PathBuf>,
}

/// Parses a pipeline from text; `path` names it in errors.
pub fn parse(text: &str, path: &Path) -> Result<Pipeline, PipelineError> {
    serde_saphyr::from_str::<Pipeline>(text).map_err(|e| PipelineError::Invalid {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Reads and checks a pipeline file: YAML, recipe syntax, inputs.
pub fn load(path: &Path) -> Result<LoadedPipeline, PipelineError> {
    let read_err = |p: &Path, e: &dyn std::fmt::Display| PipelineError::Read {
        path: p.display().to_string(),
        message: e.to_string(),
    };
    let bytes = crate::mesh_io::read_regular_file(path).map_err(|e| read_err(path, &e))?;
    let text = String::from_utf8(bytes).map_err(|e| read_err(path, &e))?;
    let pipeline = parse(&text, path)?;
    let base = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let invalid = |message: String| PipelineError::Invalid {
        path: path.display().to_string(),
        message,
    };
    if !(1..=64).contains(&pipeline.concurrency) {
        return Err(invalid(format!(
            "concurrency {} must lie in 1..=64",
            pipeline.concurrency
        )));
    }
    if i64::from(pipeline.retries) >= super::MAX_ATTEMPTS {
        return Err(invalid(format!(
            "retries {} must be at most {} (a job has at most {} attempts)",
            pipeline.retries,
            super::MAX_ATTEMPTS - 1,
            super::MAX_ATTEMPTS
        )));
    }
    let recipe_path = base.join(&pipeline.recipe);
    let recipe = Recipe::read(&recipe_path).map_err(|e| read_err(&recipe_path, &e))?;
    crate::recipe::validate(&recipe)?;
    let mut roots = vec![base.clone()];
    let files = |paths: Vec<PathBuf>, roots: &mut Vec<PathBuf>| -> Vec<Value> {
        paths
            .into_iter()
            .map(|p| {
                let abs = std::path::absolute(&p).unwrap_or(p);
                if let Some(parent) = abs.parent()
                    && !roots.iter().any(|r| r == parent)
                {
                    roots.push(parent.to_path_buf());
                }
                Value::String(abs.to_string_lossy().into_owned())
            })
            .collect()
    };
    let inputs = match &pipeline.inputs {
        Inputs::Glob(pattern) => {
            let full = base.join(pattern);
            let matches = glob::glob(&full.to_string_lossy())
                .map_err(|e| invalid(format!("inputs.glob '{pattern}': {e}")))?;
            let mut paths: Vec<PathBuf> = matches.filter_map(Result::ok).collect();
            paths.sort();
            if paths.is_empty() {
                return Err(invalid(format!("inputs.glob '{pattern}' matches no files")));
            }
            files(paths, &mut roots)
        }
        Inputs::List(list) => {
            let paths: Vec<PathBuf> = list.iter().map(|p| base.join(p)).collect();
            if let Some(missing) = paths.iter().find(|p| !p.is_file()) {
                return Err(invalid(format!(
                    "inputs.list: {} does not exist",
                    missing.display()
                )));
            }
            files(paths, &mut roots)
        }
        Inputs::Values(values) => values.clone(),
    };
    Ok(LoadedPipeline {
        path: path.to_path_buf(),
        recipe,
        inputs,
        roots,
        pipeline,
    })
}

/// A folder name for an input: a file's stem, or the value's text.
fn slug(input: &Value) -> String {
    let text = match input {
        Value::String(s) => Path::new(s)
            .file_stem()
            .map_or_else(|| s.clone(), |n| n.to_string_lossy().into_owned()),
        other => other.to_string(),
    };
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl LoadedPipeline {
    /// Enqueues one job per input, skipping inputs whose job (same fingerprint) already
    /// succeeded and reusing ones that are still queued or running.
    pub async fn enqueue<S: JobStore>(
        &self,
        store: &S,
        model_id: &str,
    ) -> Result<Vec<PipelineItem>, PipelineError> {
        let base = self
            .path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let output = std::path::absolute(base.join(&self.pipeline.output))
            .unwrap_or_else(|_| base.join(&self.pipeline.output));
        let mut items = Vec::new();
        for input in &self.inputs {
            let mut request = JobRequest::new(self.recipe.clone(), model_id, self.roots.clone());
            request.params = self.pipeline.parameters.clone();
            request
                .params
                .insert(self.pipeline.parameter.clone(), input.clone());
            request.output_dir = Some(output.join(slug(input)));
            request.max_attempts = i64::from(self.pipeline.retries) + 1;
            request.priority = self.pipeline.priority;
            request.pipeline = Some(self.path.display().to_string());
            let job = prepare_job(request)?;
            let earlier = store.by_fingerprint(&job.fingerprint).await?;
            if let Some(done) = earlier.iter().find(|j| j.state == JobState::Succeeded) {
                items.push(PipelineItem {
                    input: input.clone(),
                    job: done.id,
                    skipped: true,
                });
                continue;
            }
            if let Some(live) = earlier.iter().find(|j| !j.state.is_terminal()) {
                items.push(PipelineItem {
                    input: input.clone(),
                    job: live.id,
                    skipped: false,
                });
                continue;
            }
            let id = store.submit(&job).await?.job.id;
            items.push(PipelineItem {
                input: input.clone(),
                job: id,
                skipped: false,
            });
        }
        Ok(items)
    }
}

/// Runs the enqueued jobs of a pipeline on `runner`, `concurrency` at a time, calling
/// `progress(finished, total, job, state)` as each ends. Jobs another worker holds are waited
/// for. Returns every job's final state.
pub async fn run_items<S: JobStore>(
    runner: Arc<Runner<S>>,
    items: &[PipelineItem],
    concurrency: usize,
    mut progress: impl FnMut(usize, usize, JobId, JobState),
) -> Result<Vec<(JobId, JobState)>, PipelineError> {
    let todo: Vec<JobId> = items.iter().filter(|i| !i.skipped).map(|i| i.job).collect();
    let total = items.len();
    let mut finished = items.len() - todo.len();
    let mut results: Vec<(JobId, JobState)> = items
        .iter()
        .filter(|i| i.skipped)
        .map(|i| (i.job, JobState::Succeeded))
        .collect();
    let slots = Arc::new(tokio::sync::Semaphore::new(concurrency.max(1)));
    let mut tasks = tokio::task::JoinSet::new();
    for id in todo {
        let (runner, slots) = (runner.clone(), slots.clone());
        tasks.spawn(async move {
            let _slot = slots.acquire_owned().await.expect("semaphore open");
            loop {
                // Run it here when we can; retries come back as queued and run again.
                runner.run_one(id).await?;
                let job = runner
                    .store()
                    .get(id)
                    .await?
                    .ok_or(StoreError::NoSuchJob(id))?;
                if job.state.is_terminal() {
                    return Ok::<_, StoreError>((id, job.state));
                }
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            }
        });
    }
    while let Some(done) = tasks.join_next().await {
        let (id, state) = done.map_err(|e| StoreError::Io(std::io::Error::other(e)))??;
        finished += 1;
        progress(finished, total, id, state);
        results.push((id, state));
    }
    Ok(results)
}
