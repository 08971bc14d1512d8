//! The SPAGHETTI network: decomposition into parts, mixing, and occupancy.

use super::config::SpaghettiConfig;
use super::decoder::Chunking;
use super::decoder_op::FrozenDecoder;
use super::gaussians::GaussianSet;
use super::kernels::Precision;
use super::layers::{Decomposition, OccupancyDecoder, set_transformer};
use burn::module::Module;
use burn::nn::transformer::{TransformerEncoder, TransformerEncoderInput};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

/// A shape as parts: intrinsic codes and Gaussians.
#[derive(Clone, Debug)]
pub struct Parts {
    /// Intrinsic surface codes `s_j`: `[B, m, dim_h]`.
    pub codes: Tensor<3>,
    /// Extrinsic Gaussians (m per shape).
    pub gaussians: GaussianSet,
}

/// The network (f_a, f_b, f_c).
#[derive(Module, Debug)]
pub struct Spaghetti {
    decomposition: Decomposition,
    gaussian_embedding: Linear,
    center_embedding: Option<Linear>,
    mixing: Option<TransformerEncoder>,
    occupancy: OccupancyDecoder,
    symmetric: bool,
    center_frequencies: usize,
}

/// Per-part attention bias for a keep mask: `keep` `[B, m]` (1 keep, 0 drop) to `[B, m]` with 0
/// for kept parts and -1e9 for dropped ones.
pub fn keep_bias(keep: Tensor<2>) -> Tensor<2> {
    (keep - 1.0) * 1e9
}

/// [`keep_bias`] shaped `[B, 1, 1, m]` for the generic layers' attention scores.
pub fn mask_bias(keep: Tensor<2>) -> Tensor<4> {
    let [b, m] = keep.dims();
    keep_bias(keep).reshape([b, 1, 1, m])
}

impl Spaghetti {
    /// Builds the network with fresh weights (the config must pass
    /// [`SpaghettiConfig::validate`]).
    pub fn new(c: &SpaghettiConfig, device: &Device) -> Self {
        debug_assert!(c.validate().is_ok(), "invalid config: {:?}", c.validate());
        Self {
            decomposition: Decomposition::new(c, device),
            gaussian_embedding: LinearConfig::new(16, c.dim_h).init(device),
            center_embedding: (c.center_frequencies > 0)
                .then(|| LinearConfig::new(6 * c.center_frequencies, c.dim_h).init(device)),
            mixing: c
                .mixing
                .then(|| set_transformer(c.dim_h, c.mixing_heads, c.mixing_layers, device)),
            occupancy: OccupancyDecoder::new(c, device),
            symmetric: c.symmetric,
            center_frequencies: c.center_frequencies,
        }
    }

    /// f_a: shape codes `[B, dim_z]` to parts.
    pub fn decompose(&self, z_a: Tensor<2>) -> Parts {
        self.parts_from_tokens(self.tokens(z_a))
    }

    /// f_a's part tokens `z_b` `[B, m, dim_h]` for shape codes `[B, dim_z]`.
    pub fn tokens(&self, z_a: Tensor<2>) -> Tensor<3> {
        self.decomposition.tokens(z_a)
    }

    /// Part tokens `z_b` `[B, m, dim_h]` (the inversion's second-stage variables) to parts.
    pub fn parts_from_tokens(&self, tokens: Tensor<3>) -> Parts {
        let (codes, raw) = self.decomposition.project(tokens);
        let gaussians = if self.symmetric {
            let m = raw.dims()[1];
            GaussianSet::from_raw(raw.narrow(1, 0, m / 2)).with_mirror()
        } else {
            GaussianSet::from_raw(raw)
        };
        Parts { codes, gaussians }
    }

