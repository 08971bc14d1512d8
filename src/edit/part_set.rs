//! [`PartSet`]: the editable form of a shape, and its file format (`.spgp`).
//!
//! Layout (little-endian): the 8-byte magic `SPGPART1`, a `u32` header length, a JSON
//! [`PartSetHeader`], then per part its surface code (`f32 x dim_h`) followed by its Gaussian in
//! the canonical order `[mu(3), P row-major(9), phi(1), lambda(3)]` (`f32 x 16`).

use crate::data::samples::{ShapeSamples, majority_labels};
use crate::geometry::Gaussian;
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 8] = b"SPGPART1";
const MAX_HEADER: usize = 16 << 20;
/// How far (in the unit frame, and relative to a covariance's largest entry) a mirrored
/// Gaussian may lie from its twin: rounding of mirror-aware edits, not a moved part.
const MIRROR_TOLERANCE: f32 = 1e-4;

/// Where a part came from: a shape and the part's index in it.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PartOrigin {
    /// Source shape (a training shape, an inverted mesh, a generated seed, a stored name).
    pub shape: String,
    /// The part's index in its source shape.
    pub index: usize,
    /// The ground-truth part name (e.g. `leg`) where the source had labels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
}

/// One part: an intrinsic surface code `s_j` and an extrinsic Gaussian.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// Surface code (`dim_h` floats).
    pub code: Vec<f32>,
    /// Where the part is.
    pub gaussian: Gaussian,
    /// Where the part came from.
    pub origin: PartOrigin,
    /// Whether an edit changed or brought in this part (for highlighting).
    pub edited: bool,
}

/// A shape as parts of one model, ready to decode, edit and store.
#[derive(Clone, Debug, PartialEq)]
pub struct PartSet {
    /// Identifier (content hash) of the model whose codes these are.
    pub model: String,
    /// Width of every surface code.
    pub dim_h: usize,
    /// The parts, in decoding order.
    pub parts: Vec<Part>,
}

/// The JSON header of a `.spgp` file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartSetHeader {
    /// Format version (1).
    pub version: u32,
    /// Model identifier.
    pub model: String,
    /// Width of every surface code.
    pub dim_h: usize,
    /// Per part: origin and edit flag, in file order.
    pub parts: Vec<PartHeader>,
}

/// Per-part fields of [`PartSetHeader`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartHeader {
    /// Where the part came from.
    pub origin: PartOrigin,
    /// Whether an edit touched it.
    pub edited: bool,
}

/// Why a part-set file cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {problem}")]
pub struct PartSetFileError {
    /// The file.
    pub path: String,
    /// What is wrong.
    pub problem: String,
}

impl PartSet {
    /// Number of parts.
    pub fn len(&self) -> usize {
        self.parts.len()
    }

    /// True without parts.
    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Surface codes, row-major `[parts, dim_h]`.
    pub fn codes(&self) -> Vec<f32> {
        self.parts
            .iter()
            .flat_map(|p| p.code.iter().copied())
            .collect()
    }

    /// Gaussians in canonical order, row-major `[parts, 16]`.
    pub fn canonical_gaussians(&self) -> Vec<f32> {
        self.parts
            .iter()
            .flat_map(|p| p.gaussian.to_canonical())
            .collect()
    }

    /// The mirror twin of every part under `x -> -x`, when the parts come in mirror pairs as a
    /// symmetric model makes them (each part's Gaussian, mirrored, is another's, or its own
    /// for a part on the plane): the shape may then be decoded as exactly symmetric. `None`
    /// once an edit broke a pair.
    pub fn mirror_twins(&self) -> Option<Vec<u16>> {
        let close = |a: &Gaussian, b: &Gaussian| {
            let (sa, sb) = (a.covariance(), b.covariance());
            let scale = sa.iter().flatten().fold(0f32, |m, x| m.max(x.abs()));
            (0..3).all(|i| (a.mu[i] - b.mu[i]).abs() <= MIRROR_TOLERANCE)
                && (a.phi - b.phi).abs() <= MIRROR_TOLERANCE
                && (0..9).all(|e| {
                    (sa[e / 3][e % 3] - sb[e / 3][e % 3]).abs() <= MIRROR_TOLERANCE * scale
                })
        };
        let mut twins = vec![u16::MAX; self.len()];
        for (i, p) in self.parts.iter().enumerate() {
            if twins[i] != u16::MAX {
                continue;
            }
            let image = p.gaussian.mirrored_x();
            let j = (i..self.len())
                .find(|&j| twins[j] == u16::MAX && close(&image, &self.parts[j].gaussian))?;
            twins[i] = j as u16;
            twins[j] = i as u16;
        }
        Some(twins)
    }

