//! A specialised inference path for the occupancy decoder f_c: the same function as
//! [`OccupancyDecoder::forward_blend`], on plain row-major `f32` buffers with direct GEMM calls.
//!
//! Per shape, the query projection is folded into the keys and the output projection into the
//! values (there are only m keys per head): `softmax(LN(x) W_q K_h^T / sqrt(d_h)) V_h W_o,h`
//! becomes `softmax(LN(x) M_h) U_h` with `M_h = W_q,h K_h^T / sqrt(d_h)` (`d x m`) and
//! `U_h = V_h W_o,h` (`m x d`). All heads (and all shapes of an attention blend, with their
//! weights folded into `U`) go through one product each way, so a layer costs `2 d (H m)` plus
//! the feed-forward block per query instead of `4 d^2`. No autodiff, no tensor bookkeeping;
//! layer norms, the sine encoding and the per-head softmax run fused over each row.

use super::kernels::{
    add_rows, dispatch_simd, fast_sin, fast_softmax_in_place, join_columns, matmul, relu_in_place,
    row_statistics,
};
use super::layers::OccupancyDecoder;
use burn::module::Param;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::Tensor;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 weights")
}

/// Rows evaluated together through all layers (measured: 256 keeps a block's activations in
/// the L2 cache on the development machine; 4096 was 1.4x slower at the paper's sizes).
/// Callers that spread points over threads split them at multiples of it, so a point's value
/// never depends on how a batch was split.
pub const BLOCK_ROWS: usize = 256;

/// A linear layer `y = x W + b` with `W` row-major `[input, output]`.
#[derive(Clone, Debug)]
struct Dense {
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
    input: usize,
    output: usize,
}

impl Dense {
    fn new(l: &Linear) -> Self {
        let [input, output] = l.weight.val().dims();
        Self {
            weight: values(l.weight.val()),
            bias: l.bias.as_ref().map(|b: &Param<Tensor<1>>| values(b.val())),
            input,
            output,
        }
    }

    /// `out = x W + b` for `rows` rows of `x`.
    #[inline(always)]
    fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.resize(rows * self.output, 0.0);
        if let Some(b) = &self.bias {
            for row in out.chunks_exact_mut(self.output) {
                row.copy_from_slice(b);
            }
            matmul(out, x, &self.weight, rows, self.input, self.output, true);
        } else {
            matmul(out, x, &self.weight, rows, self.input, self.output, false);
        }
    }
}

#[derive(Clone, Debug)]
struct Norm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

impl Norm {
    fn new(n: &LayerNorm) -> Self {
        let gamma = values(n.gamma.val());
        let beta = n
            .beta
            .as_ref()
            .map_or_else(|| vec![0.0; gamma.len()], |b| values(b.val()));
        Self { gamma, beta }
    }

    #[inline(always)]
    fn forward(&self, x: &[f32], out: &mut Vec<f32>) {
        let d = self.gamma.len();
        out.resize(x.len(), 0.0);
        for (row, o) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let (mean, inv) = row_statistics(row);
            for (((o, &v), &g), &b) in o.iter_mut().zip(row).zip(&self.gamma).zip(&self.beta) {
                *o = (v - mean) * inv * g + b;
            }
        }
    }
}

#[derive(Clone, Debug)]
struct Block {
    norm_attn: Norm,
    query: Dense,
    key: Dense,
    value: Dense,
    out: Dense,
    norm_ffn: Norm,
    ffn_in: Dense,
    ffn_out: Dense,
    heads: usize,
}

/// The decoder's weights as plain buffers.
#[derive(Clone, Debug)]
pub struct FastDecoder {
    encoding: Dense,
    blocks: Vec<Block>,
    head: Vec<Dense>,
    head_skip: Option<usize>,
    frequency: f32,
    d: usize,
}

/// One attention layer folded for a shape (or a blend): `M` `[d, S H m]`, `U` `[S H m, d]`.
#[derive(Clone, Debug)]
struct FoldedLayer {
    scores: Vec<f32>,
    values: Vec<f32>,
}

