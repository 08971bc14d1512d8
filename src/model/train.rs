//! Auto-decoder training: the network and a latent table trained jointly with Adam, linear
//! warm-up then cosine decay, random subsets of each shape's samples per step.

use super::config::{DisentangleSubsets, LossConfig, SpaghettiConfig};
use super::kernels::Precision;
use super::losses::{Batch, CrossoverBatch, LabelledPoints, losses, share};
use super::network::Spaghetti;
use crate::data::samples::ShapeSamples;
use crate::geometry::SeededRng;
use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Initializer;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Training schedule and batch sizes, with the model and loss configs.
#[derive(Config, Debug)]
pub struct TrainConfig {
    /// The network.
    pub model: SpaghettiConfig,
    /// Loss weights.
    pub loss: LossConfig,
    /// Optimisation steps.
    pub steps: usize,
    /// Shapes per step.
    #[config(default = 16)]
    pub batch_shapes: usize,
    /// Occupancy points per shape and step.
    #[config(default = 1000)]
    pub occupancy_points: usize,
    /// Interior points per shape and step (GMM loss).
    #[config(default = 500)]
    pub interior_points: usize,
    /// Share of the occupancy points drawn from the interior samples (labelled inside) instead
    /// of the cube and near-surface samples, spread evenly through the batch; `None` is 0 (the
    /// paper's sampling). Thin parts get most of their inside points this way.
    pub occupancy_interior: Option<f64>,
    /// Peak learning rate of the network.
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Peak learning rate of the latent codes.
    #[config(default = 1e-2)]
    pub latent_lr: f64,
    /// Linear warm-up steps.
    #[config(default = 100)]
    pub warmup: usize,
    /// Final learning rate as a fraction of the peak (cosine decay).
    #[config(default = 0.05)]
    pub final_lr_fraction: f64,
    /// Seed for initialisation, batches and augmentation.
    #[config(default = 0)]
    pub seed: u64,
    /// How the decoder's large products are computed; `None` is f32, as every config written
    /// before bf16 products trained (so they resume and reproduce as they were). The presets
    /// choose bf16.
    pub precision: Option<Precision>,
}

impl TrainConfig {
    /// Checks the network's sizes ([`SpaghettiConfig::validate`]) and that the loss fits the
    /// network (mirror-pair subsets need a symmetric model) and that fractions are fractions.
    pub fn validate(&self) -> Result<(), String> {
        self.model.validate()?;
        if self.loss.dis_subsets == Some(DisentangleSubsets::MirrorPairs) && !self.model.symmetric {
            return Err("dis_subsets MirrorPairs needs a symmetric model".to_string());
        }
        for (name, f) in [
            ("occupancy_interior", self.occupancy_interior),
            ("dis_interior", self.loss.dis_interior),
        ] {
            if let Some(f) = f
                && !(0.0..=1.0).contains(&f)
            {
                return Err(format!("{name} {f} is not in [0, 1]"));
            }
        }
        for (name, f) in [
            ("dis_fraction", Some(self.loss.dis_fraction)),
            ("move_fraction", Some(self.loss.part_move_fraction())),
            ("mix_fraction", self.loss.mix_fraction),
        ] {
            let Some(f) = f else { continue };
            let fraction = f > 0.0 && f <= 1.0;
            if !fraction {
                return Err(format!("{name} {f} is not in (0, 1]"));
            }
        }
        if self.loss.mixes_crossovers() && self.loss.mix_fraction.is_none() {
            return Err("mix_crossovers needs the part-mixing pass: set mix_fraction".to_string());
        }
        if let Some(t) = self.loss.move_shift
            && (t < 0.0 || t.is_nan())
        {
            return Err(format!("move_shift {t} is not a distance"));
        }
        if let Some(s) = self.loss.move_stretch {
            if !(s >= 0.0 && s.is_finite()) {
                return Err(format!("move_stretch {s} is not a stretch (0 or more)"));
            }
            if s > 0.0 && self.loss.part_move_shift().is_none() {
                return Err(format!(
                    "move_stretch {s} needs the part-move pass: set move_shift too"
                ));
            }
        }
        Ok(())
    }

