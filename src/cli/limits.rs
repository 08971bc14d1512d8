//! The budget flags (`--max-resolution`, `--max-memory-mb`, `--max-shapes`) shared by every
//! command that extracts, samples or makes shapes, and value parsers that refuse what no
//! command can use (NaN, infinities).

use clap::Args;
use spaghetti::limits::{Budget, Limit};

/// What one command or job may use (see `spaghetti::limits`).
#[derive(Args, Clone, Debug)]
pub struct BudgetArgs {
    /// Most cells per axis of an extracted mesh's grid.
    #[arg(long, default_value_t = Budget::default().max_resolution,
          value_parser = clap::value_parser!(u32).range(2..))]
    pub max_resolution: u32,
    /// Most MiB of one grid or buffer (checked before it is allocated).
    #[arg(long, default_value_t = Budget::default().max_memory >> 20,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_memory_mb: u64,
    /// Most shapes one call makes (generate, invert).
    #[arg(long, default_value_t = Budget::default().max_shapes,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_shapes: u64,
}

impl BudgetArgs {
    /// The budget, with the job-only limits at their defaults.
    pub fn budget(&self) -> Budget {
        Budget {
            max_resolution: self.max_resolution,
            max_memory: self.max_memory_mb.saturating_mul(1 << 20),
            max_shapes: self.max_shapes,
            ..Budget::default()
        }
    }

    /// Refuses `count` shapes above the budget.
    pub fn check_shapes(&self, what: &str, count: usize) -> anyhow::Result<()> {
        Ok(self.budget().check(Limit::Shapes, what, count as u64)?)
    }
}

/// A finite `f64` (clap value parser).
pub fn finite_f64(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("{s} is not a finite number"))
    }
}

/// A finite `f32` (clap value parser): finite as an `f64` and after the narrowing too.
pub fn finite_f32(s: &str) -> Result<f32, String> {
    let x = finite_f64(s)? as f32;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("{s} is too large for a 32-bit number"))
    }
}

/// A finite `f32` of at least 0 (clap value parser).
pub fn finite_non_negative_f32(s: &str) -> Result<f32, String> {
    let x = finite_f32(s)?;
    if x >= 0.0 {
        Ok(x)
    } else {
        Err(format!("{s} must be at least 0"))
    }
}

/// A fraction in `[0, 1)` (clap value parser).
pub fn fraction_f32(s: &str) -> Result<f32, String> {
    let x = finite_f32(s)?;
    if (0.0..1.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{s} must lie in [0, 1)"))
    }
}

/// A preview size in `render::SIZES` (clap value parser).
pub fn preview_size(s: &str) -> Result<u32, String> {
    let range = spaghetti::render::SIZES;
    let x: u32 = s.parse().map_err(|e| format!("{e}"))?;
    if range.contains(&x) {
        Ok(x)
    } else {
        Err(format!(
            "{x} pixels: a preview is {} to {} pixels wide",
            range.start(),
            range.end()
        ))
    }
}
