//! The `spaghetti` binary end to end: the acceptance commands, resumption, bad input.

use spaghetti::data::samples::{ShapeSamples, UNKNOWN_PART};
use spaghetti::data::synth::PrimitiveRecord;
use std::path::Path;
use std::process::{Command, Output};

fn spaghetti(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_spaghetti"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = spaghetti(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a command that must fail with `needle` in its error.
fn fails(args: &[&str], needle: &str) {
    let out = spaghetti(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(needle), "{args:?}: {stderr}");
}

/// `data synth` of `count` chairs (or another category) with `seed` into `out`, no sheet.
fn synth(category: &str, count: u32, seed: u32, out: &str) -> String {
    ok(&[
        "data",
        "synth",
        "--category",
        category,
        "--count",
        &count.to_string(),
        "--seed",
        &seed.to_string(),
        "--out",
        out,
        "--sheet",
        "0",
    ])
}

/// The small sample counts these tests prepare with.
const SMALL_COUNTS: [&str; 6] = ["--interior", "2000", "--uniform", "4000", "--near", "4000"];

/// `data prepare` with the small sample counts these tests use.
fn prepare(input: &str, out: &str) -> String {
    let mut args = vec!["data", "prepare", "--in", input, "--out", out];
    args.extend(SMALL_COUNTS);
    ok(&args)
}

#[test]
fn help_is_everywhere() {
    for args in [
        &["--help"][..],
        &["data", "--help"],
        &["data", "synth", "--help"],
        &["data", "prepare", "--help"],
        &["bench", "--help"],
        &["mesh", "info", "--help"],
        &["generate", "--help"],
        &["model", "--help"],
        &["invert", "--help"],
        &["edit", "--help"],
        &["bench", "extract", "--help"],
        &["run", "--help"],
        &["serve", "--help"],
        &["pipeline", "run", "--help"],
        &["history", "--help"],
        &["replay", "--help"],
    ] {
        assert!(ok(args).contains("Usage"), "{args:?}");
    }
}

#[test]
fn failures_exit_non_zero_with_one_line() {
    let out = spaghetti(&["mesh", "info", "tests/corpus/truncated.glb"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("truncated.glb") && stderr.contains("truncated"),
        "{stderr}"
    );
    let out = spaghetti(&["data", "synth", "--category", "sofa", "--out", "x"]);
    assert!(!out.status.success());
    fails(
        &[
            "data",
            "prepare",
            "--in",
            "/nonexistent-folder",
            "--out",
            "/tmp/never",
        ],
        "/nonexistent-folder",
    );
    let dir = tempfile::tempdir().unwrap();
    let never = dir.path().join("never");
    fails(
        &[
            "data",
            "prepare",
            "--in",
            "examples/chairs",
            "--out",
            never.to_str().unwrap(),
            "--sigmas",
            "0.01,-0.02",
        ],
        "--sigmas: -0.02 is not a positive standard deviation",
    );
    assert!(!never.exists(), "a rejected option writes nothing");
}

/// Issue 32's failures through the CLI: each used to abort, segfault, panic or be accepted;
/// each is now a one-line error that names the flag, and nothing is written.
#[test]
fn out_of_range_flags_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    let no_panic = |args: &[&str], needle: &str| {
        let run = spaghetti(args);
        let stderr = String::from_utf8_lossy(&run.stderr);
        // 1: our one-line error; 2: clap's usage error. Never a signal.
        assert!(
            matches!(run.status.code(), Some(1 | 2)),
            "{args:?}: {:?} {stderr}",
            run.status
        );
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    };
    // Segfaulted (rc 139) in the network on an empty batch.
    no_panic(&["generate", "--count", "0", "--out", o], "--count");
    // Aborted on a 275 GB allocation.
    no_panic(
        &[
            "generate",
            "--count",
            "1",
            "--resolution",
            "32768",
            "--out",
            o,
        ],
        "--max-resolution",
    );
    no_panic(&["generate", "--count", "2000", "--out", o], "--max-shapes");
    // Panicked after the part set and mesh were written.
    for size in ["0", "100000"] {
        no_panic(&["generate", "--preview", size, "--out", o], "--preview");
        no_panic(
            &[
                "mesh",
                "preview",
                "examples/chairs",
                "--size",
                size,
                "--out",
                "x.png",
            ],
            "--size",
        );
    }
    no_panic(&["generate", "--band", "NaN", "--out", o], "--band");
    // Enumerated flags list what they take.
    no_panic(
        &["generate", "--format", "stl", "--out", o],
        "[possible values: glb, ply, obj]",
    );
    no_panic(&["jobs", "--state", "done", "--data", o], "succeeded");
    no_panic(
        &["edit", "train:0", "--stretch-below", "inf", "--out", o],
        "--stretch-below",
    );
    assert!(
        !out.exists(),
        "a refused command wrote {:?}",
        std::fs::read_dir(&out).map(|d| d.count())
    );
    // Aborted on allocation.
    no_panic(
        &[
            "data",
            "prepare",
            "--in",
            "examples/chairs",
            "--out",
            o,
            "--interior",
            "100000000000",
        ],
        "--max-memory-mb",
    );
    no_panic(
        &["run", "scripts/demo.rhai", "-p", "x=NaN", "--data", o],
        "not a finite number",
    );
    no_panic(&["serve", "--token", "", "--data", o], "--token");
    no_panic(&["serve", "--jobs", "0", "--data", o], "--jobs");
    no_panic(
        &[
            "submit",
            "scripts/demo.rhai",
            "--max-attempts=-5",
            "--data",
            o,
        ],
        "--max-attempts",
    );
    // A FIFO is refused at once instead of blocking the reader for ever.
    let fifo = dir.path().join("fifo.off");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    no_panic(
        &["mesh", "info", fifo.to_str().unwrap()],
        "not a regular file",
    );
}

/// A closed stdout (`spaghetti ... | head -1`) ends the command quietly, without a panic.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    // The reading end is closed before the command starts, so its first write finds no reader.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_spaghetti"))
        .args(["mesh", "info", "--json", "examples/chairs/chair_00000.ply"])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    use std::os::unix::process::ExitStatusExt;
    assert!(
        out.status.success() || out.status.signal() == Some(13),
        "{:?}: {stderr}",
        out.status
    );
}

