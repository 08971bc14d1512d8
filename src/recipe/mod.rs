//! Recipes: sandboxed Rhai scripts over the part operations.
//!
//! A [`Recipe`] is a script's name and text. [`run`] executes it against a [`RecipeContext`]:
//! the shared [`ModelWorker`], a [`Sandbox`] (input roots to read, one output folder to write),
//! a [`RecipeHost`] that records every operation, log line, progress report and artifact, named
//! parameters, [`Limits`] and a [`CancelToken`]. [`validate`] compiles without running. The
//! functions scripts can call are documented in `docs/recipes.md` (and registered in `api`).
//!
//! Invariant: a recipe touches the world only through the registered functions: the engine has
//! no module loading (`no_module`), no `eval`, and `print`/`debug` go to the host's log.

mod coerce;
pub mod edit_list;
pub mod host;
mod ops;
mod register;
pub mod sandbox;

pub use host::{Artifact, HostError, Operation, RecipeHost, StoredShape};
pub use sandbox::{Sandbox, SandboxError};

use crate::edit::ModelWorker;
use crate::limits::{Budget, CancelToken};
use coerce::Stop;
use rhai::{Dynamic, Engine, EvalAltResult, ParseError, Scope};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A recipe: a script and the name errors refer to it by (its file name).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recipe {
    /// File name, e.g. `mix_parts.rhai`.
    pub name: String,
    /// The script.
    pub text: String,
}

impl Recipe {
    /// Reads a recipe file.
    pub fn read(path: &std::path::Path) -> std::io::Result<Self> {
        Ok(Self {
            name: path.file_name().map_or_else(
                || path.display().to_string(),
                |n| n.to_string_lossy().into(),
            ),
            text: std::fs::read_to_string(path)?,
        })
    }

    /// Names of the recipes [`Recipe::named`] finds: the `.rhai` files of `folder`, or the
    /// bundled examples when no folder is given; sorted.
    pub fn names(folder: Option<&std::path::Path>) -> std::io::Result<Vec<String>> {
        let mut names: Vec<String> = match folder {
            Some(dir) => std::fs::read_dir(dir)?
                .filter_map(|e| e.ok())
                .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
                .filter_map(|e| e.file_name().into_string().ok())
                .filter(|n| n.ends_with(".rhai") && !n.starts_with('.'))
                .collect(),
            None => crate::bundled::SCRIPTS
                .iter()
                .map(|s| s.name().to_string())
                .collect(),
        };
        names.sort();
        Ok(names)
    }

    /// Recipe `name` from `folder`, or from the example recipes the binary carries
    /// ([`crate::bundled::SCRIPTS`]) when no folder is given.
    pub fn named(folder: Option<&std::path::Path>, name: &str) -> std::io::Result<Self> {
        match folder {
            Some(dir) => Self::read(&dir.join(name)),
            None => crate::bundled::script(name)
                .map(|text| Self {
                    name: name.into(),
                    text: text.into(),
                })
                .ok_or_else(|| {
                    let names: Vec<&str> =
                        crate::bundled::SCRIPTS.iter().map(|s| s.name()).collect();
                    std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        format!("not a bundled recipe ({})", names.join(", ")),
                    )
                }),
        }
    }
}

/// Resource limits of one run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Most script operations (Rhai's operation counter).
    pub max_operations: u64,
    /// Deepest function-call nesting.
    pub max_call_depth: usize,
    /// Longest string, in bytes.
    pub max_string: usize,
    /// Largest array.
    pub max_array: usize,
    /// Largest object map.
    pub max_map: usize,
    /// Wall-clock limit of the whole run (model calls included).
    pub wall_clock: Duration,
    /// What the run's grids, buffers, counts and log may use.
    pub budget: Budget,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_operations: 50_000_000,
            max_call_depth: 48,
            max_string: 1 << 20,
            max_array: 100_000,
            max_map: 10_000,
            wall_clock: Duration::from_secs(3600),
            budget: Budget::default(),
        }
    }
}

