//! The network's building blocks: the decomposition f_a, cross-attention blocks and the
//! occupancy decoder f_c.

use super::config::{DecompositionKind, SpaghettiConfig};
use burn::module::Module;
use burn::nn::transformer::{
    TransformerEncoder, TransformerEncoderConfig, TransformerEncoderInput,
};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor};

/// A pre-LayerNorm transformer encoder over a set (no positional encoding, no dropout).
pub fn set_transformer(
    d_model: usize,
    heads: usize,
    layers: usize,
    device: &Device,
) -> TransformerEncoder {
    TransformerEncoderConfig::new(d_model, 2 * d_model, heads, layers)
        .with_dropout(0.0)
        .with_norm_first(true)
        .with_activation(burn::nn::activation::ActivationConfig::Relu)
        .init(device)
}

/// f_a: shape code `z_a` to `m` part tokens `z_b`, then the intrinsic codes `s_j` and raw
/// Gaussian parameters `g_j`.
#[derive(Module, Debug)]
pub struct Decomposition {
    expand: Linear,
    mlp_hidden: Option<Linear>,
    mlp_out: Option<Linear>,
    transformer: Option<TransformerEncoder>,
    to_surface: Linear,
    to_gaussian: Linear,
    parts: usize,
    dim_h: usize,
}

impl Decomposition {
    /// Builds f_a from the config.
    pub fn new(c: &SpaghettiConfig, device: &Device) -> Self {
        let (mlp_hidden, mlp_out, transformer) = match c.decomposition {
            DecompositionKind::Mlp { hidden } => (
                Some(LinearConfig::new(c.dim_h, hidden).init(device)),
                Some(LinearConfig::new(hidden, c.dim_h).init(device)),
                None,
            ),
            DecompositionKind::Transformer { layers, heads } => (
                None,
                None,
                Some(set_transformer(c.dim_h, heads, layers, device)),
            ),
        };
        Self {
            expand: LinearConfig::new(c.dim_z, c.parts * c.dim_h).init(device),
            mlp_hidden,
            mlp_out,
            transformer,
            to_surface: LinearConfig::new(c.dim_h, c.dim_h).init(device),
            to_gaussian: LinearConfig::new(c.dim_h, 16).init(device),
            parts: c.parts,
            dim_h: c.dim_h,
        }
    }

    /// `z_a` `[B, dim_z]` to part tokens `[B, m, dim_h]`.
    pub fn tokens(&self, z_a: Tensor<2>) -> Tensor<3> {
        let b = z_a.dims()[0];
        let x = self
            .expand
            .forward(z_a)
            .reshape([b, self.parts, self.dim_h]);
        match (&self.mlp_hidden, &self.mlp_out, &self.transformer) {
            (Some(h), Some(o), _) => o.forward(relu(h.forward(x))),
            (_, _, Some(t)) => t.forward(TransformerEncoderInput::new(x)),
            _ => x,
        }
    }

    /// Part tokens to intrinsic codes `s` `[B, m, dim_h]` and raw Gaussians `[B, m, 16]`.
    pub fn project(&self, tokens: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        (
            self.to_surface.forward(tokens.clone()),
            self.to_gaussian.forward(tokens),
        )
    }
}

/// Keys and values of one cross-attention layer, computed once per shape: `[B, heads, m, dh]`.
#[derive(Clone, Debug)]
pub struct KeysValues {
    /// Keys.
    pub keys: Tensor<4>,
    /// Values.
    pub values: Tensor<4>,
}

/// One shape's keys and values (every layer) with its weight in a blended attention.
#[derive(Clone, Debug)]
pub struct BlendSource {
    /// Keys and values of every occupancy layer.
    pub kv: Vec<KeysValues>,
    /// Attention bias `[B, 1, 1, m]` (0 kept, very negative masked), if any.
    pub bias: Option<Tensor<4>>,
    /// Weight of this source (the weights of a blend sum to one).
    pub weight: f64,
}

/// Result of [`OccupancyDecoder::forward_blend`].
#[derive(Clone, Debug)]
pub struct BlendOutput {
    /// Occupancy logits `[B, N]`.
    pub logits: Tensor<2>,
    /// Attention per part summed over layers and heads `[B, N, m]`.
    pub attention: Tensor<3>,
}

