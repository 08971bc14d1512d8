//! Where part sets come from: the training shapes' codes, samples of the fitted latent
//! distribution, and inversions of meshes the model has not seen (each started from the
//! training code that explains it best).

use super::decode::PreparedShape;
use super::error::EditError;
use super::part_set::{Part, PartOrigin, PartSet};
use super::shape_model::{ShapeModel, to_vec};
use crate::checkpoint::{CheckpointError, load_model};
use crate::data::samples::ShapeSamples;
use crate::geometry::{Gaussian, SeededRng, mixture_log_likelihood};
use crate::model::{Inversion, InversionConfig, InversionProgress, Parts, invert};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::ControlFlow;

impl ShapeModel {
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
    /// it breaks for a shape, that shape ends early (a caller that cancels discards it) and
    /// the others go on, so inversions of several callers can share one call.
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
        let inverted: Vec<(PartSet, Inversion)> = samples
            .par_iter()
            .zip(names)
            .enumerate()
            .with_max_len(1)
            .map(|(k, (s, name))| {
                let own = config.clone().with_seed(config.seed ^ s.header.seed);
                let mut stopped = false;
                let result = invert(
                    network,
                    &starts[k * d..(k + 1) * d],
                    std::slice::from_ref(s),
                    &own,
                    &device,
                    |p| {
                        if !stopped {
                            let mut report = progress.lock().unwrap_or_else(|e| e.into_inner());
                            stopped = report(InversionProgress { shape: k, ..p }).is_break();
                        }
                        if stopped {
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
                (set, result)
            })
            .collect();
        Ok(inverted.into_iter().unzip())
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
}

/// At most `n` items of `items`, evenly spaced (all of them when there are fewer).
fn evenly_spaced<T: Copy>(items: &[T], n: usize) -> Vec<T> {
    if items.len() <= n {
        return items.to_vec();
    }
    (0..n).map(|i| items[i * items.len() / n]).collect()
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
