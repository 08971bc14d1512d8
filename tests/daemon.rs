//! The daemon and the CLI as processes: a real HTTP server on loopback, kill -9 of a worker in
//! the middle of a job, concurrent submissions, pipelines and the main job.

mod process;

use process::{Daemon, bin, http, json_of, wait_for};
use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn cli(args: &[&str]) -> Output {
    bin().args(args).output().expect("binary runs")
}

fn ok(args: &[&str]) -> String {
    ok_in(
        Path::new(env!("CARGO_BIN_EXE_spaghetti")),
        Path::new(env!("CARGO_MANIFEST_DIR")),
        args,
    )
}

fn job(addr: &str, id: i64) -> Value {
    let (status, body) = http(addr, "GET", &format!("/jobs/{id}"), &[], "");
    assert_eq!(status, 200, "{body}");
    json_of(&body)
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if e.path().is_dir() {
                out.extend(files_under(&e.path()));
            } else {
                out.push(e.path());
            }
        }
    }
    out
}

const SLOW_RECIPE: &str = "for i in 0..8 {\n    progress(i.to_float() / 8.0, `mesh ${i}`);\n    \
    export_mesh(training_shape(i), `m${i}`, #{ resolution: 128, preview: false });\n}";

#[test]
fn a_killed_worker_s_job_completes_once_after_restart() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let body = json!({ "recipe_text": SLOW_RECIPE, "recipe_name": "slow.rhai" }).to_string();
    for round in 0..3 {
        let mut daemon = Daemon::start(&data, &["--lease", "2", "--jobs", "1"]);
        let (status, reply) = http(&daemon.addr, "POST", "/jobs", &[], &body);
        assert_eq!(status, 201, "{reply}");
        let id = json_of(&reply)["id"].as_i64().unwrap();
        let output = PathBuf::from(json_of(&reply)["output_dir"].as_str().unwrap());
        // Kill it once two meshes of the attempt are staged.
        let events = format!("/jobs/{id}/events?follow=false");
        wait_for("two staged artifacts", Duration::from_secs(120), || {
            let (_, sse) = http(&daemon.addr, "GET", &events, &[], "");
            sse.matches("event: artifact").count() >= 2
        });
        daemon.kill();
        let visible: Vec<_> = files_under(&output)
            .into_iter()
            .filter(|p| {
                !p.strip_prefix(&output)
                    .unwrap()
                    .to_string_lossy()
                    .starts_with(".staging-")
            })
            .collect();
        assert!(
            visible.is_empty(),
            "round {round}: visible before success: {visible:?}"
        );

        let daemon = Daemon::start(&data, &["--lease", "2", "--jobs", "1"]);
        wait_for("the takeover to finish", Duration::from_secs(120), || {
            job(&daemon.addr, id)["state"] == "succeeded"
        });
        let j = job(&daemon.addr, id);
        assert_eq!(j["attempts"], 2, "round {round}: {j}");
        let (_, sse) = http(&daemon.addr, "GET", &events, &[], "");
        assert_eq!(sse.matches("\"state\":\"succeeded\"").count(), 1, "{sse}");
        assert!(sse.contains("\"took_over\":true"), "{sse}");
        let (_, list) = http(
            &daemon.addr,
            "GET",
            &format!("/jobs/{id}/artifacts"),
            &[],
            "",
        );
        let artifacts = json_of(&list);
        assert_eq!(artifacts.as_array().unwrap().len(), 16, "{artifacts}");
        for a in artifacts.as_array().unwrap() {
            let bytes = std::fs::read(a["path"].as_str().unwrap()).unwrap();
            let sha = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes));
            assert_eq!(a["sha256"], sha.as_str());
        }
        // Exactly the artifacts, nothing staged or temporary left.
        assert_eq!(files_under(&output).len(), 16, "{:?}", files_under(&output));
    }
}

#[test]
fn concurrent_http_submissions_are_neither_lost_nor_doubled() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &["--jobs", "2"]);
    let addr = daemon.addr.clone();
    let threads: Vec<_> = (0..200)
        .map(|i| {
            let addr = addr.clone();
            std::thread::spawn(move || {
                // Even submissions carry a key shared by pairs (with the same request, as a
                // client's retry would): 50 keys, 100 requests.
                let key = format!("key-{}", i / 4);
                let n = if i % 2 == 0 {
                    key.clone()
                } else {
                    i.to_string()
                };
                let body = json!({ "recipe_text": format!("log(\"{n}\");"), "params": { "n": n } })
                    .to_string();
                let headers: Vec<(&str, &str)> = if i % 2 == 0 {
                    vec![("Idempotency-Key", key.as_str())]
                } else {
                    vec![]
                };
                let (status, reply) = http(&addr, "POST", "/jobs", &headers, &body);
                (i, status, json_of(&reply)["id"].as_i64().unwrap())
            })
        })
        .collect();
    let results: Vec<(usize, u16, i64)> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    let mut keyed: std::collections::HashMap<usize, Vec<(u16, i64)>> = Default::default();
    for &(i, status, id) in &results {
        if i % 2 == 0 {
            keyed.entry(i / 4).or_default().push((status, id));
        } else {
            assert_eq!(status, 201);
        }
    }
    assert_eq!(keyed.len(), 50);
    for (key, replies) in &keyed {
        assert_eq!(replies.len(), 2);
        assert_eq!(replies[0].1, replies[1].1, "key {key} made two jobs");
        let mut statuses: Vec<u16> = replies.iter().map(|r| r.0).collect();
        statuses.sort();
        assert_eq!(statuses, vec![200, 201], "key {key}");
    }
    let mut ids: Vec<i64> = results.iter().map(|r| r.2).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 150);
    let (_, all) = http(&addr, "GET", "/jobs?limit=1000", &[], "");
    assert_eq!(json_of(&all).as_array().unwrap().len(), 150);
    wait_for("all jobs to run", Duration::from_secs(120), || {
        let (_, done) = http(&addr, "GET", "/jobs?state=succeeded&limit=1000", &[], "");
        json_of(&done).as_array().unwrap().len() == 150
    });
}