/// Keys and values of one shape (or an attention blend of several) folded into every layer.
#[derive(Clone, Debug)]
pub struct FoldedShape {
    layers: Vec<FoldedLayer>,
    parts: usize,
    groups: usize,
    group_weight: Vec<f32>,
}

/// What a pass of [`FastDecoder`] computes per point.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Output {
    /// The occupancy logit.
    Logit,
    /// The attention each part receives, summed over layers and heads; the pass stops after
    /// the last layer's attention.
    Attention,
    /// Both.
    LogitAndAttention,
}

/// Per-point results of a [`FastDecoder`] pass; a field the pass was not asked for is empty.
struct Pass {
    logits: Vec<f32>,
    attention: Vec<f32>,
}

impl OccupancyDecoder {
    /// The decoder's weights for the specialised inference path.
    pub fn compile(&self) -> FastDecoder {
        FastDecoder {
            encoding: Dense::new(&self.encoding),
            blocks: self
                .blocks
                .iter()
                .map(|b| Block {
                    norm_attn: Norm::new(&b.norm_attn),
                    query: Dense::new(&b.query),
                    key: Dense::new(&b.key),
                    value: Dense::new(&b.value),
                    out: Dense::new(&b.out),
                    norm_ffn: Norm::new(&b.norm_ffn),
                    ffn_in: Dense::new(&b.ffn_in),
                    ffn_out: Dense::new(&b.ffn_out),
                    heads: b.heads,
                })
                .collect(),
            head: self.head.iter().map(Dense::new).collect(),
            head_skip: self.head_skip,
            frequency: self.frequency as f32,
            d: self.encoding.weight.val().dims()[1] + 3,
        }
    }
}

impl FastDecoder {
    /// Folds contextual part codes (`[m, dim_h]` row-major, one entry per blended shape with
    /// its weight; all with the same `m`) into every layer.
    pub fn fold(&self, sources: &[(&[f32], f32)]) -> FoldedShape {
        let d = self.d;
        let dim_h = self.blocks.first().map_or(0, |b| b.key.input);
        let m = sources.first().map_or(0, |(c, _)| c.len() / dim_h.max(1));
        let heads = self.blocks.first().map_or(1, |b| b.heads);
        let groups = sources.len() * heads;
        let layers = self
            .blocks
            .iter()
            .map(|b| {
                let dh = d / b.heads;
                let scale = 1.0 / (dh as f32).sqrt();
                let mut scores = vec![0.0f32; d * groups * m];
                let mut folded_values = vec![0.0f32; groups * m * d];
                let (mut keys, mut vals) = (Vec::new(), Vec::new());
                for (s, &(codes, weight)) in sources.iter().enumerate() {
                    b.key.forward(codes, m, &mut keys);
                    b.value.forward(codes, m, &mut vals);
                    for h in 0..b.heads {
                        let g = s * b.heads + h;
                        // M[i, g m + j] = sum_c Wq[i, h dh + c] K[j, h dh + c] / sqrt(dh).
                        for i in 0..d {
                            let wq = &b.query.weight[i * d + h * dh..i * d + (h + 1) * dh];
                            for j in 0..m {
                                let k = &keys[j * d + h * dh..j * d + (h + 1) * dh];
                                let dot: f32 = wq.iter().zip(k).map(|(a, b)| a * b).sum();
                                scores[i * groups * m + g * m + j] = dot * scale;
                            }
                        }
                        // U[g m + j, :] = w sum_c V[j, h dh + c] Wo[h dh + c, :].
                        for j in 0..m {
                            let row = &mut folded_values[(g * m + j) * d..(g * m + j + 1) * d];
                            for c in 0..dh {
                                let v = vals[j * d + h * dh + c] * weight;
                                let wo = &b.out.weight[(h * dh + c) * d..(h * dh + c + 1) * d];
                                for (r, &w) in row.iter_mut().zip(wo) {
                                    *r += v * w;
                                }
                            }
                        }
                    }
                }
                FoldedLayer {
                    scores,
                    values: folded_values,
                }
            })
            .collect();
        FoldedShape {
            layers,
            parts: m,
            groups,
            group_weight: sources
                .iter()
                .flat_map(|&(_, w)| std::iter::repeat_n(w, heads))
                .collect(),
        }
    }

