//! Recipes as jobs, in process: the example recipes on the bundled model through a real SQLite
//! store, the sandbox, limits and cancellation, lineage and replay; and the store's own rules
//! (fencing, retries and backoff, priorities, paging, the event feed) on both stores, SQLite
//! and a real PostgreSQL (started by `tools/test`, its URL in `SPAGHETTI_TEST_POSTGRES`).

mod process;

use serde_json::{Value, json};
use spaghetti::edit::{ModelWorker, ShapeModel};
use spaghetti::jobs::lineage::{self, InputLineage};
use spaghetti::jobs::prune::{PruneReport, PruneRule};
use spaghetti::jobs::{
    Clock, Finish, JobFilter, JobRequest, JobState, JobStore, NewJob, PgStore, Runner,
    RunnerConfig, SqliteStore, StoreError, prepare_job,
};
use spaghetti::model::InversionConfig;
use spaghetti::recipe::{Limits, Recipe, RecipeErrorKind};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

fn worker() -> ModelWorker {
    static WORKER: OnceLock<ModelWorker> = OnceLock::new();
    WORKER
        .get_or_init(|| ModelWorker::start(ShapeModel::bundled().expect("bundled model loads")))
        .clone()
}

/// The bundled model's id: what the tests' jobs need.
fn model_id() -> String {
    worker().model().id().to_string()
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn config(limits: Limits) -> RunnerConfig {
    RunnerConfig {
        lease: Duration::from_secs(5),
        heartbeat: Duration::from_millis(100),
        limits,
        ..RunnerConfig::default()
    }
}

async fn setup(limits: Limits) -> (tempfile::TempDir, Arc<Runner<SqliteStore>>) {
    let dir = tempfile::tempdir().unwrap();
    let store = SqliteStore::open(&dir.path().join("data")).await.unwrap();
    (dir, Arc::new(Runner::new(store, worker(), config(limits))))
}

fn recipe(name: &str, text: &str) -> Recipe {
    Recipe {
        name: name.into(),
        text: text.into(),
    }
}

fn request<S: JobStore>(runner: &Runner<S>, r: Recipe, params: Value) -> JobRequest {
    let mut req = JobRequest::new(r, runner.worker().model().id(), vec![repo("examples")]);
    req.params = params.as_object().cloned().unwrap_or_default();
    req
}

async fn run<S: JobStore>(runner: &Runner<S>, req: JobRequest) -> spaghetti::jobs::Job {
    let job = runner
        .store()
        .submit(&prepare_job(req).unwrap())
        .await
        .unwrap()
        .job;
    runner.run_one(job.id).await.unwrap().expect("claimed");
    runner.store().get(job.id).await.unwrap().unwrap()
}

fn small() -> Value {
    json!({ "resolution": 64, "latent_steps": 8, "part_steps": 8, "code_steps": 8, "count": 2 })
}

#[tokio::test(flavor = "multi_thread")]
async fn every_example_recipe_runs_and_replays_byte_for_byte() {
    let (_dir, runner) = setup(Limits::default()).await;
    let scripts = [
        ("mix_parts.rhai", small(), 3),
        ("stretch_legs.rhai", small(), 6),
        ("interpolate_backs.rhai", small(), 6),
        (
            "invert.rhai",
            json!({ "mesh": "chairs/chair_00001.ply", "resolution": 64, "latent_steps": 8, "part_steps": 8, "code_steps": 8 }),
            3,
        ),
        ("generate_batch.rhai", small(), 6),
        ("demo.rhai", small(), 17),
    ];
    for (name, params, artifacts) in scripts {
        let r = Recipe::read(&repo(&format!("scripts/{name}"))).unwrap();
        let job = run(&runner, request(&runner, r, params)).await;
        assert_eq!(job.state, JobState::Succeeded, "{name}: {:?}", job.error);
        let rows = runner.store().artifacts(job.id).await.unwrap();
        assert_eq!(rows.len(), artifacts, "{name}: {rows:?}");
        for a in &rows {
            let bytes = std::fs::read(&a.path).unwrap();
            assert_eq!(bytes.len() as i64, a.bytes);
            assert_eq!(
                hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes)),
                a.sha256
            );
            if a.name.ends_with(".glb") {
                let mesh = spaghetti::mesh_io::read_mesh(&a.path).unwrap();
                assert!(mesh.faces.len() > 100, "{name}: {} is nearly empty", a.name);
            }
        }
        // Nothing but the published artifacts is left in the output folder.
        let left = std::fs::read_dir(&job.output_dir).unwrap().count();
        assert_eq!(
            left,
            artifacts,
            "{name}: stray files in {}",
            job.output_dir.display()
        );
    }
    // The demo (inversion, mixing, interpolation, generation) reproduces byte for byte.
    let demo = runner
        .store()
        .list(&Default::default())
        .await
        .unwrap()
        .into_iter()
        .find(|j| j.recipe_name == "demo.rhai")
        .unwrap();
    let report = lineage::replay(&runner, demo.id).await.unwrap();
    assert!(report.identical(), "{report:?}");
    assert_eq!(report.artifacts.len(), 17);
    assert!(report.changed_inputs.is_empty());
}

