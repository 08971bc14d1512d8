//! `--device`: where burn runs a command's training or inversion steps.

use anyhow::Result;
use burn::tensor::Device;

/// Devices for burn's tensors.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DeviceArg {
    /// burn's flex CPU backend (the decoder's own CPU kernels).
    Cpu,
    /// The default GPU adapter through burn's wgpu backend (cargo feature `wgpu`; Vulkan,
    /// Metal or DirectX).
    Gpu,
}

impl DeviceArg {
    /// The burn device, or why this binary has none of that kind.
    pub fn device(self) -> Result<Device> {
        match self {
            DeviceArg::Cpu => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            DeviceArg::Gpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(not(feature = "wgpu"))]
            DeviceArg::Gpu => {
                anyhow::bail!(
                    "--device gpu: this binary was built without the `wgpu` feature (cargo build --release --features wgpu)"
                )
            }
        }
    }
}