#[test]
fn the_api_reports_bad_requests_clearly_and_serves_artifacts() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &["--recipes", "scripts"]);
    let a = daemon.addr.as_str();
    let (status, body) = http(a, "GET", "/health", &[], "");
    assert_eq!(status, 200);
    assert_eq!(json_of(&body)["status"], "ok");

    let (status, body) = http(
        a,
        "POST",
        "/jobs",
        &[],
        "{\"recipe\": \"mix_parts.rhai\",\n \"params\": [}",
    );
    assert_eq!(status, 400);
    let e = json_of(&body);
    assert_eq!(
        (e["line"].as_u64(), e["column"].as_u64()),
        (Some(2), Some(11)),
        "{e}"
    );
    let (status, body) = http(
        a,
        "POST",
        "/validate",
        &[],
        &json!({ "recipe_text": "let x = ;" }).to_string(),
    );
    assert_eq!(status, 400);
    assert_eq!(
        (
            json_of(&body)["line"].as_u64(),
            json_of(&body)["column"].as_u64()
        ),
        (Some(1), Some(9))
    );
    let (status, _) = http(
        a,
        "POST",
        "/validate",
        &[],
        &json!({ "recipe": "demo.rhai" }).to_string(),
    );
    assert_eq!(status, 200);
    let (status, body) = http(
        a,
        "POST",
        "/jobs",
        &[],
        &json!({ "recipe": "../Cargo.toml" }).to_string(),
    );
    assert_eq!(status, 400, "{body}");
    let (status, _) = http(a, "GET", "/jobs/999", &[], "");
    assert_eq!(status, 404);

    let body = json!({ "recipe": "mix_parts.rhai", "params": { "resolution": 64 } }).to_string();
    let (status, reply) = http(a, "POST", "/jobs", &[], &body);
    assert_eq!(status, 201, "{reply}");
    let id = json_of(&reply)["id"].as_i64().unwrap();
    wait_for("the job", Duration::from_secs(60), || {
        job(a, id)["state"] == "succeeded"
    });
    let (status, glb) = http(
        a,
        "GET",
        &format!("/jobs/{id}/artifacts/mixed.glb"),
        &[],
        "",
    );
    assert_eq!(status, 200);
    assert!(glb.starts_with("glTF"));
    let (_, sse) = http(a, "GET", &format!("/jobs/{id}/events"), &[], "");
    for kind in [
        "event: state",
        "event: operation",
        "event: log",
        "event: artifact",
    ] {
        assert!(sse.contains(kind), "{kind} missing: {sse}");
    }
    let (status, _) = http(a, "POST", &format!("/jobs/{id}/cancel"), &[], "");
    assert_eq!(status, 409, "a finished job cannot be cancelled");

    // Off loopback the daemon insists on a token; with one, requests must carry it.
    let out = cli(&[
        "serve",
        "--listen",
        "0.0.0.0:0",
        "--data",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bearer token"));
    let guarded = Daemon::start(&dir.path().join("data2"), &["--token", "s3cret"]);
    assert_eq!(http(&guarded.addr, "GET", "/health", &[], "").0, 401);
    let auth = [("Authorization", "Bearer s3cret")];
    assert_eq!(http(&guarded.addr, "GET", "/health", &auth, "").0, 200);
}

#[test]
fn pipelines_run_resume_and_report_yaml_errors_with_positions() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let d = data.to_str().unwrap();
    let out = dir.path().join("inverted");
    let args = [
        "pipeline",
        "run",
        "pipelines/invert-folder.yaml",
        "--data",
        d,
        "--output",
        out.to_str().unwrap(),
        "-p",
        "latent_steps=8",
        "-p",
        "part_steps=8",
        "-p",
        "code_steps=8",
        "-p",
        "resolution=64",
    ];
    let first = cli(&args);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(
        err.contains("3 inputs, 0 already succeeded") && err.contains("[3/3]"),
        "{err}"
    );
    for stem in ["chair_00000", "chair_00001", "chair_00002"] {
        assert!(
            out.join(stem).join(format!("{stem}.glb")).is_file(),
            "{stem}"
        );
        assert!(
            out.join(stem).join(format!("{stem}.png")).is_file(),
            "{stem}"
        );
    }
    let again = cli(&args);
    assert!(again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("3 already succeeded, running 0"), "{err}");

    let sweep = dir.path().join("sweep");
    ok(&[
        "pipeline",
        "run",
        "pipelines/mix-sweep.yaml",
        "--data",
        d,
        "--output",
        sweep.to_str().unwrap(),
        "-p",
        "resolution=64",
    ]);
    assert_eq!(std::fs::read_dir(&sweep).unwrap().count(), 4);

    let bad = dir.path().join("bad.yaml");
    let in_range =
        |extra: &str| format!("recipe: x.rhai\ninputs:\n  glob: '*.ply'\noutput: o\n{extra}\n");
    // (file, what the message says, whether it has a line and column: values that are valid
    // YAML but out of range for a job have none)
    for (text, needle, positioned) in [
        (
            "recipe: ../x.rhai\ninputs:\n  glob: '*.ply'\noutput: o\nconcurency: 2\n".to_string(),
            "concurency",
            true,
        ),
        (
            "recipe: x.rhai\ninputs: [unclosed\n".to_string(),
            "line 2",
            true,
        ),
        (in_range("concurrency: many"), "line 5", true),
        (in_range("retries: -1"), "line 5", true),
        ("recipe: x.rhai\noutput: o\n".to_string(), "inputs", true),
        ("\tnot: yaml\n".to_string(), "line 1", true),
        (
            in_range("concurrency: 0"),
            "concurrency 0 must lie in 1..=64",
            false,
        ),
        (in_range("concurrency: 1000"), "concurrency 1000", false),
        (
            in_range("retries: 50"),
            "retries 50 must be at most 9",
            false,
        ),
    ] {
        std::fs::write(&bad, &text).unwrap();
        let o = cli(&["pipeline", "run", bad.to_str().unwrap(), "--data", d]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("bad.yaml") && err.contains(needle),
            "{text}: {err}"
        );
        assert!(
            !positioned || (err.contains("line") && err.contains("column")),
            "{text}: {err}"
        );
    }
}

