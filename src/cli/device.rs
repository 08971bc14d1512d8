//! `--device`: where burn runs a command's network (training, inversion, decoding).

use anyhow::Result;
use burn::tensor::Device;

/// The `--device` flag, flattened into every command that runs the network.
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct DeviceArgs {
    /// Where the network runs: `cpu` (burn's flex backend and the decoder's own kernels), or
    /// `gpu` (burn's wgpu backend: a build with `--features wgpu` and a Vulkan, Metal or
    /// DirectX GPU).
    #[arg(id = "device", long = "device", value_name = "DEVICE", value_enum,
          default_value_t = DeviceArg::Cpu)]
    pub kind: DeviceArg,
}

impl DeviceArgs {
    /// The burn device, or why this binary has none of that kind.
    pub fn device(self) -> Result<Device> {
        self.kind.device()
    }
}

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
