//! glTF 2.0: GLB and `.gltf` with external buffers read with the gltf crate; GLB written with
//! our own JSON and binary chunk.
//!
//! Written files carry `POSITION` (with min/max), unit `NORMAL`, optional `COLOR_0` (VEC3
//! float) and, for labelled meshes, a custom `_PART` attribute (the part of each vertex, as a float scalar since vertex attributes
//! must be 4-byte aligned) with
//! the part names in the mesh's `extras`.

use super::ParseFailure;
use crate::geometry::TriMesh;
use glam::{Mat4, Vec3};
use gltf::mesh::Mode;
use gltf::{Gltf, Semantic};
use serde_json::json;
use std::path::Path;

/// Checks the 12-byte GLB header: magic, version and declared length, so that wrong or
/// truncated files get a precise message.
pub(super) fn check_glb_header(bytes: &[u8]) -> Result<(), ParseFailure> {
    if bytes.len() < 12 {
        return Err(ParseFailure::new(format!(
            "{} bytes is too short for a GLB header",
            bytes.len()
        )));
    }
    if &bytes[..4] != b"glTF" {
        return Err(ParseFailure::new(format!(
            "not a GLB file: magic is {:?}, expected \"glTF\"",
            String::from_utf8_lossy(&bytes[..4])
        )));
    }
    let word = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes")) as usize;
    if word(4) != 2 {
        return Err(ParseFailure::new(format!(
            "GLB version {} is not supported (expected 2)",
            word(4)
        )));
    }
    // A header and the JSON chunk's header are 20 bytes; the gltf crate subtracts 12 unchecked.
    if word(8) < 20 {
        return Err(ParseFailure::new(format!(
            "GLB header declares {} bytes, fewer than the 20 of the header and a JSON chunk header",
            word(8)
        )));
    }
    if word(8) > bytes.len() {
        return Err(ParseFailure::new(format!(
            "GLB header declares {} bytes but the file has {}: truncated",
            word(8),
            bytes.len()
        )));
    }
    Ok(())
}

pub(super) fn read(bytes: &[u8], base: Option<&Path>) -> Result<TriMesh, ParseFailure> {
    let gltf = Gltf::from_slice(bytes).map_err(|e| ParseFailure::new(format!("glTF: {e}")))?;
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buffer in gltf.buffers() {
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => gltf
                .blob
                .clone()
                .ok_or_else(|| ParseFailure::new("GLB has no binary chunk"))?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                return Err(ParseFailure::new(
                    "embedded data: URIs are not supported; convert to GLB",
                ));
            }
            gltf::buffer::Source::Uri(uri) => {
                if uri.contains("..") || uri.starts_with('/') {
                    return Err(ParseFailure::new(format!(
                        "buffer uri '{uri}' leaves the file's folder"
                    )));
                }
                let path = base.unwrap_or(Path::new(".")).join(uri);
                super::read_regular_file(&path)
                    .map_err(|e| ParseFailure::new(format!("buffer {}: {e}", path.display())))?
            }
        };
        if data.len() < buffer.length() {
            return Err(ParseFailure::new(format!(
                "buffer {} declares {} bytes but holds {}",
                buffer.index(),
                buffer.length(),
                data.len()
            )));
        }
        buffers.push(data);
    }
    let mut mesh = TriMesh::default();
    let roots: Vec<gltf::Node> = match gltf.default_scene().or_else(|| gltf.scenes().next()) {
        Some(scene) => scene.nodes().collect(),
        None => gltf.nodes().collect(),
    };
    let mut stack: Vec<(gltf::Node, Mat4)> =
        roots.into_iter().map(|n| (n, Mat4::IDENTITY)).collect();
    let mut visited = 0usize;
    while let Some((node, parent)) = stack.pop() {
        visited += 1;
        if visited > 100_000 {
            return Err(ParseFailure::new("node hierarchy is too deep or cyclic"));
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if let Some(m) = node.mesh() {
            let names: Vec<String> = m
                .extras()
                .as_ref()
                .and_then(|raw| serde_json::from_str::<serde_json::Value>(raw.get()).ok())
                .and_then(|v| serde_json::from_value(v.get("part_names")?.clone()).ok())
                .unwrap_or_default();
            if mesh.part_names.is_empty() {
                mesh.part_names = names;
            }
            for primitive in m.primitives() {
                mesh.append(&read_primitive(&primitive, &buffers, world)?);
            }
        }
        stack.extend(node.children().map(|c| (c, world)));
    }
    Ok(mesh)
}

/// Checks that an accessor's elements lie inside its buffer view and buffer, so reading it can
/// neither fail silently nor overflow.
fn check_accessor(accessor: &gltf::Accessor, buffers: &[Vec<u8>]) -> Result<(), ParseFailure> {
    let bad = |why: String| ParseFailure::new(format!("accessor {}: {why}", accessor.index()));
    if accessor.sparse().is_some() {
        return Err(bad("sparse accessors are not supported".into()));
    }
    let view = accessor
        .view()
        .ok_or_else(|| bad("has no buffer view".into()))?;
    let size = accessor.size();
    let stride = view.stride().unwrap_or(size);
    let count = accessor.count();
    if count == 0 {
        return Err(bad("has no elements".into()));
    }
    let needed = (count - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(size))
        .and_then(|x| x.checked_add(accessor.offset()))
        .ok_or_else(|| bad(format!("count {count} overflows")))?;
    if needed > view.length() {
        return Err(bad(format!(
            "{count} elements need {needed} bytes but its view has {}",
            view.length()
        )));
    }
    let buffer_len = buffers.get(view.buffer().index()).map_or(0, Vec::len);
    if view
        .offset()
        .checked_add(view.length())
        .is_none_or(|end| end > buffer_len)
    {
        return Err(bad(format!(
            "view {} runs past the end of its {buffer_len}-byte buffer",
            view.index()
        )));
    }
    Ok(())
}

