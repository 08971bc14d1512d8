//! [`ShapeModel`]: a trained model loaded for editing: part sets from training shapes,
//! generation and inversion, and decoding part sets (or attention blends of them) to occupancy,
//! part labels and meshes.

use super::error::EditError;
use super::ops::{Affine, transform};
use super::part_set::{Part, PartOrigin, PartSet};
use crate::checkpoint::{CheckpointError, LatentDistribution, ModelSource, load_model};
use crate::data::samples::ShapeSamples;
use crate::geometry::{
    ExtractionStats, Gaussian, GridSpec, RefineOptions, SeededRng, TriMesh,
    extract_labelled_coarse_to_fine, mixture_log_likelihood, part_color,
};
use crate::model::metrics::iou;
use crate::model::train::TrainConfig;
use crate::model::{
    BLOCK_ROWS, FastDecoder, FoldedShape, Inversion, InversionConfig, InversionProgress, Parts,
    Spaghetti, invert,
};
use burn::tensor::{Device, Tensor, TensorData};
use glam::Vec3;
use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::OnceLock;

/// Points per request chunk in the model worker's shared batches: a multiple of
/// [`BLOCK_ROWS`], so a worker's answers equal direct calls bit for bit.
pub(crate) const CHUNK: usize = 16 * BLOCK_ROWS;

/// A part set (or an attention blend of several) ready to decode: keys and values of every
/// occupancy layer computed once.
pub struct PreparedShape {
    folded: FoldedShape,
    parts: usize,
    edited: Vec<bool>,
    names: Vec<String>,
}

impl PreparedShape {
    /// Number of parts (labels are indices below this).
    pub fn parts(&self) -> usize {
        self.parts
    }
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

/// A trained model loaded for editing.
pub struct ShapeModel {
    id: String,
    source: ModelSource,
    config: TrainConfig,
    network: Spaghetti,
    fast: FastDecoder,
    latents: Vec<f32>,
    shapes: Vec<String>,
    distribution: LatentDistribution,
    device: Device,
    trainable: OnceLock<Spaghetti>,
}

impl ShapeModel {
    /// Loads a model (a checkpoint folder or a bundled model) for editing; the model's
    /// identifier is the SHA-256 of its weights file.
    pub fn load(source: &ModelSource) -> Result<Self, CheckpointError> {
        let device = Device::flex();
        let ckpt = load_model(source, &device)?;
        let id = source.id()?;
        let latents = ckpt
            .latents
            .codes
            .val()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 latent table");
        Ok(Self {
            id,
            source: source.clone(),
            config: ckpt.config,
            fast: ckpt.model.decoder().compile(),
            network: ckpt.model,
            latents,
            shapes: ckpt.shapes,
            distribution: ckpt.distribution,
            device,
            trainable: OnceLock::new(),
        })
    }

    /// A model with fresh random weights (seeded) and a standard-normal latent distribution
    /// scaled like the latent initialisation: for benchmarks of network sizes that have no
    /// trained checkpoint.
    pub fn untrained(config: TrainConfig, seed: u64) -> Self {
        let device = Device::flex();
        device.seed(seed);
        let network = Spaghetti::new(&config.model, &device);
        let d = config.model.dim_z;
        let mut covariance = vec![0.0; d * d];
        for i in 0..d {
            covariance[i * d + i] = 1.0 / d as f64;
        }
        Self {
            id: format!("untrained-{seed}"),
            source: ModelSource::Folder(PathBuf::new()),
            config,
            fast: network.decoder().compile(),
            network,
            latents: Vec::new(),
            shapes: Vec::new(),
            distribution: LatentDistribution {
                mean: vec![0.0; d],
                covariance,
            },
            device,
            trainable: OnceLock::new(),
        }
    }

    /// Loads the default bundled model ([`crate::bundled::DEFAULT_MODEL`]).
    pub fn bundled() -> Result<Self, CheckpointError> {
        Self::load(&ModelSource::default())
    }

    /// The model identifier (SHA-256 of the weights, hex).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Where the model was loaded from.
    pub fn source(&self) -> &ModelSource {
        &self.source
    }

    /// The training config (network sizes and losses).
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The training shapes' sample files, in latent order.
    pub fn training_shapes(&self) -> &[String] {
        &self.shapes
    }

    /// The network.
    pub fn network(&self) -> &Spaghetti {
        &self.network
    }