#[test]
fn bundled_models_are_named_by_category() {
    let table = ok(&["model", "--model", "table"]);
    assert!(
        table.contains("tables-small")
            && table.contains("1024 (table_00000.spgs ...), parts labelled"),
        "{table}"
    );
    assert!(ok(&["model", "--model", "chair"]).contains("chairs-small"));
    let lamp = ok(&["model", "--model", "lamp"]);
    assert!(
        lamp.contains("lamps-small") && lamp.contains("1024 (lamp_00000.spgs ...), parts labelled"),
        "{lamp}"
    );
    let airplane = ok(&["model", "--model", "airplane"]);
    assert!(
        airplane.contains("airplanes-small")
            && airplane.contains("1024 (airplane_00000.spgs ...), parts labelled"),
        "{airplane}"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tables");
    ok(&[
        "generate",
        "--model",
        "table",
        "--count",
        "1",
        "--resolution",
        "64",
        "--format",
        "ply",
        "--out",
        out.to_str().unwrap(),
    ]);
    let ply = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "ply"))
        .unwrap();
    let mesh = spaghetti::mesh_io::read_mesh(&ply).unwrap();
    assert!(mesh.is_watertight(), "{}", ply.display());
    assert_eq!(mesh.part_names.len(), 16);
    fails(&["model", "--model", "sofa"], "tables-small or table");
}

#[test]
fn styles_can_be_chosen_and_left_out_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let listing = ok(&["data", "styles"]);
    for style in ["classic", "office", "shell", "desk", "arc", "glider"] {
        assert!(listing.contains(style), "{listing}");
    }
    let out = dir.path().join("no-shells");
    ok(&[
        "data",
        "synth",
        "--category",
        "chair",
        "--count",
        "40",
        "--exclude-styles",
        "shell,office",
        "--sheet",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    let styles: Vec<&str> = manifest["styles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().split(':').next().unwrap())
        .collect();
    assert_eq!(styles.len(), 40);
    assert!(
        styles.iter().all(|s| *s != "shell" && *s != "office"),
        "{styles:?}"
    );
    assert!(styles.iter().any(|s| *s != "classic"), "{styles:?}");
    assert_eq!(
        manifest["filter"]["exclude"],
        serde_json::json!(["shell", "office"])
    );
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("chair_00000.parts.json")).unwrap())
            .unwrap();
    assert_eq!(record["style_name"], styles[0]);
    fails(
        &[
            "data",
            "synth",
            "--category",
            "lamp",
            "--styles",
            "shell",
            "--out",
            dir.path().join("x").to_str().unwrap(),
        ],
        "lamp has no style 'shell'",
    );
}

#[test]
fn every_category_synthesises_with_a_contact_sheet() {
    let dir = tempfile::tempdir().unwrap();
    for category in ["chair", "table", "airplane", "lamp"] {
        let out = dir.path().join(format!("s-{category}"));
        let stdout = ok(&[
            "data",
            "synth",
            "--category",
            category,
            "--count",
            "64",
            "--seed",
            "7",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(stdout.contains("wrote 64"), "{stdout}");
        let meshes = std::fs::read_dir(&out)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "ply")
            })
            .count();
        assert_eq!(meshes, 64);
        let png = std::fs::read(out.join("contact_sheet.png")).unwrap();
        let info = png::Decoder::new(std::io::Cursor::new(png))
            .read_info()
            .unwrap()
            .info()
            .clone();
        assert!(info.width >= 512 && info.height >= 512);
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
        assert_eq!(manifest["count"], 64);
    }
}

#[test]
fn prepare_agrees_with_exact_occupancy_resumes_and_skips_broken_meshes() {
    let dir = tempfile::tempdir().unwrap();
    let shapes = dir.path().join("s-chair");
    let samples = dir.path().join("p-chair");
    let (s, p) = (shapes.to_str().unwrap(), samples.to_str().unwrap());
    synth("chair", 12, 7, s);
    std::fs::copy(
        "tests/corpus/face_out_of_range.obj",
        shapes.join("broken.obj"),
    )
    .unwrap();
    let stdout = prepare(s, p);
    assert!(
        stdout.contains("12 prepared, 0 already done, 1 skipped"),
        "{stdout}"
    );
    let agreement: f64 = stdout
        .split("agree with exact primitive occupancy on ")
        .nth(1)
        .and_then(|rest| rest.split('%').next())
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no agreement line in {stdout}"));
    assert!(agreement >= 99.5, "agreement {agreement}%");
    let report = std::fs::read_to_string(samples.join("report.tsv")).unwrap();
    assert_eq!(report.lines().count(), 1 + 13);
    let broken = report
        .lines()
        .find(|l| l.starts_with("broken\tbroken.obj\t"))
        .unwrap();
    assert!(
        broken.contains("failed") && broken.contains(":5:"),
        "{broken}"
    );

    // Samples: counts as asked, interior points inside the exact shape with its part labels.
    let sample = ShapeSamples::read(&samples.join("chair_00003.spgs")).unwrap();
    assert_eq!(sample.interior.len(), 2000);
    assert_eq!(sample.points.len(), 4000 + 2 * 4000);
    let record: PrimitiveRecord =
        serde_json::from_slice(&std::fs::read(shapes.join("chair_00003.parts.json")).unwrap())
            .unwrap();
    let n = sample.header.normalization;
    for (p, &label) in sample.interior.iter().zip(&sample.interior_parts) {
        assert_ne!(label, UNKNOWN_PART);
        assert_eq!(record.part_at(n.invert(*p)), Some(u16::from(label)));
    }
    let near_inside = sample.labels[4000..].iter().filter(|&&l| l == 1).count() as f64 / 8000.0;
    assert!(
        near_inside > 0.3 && near_inside < 0.7,
        "near-surface inside fraction {near_inside}"
    );

    // A rerun skips finished shapes and leaves their files untouched.
    let before = std::fs::metadata(samples.join("chair_00003.spgs"))
        .unwrap()
        .modified()
        .unwrap();
    let stdout = prepare(s, p);
    assert!(
        stdout.contains("0 prepared, 12 already done, 1 skipped"),
        "{stdout}"
    );
    assert_eq!(
        std::fs::metadata(samples.join("chair_00003.spgs"))
            .unwrap()
            .modified()
            .unwrap(),
        before
    );
    // A removed sample file is prepared again.
    std::fs::remove_file(samples.join("chair_00005.spgs")).unwrap();
    assert!(prepare(s, p).contains("1 prepared"));
    assert!(Path::new(&samples.join("chair_00005.spgs")).exists());
}

