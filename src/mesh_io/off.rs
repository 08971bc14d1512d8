//! Object File Format (OFF, optionally COFF with vertex colours), read only.

use super::ParseFailure;
use crate::geometry::TriMesh;

pub(super) fn read(bytes: &[u8]) -> Result<TriMesh, ParseFailure> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        ParseFailure::at(line, "not valid UTF-8 text")
    })?;
    // Content lines with their 1-based numbers, comments and blank lines removed.
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(n, l)| (n + 1, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty());
    let (n, magic) = lines
        .next()
        .ok_or_else(|| ParseFailure::new("empty file"))?;
    let (keyword, rest) = match magic.find(|c: char| c.is_whitespace()) {
        Some(i) => (&magic[..i], magic[i..].trim()),
        None => (magic, ""),
    };
    let with_colors = match keyword {
        "OFF" => false,
        "COFF" => true,
        other => {
            return Err(ParseFailure::at(
                n,
                format!("expected 'OFF' or 'COFF', found '{other}'"),
            ));
        }
    };
    // The counts may follow the keyword on the same line.
    let (n, counts_line) = if rest.is_empty() {
        lines
            .next()
            .ok_or_else(|| ParseFailure::at(n, "missing counts line"))?
    } else {
        (n, rest)
    };
    let counts: Vec<usize> = counts_line
        .split_whitespace()
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|_| ParseFailure::at(n, format!("bad counts line '{counts_line}'")))?;
    let [vertex_count, face_count, ..] = counts[..] else {
        return Err(ParseFailure::at(
            n,
            "counts line needs vertex and face counts",
        ));
    };
    // Each vertex or face needs at least a few bytes: refuse counts the file cannot hold before
    // allocating for them.
    if vertex_count
        .saturating_mul(6)
        .saturating_add(face_count.saturating_mul(8))
        > bytes.len()
    {
        return Err(ParseFailure::at(
            n,
            format!(
                "header claims {vertex_count} vertices and {face_count} faces, more than a {}-byte file can hold",
                bytes.len()
            ),
        ));
    }
    let mut positions = Vec::with_capacity(vertex_count);
    let mut colors = Vec::new();
    for i in 0..vertex_count {
        let (n, line) = lines.next().ok_or_else(|| {
            ParseFailure::new(format!("file ends after {i} of {vertex_count} vertices"))
        })?;
        let values: Vec<f32> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| ParseFailure::at(n, format!("bad vertex line '{line}'")))?;
        if values.len() < 3 {
            return Err(ParseFailure::at(n, "a vertex needs three coordinates"));
        }
        positions.push([values[0], values[1], values[2]]);
        if with_colors && values.len() >= 6 {
            let scale = if values[3..6].iter().any(|&c| c > 1.0) {
                255.0
            } else {
                1.0
            };
            colors.push([values[3] / scale, values[4] / scale, values[5] / scale]);
        }
    }
    let mut faces = Vec::with_capacity(face_count);
    for i in 0..face_count {
        let (n, line) = lines.next().ok_or_else(|| {
            ParseFailure::new(format!("file ends after {i} of {face_count} faces"))
        })?;
        let mut words = line.split_whitespace();
        let corners: usize = words
            .next()
            .and_then(|w| w.parse().ok())
            .ok_or_else(|| ParseFailure::at(n, format!("bad face line '{line}'")))?;
        let indices: Vec<u32> = words
            .take(corners)
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| ParseFailure::at(n, format!("bad face line '{line}'")))?;
        if corners < 3 || indices.len() != corners {
            return Err(ParseFailure::at(
                n,
                format!(
                    "face needs at least 3 corners and lists {} of {corners}",
                    indices.len()
                ),
            ));
        }
        if let Some(&bad) = indices.iter().find(|&&v| v as usize >= vertex_count) {
            return Err(ParseFailure::at(
                n,
                format!("face refers to vertex {bad}, but there are only {vertex_count}"),
            ));
        }
        for k in 1..corners - 1 {
            faces.push([indices[0], indices[k], indices[k + 1]]);
        }
    }
    let colors = (with_colors && colors.len() == positions.len()).then_some(colors);
    Ok(TriMesh {
        positions,
        faces,
        colors,
        ..TriMesh::default()
    })
}
