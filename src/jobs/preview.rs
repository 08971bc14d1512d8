//! Running a recipe outside the queue, for what is looked at rather than kept: the studio's
//! edit previews and thumbnails. The run has no job: it reads saved shapes from the store but
//! records nothing, writes into a scratch folder of its own that is removed when it ends, and
//! hands back the files it exported.

use super::JobStore;
use super::runner::load_saved_shape;
use crate::edit::ModelWorker;
use crate::limits::CancelToken;
use crate::recipe::{
    self, Artifact, HostError, Limits, Operation, Recipe, RecipeContext, RecipeError,
    RecipeErrorKind, RecipeHost, Sandbox, StoredShape,
};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::runtime::Handle;

/// The host of a scratch run: loads saved shapes, keeps the names of the files exported,
/// drops everything else.
struct ScratchHost<S: JobStore> {
    store: S,
    handle: Handle,
    exported: Mutex<Vec<String>>,
}

impl<S: JobStore> RecipeHost for ScratchHost<S> {
    fn operation(&self, _: &Operation) -> Result<(), HostError> {
        Ok(())
    }

    fn log(&self, _: &str) -> Result<(), HostError> {
        Ok(())
    }

    fn progress(&self, _: f64, _: &str) -> Result<(), HostError> {
        Ok(())
    }

    fn artifact(&self, artifact: &Artifact) -> Result<(), HostError> {
        self.exported
            .lock()
            .expect("the list of exports is never poisoned")
            .push(artifact.name.clone());
        Ok(())
    }

    fn load_shape(&self, name: &str) -> Result<StoredShape, HostError> {
        // Job ids start at 1: "saved by job 0" matches no job, so only succeeded jobs count.
        load_saved_shape(&self.handle, &self.store, name, 0)
    }

    fn save_shape(&self, _: &str, _: &StoredShape) -> Result<(), HostError> {
        Err(HostError::Store(
            "a preview saves nothing: keep the edit as a job to save its shape".into(),
        ))
    }
}

/// A failure of the scratch run's own machinery (its folder, its thread), not of the recipe.
fn scratch_error(recipe: &str, message: String) -> RecipeError {
    RecipeError {
        recipe: recipe.into(),
        line: None,
        column: None,
        message,
        kind: RecipeErrorKind::Store,
    }
}

/// A scratch folder, removed when dropped.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `recipe` on `worker` with no inputs beyond saved shapes, in a fresh folder under
/// `scratch_root`; returns each exported file's name and bytes, in the order written.
pub async fn run_scratch<S: JobStore>(
    store: &S,
    worker: &ModelWorker,
    recipe: Recipe,
    scratch_root: &Path,
    limits: Limits,
) -> Result<Vec<(String, Vec<u8>)>, RecipeError> {
    static RUNS: AtomicU64 = AtomicU64::new(0);
    let run = RUNS.fetch_add(1, Ordering::Relaxed);
    let folder = Scratch(scratch_root.join(format!("run-{}-{run}", std::process::id())));
    let sandbox =
        Sandbox::new(&[], &folder.0).map_err(|e| scratch_error(&recipe.name, e.to_string()))?;
    let host = std::sync::Arc::new(ScratchHost {
        store: store.clone(),
        handle: Handle::current(),
        exported: Mutex::new(Vec::new()),
    });
    let ctx = RecipeContext {
        worker: worker.clone(),
        sandbox,
        host: host.clone(),
        params: serde_json::Map::new(),
        limits,
        cancel: CancelToken::new(),
    };
    let name = recipe.name.clone();
    let folder_path = folder.0.clone();
    tokio::task::spawn_blocking(move || {
        recipe::run(&recipe, ctx)?;
        let exported = host
            .exported
            .lock()
            .expect("the list of exports is never poisoned")
            .clone();
        exported
            .into_iter()
            .map(|file| {
                let bytes = std::fs::read(folder_path.join(&file))
                    .map_err(|e| scratch_error(&recipe.name, format!("{file}: {e}")))?;
                Ok((file, bytes))
            })
            .collect()
    })
    .await
    .map_err(|e| scratch_error(&name, format!("the preview stopped: {e}")))?
}
