//! Inversion of shapes the model has not seen: the paper's two stages (section 3.7), then a
//! third that refines the surface codes alone.
//!
//! Stage 1 optimises the shape codes `z_a` on the GMM likelihood of interior points (f_a
//! frozen), so the Gaussians land on the shape. Stage 2 optimises the part tokens `z_b`
//! directly on occupancy plus the GMM loss with the whole network frozen; a token carries its
//! part's Gaussian and surface code together. Stage 3 keeps the Gaussians and optimises the
//! surface codes `s_j` on occupancy alone: freed from the projection that ties them to the
//! Gaussians, they fit unseen chairs better in less time than more stage-2 steps (docs/experiments.md,
//! "Editing"). The network stays frozen throughout. Each stage stops early once its loss
//! stops improving. Works on a batch of shapes at once.

use super::decoder::Chunking;
use super::gaussians::GaussianSet;
use super::kernels::Precision;
use super::losses::bce_with_logits;
use super::network::{Parts, Spaghetti};
use super::train::{BatchSizes, sample_batch};
use crate::data::samples::ShapeSamples;
use crate::geometry::SeededRng;
use burn::config::Config;
use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use std::ops::ControlFlow;

/// Step counts, rates and stopping rule of an inversion.
#[derive(Config, Debug)]
pub struct InversionConfig {
    /// Most steps of stage 1 (shape codes on the GMM loss; 20, 50 and 100 fit unseen chairs
    /// alike after stage 2: docs/experiments.md, "Editing").
    #[config(default = 50)]
    pub latent_steps: usize,
    /// Most steps of stage 2 (part tokens on occupancy and GMM). 350 fit unseen chairs,
    /// tables and lamps as well as 500 did, in about 18% less time (docs/experiments.md,
    /// "Shorter stage 2").
    #[config(default = 350)]
    pub part_steps: usize,
    /// Most steps of stage 3 (surface codes on occupancy, Gaussians fixed). Run to the end
    /// at `code_lr` 2e-2, 800 fit unseen shapes of all four categories better than the 300 or
    /// so that stopping on the plateau took (docs/experiments.md, "Stage 3 to the end of its
    /// schedule").
    #[config(default = 800)]
    pub code_steps: usize,
    /// Peak learning rate of stage 1.
    #[config(default = 3e-3)]
    pub latent_lr: f64,
    /// Peak learning rate of stage 2.
    #[config(default = 1e-2)]
    pub part_lr: f64,
    /// Peak learning rate of stage 3.
    #[config(default = 2e-2)]
    pub code_lr: f64,
    /// Linear warm-up steps of each stage.
    #[config(default = 10)]
    pub warmup: usize,
    /// After the warm-up the learning rate follows a cosine from its peak down to this
    /// fraction of it at the stage's last step.
    #[config(default = 0.05)]
    pub final_lr_fraction: f64,
    /// Occupancy points per shape and step (many small steps fit better than few large ones
    /// for the same work: docs/experiments.md, "Editing").
    #[config(default = 300)]
    pub occupancy_points: usize,
    /// Interior points per shape and step.
    #[config(default = 1000)]
    pub interior_points: usize,
    /// Whether stage 1 also fits occupancy (as in training) besides the GMM likelihood; the
    /// GMM term then carries `gmm_weight`.
    #[config(default = true)]
    pub latent_occupancy: bool,
    /// Weight of the GMM loss beside occupancy (stage 2, and stage 1 with
    /// `latent_occupancy`); `None`: 1, as in the design notes' total loss
    /// (`edit::ShapeModel::invert` fills in the weight its model was trained with).
    #[config(default = "None")]
    pub gmm_weight: Option<f64>,
    /// Share of the occupancy points drawn from the interior samples (see
    /// [`TrainConfig::occupancy_interior`](super::train::TrainConfig)). 0 by default whatever
    /// the model was trained with: inversion is judged by the exact occupancy everywhere, and
    /// interior points make the fit fuller than the shape.
    #[config(default = 0.0)]
    pub occupancy_interior: f64,
    /// Weight of the shape-code regulariser in stage 1.
    #[config(default = 1e-4)]
    pub latent_weight: f64,
    /// With `Some(n)`, a stage stops after `n` steps without a relative improvement of
    /// `min_improvement` in its smoothed loss; `None` runs every stage to the end of its
    /// schedule. Off by default: stopping stage 3 on the plateau (patience 100 stopped it after
    /// about 300 of 500 steps) cost fit at every length measured (docs/experiments.md,
    /// "Stage 3 to the end of its schedule").
    #[config(default = "None")]
    pub patience: Option<usize>,
    /// Steps every stage takes before it may stop early (with a `patience`).
    #[config(default = 100)]
    pub min_steps: usize,
    /// Relative improvement that resets the patience counter.
    #[config(default = 1e-3)]
    pub min_improvement: f64,
    /// How the decoder's large products are computed ([`Precision`]; bf16 products fit
    /// unseen shapes as well as f32 ones in less time: docs/experiments.md, "bf16 products").
    #[config(default = "Precision::Bf16")]
    pub precision: Precision,
    /// Seed of the point subsets drawn each step.
    #[config(default = 0)]
    pub seed: u64,
    /// Training shape codes considered as each shape's starting point (those whose Gaussians
    /// explain its interior points best; the one whose occupancy fits best is taken); 0 starts
    /// every shape from the mean of the latent distribution. Used by the caller that holds the
    /// latent table (`edit::ShapeModel::invert`).
    #[config(default = 4)]
    pub candidates: usize,
}

