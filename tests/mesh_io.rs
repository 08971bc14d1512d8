//! Round trips through every writer and reader, and the Khronos validator on every kind of GLB
//! we write.

use spaghetti::data::synth::{Category, ProceduralShape};
use spaghetti::geometry::{GridSpec, TriMesh, marching_cubes};
use spaghetti::mesh_io::{read_mesh, write_mesh};
use std::path::Path;
use std::process::Command;

fn labelled_chair() -> TriMesh {
    let mut m = ProceduralShape::generate(Category::Chair, 5, 2).mesh();
    m.color_by_part();
    m
}

fn sphere() -> TriMesh {
    let grid = GridSpec::cube(40, 1.0);
    let values = grid.sample(|[x, y, z]| 0.6 - (x * x + y * y + z * z).sqrt());
    marching_cubes(&values, &grid, 0.0)
}

fn assert_same_geometry(a: &TriMesh, b: &TriMesh) {
    assert_eq!(a.faces.len(), b.faces.len());
    assert_eq!(a.positions.len(), b.positions.len());
    for (f, g) in a.faces.iter().zip(&b.faces) {
        for (&i, &j) in f.iter().zip(g) {
            assert_eq!(a.positions[i as usize], b.positions[j as usize]);
        }
    }
}

#[test]
fn every_format_round_trips_geometry_labels_and_colours() {
    let dir = tempfile::tempdir().unwrap();
    let chair = labelled_chair();
    for ext in ["obj", "ply", "glb"] {
        let path = dir.path().join(format!("chair.{ext}"));
        write_mesh(&path, &chair).unwrap();
        let back = read_mesh(&path).unwrap();
        assert_same_geometry(&chair, &back);
        assert_eq!(back.face_parts, chair.face_parts, "{ext} lost part labels");
        assert_eq!(back.part_names, chair.part_names, "{ext} lost part names");
        assert!(back.is_watertight(), "{ext} broke the shared vertices");
        let (ca, cb) = (
            chair.colors.as_ref().unwrap(),
            back.colors.as_ref().expect("colours kept"),
        );
        let tolerance = if ext == "ply" {
            0.5 / 255.0 + 1e-6
        } else {
            1e-6
        };
        for (x, y) in ca.iter().zip(cb) {
            for k in 0..3 {
                assert!(
                    (x[k] - y[k]).abs() <= tolerance,
                    "{ext} colour {x:?} came back as {y:?}"
                );
            }
        }
    }
    // Only the final names exist: no temporary files are left behind.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 3, "unexpected files: {names:?}");
}

#[test]
fn off_and_ascii_ply_from_other_tools_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let off = dir.path().join("quad.off");
    std::fs::write(
        &off,
        "OFF\n# a comment\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
    )
    .unwrap();
    let m = read_mesh(&off).unwrap();
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
    let ply = dir.path().join("tri.ply");
    std::fs::write(
        &ply,
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar uint vertex_index\nend_header\n0 0 0 255 0 0\n1 0 0 0 255 0\n0 1 0 0 0 255\n3 0 1 2\n",
    )
    .unwrap();
    let m = read_mesh(&ply).unwrap();
    assert_eq!(m.colors.unwrap()[1], [0.0, 1.0, 0.0]);
    let obj = dir.path().join("groups.obj");
    std::fs::write(
        &obj,
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\ng first\nf 1 2 3\ng second\nf 1 2 4\n",
    )
    .unwrap();
    let m = read_mesh(&obj).unwrap();
    assert_eq!(m.part_names, vec!["first", "second"]);
    assert_eq!(m.face_parts, Some(vec![0, 1]));
    assert_eq!(m.positions.len(), 4, "shared vertices of groups are welded");
}

fn validator() -> std::path::PathBuf {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/gltf-validator/validate.cjs");
    let modules = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tools/gltf-validator/node_modules/gltf-validator");
    assert!(
        modules.exists(),
        "the glTF validator is not installed: run `bash tools/setup-peers` (the test command does)"
    );
    script
}

#[test]
fn written_glb_files_pass_the_khronos_validator() {
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    let mut plain = ProceduralShape::generate(Category::Airplane, 1, 0).mesh();
    plain.face_parts = None;
    plain.part_names.clear();
    for (name, mesh) in [
        ("chair.glb", labelled_chair()),
        ("sphere.glb", sphere()),
        ("plane.glb", plain),
    ] {
        let path = dir.path().join(name);
        write_mesh(&path, &mesh).unwrap();
        files.push(path);
    }
    let out = Command::new("node")
        .arg(validator())
        .args(&files)
        .output()
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let reports: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        reports.len(),
        files.len(),
        "validator output: {stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for r in &reports {
        assert_eq!(r["errors"], 0, "validator errors: {r}");
    }
    assert!(out.status.success());
}