#[test]
fn train_checkpoints_resumes_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let (shapes, samples, run) = (
        dir.path().join("s"),
        dir.path().join("p"),
        dir.path().join("run"),
    );
    let (s, p, r) = (
        shapes.to_str().unwrap(),
        samples.to_str().unwrap(),
        run.to_str().unwrap(),
    );
    ok(&[
        "data",
        "synth",
        "--category",
        "chair",
        "--count",
        "3",
        "--out",
        s,
        "--sheet",
        "0",
    ]);
    ok(&[
        "data",
        "prepare",
        "--in",
        s,
        "--out",
        p,
        "--interior",
        "500",
        "--uniform",
        "1000",
        "--near",
        "1000",
    ]);
    let train = |steps: &str, resume: bool| {
        let mut args = vec![
            "train",
            "--config",
            "configs/tiny.yaml",
            "--data",
            p,
            "--out",
            r,
            "--steps",
            steps,
            "--checkpoint-every",
            "10",
        ];
        if resume {
            args.push("--resume");
        }
        ok(&args)
    };
    #[cfg(not(feature = "wgpu"))]
    fails(
        &[
            "train",
            "--config",
            "configs/tiny.yaml",
            "--data",
            p,
            "--out",
            r,
            "--device",
            "gpu",
        ],
        "without the `wgpu` feature",
    );
    assert!(train("20", false).contains("trained 20 steps on 3 shapes"));
    assert!(
        run.join("model/model.bpk").exists()
            && run.join("checkpoints/step-000010/checkpoint.json").exists()
    );
    assert!(run.join("loss.png").exists());
    assert_eq!(
        std::fs::read_to_string(run.join("loss.csv"))
            .unwrap()
            .lines()
            .count(),
        21
    );
    train("30", true);
    let csv = std::fs::read_to_string(run.join("loss.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        31,
        "resumed run keeps the earlier curve"
    );
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("model/checkpoint.json")).unwrap()).unwrap();
    assert_eq!(manifest["step"], 30);
    // Training labels every training shape's parts from its samples.
    let labels_path = run.join("model/part_labels.json");
    let read_labels = || -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(&labels_path).unwrap()).unwrap()
    };
    let labels = read_labels();
    assert_eq!(
        labels["names"],
        serde_json::json!(["seat", "back", "legs", "arms"])
    );
    assert_eq!(labels["shapes"].as_array().unwrap().len(), 3, "{labels}");
    let labelled = labels["shapes"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| s.as_array().unwrap())
        .filter(|l| l.is_u64())
        .count();
    assert!(labelled > 0, "{labels}");
    let model_dir = format!("{r}/model");
    assert!(ok(&["model", "--model", &model_dir]).contains("parts labelled"));
    // `model --label-from` labels a checkpoint folder the same way.
    std::fs::remove_file(&labels_path).unwrap();
    assert!(ok(&["model", "--model", &model_dir]).contains("parts unlabelled"));
    ok(&["model", "--model", &model_dir, "--label-from", p]);
    assert_eq!(read_labels(), labels);
    // Samples that are not the model's training shapes are refused, and so are labels made for
    // other weights.
    let one = dir.path().join("one");
    std::fs::create_dir(&one).unwrap();
    std::fs::copy(
        samples.join("chair_00000.spgs"),
        one.join("chair_00000.spgs"),
    )
    .unwrap();
    fails(
        &[
            "model",
            "--model",
            &model_dir,
            "--label-from",
            one.to_str().unwrap(),
        ],
        "the sample files are not the training shapes",
    );
    fails(
        &["model", "--model", "chair", "--label-from", p],
        "is bundled in the binary",
    );
    let mut stale = labels.clone();
    stale["model"] = serde_json::json!("0".repeat(64));
    std::fs::write(&labels_path, stale.to_string()).unwrap();
    fails(
        &["model", "--model", &model_dir],
        "part_labels.json: written for model 0000",
    );
    std::fs::write(&labels_path, labels.to_string()).unwrap();
    let table = ok(&[
        "eval",
        "parts",
        "--model",
        &format!("{r}/model"),
        "--data",
        p,
        "--per-part",
    ]);
    let model = format!("| {r}/model |");
    let row = table.lines().find(|l| l.starts_with(&model)).unwrap();
    assert!(row.contains("| 3 |"), "{table}");
    // The breakdown names the synthesised chairs' parts; every chair has a seat.
    let seat = table.lines().find(|l| l.starts_with("| seat |")).unwrap();
    assert!(seat.starts_with("| seat | 3 |"), "{table}");
    let table = ok(&[
        "eval",
        "transforms",
        "--model",
        &format!("{r}/model"),
        "--shapes",
        "2",
        "--resolution",
        "12",
    ]);
    let row = table.lines().find(|l| l.starts_with(&model)).unwrap();
    let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
    assert_eq!(cells[1], "2", "{table}");
    let agreement: Vec<f64> = cells[2..].iter().map(|c| c.parse().unwrap()).collect();
    assert_eq!(agreement.len(), 5, "{table}");
    assert!(agreement.iter().all(|a| (0.0..=1.0).contains(a)), "{table}");
    fails(
        &[
            "train",
            "--config",
            "configs/missing.yaml",
            "--data",
            p,
            "--out",
            r,
        ],
        "configs/missing.yaml",
    );
}

