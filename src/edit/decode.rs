//! Decoding with a [`ShapeModel`]: a part set (or an attention blend of several) prepared once
//! into a [`PreparedShape`], then occupancy logits, dominant parts and labelled meshes at any
//! points, in blocks of the decoder's rows. On the CPU the decoder's own kernels do the work;
//! on a device they do not run on (a GPU), burn's tensors there.

use super::error::EditError;
use super::part_set::PartSet;
use super::shape_model::{ShapeModel, to_vec};
use crate::geometry::{
    ExtractionStats, RefineOptions, TriMesh, extract_labelled_coarse_to_fine, part_color,
};
use crate::model::layers::OccupancyDecoder;
use crate::model::{BLOCK_ROWS, BlendSource, FoldedShape};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

/// Points per request chunk in the model worker's shared batches: a multiple of
/// [`BLOCK_ROWS`], so a worker's answers equal direct calls bit for bit.
pub(crate) const CHUNK: usize = 16 * BLOCK_ROWS;

/// A part set (or an attention blend of several) ready to decode: keys and values of every
/// occupancy layer computed once.
pub struct PreparedShape {
    decoding: Decoding,
    parts: usize,
    edited: Vec<bool>,
    names: Vec<String>,
    mirror: Option<Vec<u16>>,
}

impl PreparedShape {
    /// Number of parts (labels are indices below this).
    pub fn parts(&self) -> usize {
        self.parts
    }

    /// Each part's mirror twin (in the first set, whose parts the labels name) when every
    /// set decoded comes in mirror pairs ([`PartSet::mirror_twins`]): its meshes are
    /// extracted from the half `x <= 0` and mirrored, exactly symmetric.
    pub fn mirror_twins(&self) -> Option<&[u16]> {
        self.mirror.as_deref()
    }
}

/// A prepared shape's keys and values, where they are decoded.
enum Decoding {
    /// Folded for the decoder's CPU kernels.
    Folded(FoldedShape),
    /// Tensors on the model's decoding device, with the decoder there.
    Tensors {
        sources: Vec<BlendSource>,
        decoder: OccupancyDecoder,
    },
}

/// How exported meshes are coloured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Coloring {
    /// One colour per part.
    #[default]
    Parts,
    /// Part colours for edited parts, grey for the rest.
    HighlightEdited,
    /// No colours (labels are still stored per face).
    None,
}

impl ShapeModel {
    fn check(&self, set: &PartSet) -> Result<(), EditError> {
        if set.model != self.id {
            return Err(EditError::ModelMismatch {
                expected: self.id.clone(),
                found: set.model.clone(),
            });
        }
        if set.is_empty() {
            return Err(EditError::Empty);
        }
        if set.dim_h != self.config.model.dim_h {
            return Err(EditError::CodeWidth {
                expected: self.config.model.dim_h,
                found: set.dim_h,
            });
        }
        Ok(())
    }

    /// Runs the mixing network and computes keys and values for one part set.
    pub fn prepare(&self, set: &PartSet) -> Result<PreparedShape, EditError> {
        self.prepare_blend(&[(set, 1.0)])
    }

    /// Prepares an attention blend (I-Attention): every cross-attention layer attends to each
    /// set with its weight. Sets with weight zero are skipped, so a blend with weights 1 and 0
    /// decodes exactly as the first set alone. Labels refer to the first set's parts.
    pub fn prepare_blend(&self, sets: &[(&PartSet, f64)]) -> Result<PreparedShape, EditError> {
        let counts: Vec<usize> = sets.iter().map(|(s, _)| s.len()).collect();
        if counts.windows(2).any(|w| w[0] != w[1]) {
            return Err(EditError::BlendMismatch(counts));
        }
        let first = sets.first().ok_or(EditError::Empty)?.0;
        let mirror = first.mirror_twins().filter(|_| {
            sets.iter()
                .all(|(s, w)| *w == 0.0 || s.mirror_twins().is_some())
        });
        let network = self.tensor_network.as_ref().unwrap_or(&self.network);
        let device = network.decoder().device();
        let mut contextual = Vec::new();
        for &(set, weight) in sets {
            self.check(set)?;
            if weight == 0.0 {
                continue;
            }
            let m = set.len();
            let codes =
                Tensor::<3>::from_data(TensorData::new(set.codes(), [1, m, set.dim_h]), &device);
            let gaussians =
                crate::model::gaussians::GaussianSet::from_canonical(Tensor::from_data(
                    TensorData::new(set.canonical_gaussians(), [1, m, 16]),
                    &device,
                ));
            contextual.push((network.mix(codes, &gaussians, None), weight));
        }
        if contextual.is_empty() {
            return Err(EditError::Empty);
        }
        let decoding = match &self.tensor_network {
            None => {
                let codes: Vec<(Vec<f32>, f32)> = contextual
                    .into_iter()
                    .map(|(c, w)| (to_vec(c), w as f32))
                    .collect();
                let sources: Vec<(&[f32], f32)> =
                    codes.iter().map(|(c, w)| (c.as_slice(), *w)).collect();
                Decoding::Folded(self.decoder.fold(&sources))
            }
            Some(network) => Decoding::Tensors {
                sources: contextual
                    .into_iter()
                    .map(|(c, weight)| BlendSource {
                        kv: network.decoder().keys_values(c),
                        bias: None,
                        weight,
                    })
                    .collect(),
                decoder: network.decoder().clone(),
            },
        };
        Ok(PreparedShape {
            decoding,
            parts: first.len(),
            edited: sets.iter().fold(vec![false; first.len()], |acc, (s, w)| {
                acc.iter()
                    .zip(&s.parts)
                    .map(|(&a, p)| a || (*w > 0.0 && p.edited))
                    .collect()
            }),
            names: first
                .parts
                .iter()
                .map(|p| format!("{}#{}", p.origin.shape, p.origin.index))
                .collect(),
            mirror,
        })
    }