impl InversionConfig {
    /// This config with the most steps of the stages given (latent, part, code) replaced; `None`
    /// keeps a stage's.
    pub fn with_stage_steps(mut self, steps: [Option<usize>; 3]) -> Self {
        let stages = [
            &mut self.latent_steps,
            &mut self.part_steps,
            &mut self.code_steps,
        ];
        for (stage, n) in stages.into_iter().zip(steps) {
            if let Some(n) = n {
                *stage = n;
            }
        }
        self
    }

    /// Most steps of all three stages together.
    pub fn total_steps(&self) -> usize {
        self.latent_steps + self.part_steps + self.code_steps
    }

    /// Where `p` stands among `total_steps` times the shapes before it: the most steps of
    /// the shapes and stages before it plus its own steps taken (for progress bars).
    pub fn position(&self, p: &InversionProgress) -> usize {
        let before = [0, self.latent_steps, self.latent_steps + self.part_steps];
        p.shape * self.total_steps() + before[usize::from(p.stage.clamp(1, 3) - 1)] + p.step + 1
    }
}

/// Progress of a running inversion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InversionProgress {
    /// 1 (shape codes), 2 (part tokens) or 3 (surface codes).
    pub stage: u8,
    /// Step within the stage.
    pub step: usize,
    /// Most steps of the stage.
    pub steps: usize,
    /// Loss of this step (mean over the batch).
    pub loss: f32,
    /// Which shape of a list inverted one at a time (`edit::ShapeModel::invert`); 0 for a
    /// batch inverted together.
    pub shape: usize,
}

/// What an inversion produced.
#[derive(Clone, Debug)]
pub struct Inversion {
    /// The fitted parts (detached), one row per shape.
    pub parts: Parts,
    /// Steps taken in each stage.
    pub steps: [usize; 3],
    /// Final smoothed loss of each stage.
    pub losses: [f32; 3],
}

#[derive(Module, Debug)]
struct ShapeCodes {
    value: Param<Tensor<2>>,
}

#[derive(Module, Debug)]
struct PartTokens {
    value: Param<Tensor<3>>,
}

#[derive(Module, Debug)]
struct SurfaceCodes {
    value: Param<Tensor<3>>,
}

/// Tracks a smoothed loss and says when it has stopped improving.
struct Plateau {
    best: f64,
    smoothed: Option<f64>,
    since_best: usize,
    patience: Option<usize>,
    min_improvement: f64,
}

impl Plateau {
    fn new(c: &InversionConfig) -> Self {
        Self {
            best: f64::INFINITY,
            smoothed: None,
            since_best: 0,
            patience: c.patience,
            min_improvement: c.min_improvement,
        }
    }