    /// f_b: contextual part codes `[B, m, dim_h]` from codes and (possibly edited) Gaussians.
    /// The Gaussians enter detached, so they learn only from the GMM loss. `keep` `[B, m]`
    /// masks parts out of the mixing attention.
    pub fn mix(
        &self,
        codes: Tensor<3>,
        gaussians: &GaussianSet,
        keep: Option<Tensor<2>>,
    ) -> Tensor<3> {
        let g = gaussians.detach();
        let mut x = codes + self.gaussian_embedding.forward(g.canonical());
        if let Some(embed) = &self.center_embedding {
            x = x + embed.forward(self.center_features(g.mu));
        }
        match &self.mixing {
            Some(t) => {
                let mut input = TransformerEncoderInput::new(x);
                if let Some(keep) = keep {
                    input = input.mask_pad(keep.lower_elem(0.5));
                }
                t.forward(input)
            }
            None => x,
        }
    }

    /// Sine and cosine features of the centres at `center_frequencies` octaves: `[B, m, 6F]`.
    fn center_features(&self, mu: Tensor<3>) -> Tensor<3> {
        let mut feats = Vec::with_capacity(2 * self.center_frequencies);
        for k in 0..self.center_frequencies {
            let scaled = mu.clone() * (std::f64::consts::PI * f64::from(1u32 << k));
            feats.push(scaled.clone().sin());
            feats.push(scaled.cos());
        }
        Tensor::cat(feats, 2)
    }

    /// f_c: occupancy logits `[B, N]` at points `[B, N, 3]` for contextual codes
    /// `[B, m, dim_h]`; `keep` `[B, m]` masks parts out of the attention. On the CPU backend
    /// this is one fused operation with a hand-written backward pass (`decoder_op`), its rows
    /// cut into tasks as `chunking` says (training: [`Chunking::Fixed`]; inversion and
    /// evaluation: [`Chunking::Balanced`]) and its products computed at `precision`.
    pub fn occupancy(
        &self,
        points: Tensor<3>,
        contextual: Tensor<3>,
        keep: Option<Tensor<2>>,
        chunking: Chunking,
        precision: Precision,
    ) -> Tensor<2> {
        if super::decoder_op::supported(&points.device()) {
            let bias = keep.map(keep_bias);
            self.occupancy
                .forward_fused(points, contextual, bias, chunking, precision)
        } else {
            let kv = self.occupancy.keys_values(contextual);
            self.occupancy.forward(points, &kv, keep.map(mask_bias))
        }
    }

    /// Whether the parts come in mirror pairs (part `j`'s twin is `j + m/2`).
    pub fn symmetric(&self) -> bool {
        self.symmetric
    }

    /// The occupancy decoder (for attention read-outs).
    pub fn decoder(&self) -> &OccupancyDecoder {
        &self.occupancy
    }

    /// f_c of this network frozen at `precision` for many steps on `device` (inversion): on
    /// the CPU backend its weights are made ready once instead of at every step.
    pub fn frozen_occupancy(&self, precision: Precision, device: &Device) -> FrozenOccupancy<'_> {
        FrozenOccupancy {
            model: self,
            precision,
            fused: super::decoder_op::supported(device).then(|| self.occupancy.frozen(precision)),
        }
    }
}

/// [`Spaghetti::occupancy`] of a frozen network, differentiable in the codes alone.
pub struct FrozenOccupancy<'a> {
    model: &'a Spaghetti,
    precision: Precision,
    /// The fused decoder's weights, on the CPU backend.
    fused: Option<FrozenDecoder>,
}

impl FrozenOccupancy<'_> {
    /// Occupancy logits `[B, N]` at points `[B, N, 3]` for contextual codes `[B, m, dim_h]`,
    /// rows cut into tasks as `chunking` says.
    pub fn occupancy(
        &self,
        points: Tensor<3>,
        contextual: Tensor<3>,
        chunking: Chunking,
    ) -> Tensor<2> {
        match &self.fused {
            Some(decoder) => decoder.forward(points, contextual, chunking),
            None => (self.model).occupancy(points, contextual, None, chunking, self.precision),
        }
    }
}