#[test]
fn training_on_crossovers_takes_them_from_their_own_folder() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s).to_str().unwrap().to_string();
    let synth = |extra: &[&str], out: &str| {
        let mut args = vec![
            "data",
            "synth",
            "--category",
            "chair",
            "--count",
            "3",
            "--styles",
            "classic",
            "--sheet",
            "0",
            "--out",
            out,
        ];
        args.extend(extra);
        ok(&args)
    };
    synth(&[], &d("s"));
    let wrote = synth(&["--crossovers"], &d("x"));
    assert!(wrote.contains("wrote 3 chair crossovers"), "{wrote}");
    let names: Vec<String> = std::fs::read_dir(d("x"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".ply"))
        .collect();
    assert!(
        names.iter().all(|n| {
            let (base, donor) = n.trim_end_matches(".ply").split_once('+').unwrap();
            base != donor && donor.starts_with("chair_0000")
        }),
        "{names:?}"
    );
    fails(
        &[
            "data",
            "synth",
            "--category",
            "table",
            "--count",
            "2",
            "--crossovers",
            "--out",
            &d("t"),
        ],
        "no style of the set has crossovers (only classic chair shapes do)",
    );
    let small = ["--interior", "500", "--uniform", "1000", "--near", "1000"];
    for (from, to) in [("s", "p"), ("x", "px")] {
        let (from, to) = (d(from), d(to));
        let mut args = vec!["data", "prepare", "--in", &from, "--out", &to];
        args.extend(small);
        ok(&args);
    }
    let tiny = std::fs::read_to_string("configs/tiny.yaml").unwrap();
    assert!(tiny.contains("\n  mix_fraction: 0.25\n"));
    let crossing = tiny.replace(
        "\n  mix_fraction: 0.25\n",
        "\n  mix_fraction: 0.25\n  mix_crossovers: true\n",
    );
    let config = d("crossing.yaml");
    std::fs::write(&config, crossing).unwrap();
    let (p, px, run) = (d("p"), d("px"), d("run"));
    let train = |config: &str, crossovers: Option<&str>| {
        let mut args = vec![
            "train",
            "--config",
            config,
            "--data",
            &p,
            "--out",
            &run,
            "--steps",
            "6",
            "--checkpoint-every",
            "0",
        ];
        if let Some(x) = crossovers {
            args.extend(["--crossovers", x]);
        }
        args.into_iter().map(String::from).collect::<Vec<_>>()
    };
    fn args(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }
    fails(
        &args(&train(&config, None)),
        "its part-mixing pass learns from crossovers: name their samples with --crossovers",
    );
    fails(
        &args(&train("configs/tiny.yaml", Some(&px))),
        "does not train on crossovers (loss.mix_crossovers)",
    );
    // Every training shape needs its crossover.
    let partial = d("partial");
    std::fs::create_dir(&partial).unwrap();
    let first = std::fs::read_dir(&px)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "spgs"))
        .unwrap();
    std::fs::copy(&first, Path::new(&partial).join(first.file_name().unwrap())).unwrap();
    fails(
        &args(&train(&config, Some(&partial))),
        "no crossover of chair_0000",
    );
    // And only one.
    let name = first.file_name().unwrap().to_str().unwrap();
    let (base, donor) = name.trim_end_matches(".spgs").split_once('+').unwrap();
    let other = (0..3)
        .map(|i| format!("chair_{i:05}"))
        .find(|c| c != base && c != donor)
        .unwrap();
    std::fs::copy(
        &first,
        Path::new(&partial).join(format!("{base}+{other}.spgs")),
    )
    .unwrap();
    fails(
        &args(&train(&config, Some(&partial))),
        "a second crossover of",
    );
    let stdout = ok(&args(&train(&config, Some(&px))));
    assert!(stdout.contains("trained 6 steps on 3 shapes"), "{stdout}");
    // A fresh model names none of its parts legs yet, so the pass has nothing to swap (the
    // loss unit tests score it where it has); it runs, and the model says what it trained on.
    let csv = std::fs::read_to_string(dir.path().join("run/loss.csv")).unwrap();
    let mix: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(
        mix.len() == 6 && mix.iter().all(|&m| m >= 0.0 && m.is_finite()),
        "{csv}"
    );
    let info = ok(&["model", "--model", &d("run/model")]);
    assert!(
        info.contains("part mixing on 0.25 of the points, against crossovers"),
        "{info}"
    );
}

