//! The SPAGHETTI network in burn: configuration, part Gaussians, layers, losses.
//!
//! Architecture invariant: no IO and no SQL here; tensors and configs in, tensors out.

pub mod config;
pub mod decoder_op;
pub mod fast_decoder;
pub mod fused_decoder;
pub mod gaussians;
pub mod invert;
pub mod kernels;
pub mod layers;
pub mod losses;
pub mod metrics;
pub mod network;
pub mod train;

pub use config::{DecompositionKind, DisentangleSubsets, LossConfig, SpaghettiConfig};
pub use fast_decoder::{BLOCK_ROWS, FastDecoder, FoldedShape};
pub use invert::{Inversion, InversionConfig, InversionProgress, invert};
pub use layers::{BlendOutput, BlendSource, KeysValues};
pub use network::{Parts, Spaghetti, keep_bias, mask_bias};