    /// Occupancy logits for `points`, in blocks of [`BLOCK_ROWS`] rows so each block's
    /// activations stay in cache through all layers.
    pub fn forward(&self, shape: &FoldedShape, points: &[[f32; 3]]) -> Vec<f32> {
        self.blocks(shape, points, Output::Logit).logits
    }

    /// The attention each part receives at `points`, summed over layers and heads, row-major
    /// `[points, parts]`; skips the last feed-forward layer and the head.
    pub fn attention(&self, shape: &FoldedShape, points: &[[f32; 3]]) -> Vec<f32> {
        self.blocks(shape, points, Output::Attention).attention
    }

    /// [`FastDecoder::forward`] and [`FastDecoder::attention`] in one pass.
    pub fn forward_with_attention(
        &self,
        shape: &FoldedShape,
        points: &[[f32; 3]],
    ) -> (Vec<f32>, Vec<f32>) {
        let pass = self.blocks(shape, points, Output::LogitAndAttention);
        (pass.logits, pass.attention)
    }

    fn blocks(&self, shape: &FoldedShape, points: &[[f32; 3]], output: Output) -> Pass {
        let mut all = Pass {
            logits: Vec::new(),
            attention: Vec::new(),
        };
        for block in points.chunks(BLOCK_ROWS) {
            let pass = forward_block(self, shape, block, output);
            all.logits.extend(pass.logits);
            all.attention.extend(pass.attention);
        }
        all
    }
}

dispatch_simd! {
    /// One block of rows ([`forward_block_portable`], in its AVX-512 or AVX2 build where the
    /// CPU has it; the GEMMs dispatch on their own).
    fn forward_block / forward_block_avx512, forward_block_avx2 => forward_block_portable(
        decoder: &FastDecoder,
        shape: &FoldedShape,
        points: &[[f32; 3]],
        output: Output,
    ) -> Pass
}

#[inline(always)]
fn forward_block_portable(
    decoder: &FastDecoder,
    shape: &FoldedShape,
    points: &[[f32; 3]],
    output: Output,
) -> Pass {
    let n = points.len();
    let d = decoder.d;
    let m = shape.parts;
    let gm = shape.groups * m;
    let mut pe = vec![0.0f32; n * d];
    let mut waves = Vec::new();
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    decoder.encoding.forward(&flat, n, &mut waves);
    for (r, p) in points.iter().enumerate() {
        let row = &mut pe[r * d..(r + 1) * d];
        row[..3].copy_from_slice(p);
        for (o, &w) in row[3..]
            .iter_mut()
            .zip(&waves[r * (d - 3)..(r + 1) * (d - 3)])
        {
            *o = fast_sin(decoder.frequency * w);
        }
    }
    let mut x = pe.clone();
    let (mut t, mut s, mut h) = (Vec::new(), vec![0.0f32; n * gm], Vec::new());
    let attention = output != Output::Logit;
    let mut totals = if attention {
        vec![0.0f32; n * m]
    } else {
        Vec::new()
    };
    let last_layer = decoder.blocks.len() - 1;
    for (l, (block, folded)) in decoder.blocks.iter().zip(&shape.layers).enumerate() {
        block.norm_attn.forward(&x, &mut t);
        matmul(&mut s, &t, &folded.scores, n, d, gm, false);
        for (r, row) in s.chunks_exact_mut(gm).enumerate() {
            for (g, group) in row.chunks_exact_mut(m).enumerate() {
                fast_softmax_in_place(group);
                if attention {
                    let w = shape.group_weight[g];
                    for (a, &v) in totals[r * m..(r + 1) * m].iter_mut().zip(group.iter()) {
                        *a += w * v;
                    }
                }
            }
        }
        if output == Output::Attention && l == last_layer {
            return Pass {
                logits: Vec::new(),
                attention: totals,
            };
        }
        if let Some(bias) = &block.out.bias {
            add_rows(&mut x, bias);
        }
        matmul(&mut x, &s, &folded.values, n, gm, d, true);
        block.norm_ffn.forward(&x, &mut t);
        block.ffn_in.forward(&t, n, &mut h);
        relu_in_place(&mut h);
        if let Some(bias) = &block.ffn_out.bias {
            add_rows(&mut x, bias);
        }
        matmul(
            &mut x,
            &h,
            &block.ffn_out.weight,
            n,
            block.ffn_out.input,
            d,
            true,
        );
    }
    let mut input = vec![0.0f32; n * 2 * d];
    for r in 0..n {
        input[r * 2 * d..r * 2 * d + d].copy_from_slice(&pe[r * d..(r + 1) * d]);
        input[r * 2 * d + d..(r + 1) * 2 * d].copy_from_slice(&x[r * d..(r + 1) * d]);
    }
    let mut current = input.clone();
    let mut next = Vec::new();
    let last = decoder.head.len() - 1;
    for (i, layer) in decoder.head.iter().enumerate() {
        if decoder.head_skip == Some(i) {
            current = join_columns(&current, &input, n);
        }
        layer.forward(&current, n, &mut next);
        if i < last {
            relu_in_place(&mut next);
        }
        std::mem::swap(&mut current, &mut next);
    }
    Pass {
        logits: current,
        attention: totals,
    }
}