/// Runs `bin` (an installed copy of the binary) in `cwd` with `args`, which must succeed.
fn ok_in(bin: &Path, cwd: &Path, args: &[&str]) -> String {
    let out = Command::new(bin)
        .args(args)
        .current_dir(cwd)
        .env("RUST_LOG", "warn")
        .env_remove("SPAGHETTI_DATA")
        .env_remove("SPAGHETTI_ROOT")
        .output()
        .expect("the installed binary runs");
    assert!(
        out.status.success(),
        "{args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The binary installed alone (what `cargo install` leaves: one file in a `bin` folder) runs the
/// main job and an inversion from a folder that is not the source tree, with its bundled model,
/// recipes and examples; the CLI then reads the same store.
#[test]
fn the_installed_binary_runs_the_main_job_from_any_folder() {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("bin/spaghetti");
    std::fs::create_dir_all(bin.parent().unwrap()).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_spaghetti"), &bin).unwrap();
    let work = dir.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let small = [
        "-p",
        "resolution=64",
        "-p",
        "latent_steps=8",
        "-p",
        "part_steps=8",
        "-p",
        "code_steps=8",
    ];
    let mut args = vec!["demo"];
    args.extend(small);
    let stdout = ok_in(&bin, &work, &args);
    assert!(
        stdout.contains("job 1") && stdout.contains("succeeded"),
        "{stdout}"
    );
    assert!(
        stdout.contains("lineage of") && stdout.contains("recipe demo.rhai"),
        "{stdout}"
    );
    assert!(
        stdout.contains("input   file chairs/chair_00000.ply"),
        "{stdout}"
    );
    let d = work.join("spaghetti-data");
    assert!(d.join("examples/chairs/chair_00000.ply").is_file());
    for f in [
        "mixed_tall.glb",
        "mixed_tall.png",
        "interpolated.glb",
        "generated.glb",
    ] {
        assert!(d.join("jobs/1").join(f).is_file(), "{f}");
    }
    // The examples and an inversion with the default model, from the same folder.
    let listed = ok_in(&bin, &work, &["examples", "--out", "ex"]);
    assert!(listed.contains("demo.rhai"), "{listed}");
    assert!(work.join("ex/scripts/invert.rhai").is_file());
    let inverted = ok_in(
        &bin,
        &work,
        &[
            "invert",
            "ex/chairs/chair_00001.ply",
            "--out",
            "inv",
            "--resolution",
            "64",
            "--latent-steps",
            "8",
            "--part-steps",
            "8",
            "--code-steps",
            "8",
        ],
    );
    assert!(inverted.contains("inverted 1 shapes"), "{inverted}");
    assert!(
        std::fs::read_dir(work.join("inv")).unwrap().any(|e| e
            .unwrap()
            .path()
            .extension()
            .is_some_and(|x| x == "glb")),
        "{inverted}"
    );
    let model = ok_in(&bin, &work, &["model"]);
    assert!(model.contains("chairs-small (bundled)"), "{model}");
    // The CLI reads the same store: list, show, history by path, replay.
    let d = d.to_str().unwrap();
    assert!(ok(&["jobs", "--data", d]).contains("demo.rhai"));
    let glb = work.join("spaghetti-data/jobs/1/mixed_tall.glb");
    assert!(ok(&["history", glb.to_str().unwrap(), "--data", d]).contains("job 1 (succeeded)"));
    let replay = ok(&["replay", "1", "--data", d]);
    assert!(
        replay.contains("all 17 artifacts are byte-identical"),
        "{replay}"
    );
    let events = ok(&["events", "1", "--data", d, "--json"]);
    assert!(
        events
            .lines()
            .all(|l| serde_json::from_str::<Value>(l).is_ok())
    );
}

#[test]
fn sigterm_stops_taking_work_and_hands_running_jobs_back() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut daemon = Daemon::start(&data, &["--grace", "0", "--jobs", "1"]);
    let body = json!({ "recipe_text": SLOW_RECIPE, "recipe_name": "slow.rhai" }).to_string();
    let id = json_of(&http(&daemon.addr, "POST", "/jobs", &[], &body).1)["id"]
        .as_i64()
        .unwrap();
    let events = format!("/jobs/{id}/events?follow=false");
    wait_for("the job to start", Duration::from_secs(60), || {
        http(&daemon.addr, "GET", &events, &[], "")
            .1
            .contains("event: artifact")
    });
    let term = Command::new("kill")
        .args(["-TERM", &daemon.child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let start = Instant::now();
    let status = loop {
        if let Some(s) = daemon.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the daemon did not stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status}");
    let shown = ok(&[
        "job",
        &id.to_string(),
        "--data",
        data.to_str().unwrap(),
        "--json",
    ]);
    let j = &json_of(&shown)["job"];
    assert_eq!(
        (j["state"].as_str(), j["attempts"].as_i64()),
        (Some("queued"), Some(0)),
        "{j}"
    );
    let daemon = Daemon::start(&data, &["--jobs", "1"]);
    wait_for("the handed-back job", Duration::from_secs(120), || {
        job(&daemon.addr, id)["state"] == "succeeded"
    });
    assert_eq!(job(&daemon.addr, id)["attempts"], 1);
}

/// Submits `recipe` and waits for it to end; returns the job.
fn run_to_end(addr: &str, recipe: &str, timeout: Duration) -> Value {
    let body = json!({ "recipe_text": recipe, "recipe_name": "hostile.rhai" }).to_string();
    let (status, reply) = http(addr, "POST", "/jobs", &[], &body);
    assert_eq!(status, 201, "{reply}");
    let id = json_of(&reply)["id"].as_i64().unwrap();
    let mut last = Value::Null;
    wait_for(&format!("job {id} to end"), timeout, || {
        last = job(addr, id);
        matches!(last["state"].as_str(), Some("succeeded" | "failed"))
    });
    last
}

/// Issue 32's hostile recipes: each used to abort the daemon, hang a worker, flood the store
/// or be accepted; now each fails its own job with a message that names the limit, fast, and
/// the daemon goes on serving. Jobs that wrote nothing leave no folder.
#[test]
fn hostile_recipes_fail_their_own_job_and_the_daemon_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = dir.path().join("inputs");
    std::fs::create_dir(&inputs).unwrap();
    let made = Command::new("mkfifo")
        .arg(inputs.join("fifo.off"))
        .status()
        .unwrap();
    assert!(made.success());
    std::os::unix::fs::symlink(dir.path().join("outside.obj"), inputs.join("link.obj")).unwrap();
    std::fs::write(dir.path().join("outside.obj"), "v 0 0 0").unwrap();
    let data = dir.path().join("data");
    let daemon = Daemon::start(
        &data,
        &[
            "--input-root",
            inputs.to_str().unwrap(),
            "--time-limit",
            "20",
            "--max-events",
            "1000",
        ],
    );
    let a = daemon.addr.as_str();
    let cases: &[(&str, &[&str])] = &[
        // Aborted the daemon (275 GB), again after every restart.
        (
            r#"export_mesh(training_shape(0), "p", #{ resolution: 32768 });"#,
            &["32768", "--max-resolution"],
        ),
        // Ran 65 s past a 20 s limit, asking for 12 GB.
        (
            r#"export_mesh(training_shape(0), "p", #{ resolution: 4096 });"#,
            &["4096", "--max-resolution"],
        ),
        // Blocked a worker for ever.
        (
            r#"invert("fifo.off");"#,
            &["fifo.off", "not a regular file", "a FIFO"],
        ),
        (
            r#"invert("link.obj");"#,
            &["link.obj", "symbolic link to", "outside.obj"],
        ),
        // 200,000 rows in 40 s.
        (
            r#"for i in 0..200000 { log("x"); }"#,
            &["--max-events", "1000"],
        ),
        (
            r#"let big = "x"; while big.len() < 1000000 { big += big; } for i in 0..100 { log(big); }"#,
            &["--max-log-bytes"],
        ),
        // Reached an internal assertion whose text the user saw.
        (
            r#"invert_all([], #{});"#,
            &["invert_all: the list of paths is empty"],
        ),
        (
            r#"let c = training_shape(0); c.twin(99);"#,
            &["twin: index 99 is out of range"],
        ),
        (r#"progress(parse_float("NaN"));"#, &["progress", "finite"]),
        (
            r#"let c = training_shape(0); c.rotate([0], [0.0, 1.0, 0.0], parse_float("inf"));"#,
            &["rotate", "finite"],
        ),
        (
            r#"let c = training_shape(0); c.scale([0], 1e30);"#,
            &["scale: factors must lie in"],
        ),
        (
            r#"export_mesh(training_shape(0), "p", #{ resolution: 64, preview_size: 0 });"#,
            &["preview_size 0"],
        ),
        (r#"generate(0, 1);"#, &["generate: count 0"]),
        (r#"generate(5000, 1);"#, &["--max-shapes"]),
    ];
    for (recipe, needles) in cases {
        let start = Instant::now();
        let j = run_to_end(a, recipe, Duration::from_secs(60));
        assert_eq!(j["state"], "failed", "{recipe}: {j}");
        let message = j["error"]["message"].as_str().unwrap_or_default();
        for needle in *needles {
            assert!(message.contains(needle), "{recipe}: {message}");
        }
        assert!(!message.contains("assert"), "{recipe}: {message}");
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "{recipe}: {:?}",
            start.elapsed()
        );
        assert!(
            !PathBuf::from(j["output_dir"].as_str().unwrap()).exists(),
            "{recipe}: a job that wrote nothing left a folder"
        );
    }
    let (status, body) = http(a, "GET", "/health", &[], "");
    assert_eq!(status, 200, "{body}");
    let fine = run_to_end(
        a,
        r#"export_mesh(training_shape(1), "ok", #{ resolution: 64, preview: false });"#,
        Duration::from_secs(60),
    );
    assert_eq!(fine["state"], "succeeded", "{fine}");
}

/// Issue 32's HTTP findings: fields are rejected, not clamped; a key reused with another
/// request is a 422; bodies must be declared JSON and fit the limit.
#[test]
fn the_api_rejects_bad_fields_reused_keys_and_undeclared_bodies() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &[]);
    let a = daemon.addr.as_str();
    let submit = |body: Value, headers: &[(&str, &str)]| {
        let (status, reply) = http(a, "POST", "/jobs", headers, &body.to_string());
        (status, json_of(&reply))
    };
    let (status, reply) = submit(json!({ "recipe_text": "log(1);", "max_attempts": -5 }), &[]);
    assert_eq!(status, 400, "{reply}");
    assert!(
        reply["error"].as_str().unwrap().contains("max_attempts -5"),
        "{reply}"
    );
    let key = [("Idempotency-Key", "k1")];
    let (status, first) = submit(json!({ "recipe_text": "log(1);" }), &key);
    assert_eq!(status, 201, "{first}");
    let (status, again) = submit(json!({ "recipe_text": "log(1);" }), &key);
    assert_eq!((status, &again["id"]), (200, &first["id"]), "{again}");
    let (status, other) = submit(json!({ "recipe_text": "log(2);" }), &key);
    assert_eq!(status, 422, "{other}");
    assert!(
        other["error"]
            .as_str()
            .unwrap()
            .contains("already belongs to job"),
        "{other}"
    );
    let (status, body) = http(
        a,
        "POST",
        "/jobs",
        &[("Content-Type", "text/plain")],
        r#"{"recipe_text": "log(1);"}"#,
    );
    assert_eq!(status, 415, "{body}");
    // A 5 MiB body is refused from its declared length, before it is read (so the client
    // sends only its start: the daemon answers and closes).
    let mut sock = TcpStream::connect(a).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let head = format!(
        "POST /jobs HTTP/1.1\r\nHost: {a}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{{\"recipe_text\": \"",
        5 << 20
    );
    sock.write_all(head.as_bytes()).unwrap();
    let mut reply = String::new();
    let _ = sock.read_to_string(&mut reply);
    assert!(reply.starts_with("HTTP/1.1 413"), "{reply}");
    assert!(reply.contains("at most 4194304 bytes"), "{reply}");
    let (status, _) = http(a, "GET", "/health", &[], "");
    assert_eq!(status, 200);
}

/// A job whose attempts keep killing the daemon is quarantined after three crashes whatever
/// its `max_attempts`; a job whose last attempt is killed leaves no staging folder behind.
#[test]
fn crashing_jobs_are_quarantined_and_leave_no_staging() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let args = ["--lease", "1", "--jobs", "1"];
    let staged = |output: &Path| {
        std::fs::read_dir(output)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.file_name().to_string_lossy().starts_with(".staging-"))
                    .count()
            })
            .unwrap_or(0)
    };
    for (max_attempts, crashes, expected) in
        [(1, 1, "no attempts are left"), (10, 3, "quarantined")]
    {
        let body = json!({
            "recipe_text": SLOW_RECIPE, "recipe_name": "slow.rhai", "max_attempts": max_attempts
        })
        .to_string();
        let mut daemon = Daemon::start(&data, &args);
        let (status, reply) = http(&daemon.addr, "POST", "/jobs", &[], &body);
        assert_eq!(status, 201, "{reply}");
        let id = json_of(&reply)["id"].as_i64().unwrap();
        let output = PathBuf::from(json_of(&reply)["output_dir"].as_str().unwrap());
        for crash in 0..crashes {
            if crash > 0 {
                daemon = Daemon::start(&data, &args);
            }
            // A file staged by this attempt (the stale folder of the last one does not count).
            wait_for("a staged artifact", Duration::from_secs(120), || {
                let j = job(&daemon.addr, id);
                let mine = output.join(format!(".staging-{id}-{}", j["fence"]));
                j["attempts"] == crash + 1 && !files_under(&mine).is_empty()
            });
            daemon.kill();
        }
        let daemon = Daemon::start(&data, &args);
        wait_for("the store to end the job", Duration::from_secs(30), || {
            job(&daemon.addr, id)["state"] == "failed"
        });
        let j = job(&daemon.addr, id);
        assert!(
            j["error"]["message"].as_str().unwrap().contains(expected),
            "{j}"
        );
        assert_eq!(j["attempts"], crashes, "{j}");
        assert_eq!(staged(&output), 0, "{:?}", files_under(&output));
        assert!(
            files_under(&output).is_empty(),
            "{:?}",
            files_under(&output)
        );
    }
}