/// One pre-LayerNorm cross-attention block: `x += Attn(LN(x), Z_c)`, `x += FFN(LN(x))`.
#[derive(Module, Debug)]
pub struct CrossAttentionBlock {
    pub(super) norm_attn: LayerNorm,
    pub(super) query: Linear,
    pub(super) key: Linear,
    pub(super) value: Linear,
    pub(super) out: Linear,
    pub(super) norm_ffn: LayerNorm,
    pub(super) ffn_in: Linear,
    pub(super) ffn_out: Linear,
    pub(super) heads: usize,
    index: usize,
}

impl CrossAttentionBlock {
    fn new(
        index: usize,
        d: usize,
        d_kv: usize,
        heads: usize,
        ffn_ratio: usize,
        device: &Device,
    ) -> Self {
        Self {
            norm_attn: LayerNormConfig::new(d).init(device),
            query: LinearConfig::new(d, d).with_bias(false).init(device),
            key: LinearConfig::new(d_kv, d).with_bias(false).init(device),
            value: LinearConfig::new(d_kv, d).with_bias(false).init(device),
            out: LinearConfig::new(d, d).init(device),
            norm_ffn: LayerNormConfig::new(d).init(device),
            ffn_in: LinearConfig::new(d, ffn_ratio * d).init(device),
            ffn_out: LinearConfig::new(ffn_ratio * d, d).init(device),
            heads,
            index,
        }
    }

    fn split_heads(&self, x: Tensor<3>) -> Tensor<4> {
        let [b, n, d] = x.dims();
        x.reshape([b, n, self.heads, d / self.heads])
            .swap_dims(1, 2)
    }

    /// Keys and values for the contextual part codes `[B, m, dim_h]`.
    pub fn keys_values(&self, parts: Tensor<3>) -> KeysValues {
        KeysValues {
            keys: self.split_heads(self.key.forward(parts.clone())),
            values: self.split_heads(self.value.forward(parts)),
        }
    }

    /// Attention weights over parts `[B, heads, N, m]` for queries `[B, N, d]`; `bias` `[B, 1,
    /// 1, m]` is 0 for kept parts and very negative for masked ones.
    pub fn attention(&self, x: Tensor<3>, kv: &KeysValues, bias: Option<Tensor<4>>) -> Tensor<4> {
        let q = self.split_heads(self.query.forward(self.norm_attn.forward(x)));
        let dh = q.dims()[3];
        let scores = q.matmul(kv.keys.clone().swap_dims(2, 3)) / (dh as f64).sqrt();
        let scores = match bias {
            Some(b) => scores + b,
            None => scores,
        };
        softmax(scores, 3)
    }

    /// Applies the block to queries `[B, N, d]`.
    pub fn forward(&self, x: Tensor<3>, kv: &KeysValues, bias: Option<Tensor<4>>) -> Tensor<3> {
        let [b, n, d] = x.dims();
        let weights = self.attention(x.clone(), kv, bias);
        let attended = weights
            .matmul(kv.values.clone())
            .swap_dims(1, 2)
            .reshape([b, n, d]);
        self.feed_forward(x + self.out.forward(attended))
    }

    fn feed_forward(&self, x: Tensor<3>) -> Tensor<3> {
        let h = self
            .ffn_out
            .forward(relu(self.ffn_in.forward(self.norm_ffn.forward(x.clone()))));
        x + h
    }

    /// Applies the block with attention blended over several shapes' keys and values
    /// (I-Attention): `sum_s w_s Attn(q, K_s, V_s)`. Also returns the blended attention weights
    /// summed over heads, `[B, N, m]` (every source must have the same `m`).
    pub fn forward_blend(&self, x: Tensor<3>, sources: &[BlendSource]) -> (Tensor<3>, Tensor<3>) {
        let [b, n, d] = x.dims();
        let mut attended: Option<Tensor<3>> = None;
        let mut weights_sum: Option<Tensor<3>> = None;
        for (source, kv) in sources.iter().map(|s| (s, &s.kv[self.index])) {
            let weights = self.attention(x.clone(), kv, source.bias.clone()) * source.weight;
            let heads_summed = weights.clone().sum_dim(1).squeeze_dim::<3>(1);
            let a = weights
                .matmul(kv.values.clone())
                .swap_dims(1, 2)
                .reshape([b, n, d]);
            attended = Some(match attended {
                Some(t) => t + a,
                None => a,
            });
            weights_sum = Some(match weights_sum {
                Some(t) => t + heads_summed,
                None => heads_summed,
            });
        }
        let attended = attended.expect("at least one blend source");
        let x = self.feed_forward(x + self.out.forward(attended));
        (x, weights_sum.expect("at least one blend source"))
    }
}