#[test]
fn the_validator_check_can_fail() {
    // A GLB whose last index points past the vertices: the validator must report it, so the
    // check above means something. Indices are the last bytes of the binary chunk.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.glb");
    write_mesh(&path, &sphere()).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&0x00ff_ffffu32.to_le_bytes());
    std::fs::write(&path, bytes).unwrap();
    let out = Command::new("node")
        .arg(validator())
        .arg(&path)
        .output()
        .expect("node runs");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(report["errors"].as_u64().unwrap() > 0, "{report}");
    assert!(!out.status.success());
}

mod properties {
    //! Whatever the bytes, a reader answers with a mesh that validates or an error; never a
    //! panic, never a mesh with dangling indices or non-finite coordinates.

    use proptest::prelude::*;
    use spaghetti::mesh_io::{MeshFormat, read_mesh_bytes};
    use std::path::Path;

    fn check(bytes: &[u8], format: MeshFormat, name: &str) {
        if let Ok(mesh) = read_mesh_bytes(bytes, format, Path::new(name)) {
            assert!(mesh.validate().is_ok());
            assert!(mesh.positions.iter().flatten().all(|c| c.is_finite()));
            let n = mesh.positions.len() as u32;
            assert!(mesh.faces.iter().flatten().all(|&i| i < n));
        }
    }

    /// Words that real files are made of, and the ones that break readers.
    const WORDS: &[&str] = &[
        "v",
        "f",
        "vn",
        "g",
        "o",
        "nan",
        "inf",
        "-1",
        "0",
        "4294967296",
        "1e39",
        "1//2",
        "3/1/",
    ];

    fn word() -> impl Strategy<Value = String> {
        prop_oneof![
            prop::sample::select(WORDS).prop_map(str::to_string),
            (-5i64..20).prop_map(|i| i.to_string()),
            (-2.0f64..2.0).prop_map(|x| format!("{x:.3}")),
        ]
    }

    fn text(header: &'static str) -> impl Strategy<Value = Vec<u8>> {
        prop::collection::vec(prop::collection::vec(word(), 0..6), 0..30).prop_map(move |lines| {
            let mut t = header.to_string();
            for l in lines {
                t.push_str(&l.join(" "));
                t.push('\n');
            }
            t.into_bytes()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
            for (format, name) in [
                (MeshFormat::Obj, "x.obj"),
                (MeshFormat::Ply, "x.ply"),
                (MeshFormat::Off, "x.off"),
                (MeshFormat::Glb, "x.glb"),
                (MeshFormat::Gltf, "x.gltf"),
            ] {
                check(&bytes, format, name);
            }
        }

        #[test]
        fn obj_like_text(bytes in text("")) {
            check(&bytes, MeshFormat::Obj, "x.obj");
        }

        #[test]
        fn off_like_text(bytes in text("OFF\n")) {
            check(&bytes, MeshFormat::Off, "x.off");
        }

        #[test]
        fn ply_headers_with_any_body(
            vertices in 0u64..5_000_000_000,
            faces in 0u64..5_000_000_000,
            binary in any::<bool>(),
            body in prop::collection::vec(any::<u8>(), 0..512),
        ) {
            let format = if binary { "binary_little_endian" } else { "ascii" };
            let mut bytes = format!(
                "ply\nformat {format} 1.0\nelement vertex {vertices}\nproperty float x\n\
                 property float y\nproperty float z\nelement face {faces}\n\
                 property list uchar int vertex_indices\nend_header\n"
            )
            .into_bytes();
            bytes.extend(body);
            check(&bytes, MeshFormat::Ply, "x.ply");
        }

        #[test]
        fn glb_with_a_valid_header_and_any_chunks(
            declared in prop_oneof![0u32..32, 0u32..100_000],
            json in prop::collection::vec(any::<u8>(), 0..256),
        ) {
            let mut bytes = b"glTF".to_vec();
            bytes.extend(2u32.to_le_bytes());
            bytes.extend(declared.to_le_bytes());
            bytes.extend((json.len() as u32).to_le_bytes());
            bytes.extend(b"JSON");
            bytes.extend(json);
            check(&bytes, MeshFormat::Glb, "x.glb");
        }
    }
}
