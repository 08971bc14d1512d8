//! `spaghetti bench ...`: our kernels side by side with their peers, in one run.

use anyhow::Result;
use clap::Subcommand;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Fast winding number against libigl's `fast_winding_number`.
    Winding,
    /// Marching cubes against scikit-image's `marching_cubes`.
    Mcubes,
}

pub fn run(_command: BenchCommand) -> Result<()> {
    anyhow::bail!("benchmarks are not built yet")
}