/// `GET /metrics` speaks Prometheus' text format: jobs by state, attempts, durations, the
/// model worker's batches and waits, limit refusals.
#[test]
fn metrics_count_jobs_attempts_batches_and_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&dir.path().join("data"), &[]);
    let a = daemon.addr.as_str();
    let refused = run_to_end(
        a,
        r#"export_mesh(training_shape(0), "p", #{ resolution: 32768 });"#,
        Duration::from_secs(60),
    );
    assert_eq!(refused["state"], "failed");
    let fine = run_to_end(
        a,
        r#"export_mesh(training_shape(0), "p", #{ resolution: 64, preview: false });"#,
        Duration::from_secs(60),
    );
    assert_eq!(fine["state"], "succeeded", "{fine}");
    let (status, text) = http(a, "GET", "/metrics", &[], "");
    assert_eq!(status, 200, "{text}");
    let value = |series: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.parse().ok())
            .unwrap_or_else(|| panic!("{series} missing:\n{text}"))
    };
    assert_eq!(value("spaghetti_jobs{state=\"failed\"}"), 1.0);
    assert_eq!(value("spaghetti_jobs{state=\"succeeded\"}"), 1.0);
    assert_eq!(value("spaghetti_jobs{state=\"queued\"}"), 0.0);
    assert_eq!(
        value("spaghetti_attempts_total{outcome=\"succeeded\"}"),
        1.0
    );
    assert_eq!(value("spaghetti_attempt_duration_seconds_count"), 2.0);
    assert_eq!(
        value("spaghetti_limit_refusals_total{limit=\"resolution\"}"),
        1.0
    );
    assert!(value("spaghetti_model_batches_total") >= 1.0);
    assert!(value("spaghetti_model_queue_wait_seconds_count") >= 1.0);
    assert!(text.contains("# TYPE spaghetti_attempt_duration_seconds histogram"));
}

