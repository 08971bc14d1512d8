//! The SPAGHETTI network in burn: configuration, part Gaussians, layers, losses.
//!
//! Architecture invariant: no IO and no SQL here; tensors and configs in, tensors out.

pub mod config;
pub mod decoder;
pub mod decoder_op;
pub mod gaussians;
pub mod invert;
pub mod kernels;
pub mod layers;
pub mod losses;
pub mod metrics;
pub mod network;
pub mod train;

pub use config::{DecompositionKind, DisentangleSubsets, LossConfig, SpaghettiConfig};
pub use decoder::{BLOCK_ROWS, Decoder, FoldedShape};
pub use invert::{Inversion, InversionConfig, InversionProgress, invert};
pub use kernels::Precision;
pub use layers::{BlendOutput, BlendSource, KeysValues};
pub use network::{Parts, Spaghetti, keep_bias, mask_bias};
