//! Where part sets come from: the training shapes' codes, samples of the fitted latent
//! distribution, and inversions of meshes the model has not seen (each started from the
//! training code that explains it best).

use super::decode::Coloring;
use super::error::{EditError, WorkerError};
use super::part_set::{Part, PartOrigin, PartSet};
use super::shape_model::{ShapeModel, to_vec};
use crate::checkpoint::{CheckpointError, PartLabels, load_model};
use crate::data::samples::ShapeSamples;
use crate::geometry::{Gaussian, RefineOptions, SeededRng, mixture_log_likelihood};
use crate::limits::CancelToken;
use crate::model::{Inversion, InversionConfig, InversionProgress, Parts, invert};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;
use std::ops::ControlFlow;
use std::panic::AssertUnwindSafe;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One shape's inversion, or why it has none.
type Inverted = Result<(PartSet, Inversion), WorkerError>;

/// How far a generated code strays from the training code it starts from, in units of the
/// latent distribution's spread. Generated this way, chairs come closer to 256 unseen ones
/// (coverage, 1-NNA) than from the paper's one Gaussian, or from the training codes themselves
/// (docs/experiments.md, "Generation around the training codes").
pub const GENERATION_SPREAD: f64 = 0.5;

/// Rounds of redraws for generated codes that decode to nothing (1 table in 171 drawn with
/// seed 0 does).
pub const GENERATION_REDRAWS: usize = 4;

impl ShapeModel {
    /// The part set of training shape `index`, its parts labelled where the checkpoint has
    /// the training shapes' part labels.
    pub fn training_shape(&self, index: usize) -> Result<PartSet, EditError> {
        let d = self.dim_z();
        if index >= self.shapes.len() {
            return Err(EditError::OutOfRange {
                index,
                len: self.shapes.len(),
            });
        }
        let name = self.shapes[index].trim_end_matches(".spgs").to_string();
        let mut set = self
            .from_shape_codes(&self.latents[index * d..(index + 1) * d], &[name])
            .remove(0);
        if let Some(labels) = &self.part_labels {
            for (part, label) in set.parts.iter_mut().zip(&labels.shapes[index]) {
                part.origin.label = label.map(|i| labels.names[usize::from(i)].clone());
            }
        }
        Ok(set)
    }

    /// Labels every training shape's parts from its `samples` (latent order, as
    /// [`Self::training_shapes`] names them) with [`PartSet::assign_labels`], for the checkpoint
    /// to keep (`crate::checkpoint::write_part_labels`). `None` when the samples carry no part
    /// names.
    pub fn label_training_shapes(
        &self,
        samples: &[ShapeSamples],
    ) -> Result<Option<PartLabels>, EditError> {
        if samples.len() != self.shapes.len() {
            return Err(EditError::Samples(format!(
                "{} sample files for {} training shapes",
                samples.len(),
                self.shapes.len()
            )));
        }
        let Some(names) = samples.first().map(|s| s.header.part_names.clone()) else {
            return Ok(None);
        };
        if names.is_empty() {
            return Ok(None);
        }
        if let Some(s) = samples.iter().find(|s| s.header.part_names != names) {
            return Err(EditError::Samples(format!(
                "{} names its parts {:?}, the first shape {names:?}",
                s.header.source, s.header.part_names
            )));
        }
        let mut sets = self.from_shape_codes(&self.latents, &self.shapes);
        let shapes = sets
            .par_iter_mut()
            .zip(samples)
            .map(|(set, samples)| {
                set.assign_labels(samples);
                set.parts
                    .iter()
                    .map(|p| {
                        let name = p.origin.label.as_ref()?;
                        names.iter().position(|n| n == name).map(|i| i as u8)
                    })
                    .collect()
            })
            .collect();
        Ok(Some(PartLabels {
            model: self.id.clone(),
            names,
            shapes,
        }))
    }

    /// Part sets for shape codes `z_a` (row-major, one row of `dim_z` per name).
    pub fn from_shape_codes(&self, codes: &[f32], names: &[String]) -> Vec<PartSet> {
        let z = Tensor::<2>::from_data(
            TensorData::new(codes.to_vec(), [names.len(), self.dim_z()]),
            &self.device,
        );
        self.part_sets(&self.network.decompose(z), names)
    }