    /// Records a loss; true once the stage should stop (never without a patience). Improvement
    /// is measured against the best loss's magnitude, since a stage's loss may be negative (the
    /// GMM term).
    fn update(&mut self, loss: f64) -> bool {
        let s = self.smoothed.map_or(loss, |s| 0.95 * s + 0.05 * loss);
        self.smoothed = Some(s);
        if !self.best.is_finite() || self.best - s > self.min_improvement * self.best.abs() {
            self.best = s;
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        self.patience.is_some_and(|p| self.since_best >= p)
    }
}

/// The learning-rate factor of `step` of a stage of `steps`: a linear warm-up, then a cosine
/// down to `c.final_lr_fraction`.
fn schedule(step: usize, steps: usize, c: &InversionConfig) -> f64 {
    let warm = ((step + 1) as f64 / c.warmup.max(1) as f64).min(1.0);
    let t = step as f64 / steps.max(1) as f64;
    let f = c.final_lr_fraction;
    warm * (f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
}

/// One stage: Adam on `vars` with a warm-up and cosine decay ([`schedule`]), reporting every step, until `steps` or a
/// plateau after `min_steps`. Returns the variables, the steps taken and the smoothed loss.
fn optimise<M: Module>(
    mut vars: M,
    stage: u8,
    steps: usize,
    lr: f64,
    c: &InversionConfig,
    progress: &mut impl FnMut(InversionProgress) -> ControlFlow<()>,
    mut loss: impl FnMut(&M) -> Tensor<1>,
) -> (M, usize, f32) {
    let mut optimizer = AdamConfig::new().init();
    let mut plateau = Plateau::new(c);
    let mut taken = 0;
    for step in 0..steps {
        let l = loss(&vars);
        let value = l.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(l.backward(), &vars);
        vars = optimizer.step(lr * schedule(step, steps, c), vars, grads);
        taken = step + 1;
        let flow = progress(InversionProgress {
            stage,
            step,
            steps,
            loss: value,
            shape: 0,
        });
        if flow.is_break() {
            break;
        }
        if plateau.update(f64::from(value)) && taken >= c.min_steps {
            break;
        }
    }
    (vars, taken, plateau.smoothed.unwrap_or(f64::NAN) as f32)
}

/// Inverts `shapes` (their prepared samples) starting from the shape codes `starts` (one row of
/// `dim_z` per shape, row-major: e.g. the mean of the fitted latent distribution, or a nearby
/// training code). `device` must have autodiff; `model` is
/// frozen. `progress` is called after every step; when it breaks, the current stage ends and
/// each later one stops after its first step (callers that cancel discard the result).
pub fn invert(
    model: &Spaghetti,
    starts: &[f32],
    shapes: &[ShapeSamples],
    c: &InversionConfig,
    device: &Device,
    mut progress: impl FnMut(InversionProgress) -> ControlFlow<()>,
) -> Inversion {
    let model = model.clone().no_grad();
    let gmm_weight = c.gmm_weight.unwrap_or(1.0);
    let b = shapes.len();
    let all: Vec<usize> = (0..b).collect();
    let mut rng = SeededRng::new(c.seed ^ 0x1a7e);
    let sizes = BatchSizes {
        occupancy: c.occupancy_points,
        interior: c.interior_points,
        occupancy_interior: c.occupancy_interior,
    };
    assert_eq!(starts.len() % b.max(1), 0, "one start code per shape");
    // The frozen network's occupancy logits, rows cut to keep every core busy.
    let frozen = model.frozen_occupancy(c.precision, device);
    let decode = |points: Tensor<3>, contextual: Tensor<3>| {
        frozen.occupancy(points, contextual, Chunking::Balanced)
    };
    let codes = ShapeCodes {
        value: Param::from_tensor(Tensor::from_data(
            TensorData::new(starts.to_vec(), [b, starts.len() / b.max(1)]),
            device,
        )),
    };
    let (codes, latent_steps, stage1) = optimise(
        codes,
        1,
        c.latent_steps,
        c.latent_lr,
        c,
        &mut progress,
        |codes: &ShapeCodes| {
            let sizes = BatchSizes {
                occupancy: if c.latent_occupancy {
                    sizes.occupancy
                } else {
                    1
                },
                ..sizes
            };
            let batch = sample_batch(shapes, &all, sizes, &mut rng, device);
            let z = codes.value.val();
            let parts = model.decompose(z.clone());
            let gmm = parts
                .gaussians
                .negative_log_likelihood_expanded(batch.interior);
            let loss = gmm + z.powi_scalar(2).sum_dim(1).sqrt().mean() * c.latent_weight;
            if !c.latent_occupancy {
                return loss;
            }
            let contextual = model.mix(parts.codes, &parts.gaussians, None);
            loss * gmm_weight + bce_with_logits(decode(batch.points, contextual), batch.labels)
        },
    );

    let tokens = PartTokens {
        value: Param::from_tensor(model.tokens(codes.value.val().detach()).detach()),
    };
    let (tokens, part_steps, stage2) = optimise(
        tokens,
        2,
        c.part_steps,
        c.part_lr,
        c,
        &mut progress,
        |tokens: &PartTokens| {
            let batch = sample_batch(shapes, &all, sizes, &mut rng, device);
            let parts = model.parts_from_tokens(tokens.value.val());
            let gmm = parts
                .gaussians
                .negative_log_likelihood_expanded(batch.interior)
                * gmm_weight;
            let contextual = model.mix(parts.codes, &parts.gaussians, None);
            bce_with_logits(decode(batch.points, contextual), batch.labels) + gmm
        },
    );
    let parts = model.parts_from_tokens(tokens.value.val().detach());
    let gaussians = GaussianSet::detach(&parts.gaussians);
    let codes = SurfaceCodes {
        value: Param::from_tensor(parts.codes.detach()),
    };
    let occupancy_only = BatchSizes {
        interior: 0,
        ..sizes
    };
    let (codes, code_steps, stage3) = optimise(
        codes,
        3,
        c.code_steps,
        c.code_lr,
        c,
        &mut progress,
        |codes: &SurfaceCodes| {
            let batch = sample_batch(shapes, &all, occupancy_only, &mut rng, device);
            let contextual = model.mix(codes.value.val(), &gaussians, None);
            bce_with_logits(decode(batch.points, contextual), batch.labels)
        },
    );
    Inversion {
        parts: Parts {
            codes: codes.value.val().detach(),
            gaussians,
        },
        steps: [latent_steps, part_steps, code_steps],
        losses: [stage1, stage2, stage3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plateau() -> Plateau {
        Plateau::new(&InversionConfig::new().with_patience(Some(5)))
    }

    #[test]
    fn a_falling_negative_loss_is_an_improvement_and_a_flat_one_a_plateau() {
        let mut p = plateau();
        for i in 0..50 {
            assert!(!p.update(-1.0 - 0.1 * f64::from(i)), "still falling at {i}");
        }
        let mut flat = plateau();
        let stopped = (0..50).position(|_| flat.update(-2.0));
        assert_eq!(stopped, Some(5), "a constant loss stops after the patience");
    }

    #[test]
    fn without_a_patience_no_loss_stops_a_stage() {
        let mut p = Plateau::new(&InversionConfig::new());
        assert!((0..500).all(|_| !p.update(1.0)), "a flat loss ran on");
    }

    #[test]
    fn a_rising_negative_loss_stops() {
        let mut p = plateau();
        let stopped = (0..50).position(|i| p.update(-2.0 + 0.01 * f64::from(i)));
        assert_eq!(stopped, Some(5));
    }

    #[test]
    fn stage_steps_replace_only_the_stages_given() {
        let c = InversionConfig::new().with_stage_steps([Some(7), None, Some(0)]);
        let d = InversionConfig::new();
        assert_eq!(
            [c.latent_steps, c.part_steps, c.code_steps],
            [7, d.part_steps, 0]
        );
    }

    #[test]
    fn positions_run_through_all_three_stages_of_every_shape() {
        let c = InversionConfig::new()
            .with_latent_steps(2)
            .with_part_steps(3)
            .with_code_steps(4);
        let at = |shape, stage, step| {
            c.position(&InversionProgress {
                stage,
                step,
                steps: 0,
                loss: 0.0,
                shape,
            })
        };
        assert_eq!(c.total_steps(), 9);
        assert_eq!(
            [
                at(0, 1, 0),
                at(0, 1, 1),
                at(0, 2, 0),
                at(0, 3, 0),
                at(0, 3, 3)
            ],
            [1, 2, 3, 6, 9]
        );
        assert_eq!([at(1, 1, 0), at(2, 3, 3)], [10, 27]);
    }
}
