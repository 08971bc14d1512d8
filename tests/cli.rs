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

/// `data prepare` with the small sample counts these tests use.
fn prepare(input: &str, out: &str) -> String {
    ok(&[
        "data",
        "prepare",
        "--in",
        input,
        "--out",
        out,
        "--interior",
        "2000",
        "--uniform",
        "4000",
        "--near",
        "4000",
    ])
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
        .find(|l| l.starts_with("broken.obj"))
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
    // The bundled model carries a moved leg with it (tests/edit.rs checks this more closely).
    let followed: f64 = rows[0][3].parse().unwrap();
    let rest: f64 = rows[0][7].parse().unwrap();
    assert!(followed >= 0.5 && rest > 0.75, "{table}");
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
        info.contains("chairs-small") && info.contains("training shapes  256"),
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
    // Training shapes have no labels: said, not silently swapped for nothing.
    fails(
        &[
            "edit",
            "train:0",
            "--donor",
            &inverted,
            "--swap-label",
            "legs",
            "--out",
            &d("bad"),
        ],
        "the base has no part labelled 'legs'",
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
}