#[tokio::test(flavor = "multi_thread")]
async fn the_sandbox_refuses_paths_outside_with_positions() {
    let (dir, runner) = setup(Limits::default()).await;
    let cases = [
        (
            "let s = read_part_set(\"/etc/passwd\");",
            1,
            9,
            "not inside an input root",
        ),
        (
            "let s = invert(\"../Cargo.toml\");",
            1,
            9,
            "not inside an input root",
        ),
        (
            "let s = training_shape(0);\n  export_mesh(s, \"../x\", #{ resolution: 64 });",
            2,
            3,
            "'../x.glb' is refused",
        ),
        (
            "let s = training_shape(0);\nexport_mesh(s, \"/tmp/x\", #{ resolution: 64 });",
            2,
            1,
            "is refused",
        ),
        (
            "let s = training_shape(0);\ns.translate([0], [0, 1]);",
            2,
            3,
            "expected 3 numbers",
        ),
        (
            "export_mesh(training_shape(0), \"x\", #{ resolution: 64, colour: \"parts\" });",
            1,
            1,
            "unknown field `colour`",
        ),
        (
            "export_mesh(training_shape(0), \"x\", #{ resolution: 64, vertex_steps: 9 });",
            1,
            1,
            "'vertex_steps' must be at most 8",
        ),
    ];
    for (text, line, column, needle) in cases {
        let job = run(
            &runner,
            request(&runner, recipe("bad.rhai", text), json!({})),
        )
        .await;
        assert_eq!(job.state, JobState::Failed, "{text}");
        let e = job.error.clone().unwrap();
        assert_eq!(e["recipe"], "bad.rhai");
        assert_eq!(
            (e["line"].as_u64(), e["column"].as_u64()),
            (Some(line), Some(column)),
            "{text}: {e}"
        );
        assert!(
            e["message"].as_str().unwrap().contains(needle),
            "{text}: {e}"
        );
        assert_eq!(job.attempts, 1, "recipe errors are not retried");
    }
    assert!(!dir.path().join("x.glb").exists() && !Path::new("/tmp/x.glb").exists());

    // A syntax error is refused at submission, with line and column.
    let err = prepare_job(request(
        &runner,
        recipe("syntax.rhai", "let a = 1;\nlet b = (a + ;"),
        json!({}),
    ))
    .unwrap_err();
    assert_eq!(
        (err.line, err.column, err.kind),
        (Some(2), Some(14), RecipeErrorKind::Syntax)
    );
    assert!(err.to_string().starts_with("syntax.rhai:2:14: "), "{err}");
    // Module imports do not exist in the sandboxed language.
    assert!(
        prepare_job(request(
            &runner,
            recipe("m.rhai", "import \"x\" as y;"),
            json!({})
        ))
        .is_err()
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn runaway_recipes_are_stopped() {
    // The operation limit stops a tight infinite loop.
    let (_d, runner) = setup(Limits::default()).await;
    let job = run(
        &runner,
        request(
            &runner,
            recipe("spin.rhai", "let i = 0;\nloop { i += 1; }"),
            json!({}),
        ),
    )
    .await;
    assert_eq!(job.state, JobState::Failed);
    assert!(
        job.error.unwrap()["message"]
            .as_str()
            .unwrap()
            .contains("Too many operations")
    );

    // Size and depth limits.
    for (text, needle) in [
        ("let s = \"xx\";\nloop { s += s; }", "Length of string"),
        ("let a = [1];\nloop { a += a; }", "Size of array"),
        (
            "fn deeper(n) { deeper(n + 1) }\ndeeper(0);",
            "Stack overflow",
        ),
    ] {
        let job = run(
            &runner,
            request(&runner, recipe("big.rhai", text), json!({})),
        )
        .await;
        assert_eq!(job.state, JobState::Failed, "{text}");
        let e = job.error.unwrap();
        assert!(
            e["message"].as_str().unwrap().contains(needle),
            "{text}: {e}"
        );
    }

    // The wall clock stops a loop the operation limit would allow.
    let limits = Limits {
        max_operations: 0,
        wall_clock: Duration::from_millis(800),
        ..Limits::default()
    };
    let (_d, runner) = setup(limits).await;
    let start = Instant::now();
    let job = run(
        &runner,
        request(&runner, recipe("spin.rhai", "loop { }"), json!({})),
    )
    .await;
    assert_eq!(job.state, JobState::Failed);
    let e = job.error.unwrap();
    assert_eq!(e["kind"], "timed_out", "{e}");
    assert!(start.elapsed() < Duration::from_secs(10));

    // Cancelling a running job also stops a long model call (an inversion of 5000 steps).
    let (_d, runner) = setup(Limits::default()).await;
    let params = json!({ "mesh": "chairs/chair_00000.ply", "latent_steps": 5000, "part_steps": 5000, "code_steps": 5000 });
    let r = Recipe::read(&repo("scripts/invert.rhai")).unwrap();
    let job = runner
        .store()
        .submit(&prepare_job(request(&runner, r, params)).unwrap())
        .await
        .unwrap()
        .job;
    let (r2, id) = (runner.clone(), job.id);
    let running = tokio::spawn(async move { r2.run_one(id).await });
    loop {
        let events = runner.store().events(id, 0).await.unwrap();
        if events.iter().any(|e| e.kind == "progress") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let asked = Instant::now();
    runner.store().cancel(id).await.unwrap();
    let state = running.await.unwrap().unwrap();
    assert_eq!(state, Some(JobState::Cancelled));
    assert!(
        asked.elapsed() < Duration::from_secs(10),
        "{:?}",
        asked.elapsed()
    );
    assert!(runner.store().artifacts(id).await.unwrap().is_empty());
}

#[tokio::test(flavor = "multi_thread")]
async fn lineage_follows_saved_shapes_back_to_input_files() {
    let (_d, runner) = setup(Limits::default()).await;
    let r = Recipe::read(&repo("scripts/invert.rhai")).unwrap();
    let params = json!({ "mesh": "chairs/chair_00001.ply", "resolution": 64, "latent_steps": 8, "part_steps": 8, "code_steps": 8, "seed": 4 });
    let first = run(&runner, request(&runner, r, params)).await;
    assert_eq!(first.state, JobState::Succeeded);
    // The inversion records all its settings: the steps asked for and the defaults beside them.
    let events = runner.store().events(first.id, 0).await.unwrap();
    let invert = events
        .iter()
        .find(|e| e.kind == "operation" && e.data["name"] == "invert")
        .unwrap();
    let inversion = &invert.data["args"]["inversion"];
    assert_eq!(inversion["code_steps"], 8, "{inversion}");
    assert_eq!(inversion["seed"], 4, "{inversion}");
    let defaults = InversionConfig::new();
    assert_eq!(inversion["code_lr"], defaults.code_lr, "{inversion}");
    assert_eq!(inversion["patience"], Value::Null, "{inversion}");
    assert!(inversion["precision"].is_string(), "{inversion}");
    let text = "let s = load_shape(\"chair_00001\");\nlet legs = s.parts_labelled(\"legs\");\n\
                if legs.is_empty() { throw \"no legs\"; }\n\
                export_mesh(s.translate(legs, [0.0, -0.1, 0.0]), \"moved\", #{ resolution: 64 });";
    let second = run(
        &runner,
        request(&runner, recipe("move.rhai", text), json!({})),
    )
    .await;
    assert_eq!(second.state, JobState::Succeeded, "{:?}", second.error);

    // The export records how the mesh was extracted: an inverted shape keeps its parts in
    // mirror pairs, and a translation of every leg keeps them, so it was mirrored.
    let events = runner.store().events(second.id, 0).await.unwrap();
    let export = events
        .iter()
        .find(|e| e.kind == "operation" && e.data["name"] == "export_mesh")
        .unwrap();
    let args = &export.data["args"];
    assert_eq!(args["mirrored"], true, "{args}");
    assert!(
        (args["min_piece"].as_f64().unwrap() - 0.005).abs() < 1e-9,
        "{args}"
    );
    assert!(args["dropped_pieces"].is_u64(), "{args}");
    let moved = runner.store().artifacts(second.id).await.unwrap();
    let glb = moved.iter().find(|a| a.name == "moved.glb").unwrap();
    let l = lineage::lineage_of(runner.store(), &glb.sha256)
        .await
        .unwrap();
    assert_eq!(l.job, second.id);
    let [
        InputLineage::Shape {
            name,
            made_by: Some(parent),
            ..
        },
    ] = l.inputs.as_slice()
    else {
        panic!("{l:?}");
    };
    assert_eq!(name, "chair_00001");
    assert_eq!(parent.job, first.id);
    assert!(
        parent.seeds.iter().any(|s| s["seed"] == 4),
        "{:?}",
        parent.seeds
    );
    let expected = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(
        std::fs::read(repo("examples/chairs/chair_00001.ply")).unwrap(),
    ));
    assert!(parent.inputs.iter().any(
        |i| matches!(i, InputLineage::File { path, sha256 } if path.ends_with("chair_00001.ply") && *sha256 == expected)
    ));
    let tree = lineage::render(&l);
    assert!(
        tree.contains("input   shape 'chair_00001'") && tree.contains("chair_00001.ply"),
        "{tree}"
    );

    // A shape saved by a job that failed afterwards is not visible to later jobs.
    let ghost = "save_shape(training_shape(0), \"ghost\");\nthrow \"fails after saving\";";
    assert_eq!(
        run(
            &runner,
            request(&runner, recipe("g.rhai", ghost), json!({}))
        )
        .await
        .state,
        JobState::Failed
    );
    let load = run(
        &runner,
        request(
            &runner,
            recipe("l.rhai", "load_shape(\"ghost\");"),
            json!({}),
        ),
    )
    .await;
    assert_eq!(load.state, JobState::Failed);
    assert!(
        load.error.unwrap()["message"]
            .as_str()
            .unwrap()
            .contains("no shape is saved")
    );
}

/// A store the store tests run on, opened fresh and empty.
trait TestStore: JobStore + Sized {
    async fn fresh(dir: &Path, clock: Clock, backoff: Duration) -> Self;
    /// Whether `sql`, run on the database directly (not through the store), succeeds.
    async fn raw(&self, sql: &str) -> bool;
    /// The store's prune.
    async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError>;
}

impl TestStore for SqliteStore {
    async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError> {
        SqliteStore::prune(self, rule, dry_run).await
    }

    async fn fresh(dir: &Path, clock: Clock, backoff: Duration) -> Self {
        let store = SqliteStore::open(&dir.join("data")).await.unwrap();
        store.with_clock(clock).with_backoff(backoff)
    }

    async fn raw(&self, sql: &str) -> bool {
        let url = format!(
            "sqlite://{}",
            self.data_dir().join("spaghetti.db").display()
        );
        let pool = sqlx::SqlitePool::connect(&url).await.unwrap();
        sqlx::query(sqlx::AssertSqlSafe(sql))
            .execute(&pool)
            .await
            .is_ok()
    }
}

impl TestStore for PgStore {
    async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError> {
        PgStore::prune(self, rule, dry_run).await
    }

    async fn fresh(dir: &Path, clock: Clock, backoff: Duration) -> Self {
        let name = format!("test_{}", dir.file_name().unwrap().to_string_lossy());
        let store = PgStore::open(&process::postgres_database(&name), &dir.join("data"))
            .await
            .unwrap();
        store.with_clock(clock).with_backoff(backoff)
    }

    async fn raw(&self, sql: &str) -> bool {
        sqlx::query(sqlx::AssertSqlSafe(sql))
            .execute(self.pool())
            .await
            .is_ok()
    }
}

/// Defines the module `$name` with the store test `$name` on each store.
macro_rules! on_both_stores {
    ($name:ident) => {
        mod $name {
            #[tokio::test(flavor = "multi_thread")]
            async fn sqlite() {
                super::$name::<spaghetti::jobs::SqliteStore>().await
            }

            #[tokio::test(flavor = "multi_thread")]
            async fn postgres() {
                super::$name::<spaghetti::jobs::PgStore>().await
            }
        }
    };
}

/// Asserts that `owner` finds no job to claim, for `why`.
async fn nothing_to_claim(store: &impl JobStore, owner: &str, why: &str) {
    let claimed = store
        .claim(owner, &model_id(), Duration::from_secs(5), None)
        .await
        .unwrap();
    assert!(claimed.is_none(), "{why}");
}

fn plain_job<S: JobStore>(runner: &Runner<S>, max_attempts: i64) -> NewJob {
    let mut req = request(runner, recipe("log.rhai", "log(\"hi\");"), json!({}));
    req.max_attempts = max_attempts;
    prepare_job(req).unwrap()
}

/// A runner whose store's clock stands at 1,000,000 ms until the test moves it; retries back
/// off `backoff` at first.
async fn setup_with_manual_clock<S: TestStore>(
    backoff: Duration,
) -> (tempfile::TempDir, Clock, Runner<S>) {
    let dir = tempfile::tempdir().unwrap();
    let clock = Clock::manual(1_000_000);
    let store = S::fresh(dir.path(), clock.clone(), backoff).await;
    let runner = Runner::new(store, worker(), config(Limits::default()));
    (dir, clock, runner)
}

on_both_stores!(a_stale_attempt_cannot_write_after_a_takeover);
async fn a_stale_attempt_cannot_write_after_a_takeover<S: TestStore>() {
    let (_dir, clock, runner) = setup_with_manual_clock::<S>(Duration::from_secs(2)).await;
    let store = runner.store();
    let id = store.submit(&plain_job(&runner, 3)).await.unwrap().job.id;
    let old = store
        .claim("a", &model_id(), Duration::from_millis(50), None)
        .await
        .unwrap()
        .unwrap();
    nothing_to_claim(store, "b", "the job is not claimable yet").await;
    // The lease runs out on the store's clock, not on a sleep.
    clock.advance(Duration::from_millis(49));
    nothing_to_claim(store, "b", "the lease has 1 ms left").await;
    clock.advance(Duration::from_millis(2));
    let new = store
        .claim("b", &model_id(), Duration::from_secs(5), None)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        (new.job.id, new.fence, new.job.attempts),
        (id, old.fence + 1, 2)
    );
    let stale = |r: Result<(), StoreError>| matches!(r, Err(StoreError::LeaseLost(_)));
    assert!(stale(store.append(&old, "log", &json!({})).await));
    assert!(stale(store.save_shape(&old, "x", "00", b"x").await));
    assert!(matches!(
        store.heartbeat(&old, Duration::from_secs(1)).await,
        Err(StoreError::LeaseLost(_))
    ));
    assert!(stale(
        store
            .finish(&old, Finish::Cancelled, Box::new(|| Ok(())))
            .await
    ));
    store
        .append(&new, "log", &json!({ "message": "mine" }))
        .await
        .unwrap();
    store
        .finish(&new, Finish::Succeeded(vec![]), Box::new(|| Ok(())))
        .await
        .unwrap();
    let job = store.get(id).await.unwrap().unwrap();
    assert_eq!((job.state, job.attempts), (JobState::Succeeded, 2));

    // The event log is append-only, in the database itself.
    assert!(!store.raw("UPDATE events SET kind = 'x'").await);
    assert!(!store.raw("DELETE FROM events").await);
    assert!(store.raw("SELECT 1 FROM events").await);
}

on_both_stores!(retryable_failures_back_off_then_fail_for_good);
async fn retryable_failures_back_off_then_fail_for_good<S: TestStore>() {
    let (_dir, clock, runner) = setup_with_manual_clock::<S>(Duration::from_secs(60)).await;
    let store = runner.store();
    let id = store.submit(&plain_job(&runner, 2)).await.unwrap().job.id;
    let failing = Finish::Failed {
        error: json!({ "message": "disk full" }),
        retry: true,
    };
    let lease = store
        .claim("w", &model_id(), Duration::from_secs(5), None)
        .await
        .unwrap()
        .unwrap();
    store
        .finish(&lease, failing.clone(), Box::new(|| Ok(())))
        .await
        .unwrap();
    assert_eq!(
        store.get(id).await.unwrap().unwrap().state,
        JobState::Queued
    );
    nothing_to_claim(store, "w", "backing off").await;
    clock.advance(Duration::from_secs(59));
    nothing_to_claim(
        store,
        "w",
        "still backing off a second before the retry is due",
    )
    .await;
    clock.advance(Duration::from_secs(1));
    let lease = store
        .claim("w", &model_id(), Duration::from_secs(5), None)
        .await
        .unwrap()
        .unwrap();
    store
        .finish(&lease, failing, Box::new(|| Ok(())))
        .await
        .unwrap();
    let job = store.get(id).await.unwrap().unwrap();
    assert_eq!((job.state, job.attempts), (JobState::Failed, 2));
    assert_eq!(job.error.unwrap()["message"], "disk full");
    // A manual retry queues it again and the runner finishes it.
    store.retry(id).await.unwrap();
    assert_eq!(runner.run_one(id).await.unwrap(), Some(JobState::Succeeded));
    // Terminal jobs cannot be cancelled; queued ones are cancelled at once.
    assert!(matches!(
        store.cancel(id).await,
        Err(StoreError::WrongState { .. })
    ));
    let queued = store.submit(&plain_job(&runner, 1)).await.unwrap().job.id;
    assert_eq!(
        store.cancel(queued).await.unwrap().state,
        JobState::Cancelled
    );
    assert!(runner.run_one(queued).await.unwrap().is_none());
}

#[tokio::test(flavor = "multi_thread")]
async fn every_example_in_the_recipe_guide_runs() {
    let (_d, runner) = setup(Limits::default()).await;
    let blocks = |file: &str| -> Vec<String> {
        std::fs::read_to_string(repo(file))
            .unwrap()
            .split("```rhai\n")
            .skip(1)
            .map(|block| block.split("```").next().unwrap().to_string())
            .collect()
    };
    let mut examples = blocks("docs/recipes.md");
    assert!(examples.len() >= 18, "{} examples", examples.len());
    // The README's example too, at a lower resolution.
    let readme = blocks("README.md");
    assert_eq!(readme.len(), 1);
    examples.push(readme[0].replace("resolution: 256", "resolution: 64"));
    for (i, text) in examples.iter().enumerate() {
        let name = format!("guide_{i}.rhai");
        let params = json!({ "base": 1 });
        let job = run(&runner, request(&runner, recipe(&name, text), params)).await;
        assert_eq!(job.state, JobState::Succeeded, "{text}\n{:?}", job.error);
    }
}

on_both_stores!(higher_priority_jobs_are_claimed_first);
async fn higher_priority_jobs_are_claimed_first<S: TestStore>() {
    let (_d, _clock, runner) = setup_with_manual_clock::<S>(Duration::from_secs(2)).await;
    let store = runner.store();
    let low = store.submit(&plain_job(&runner, 1)).await.unwrap().job.id;
    let mut urgent = plain_job(&runner, 1);
    urgent.priority = 5;
    let high = store.submit(&urgent).await.unwrap().job.id;
    let first = store
        .claim("w", &model_id(), Duration::from_secs(5), None)
        .await
        .unwrap()
        .unwrap();
    let second = store
        .claim("w", &model_id(), Duration::from_secs(5), None)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((first.job.id, second.job.id), (high, low));
}

#[test]
fn the_shared_worker_batches_concurrent_meshes_without_changing_them() {
    let w = worker();
    let options = spaghetti::geometry::RefineOptions {
        resolution: 64,
        ..Default::default()
    };
    let direct: Vec<_> = (0..3)
        .map(|i| {
            let m = w.model();
            let set = m.training_shape(i).unwrap();
            m.mesh(
                &m.prepare(&set).unwrap(),
                &options,
                spaghetti::edit::Coloring::Parts,
            )
            .unwrap()
            .0
        })
        .collect();
    let before = w.stats().snapshot();
    let threads: Vec<_> = (0..3)
        .map(|i| {
            let w = w.clone();
            std::thread::spawn(move || {
                let set = w.model().training_shape(i).unwrap();
                let prepared = w.prepare(&set).unwrap();
                let cancel = spaghetti::limits::CancelToken::new();
                w.mesh(
                    &prepared,
                    &options,
                    spaghetti::edit::Coloring::Parts,
                    &cancel,
                )
                .unwrap()
                .0
            })
        })
        .collect();
    for (t, expected) in threads.into_iter().zip(&direct) {
        let mesh = t.join().unwrap();
        assert_eq!(mesh.positions, expected.positions);
        assert_eq!(mesh.faces, expected.faces);
        assert_eq!(mesh.face_parts, expected.face_parts);
    }
    let after = w.stats().snapshot();
    assert!(after.0 - before.0 >= 6, "every mesh went through the queue");
}

on_both_stores!(lists_page_by_id_and_filter_by_creation_time_and_the_feed_follows_every_job);
async fn lists_page_by_id_and_filter_by_creation_time_and_the_feed_follows_every_job<
    S: TestStore,
>() {
    let (_dir, clock, runner) = setup_with_manual_clock::<S>(Duration::from_secs(2)).await;
    let store = runner.store().clone();
    assert_eq!(store.last_event_id().await.unwrap(), 0);
    let mut ids = Vec::new();
    for _ in 0..5 {
        // Plain jobs are identical: one idempotent submission would be one job.
        let mut job = plain_job(&runner, 1);
        job.priority = ids.len() as i64;
        ids.push(store.submit(&job).await.unwrap().job.id);
        clock.advance(Duration::from_secs(60));
    }
    let list = |filter: JobFilter| {
        let store = store.clone();
        async move {
            let jobs = store.list(&filter).await.unwrap();
            jobs.iter().map(|j| j.id).collect::<Vec<_>>()
        }
    };
    let page = |before| JobFilter {
        limit: Some(2),
        before,
        ..JobFilter::default()
    };
    assert_eq!(list(page(None)).await, [ids[4], ids[3]]);
    assert_eq!(list(page(Some(ids[3]))).await, [ids[2], ids[1]]);
    assert_eq!(list(page(Some(ids[1]))).await, [ids[0]]);
    let window = JobFilter {
        created_from_ms: Some(1_000_000 + 60_000),
        created_until_ms: Some(1_000_000 + 3 * 60_000),
        ..JobFilter::default()
    };
    assert_eq!(list(window).await, [ids[2], ids[1]]);

    // The feed: every job's events in order, from any point, in bounded batches.
    let all = store.events_after(0, 100).await.unwrap();
    let queued: Vec<_> = all.iter().map(|e| (e.job_id, e.kind.as_str())).collect();
    assert_eq!(
        queued,
        ids.iter().map(|&id| (id, "state")).collect::<Vec<_>>()
    );
    assert_eq!(store.last_event_id().await.unwrap(), all[4].id);
    let rest = store.events_after(all[1].id, 2).await.unwrap();
    assert_eq!(
        rest.iter().map(|e| e.id).collect::<Vec<_>>(),
        [all[2].id, all[3].id]
    );
    store.cancel(ids[0]).await.unwrap();
    let after = store.events_after(all[4].id, 100).await.unwrap();
    assert_eq!(after.len(), 1);
    assert_eq!(
        (after[0].job_id, &after[0].data["state"]),
        (ids[0], &json!("cancelled"))
    );
}

on_both_stores!(concurrent_claimers_take_every_job_exactly_once);
async fn concurrent_claimers_take_every_job_exactly_once<S: TestStore>() {
    let (_dir, _clock, runner) = setup_with_manual_clock::<S>(Duration::from_secs(2)).await;
    let store = runner.store().clone();
    let mut ids = Vec::new();
    for i in 0..60 {
        let mut job = plain_job(&runner, 1);
        job.priority = i % 4;
        ids.push(store.submit(&job).await.unwrap().job.id);
    }
    let claimers: Vec<_> = (0..8)
        .map(|w| {
            let store = store.clone();
            tokio::spawn(async move {
                let mut taken = Vec::new();
                let owner = format!("w{w}");
                while let Some(lease) = store
                    .claim(&owner, &model_id(), Duration::from_secs(30), None)
                    .await
                    .unwrap()
                {
                    store.append(&lease, "log", &json!({})).await.unwrap();
                    let done = Finish::Succeeded(vec![]);
                    store
                        .finish(&lease, done, Box::new(|| Ok(())))
                        .await
                        .unwrap();
                    taken.push(lease.job.id);
                }
                taken
            })
        })
        .collect();
    let mut taken = Vec::new();
    for c in claimers {
        taken.extend(c.await.unwrap());
    }
    taken.sort_unstable();
    assert_eq!(taken, ids, "every job claimed once");
    // The feed has every event once, in id order: queued, running, log, succeeded per job.
    let feed = store.events_after(0, 10_000).await.unwrap();
    assert!(feed.windows(2).all(|w| w[0].id < w[1].id));
    assert_eq!(feed.len(), 4 * ids.len());
    for id in ids {
        let kinds: Vec<_> = feed
            .iter()
            .filter(|e| e.job_id == id)
            .map(|e| (e.kind.as_str(), e.data["state"].as_str().unwrap_or("")))
            .collect();
        assert_eq!(
            kinds,
            [
                ("state", "queued"),
                ("state", "running"),
                ("log", ""),
                ("state", "succeeded")
            ]
        );
    }
}

on_both_stores!(a_job_is_claimed_only_by_a_worker_with_its_model);
async fn a_job_is_claimed_only_by_a_worker_with_its_model<S: TestStore>() {
    let (_dir, _clock, runner) = setup_with_manual_clock::<S>(Duration::from_secs(2)).await;
    let store = runner.store();
    let mut other = plain_job(&runner, 1);
    other.model_id = "another-model".into();
    let theirs = store.submit(&other).await.unwrap().job.id;
    let mine = store.submit(&plain_job(&runner, 1)).await.unwrap().job.id;
    let lease = Duration::from_secs(5);
    // Even asked for by id, a job for another model is left to a worker that has it.
    let asked = store.claim("w", &model_id(), lease, Some(theirs)).await;
    assert!(asked.unwrap().is_none());
    assert!(runner.run_one(theirs).await.unwrap().is_none());
    let first = store.claim("w", &model_id(), lease, None).await.unwrap();
    assert_eq!(first.map(|l| l.job.id), Some(mine));
    nothing_to_claim(store, "w", "the other job needs another model").await;
    let job = store.get(theirs).await.unwrap().unwrap();
    assert_eq!(job.state, JobState::Queued);
    // Replaying it here is refused before anything is submitted.
    let replay = lineage::replay(&runner, theirs).await;
    assert!(matches!(
        replay,
        Err(lineage::LineageError::OtherModel { .. })
    ));
    assert_eq!(store.list(&JobFilter::default()).await.unwrap().len(), 2);
    let elsewhere = store
        .claim("v", "another-model", lease, None)
        .await
        .unwrap();
    assert_eq!(elsewhere.map(|l| l.job.id), Some(theirs));
}

on_both_stores!(a_prune_removes_what_no_kept_job_depends_on);
/// `prune` removes finished jobs with their events, saved shapes and folders, keeps the jobs
/// that kept jobs loaded shapes from and the newest shape under each name, archives what it
/// removed, and leaves what stays append-only (the CLI test adds the file's shrinking).
async fn a_prune_removes_what_no_kept_job_depends_on<S: TestStore>() {
    let dir = tempfile::tempdir().unwrap();
    let store = S::fresh(dir.path(), Clock::system(), Duration::from_secs(2)).await;
    let runner = Runner::new(store.clone(), worker(), config(Limits::default()));
    let run_text = async |text: &str| {
        let job = run(&runner, request(&runner, recipe("p.rhai", text), json!({}))).await;
        assert_eq!(job.state, JobState::Succeeded, "{text}: {:?}", job.error);
        job
    };
    let saver =
        run_text(r#"save_shape(training_shape(0), "base"); save_shape(training_shape(1), "old");"#)
            .await;
    let replaced = run_text(r#"save_shape(training_shape(2), "old");"#).await;
    let mut chatters = Vec::new();
    for _ in 0..5 {
        chatters.push(run_text("for i in 0..60 { log(`line ${i}`); }").await);
    }
    let user = run_text(
        r#"let b = load_shape("base"); export_mesh(b, "b", #{ resolution: 32, preview: false });"#,
    )
    .await;
    let user_mesh = user.output_dir.join("b.glb");
    assert!(user_mesh.exists());

    let keep = |keep| PruneRule {
        before_ms: None,
        keep: Some(keep),
    };
    let dry = store.prune(keep(0), true).await.unwrap();
    // With nothing kept by the rule, the newest "base" and "old" still keep their jobs.
    assert_eq!(
        (dry.matched, dry.removed, dry.prune),
        (8, 6, None),
        "{dry:?}"
    );
    let report = store.prune(keep(1), false).await.unwrap();
    // `user` is the newest; `saver` stays for it; `replaced` saved the newest "old".
    assert_eq!(
        (report.matched, report.removed, report.kept_for_lineage),
        (7, 5, 2),
        "{report:?}"
    );
    assert!(report.events > 5 * 60, "{report:?}");
    let archive = std::fs::read_to_string(report.archive.as_ref().unwrap()).unwrap();
    let lines: Vec<Value> = archive
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    let mut archived: Vec<i64> = lines
        .iter()
        .map(|l| l["job"]["id"].as_i64().unwrap())
        .collect();
    archived.sort();
    assert_eq!(archived, chatters.iter().map(|j| j.id).collect::<Vec<_>>());
    assert!(
        lines
            .iter()
            .all(|l| l["events"].as_array().unwrap().len() > 60)
    );
    let mut left: Vec<i64> = store
        .list(&JobFilter::default())
        .await
        .unwrap()
        .iter()
        .map(|j| j.id)
        .collect();
    left.sort();
    assert_eq!(left, vec![saver.id, replaced.id, user.id]);
    for gone in &chatters {
        assert!(store.events(gone.id, 0).await.unwrap().is_empty());
    }
    assert!(user_mesh.exists(), "a kept job's files stay");
    assert_eq!(
        store.shape_named("base").await.unwrap().unwrap().job_id,
        saver.id
    );
    // What stays is still append-only.
    let delete = format!("DELETE FROM events WHERE job_id = {}", user.id);
    assert!(
        !store.raw(&delete).await,
        "an event of a kept job was deleted"
    );
    let again = store.prune(keep(1), false).await.unwrap();
    assert_eq!(again.removed, 0, "{again:?}");
}
