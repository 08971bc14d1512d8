//! Reading and writing mesh files: OBJ (tobj), glTF/GLB (gltf), PLY (ply-rs-bw) and OFF.
//!
//! Every reader returns a validated [`TriMesh`] or a [`MeshIoError`] naming the file, the line
//! where one is known, and the problem; no input makes a reader panic or allocate more than the
//! file could describe. Writers write to a temporary name in the target folder and rename, so a
//! half-written file is never visible under its final name.

mod glb;
mod obj;
mod off;
mod ply;

use crate::geometry::{MeshError, TriMesh};
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Mesh file formats we read; all but OFF are also written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront OBJ (groups carry part labels, `v x y z r g b` carries colours).
    Obj,
    /// Stanford PLY, ASCII or binary (a face property `part` carries part labels).
    Ply,
    /// Object File Format (read only).
    Off,
    /// Binary glTF 2.0.
    Glb,
    /// JSON glTF 2.0 with external buffers (read only).
    Gltf,
}

impl MeshFormat {
    /// The format named by a path's extension.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "obj" => Self::Obj,
            "ply" => Self::Ply,
            "off" => Self::Off,
            "glb" => Self::Glb,
            "gltf" => Self::Gltf,
            _ => return None,
        })
    }
}

/// What went wrong with a mesh file.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoProblem {
    /// The file could not be read or written.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The extension names no format we handle.
    #[error("unsupported mesh format (expected .obj, .ply, .off, .glb or .gltf)")]
    UnsupportedFormat,
    /// The bytes do not follow the format.
    #[error("{0}")]
    Malformed(String),
    /// The file parses but the mesh is unusable.
    #[error(transparent)]
    Invalid(#[from] MeshError),
}

/// A mesh file problem with the file and, where known, the line.
#[derive(Debug, thiserror::Error)]
pub struct MeshIoError {
    /// The file.
    pub path: PathBuf,
    /// 1-based line, for text formats when known.
    pub line: Option<usize>,
    /// The problem (already part of this error's message, so not reported as its source).
    pub problem: MeshIoProblem,
}

impl fmt::Display for MeshIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{line}: {}", self.path.display(), self.problem),
            None => write!(f, "{}: {}", self.path.display(), self.problem),
        }
    }
}

/// A problem found while parsing, before the path is attached.
#[derive(Debug)]
pub(crate) struct ParseFailure {
    line: Option<usize>,
    problem: MeshIoProblem,
}

impl ParseFailure {
    fn at(line: usize, message: impl Into<String>) -> Self {
        Self {
            line: Some(line),
            problem: MeshIoProblem::Malformed(message.into()),
        }
    }

    fn new(message: impl Into<String>) -> Self {
        Self {
            line: None,
            problem: MeshIoProblem::Malformed(message.into()),
        }
    }
}

impl From<std::io::Error> for ParseFailure {
    fn from(e: std::io::Error) -> Self {
        Self {
            line: None,
            problem: MeshIoProblem::Io(e),
        }
    }
}

/// Largest file any reader opens (a mesh, a part set, a glTF buffer).
pub const MAX_FILE_BYTES: u64 = 2 << 30;

/// Reads a whole file that is a regular file (after links) of at most [`MAX_FILE_BYTES`].
/// FIFOs, devices and sockets are refused before they are opened: a read from one can block
/// for ever or never end.
pub fn read_regular_file(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "not a regular file (it is {})",
                file_kind(&meta.file_type())
            ),
        ));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} bytes, above the {MAX_FILE_BYTES} a file may have",
                meta.len()
            ),
        ));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    std::fs::File::open(path)?
        .take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            "the file grew while it was read",
        ));
    }
    Ok(bytes)
}

fn file_kind(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a folder"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else {
        "not a file"
    }
}

/// Reads and validates a mesh, choosing the format by extension.
pub fn read_mesh(path: &Path) -> Result<TriMesh, MeshIoError> {
    let fail = |line, problem| MeshIoError {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let format =
        MeshFormat::from_path(path).ok_or_else(|| fail(None, MeshIoProblem::UnsupportedFormat))?;
    let bytes = read_regular_file(path).map_err(|e| fail(None, e.into()))?;
    read_mesh_bytes(&bytes, format, path)
}

/// Reads and validates a mesh from bytes; `path` names it in errors and locates external glTF
/// buffers.
pub fn read_mesh_bytes(
    bytes: &[u8],
    format: MeshFormat,
    path: &Path,
) -> Result<TriMesh, MeshIoError> {
    let parsed = match format {
        MeshFormat::Obj => obj::read(bytes),
        MeshFormat::Ply => ply::read(bytes),
        MeshFormat::Off => off::read(bytes),
        MeshFormat::Glb => {
            glb::check_glb_header(bytes).and_then(|()| glb::read(bytes, path.parent()))
        }
        MeshFormat::Gltf => glb::read(bytes, path.parent()),
    };
    let mesh = parsed.map_err(|f| MeshIoError {
        path: path.to_path_buf(),
        line: f.line,
        problem: f.problem,
    })?;
    mesh.validate().map_err(|e| MeshIoError {
        path: path.to_path_buf(),
        line: None,
        problem: e.into(),
    })?;
    Ok(mesh)
}

/// Writes a mesh in the format named by the extension (OBJ, PLY or GLB), atomically. The mesh
/// is validated first, so no writer ever sees dangling indices.
pub fn write_mesh(path: &Path, mesh: &TriMesh) -> Result<(), MeshIoError> {
    let fail = |problem| MeshIoError {
        path: path.to_path_buf(),
        line: None,
        problem,
    };
    let format = MeshFormat::from_path(path).ok_or(MeshIoProblem::UnsupportedFormat);
    let bytes = format.and_then(|f| encode_mesh(f, mesh)).map_err(fail)?;
    write_atomically(path, &bytes).map_err(|e| fail(e.into()))
}

/// The bytes of a mesh file in `format` (OBJ, PLY or GLB; OFF and glTF are read only).
pub fn encode_mesh(format: MeshFormat, mesh: &TriMesh) -> Result<Vec<u8>, MeshIoProblem> {
    match format {
        MeshFormat::Obj => Ok(obj::write(mesh)),
        MeshFormat::Ply => Ok(ply::write(mesh)),
        MeshFormat::Glb => Ok(glb::write(mesh)),
        MeshFormat::Off | MeshFormat::Gltf => Err(MeshIoProblem::UnsupportedFormat),
    }
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it into place.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other("path has no file name"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