    /// Learning-rate multiplier at `step`: linear warm-up, then cosine decay to
    /// `final_lr_fraction`.
    pub fn schedule(&self, step: usize) -> f64 {
        if step < self.warmup {
            return (step + 1) as f64 / self.warmup as f64;
        }
        let t =
            (step - self.warmup) as f64 / (self.steps.saturating_sub(self.warmup)).max(1) as f64;
        let f = self.final_lr_fraction;
        f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
    }
}

/// The auto-decoder's shape codes, one row per training shape, initialised N(0, 1/dim_z).
#[derive(Module, Debug)]
pub struct LatentTable {
    /// Codes `[shapes, dim_z]`.
    pub codes: Param<Tensor<2>>,
}

impl LatentTable {
    /// A fresh table.
    pub fn new(shapes: usize, dim_z: usize, device: &Device) -> Self {
        let std = (1.0 / dim_z as f64).sqrt();
        Self {
            codes: Initializer::Normal { mean: 0.0, std }.init([shapes, dim_z], device),
        }
    }

    /// Rows `indices` as `[len, dim_z]`.
    pub fn select(&self, indices: &[usize], device: &Device) -> Tensor<2> {
        let idx: Vec<i64> = indices.iter().map(|&i| i as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [indices.len()]), device);
        self.codes.val().select(0, idx)
    }
}

/// Loss values of one step, for logging.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepLosses {
    /// Occupancy BCE.
    pub occupancy: f32,
    /// Weighted GMM NLL.
    pub gmm: f32,
    /// Disentanglement BCE.
    pub disentangle: f32,
    /// Part-move BCE.
    pub part_move: f32,
    /// Part-mixing BCE.
    pub mix: f32,
    /// Weighted latent regulariser.
    pub latent: f32,
    /// Total.
    pub total: f32,
}

/// How many points of each kind [`sample_batch`] draws per shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchSizes {
    /// Occupancy points.
    pub occupancy: usize,
    /// Interior points for the GMM loss.
    pub interior: usize,
    /// Share of the occupancy points taken from the interior samples, in `[0, 1]`.
    pub occupancy_interior: f64,
}

impl BatchSizes {
    /// The sizes a training configuration asks for.
    pub fn of(c: &TrainConfig) -> Self {
        Self {
            occupancy: c.occupancy_points,
            interior: c.interior_points,
            occupancy_interior: c.occupancy_interior.unwrap_or(0.0),
        }
    }
}

/// Draws a batch: for each chosen shape, random subsets of its samples. Occupancy point `i` is
/// an interior sample (label 1) when `floor((i + 1) f) > floor(i f)` for the interior share `f`,
/// so any prefix of the points holds that share.
pub fn sample_batch(
    data: &[ShapeSamples],
    shapes: &[usize],
    sizes: BatchSizes,
    rng: &mut SeededRng,
    device: &Device,
) -> Batch {
    let BatchSizes {
        occupancy,
        interior,
        occupancy_interior: f,
    } = sizes;
    let b = shapes.len();
    let mut inner = Vec::with_capacity(b * interior * 3);
    let mut points = Vec::with_capacity(b * occupancy * 3);
    let mut labels = Vec::with_capacity(b * occupancy);
    for &s in shapes {
        let d = &data[s];
        for _ in 0..interior {
            inner.extend_from_slice(&d.interior[rng.int(0, d.interior.len() as u32 - 1) as usize]);
        }
        for k in 0..occupancy {
            if ((k + 1) as f64 * f).floor() > (k as f64 * f).floor() {
                let i = rng.int(0, d.interior.len() as u32 - 1) as usize;
                points.extend_from_slice(&d.interior[i]);
                labels.push(1.0);
            } else {
                let i = rng.int(0, d.points.len() as u32 - 1) as usize;
                points.extend_from_slice(&d.points[i]);
                labels.push(f32::from(d.labels[i]));
            }
        }
    }
    Batch {
        interior: Tensor::from_data(TensorData::new(inner, [b, interior, 3]), device),
        points: Tensor::from_data(TensorData::new(points, [b, occupancy, 3]), device),
        labels: Tensor::from_data(TensorData::new(labels, [b, occupancy]), device),
        crossover: None,
    }
}