/// Everything a run needs.
pub struct RecipeContext {
    /// The process's model.
    pub worker: ModelWorker,
    /// What the recipe may read and write.
    pub sandbox: Sandbox,
    /// Where operations, logs, progress and artifacts go.
    pub host: Arc<dyn RecipeHost>,
    /// Named parameters (`params` in the script).
    pub params: serde_json::Map<String, serde_json::Value>,
    /// Limits.
    pub limits: Limits,
    /// Set to stop the run (scripts and model calls stop soon after).
    pub cancel: CancelToken,
}

/// What kind of failure a [`RecipeError`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RecipeErrorKind {
    /// The script does not parse.
    Syntax,
    /// A runtime error: a bad argument, a refused path, a failed operation, a limit.
    Runtime,
    /// Stopped by its cancel token.
    Cancelled,
    /// Stopped by the wall-clock limit.
    TimedOut,
    /// Stopped because the attempt lost its lease: not the recipe's failure; the attempt that
    /// took the job over decides its fate.
    LeaseLost,
    /// Stopped because the store could not record a report: not the recipe's failure, so the
    /// job may be tried again.
    Store,
}

/// A recipe failure, with where in the script it happened.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error, serde::Serialize)]
#[error("{recipe}{}: {message}", location(*.line, *.column))]
pub struct RecipeError {
    /// The recipe's name.
    pub recipe: String,
    /// 1-based line, where known.
    pub line: Option<usize>,
    /// 1-based column, where known.
    pub column: Option<usize>,
    /// What went wrong.
    pub message: String,
    /// The failure's kind.
    pub kind: RecipeErrorKind,
}

fn location(line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(":{l}:{c}"),
        (Some(l), None) => format!(":{l}"),
        _ => String::new(),
    }
}

fn engine(limits: &Limits) -> Engine {
    let mut engine = Engine::new();
    engine
        .set_max_operations(limits.max_operations)
        .set_max_call_levels(limits.max_call_depth)
        .set_max_expr_depths(64, 64)
        .set_max_string_size(limits.max_string)
        .set_max_array_size(limits.max_array)
        .set_max_map_size(limits.max_map)
        .disable_symbol("eval")
        .on_print(|_| {})
        .on_debug(|_, _, _| {});
    engine
}

fn syntax_error(recipe: &Recipe, e: &ParseError) -> RecipeError {
    RecipeError {
        recipe: recipe.name.clone(),
        line: e.position().line(),
        column: e.position().position(),
        message: e.err_type().to_string(),
        kind: RecipeErrorKind::Syntax,
    }
}

/// Parses a recipe (with the same engine and limits as [`run`]) without running it.
pub fn validate(recipe: &Recipe) -> Result<(), RecipeError> {
    engine(&Limits::default())
        .compile(&recipe.text)
        .map(drop)
        .map_err(|e| syntax_error(recipe, &e))
}