#[test]
fn eval_moves_counts_and_lists_the_bundled_models_part_moves() {
    let bundled = concat!(env!("CARGO_MANIFEST_DIR"), "/models/chairs-small");
    let table = ok(&[
        "eval",
        "moves",
        "--model",
        bundled,
        "--shapes",
        "2",
        "--resolution",
        "32",
        "--each",
    ]);
    // Two rows (the largest leg part, the largest part), each of the 2 shapes' parts moved
    // 2 ways, each move listed once.
    let rows: Vec<Vec<&str>> = table
        .lines()
        .filter(|l| l.starts_with(&format!("| {bundled} |")))
        .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
        .collect();
    assert_eq!(rows.len(), 2, "{table}");
    assert_eq!(
        (rows[0][1], rows[1][1]),
        ("largest leg", "largest"),
        "{table}"
    );
    assert!(rows.iter().all(|r| r[2] == "4"), "{table}");
    assert_eq!(
        table.lines().filter(|l| l.starts_with("shape ")).count(),
        8,
        "{table}"
    );
    // Shares of moves followed and of the rest kept (the acceptance suite holds the bundled
    // model to them).
    for r in &rows {
        for cell in [r[3], r[7]] {
            let share: f64 = cell.parse().unwrap();
            assert!((0.0..=1.0).contains(&share), "{table}");
        }
    }
    fails(
        &["eval", "moves", "--model", "models/missing"],
        "models/missing",
    );
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n"))
}

/// Every shape command writes a part set, a part-coloured GLB and a PNG per shape.
fn assert_exported(dir: &Path, name: &str) {
    let mesh = spaghetti::mesh_io::read_mesh(&dir.join(format!("{name}.glb"))).unwrap();
    assert!(mesh.is_watertight() && mesh.colors.is_some() && mesh.face_parts.is_some());
    assert!(is_png(&dir.join(format!("{name}.png"))), "{name}.png");
    let set = spaghetti::edit::PartSet::read(&dir.join(format!("{name}.spgp"))).unwrap();
    assert!(!set.is_empty());
}

#[test]
fn generate_invert_and_edit_write_meshes_and_previews() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s).to_str().unwrap().to_string();
    let small = ["--resolution", "64", "--coarse", "16", "--preview", "128"];

    let info = ok(&["model"]);
    assert!(
        info.contains("chairs-small") && info.contains("training shapes  1024"),
        "{info}"
    );

    let mut args = vec!["generate", "--count", "2", "--seed", "3", "--out"];
    let gen_dir = d("gen");
    args.push(&gen_dir);
    args.extend(small);
    let stdout = ok(&args);
    assert_eq!(stdout.matches(".glb:").count(), 2, "{stdout}");
    for i in 0..2 {
        assert_exported(&dir.path().join("gen"), &format!("generated-s3-{i}"));
    }

    synth("chair", 1, 99, &d("unseen"));
    let mesh = d("unseen/chair_00000.ply");
    let inv_dir = d("inv");
    let mut args = vec![
        "invert",
        &mesh,
        "--out",
        &inv_dir,
        "--latent-steps",
        "20",
        "--part-steps",
        "20",
        "--code-steps",
        "20",
    ];
    args.extend(small);
    let stdout = ok(&args);
    assert!(
        stdout.contains("inverted 1 shapes")
            && stdout.contains("stage 3: 20 steps")
            && stdout.contains("IoU"),
        "{stdout}"
    );
    assert_exported(&dir.path().join("inv"), "chair_00000");
    // The mesh has a part record, so the inverted parts carry its labels and can be swapped
    // by label.
    let inverted = d("inv/chair_00000.spgp");
    let set = spaghetti::edit::PartSet::read(Path::new(&inverted)).unwrap();
    assert!(
        spaghetti::edit::select_labelled(&set, "legs").len() >= 2,
        "{:?}",
        set.parts
            .iter()
            .map(|p| &p.origin.label)
            .collect::<Vec<_>>()
    );
    let label_dir = d("by-label");
    let mut args = vec![
        "edit",
        &inverted,
        "--donor",
        &inverted,
        "--swap-label",
        "legs",
        "--out",
        &label_dir,
    ];
    args.extend(small);
    let stdout = ok(&args);
    assert!(stdout.contains("swapped"), "{stdout}");
    assert_exported(&dir.path().join("by-label"), "edited");
    // The bundled model's training shapes carry labels too, so their legs swap by name, the
    // mirror pairs whole.
    let swap_legs = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "edit",
            "train:0",
            "--donor",
            "train:1",
            "--swap-label",
            "legs",
            "--out",
        ];
        args.push(out);
        args.extend(extra);
        args.extend(small);
        ok(&args)
    };
    let stdout = swap_legs(&d("train-by-label"), &["--json"]);
    let edited =
        spaghetti::edit::PartSet::read(&dir.path().join("train-by-label/edited.spgp")).unwrap();
    let legs = spaghetti::edit::select_labelled(&edited, "legs");
    assert!(legs.len() >= 2 && legs.len().is_multiple_of(2), "{stdout}");
    assert!(
        legs.iter()
            .all(|&i| edited.parts[i].origin.shape == "chair_00001"),
        "{stdout}"
    );
    // The names are where they belong: every leg is centred below every part of the seat.
    let height = |i: &usize| edited.parts[*i].gaussian.mu[1];
    let seat = spaghetti::edit::select_labelled(&edited, "seat");
    let lowest_seat = seat.iter().map(height).fold(f32::INFINITY, f32::min);
    assert!(
        !seat.is_empty() && legs.iter().all(|i| height(i) < lowest_seat),
        "{stdout}"
    );
    // Fitted in height, the same legs keep their footprint and move to the base's legs'
    // heights; a fit with nothing to fit is refused.
    let stdout = swap_legs(&d("train-fitted"), &["--fit", "height"]);
    assert!(stdout.contains("fitted to their region"), "{stdout}");
    let fitted =
        spaghetti::edit::PartSet::read(&dir.path().join("train-fitted/edited.spgp")).unwrap();
    let fitted_legs = spaghetti::edit::select_labelled(&fitted, "legs");
    assert_eq!(fitted_legs, legs);
    let mu = |s: &spaghetti::edit::PartSet, i: usize| s.parts[i].gaussian.mu;
    assert!(legs.iter().all(|&i| {
        let (a, b) = (mu(&edited, i), mu(&fitted, i));
        a[0] == b[0] && a[2] == b[2]
    }));
    assert!(
        legs.iter().any(|&i| mu(&edited, i)[1] != mu(&fitted, i)[1]),
        "{stdout}"
    );
    fails(
        &["edit", "train:0", "--fit", "box", "--out", &d("bad")],
        "--fit fits the parts a swap takes",
    );
    // A generated shape has no labels: said, not silently swapped for nothing.
    fails(
        &[
            "edit",
            &d("gen/generated-s3-0.spgp"),
            "--donor",
            &inverted,
            "--swap-label",
            "legs",
            "--out",
            &d("bad"),
        ],
        "the base has no part labelled 'legs' (its parts carry no labels",
    );
    assert!(!dir.path().join("bad/base.glb").exists());

    let edit_dir = d("edit");
    let mut args = vec![
        "edit",
        "train:0",
        "--donor",
        "train:7",
        "--swap-below",
        "-0.35",
        "--stretch-below",
        "-0.35",
        "--factor",
        "1.25",
        "--out",
        &edit_dir,
    ];
    args.extend(small);
    let stdout = ok(&args);
    assert!(
        stdout.contains("swapped") && stdout.contains("stretched"),
        "{stdout}"
    );
    for name in ["base", "donor", "edited"] {
        assert_exported(&dir.path().join("edit"), name);
    }
    let sheet = d("sheet.png");
    ok(&[
        "mesh", "preview", &edit_dir, "--size", "64", "--out", &sheet,
    ]);
    assert!(is_png(Path::new(&sheet)));
    let edited = spaghetti::edit::PartSet::read(&dir.path().join("edit/edited.spgp")).unwrap();
    assert!(
        edited
            .parts
            .iter()
            .any(|p| p.edited && p.origin.shape.ends_with("07"))
    );

    // Bad input: a clear one-line error, nothing written.
    fails(
        &["edit", "train:0", "--swap-below", "0", "--out", &d("bad")],
        "need --donor",
    );
    fails(&["edit", "train:99999", "--out", &d("bad")], "out of range");
    fails(
        &["edit", &d("edit/base.glb"), "--out", &d("bad")],
        "magic SPGPART1",
    );
    fails(
        &["generate", "--model", &d("nowhere"), "--out", &d("bad")],
        "nowhere",
    );
    std::fs::write(dir.path().join("broken.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    fails(
        &["invert", &d("broken.obj"), "--out", &d("bad")],
        "broken.obj",
    );
    #[cfg(not(feature = "wgpu"))]
    fails(
        &[
            "invert",
            &d("broken.obj"),
            "--out",
            &d("bad-device"),
            "--device",
            "gpu",
        ],
        "without the `wgpu` feature",
    );
    #[cfg(not(feature = "wgpu"))]
    fails(
        &["generate", "--out", &d("bad-device"), "--device", "gpu"],
        "without the `wgpu` feature",
    );
    #[cfg(not(feature = "wgpu"))]
    assert!(
        !dir.path().join("bad-device").exists(),
        "a refused device writes nothing"
    );
}