/// The crossovers the part-mixing pass learns from (see [`LossConfig::mix_crossovers`]), per
/// training shape (latent order): its donor and the samples of the shape on the donor's parts
/// of `label`, in the shape's own sample frame.
pub struct Crossovers {
    /// Each shape's donor (a training shape index).
    pub donors: Vec<usize>,
    /// Each shape's crossover samples.
    pub samples: Vec<ShapeSamples>,
    /// The label of the parts a donor gives.
    pub label: u8,
}

/// Labelled interior points drawn per shape to name parts by the points they explain.
const VOTE_POINTS: usize = 512;

impl Crossovers {
    /// The pass's targets for the batch `shapes` of `data`: each donor's code from `latents`,
    /// `n` crossover points per shape, and labelled interior points of shapes and donors.
    fn batch(
        &self,
        data: &[ShapeSamples],
        shapes: &[usize],
        latents: &LatentTable,
        n: usize,
        rng: &mut SeededRng,
        device: &Device,
    ) -> CrossoverBatch {
        let b = shapes.len();
        let donors: Vec<usize> = shapes.iter().map(|&s| self.donors[s]).collect();
        let (mut points, mut labels) = (Vec::with_capacity(b * n * 3), Vec::with_capacity(b * n));
        for &s in shapes {
            let x = &self.samples[s];
            for _ in 0..n {
                let i = rng.int(0, x.points.len() as u32 - 1) as usize;
                points.extend_from_slice(&x.points[i]);
                labels.push(f32::from(x.labels[i]));
            }
        }
        let names = data[shapes[0]].header.part_names.len();
        let mut votes = |of: &[usize]| {
            let (mut points, mut labels) = (Vec::new(), Vec::new());
            for &s in of {
                let d = &data[s];
                for _ in 0..VOTE_POINTS {
                    let i = rng.int(0, d.interior.len() as u32 - 1) as usize;
                    points.extend_from_slice(&d.interior[i]);
                    labels.push(d.interior_parts[i]);
                }
            }
            LabelledPoints {
                points: Tensor::from_data(TensorData::new(points, [b, VOTE_POINTS, 3]), device),
                labels,
                names,
            }
        };
        let (own_votes, donor_votes) = (votes(shapes), votes(&donors));
        CrossoverBatch {
            donor_z: latents.select(&donors, device),
            own_votes,
            donor_votes,
            label: self.label,
            points: Tensor::from_data(TensorData::new(points, [b, n, 3]), device),
            labels: Tensor::from_data(TensorData::new(labels, [b, n]), device),
        }
    }
}

/// Optimiser moments, step and random stream of a run (weights are saved separately).
pub struct TrainingState {
    /// Steps taken.
    pub step: usize,
    /// The batch and augmentation stream.
    pub rng: SeededRng,
    /// Adam state of the network.
    pub model_optimizer: OptimizerRecord,
    /// Adam state of the latent table.
    pub latent_optimizer: OptimizerRecord,
}

/// The training state: network, latents, their optimisers and the step counter.
pub struct Trainer {
    /// The network.
    pub model: Spaghetti,
    /// The latent table.
    pub latents: LatentTable,
    /// Steps taken.
    pub step: usize,
    config: TrainConfig,
    model_optimizer: ModuleOptimizer,
    latent_optimizer: ModuleOptimizer,
    rng: SeededRng,
    device: Device,
    crossovers: Option<Crossovers>,
}

