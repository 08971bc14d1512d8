//! Stanford PLY: read with ply-rs-bw (ASCII and binary), written as binary little-endian by
//! hand. A face property `part` carries part labels and a header comment `parts: a b c` their
//! names.

use super::ParseFailure;
use crate::geometry::TriMesh;
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{DefaultElement, Property};

const PARTS_COMMENT: &str = "parts: ";

pub(super) fn read(bytes: &[u8]) -> Result<TriMesh, ParseFailure> {
    let parser = Parser::<DefaultElement>::new();
    let mut cursor = std::io::Cursor::new(bytes);
    let ply = parser.read_ply(&mut cursor).map_err(|e| {
        // The parser's message repeats the line and uses tabs; keep one clean line.
        let text = e.to_string().replace(['\t', '\n'], " ");
        let text = match e.line() {
            Some(line) => text
                .trim_start_matches(&format!("Line {line}: "))
                .to_string(),
            None => text,
        };
        ParseFailure {
            line: e.line(),
            problem: super::MeshIoProblem::Malformed(format!("PLY: {text}")),
        }
    })?;
    let vertices = ply
        .payload
        .get("vertex")
        .ok_or_else(|| ParseFailure::new("PLY has no 'vertex' element"))?;
    let scalar = |e: &DefaultElement, key: &str| e.get(key).and_then(Property::to_f32_lossy);
    let mut positions = Vec::with_capacity(vertices.len());
    for (i, v) in vertices.iter().enumerate() {
        let p = [scalar(v, "x"), scalar(v, "y"), scalar(v, "z")];
        match p {
            [Some(x), Some(y), Some(z)] => positions.push([x, y, z]),
            _ => {
                return Err(ParseFailure::new(format!(
                    "vertex {i} lacks a numeric x, y or z"
                )));
            }
        }
    }
    let color = |e: &DefaultElement, key: &str| match e.get(key) {
        Some(Property::UChar(c)) => Some(f32::from(*c) / 255.0),
        Some(Property::UShort(c)) => Some(f32::from(*c) / 65535.0),
        Some(p @ (Property::Float(_) | Property::Double(_))) => p.to_f32_lossy(),
        _ => None,
    };
    let colors: Option<Vec<[f32; 3]>> = vertices
        .iter()
        .map(|v| Some([color(v, "red")?, color(v, "green")?, color(v, "blue")?]))
        .collect();
    let colors = colors.filter(|c| !c.is_empty());
    let no_faces = Vec::new();
    let face_elements = ply.payload.get("face").unwrap_or(&no_faces);
    let mut faces = Vec::with_capacity(face_elements.len());
    let mut labels = Vec::new();
    let has_labels = face_elements
        .first()
        .is_some_and(|f| f.contains_key("part"));
    for (i, f) in face_elements.iter().enumerate() {
        let list = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(Property::to_u32_list)
            .ok_or_else(|| {
                ParseFailure::new(format!(
                    "face {i} has no non-negative 'vertex_indices' list"
                ))
            })?;
        if list.len() < 3 {
            return Err(ParseFailure::new(format!(
                "face {i} has {} corners; at least 3 are needed",
                list.len()
            )));
        }
        let label = scalar(f, "part").unwrap_or(0.0) as u16;
        for k in 1..list.len() - 1 {
            faces.push([list[0], list[k], list[k + 1]]);
            if has_labels {
                labels.push(label);
            }
        }
    }
    let part_names = ply
        .header
        .comments
        .iter()
        .find_map(|c| c.strip_prefix(PARTS_COMMENT))
        .map(|rest| rest.split_whitespace().map(str::to_string).collect())
        .unwrap_or_default();
    Ok(TriMesh {
        positions,
        faces,
        colors,
        face_parts: has_labels.then_some(labels),
        part_names,
    })
}

pub(super) fn write(mesh: &TriMesh) -> Vec<u8> {
    let mut header =
        String::from("ply\nformat binary_little_endian 1.0\ncomment written by spaghetti\n");
    if !mesh.part_names.is_empty() {
        header.push_str(&format!(
            "comment {PARTS_COMMENT}{}\n",
            mesh.part_names.join(" ")
        ));
    }
    header.push_str(&format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        mesh.positions.len()
    ));
    if mesh.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\n",
        mesh.faces.len()
    ));
    if mesh.face_parts.is_some() {
        header.push_str("property ushort part\n");
    }
    header.push_str("end_header\n");
    let mut out = header.into_bytes();
    for (i, p) in mesh.positions.iter().enumerate() {
        for c in p {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(colors) = &mesh.colors {
            out.extend(colors[i].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8));
        }
    }
    for (i, f) in mesh.faces.iter().enumerate() {
        out.push(3);
        for v in f {
            out.extend_from_slice(&(*v as i32).to_le_bytes());
        }
        if let Some(labels) = &mesh.face_parts {
            out.extend_from_slice(&labels[i].to_le_bytes());
        }
    }
    out
}
