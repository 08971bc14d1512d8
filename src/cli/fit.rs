//! How meshes the model has not seen are fitted: the inversion flags shared by `invert`,
//! `eval inversion` and `bench invert` (defaults as `InversionConfig`).

use clap::Args;
use spaghetti::model::{InversionConfig, Precision};

/// The inversion's seed, stage lengths and, for experiments, its other settings.
#[derive(Args, Clone, Debug)]
pub struct FitArgs {
    /// Seed of the mesh's samples, the inversion's point subsets and any point draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Most steps of stage 1 (shape code on occupancy and the GMM loss).
    #[arg(long)]
    pub latent_steps: Option<usize>,
    /// Most steps of stage 2 (part tokens on occupancy and the GMM loss).
    #[arg(long)]
    pub part_steps: Option<usize>,
    /// Most steps of stage 3 (surface codes on occupancy, Gaussians fixed).
    #[arg(long)]
    pub code_steps: Option<usize>,
    /// Occupancy points per shape and step.
    #[arg(long)]
    pub occupancy_points: Option<usize>,
    /// Interior points per shape and step (GMM loss).
    #[arg(long)]
    pub interior_points: Option<usize>,
    /// Peak learning rate of stage 1.
    #[arg(long)]
    pub latent_lr: Option<f64>,
    /// Peak learning rate of stage 2.
    #[arg(long)]
    pub part_lr: Option<f64>,
    /// Peak learning rate of stage 3.
    #[arg(long)]
    pub code_lr: Option<f64>,
    /// Weight of the GMM loss beside occupancy (default: the model's training weight).
    #[arg(long)]
    pub gmm_weight: Option<f64>,
    /// Share of the occupancy points drawn from interior samples.
    #[arg(long)]
    pub occupancy_interior: Option<f64>,
    /// Steps a stage may go without improving before it stops (by default every stage runs
    /// to the end of its schedule).
    #[arg(long)]
    pub patience: Option<usize>,
    /// Training codes considered as starting points (0: the distribution's mean).
    #[arg(long)]
    pub candidates: Option<usize>,
    /// The decoder's products: bf16 (with f32 sums, where the CPU has AVX-512 BF16; f32
    /// elsewhere) or f32.
    #[arg(long, value_parser = parse_precision)]
    pub precision: Option<Precision>,
}

/// `f32` or `bf16`.
pub fn parse_precision(s: &str) -> Result<Precision, String> {
    match s {
        "f32" => Ok(Precision::F32),
        "bf16" => Ok(Precision::Bf16),
        _ => Err(format!("{s:?} is not a precision: f32 or bf16")),
    }
}

impl FitArgs {
    /// The inversion settings: the defaults, with what was given on the command line.
    pub fn config(&self) -> InversionConfig {
        let mut c = InversionConfig::new()
            .with_seed(self.seed)
            .with_stage_steps([self.latent_steps, self.part_steps, self.code_steps]);
        c.gmm_weight = self.gmm_weight.or(c.gmm_weight);
        c.patience = self.patience.or(c.patience);
        let set = |slot: &mut usize, v: Option<usize>| *slot = v.unwrap_or(*slot);
        set(&mut c.occupancy_points, self.occupancy_points);
        set(&mut c.interior_points, self.interior_points);
        set(&mut c.candidates, self.candidates);
        let set = |slot: &mut f64, v: Option<f64>| *slot = v.unwrap_or(*slot);
        set(&mut c.latent_lr, self.latent_lr);
        set(&mut c.part_lr, self.part_lr);
        set(&mut c.code_lr, self.code_lr);
        set(&mut c.occupancy_interior, self.occupancy_interior);
        c.precision = self.precision.unwrap_or(c.precision);
        c
    }
}
