//! Wavefront OBJ through tobj. Groups and objects become part labels; `v x y z r g b` lines
//! carry vertex colours. tobj reports problems without a line, so on failure we locate the
//! offending line ourselves.

use super::ParseFailure;
use crate::geometry::TriMesh;
use std::fmt::Write;

/// The comment line that lists part names in label order.
const PARTS_COMMENT: &str = "# parts: ";

pub(super) fn read(bytes: &[u8]) -> Result<TriMesh, ParseFailure> {
    if let Err(e) = std::str::from_utf8(bytes) {
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        return Err(ParseFailure::at(line, "not valid UTF-8 text"));
    }
    if let Some(short) = short_face(bytes) {
        return Err(short);
    }
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let mut reader = std::io::Cursor::new(bytes);
    let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| locate(bytes, e))?;
    let mut mesh = TriMesh::default();
    let labelled = models.len() > 1;
    // Our writer lists the part names in label order, so labels survive a round trip even when
    // a part's faces come first in the file; other files get labels in order of appearance.
    let mut names: Vec<String> = std::str::from_utf8(bytes)
        .ok()
        .and_then(|t| {
            t.lines()
                .take(4)
                .find_map(|l| l.strip_prefix(PARTS_COMMENT))
        })
        .map(|rest| rest.split_whitespace().map(str::to_string).collect())
        .unwrap_or_default();
    for model in &models {
        let m = &model.mesh;
        let positions: Vec<[f32; 3]> = m
            .positions
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let colors = (m.vertex_color.len() == m.positions.len()).then(|| {
            m.vertex_color
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect()
        });
        let faces = m
            .indices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect::<Vec<_>>();
        let label = names
            .iter()
            .position(|n| *n == model.name)
            .unwrap_or_else(|| {
                names.push(model.name.clone());
                names.len() - 1
            });
        let face_parts = labelled.then(|| vec![label as u16; faces.len()]);
        mesh.append(&TriMesh {
            positions,
            faces,
            colors,
            face_parts,
            part_names: Vec::new(),
        });
    }
    if labelled {
        mesh.part_names = names;
    }
    if mesh.positions.iter().flatten().any(|c| !c.is_finite()) {
        return Err(non_finite_line(bytes));
    }
    mesh.weld_identical();
    Ok(mesh)
}

/// The first face line with fewer than three corners (tobj makes a degenerate triangle of two
/// and accepts one).
fn short_face(bytes: &[u8]) -> Option<ParseFailure> {
    let text = String::from_utf8_lossy(bytes);
    text.lines().enumerate().find_map(|(n, line)| {
        let mut words = line.split_whitespace();
        let corners = (words.next() == Some("f")).then(|| words.count())?;
        (corners < 3).then(|| {
            ParseFailure::at(
                n + 1,
                format!(
                    "a face needs at least 3 corners, '{}' has {corners}",
                    line.trim()
                ),
            )
        })
    })
}

/// Finds the first vertex line with a NaN or infinite coordinate.
fn non_finite_line(bytes: &[u8]) -> ParseFailure {
    let text = String::from_utf8_lossy(bytes);
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if words.next() == Some("v")
            && words
                .take(3)
                .any(|w| w.parse::<f32>().is_ok_and(|c| !c.is_finite()))
        {
            return ParseFailure::at(n + 1, format!("non-finite coordinate in '{}'", line.trim()));
        }
    }
    ParseFailure::new("a vertex has a non-finite coordinate")
}

/// Finds the first line that explains a tobj error.
fn locate(bytes: &[u8], error: tobj::LoadError) -> ParseFailure {
    let text = String::from_utf8_lossy(bytes);
    let mut vertices = 0i64;
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let coords: Vec<&str> = words.collect();
                if coords.len() < 3 || coords.iter().any(|c| c.parse::<f32>().is_err()) {
                    return ParseFailure::at(n + 1, format!("bad vertex line '{}'", line.trim()));
                }
                vertices += 1;
            }
            Some("f") => {
                for corner in words {
                    let index = corner.split('/').next().unwrap_or("");
                    let ok = match index.parse::<i64>() {
                        Ok(i) if i > 0 => i <= vertices,
                        Ok(i) if i < 0 => -i <= vertices,
                        _ => false,
                    };
                    if !ok {
                        return ParseFailure::at(
                            n + 1,
                            format!(
                                "face corner '{corner}' does not name one of the {vertices} vertices defined so far"
                            ),
                        );
                    }
                }
            }
            _ => {}
        }
    }
    ParseFailure::new(format!("OBJ parse error: {error}"))
}

pub(super) fn write(mesh: &TriMesh) -> Vec<u8> {
    let mut out = String::with_capacity(mesh.positions.len() * 40 + mesh.faces.len() * 24);
    out.push_str("# written by spaghetti\n");
    let part_name = |label: u16| {
        mesh.part_names
            .get(label as usize)
            .cloned()
            .unwrap_or_else(|| format!("part{label}"))
    };
    if let Some(labels) = &mesh.face_parts {
        let count = labels
            .iter()
            .copied()
            .max()
            .map_or(0, |m| m + 1)
            .max(mesh.part_names.len() as u16);
        let names: Vec<String> = (0..count).map(part_name).collect();
        let _ = writeln!(out, "{PARTS_COMMENT}{}", names.join(" "));
    }
    for (i, p) in mesh.positions.iter().enumerate() {
        match &mesh.colors {
            Some(c) => {
                let c = c[i];
                let _ = writeln!(
                    out,
                    "v {} {} {} {} {} {}",
                    p[0], p[1], p[2], c[0], c[1], c[2]
                );
            }
            None => {
                let _ = writeln!(out, "v {} {} {}", p[0], p[1], p[2]);
            }
        }
    }
    let mut current: Option<u16> = None;
    for (f, face) in mesh.faces.iter().enumerate() {
        if let Some(labels) = &mesh.face_parts
            && current != Some(labels[f])
        {
            current = Some(labels[f]);
            let _ = writeln!(out, "g {}", part_name(labels[f]));
        }
        let _ = writeln!(out, "f {} {} {}", face[0] + 1, face[1] + 1, face[2] + 1);
    }
    out.into_bytes()
}