    /// `count` new shapes, reproducible by `seed`: each a random training shape's code plus
    /// noise of the fitted latent distribution's covariance scaled by [`GENERATION_SPREAD`]
    /// (a kernel density over the training codes); a model without training codes samples its
    /// distribution itself. A draw that the default extraction finds no surface of (see
    /// `decodes_to_surface`) is replaced by the next draw, up to
    /// [`GENERATION_REDRAWS`] rounds; names keep the draw's index (`generated-s0-8` replaces
    /// an empty `generated-s0-3` of 8).
    pub fn generate(&self, count: usize, seed: u64) -> Vec<PartSet> {
        let mut rng = SeededRng::new(seed);
        let (mut kept, mut empty) = (Vec::with_capacity(count), Vec::new());
        let mut drawn = 0;
        for _ in 0..=GENERATION_REDRAWS {
            let wanted = count - kept.len();
            if wanted == 0 {
                break;
            }
            for set in self.draw(wanted, seed, drawn, &mut rng) {
                if self.decodes_to_surface(&set) {
                    kept.push(set);
                } else {
                    empty.push(set);
                }
            }
            drawn += wanted;
        }
        let missing = count - kept.len();
        kept.extend(empty.into_iter().take(missing));
        kept
    }

    /// Draws `count` codes from `rng` and decomposes them, named from draw index `first`.
    fn draw(&self, count: usize, seed: u64, first: usize, rng: &mut SeededRng) -> Vec<PartSet> {
        let d = self.dim_z();
        let training = self.latents.len() / d;
        let sampler = self.distribution.sampler();
        let codes: Vec<f32> = (0..count)
            .flat_map(|_| {
                if training == 0 {
                    return sampler.sample(None, 1.0, rng);
                }
                let i = rng.int(0, training as u32 - 1) as usize;
                let center = &self.latents[i * d..(i + 1) * d];
                sampler.sample(Some(center), GENERATION_SPREAD, rng)
            })
            .collect();
        let names: Vec<String> = (first..first + count)
            .map(|i| format!("generated-s{seed}-{i}"))
            .collect();
        self.from_shape_codes(&codes, &names)
    }

    /// Whether the default extraction finds surface: a sample of its coarse grid inside
    /// settles it ([`RefineOptions::coarse_samples`]); a shape with none, thinner than the
    /// grid's spacing everywhere (a legless table top, or a table whose top and legs are
    /// thin), is extracted to tell.
    fn decodes_to_surface(&self, set: &PartSet) -> bool {
        // A set this model cannot prepare is left to fail, with its error, where it is decoded.
        let Ok(shape) = self.prepare(set) else {
            return true;
        };
        let options = RefineOptions::default();
        let samples = options.coarse_samples(shape.mirror_twins().is_some());
        if self
            .occupancy(&shape, &samples)
            .iter()
            .any(|&logit| logit > options.level)
        {
            return true;
        }
        self.mesh(&shape, &options, Coloring::None)
            .map_or(true, |(mesh, _)| !mesh.faces.is_empty())
    }