/// `spaghetti prune` removes old finished jobs with their events, folders and saved shapes,
/// keeps what kept jobs depend on and the newest shape under each name, archives what it
/// removed, and shrinks the database; events of the jobs that stay are still append-only.
#[test]
fn prune_removes_old_jobs_keeps_lineage_and_shrinks_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let d = data.to_str().unwrap();
    let daemon = Daemon::start(&data, &["--jobs", "2"]);
    let a = daemon.addr.as_str();
    let saver = run_to_end(
        a,
        r#"save_shape(training_shape(0), "base"); save_shape(training_shape(1), "old");"#,
        Duration::from_secs(60),
    );
    let replaced = run_to_end(
        a,
        r#"save_shape(training_shape(2), "old");"#,
        Duration::from_secs(60),
    );
    let chatty = r#"let line = "x"; while line.len() < 1000 { line += line; } for i in 0..300 { log(line); }"#;
    let mut chatters = Vec::new();
    for _ in 0..20 {
        chatters.push(run_to_end(a, chatty, Duration::from_secs(60)));
    }
    let user = run_to_end(
        a,
        r#"let b = load_shape("base"); export_mesh(b, "b", #{ resolution: 64, preview: false });"#,
        Duration::from_secs(60),
    );
    for j in chatters.iter().chain([&saver, &replaced, &user]) {
        assert_eq!(j["state"], "succeeded", "{j}");
    }
    for j in &chatters {
        let folder = PathBuf::from(j["output_dir"].as_str().unwrap());
        assert!(!folder.exists(), "a job that wrote nothing made {folder:?}");
    }
    let user_folder = PathBuf::from(user["output_dir"].as_str().unwrap());
    assert!(user_folder.join("b.glb").exists());
    drop(daemon);

    let dry = json_of(&ok(&[
        "prune",
        "--keep",
        "0",
        "--dry-run",
        "--json",
        "--data",
        d,
    ]));
    // Even with nothing kept by the rule, the newest "base" and "old" stay with their jobs.
    assert_eq!(
        (dry["matched"].as_u64(), dry["removed"].as_u64()),
        (Some(23), Some(21)),
        "{dry}"
    );
    let report = json_of(&ok(&["prune", "--keep", "1", "--json", "--data", d]));
    // `user` is the newest; `saver` stays for it; `replaced` saved the newest "old".
    assert_eq!(report["matched"], 22, "{report}");
    assert_eq!(report["removed"], 20, "{report}");
    assert_eq!(report["kept_for_lineage"], 2, "{report}");
    assert!(report["events"].as_u64().unwrap() > 20 * 300, "{report}");
    let [before, after] = [0, 1].map(|i| report["store_bytes"][i].as_u64().unwrap());
    assert!(after * 2 < before, "{before} -> {after} bytes");
    let archive = std::fs::read_to_string(report["archive"].as_str().unwrap()).unwrap();
    assert_eq!(archive.lines().count(), 20);
    assert!(
        archive
            .lines()
            .all(|l| json_of(l)["events"].as_array().unwrap().len() > 300)
    );
    let left = json_of(&ok(&["jobs", "--json", "--data", d]));
    let mut ids: Vec<i64> = left
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["id"].as_i64().unwrap())
        .collect();
    ids.sort();
    let mut expected: Vec<i64> = [&saver, &replaced, &user]
        .iter()
        .map(|j| j["id"].as_i64().unwrap())
        .collect();
    expected.sort();
    assert_eq!(ids, expected);
    assert!(
        user_folder.join("b.glb").exists(),
        "a kept job's files stay"
    );
    let history = ok(&[
        "history",
        user_folder.join("b.glb").to_str().unwrap(),
        "--data",
        d,
    ]);
    assert!(
        history.contains(&format!("job {}", saver["id"])),
        "{history}"
    );
    // What stays is still append-only.
    let db = data.join("spaghetti.db");
    let refused = tokio::runtime::Runtime::new().unwrap().block_on(async {
        let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
            .await
            .unwrap();
        sqlx::query("DELETE FROM events WHERE job_id = ?")
            .bind(user["id"].as_i64().unwrap())
            .execute(&pool)
            .await
    });
    assert!(refused.unwrap_err().to_string().contains("append-only"));
    let again = json_of(&ok(&["prune", "--keep", "1", "--json", "--data", d]));
    assert_eq!(again["removed"], 0, "{again}");
}

