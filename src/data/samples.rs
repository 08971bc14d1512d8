//! The per-shape training-sample file (`.spgs`), documented in `docs/samples.md`.
//!
//! Layout (all little-endian): the 8-byte magic `SPGSAMP1`, a `u32` header length, a JSON
//! [`SampleHeader`], zero padding to a multiple of 4, then four arrays: interior points
//! (`f32 x 3 x interior`), interior part labels (`u8 x interior`, 255 = unknown), occupancy
//! points (`f32 x 3 x occupancy`), occupancy labels (`u8 x occupancy`, 1 = inside). The
//! occupancy points are the uniform cube points, then the surface points perturbed with the
//! first sigma, then those with the second. Each array is padded to a multiple of 4 bytes.

use crate::geometry::{Normalization, Repairs};
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 8] = b"SPGSAMP1";
/// Interior part label meaning "unknown".
pub const UNKNOWN_PART: u8 = 255;
/// Largest header we accept (a real one is well under a kilobyte).
const MAX_HEADER: usize = 1 << 20;

/// The JSON header of a sample file: provenance, counts and the preparation report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleHeader {
    /// Format version (1).
    pub version: u32,
    /// Source mesh file name.
    pub source: String,
    /// The similarity that maps source coordinates, turned by `orientation`, to sample
    /// coordinates.
    pub normalization: Normalization,
    /// Rows of the rotation applied to the source coordinates before the normalisation (up
    /// axis to y, front to +z); the identity for files already in our frame.
    #[serde(default = "identity")]
    pub orientation: [[f32; 3]; 3],
    /// What was repaired to make the mesh solid; `None` when it was closed and outward.
    #[serde(default)]
    pub repairs: Option<Repairs>,
    /// Number of interior points.
    pub interior: usize,
    /// Number of uniform cube points (first in the occupancy arrays).
    pub uniform: usize,
    /// Number of near-surface points per sigma, in the order of `sigmas`.
    pub near: Vec<usize>,
    /// Standard deviations of the near-surface perturbations.
    pub sigmas: Vec<f32>,
    /// Part names for the interior labels (empty when unknown).
    pub part_names: Vec<String>,
    /// Seed the samples were drawn with.
    pub seed: u64,
    /// Faces of the source mesh.
    pub faces: usize,
    /// Whether the source mesh was closed and edge-manifold.
    pub watertight: bool,
    /// Fraction of uniform cube points labelled inside.
    pub inside_fraction: f64,
    /// Agreement of winding-number labels with exact occupancy, where the source has
    /// primitives.
    pub exact_agreement: Option<f64>,
    /// Seconds spent preparing.
    pub seconds: f64,
}

fn identity() -> [[f32; 3]; 3] {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

impl SampleHeader {
    /// Number of occupancy points (uniform plus near-surface).
    pub fn points_total(&self) -> usize {
        self.uniform + self.near.iter().sum::<usize>()
    }
}

/// The label most of the labelled points each of `parts` parts explains carry, from
/// `(owner part, label)` pairs (labels at or past `names` are skipped); with `twins` (each
/// part's mirror twin) a part and its twin pool their points, so a symmetric set gets one
/// label per pair. Ties go to the later label. `None` for a part that explains no labelled
/// point.
pub fn majority_labels(
    owned: impl IntoIterator<Item = (usize, u8)>,
    parts: usize,
    names: usize,
    twins: Option<&[usize]>,
) -> Vec<Option<u8>> {
    let mut votes = vec![vec![0usize; names]; parts];
    for (part, label) in owned {
        if usize::from(label) < names {
            votes[part][usize::from(label)] += 1;
        }
    }
    (0..parts)
        .map(|j| {
            let count = |l: usize| votes[j][l] + twins.map_or(0, |t| votes[t[j]][l]);
            let top = (0..names).max_by_key(|&l| count(l))?;
            (count(top) > 0).then_some(top as u8)
        })
        .collect()
}

/// All samples of one shape.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeSamples {
    /// Header.
    pub header: SampleHeader,
    /// Interior points (for the GMM loss).
    pub interior: Vec<[f32; 3]>,
    /// Part label per interior point, or [`UNKNOWN_PART`].
    pub interior_parts: Vec<u8>,
    /// Occupancy query points.
    pub points: Vec<[f32; 3]>,
    /// Inside (1) or outside (0) per query point.
    pub labels: Vec<u8>,
}

/// A sample file that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {problem}")]
pub struct SampleFileError {
    /// The file.
    pub path: String,
    /// What is wrong.
    pub problem: String,
}