    /// Occupancy logits (inside where positive) at `points`.
    pub fn occupancy(&self, shape: &PreparedShape, points: &[[f32; 3]]) -> Vec<f32> {
        match &shape.decoding {
            Decoding::Folded(folded) => points
                .par_chunks(BLOCK_ROWS)
                .map(|chunk| self.decoder.forward(folded, chunk))
                .collect::<Vec<_>>()
                .concat(),
            Decoding::Tensors { sources, decoder } => {
                decode_tensors(decoder, sources, points, None).0
            }
        }
    }

    /// For each point, the part that receives the most attention summed over layers and heads.
    pub fn dominant_parts(&self, shape: &PreparedShape, points: &[[f32; 3]]) -> Vec<u16> {
        match &shape.decoding {
            Decoding::Folded(folded) => points
                .par_chunks(BLOCK_ROWS)
                .map(|chunk| dominant(&self.decoder.attention(folded, chunk), shape.parts))
                .collect::<Vec<_>>()
                .concat(),
            Decoding::Tensors { sources, decoder } => {
                decode_tensors(decoder, sources, points, Some(shape.parts)).1
            }
        }
    }

    /// [`ShapeModel::occupancy`] and [`ShapeModel::dominant_parts`] in one pass (the same
    /// values, at about the cost of the logits alone).
    pub fn occupancy_and_parts(
        &self,
        shape: &PreparedShape,
        points: &[[f32; 3]],
    ) -> (Vec<f32>, Vec<u16>) {
        let folded = match &shape.decoding {
            Decoding::Folded(folded) => folded,
            Decoding::Tensors { sources, decoder } => {
                return decode_tensors(decoder, sources, points, Some(shape.parts));
            }
        };
        let blocks: Vec<(Vec<f32>, Vec<u16>)> = points
            .par_chunks(BLOCK_ROWS)
            .map(|chunk| {
                let (logits, attention) = self.decoder.forward_with_attention(folded, chunk);
                (logits, dominant(&attention, shape.parts))
            })
            .collect();
        let (mut logits, mut parts) = (Vec::new(), Vec::new());
        for (l, p) in blocks {
            logits.extend(l);
            parts.extend(p);
        }
        (logits, parts)
    }

    /// Extracts the surface coarse-to-fine and colours it: every vertex takes the dominant
    /// part of the inside end of its grid edge (at most one final cell away; evaluated with
    /// the occupancy, so labelling costs no extra pass), faces the label most of their
    /// vertices carry. A shape in mirror pairs is extracted from one half and mirrored.
    pub fn mesh(
        &self,
        shape: &PreparedShape,
        options: &RefineOptions,
        coloring: Coloring,
    ) -> Result<(TriMesh, ExtractionStats), EditError> {
        let (mesh, labels, stats) =
            extract_labelled_coarse_to_fine(options, shape.mirror_twins(), |p| {
                self.occupancy_and_parts(shape, p)
            })?;
        Ok((shape.label_mesh(mesh, &labels, coloring), stats))
    }
}

