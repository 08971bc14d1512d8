//! Every file in `tests/corpus/` is broken in one way; reading it must give an error that names
//! the file and the problem (and the line where the format has lines), never a panic.

use spaghetti::mesh_io::read_mesh;
use std::path::Path;

fn check(file: &str, expected: &[&str]) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/corpus")
        .join(file);
    assert!(path.exists(), "corpus file {file} is missing");
    let message = match read_mesh(&path) {
        Ok(m) => panic!("{file} was accepted: {} faces", m.faces.len()),
        Err(e) => e.to_string(),
    };
    assert!(
        message.contains(file),
        "message does not name the file: {message}"
    );
    for part in expected {
        assert!(
            message.contains(part),
            "message for {file} lacks '{part}': {message}"
        );
    }
    assert!(
        !message.contains('\n'),
        "message is not one line: {message}"
    );
}

macro_rules! corpus {
    ($($name:ident: $file:literal => [$($part:literal),*];)*) => {
        $(#[test] fn $name() { check($file, &[$($part),*]); })*
    };
}

corpus! {
    truncated_glb: "truncated.glb" => ["truncated", "declares 6964 bytes"];
    glb_declaring_less_than_its_headers: "short_declared_length.glb" => ["declares 8 bytes", "fewer than the 20"];
    glb_wrong_magic: "bad_magic.glb" => ["not a GLB file", "glTX"];
    glb_absurd_accessor_count: "absurd_accessor_count.glb" => ["accessor 0", "1000000000 elements"];
    glb_bad_json: "bad_json_chunk.glb" => ["glTF", "line 1 column"];
    gltf_buffer_escaping_folder: "escaping_buffer.gltf" => ["leaves the file's folder"];
    obj_face_index_out_of_range: "face_out_of_range.obj" => [":5:", "'9'", "3 vertices"];
    obj_nan_coordinate: "nan_coordinate.obj" => [":2:", "non-finite", "nan"];
    obj_without_faces: "no_faces.obj" => ["no faces"];
    obj_only_zero_area_faces: "zero_area_faces.obj" => ["zero area"];
    obj_not_utf8: "not_utf8.obj" => [":3:", "UTF-8"];
    obj_bad_vertex_line: "bad_vertex_line.obj" => [":2:", "zero"];
    obj_face_with_two_corners: "two_corner_face.obj" => [":5:", "at least 3 corners", "has 2"];
    obj_face_with_one_corner: "one_corner_face.obj" => [":5:", "has 1"];
    ply_infinite_coordinate: "infinite_coordinate.ply" => [":11:", "inf"];
    ply_absurd_vertex_count: "absurd_vertex_count.ply" => ["4000000000", "end of file"];
    ply_truncated_body: "truncated_body.ply" => ["end of file", "vertex"];
    ply_negative_index: "negative_index.ply" => ["face 0", "vertex_indices"];
    off_absurd_counts: "absurd_counts.off" => [":2:", "2000000000 vertices", "can hold"];
    off_wrong_magic: "bad_magic.off" => [":1:", "OFX"];
    off_face_index_out_of_range: "face_out_of_range.off" => [":6:", "vertex 7"];
    unsupported_extension: "wrong_extension.stl" => ["unsupported mesh format"];
}

/// Files that are not regular files are refused before they are opened: a FIFO would block the
/// reader for ever, `/dev/zero` would be read until memory runs out.
#[test]
fn fifos_devices_and_folders_are_refused_without_reading() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("fifo.off");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let zero = dir.path().join("zero.obj");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let folder = dir.path().join("folder.ply");
    std::fs::create_dir(&folder).unwrap();
    for (path, kind) in [
        (&fifo, "a FIFO"),
        (&zero, "a device"),
        (&folder, "a folder"),
    ] {
        let message = read_mesh(path).unwrap_err().to_string();
        assert!(message.contains("not a regular file"), "{message}");
        assert!(message.contains(kind), "{message}");
        assert!(message.contains(&path.display().to_string()), "{message}");
    }
}