/// Runs a recipe to the end, or until an error, its cancel token or its wall-clock limit.
pub fn run(recipe: &Recipe, ctx: RecipeContext) -> Result<(), RecipeError> {
    let mut engine = engine(&ctx.limits);
    let cancel = ctx.cancel.clone();
    let timed_out = Arc::new(AtomicBool::new(false));
    let host = ctx.host.clone();
    let log_host = host.clone();
    engine.on_print(move |s| {
        let _ = log_host.log(s);
    });
    let debug_host = host.clone();
    engine.on_debug(move |s, _, pos| {
        let _ = debug_host.log(&format!(
            "debug{}: {s}",
            location(pos.line(), pos.position())
        ));
    });
    let (stop, c, t) = (cancel.clone(), cancel.clone(), timed_out.clone());
    engine.on_progress(move |_| {
        if t.load(Ordering::SeqCst) {
            Some(Dynamic::from(Stop::TimedOut))
        } else if c.is_cancelled() {
            Some(Dynamic::from(Stop::Cancelled))
        } else {
            None
        }
    });
    register::register(&mut engine, &ctx);
    let ast = engine
        .compile(&recipe.text)
        .map_err(|e| syntax_error(recipe, &e))?;
    let mut scope = Scope::new();
    scope.push_constant("params", coerce::params_map(&ctx.params));

    // The watchdog ends the run at the wall-clock limit, model calls included.
    let (done, finished) = std::sync::mpsc::channel::<()>();
    let limit = ctx.limits.wall_clock;
    let t = timed_out.clone();
    let watchdog = std::thread::spawn(move || {
        if finished.recv_timeout(limit).is_err() {
            t.store(true, Ordering::SeqCst);
            stop.cancel();
        }
    });
    let result = engine.run_ast_with_scope(&mut scope, &ast);
    let _ = done.send(());
    let _ = watchdog.join();
    match result {
        Ok(()) => Ok(()),
        Err(e) => Err(runtime_error(recipe, &e, timed_out.load(Ordering::SeqCst))),
    }
}

fn runtime_error(recipe: &Recipe, e: &EvalAltResult, timed_out: bool) -> RecipeError {
    // Errors inside script functions are wrapped; the innermost one says where it happened.
    let mut inner = e;
    let mut pos = e.position();
    while let EvalAltResult::ErrorInFunctionCall(_, _, err, p) = inner {
        if !p.is_none() && pos.is_none() {
            pos = *p;
        }
        inner = err;
        if !inner.position().is_none() {
            pos = inner.position();
        }
    }
    let (kind, message) = match inner {
        EvalAltResult::ErrorTerminated(v, _) => match v.clone().try_cast::<Stop>() {
            _ if timed_out => (
                RecipeErrorKind::TimedOut,
                "stopped: the run exceeded its wall-clock limit".to_string(),
            ),
            Some(Stop::TimedOut) => (
                RecipeErrorKind::TimedOut,
                "stopped: the run exceeded its wall-clock limit".to_string(),
            ),
            Some(Stop::Cancelled) => (
                RecipeErrorKind::Cancelled,
                "stopped: the job was cancelled".to_string(),
            ),
            Some(Stop::LeaseLost) => (
                RecipeErrorKind::LeaseLost,
                "stopped: this attempt lost its lease on the job".to_string(),
            ),
            Some(Stop::Store(m)) => (
                RecipeErrorKind::Store,
                format!("stopped: the job store failed: {m}"),
            ),
            None => (RecipeErrorKind::Runtime, format!("stopped: {v}")),
        },
        EvalAltResult::ErrorRuntime(v, _) => (RecipeErrorKind::Runtime, v.to_string()),
        other => (RecipeErrorKind::Runtime, strip_position(other)),
    };
    RecipeError {
        recipe: recipe.name.clone(),
        line: pos.line(),
        column: pos.position(),
        message,
        kind,
    }
}