/// Chairs 9000.. of data set 7, which the bundled model (trained on 0..1024) has not seen.
fn unseen_chairs(count: u32, out: &str) {
    let count = count.to_string();
    ok(&[
        "data",
        "synth",
        "--category",
        "chair",
        "--seed",
        "7",
        "--first",
        "9000",
        "--count",
        &count,
        "--out",
        out,
        "--sheet",
        "0",
    ]);
}

/// The `--json` summary of `data prepare` with the small sample counts.
fn prepare_json(input: &str, out: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["data", "prepare", "--in", input, "--out", out, "--json"];
    args.extend(SMALL_COUNTS);
    args.extend(extra);
    serde_json::from_str(&ok(&args)).expect("prepare --json prints JSON")
}

#[test]
fn every_kind_of_damage_prepares_to_the_exact_occupancy() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s).to_str().unwrap().to_string();
    synth("chair", 3, 7, &d("chairs"));
    let stdout = ok(&[
        "data",
        "degrade",
        "--in",
        &d("chairs"),
        "--out",
        &d("broken"),
    ]);
    assert!(stdout.contains("3 shapes x 10 kinds"), "{stdout}");
    let summary = prepare_json(&d("broken"), &d("samples"), &["--up", "z"]);
    assert_eq!(summary["prepared"], 30, "{summary}");
    let per_kind = summary["exact_agreement_per_folder"].as_object().unwrap();
    assert_eq!(per_kind.len(), 10, "{per_kind:?}");
    for (kind, agreement) in per_kind {
        let a = agreement.as_f64().unwrap();
        assert!(a >= 0.99, "{kind}: {a}");
    }
    // Each shape says which path it took: holes always need repair; a closed file needs
    // none (some files weld where two primitives share a corner, and are repaired too).
    let shapes = summary["shapes"].as_array().unwrap();
    let paths = |kind: &str| -> Vec<String> {
        shapes
            .iter()
            .filter(|s| s["shape"].as_str().unwrap().starts_with(kind))
            .map(|s| s["path"].as_str().unwrap().to_string())
            .collect()
    };
    assert!(paths("units-").iter().any(|p| p == "closed"), "{summary}");
    assert!(paths("holes-").iter().all(|p| p == "repaired"), "{summary}");
    // The files are z-up: with --up z the chairs stand (height along y, the turn recorded),
    // without it they lie on their backs. Labels match the truth either way.
    let extent = |path: std::path::PathBuf, axis: usize| {
        let s = ShapeSamples::read(&path).unwrap();
        let (lo, hi) = s.interior.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
            (lo.min(p[axis]), hi.max(p[axis]))
        });
        (hi - lo, s.header.orientation)
    };
    let standing = dir.path().join("samples/units-chair_00000.spgs");
    let (height, orientation) = extent(standing.clone(), 1);
    assert_eq!(
        orientation,
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    );
    assert!(height > extent(standing, 2).0);
    let tilted = prepare_json(&d("broken/units"), &d("tilted"), &[]);
    assert!(
        tilted["exact_agreement"].as_f64().unwrap() > 0.99,
        "{tilted}"
    );
    let lying = dir.path().join("tilted/chair_00000.spgs");
    assert!(extent(lying.clone(), 1).0 < extent(lying, 2).0);
}