fn pad4(out: &mut Vec<u8>) {
    while !out.len().is_multiple_of(4) {
        out.push(0);
    }
}

impl ShapeSamples {
    /// Encodes the samples.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).expect("headers serialise");
        let mut out =
            Vec::with_capacity(16 + header.len() + 13 * (self.interior.len() + self.points.len()));
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        pad4(&mut out);
        out.extend_from_slice(bytemuck::cast_slice(&self.interior));
        out.extend_from_slice(&self.interior_parts);
        pad4(&mut out);
        out.extend_from_slice(bytemuck::cast_slice(&self.points));
        out.extend_from_slice(&self.labels);
        pad4(&mut out);
        out
    }

    /// Decodes samples, checking every length against the header.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, SampleFileError> {
        let fail = |problem: String| SampleFileError {
            path: path.display().to_string(),
            problem,
        };
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(fail("not a spaghetti sample file (bad magic)".into()));
        }
        let header_len = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes")) as usize;
        if header_len > MAX_HEADER || 12 + header_len > bytes.len() {
            return Err(fail(format!("header length {header_len} exceeds the file")));
        }
        let header: SampleHeader = serde_json::from_slice(&bytes[12..12 + header_len])
            .map_err(|e| fail(format!("bad header: {e}")))?;
        if header.version != 1 {
            return Err(fail(format!("unsupported version {}", header.version)));
        }
        let occupancy = header.points_total();
        let mut at = (12 + header_len).next_multiple_of(4);
        let mut take = |len: usize| -> Result<&[u8], SampleFileError> {
            let end = at
                .checked_add(len)
                .filter(|&e| e <= bytes.len())
                .ok_or_else(|| fail("file is truncated".into()))?;
            let s = &bytes[at..end];
            at = end;
            Ok(s)
        };
        let points3 = |raw: &[u8]| -> Vec<[f32; 3]> {
            raw.chunks_exact(12)
                .map(|c| {
                    [0, 4, 8].map(|o| f32::from_le_bytes(c[o..o + 4].try_into().expect("4 bytes")))
                })
                .collect()
        };
        let interior = points3(take(header.interior * 12)?);
        let interior_parts = take(header.interior)?.to_vec();
        take(header.interior.next_multiple_of(4) - header.interior)?;
        let points = points3(take(occupancy * 12)?);
        let labels = take(occupancy)?.to_vec();
        Ok(Self {
            header,
            interior,
            interior_parts,
            points,
            labels,
        })
    }

    /// Reads a sample file.
    pub fn read(path: &Path) -> Result<Self, SampleFileError> {
        let bytes = crate::mesh_io::read_regular_file(path).map_err(|e| SampleFileError {
            path: path.display().to_string(),
            problem: e.to_string(),
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Reads only the header (for reports and resumption).
    pub fn read_header(path: &Path) -> Result<SampleHeader, SampleFileError> {
        Self::read(path).map(|s| s.header)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let s = ShapeSamples {
            header: SampleHeader {
                version: 1,
                source: "a.ply".into(),
                normalization: Normalization {
                    center: [0.0; 3],
                    scale: 1.0,
                },
                orientation: identity(),
                repairs: Some(Repairs {
                    welded: 3,
                    ..Repairs::default()
                }),
                interior: 2,
                uniform: 1,
                near: vec![1, 1],
                sigmas: vec![0.01, 0.02],
                part_names: vec!["seat".into()],
                seed: 1,
                faces: 12,
                watertight: true,
                inside_fraction: 0.5,
                exact_agreement: Some(1.0),
                seconds: 0.1,
            },
            interior: vec![[0.1, 0.2, 0.3], [0.0, -0.1, 0.0]],
            interior_parts: vec![0, UNKNOWN_PART],
            points: vec![[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [-0.2, 0.0, 0.1]],
            labels: vec![0, 1, 0],
        };
        let bytes = s.to_bytes();
        assert_eq!(bytes.len() % 4, 0);
        assert_eq!(ShapeSamples::from_bytes(&bytes, Path::new("x")).unwrap(), s);
        let err =
            ShapeSamples::from_bytes(&bytes[..bytes.len() - 8], Path::new("x.spgs")).unwrap_err();
        assert!(err.to_string().contains("x.spgs") && err.to_string().contains("truncated"));
        assert!(
            ShapeSamples::from_bytes(b"NOTMAGIC....", Path::new("x"))
                .unwrap_err()
                .to_string()
                .contains("magic")
        );
    }
}