    /// Inverts prepared samples of unseen shapes, named by `names`, each shape on its own
    /// ([`ShapeModel::invert_one`]) on one of the model's inversion lanes (one per core,
    /// shared by every caller: see `lanes.rs`). The call takes as many idle lanes as it has
    /// shapes, waiting for one when none is idle, and keeps them until its shapes are done;
    /// which lane runs a shape changes no bit of it. `progress` hears every step with
    /// [`InversionProgress::shape`] set, from whichever shape took it. Stops, with
    /// [`WorkerError::Cancelled`], once `cancel` is set.
    pub fn invert(
        &self,
        samples: &[ShapeSamples],
        names: &[String],
        config: &InversionConfig,
        cancel: &CancelToken,
        progress: impl FnMut(InversionProgress) + Send,
    ) -> Result<(Vec<PartSet>, Vec<Inversion>), WorkerError> {
        if samples.is_empty() {
            return Ok((Vec::new(), Vec::new()));
        }
        let lanes = self
            .lanes
            .take(samples.len(), || cancel.is_cancelled())
            .ok_or(WorkerError::Cancelled)?;
        let next = AtomicUsize::new(0);
        let progress = Mutex::new(progress);
        let inverted: Mutex<Vec<Option<Inverted>>> =
            Mutex::new(samples.iter().map(|_| None).collect());
        let lane = |pool: &rayon::ThreadPool| {
            pool.install(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= samples.len() || cancel.is_cancelled() {
                        break;
                    }
                    let report = |p: InversionProgress| {
                        let mut report = progress.lock().unwrap_or_else(|e| e.into_inner());
                        report(InversionProgress { shape: k, ..p });
                        if cancel.is_cancelled() {
                            ControlFlow::Break(())
                        } else {
                            ControlFlow::Continue(())
                        }
                    };
                    let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
                        self.invert_one(&samples[k], &names[k], config, report)
                    }));
                    let result = match result {
                        Ok(result) => result.map_err(WorkerError::from),
                        Err(_) => Err(WorkerError::Panicked(format!(
                            "the inversion of {} panicked",
                            names[k]
                        ))),
                    };
                    inverted.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(result);
                }
            });
        };
        std::thread::scope(|scope| {
            for pool in &lanes[1..] {
                scope.spawn(|| lane(pool));
            }
            lane(&lanes[0]);
        });
        for pool in lanes {
            self.lanes.give(pool);
        }
        if cancel.is_cancelled() {
            return Err(WorkerError::Cancelled);
        }
        let inverted = inverted.into_inner().unwrap_or_else(|e| e.into_inner());
        let mut sets = Vec::with_capacity(inverted.len());
        let mut results = Vec::with_capacity(inverted.len());
        for shape in inverted {
            let (set, result) = shape.expect("every shape is inverted unless cancelled")?;
            sets.push(set);
            results.push(result);
        }
        Ok((sets, results))
    }

    /// Inversion lanes not lent to a call now.
    pub fn idle_inversion_lanes(&self) -> usize {
        self.lanes.idle()
    }

    /// Inverts the prepared samples of one unseen shape, named `name`. The result depends
    /// only on the samples, the model, `config` and the seed: the shape draws its points from
    /// its own stream (`config.seed` mixed with the samples' seed, which derives from the
    /// mesh's name) and, with a patience, stops on its own plateau. It starts from the
    /// training code that explains it best ([`InversionConfig::candidates`]) or from the mean
    /// of the fitted latent distribution; the GMM loss weighs what it weighed in training
    /// unless `config` says otherwise. Parts get ground-truth labels where the samples have them
    /// ([`PartSet::assign_labels`]). `progress` hears every step; when it breaks, the shape
    /// ends early.
    pub fn invert_one(
        &self,
        samples: &ShapeSamples,
        name: &str,
        config: &InversionConfig,
        progress: impl FnMut(InversionProgress) -> ControlFlow<()>,
    ) -> Result<(PartSet, Inversion), CheckpointError> {
        let device = self.inversion_device.clone().autodiff();
        let network = match self.trainable.get() {
            Some(n) => n,
            None => {
                let ckpt = load_model(&self.source, &device)?;
                self.trainable.get_or_init(|| ckpt.model)
            }
        };
        let mut config = config.clone().with_seed(config.seed ^ samples.header.seed);
        config.gmm_weight.get_or_insert(self.config.loss.gmm_weight);
        let start = self.inversion_start(samples, &config);
        let result = invert(
            network,
            &start,
            std::slice::from_ref(samples),
            &config,
            &device,
            progress,
        );
        let mut set = self.part_sets(&result.parts, &[name.to_string()]).remove(0);
        set.assign_labels(samples);
        Ok((set, result))
    }

    /// The starting shape code of an inversion of `samples`: the training code whose
    /// Gaussians give the sample's interior points the highest likelihood, among
    /// `c.candidates` such codes the one whose decoded occupancy has the lowest cross-entropy
    /// on the sample's labelled points; the latent distribution's mean without training codes
    /// or candidates.
    fn inversion_start(&self, samples: &ShapeSamples, c: &InversionConfig) -> Vec<f32> {
        let d = self.dim_z();
        let training = self.training_sets.get_or_init(|| {
            let names: Vec<String> = (0..self.latents.len() / d)
                .map(|t| format!("training-{t}"))
                .collect();
            self.from_shape_codes(&self.latents, &names)
        });
        if c.candidates == 0 || training.is_empty() {
            return self.distribution.mean.iter().map(|&x| x as f32).collect();
        }
        let interior = evenly_spaced(&samples.interior, c.interior_points);
        let mut ranked: Vec<(f64, usize)> = training
            .par_iter()
            .enumerate()
            .map(|(t, set)| {
                let gaussians: Vec<Gaussian> = set.parts.iter().map(|p| p.gaussian).collect();
                (-mixture_log_likelihood(&gaussians, &interior), t)
            })
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        let points = evenly_spaced(&samples.points, c.occupancy_points);
        let labels = evenly_spaced(&samples.labels, c.occupancy_points);
        let best = ranked
            .iter()
            .take(c.candidates)
            .map(|&(_, t)| {
                let shape = self
                    .prepare(&training[t])
                    .expect("a training part set of this model");
                let logits = self.occupancy(&shape, &points);
                (mean_cross_entropy(&logits, &labels), t)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(ranked[0].1, |(_, t)| t);
        self.latents[best * d..(best + 1) * d].to_vec()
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