    fn dim_z(&self) -> usize {
        self.config.model.dim_z
    }

    /// The part set of training shape `index`.
    pub fn training_shape(&self, index: usize) -> Result<PartSet, EditError> {
        let d = self.dim_z();
        if index >= self.shapes.len() {
            return Err(EditError::OutOfRange {
                index,
                len: self.shapes.len(),
            });
        }
        let name = self.shapes[index].trim_end_matches(".spgs").to_string();
        Ok(self
            .from_shape_codes(&self.latents[index * d..(index + 1) * d], &[name])
            .remove(0))
    }

    /// Part sets for shape codes `z_a` (row-major, one row of `dim_z` per name).
    pub fn from_shape_codes(&self, codes: &[f32], names: &[String]) -> Vec<PartSet> {
        let z = Tensor::<2>::from_data(
            TensorData::new(codes.to_vec(), [names.len(), self.dim_z()]),
            &self.device,
        );
        self.part_sets(&self.network.decompose(z), names)
    }

    /// `count` new shapes from the fitted latent distribution, reproducible by `seed`.
    pub fn generate(&self, count: usize, seed: u64) -> Vec<PartSet> {
        if count == 0 {
            return Vec::new();
        }
        let mut rng = SeededRng::new(seed);
        let codes: Vec<f32> = (0..count)
            .flat_map(|_| self.distribution.sample(&mut rng))
            .collect();
        let names: Vec<String> = (0..count)
            .map(|i| format!("generated-s{seed}-{i}"))
            .collect();
        self.from_shape_codes(&codes, &names)
    }

    /// Inverts prepared samples of unseen shapes, named by `names`, one shape at a time, so
    /// each result depends only on its samples, the model, `config` and the seed, never on the
    /// other shapes of the call: each shape draws its points from its own stream (`config.seed`
    /// mixed with the samples' seed, which derives from the mesh's name) and stops on its own
    /// plateau. Each starts from the training code that explains it best
    /// ([`InversionConfig::candidates`]) or from the mean of the fitted latent distribution;
    /// the GMM loss weighs what it weighed in training unless `config` says otherwise. Parts
    /// get ground-truth labels where the samples have them ([`PartSet::assign_labels`]).
    /// Shapes run two or more at a time (as many as rayon has threads); `progress` hears
    /// every step with [`InversionProgress::shape`] set, from whichever shape took it; when
    /// it breaks, the running shapes end early and the rest are not inverted (callers that
    /// cancel discard the result).
    pub fn invert(
        &self,
        samples: &[ShapeSamples],
        names: &[String],
        config: &InversionConfig,
        progress: impl FnMut(InversionProgress) -> ControlFlow<()> + Send,
    ) -> Result<(Vec<PartSet>, Vec<Inversion>), CheckpointError> {
        if samples.is_empty() {
            return Ok((Vec::new(), Vec::new()));
        }
        let device = Device::flex().autodiff();
        let network = match self.trainable.get() {
            Some(n) => n,
            None => {
                let ckpt = load_model(&self.source, &device)?;
                self.trainable.get_or_init(|| ckpt.model)
            }
        };
        let mut config = config.clone();
        config.gmm_weight.get_or_insert(self.config.loss.gmm_weight);
        let starts = self.inversion_starts(samples, &config);
        let d = self.dim_z();
        // Shapes run side by side, two at a time on two cores: each inversion's steps are too
        // small to keep every core busy alone. Which core runs a shape changes no bit of it.
        let progress = std::sync::Mutex::new(progress);
        let stopped = std::sync::atomic::AtomicBool::new(false);
        let inverted: Vec<Option<(PartSet, Inversion)>> = samples
            .par_iter()
            .zip(names)
            .enumerate()
            .with_max_len(1)
            .map(|(k, (s, name))| {
                if stopped.load(std::sync::atomic::Ordering::Relaxed) {
                    return None;
                }
                let own = config.clone().with_seed(config.seed ^ s.header.seed);
                let result = invert(
                    network,
                    &starts[k * d..(k + 1) * d],
                    std::slice::from_ref(s),
                    &own,
                    &device,
                    |p| {
                        let mut report = progress.lock().unwrap_or_else(|e| e.into_inner());
                        if report(InversionProgress { shape: k, ..p }).is_break() {
                            stopped.store(true, std::sync::atomic::Ordering::Relaxed);
                        }
                        if stopped.load(std::sync::atomic::Ordering::Relaxed) {
                            ControlFlow::Break(())
                        } else {
                            ControlFlow::Continue(())
                        }
                    },
                );
                let mut set = self
                    .part_sets(&result.parts, std::slice::from_ref(name))
                    .remove(0);
                set.assign_labels(s);
                Some((set, result))
            })
            .collect();
        let (sets, results) = inverted.into_iter().flatten().unzip();
        Ok((sets, results))
    }