/// `--log-format json` writes one JSON object per log line, and a job's lines carry its span
/// (the job's id and attempt).
#[test]
fn json_logs_carry_the_job_span() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("hello.rhai");
    std::fs::write(&recipe, "log(\"hello\");").unwrap();
    let out = bin()
        .env("RUST_LOG", "info")
        .args(["--log-format", "json", "run"])
        .arg(&recipe)
        .arg("--data")
        .arg(dir.path().join("data"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<Value> = stderr
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(json_of)
        .collect();
    let running = lines
        .iter()
        .find(|l| l["fields"]["message"] == "running")
        .unwrap_or_else(|| panic!("no 'running' line: {stderr}"));
    assert_eq!(running["span"]["name"], "job", "{running}");
    assert_eq!(running["span"]["id"], 1, "{running}");
    assert_eq!(running["span"]["attempt"], 1, "{running}");
}

/// The artifact path a job prints, relative to where the command ran, finds its lineage.
#[test]
fn history_takes_the_artifact_path_that_run_prints() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("one.rhai");
    std::fs::write(
        &recipe,
        "export_mesh(training_shape(0), \"m\", #{ resolution: 64, preview: false });",
    )
    .unwrap();
    let run = bin()
        .current_dir(dir.path())
        .args(["run", recipe.to_str().unwrap(), "--data", "rel-data"])
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let history = bin()
        .current_dir(dir.path())
        .args(["history", "rel-data/jobs/1/m.glb", "--data", "rel-data"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&history.stdout);
    assert!(
        history.status.success(),
        "{}",
        String::from_utf8_lossy(&history.stderr)
    );
    assert!(text.contains("job 1 (succeeded)"), "{text}");
}

/// `-q` keeps only warnings and errors on stderr; without it a job's progress is logged.
#[test]
fn quiet_drops_info_lines() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("hello.rhai");
    std::fs::write(&recipe, "log(\"hello\");").unwrap();
    let stderr = |quiet: bool| {
        let mut c = bin();
        c.env_remove("RUST_LOG");
        if quiet {
            c.arg("-q");
        }
        let out = c
            .arg("run")
            .arg(&recipe)
            .arg("--data")
            .arg(dir.path().join("data"))
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    assert!(stderr(false).contains("INFO"));
    assert!(!stderr(true).contains("INFO"));
}

/// Issue 36's fault test: a daemon and three `spaghetti worker`s share one PostgreSQL store
/// and run 2,000 small jobs (one in ten exports a mesh) while a worker is killed with SIGKILL
/// 20 times (and restarted) and one is paused with SIGSTOP past its lease while it holds a
/// job. Every job ends exactly once, keeps the one log event of its final attempt, and has
/// whole artifacts and no staging folder; the paused attempt's late writes are refused.
#[test]
fn workers_on_postgres_survive_kills_and_a_paused_worker_is_fenced_out() {
    const JOBS: usize = 2000;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let url = process::postgres_database(&format!("faults_{}", std::process::id()));
    let shared = ["--store", url.as_str(), "--lease", "2", "--jobs", "1"];
    let daemon = Daemon::start(&data, &shared);
    let start_worker = || {
        bin()
            .arg("worker")
            .arg("--data")
            .arg(&data)
            .args(shared)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("worker starts")
    };
    let mut workers: Vec<std::process::Child> = (0..3).map(|_| start_worker()).collect();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let db = rt.block_on(sqlx::PgPool::connect(&url)).unwrap();
    let count = |sql: &str| -> i64 {
        rt.block_on(sqlx::query_scalar(sqlx::AssertSqlSafe(sql.to_string())).fetch_one(&db))
            .unwrap()
    };

    let mut ids = Vec::new();
    for i in 0..JOBS {
        let recipe = if i % 10 == 0 {
            format!(
                "log(\"job {i}\"); export_mesh(training_shape({}), \"m\", #{{ resolution: 32, preview: false }});",
                i % 8
            )
        } else {
            format!("log(\"job {i}\");")
        };
        let body = json!({ "recipe_text": recipe, "recipe_name": "small.rhai" }).to_string();
        let (status, reply) = http(&daemon.addr, "POST", "/jobs", &[], &body);
        assert_eq!(status, 201, "{reply}");
        ids.push(json_of(&reply)["id"].as_i64().unwrap());
    }

    let mut random = std::process::id() as u64 | 1;
    let mut next = |n: u64| {
        random ^= random << 13;
        random ^= random >> 7;
        random ^= random << 17;
        random % n
    };
    let signal = |child: &std::process::Child, sig| {
        // SAFETY: kill(2) on a child process this test started and has not reaped.
        assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
    };
    let mut paused = None;
    for kill in 0..20 {
        std::thread::sleep(Duration::from_millis(300 + next(700)));
        if kill == 5 {
            // Pause worker 0 at a moment it holds a job, past its 2-second lease. A row it
            // has locked (stopped inside its finish or a fenced write) cannot be taken over
            // until it resumes and commits, so such a moment does not count: the lock mode
            // is the reaper's, which skips the same rows.
            for _ in 0..200 {
                signal(&workers[0], libc::SIGSTOP);
                let held: Option<(i64, i64)> = rt
                    .block_on(
                        sqlx::query_as(
                            "SELECT id, fence FROM jobs WHERE state = 'running' \
                             AND lease_owner LIKE $1 FOR NO KEY UPDATE SKIP LOCKED",
                        )
                        .bind(format!("%-{}", workers[0].id()))
                        .fetch_optional(&db),
                    )
                    .unwrap();
                if held.is_some() {
                    paused = held;
                    break;
                }
                signal(&workers[0], libc::SIGCONT);
                std::thread::sleep(Duration::from_millis(20));
            }
            std::thread::sleep(Duration::from_secs(5));
            signal(&workers[0], libc::SIGCONT);
        }
        let victim = next(3) as usize;
        workers[victim].kill().unwrap();
        workers[victim].wait().unwrap();
        workers[victim] = start_worker();
    }
    let (paused_job, paused_fence) = paused.expect("worker 0 was paused holding a job");

    wait_for("every job to end", Duration::from_secs(600), || {
        count("SELECT COUNT(*) FROM jobs WHERE state IN ('succeeded', 'failed', 'cancelled')")
            == JOBS as i64
    });
    for w in &mut workers {
        w.kill().unwrap();
        w.wait().unwrap();
    }
    drop(daemon);

    // Only a job that crashed its workers three times may fail, and says so.
    let failed: Vec<(i64, String)> = rt
        .block_on(
            sqlx::query_as("SELECT id, COALESCE(error, '') FROM jobs WHERE state <> 'succeeded'")
                .fetch_all(&db),
        )
        .unwrap();
    assert!(
        failed.len() <= 3 && failed.iter().all(|(_, e)| e.contains("quarantined")),
        "{failed:?}"
    );
    // Each job ended exactly once.
    let ends = "SELECT COUNT(*) FROM (SELECT job_id FROM events WHERE kind = 'state' \
                AND CAST(data AS JSONB) ->> 'state' IN ('succeeded', 'failed', 'cancelled') \
                GROUP BY job_id HAVING COUNT(*) = 1) ended_once";
    assert_eq!(count(ends), JOBS as i64);
    // The log event of each job's final attempt is there, once.
    let logs = "SELECT COUNT(*) FROM jobs j WHERE j.state = 'succeeded' AND (SELECT COUNT(*) \
                FROM events e WHERE e.job_id = j.id AND e.kind = 'log' AND e.fence = j.fence) <> 1";
    assert_eq!(count(logs), 0);
    // Every mesh job published its one mesh, whole; nothing is left staged.
    let meshes: Vec<(i64, String, String, i64)> = rt
        .block_on(
            sqlx::query_as(
                "SELECT a.job_id, a.path, a.sha256, a.bytes FROM artifacts a \
                 JOIN jobs j ON j.id = a.job_id WHERE j.state = 'succeeded'",
            )
            .fetch_all(&db),
        )
        .unwrap();
    let mesh_jobs: BTreeSet<i64> = ids.iter().step_by(10).copied().collect();
    let quarantined: BTreeSet<i64> = failed.iter().map(|(id, _)| *id).collect();
    let published: BTreeSet<i64> = meshes
        .iter()
        .filter(|(_, path, _, _)| path.ends_with("/m.glb"))
        .map(|(job, ..)| *job)
        .collect();
    assert_eq!(published, &mesh_jobs - &quarantined);
    for (job, path, sha256, bytes) in &meshes {
        let file = std::fs::read(path).unwrap_or_else(|e| panic!("job {job}: {path}: {e}"));
        assert_eq!(file.len() as i64, *bytes, "job {job}");
        let digest = <sha2::Sha256 as sha2::Digest>::digest(&file);
        assert_eq!(&hex::encode(digest), sha256, "job {job}");
    }
    let staged: Vec<_> = files_under(&data.join("jobs"))
        .into_iter()
        .filter(|p| p.to_string_lossy().contains(".staging-"))
        .collect();
    assert!(staged.is_empty(), "{staged:?}");
    // The paused attempt was taken over, and wrote nothing after that.
    let took_over = format!(
        "SELECT MIN(id) FROM events WHERE job_id = {paused_job} AND fence > {paused_fence}"
    );
    let takeover: Option<i64> = rt
        .block_on(sqlx::query_scalar(sqlx::AssertSqlSafe(took_over)).fetch_one(&db))
        .unwrap();
    let takeover = takeover.expect("the paused worker's job was claimed again");
    let late = format!(
        "SELECT COUNT(*) FROM events WHERE job_id = {paused_job} AND fence = {paused_fence} \
         AND id > {takeover}"
    );
    assert_eq!(
        count(&late),
        0,
        "the paused attempt wrote after the takeover"
    );
}

/// `spaghetti pipeline submit` enqueues a pipeline's jobs in a shared PostgreSQL store and
/// returns; two `spaghetti worker`s run them; submitting again skips what succeeded; a worker
/// stops cleanly on SIGTERM.
#[test]
fn a_submitted_pipeline_runs_on_workers_sharing_a_postgres_store() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let d = data.to_str().unwrap();
    let url = process::postgres_database(&format!("pipeline_{}", std::process::id()));
    let out = dir.path().join("sweep");
    let submit = [
        "pipeline",
        "submit",
        "pipelines/mix-sweep.yaml",
        "--store",
        &url,
        "--data",
        d,
        "--output",
        out.to_str().unwrap(),
        "-p",
        "resolution=64",
    ];
    let queued = ok(&submit);
    assert_eq!(queued.matches("queued").count(), 4, "{queued}");
    let mut workers: Vec<_> = (0..2)
        .map(|_| {
            bin()
                .args(["worker", "--store", &url, "--data", d, "--jobs", "1"])
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    let listed = ["jobs", "--pipeline", "pipelines/mix-sweep.yaml", "--json"];
    let states = || -> Vec<String> {
        let jobs = json_of(&ok(&[&listed[..], &["--store", &url, "--data", d]].concat()));
        let list = jobs.as_array().unwrap().iter();
        list.map(|j| j["state"].as_str().unwrap().to_string())
            .collect()
    };
    wait_for("the pipeline's jobs", Duration::from_secs(300), || {
        states().iter().all(|s| s == "succeeded")
    });
    assert_eq!(states().len(), 4);
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 4);
    let again = ok(&submit);
    assert_eq!(again.matches("skipped").count(), 4, "{again}");
    for w in &mut workers {
        // SAFETY: kill(2) on a child process this test started and has not reaped.
        assert_eq!(unsafe { libc::kill(w.id() as i32, libc::SIGTERM) }, 0);
        assert!(
            w.wait().unwrap().success(),
            "a worker stops cleanly on SIGTERM"
        );
    }
}