fn read_primitive(
    primitive: &gltf::Primitive,
    buffers: &[Vec<u8>],
    world: Mat4,
) -> Result<TriMesh, ParseFailure> {
    if primitive.mode() != Mode::Triangles {
        return Ok(TriMesh::default());
    }
    for (_, accessor) in primitive.attributes() {
        check_accessor(&accessor, buffers)?;
    }
    if let Some(indices) = primitive.indices() {
        check_accessor(&indices, buffers)?;
    }
    let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| ParseFailure::new("primitive has no readable POSITION"))?
        .map(|p| world.transform_point3(Vec3::from(p)).to_array())
        .collect();
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..positions.len() as u32).collect(),
    };
    if !indices.len().is_multiple_of(3) {
        return Err(ParseFailure::new(format!(
            "{} triangle indices is not a multiple of 3",
            indices.len()
        )));
    }
    let faces: Vec<[u32; 3]> = indices
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let colors = reader
        .read_colors(0)
        .map(|c| c.into_rgb_f32().collect::<Vec<_>>())
        .filter(|c| c.len() == positions.len());
    let vertex_parts: Option<Vec<u16>> = primitive
        .get(&Semantic::Extras("PART".into()))
        .filter(|a| {
            a.data_type() == gltf::accessor::DataType::F32
                && a.dimensions() == gltf::accessor::Dimensions::Scalar
        })
        .and_then(|a| {
            gltf::accessor::Iter::<f32>::new(a, |b: gltf::Buffer| {
                buffers.get(b.index()).map(Vec::as_slice)
            })
        })
        .map(|it| {
            it.map(|l| l.clamp(0.0, f32::from(u16::MAX)) as u16)
                .collect()
        })
        .filter(|p: &Vec<u16>| p.len() == positions.len());
    let face_parts = vertex_parts.map(|vp| {
        faces
            .iter()
            .map(|f| vp.get(f[0] as usize).copied().unwrap_or(0))
            .collect()
    });
    Ok(TriMesh {
        positions,
        faces,
        colors,
        face_parts,
        part_names: Vec::new(),
    })
}

/// Area-weighted vertex normals, unit length (faces without area contribute nothing; a vertex
/// without any gets +z so the file stays valid).
fn vertex_normals(mesh: &TriMesh) -> Vec<[f32; 3]> {
    let mut n = vec![Vec3::ZERO; mesh.positions.len()];
    for (f, face) in mesh.faces.iter().enumerate() {
        let c = mesh.face_cross(f);
        for &v in face {
            n[v as usize] += c;
        }
    }
    n.into_iter()
        .map(|v| v.try_normalize().unwrap_or(Vec3::Z).to_array())
        .collect()
}

pub(super) fn write(mesh: &TriMesh) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut attributes = serde_json::Map::new();
    let mut push_view = |bin: &mut Vec<u8>, data: &[u8], target: u32| {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        views.push(json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": data.len(), "target": target}));
        bin.extend_from_slice(data);
        views.len() - 1
    };
    let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let view = push_view(&mut bin, bytemuck::cast_slice(&mesh.positions), 34962);
    accessors.push(json!({"bufferView": view, "componentType": 5126, "count": mesh.positions.len(), "type": "VEC3", "min": lo, "max": hi}));
    attributes.insert("POSITION".into(), json!(accessors.len() - 1));
    let normals = vertex_normals(mesh);
    let view = push_view(&mut bin, bytemuck::cast_slice(&normals), 34962);
    accessors.push(
        json!({"bufferView": view, "componentType": 5126, "count": normals.len(), "type": "VEC3"}),
    );
    attributes.insert("NORMAL".into(), json!(accessors.len() - 1));
    if let Some(colors) = &mesh.colors {
        let clamped: Vec<[f32; 3]> = colors
            .iter()
            .map(|c| c.map(|x| x.clamp(0.0, 1.0)))
            .collect();
        let view = push_view(&mut bin, bytemuck::cast_slice(&clamped), 34962);
        accessors.push(json!({"bufferView": view, "componentType": 5126, "count": clamped.len(), "type": "VEC3"}));
        attributes.insert("COLOR_0".into(), json!(accessors.len() - 1));
    }
    if let Some(labels) = &mesh.face_parts {
        // Float labels: vertex attributes must be 4-byte aligned, and small integers are exact.
        let mut vertex_parts = vec![0f32; mesh.positions.len()];
        for (f, &l) in mesh.faces.iter().zip(labels).rev() {
            for &v in f {
                vertex_parts[v as usize] = f32::from(l);
            }
        }
        let view = push_view(&mut bin, bytemuck::cast_slice(&vertex_parts), 34962);
        accessors.push(json!({"bufferView": view, "componentType": 5126, "count": vertex_parts.len(), "type": "SCALAR"}));
        attributes.insert("_PART".into(), json!(accessors.len() - 1));
    }
    let view = push_view(&mut bin, bytemuck::cast_slice(&mesh.faces), 34963);
    accessors.push(json!({"bufferView": view, "componentType": 5125, "count": 3 * mesh.faces.len(), "type": "SCALAR"}));
    let indices = accessors.len() - 1;
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut gltf_mesh =
        json!({"primitives": [{"attributes": attributes, "indices": indices, "mode": 4}]});
    if !mesh.part_names.is_empty() {
        gltf_mesh["extras"] = json!({"part_names": mesh.part_names});
    }
    let doc = json!({
        "asset": {"version": "2.0", "generator": concat!("spaghetti ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [gltf_mesh],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": views,
        "accessors": accessors,
    });
    let mut json_bytes = serde_json::to_vec(&doc).expect("JSON values serialise");
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