    /// One starting shape code per sample (row-major): the training code whose Gaussians give
    /// the sample's interior points the highest likelihood, among `c.candidates` such codes the
    /// one whose decoded occupancy has the lowest cross-entropy on the sample's labelled
    /// points; the latent distribution's mean without training codes or candidates.
    fn inversion_starts(&self, samples: &[ShapeSamples], c: &InversionConfig) -> Vec<f32> {
        let d = self.dim_z();
        let count = self.latents.len() / d;
        if c.candidates == 0 || count == 0 {
            let mean: Vec<f32> = self.distribution.mean.iter().map(|&x| x as f32).collect();
            return samples.iter().flat_map(|_| mean.iter().copied()).collect();
        }
        let names: Vec<String> = (0..count).map(|t| format!("training-{t}")).collect();
        let sets = self.from_shape_codes(&self.latents, &names);
        let gaussians: Vec<Vec<Gaussian>> = sets
            .iter()
            .map(|s| s.parts.iter().map(|p| p.gaussian).collect())
            .collect();
        let mut prepared: HashMap<usize, PreparedShape> = HashMap::new();
        let mut starts = Vec::with_capacity(samples.len() * d);
        for s in samples {
            let interior = evenly_spaced(&s.interior, c.interior_points);
            let mut ranked: Vec<(f64, usize)> = gaussians
                .par_iter()
                .enumerate()
                .map(|(t, g)| (-mixture_log_likelihood(g, &interior), t))
                .collect();
            ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
            let points = evenly_spaced(&s.points, c.occupancy_points);
            let labels = evenly_spaced(&s.labels, c.occupancy_points);
            let best = ranked
                .iter()
                .take(c.candidates)
                .map(|&(_, t)| {
                    let shape = prepared.entry(t).or_insert_with(|| {
                        self.prepare(&sets[t])
                            .expect("a training part set of this model")
                    });
                    let logits = self.occupancy(shape, &points);
                    (mean_cross_entropy(&logits, &labels), t)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map_or(ranked[0].1, |(_, t)| t);
            starts.extend_from_slice(&self.latents[best * d..(best + 1) * d]);
        }
        starts
    }

    fn part_sets(&self, parts: &Parts, names: &[String]) -> Vec<PartSet> {
        let [b, m, dim_h] = parts.codes.dims();
        let codes = to_vec(parts.codes.clone());
        let gaussians = to_vec(parts.gaussians.canonical());
        (0..b)
            .map(|s| PartSet {
                model: self.id.clone(),
                dim_h,
                parts: (0..m)
                    .map(|j| {
                        let at = s * m + j;
                        let g: [f32; 16] = gaussians[16 * at..16 * at + 16]
                            .try_into()
                            .expect("16 floats");
                        Part {
                            code: codes[dim_h * at..dim_h * (at + 1)].to_vec(),
                            gaussian: Gaussian::from_canonical(&g),
                            origin: PartOrigin {
                                shape: names[s].clone(),
                                index: j,
                                label: None,
                            },
                            edited: false,
                        }
                    })
                    .collect(),
            })
            .collect()
    }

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
        let mut contextual = Vec::new();
        for &(set, weight) in sets {
            self.check(set)?;
            if weight == 0.0 {
                continue;
            }
            let m = set.len();
            let codes = Tensor::<3>::from_data(
                TensorData::new(set.codes(), [1, m, set.dim_h]),
                &self.device,
            );
            let gaussians =
                crate::model::gaussians::GaussianSet::from_canonical(Tensor::from_data(
                    TensorData::new(set.canonical_gaussians(), [1, m, 16]),
                    &self.device,
                ));
            contextual.push((
                to_vec(self.network.mix(codes, &gaussians, None)),
                weight as f32,
            ));
        }
        if contextual.is_empty() {
            return Err(EditError::Empty);
        }
        let sources: Vec<(&[f32], f32)> =
            contextual.iter().map(|(c, w)| (c.as_slice(), *w)).collect();
        Ok(PreparedShape {
            folded: self.fast.fold(&sources),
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
        })
    }

    /// Occupancy logits (inside where positive) at `points`.
    pub fn occupancy(&self, shape: &PreparedShape, points: &[[f32; 3]]) -> Vec<f32> {
        points
            .par_chunks(BLOCK_ROWS)
            .map(|chunk| self.fast.forward(&shape.folded, chunk))
            .collect::<Vec<_>>()
            .concat()
    }

    /// How closely the decoder follows a map of the whole shape (its equivariance): the IoU,
    /// over a `resolution^3` grid in `[-1, 1]^3`, between the decode of `set` with every
    /// Gaussian mapped by `map` and the decode of `set` itself carried by `map`. 1 for a
    /// decoder that follows its Gaussians exactly; training's similarity augmentation is what
    /// teaches it.
    pub fn transform_agreement(
        &self,
        set: &PartSet,
        map: &Affine,
        resolution: u32,
    ) -> Result<f64, EditError> {
        let back = map
            .inverse()
            .ok_or(EditError::Singular(map.matrix.determinant()))?;
        let points = cube_points(resolution);
        let carried: Vec<[f32; 3]> = points
            .iter()
            .map(|&p| back.apply_point(Vec3::from(p)).to_array())
            .collect();
        let mut moved = set.clone();
        let all: Vec<usize> = (0..set.len()).collect();
        transform(&mut moved, &all, map, false)?;
        let inside = |logits: Vec<f32>| logits.into_iter().map(|l| l > 0.0).collect::<Vec<_>>();
        let want = inside(self.occupancy(&self.prepare(set)?, &carried));
        let got = inside(self.occupancy(&self.prepare(&moved)?, &points));
        Ok(iou(&got, &want))
    }

    /// How many points of a `resolution^3` grid in `[-1, 1]^3` lie inside the decode of `set`
    /// with each part dominant there (its region, as [`ShapeModel::occupancy_and_parts`]
    /// assigns it), indexed like `set.parts`.
    pub fn region_sizes(&self, set: &PartSet, resolution: u32) -> Result<Vec<usize>, EditError> {
        let mut sizes = vec![0; set.len()];
        for j in self
            .owners(set, &cube_points(resolution))?
            .into_iter()
            .flatten()
        {
            sizes[j as usize] += 1;
        }
        Ok(sizes)
    }

    /// Where part `part`'s region goes when its Gaussian alone is translated by each of
    /// `shifts` (one [`PartMove`] each, the unmoved shape decoded once), on a `resolution^3`
    /// grid in `[-1, 1]^3`: the decoder should carry the region with it, keep its size, and
    /// leave the other parts' regions where they were.
    pub fn part_moves(
        &self,
        set: &PartSet,
        part: usize,
        shifts: &[Vec3],
        resolution: u32,
    ) -> Result<Vec<PartMove>, EditError> {
        let points = cube_points(resolution);
        let region = |owners: &[Option<u16>], own: bool| -> Vec<bool> {
            owners
                .iter()
                .map(|o| o.is_some_and(|j| (j as usize == part) == own))
                .collect()
        };
        let size = |mask: &[bool]| mask.iter().filter(|&&x| x).count();
        let before = self.owners(set, &points)?;
        let (old, old_rest) = (region(&before, true), region(&before, false));
        let from = centroid(&points, &old);
        shifts
            .iter()
            .map(|&shift| {
                let mut moved = set.clone();
                transform(&mut moved, &[part], &Affine::translate(shift), false)?;
                let after = self.owners(&moved, &points)?;
                let new = region(&after, true);
                let kept = size(&new) as f64 / size(&old).max(1) as f64;
                let rest = iou(&region(&after, false), &old_rest);
                let (Some(from), Some(to)) = (from, centroid(&points, &new)) else {
                    return Ok(PartMove {
                        along: 0.0,
                        across: 0.0,
                        kept,
                        rest,
                    });
                };
                let direction = shift.normalize_or_zero();
                let along = (to - from).dot(direction);
                Ok(PartMove {
                    along,
                    across: (to - from - along * direction).length(),
                    kept,
                    rest,
                })
            })
            .collect()
    }

    /// For each point, the dominant part where the decode of `set` puts it inside.
    fn owners(&self, set: &PartSet, points: &[[f32; 3]]) -> Result<Vec<Option<u16>>, EditError> {
        let (logits, parts) = self.occupancy_and_parts(&self.prepare(set)?, points);
        Ok(logits
            .iter()
            .zip(parts)
            .map(|(&l, j)| (l > 0.0).then_some(j))
            .collect())
    }

    /// For each point, the part that receives the most attention summed over layers and heads.
    pub fn dominant_parts(&self, shape: &PreparedShape, points: &[[f32; 3]]) -> Vec<u16> {
        points
            .par_chunks(BLOCK_ROWS)
            .map(|chunk| dominant(&self.fast.attention(&shape.folded, chunk), shape.parts))
            .collect::<Vec<_>>()
            .concat()
    }

    /// [`ShapeModel::occupancy`] and [`ShapeModel::dominant_parts`] in one pass (the same
    /// values, at about the cost of the logits alone).
    pub fn occupancy_and_parts(
        &self,
        shape: &PreparedShape,
        points: &[[f32; 3]],
    ) -> (Vec<f32>, Vec<u16>) {
        let blocks: Vec<(Vec<f32>, Vec<u16>)> = points
            .par_chunks(BLOCK_ROWS)
            .map(|chunk| {
                let (logits, attention) = self.fast.forward_with_attention(&shape.folded, chunk);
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
    /// vertices carry.
    pub fn mesh(
        &self,
        shape: &PreparedShape,
        options: &RefineOptions,
        coloring: Coloring,
    ) -> Result<(TriMesh, ExtractionStats), EditError> {
        let (mesh, labels, stats) =
            extract_labelled_coarse_to_fine(options, |p| self.occupancy_and_parts(shape, p))?;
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

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 tensor")
}

/// What [`ShapeModel::part_moves`] measured: how a part's region followed its moved Gaussian.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartMove {
    /// How far the region's centroid travelled along the shift (0 when either region is empty).
    pub along: f32,
    /// How far it travelled across the shift.
    pub across: f32,
    /// The region's size after the move over its size before.
    pub kept: f64,
    /// IoU of the other parts' regions (all together) after and before.
    pub rest: f64,
}

impl PartMove {
    /// Whether the part moved by `distance` was followed: its region travelled more than half
    /// the way and less than half that sideways, kept between half and twice its size, and the
    /// rest of the shape kept its regions (IoU above 0.75).
    pub fn followed(&self, distance: f32) -> bool {
        self.along > 0.5 * distance
            && self.across < 0.5 * self.along
            && (0.5..2.0).contains(&self.kept)
            && self.rest > 0.75
    }
}

/// The points of a `resolution^3` grid over `[-1, 1]^3`, x fastest.
fn cube_points(resolution: u32) -> Vec<[f32; 3]> {
    let grid = GridSpec::cube(resolution, 1.0);
    (0..grid.len())
        .map(|i| {
            let (x, rest) = (i as u32 % resolution, i as u32 / resolution);
            grid.position(x, rest % resolution, rest / resolution)
        })
        .collect()
}

/// The mean of the points where `mask` holds (none when it holds nowhere).
fn centroid(points: &[[f32; 3]], mask: &[bool]) -> Option<Vec3> {
    let (sum, n) = points
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .fold((Vec3::ZERO, 0), |(s, n), (p, _)| {
            (s + Vec3::from(*p), n + 1)
        });
    (n > 0).then(|| sum / n as f32)
}

/// At most `n` items of `items`, evenly spaced (all of them when there are fewer).
fn evenly_spaced<T: Copy>(items: &[T], n: usize) -> Vec<T> {
    if items.len() <= n {
        return items.to_vec();
    }
    (0..n).map(|i| items[i * items.len() / n]).collect()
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

/// Mean binary cross-entropy of occupancy `logits` against 0/1 `labels`.
fn mean_cross_entropy(logits: &[f32], labels: &[u8]) -> f64 {
    let sum: f64 = logits
        .iter()
        .zip(labels)
        .map(|(&x, &y)| {
            let x = f64::from(x);
            x.max(0.0) - x * f64::from(y) + (-x.abs()).exp().ln_1p()
        })
        .sum();
    sum / logits.len().max(1) as f64
}