impl PreparedShape {
    /// Attaches vertex labels (one dominant part per vertex) to an extracted mesh: face labels
    /// by majority, part names, and colours as `coloring` asks.
    pub fn label_mesh(&self, mut mesh: TriMesh, labels: &[u16], coloring: Coloring) -> TriMesh {
        if mesh.faces.is_empty() {
            return mesh;
        }
        mesh.face_parts = Some(
            mesh.faces
                .iter()
                .map(|f| {
                    let [a, b, c] = f.map(|v| labels[v as usize]);
                    if b == c { b } else { a }
                })
                .collect(),
        );
        mesh.part_names = self.names.clone();
        mesh.colors = match coloring {
            Coloring::None => None,
            Coloring::Parts => Some(labels.iter().map(|&l| part_color(l)).collect()),
            Coloring::HighlightEdited => Some(
                labels
                    .iter()
                    .map(|&l| {
                        if self.edited[l as usize] {
                            part_color(l)
                        } else {
                            [0.72, 0.72, 0.72]
                        }
                    })
                    .collect(),
            ),
        };
        mesh
    }
}

/// Logits at `points` through burn's tensors on the sources' device, in blocks of [`CHUNK`]
/// (the model worker's chunks, so its answers equal direct calls); with `parts`, each point's
/// dominant part too.
fn decode_tensors(
    decoder: &OccupancyDecoder,
    sources: &[BlendSource],
    points: &[[f32; 3]],
    parts: Option<usize>,
) -> (Vec<f32>, Vec<u16>) {
    let device = decoder.device();
    let (mut logits, mut labels) = (Vec::with_capacity(points.len()), Vec::new());
    for block in points.chunks(CHUNK) {
        let n = block.len();
        let points = Tensor::<3>::from_data(
            TensorData::new(block.as_flattened().to_vec(), [1, n, 3]),
            &device,
        );
        let out = decoder.forward_blend(points, sources);
        logits.extend(to_vec(out.logits));
        if let Some(parts) = parts {
            labels.extend(dominant(&to_vec(out.attention), parts));
        }
    }
    (logits, labels)
}

/// The part with the most attention in each row of `attention` (`[points, parts]` row-major).
fn dominant(attention: &[f32], parts: usize) -> Vec<u16> {
    attention
        .chunks_exact(parts)
        .map(|row| {
            (0..parts)
                .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                .expect("at least one part") as u16
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SeededRng;

    /// The tensor path (a GPU's) decodes as the CPU kernels do: logits equal up to rounding,
    /// the same dominant parts almost everywhere and meshes of the same size (within 0.2%),
    /// for one set and for a blend of two, across a chunk boundary.
    #[test]
    fn tensor_decoding_matches_the_cpu_kernels() {
        let kernels = ShapeModel::bundled().expect("the bundled model loads");
        let tensors = ShapeModel::bundled()
            .expect("the bundled model loads")
            .with_tensor_decoding();
        let a = kernels.training_shape(0).expect("training shape 0");
        let b = kernels.training_shape(1).expect("training shape 1");
        let mut rng = SeededRng::new(5);
        let points: Vec<[f32; 3]> = (0..CHUNK + 300)
            .map(|_| [(); 3].map(|_| rng.range(-0.6, 0.6)))
            .collect();
        for sets in [vec![(&a, 1.0)], vec![(&a, 0.5), (&b, 0.5)]] {
            let folded = kernels
                .prepare_blend(&sets)
                .expect("prepares on the kernels");
            let blended = tensors.prepare_blend(&sets).expect("prepares as tensors");
            let (logits, parts) = kernels.occupancy_and_parts(&folded, &points);
            let (tensor_logits, tensor_parts) = tensors.occupancy_and_parts(&blended, &points);
            assert_eq!(tensor_logits, tensors.occupancy(&blended, &points));
            assert_eq!(tensor_parts, tensors.dominant_parts(&blended, &points));
            let worst = logits
                .iter()
                .zip(&tensor_logits)
                .map(|(x, y)| (x - y).abs() / x.abs().max(1.0))
                .fold(0.0, f32::max);
            assert!(worst < 1e-4, "logits differ by up to {worst} (relative)");
            let same = parts
                .iter()
                .zip(&tensor_parts)
                .filter(|(p, q)| p == q)
                .count();
            assert!(
                same as f64 >= 0.999 * points.len() as f64,
                "dominant parts agree at {same} of {} points",
                points.len()
            );
            let options = RefineOptions {
                coarse: 16,
                resolution: 64,
                ..RefineOptions::default()
            };
            let (mesh, _) = kernels
                .mesh(&folded, &options, Coloring::Parts)
                .expect("a mesh on the kernels");
            let (tensor_mesh, _) = tensors
                .mesh(&blended, &options, Coloring::Parts)
                .expect("a mesh from tensors");
            let (v, w) = (mesh.positions.len(), tensor_mesh.positions.len());
            assert!(v > 1000, "a chair's mesh has {v} vertices");
            assert!(
                v.abs_diff(w) * 500 <= v,
                "{v} vertices on the kernels, {w} from tensors"
            );
        }
    }
}