impl Trainer {
    /// A fresh run for `shapes` training shapes on `device` (which must have autodiff).
    pub fn new(config: TrainConfig, shapes: usize, device: &Device) -> Self {
        // burn draws initial weights from the backend's process-wide generator: seeding and
        // initialising under one lock keeps concurrent runs in one process from interleaving.
        static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let (model, latents) = {
            let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
            device.seed(config.seed);
            (
                Spaghetti::new(&config.model, device),
                LatentTable::new(shapes, config.model.dim_z, device),
            )
        };
        Self {
            model,
            latents,
            step: 0,
            model_optimizer: AdamConfig::new().init(),
            latent_optimizer: AdamConfig::new().init(),
            rng: SeededRng::new(config.seed ^ 0x5eed),
            config,
            device: device.clone(),
            crossovers: None,
        }
    }

    /// Continues a run from saved state: weights, latents, both optimisers' moments, the step
    /// and the random stream, so the continuation equals an uninterrupted run.
    pub fn resume(
        config: TrainConfig,
        model: Spaghetti,
        latents: LatentTable,
        state: TrainingState,
        device: &Device,
    ) -> Self {
        Self {
            model,
            latents,
            step: state.step,
            model_optimizer: AdamConfig::new().init().load_record(state.model_optimizer),
            latent_optimizer: AdamConfig::new().init().load_record(state.latent_optimizer),
            rng: state.rng,
            config,
            device: device.clone(),
            crossovers: None,
        }
    }

    /// What besides weights a resumed run needs.
    pub fn state(&self) -> TrainingState {
        TrainingState {
            step: self.step,
            rng: self.rng.clone(),
            model_optimizer: self.model_optimizer.to_record(),
            latent_optimizer: self.latent_optimizer.to_record(),
        }
    }

    /// This run with the crossovers its part-mixing pass learns from (a config with
    /// [`LossConfig::mix_crossovers`] needs them).
    pub fn with_crossovers(mut self, crossovers: Crossovers) -> Self {
        self.crossovers = Some(crossovers);
        self
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// One optimisation step on a random batch of `data` (indexed like the latent table).
    pub fn train_step(&mut self, data: &[ShapeSamples]) -> StepLosses {
        let c = &self.config;
        let n = data.len();
        let shapes: Vec<usize> = (0..c.batch_shapes.min(n))
            .map(|_| self.rng.int(0, n as u32 - 1) as usize)
            .collect();
        let mut batch = sample_batch(
            data,
            &shapes,
            BatchSizes::of(c),
            &mut self.rng,
            &self.device,
        );
        if let (true, Some(fraction)) = (c.loss.mixes_crossovers(), c.loss.mix_fraction) {
            let crossovers = self
                .crossovers
                .as_ref()
                .expect("a run with mix_crossovers is given its crossovers (with_crossovers)");
            let n = share(c.occupancy_points, fraction);
            batch.crossover = Some(crossovers.batch(
                data,
                &shapes,
                &self.latents,
                n,
                &mut self.rng,
                &self.device,
            ));
        }
        let z = self.latents.select(&shapes, &self.device);
        let precision = c.precision.unwrap_or_default();
        let terms = losses(&self.model, z, &batch, &c.loss, precision, &mut self.rng);
        let value = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
        let report = StepLosses {
            occupancy: value(&terms.occupancy),
            gmm: value(&terms.gmm),
            disentangle: value(&terms.disentangle),
            part_move: value(&terms.part_move),
            mix: value(&terms.mix),
            latent: value(&terms.latent),
            total: value(&terms.total),
        };
        let mut grads = terms.total.backward();
        let model_grads = GradientsParams::from_module(&mut grads, &self.model);
        let latent_grads = GradientsParams::from_module(&mut grads, &self.latents);
        let scale = c.schedule(self.step);
        self.model = self
            .model_optimizer
            .step(c.lr * scale, self.model.clone(), model_grads);
        self.latents =
            self.latent_optimizer
                .step(c.latent_lr * scale, self.latents.clone(), latent_grads);
        self.step += 1;
        report
    }
}