    /// Marks every part as not edited.
    pub fn clear_edited(&mut self) {
        for p in &mut self.parts {
            p.edited = false;
        }
    }

    /// Serialises to the `.spgp` layout.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = PartSetHeader {
            version: 1,
            model: self.model.clone(),
            dim_h: self.dim_h,
            parts: self
                .parts
                .iter()
                .map(|p| PartHeader {
                    origin: p.origin.clone(),
                    edited: p.edited,
                })
                .collect(),
        };
        let json = serde_json::to_vec(&header).expect("a part-set header serialises");
        let mut out = Vec::with_capacity(12 + json.len() + self.len() * 4 * (self.dim_h + 16));
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        for p in &self.parts {
            for x in p.code.iter().chain(&p.gaussian.to_canonical()) {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    /// Parses the `.spgp` layout; `path` names the source in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, PartSetFileError> {
        let fail = |problem: String| PartSetFileError {
            path: path.display().to_string(),
            problem,
        };
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(fail("not a part-set file (magic SPGPART1 missing)".into()));
        }
        let len = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes")) as usize;
        if len > MAX_HEADER || 12 + len > bytes.len() {
            return Err(fail(format!("header length {len} exceeds the file")));
        }
        let header: PartSetHeader = serde_json::from_slice(&bytes[12..12 + len])
            .map_err(|e| fail(format!("header: {e}")))?;
        if header.version != 1 {
            return Err(fail(format!("unsupported version {}", header.version)));
        }
        let per_part = header.dim_h + 16;
        let body = &bytes[12 + len..];
        let expected = header.parts.len() * per_part * 4;
        if body.len() != expected {
            return Err(fail(format!(
                "{} parts of {} floats need {expected} bytes after the header, found {}",
                header.parts.len(),
                per_part,
                body.len()
            )));
        }
        let floats: Vec<f32> = body
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        if let Some(i) = floats.iter().position(|x| !x.is_finite()) {
            return Err(fail(format!("value {i} of the part data is not finite")));
        }
        let parts = header
            .parts
            .into_iter()
            .zip(floats.chunks_exact(per_part))
            .map(|(h, f)| {
                let g: [f32; 16] = f[header.dim_h..].try_into().expect("16 floats");
                Part {
                    code: f[..header.dim_h].to_vec(),
                    gaussian: Gaussian::from_canonical(&g),
                    origin: h.origin,
                    edited: h.edited,
                }
            })
            .collect();
        Ok(Self {
            model: header.model,
            dim_h: header.dim_h,
            parts,
        })
    }

    /// Gives each part the ground-truth name most of the labelled interior points it explains
    /// carry (a point is explained by the part whose weighted Gaussian density is highest there);
    /// parts that explain no labelled point keep no label. Mirror twins ([`Self::mirror_twins`])
    /// pool their points and get one name, so selecting parts by name keeps a symmetric set
    /// symmetric. Does nothing for unlabelled samples.
    pub fn assign_labels(&mut self, samples: &ShapeSamples) {
        let names = &samples.header.part_names;
        if names.is_empty() || self.is_empty() {
            return;
        }
        let owned = samples
            .interior
            .iter()
            .zip(&samples.interior_parts)
            .filter(|&(_, &label)| usize::from(label) < names.len())
            .map(|(x, &label)| {
                let score = |p: &Part| p.gaussian.log_density(*x) + p.gaussian.phi;
                let best = (0..self.len())
                    .max_by(|&a, &b| score(&self.parts[a]).total_cmp(&score(&self.parts[b])))
                    .expect("a non-empty part set");
                (best, label)
            });
        let twins: Option<Vec<usize>> = self
            .mirror_twins()
            .map(|t| t.into_iter().map(usize::from).collect());
        let labels = majority_labels(owned, self.len(), names.len(), twins.as_deref());
        for (part, label) in self.parts.iter_mut().zip(labels) {
            part.origin.label = label.map(|l| names[usize::from(l)].clone());
        }
    }

    /// Reads a `.spgp` file.
    pub fn read(path: &Path) -> Result<Self, PartSetFileError> {
        let bytes = crate::mesh_io::read_regular_file(path).map_err(|e| PartSetFileError {
            path: path.display().to_string(),
            problem: e.to_string(),
        })?;
        Self::from_bytes(&bytes, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PartSet {
        let parts = (0..3)
            .map(|i| Part {
                code: vec![i as f32, 0.5, -1.0, 2.0],
                gaussian: Gaussian::from_raw(&[
                    1.0, 0.1, 0.0, 0.0, 1.0, 0.2, 0.3, 0.0, 1.0, 0.2, 0.3, 0.4, 0.1, i as f32, 0.0,
                    0.3,
                ]),
                origin: PartOrigin {
                    shape: format!("chair_{i}"),
                    index: 2 * i,
                    label: None,
                },
                edited: i == 1,
            })
            .collect();
        PartSet {
            model: "abc".into(),
            dim_h: 4,
            parts,
        }
    }

    #[test]
    fn mirror_pairs_are_found_until_an_edit_breaks_one() {
        let mut set = sample();
        let images: Vec<Part> = set
            .parts
            .iter()
            .map(|p| Part {
                gaussian: p.gaussian.mirrored_x(),
                ..p.clone()
            })
            .collect();
        set.parts.extend(images);
        assert_eq!(set.mirror_twins(), Some(vec![3, 4, 5, 0, 1, 2]));
        set.parts[4].gaussian.mu[1] += 0.01;
        assert_eq!(set.mirror_twins(), None);
        assert_eq!(sample().mirror_twins(), None);
    }

    #[test]
    fn mirror_twins_pool_their_points_for_one_label() {
        let part = |x: f32| Part {
            code: vec![0.0; 2],
            gaussian: Gaussian {
                mu: [x, 0.0, 0.0],
                axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                phi: 0.0,
                lambda: [0.01; 3],
            },
            origin: PartOrigin {
                shape: "table".into(),
                index: 0,
                label: None,
            },
            edited: false,
        };
        let mut set = PartSet {
            model: "m".into(),
            dim_h: 2,
            parts: vec![part(-0.3), part(0.3), part(0.0)],
        };
        // The left leg's points say "legs"; the right one's lean to "top" at a seam; the
        // middle part is its own twin and says "top".
        let (legs, top) = (0u8, 1u8);
        let points = [
            ([-0.3, 0.0, 0.0], legs),
            ([-0.31, 0.0, 0.0], legs),
            ([-0.29, 0.0, 0.0], legs),
            ([0.3, 0.0, 0.0], legs),
            ([0.31, 0.0, 0.0], top),
            ([0.29, 0.0, 0.0], top),
            ([0.0, 0.0, 0.0], top),
        ];
        let samples = ShapeSamples {
            header: crate::data::samples::SampleHeader {
                version: 1,
                source: "table.ply".into(),
                normalization: crate::geometry::Normalization {
                    center: [0.0; 3],
                    scale: 1.0,
                },
                orientation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                repairs: None,
                interior: points.len(),
                uniform: 0,
                near: Vec::new(),
                sigmas: Vec::new(),
                part_names: vec!["legs".into(), "top".into()],
                seed: 0,
                faces: 0,
                watertight: true,
                inside_fraction: 0.0,
                exact_agreement: None,
                seconds: 0.0,
            },
            interior: points.iter().map(|p| p.0).collect(),
            interior_parts: points.iter().map(|p| p.1).collect(),
            points: Vec::new(),
            labels: Vec::new(),
        };
        let label = |set: &PartSet, i: usize| set.parts[i].origin.label.clone();
        set.assign_labels(&samples);
        assert_eq!(label(&set, 0).as_deref(), Some("legs"));
        assert_eq!(label(&set, 1).as_deref(), Some("legs"));
        assert_eq!(label(&set, 2).as_deref(), Some("top"));
        // Once the pair is broken, each part keeps its own majority.
        set.parts[1].gaussian.mu[1] += 0.01;
        set.assign_labels(&samples);
        assert_eq!(label(&set, 1).as_deref(), Some("top"));
    }

    #[test]
    fn round_trips_through_bytes() {
        let set = sample();
        let back = PartSet::from_bytes(&set.to_bytes(), Path::new("x.spgp")).unwrap();
        assert_eq!(back, set);
    }

    #[test]
    fn truncated_or_foreign_files_are_refused_with_the_path() {
        let bytes = sample().to_bytes();
        for bad in [
            &bytes[..bytes.len() - 3],
            &bytes[..10],
            b"SPGSAMP1aaaaaaaa".as_slice(),
        ] {
            let err = PartSet::from_bytes(bad, Path::new("in/x.spgp")).unwrap_err();
            assert!(err.to_string().starts_with("in/x.spgp: "), "{err}");
        }
    }
}