/// Rhai's messages end with " (line L, position C)"; ours carry the position separately.
fn strip_position(e: &EvalAltResult) -> String {
    let text = e.to_string();
    match text.rfind(" (line ") {
        Some(i) if text.ends_with(')') => text[..i].to_string(),
        _ => text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::ShapeModel;
    use crate::limits::Limit;
    use crate::model::train::TrainConfig;

    /// A host that accepts every report, or refuses every one with the error `refuse` makes.
    struct TestHost(Option<fn() -> HostError>);

    impl TestHost {
        fn answer(&self) -> Result<(), HostError> {
            self.0.map_or(Ok(()), |refuse| Err(refuse()))
        }
    }

    impl RecipeHost for TestHost {
        fn operation(&self, _: &Operation) -> Result<(), HostError> {
            self.answer()
        }
        fn log(&self, _: &str) -> Result<(), HostError> {
            self.answer()
        }
        fn progress(&self, _: f64, _: &str) -> Result<(), HostError> {
            self.answer()
        }
        fn artifact(&self, _: &Artifact) -> Result<(), HostError> {
            self.answer()
        }
        fn load_shape(&self, name: &str) -> Result<StoredShape, HostError> {
            self.answer()?;
            Err(HostError::NoSuchShape(name.into()))
        }
        fn save_shape(&self, _: &str, _: &StoredShape) -> Result<(), HostError> {
            self.answer()
        }
    }

    fn run_with(text: &str, refuse: Option<fn() -> HostError>) -> RecipeError {
        let config = TrainConfig::read_preset(std::path::Path::new("tiny")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let ctx = RecipeContext {
            worker: ModelWorker::start(ShapeModel::untrained(config, 1)),
            sandbox: Sandbox::new(&[dir.path().to_path_buf()], &dir.path().join("out")).unwrap(),
            host: Arc::new(TestHost(refuse)),
            params: serde_json::Map::new(),
            limits: Limits::default(),
            cancel: CancelToken::default(),
        };
        let recipe = Recipe {
            name: "t.rhai".into(),
            text: text.into(),
        };
        run(&recipe, ctx).unwrap_err()
    }

    /// What the host refuses decides whose failure it is: a lost lease and a broken store
    /// stop the run without blaming the recipe; a limit and a missing name are its errors.
    #[test]
    fn host_refusals_keep_their_kind() {
        let e = run_with("log(\"a\");", Some(|| HostError::LeaseLost));
        assert_eq!(e.kind, RecipeErrorKind::LeaseLost, "{e}");
        let e = run_with(
            "progress(0.5);",
            Some(|| HostError::Store("disk full".into())),
        );
        assert_eq!(e.kind, RecipeErrorKind::Store, "{e}");
        assert!(e.message.contains("disk full"), "{e}");
        let e = run_with(
            "log(\"a\");",
            Some(|| {
                let over = Budget::default().check(Limit::Events, "log", u64::MAX);
                HostError::Limit(over.unwrap_err())
            }),
        );
        assert_eq!(e.kind, RecipeErrorKind::Runtime, "{e}");
        assert!(e.message.contains("--max-events"), "{e}");
        assert_eq!(e.line, Some(1));
        let e = run_with("let s = load_shape(\"x\");", None);
        assert_eq!(e.kind, RecipeErrorKind::Runtime, "{e}");
        assert!(
            e.message.contains("no shape is saved under the name 'x'"),
            "{e}"
        );
    }

    /// Option maps are structs: unknown keys, wrong types and non-finite numbers are refused
    /// with the function's name, before any work.
    #[test]
    fn options_refuse_unknown_keys_and_bad_values() {
        for (text, needle) in [
            (
                "export_mesh(generate(1), \"x\", #{ colour: \"parts\" });",
                "unknown field `colour`",
            ),
            (
                "export_mesh(generate(1), \"x\", #{ format: \"stl\" });",
                "unknown variant `stl`",
            ),
            (
                "export_mesh(generate(1), \"x\", #{ resolution: \"big\" });",
                "invalid type",
            ),
            (
                "export_mesh(generate(1), \"x\", #{ band: parse_float(\"NaN\") });",
                "finite",
            ),
            ("invert(\"m.obj\", #{ seed: -1 });", "invert: invalid value"),
            (
                "let s = generate(1); s.translate([0], [0, 1, 0], #{ pivot: [0, 0, 0] });",
                "unknown field `pivot`",
            ),
            (
                "let s = generate(1); s.replace([0], s, [1], #{ fit: \"wide\" });",
                "replace: unknown variant `wide`",
            ),
        ] {
            let e = run_with(text, None);
            assert_eq!(e.kind, RecipeErrorKind::Runtime, "{text}: {e}");
            assert!(e.message.contains(needle), "{text}: {e}");
        }
    }
}