#[test]
fn nested_catalogs_give_one_named_shape_per_folder() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s);
    // A ShapeNet-style layout: CATEGORY/ID/models/model_normalized.obj. The second model is a
    // scene of two loose objects (a chair and a separate cushion): one shape.
    let chair = spaghetti::data::synth::ProceduralShape::regenerate(
        spaghetti::data::synth::Category::Chair,
        7,
        1,
        "classic",
    )
    .unwrap()
    .mesh();
    let mut with_cushion = chair.clone();
    let mut cushion = chair.clone();
    for p in &mut cushion.positions {
        *p = [p[0] * 0.3, p[1] * 0.05 + 0.1, p[2] * 0.3];
    }
    with_cushion.append(&cushion);
    for (id, mesh) in [("1a2b", &chair), ("3c4d", &with_cushion)] {
        let folder = d(&format!("catalog/03001627/{id}/models"));
        std::fs::create_dir_all(&folder).unwrap();
        spaghetti::mesh_io::write_mesh(&folder.join("model_normalized.obj"), mesh).unwrap();
    }
    let catalog = d("catalog");
    let summary = prepare_json(
        catalog.to_str().unwrap(),
        d("samples").to_str().unwrap(),
        &[],
    );
    assert_eq!(summary["prepared"], 2, "{summary}");
    for id in ["1a2b", "3c4d"] {
        let s = ShapeSamples::read(&d(&format!("samples/{id}.spgs"))).unwrap();
        assert!(
            s.header.inside_fraction > 0.005,
            "{id}: {}",
            s.header.inside_fraction
        );
    }
    // Two files that would be one shape are refused, naming both.
    let twin = d("catalog/other/1a2b/models");
    std::fs::create_dir_all(&twin).unwrap();
    spaghetti::mesh_io::write_mesh(&twin.join("model_normalized.obj"), &chair).unwrap();
    fails(
        &[
            "data",
            "prepare",
            "--in",
            catalog.to_str().unwrap(),
            "--out",
            d("again").to_str().unwrap(),
        ],
        "would both be shape '1a2b'",
    );
}

#[test]
fn eval_inversion_reports_the_papers_measures_and_rereads_its_part_sets() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s).to_str().unwrap().to_string();
    unseen_chairs(2, &d("unseen"));
    std::fs::copy(
        "tests/corpus/face_out_of_range.obj",
        dir.path().join("unseen/broken.obj"),
    )
    .unwrap();
    let small = [
        "--resolution",
        "64",
        "--surface-points",
        "3000",
        "--emd-points",
        "128",
    ];
    let (unseen, eval_dir, again_dir) = (d("unseen"), d("eval"), d("again"));
    let mut args = vec![
        "eval",
        "inversion",
        "--meshes",
        &unseen,
        "--out",
        &eval_dir,
        "--json",
    ];
    args.extend(small);
    let report: serde_json::Value = serde_json::from_str(&ok(&args)).unwrap();
    let shapes = report["shapes"].as_array().unwrap();
    assert_eq!(shapes.len(), 2, "{report}");
    assert_eq!(report["failed"].as_array().unwrap().len(), 1);
    for s in shapes {
        let cd = s["chamfer_x1e3"].as_f64().unwrap();
        let floor = s["chamfer_floor_x1e3"].as_f64().unwrap();
        // The floor is itself an estimate from two draws of 3,000 points: a close fit can
        // land just under it, never far under.
        assert!(cd > 0.5 * floor && cd < 20.0, "{s}");
        assert!(s["emd_x1e3"].as_f64().unwrap() > 0.0);
        let f = s["f_scores"].as_array().unwrap();
        assert!(
            f.iter().all(|f| (0.0..=1.0).contains(&f.as_f64().unwrap())),
            "{s}"
        );
        assert!(s["iou"].as_f64().unwrap() > 0.3, "{s}");
        assert!(s["pieces"].as_u64().unwrap() >= 1);
    }
    let csv = std::fs::read_to_string(dir.path().join("eval/inversion.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3);
    assert!(is_png(&dir.path().join("eval/inversion.png")));
    // The same part sets measured again give the same figures.
    let (first, second) = (d("unseen/chair_09000.ply"), d("unseen/chair_09001.ply"));
    let mut args = vec![
        "eval",
        "inversion",
        "--meshes",
        &first,
        &second,
        "--part-sets",
        &eval_dir,
        "--out",
        &again_dir,
        "--json",
    ];
    args.extend(small);
    let again: serde_json::Value = serde_json::from_str(&ok(&args)).unwrap();
    assert_eq!(again["from_part_sets"], true);
    for (a, b) in shapes.iter().zip(again["shapes"].as_array().unwrap()) {
        assert_eq!(a["chamfer_x1e3"], b["chamfer_x1e3"]);
        assert_eq!(a["iou"], b["iou"]);
    }
    // The same chair in centimetres and z-up (`data degrade --kinds units`), measured with
    // --up z against the same part set: the same figures, up to the rounding of the turn and
    // IoU's other points (their stream derives from the file name).
    ok(&[
        "data",
        "degrade",
        "--in",
        &unseen,
        "--out",
        &d("cm"),
        "--kinds",
        "units",
    ]);
    let (cm, cm_eval) = (d("cm/units/chair_09000.obj"), d("cm-eval"));
    let mut args = vec![
        "eval",
        "inversion",
        "--meshes",
        &cm,
        "--part-sets",
        &eval_dir,
        "--out",
        &cm_eval,
        "--up",
        "z",
        "--json",
    ];
    args.extend(small);
    let turned: serde_json::Value = serde_json::from_str(&ok(&args)).unwrap();
    let (a, b) = (&shapes[0], &turned["shapes"][0]);
    let close = |key: &str, tolerance: f64| {
        let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
        assert!(
            (x - y).abs() <= tolerance * x.abs(),
            "{key}: {x} against {y}"
        );
    };
    close("chamfer_x1e3", 0.05);
    close("iou", 0.05);
    fails(
        &[
            "eval",
            "inversion",
            "--meshes",
            &d("nothing-here/*.obj"),
            "--out",
            &d("x"),
        ],
        "no such file, folder or matching mesh",
    );
}

#[test]
fn eval_generation_reports_set_measures_in_range() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s).to_str().unwrap().to_string();
    unseen_chairs(4, &d("reference"));
    let report: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "generation",
        "--reference",
        &d("reference"),
        "--count",
        "4",
        "--points",
        "512",
        "--emd-points",
        "64",
        "--resolution",
        "32",
        "--json",
    ]))
    .unwrap();
    assert_eq!(
        report["references"].as_array().unwrap().len(),
        4,
        "{report}"
    );
    for measures in [&report["cd"], &report["emd"]] {
        for key in ["cov", "nna"] {
            let x = measures[key].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&x), "{key} {x}");
        }
        assert!(measures["mmd"].as_f64().unwrap() > 0.0);
    }
    assert!(report["jsd_x1e2"].as_f64().unwrap() >= 0.0);
    fails(
        &[
            "eval",
            "generation",
            "--reference",
            &d("reference"),
            "--count",
            "1",
        ],
        "count: at least 2",
    );
}