/// f_c: occupancy logits of query points given contextual part codes.
#[derive(Module, Debug)]
pub struct OccupancyDecoder {
    pub(super) encoding: Linear,
    pub(super) blocks: Vec<CrossAttentionBlock>,
    pub(super) head: Vec<Linear>,
    pub(super) head_skip: Option<usize>,
    pub(super) frequency: f64,
}

impl OccupancyDecoder {
    /// Builds f_c from the config.
    pub fn new(c: &SpaghettiConfig, device: &Device) -> Self {
        let d = c.d_pe;
        let siren = Initializer::Uniform {
            min: -1.0 / 3.0,
            max: 1.0 / 3.0,
        };
        let encoding = LinearConfig::new(3, d - 3)
            .with_initializer(siren)
            .init(device);
        let blocks = (0..c.occupancy_layers)
            .map(|i| {
                CrossAttentionBlock::new(i, d, c.dim_h, c.occupancy_heads, c.ffn_ratio, device)
            })
            .collect();
        let input = 2 * d;
        let mut head = Vec::new();
        let mut width = input;
        for (i, &h) in c.head_hidden.iter().enumerate() {
            let extra = if c.head_skip == Some(i) { input } else { 0 };
            head.push(LinearConfig::new(width + extra, h).init(device));
            width = h;
        }
        head.push(LinearConfig::new(width, 1).init(device));
        Self {
            encoding,
            blocks,
            head,
            head_skip: c.head_skip,
            frequency: c.pe_frequency,
        }
    }

    /// The device the decoder's weights are on.
    pub fn device(&self) -> Device {
        self.encoding.weight.device()
    }

    /// `PE(x) = [x, sin(f (W x + b))]`: `[B, N, 3]` to `[B, N, d_pe]`.
    pub fn encode(&self, points: Tensor<3>) -> Tensor<3> {
        let waves = (self.encoding.forward(points.clone()) * self.frequency).sin();
        Tensor::cat(vec![points, waves], 2)
    }

    /// Keys and values of every layer, computed once per shape.
    pub fn keys_values(&self, parts: Tensor<3>) -> Vec<KeysValues> {
        self.blocks
            .iter()
            .map(|b| b.keys_values(parts.clone()))
            .collect()
    }

    /// The cross-attention blocks (for attention read-outs and interpolation).
    pub fn blocks(&self) -> &[CrossAttentionBlock] {
        &self.blocks
    }

    /// Occupancy logits `[B, N]` for points `[B, N, 3]`.
    pub fn forward(
        &self,
        points: Tensor<3>,
        kv: &[KeysValues],
        bias: Option<Tensor<4>>,
    ) -> Tensor<2> {
        let pe = self.encode(points);
        let mut x = pe.clone();
        for (block, kv) in self.blocks.iter().zip(kv) {
            x = block.forward(x, kv, bias.clone());
        }
        self.head_logits(pe, x)
    }

    /// Occupancy logits `[B, N]` with every layer's attention blended over `sources`
    /// (I-Attention), and the part that receives the most attention per point (summed over
    /// layers and heads) as `[B, N, m]` attention totals.
    pub fn forward_blend(&self, points: Tensor<3>, sources: &[BlendSource]) -> BlendOutput {
        let pe = self.encode(points);
        let mut x = pe.clone();
        let mut attention: Option<Tensor<3>> = None;
        for block in &self.blocks {
            let (next, a) = block.forward_blend(x, sources);
            x = next;
            attention = Some(match attention {
                Some(t) => t + a,
                None => a,
            });
        }
        BlendOutput {
            logits: self.head_logits(pe, x),
            attention: attention.expect("at least one occupancy layer"),
        }
    }

    /// The head MLP on `concat(PE(x), x_T)`: `[B, N]` logits.
    pub fn head_logits(&self, pe: Tensor<3>, x: Tensor<3>) -> Tensor<2> {
        let [b, n, _] = pe.dims();
        let input = Tensor::cat(vec![pe, x], 2);
        let mut h = input.clone();
        let last = self.head.len() - 1;
        for (i, layer) in self.head.iter().enumerate() {
            if self.head_skip == Some(i) {
                h = Tensor::cat(vec![h, input.clone()], 2);
            }
            h = layer.forward(h);
            if i < last {
                h = relu(h);
            }
        }
        h.reshape([b, n])
    }
}