#[cfg(test)]
mod tests {
    use super::Output;
    use crate::model::config::tiny_for_tests as config;
    use crate::model::layers::{BlendSource, OccupancyDecoder};
    use burn::tensor::{Device, Distribution, Tensor};

    #[test]
    fn matches_the_burn_decoder_with_blends_and_attention() {
        for skip in [None, Some(1)] {
            let c = config(skip);
            let device = Device::flex();
            device.seed(3);
            let decoder = OccupancyDecoder::new(&c, &device);
            let fast = decoder.compile();
            let m = c.parts;
            let codes: Vec<Tensor<3>> = (0..2)
                .map(|_| Tensor::random([1, m, c.dim_h], Distribution::Normal(0.0, 1.0), &device))
                .collect();
            let points =
                Tensor::<3>::random([1, 300, 3], Distribution::Uniform(-1.0, 1.0), &device);
            let p: Vec<[f32; 3]> = points
                .clone()
                .into_data()
                .try_into_vec::<f32>()
                .unwrap()
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            let flat: Vec<Vec<f32>> = codes
                .iter()
                .map(|t| t.clone().into_data().try_into_vec::<f32>().unwrap())
                .collect();
            let sources: Vec<BlendSource> = codes
                .iter()
                .zip([0.3, 0.7])
                .map(|(z, w)| BlendSource {
                    kv: decoder.keys_values(z.clone()),
                    bias: None,
                    weight: w,
                })
                .collect();
            let reference = decoder.forward_blend(points, &sources);
            let folded = fast.fold(&[(&flat[0], 0.3), (&flat[1], 0.7)]);
            let out_logits = fast.forward(&folded, &p);
            let out_attention = fast.attention(&folded, &p);
            let close = |a: Vec<f32>, b: &[f32]| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
                    .fold(0.0f32, f32::max)
            };
            let logits: Vec<f32> = reference.logits.into_data().try_into_vec::<f32>().unwrap();
            let attention: Vec<f32> = reference
                .attention
                .into_data()
                .try_into_vec::<f32>()
                .unwrap();
            assert!(close(logits, &out_logits) < 1e-4, "logits, skip {skip:?}");
            assert!(
                close(attention, &out_attention) < 1e-4,
                "attention, skip {skip:?}"
            );
            // The combined pass gives exactly what the two passes give.
            assert_eq!(
                fast.forward_with_attention(&folded, &p),
                (out_logits.clone(), out_attention)
            );
            // The portable and AVX2 builds give the same bits as the one this CPU dispatched
            // to (AVX-512 where it has it).
            let (block, dispatched) = (&p[..256], &out_logits[..256]);
            let portable = super::forward_block_portable(&fast, &folded, block, Output::Logit);
            assert_eq!(portable.logits, dispatched);
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU runs AVX2, checked on the line above.
                let avx2 =
                    unsafe { super::forward_block_avx2(&fast, &folded, block, Output::Logit) };
                assert_eq!(avx2.logits, dispatched);
            }
        }
    }
}