#[test]
fn eval_edits_measures_the_battery_and_part_consistency() {
    let dir = tempfile::tempdir().unwrap();
    let d = |s: &str| dir.path().join(s).to_str().unwrap().to_string();
    // The bundled model's first training shapes: chairs 0..4 of data set 7.
    synth("chair", 4, 7, &d("chairs"));
    prepare(&d("chairs"), &d("samples"));
    let report: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "edits",
        "--data",
        &d("samples"),
        "--shapes",
        "4",
        "--resolution",
        "32",
        "--out",
        &d("report"),
        "--json",
    ]))
    .unwrap();
    // The contact sheet: a row per pair (two pairs of four shapes), five tiles a row.
    let png = std::fs::read(dir.path().join("report/edits.png")).unwrap();
    let info = png::Decoder::new(std::io::Cursor::new(png))
        .read_info()
        .unwrap()
        .info()
        .clone();
    assert_eq!(info.width, 5 * (256 + 4) + 4);
    assert!(
        info.height > 2 * (256 + 4) && info.height < 3 * (256 + 4),
        "{info:?}"
    );
    assert!(dir.path().join("report/edits.json").exists());
    let edits: Vec<&str> = report["summary"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["edit"].as_str().unwrap())
        .collect();
    for edit in [
        "unedited",
        "swap legs",
        "swap legs, fitted",
        "swap legs, fitted in height",
        "stretch legs",
        "interpolate 0.5",
        "generate",
    ] {
        assert!(edits.contains(&edit), "{edit} missing from {edits:?}");
    }
    // One unedited row per training shape, each naming its shape.
    let unedited: Vec<&serde_json::Value> = report["shapes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["edit"] == "unedited")
        .collect();
    assert_eq!(unedited.len(), 4, "{unedited:?}");
    assert_eq!(unedited[0]["inputs"][0], "chair_00000", "{:?}", unedited[0]);
    for s in report["shapes"].as_array().unwrap() {
        assert!(s["pieces"].as_u64().unwrap() >= 1, "{s}");
        assert!(s["symmetry_x1e3"].as_f64().unwrap() >= 0.0, "{s}");
        if s["edit"] == "swap legs" {
            assert!(s["seg_x1e2"].as_f64().unwrap() >= 0.0, "{s}");
            assert!(s["area_error_percent"].as_f64().unwrap() < 100.0, "{s}");
        }
    }
    let consistency = &report["consistency"];
    assert_eq!(consistency["per_index"].as_array().unwrap().len(), 16);
    let mean = consistency["mean"].as_f64().unwrap();
    assert!(mean > 0.25 && mean <= 1.0, "{consistency}");
    fails(
        &["eval", "edits", "--data", &d("nowhere"), "--shapes", "2"],
        "data: ",
    );
}

/// `mesh preview` frames a mesh whatever its units: a chair in centimetres renders as the
/// same chair in metres does.
#[test]
fn previews_frame_meshes_in_any_units() {
    let dir = tempfile::tempdir().unwrap();
    let chair = Path::new("examples/chairs/chair_00000.ply");
    let mut cm = spaghetti::mesh_io::read_mesh(chair).unwrap();
    for p in &mut cm.positions {
        *p = p.map(|c| 100.0 * c + 50.0);
    }
    let cm_path = dir.path().join("chair_cm.ply");
    spaghetti::mesh_io::write_mesh(&cm_path, &cm).unwrap();
    let pixels = |mesh: &Path, name: &str| {
        let out = dir.path().join(name);
        ok(&[
            "mesh",
            "preview",
            mesh.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--size",
            "128",
        ]);
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        buf
    };
    let (a, b) = (pixels(chair, "m.png"), pixels(&cm_path, "cm.png"));
    let covered = |img: &[u8]| img.chunks(3).filter(|p| p != &[255, 255, 255]).count();
    assert!(
        covered(&a) > 128 * 128 / 10,
        "the chair covers {} pixels",
        covered(&a)
    );
    let same = a.iter().zip(&b).filter(|(x, y)| x == y).count();
    assert!(
        same * 100 > a.len() * 99,
        "{same} of {} bytes agree",
        a.len()
    );
}
