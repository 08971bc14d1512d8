//! The occupancy decoder f_c on the CPU: one weights layout and one block implementation for
//! training (which keeps the activations its hand-written backward pass needs), inversion and
//! inference, on row-major `f32` buffers. The burn side is `decoder_op` (training and
//! inversion, as a custom operation with autodiff) and [`Decoder`] (inference); burn's
//! generic layers (`layers.rs`) run only on other backends.
//!
//! Same function as [`OccupancyDecoder::forward`](super::layers::OccupancyDecoder::forward).
//! Per shape the query projection is folded into the keys (`A_h = W_q,h K_h^T / sqrt(d_h)`,
//! `d x m`) and the output projection into the values (`C_h = V_h W_o,h`, `m x d`), so a layer
//! costs `2 d H m` per query instead of `4 d^2`; all heads (and all shapes of an attention
//! blend, their weights folded into `C`) go through one product each way. The backward pass
//! accumulates the gradients of `A` and `C` per shape and unfolds them into `W_q`, `W_o`, the
//! keys and the values at the end. Training's rows are cut into chunks on the rayon pool
//! ([`Chunking`], each chunk single-threaded; parameter gradients are summed per worker and
//! then in a fixed order); inference decodes blocks of [`BLOCK_ROWS`] that its callers spread
//! over threads. What differs between the uses is explicit: [`Exponential`] (exact for
//! training, faster for a frozen network's inversion and for inference), [`Output`] and
//! whether to save activations.
//!
//! All weights travel as one flat vector in the order of [`DecoderLayout`]; the burn side
//! concatenates the module's parameters in that order.

use super::kernels::{
    MatMut, MatRef, Precision, Prepared, add_column_sums, add_rows, add_transposed_product,
    dispatch_simd, fast_sin, fast_softmax_in_place, gemm, gemm_prepared, join_columns, lane_sum,
    layer_norm, normalize, product_transposed, relu_gradient, relu_in_place, softmax_in_place,
};
use rayon::prelude::*;
use std::borrow::Cow;
use std::sync::Arc;

/// Rows decoded together through all layers: inference's blocks and training's chunks (at
/// most, with [`Chunking::Balanced`]). Measured: 256 keeps a block's activations in the L2
/// cache on the development machine; 4096 was 1.4x slower at the paper's sizes. Callers that
/// spread points over threads split them at multiples of it, so a point's value never depends
/// on how a batch was split.
pub const BLOCK_ROWS: usize = 256;
/// Fewest rows of a balanced task: smaller ones would cost more in overhead than they save.
const MIN_BALANCED_ROWS: usize = 32;

/// Sizes of f_c; they fix the order and length of the flat parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderLayout {
    /// Width of the positional encoding and of every block (`d_pe`).
    pub d: usize,
    /// Width of the contextual part codes (`dim_h`).
    pub dim_h: usize,
    /// Attention heads.
    pub heads: usize,
    /// Hidden width of the feed-forward blocks.
    pub ffn: usize,
    /// Cross-attention blocks.
    pub layers: usize,
    /// Output width of every head layer (the last is 1).
    pub head: Vec<usize>,
    /// Head layer that also receives the head's input (DeepSDF skip), if any.
    pub head_skip: Option<usize>,
    /// Frequency of the sine encoding.
    pub frequency: f32,
}

#[derive(Clone, Copy, Debug)]
struct BlockOffsets {
    norm_attn_gamma: usize,
    norm_attn_beta: usize,
    query: usize,
    key: usize,
    value: usize,
    out: usize,
    out_bias: usize,
    norm_ffn_gamma: usize,
    norm_ffn_beta: usize,
    ffn_in: usize,
    ffn_in_bias: usize,
    ffn_out: usize,
    ffn_out_bias: usize,
}

#[derive(Clone, Copy, Debug)]
struct HeadOffsets {
    weight: usize,
    bias: usize,
    input: usize,
    output: usize,
}

#[derive(Clone, Debug)]
struct Offsets {
    encoding: usize,
    encoding_bias: usize,
    blocks: Vec<BlockOffsets>,
    head: Vec<HeadOffsets>,
    total: usize,
}

impl DecoderLayout {
    /// Lengths of the parameter tensors in flat order: the encoding's weight `[3, d - 3]` and
    /// bias; per block the attention norm's gamma and beta, `W_q` `[d, d]`, `W_k` and `W_v`
    /// `[dim_h, d]`, `W_o` `[d, d]` and its bias, the feed-forward norm's gamma and beta,
    /// `W_1` `[d, ffn]`, its bias, `W_2` `[ffn, d]`, its bias; then each head layer's weight
    /// `[input, output]` and bias.
    pub fn segments(&self) -> Vec<usize> {
        let (d, f) = (self.d, self.ffn);
        let mut out = vec![3 * (d - 3), d - 3];
        for _ in 0..self.layers {
            out.extend([
                d,
                d,
                d * d,
                self.dim_h * d,
                self.dim_h * d,
                d * d,
                d,
                d,
                d,
                d * f,
                f,
                f * d,
                d,
            ]);
        }
        for (input, output) in self.head_shapes() {
            out.extend([input * output, output]);
        }
        out
    }

    /// Length of the flat parameter vector.
    pub fn parameters(&self) -> usize {
        self.segments().iter().sum()
    }

    /// `(input, output)` widths of the head layers.
    fn head_shapes(&self) -> Vec<(usize, usize)> {
        let input = 2 * self.d;
        let mut width = input;
        self.head
            .iter()
            .enumerate()
            .map(|(i, &out)| {
                let extra = if self.head_skip == Some(i) { input } else { 0 };
                let shape = (width + extra, out);
                width = out;
                shape
            })
            .collect()
    }

    fn offsets(&self) -> Offsets {
        let mut starts = Vec::new();
        let mut at = 0;
        for len in self.segments() {
            starts.push(at);
            at += len;
        }
        let mut next = starts.into_iter();
        let mut take = || next.next().expect("segment");
        let encoding = take();
        let encoding_bias = take();
        let blocks = (0..self.layers)
            .map(|_| BlockOffsets {
                norm_attn_gamma: take(),
                norm_attn_beta: take(),
                query: take(),
                key: take(),
                value: take(),
                out: take(),
                out_bias: take(),
                norm_ffn_gamma: take(),
                norm_ffn_beta: take(),
                ffn_in: take(),
                ffn_in_bias: take(),
                ffn_out: take(),
                ffn_out_bias: take(),
            })
            .collect();
        let head = self
            .head_shapes()
            .into_iter()
            .map(|(input, output)| HeadOffsets {
                weight: take(),
                bias: take(),
                input,
                output,
            })
            .collect();
        Offsets {
            encoding,
            encoding_bias,
            blocks,
            head,
            total: at,
        }
    }
}

/// The decoder's inputs for a batch of shapes, all row-major.
#[derive(Clone, Debug)]
pub struct DecoderInputs {
    /// Query points `[shapes, points, 3]`.
    pub points: Vec<f32>,
    /// Contextual part codes `[shapes, parts, dim_h]`.
    pub contextual: Vec<f32>,
    /// Attention bias per part `[shapes, parts]`: 0 kept, very negative masked.
    pub bias: Vec<f32>,
    /// Flat parameters in [`DecoderLayout`] order.
    pub params: Parameters,
    /// Shapes in the batch.
    pub shapes: usize,
    /// Query points per shape.
    pub points_per_shape: usize,
    /// Parts per shape.
    pub parts: usize,
    /// How the rows are cut into tasks.
    pub chunking: Chunking,
    /// How the large products are computed.
    pub precision: Precision,
}

/// How each shape's rows are cut into tasks for the rayon pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Chunking {
    /// Chunks of 256 rows, the last one shorter. Training uses these: its parameter
    /// gradients are sums over each chunk's rows, so the chunk sizes fix their rounding, and
    /// the bundled model reproduces bit for bit only with the sizes it was trained with.
    Fixed,
    /// Equal chunks of at most 256 rows, enough of them to give every worker one: a frozen
    /// network (inversion) on a few shapes keeps both cores busy (300 points of one shape are
    /// two tasks of 150 rows instead of 256 and 44).
    Balanced,
}

/// Rows per task of a shape with `points` rows in a batch of `shapes`.
fn chunk_rows(chunking: Chunking, points: usize, shapes: usize) -> usize {
    match chunking {
        Chunking::Fixed => BLOCK_ROWS,
        Chunking::Balanced => {
            let workers = rayon::current_num_threads().max(1);
            let chunks = points
                .div_ceil(BLOCK_ROWS)
                .max(workers.div_ceil(shapes.max(1)))
                .min(points.div_ceil(MIN_BALANCED_ROWS))
                .max(1);
            points.div_ceil(chunks)
        }
    }
}

/// Keys and values of one shape (or an attention blend of several) folded into every layer.
#[derive(Clone, Debug)]
pub struct FoldedShape {
    /// Per layer `A` `[d, G m]`, `G` groups: each source's heads.
    scores: Vec<Vec<f32>>,
    /// Per layer `C` `[G m, d]`, each source's rows times its weight.
    mix: Vec<Vec<f32>>,
    /// Per layer the keys and values `[m, d]` of a single source, kept for the backward pass
    /// (empty for inference).
    keys: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
    /// Parts per source.
    parts: usize,
    /// The weight of each group's source.
    group_weight: Vec<f32>,
    /// Per layer `A` and `C` made ready for the pass's products.
    prepared: Vec<[Prepared; 2]>,
}

/// The weights a pass multiplies by in every row chunk, made ready once for its precision:
/// per block `W_1` and `W_2`, and each head layer's weight; their transposes for the
/// backward pass.
#[derive(Clone, Debug)]
struct PreparedWeights {
    ffn_in: Vec<Prepared>,
    ffn_out: Vec<Prepared>,
    head: Vec<Prepared>,
}

impl PreparedWeights {
    fn new(layout: &DecoderLayout, off: &Offsets, p: &[f32], precision: Precision) -> Self {
        Self::prepare(layout, off, p, precision, false)
    }

    fn transposed(layout: &DecoderLayout, off: &Offsets, p: &[f32], precision: Precision) -> Self {
        Self::prepare(layout, off, p, precision, true)
    }

    fn prepare(
        layout: &DecoderLayout,
        off: &Offsets,
        p: &[f32],
        precision: Precision,
        transposed: bool,
    ) -> Self {
        let (d, f) = (layout.d, layout.ffn);
        let ready = |at: usize, rows: usize, cols: usize| {
            let w = MatRef::new(&p[at..], rows, cols);
            Prepared::new(if transposed { w.t() } else { w }, precision)
        };
        Self {
            ffn_in: off.blocks.iter().map(|b| ready(b.ffn_in, d, f)).collect(),
            ffn_out: off.blocks.iter().map(|b| ready(b.ffn_out, f, d)).collect(),
            head: off
                .head
                .iter()
                .map(|h| ready(h.weight, h.input, h.output))
                .collect(),
        }
    }
}

/// The flat parameters a pass reads.
#[derive(Clone, Debug)]
pub enum Parameters {
    /// Trained by the pass (training): its weights are made ready for the products at every
    /// call.
    Live(Vec<f32>),
    /// A frozen network's (inversion): its weights were made ready once, for both passes.
    Frozen(Arc<FrozenWeights>),
}

impl Parameters {
    /// Training's exponential is exact, so that a committed model reproduces bit for bit; a
    /// frozen network's passes have nothing to reproduce and take the faster one.
    fn exponential(&self) -> Exponential {
        match self {
            Self::Live(_) => Exponential::Exact,
            Self::Frozen(_) => Exponential::Fast,
        }
    }

    /// The flat parameters in [`DecoderLayout`] order.
    pub fn values(&self) -> &[f32] {
        match self {
            Self::Live(params) => params,
            Self::Frozen(frozen) => &frozen.params,
        }
    }

    /// The weights a pass at `precision` multiplies by, transposed for the backward pass.
    fn weights(
        &self,
        layout: &DecoderLayout,
        off: &Offsets,
        precision: Precision,
        transposed: bool,
    ) -> Cow<'_, PreparedWeights> {
        match self {
            Self::Live(p) => Cow::Owned(PreparedWeights::prepare(
                layout, off, p, precision, transposed,
            )),
            Self::Frozen(frozen) => {
                assert_eq!(frozen.precision, precision, "frozen weights' precision");
                Cow::Borrowed(if transposed {
                    &frozen.backward
                } else {
                    &frozen.forward
                })
            }
        }
    }
}

/// A frozen network's flat parameters with the weights of both passes made ready for one
/// precision: an inversion runs a thousand steps on the same weights, and packing them at
/// every step was 4% of its time.
#[derive(Debug)]
pub struct FrozenWeights {
    params: Vec<f32>,
    precision: Precision,
    forward: PreparedWeights,
    backward: PreparedWeights,
}

impl FrozenWeights {
    /// The precision the weights were made ready for.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// `params` (in `layout`'s order) made ready for passes at `precision`.
    pub fn new(layout: &DecoderLayout, params: Vec<f32>, precision: Precision) -> Self {
        let off = layout.offsets();
        assert_eq!(params.len(), off.total, "flat decoder parameters");
        Self {
            forward: PreparedWeights::new(layout, &off, &params, precision),
            backward: PreparedWeights::transposed(layout, &off, &params, precision),
            params,
            precision,
        }
    }
}

/// `A^T` and `C^T` of every layer of `fold`, made ready for the backward pass's products.
fn transposed_folds(fold: &FoldedShape, d: usize, precision: Precision) -> Vec<[Prepared; 2]> {
    let gm = fold.group_weight.len() * fold.parts;
    fold.scores
        .iter()
        .zip(&fold.mix)
        .map(|(scores, mix)| {
            [
                Prepared::new(MatRef::new(scores, d, gm).t(), precision),
                Prepared::new(MatRef::new(mix, gm, d).t(), precision),
            ]
        })
        .collect()
}

impl FoldedShape {
    /// Parts per source (attention read-outs have this many columns).
    pub fn parts(&self) -> usize {
        self.parts
    }
}

/// How a pass computes the softmax's exponential.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exponential {
    /// `f32::exp`: training, so a committed model reproduces bit for bit.
    Exact,
    /// [`fast_exp`](super::kernels::fast_exp) (relative error below 1e-6): inversion and
    /// inference.
    Fast,
}

/// What a pass computes per row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// The occupancy logit.
    Logit,
    /// The attention each part receives, summed over layers and heads (weighted by source);
    /// the pass stops after the last layer's attention.
    Attention,
    /// Both.
    LogitAndAttention,
}

/// How one pass runs: its exponential, its outputs, and whether it keeps the activations the
/// backward pass needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Pass {
    exponential: Exponential,
    output: Output,
    save: bool,
}

/// What one pass over some rows computed; fields it was not asked for are empty.
struct Rows {
    logits: Vec<f32>,
    attention: Vec<f32>,
    saved: Option<ChunkSaved>,
}

/// What one block's backward pass needs for a chunk of rows.
#[derive(Clone, Debug)]
struct BlockSaved {
    norm_attn: Vec<f32>,
    rstd_attn: Vec<f32>,
    attention: Vec<f32>,
    norm_ffn: Vec<f32>,
    rstd_ffn: Vec<f32>,
    hidden: Vec<f32>,
}

/// What the backward pass needs for a chunk of rows.
#[derive(Clone, Debug)]
struct ChunkSaved {
    blocks: Vec<BlockSaved>,
    /// Input of every head layer.
    head_inputs: Vec<Vec<f32>>,
}

/// A chunk of rows of one shape.
#[derive(Clone, Copy, Debug)]
struct Task {
    shape: usize,
    start: usize,
    rows: usize,
}

/// The forward pass's saved state.
#[derive(Clone, Debug)]
pub struct SavedForward {
    folds: Vec<FoldedShape>,
    tasks: Vec<Task>,
    chunks: Vec<ChunkSaved>,
}

/// Gradients of the decoder's differentiable inputs.
#[derive(Clone, Debug)]
pub struct DecoderGradients {
    /// Of the flat parameters, when asked for.
    pub params: Option<Vec<f32>>,
    /// Of the contextual part codes `[shapes, parts, dim_h]`.
    pub contextual: Vec<f32>,
}

fn tasks(inputs: &DecoderInputs) -> Vec<Task> {
    let n = inputs.points_per_shape;
    let rows = chunk_rows(inputs.chunking, n, inputs.shapes);
    (0..inputs.shapes)
        .flat_map(|shape| {
            (0..n).step_by(rows.max(1)).map(move |start| Task {
                shape,
                start,
                rows: rows.min(n - start),
            })
        })
        .collect()
}

/// `out = xh gamma + beta` per row.
#[inline(always)]
fn affine(xh: &[f32], gamma: &[f32], beta: &[f32], out: &mut [f32]) {
    let d = gamma.len();
    for (o, x) in out.chunks_exact_mut(d).zip(xh.chunks_exact(d)) {
        for (((o, &x), &g), &b) in o.iter_mut().zip(x).zip(gamma).zip(beta) {
            *o = x * g + b;
        }
    }
}

/// Backward of `u = LN(x)`: accumulates the gamma and beta gradients and adds the input
/// gradient `rstd (g - mean(g) - xh mean(g xh))`, `g = du gamma`, to `dx`.
#[inline(always)]
fn layer_norm_backward(
    du: &[f32],
    xh: &[f32],
    rstd: &[f32],
    gamma: &[f32],
    mut grad_gamma_beta: Option<(&mut [f32], &mut [f32])>,
    dx: &mut [f32],
) {
    let d = gamma.len();
    let mut g = vec![0.0f32; d];
    for (((du, xh), &r), dx) in du
        .chunks_exact(d)
        .zip(xh.chunks_exact(d))
        .zip(rstd)
        .zip(dx.chunks_exact_mut(d))
    {
        if let Some((dgamma, dbeta)) = grad_gamma_beta.as_mut() {
            for ((dg, db), (&du, &xh)) in dgamma
                .iter_mut()
                .zip(dbeta.iter_mut())
                .zip(du.iter().zip(xh))
            {
                *dg += du * xh;
                *db += du;
            }
        }
        for ((g, &du), &gamma) in g.iter_mut().zip(du).zip(gamma) {
            *g = du * gamma;
        }
        let mean_g = lane_sum(&g, |v| v) / d as f32;
        let mean_gx = g.iter().zip(xh).fold(0.0f32, |acc, (a, b)| acc + a * b) / d as f32;
        for ((dx, &g), &xh) in dx.iter_mut().zip(&g).zip(xh) {
            *dx += r * (g - mean_g - xh * mean_gx);
        }
    }
}

/// Adds `LN(x)^T dy` to `dst` `[d, k]`, rebuilding `LN(x)` in `u` from the saved `xh`
/// (`[n, d]`) and the norm's gamma and beta at offsets `norm.1` and `norm.2` of `p`.
#[inline(always)]
fn add_norm_product(
    dst: MatMut<'_>,
    p: &[f32],
    norm: (&[f32], usize, usize),
    d: usize,
    u: &mut [f32],
    dy: MatRef<'_>,
    precision: Precision,
) {
    let (xh, gamma, beta) = norm;
    affine(xh, &p[gamma..gamma + d], &p[beta..beta + d], u);
    let prepared = Prepared::new(dy, precision);
    gemm_prepared(
        dst,
        MatRef::new(u, xh.len() / d, d).t(),
        dy,
        &prepared,
        true,
        1.0,
    );
}

/// [`layer_norm_backward`] of the norm whose gamma and beta sit at `at` in the flat
/// parameters, accumulating their gradients into `params` when those are computed.
#[inline(always)]
fn norm_backward(
    du: &[f32],
    saved: (&[f32], &[f32]),
    p: &[f32],
    at: (usize, usize),
    params: &mut Option<Vec<f32>>,
    dx: &mut [f32],
) {
    let ((xh, rstd), (gamma, beta)) = (saved, at);
    let d = dx.len() / rstd.len().max(1);
    let grads = params.as_mut().map(|params| {
        let (head, tail) = params.split_at_mut(beta);
        (&mut head[gamma..gamma + d], &mut tail[..d])
    });
    layer_norm_backward(du, xh, rstd, &p[gamma..gamma + d], grads, dx);
}

/// The attention weights from the scores `attn` (`[rows, G m]`) in place: each group's `bias`
/// added, then its softmax; with `totals` (`[rows, m]`), each part's attention summed over the
/// groups, weighted by their source's weight. `softmax` is chosen once per pass, not per
/// group.
#[inline(always)]
fn attend(
    attn: &mut [f32],
    fold: &FoldedShape,
    bias: Option<&[f32]>,
    mut totals: Option<&mut [f32]>,
    softmax: impl Fn(&mut [f32]),
) {
    let m = fold.parts;
    let gm = fold.group_weight.len() * m;
    for (r, row) in attn.chunks_exact_mut(gm).enumerate() {
        for (group, &w) in row.chunks_exact_mut(m).zip(&fold.group_weight) {
            if let Some(bias) = bias {
                for (v, b) in group.iter_mut().zip(bias) {
                    *v += b;
                }
            }
            softmax(group);
            if let Some(totals) = totals.as_deref_mut() {
                for (a, &v) in totals[r * m..(r + 1) * m].iter_mut().zip(group.iter()) {
                    *a += w * v;
                }
            }
        }
    }
}

/// `u = LN(x)` with the norm's gamma and beta at `at` in `p`; with `save`, through `xh` and
/// `rstd`, which the backward pass needs (the same values either way).
#[inline(always)]
fn norm(
    x: &[f32],
    p: &[f32],
    at: (usize, usize),
    save: bool,
    xh: &mut [f32],
    rstd: &mut [f32],
    u: &mut [f32],
) {
    let d = xh.len() / rstd.len().max(1);
    let (gamma, beta) = (&p[at.0..at.0 + d], &p[at.1..at.1 + d]);
    if save {
        normalize(x, d, xh, rstd);
        affine(xh, gamma, beta, u);
    } else {
        layer_norm(x, gamma, beta, u);
    }
}

/// Training's and inversion's forward pass over a batch: logits `[shapes, points]` and, with
/// `save`, what [`backward`] needs.
pub fn forward(
    layout: &DecoderLayout,
    inputs: &DecoderInputs,
    save: bool,
) -> (Vec<f32>, Option<SavedForward>) {
    let off = layout.offsets();
    let p = inputs.params.values();
    assert_eq!(p.len(), off.total, "flat decoder parameters");
    let (m, dim_h) = (inputs.parts, layout.dim_h);
    let folds: Vec<FoldedShape> = (0..inputs.shapes)
        .into_par_iter()
        .map(|s| {
            let codes = &inputs.contextual[s * m * dim_h..(s + 1) * m * dim_h];
            fold(layout, &off, p, &[(codes, 1.0)], save, inputs.precision)
        })
        .collect();
    let weights = inputs.params.weights(layout, &off, inputs.precision, false);
    let tasks = tasks(inputs);
    let pass = Pass {
        exponential: inputs.params.exponential(),
        output: Output::Logit,
        save,
    };
    let results: Vec<Rows> = tasks
        .par_iter()
        .map(|t| {
            let first = t.shape * inputs.points_per_shape + t.start;
            let points = &inputs.points[3 * first..3 * (first + t.rows)];
            let bias = &inputs.bias[t.shape * m..(t.shape + 1) * m];
            let fold = &folds[t.shape];
            forward_rows(layout, &off, p, &weights, fold, points, Some(bias), pass)
        })
        .collect();
    let mut logits = Vec::with_capacity(inputs.shapes * inputs.points_per_shape);
    let mut chunks = Vec::with_capacity(if save { tasks.len() } else { 0 });
    for rows in results {
        logits.extend(rows.logits);
        chunks.extend(rows.saved);
    }
    let saved = save.then_some(SavedForward {
        folds,
        tasks,
        chunks,
    });
    (logits, saved)
}

/// Folds contextual part codes (`[m, dim_h]` row-major, one entry per source with its weight,
/// all with the same `m`) into every layer; `keep` keeps a single source's keys and values
/// for the backward pass.
fn fold(
    layout: &DecoderLayout,
    off: &Offsets,
    p: &[f32],
    sources: &[(&[f32], f32)],
    keep: bool,
    precision: Precision,
) -> FoldedShape {
    let (d, dim_h, heads) = (layout.d, layout.dim_h, layout.heads);
    let m = sources.first().map_or(0, |(c, _)| c.len() / dim_h.max(1));
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let gm = sources.len() * heads * m;
    let keep = keep && sources.len() == 1;
    let mut fold = FoldedShape {
        scores: Vec::new(),
        mix: Vec::new(),
        keys: Vec::new(),
        values: Vec::new(),
        parts: m,
        group_weight: sources
            .iter()
            .flat_map(|&(_, w)| std::iter::repeat_n(w, heads))
            .collect(),
        prepared: Vec::new(),
    };
    for b in &off.blocks {
        let mut scores = vec![0.0f32; d * gm];
        let mut mix = vec![0.0f32; gm * d];
        let wq = MatRef::new(&p[b.query..], d, d);
        let wo = MatRef::new(&p[b.out..], d, d);
        for (s, &(codes, weight)) in sources.iter().enumerate() {
            let ctx = MatRef::new(codes, m, dim_h);
            let mut keys = vec![0.0f32; m * d];
            let mut values = vec![0.0f32; m * d];
            gemm(
                MatMut::new(&mut keys, m, d),
                ctx,
                MatRef::new(&p[b.key..], dim_h, d),
                false,
                1.0,
            );
            gemm(
                MatMut::new(&mut values, m, d),
                ctx,
                MatRef::new(&p[b.value..], dim_h, d),
                false,
                1.0,
            );
            for h in 0..heads {
                let g = s * heads + h;
                gemm(
                    MatMut::columns(&mut scores, d, gm, g * m, m),
                    wq.columns(h * dh, dh),
                    MatRef::new(&keys, m, d).columns(h * dh, dh).t(),
                    false,
                    scale,
                );
                gemm(
                    MatMut::new(&mut mix[g * m * d..(g + 1) * m * d], m, d),
                    MatRef::new(&values, m, d).columns(h * dh, dh),
                    wo.rows(h * dh, dh),
                    false,
                    weight,
                );
            }
            if keep {
                fold.keys.push(keys);
                fold.values.push(values);
            }
        }
        fold.prepared.push([
            Prepared::new(MatRef::new(&scores, d, gm), precision),
            Prepared::new(MatRef::new(&mix, gm, d), precision),
        ]);
        fold.scores.push(scores);
        fold.mix.push(mix);
    }
    fold
}

/// `z = p W_e + b_e` for a chunk's points (`[rows, d - 3]`).
#[inline(always)]
fn encoding_arguments(
    layout: &DecoderLayout,
    off: &Offsets,
    params: &[f32],
    pts: &[f32],
) -> Vec<f32> {
    let rows = pts.len() / 3;
    let w = layout.d - 3;
    let mut z = vec![0.0f32; rows * w];
    for row in z.chunks_exact_mut(w) {
        row.copy_from_slice(&params[off.encoding_bias..off.encoding_bias + w]);
    }
    gemm(
        MatMut::new(&mut z, rows, w),
        MatRef::new(pts, rows, 3),
        MatRef::new(&params[off.encoding..], 3, w),
        true,
        1.0,
    );
    z
}

dispatch_simd! {
    /// One pass over some rows ([`forward_rows_portable`], in its AVX-512 or AVX2 build where
    /// the CPU has it).
    #[allow(clippy::too_many_arguments)]
    fn forward_rows / forward_rows_avx512, forward_rows_avx2 => forward_rows_portable(
        layout: &DecoderLayout,
        off: &Offsets,
        p: &[f32],
        weights: &PreparedWeights,
        fold: &FoldedShape,
        points: &[f32],
        bias: Option<&[f32]>,
        pass: Pass,
    ) -> Rows
}

/// The decoder for `points` (`[rows, 3]`): the encoding, every block, the head. `bias` (one
/// per part, 0 kept, very negative masked) is added to every group's attention scores.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn forward_rows_portable(
    layout: &DecoderLayout,
    off: &Offsets,
    p: &[f32],
    weights: &PreparedWeights,
    fold: &FoldedShape,
    points: &[f32],
    bias: Option<&[f32]>,
    pass: Pass,
) -> Rows {
    let (d, m, f) = (layout.d, fold.parts, layout.ffn);
    let groups = fold.group_weight.len();
    let gm = groups * m;
    let n = points.len() / 3;

    let z = encoding_arguments(layout, off, p, points);
    let mut pe = vec![0.0f32; n * d];
    for r in 0..n {
        let row = &mut pe[r * d..(r + 1) * d];
        row[..3].copy_from_slice(&points[3 * r..3 * r + 3]);
        for (o, &v) in row[3..].iter_mut().zip(&z[r * (d - 3)..(r + 1) * (d - 3)]) {
            *o = fast_sin(layout.frequency * v);
        }
    }
    let mut x = pe.clone();
    let mut u = vec![0.0f32; n * d];
    let (mut xh, mut rstd) = (vec![0.0f32; n * d], vec![0.0f32; n]);
    let mut attn = vec![0.0f32; n * gm];
    let mut hidden = vec![0.0f32; n * f];
    let read_attention = pass.output != Output::Logit;
    let mut totals = if read_attention {
        vec![0.0f32; n * m]
    } else {
        Vec::new()
    };
    // What a saved buffer leaves behind: a fresh one (the pass without saving reuses them).
    let take = |v: &mut Vec<f32>| std::mem::replace(v, vec![0.0f32; v.len()]);
    let mut blocks = Vec::with_capacity(if pass.save { off.blocks.len() } else { 0 });
    let last_block = off.blocks.len() - 1;
    for (l, b) in off.blocks.iter().enumerate() {
        let gamma_beta = (b.norm_attn_gamma, b.norm_attn_beta);
        norm(&x, p, gamma_beta, pass.save, &mut xh, &mut rstd, &mut u);
        gemm_prepared(
            MatMut::new(&mut attn, n, gm),
            MatRef::new(&u, n, d),
            MatRef::new(&fold.scores[l], d, gm),
            &fold.prepared[l][0],
            false,
            1.0,
        );
        let sums = read_attention.then_some(totals.as_mut_slice());
        match pass.exponential {
            Exponential::Exact => attend(&mut attn, fold, bias, sums, softmax_in_place),
            Exponential::Fast => attend(&mut attn, fold, bias, sums, fast_softmax_in_place),
        }
        if pass.output == Output::Attention && l == last_block {
            return Rows {
                logits: Vec::new(),
                attention: totals,
                saved: None,
            };
        }
        add_rows(&mut x, &p[b.out_bias..b.out_bias + d]);
        gemm_prepared(
            MatMut::new(&mut x, n, d),
            MatRef::new(&attn, n, gm),
            MatRef::new(&fold.mix[l], gm, d),
            &fold.prepared[l][1],
            true,
            1.0,
        );
        let attention_saved = pass.save.then(|| (take(&mut xh), take(&mut rstd)));
        let gamma_beta = (b.norm_ffn_gamma, b.norm_ffn_beta);
        norm(&x, p, gamma_beta, pass.save, &mut xh, &mut rstd, &mut u);
        for row in hidden.chunks_exact_mut(f) {
            row.copy_from_slice(&p[b.ffn_in_bias..b.ffn_in_bias + f]);
        }
        gemm_prepared(
            MatMut::new(&mut hidden, n, f),
            MatRef::new(&u, n, d),
            MatRef::new(&p[b.ffn_in..], d, f),
            &weights.ffn_in[l],
            true,
            1.0,
        );
        relu_in_place(&mut hidden);
        add_rows(&mut x, &p[b.ffn_out_bias..b.ffn_out_bias + d]);
        gemm_prepared(
            MatMut::new(&mut x, n, d),
            MatRef::new(&hidden, n, f),
            MatRef::new(&p[b.ffn_out..], f, d),
            &weights.ffn_out[l],
            true,
            1.0,
        );
        if let Some((norm_attn, rstd_attn)) = attention_saved {
            blocks.push(BlockSaved {
                norm_attn,
                rstd_attn,
                attention: take(&mut attn),
                norm_ffn: take(&mut xh),
                rstd_ffn: take(&mut rstd),
                hidden: take(&mut hidden),
            });
        }
    }
    let mut input = vec![0.0f32; n * 2 * d];
    for r in 0..n {
        input[r * 2 * d..r * 2 * d + d].copy_from_slice(&pe[r * d..(r + 1) * d]);
        input[r * 2 * d + d..(r + 1) * 2 * d].copy_from_slice(&x[r * d..(r + 1) * d]);
    }
    let mut head_inputs = Vec::with_capacity(if pass.save { off.head.len() } else { 0 });
    let mut current = input.clone();
    let last = off.head.len() - 1;
    for (i, h) in off.head.iter().enumerate() {
        if layout.head_skip == Some(i) {
            current = join_columns(&current, &input, n);
        }
        let mut next = vec![0.0f32; n * h.output];
        for row in next.chunks_exact_mut(h.output) {
            row.copy_from_slice(&p[h.bias..h.bias + h.output]);
        }
        gemm_prepared(
            MatMut::new(&mut next, n, h.output),
            MatRef::new(&current, n, h.input),
            MatRef::new(&p[h.weight..], h.input, h.output),
            &weights.head[i],
            true,
            1.0,
        );
        if i < last {
            relu_in_place(&mut next);
        }
        let consumed = std::mem::replace(&mut current, next);
        if pass.save {
            head_inputs.push(consumed);
        }
    }
    Rows {
        logits: current,
        attention: totals,
        saved: pass.save.then_some(ChunkSaved {
            blocks,
            head_inputs,
        }),
    }
}

/// The decoder's weights for inference (a trained network's, frozen): its layout and flat
/// parameters, from [`OccupancyDecoder::compile`](super::layers::OccupancyDecoder::compile).
#[derive(Clone, Debug)]
pub struct Decoder {
    layout: DecoderLayout,
    off: Offsets,
    params: Vec<f32>,
    weights: PreparedWeights,
}

impl Decoder {
    /// A decoder of `layout` with flat parameters `params` (in [`DecoderLayout`] order).
    pub fn new(layout: DecoderLayout, params: Vec<f32>) -> Self {
        let off = layout.offsets();
        assert_eq!(params.len(), off.total, "flat decoder parameters");
        let weights = PreparedWeights::new(&layout, &off, &params, Precision::F32);
        Self {
            layout,
            off,
            params,
            weights,
        }
    }

    /// Folds contextual part codes (`[m, dim_h]` row-major, one entry per blended shape with
    /// its weight; all with the same `m`) into every layer.
    pub fn fold(&self, sources: &[(&[f32], f32)]) -> FoldedShape {
        fold(
            &self.layout,
            &self.off,
            &self.params,
            sources,
            false,
            Precision::F32,
        )
    }

    /// Occupancy logits for `points`, in blocks of [`BLOCK_ROWS`] rows so each block's
    /// activations stay in cache through all layers.
    pub fn forward(&self, shape: &FoldedShape, points: &[[f32; 3]]) -> Vec<f32> {
        self.blocks(shape, points, Output::Logit).0
    }

    /// The attention each part receives at `points`, summed over layers and heads, row-major
    /// `[points, parts]`; skips the last feed-forward layer and the head.
    pub fn attention(&self, shape: &FoldedShape, points: &[[f32; 3]]) -> Vec<f32> {
        self.blocks(shape, points, Output::Attention).1
    }

    /// [`Decoder::forward`] and [`Decoder::attention`] in one pass.
    pub fn forward_with_attention(
        &self,
        shape: &FoldedShape,
        points: &[[f32; 3]],
    ) -> (Vec<f32>, Vec<f32>) {
        self.blocks(shape, points, Output::LogitAndAttention)
    }

    fn blocks(
        &self,
        shape: &FoldedShape,
        points: &[[f32; 3]],
        output: Output,
    ) -> (Vec<f32>, Vec<f32>) {
        let pass = Pass {
            exponential: Exponential::Fast,
            output,
            save: false,
        };
        let (mut logits, mut attention) = (Vec::new(), Vec::new());
        for block in points.as_flattened().chunks(3 * BLOCK_ROWS) {
            let rows = forward_rows(
                &self.layout,
                &self.off,
                &self.params,
                &self.weights,
                shape,
                block,
                None,
                pass,
            );
            logits.extend(rows.logits);
            attention.extend(rows.attention);
        }
        (logits, attention)
    }
}

/// Gradient sums of one worker: the flat parameters (when asked for) and, per shape and layer,
/// `dA` then `dC`.
struct Accumulator {
    params: Option<Vec<f32>>,
    folded: Vec<f32>,
}

impl Accumulator {
    fn add(mut self, other: Self) -> Self {
        if let (Some(mine), Some(theirs)) = (self.params.as_mut(), &other.params) {
            for (a, b) in mine.iter_mut().zip(theirs) {
                *a += b;
            }
        }
        for (a, b) in self.folded.iter_mut().zip(&other.folded) {
            *a += b;
        }
        self
    }
}

/// Backward pass: gradients of the contextual codes and, with `parameters`, of the parameters
/// for `dlogits` `[shapes, points]`. Without `parameters` (a frozen network, as in inversion)
/// the weight-gradient products are skipped, about a third of the work.
pub fn backward(
    layout: &DecoderLayout,
    inputs: &DecoderInputs,
    saved: &SavedForward,
    dlogits: &[f32],
    parameters: bool,
) -> DecoderGradients {
    let off = layout.offsets();
    let hm = layout.heads * inputs.parts;
    let per_layer = 2 * layout.d * hm;
    let folded_len = inputs.shapes * layout.layers * per_layer;
    let zero = || Accumulator {
        params: parameters.then(|| vec![0.0; off.total]),
        folded: vec![0.0; folded_len],
    };
    let workers = rayon::current_num_threads().max(1);
    let per_worker = saved.tasks.len().div_ceil(workers).max(1);
    let transposed = Transposed {
        weights: inputs.params.weights(layout, &off, inputs.precision, true),
        folds: saved
            .folds
            .par_iter()
            .map(|fold| transposed_folds(fold, layout.d, inputs.precision))
            .collect(),
    };
    let work: Vec<(&Task, &ChunkSaved)> = saved.tasks.iter().zip(&saved.chunks).collect();
    // One accumulator per worker, summed in a fixed order: the result does not depend on
    // which thread ran what, so training stays reproducible.
    let partial: Vec<Accumulator> = work
        .par_chunks(per_worker)
        .map(|group| {
            let mut acc = zero();
            for (task, chunk) in group {
                backward_chunk(
                    layout,
                    &off,
                    inputs,
                    saved,
                    &transposed,
                    **task,
                    chunk,
                    dlogits,
                    &mut acc,
                );
            }
            acc
        })
        .collect();
    let acc = partial
        .into_iter()
        .reduce(Accumulator::add)
        .unwrap_or_else(zero);
    unfold(layout, &off, inputs, saved, acc)
}

dispatch_simd! {
    /// One task's backward pass ([`backward_chunk_portable`], in its AVX-512 or AVX2 build
    /// where the CPU has it).
    #[allow(clippy::too_many_arguments)]
    fn backward_chunk / backward_chunk_avx512, backward_chunk_avx2 => backward_chunk_portable(
        layout: &DecoderLayout,
        off: &Offsets,
        inputs: &DecoderInputs,
        saved: &SavedForward,
        transposed: &Transposed,
        task: Task,
        chunk: &ChunkSaved,
        dlogits: &[f32],
        acc: &mut Accumulator,
    )
}

/// The backward pass's transposed right-hand operands, made ready once: the weights, and
/// each shape's `A^T` and `C^T` per layer.
struct Transposed<'a> {
    weights: Cow<'a, PreparedWeights>,
    folds: Vec<Vec<[Prepared; 2]>>,
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_chunk_portable(
    layout: &DecoderLayout,
    off: &Offsets,
    inputs: &DecoderInputs,
    saved: &SavedForward,
    transposed: &Transposed,
    task: Task,
    chunk: &ChunkSaved,
    dlogits: &[f32],
    acc: &mut Accumulator,
) {
    let (d, m, heads, f) = (layout.d, inputs.parts, layout.heads, layout.ffn);
    let precision = inputs.precision;
    let (weights, folds) = (&transposed.weights, &transposed.folds[task.shape]);
    let hm = heads * m;
    let n = task.rows;
    let p = inputs.params.values();
    let fold = &saved.folds[task.shape];
    let first = task.shape * inputs.points_per_shape + task.start;
    let pts = &inputs.points[3 * first..3 * (first + n)];

    // Head, last layer first.
    let mut grad = dlogits[first..first + n].to_vec();
    let mut dinput = vec![0.0f32; n * 2 * d];
    for (i, h) in off.head.iter().enumerate().rev() {
        let input = &chunk.head_inputs[i];
        if let Some(params) = acc.params.as_mut() {
            let sizes = (n, h.input, h.output);
            add_transposed_product(&mut params[h.weight..], input, &grad, sizes, precision);
            add_column_sums(&mut params[h.bias..h.bias + h.output], &grad, h.output);
        }
        let mut din = vec![0.0f32; n * h.input];
        let sizes = (n, h.input, h.output);
        product_transposed(&mut din, &grad, &p[h.weight..], sizes, &weights.head[i]);
        let own = if layout.head_skip == Some(i) {
            h.input - 2 * d
        } else {
            h.input
        };
        if own < h.input {
            for r in 0..n {
                for (a, &b) in dinput[r * 2 * d..(r + 1) * 2 * d]
                    .iter_mut()
                    .zip(&din[r * h.input + own..(r + 1) * h.input])
                {
                    *a += b;
                }
            }
        }
        if i == 0 {
            for r in 0..n {
                for (a, &b) in dinput[r * 2 * d..(r + 1) * 2 * d]
                    .iter_mut()
                    .zip(&din[r * h.input..r * h.input + own])
                {
                    *a += b;
                }
            }
        } else {
            // The own part of this input is the previous layer's ReLU output.
            grad.clear();
            for (din, input) in din.chunks_exact(h.input).zip(input.chunks_exact(h.input)) {
                grad.extend_from_slice(&din[..own]);
                let start = grad.len() - own;
                relu_gradient(&mut grad[start..], &input[..own]);
            }
        }
    }
    let mut dpe = vec![0.0f32; n * d];
    let mut dx = vec![0.0f32; n * d];
    for r in 0..n {
        dpe[r * d..(r + 1) * d].copy_from_slice(&dinput[r * 2 * d..r * 2 * d + d]);
        dx[r * d..(r + 1) * d].copy_from_slice(&dinput[r * 2 * d + d..(r + 1) * 2 * d]);
    }

    let mut u = vec![0.0f32; n * d];
    let mut du = vec![0.0f32; n * d];
    let mut dh = vec![0.0f32; n * f];
    let mut dp = vec![0.0f32; n * hm];
    for (l, b) in off.blocks.iter().enumerate().rev() {
        let s = &chunk.blocks[l];
        // Feed-forward: x3 = x2 + relu(LN(x2) W1 + b1) W2 + b2.
        if let Some(params) = acc.params.as_mut() {
            add_column_sums(&mut params[b.ffn_out_bias..b.ffn_out_bias + d], &dx, d);
            add_transposed_product(
                &mut params[b.ffn_out..],
                &s.hidden,
                &dx,
                (n, f, d),
                precision,
            );
        }
        product_transposed(
            &mut dh,
            &dx,
            &p[b.ffn_out..],
            (n, f, d),
            &weights.ffn_out[l],
        );
        relu_gradient(&mut dh, &s.hidden);
        if let Some(params) = acc.params.as_mut() {
            add_column_sums(&mut params[b.ffn_in_bias..b.ffn_in_bias + f], &dh, f);
            let norm = (s.norm_ffn.as_slice(), b.norm_ffn_gamma, b.norm_ffn_beta);
            let dw = MatMut::new(&mut params[b.ffn_in..], d, f);
            add_norm_product(dw, p, norm, d, &mut u, MatRef::new(&dh, n, f), precision);
        }
        product_transposed(&mut du, &dh, &p[b.ffn_in..], (n, d, f), &weights.ffn_in[l]);
        let saved = (s.norm_ffn.as_slice(), s.rstd_ffn.as_slice());
        norm_backward(
            &du,
            saved,
            p,
            (b.norm_ffn_gamma, b.norm_ffn_beta),
            &mut acc.params,
            &mut dx,
        );

        // Attention: x2 = x + softmax(LN(x) A + bias) C + b_o.
        if let Some(params) = acc.params.as_mut() {
            add_column_sums(&mut params[b.out_bias..b.out_bias + d], &dx, d);
        }
        let base = (task.shape * layout.layers + l) * 2 * d * hm;
        let (da, dc) = acc.folded[base..base + 2 * d * hm].split_at_mut(d * hm);
        add_transposed_product(dc, &s.attention, &dx, (n, hm, d), precision);
        product_transposed(&mut dp, &dx, &fold.mix[l], (n, hm, d), &folds[l][1]);
        for (g, pr) in dp.chunks_exact_mut(m).zip(s.attention.chunks_exact(m)) {
            let dot = g.iter().zip(pr).fold(0.0f32, |acc, (a, b)| acc + a * b);
            for (g, &pv) in g.iter_mut().zip(pr) {
                *g = pv * (*g - dot);
            }
        }
        let norm = (s.norm_attn.as_slice(), b.norm_attn_gamma, b.norm_attn_beta);
        add_norm_product(
            MatMut::new(da, d, hm),
            p,
            norm,
            d,
            &mut u,
            MatRef::new(&dp, n, hm),
            precision,
        );
        product_transposed(&mut du, &dp, &fold.scores[l], (n, d, hm), &folds[l][0]);
        let saved = (s.norm_attn.as_slice(), s.rstd_attn.as_slice());
        let at = (b.norm_attn_gamma, b.norm_attn_beta);
        norm_backward(&du, saved, p, at, &mut acc.params, &mut dx);
    }

    // Encoding: pe = [p, sin(f z)], z = p W_e + b_e; only its weights need this.
    let Some(params) = acc.params.as_mut() else {
        return;
    };
    for (a, b) in dpe.iter_mut().zip(&dx) {
        *a += b;
    }
    let w = d - 3;
    let z = encoding_arguments(layout, off, p, pts);
    let freq = layout.frequency;
    let mut dz = z;
    for (dz, dpe) in dz.chunks_exact_mut(w).zip(dpe.chunks_exact(d)) {
        for (dz, &g) in dz.iter_mut().zip(&dpe[3..]) {
            *dz = g * freq * fast_sin(freq * *dz + std::f32::consts::FRAC_PI_2);
        }
    }
    add_transposed_product(&mut params[off.encoding..], pts, &dz, (n, 3, w), precision);
    add_column_sums(
        &mut params[off.encoding_bias..off.encoding_bias + w],
        &dz,
        w,
    );
}

/// Turns the per-shape gradients of `A` and `C` into gradients of `W_q`, `W_o`, `W_k`, `W_v`
/// and the contextual codes.
fn unfold(
    layout: &DecoderLayout,
    off: &Offsets,
    inputs: &DecoderInputs,
    saved: &SavedForward,
    mut acc: Accumulator,
) -> DecoderGradients {
    let (d, m, heads, dim_h) = (layout.d, inputs.parts, layout.heads, layout.dim_h);
    let (hm, dh) = (heads * m, d / heads);
    let scale = 1.0 / (dh as f32).sqrt();
    let p = inputs.params.values();
    let mut contextual = vec![0.0f32; inputs.shapes * m * dim_h];
    for (s, fold) in saved.folds.iter().enumerate() {
        let ctx = MatRef::new(
            &inputs.contextual[s * m * dim_h..(s + 1) * m * dim_h],
            m,
            dim_h,
        );
        let dctx = &mut contextual[s * m * dim_h..(s + 1) * m * dim_h];
        for (l, b) in off.blocks.iter().enumerate() {
            let base = (s * layout.layers + l) * 2 * d * hm;
            let da = &acc.folded[base..base + d * hm];
            let dc = &acc.folded[base + d * hm..base + 2 * d * hm];
            let mut dkeys = vec![0.0f32; m * d];
            let mut dvalues = vec![0.0f32; m * d];
            let keys = MatRef::new(&fold.keys[l], m, d);
            let values = MatRef::new(&fold.values[l], m, d);
            let wq = MatRef::new(&p[b.query..], d, d);
            let wo = MatRef::new(&p[b.out..], d, d);
            for h in 0..heads {
                let da_h = MatRef::new(da, d, hm).columns(h * m, m);
                let dc_h = MatRef::new(&dc[h * m * d..(h + 1) * m * d], m, d);
                if let Some(params) = acc.params.as_mut() {
                    gemm(
                        MatMut::columns(&mut params[b.query..b.query + d * d], d, d, h * dh, dh),
                        da_h,
                        keys.columns(h * dh, dh),
                        true,
                        scale,
                    );
                    gemm(
                        MatMut::new(&mut params[b.out + h * dh * d..], dh, d),
                        values.columns(h * dh, dh).t(),
                        dc_h,
                        true,
                        1.0,
                    );
                }
                gemm(
                    MatMut::columns(&mut dkeys, m, d, h * dh, dh),
                    da_h.t(),
                    wq.columns(h * dh, dh),
                    false,
                    scale,
                );
                gemm(
                    MatMut::columns(&mut dvalues, m, d, h * dh, dh),
                    dc_h,
                    wo.rows(h * dh, dh).t(),
                    false,
                    1.0,
                );
            }
            for (weight, grad) in [(b.key, &dkeys), (b.value, &dvalues)] {
                if let Some(params) = acc.params.as_mut() {
                    gemm(
                        MatMut::new(&mut params[weight..], dim_h, d),
                        ctx.t(),
                        MatRef::new(grad, m, d),
                        true,
                        1.0,
                    );
                }
                gemm(
                    MatMut::new(dctx, m, dim_h),
                    MatRef::new(grad, m, d),
                    MatRef::new(&p[weight..], dim_h, d).t(),
                    true,
                    1.0,
                );
            }
        }
    }
    DecoderGradients {
        params: acc.params,
        contextual,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type BackwardChunk = fn(
        &DecoderLayout,
        &Offsets,
        &DecoderInputs,
        &SavedForward,
        &Transposed,
        Task,
        &ChunkSaved,
        &[f32],
        &mut Accumulator,
    );

    #[test]
    fn every_build_gives_the_same_bits_as_the_dispatched_one() {
        let layout = DecoderLayout {
            d: 16,
            dim_h: 8,
            heads: 2,
            ffn: 32,
            layers: 2,
            head: vec![16, 1],
            head_skip: None,
            frequency: 30.0,
        };
        let wave = |n: usize, f: f32, a: f32| (0..n).map(|i| a * (i as f32 * f).sin()).collect();
        let (shapes, points, parts) = (2, 40, 4);
        let inputs = DecoderInputs {
            points: wave(shapes * points * 3, 0.37, 0.9),
            contextual: wave(shapes * parts * layout.dim_h, 0.61, 1.0),
            bias: vec![0.0; shapes * parts],
            params: Parameters::Live(wave(layout.offsets().total, 0.77, 0.3)),
            shapes,
            points_per_shape: points,
            parts,
            chunking: Chunking::Balanced,
            precision: Precision::F32,
        };
        let off = layout.offsets();
        let (logits, saved) = forward(&layout, &inputs, true);
        let saved = saved.expect("saved forward");
        let p = inputs.params.values();
        let weights = PreparedWeights::new(&layout, &off, p, Precision::F32);
        let transposed = Transposed {
            weights: Cow::Owned(PreparedWeights::transposed(
                &layout,
                &off,
                p,
                Precision::F32,
            )),
            folds: (saved.folds.iter())
                .map(|fold| transposed_folds(fold, layout.d, Precision::F32))
                .collect(),
        };
        let dlogits = wave(logits.len(), 0.13, 1.0);
        let folded = inputs.shapes * layout.layers * 2 * layout.d * layout.heads * parts;
        let zero = || Accumulator {
            params: Some(vec![0.0; off.total]),
            folded: vec![0.0; folded],
        };
        // The AVX2 clones, called directly where the CPU has AVX2 (the dispatcher prefers
        // AVX-512 where it has that too).
        #[cfg(target_arch = "x86_64")]
        let avx2 = std::arch::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        let (mut dispatched, mut portable, mut avx2_built) = (zero(), zero(), zero());
        let passes = [
            // Training's and inversion's.
            Pass {
                exponential: Exponential::Exact,
                output: Output::Logit,
                save: false,
            },
            // Inference's.
            Pass {
                exponential: Exponential::Fast,
                output: Output::LogitAndAttention,
                save: false,
            },
        ];
        for (task, chunk) in saved.tasks.iter().zip(&saved.chunks) {
            let fold = &saved.folds[task.shape];
            let first = task.shape * points + task.start;
            let rows = &inputs.points[3 * first..3 * (first + task.rows)];
            let bias = Some(&inputs.bias[task.shape * parts..(task.shape + 1) * parts]);
            let p = inputs.params.values();
            for pass in passes {
                let w = &weights;
                let a = forward_rows(&layout, &off, p, w, fold, rows, bias, pass);
                let b = forward_rows_portable(&layout, &off, p, w, fold, rows, bias, pass);
                assert_eq!((&a.logits, &a.attention), (&b.logits, &b.attention));
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: the CPU runs AVX2, checked where `avx2` is set.
                    let c =
                        unsafe { forward_rows_avx2(&layout, &off, p, w, fold, rows, bias, pass) };
                    assert_eq!((&a.logits, &a.attention), (&c.logits, &c.attention));
                }
            }
            for (build, acc) in [
                (backward_chunk as BackwardChunk, &mut dispatched),
                (backward_chunk_portable, &mut portable),
            ] {
                let t = &transposed;
                build(
                    &layout, &off, &inputs, &saved, t, *task, chunk, &dlogits, acc,
                );
            }
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                let acc = &mut avx2_built;
                // SAFETY: the CPU runs AVX2, checked where `avx2` is set.
                unsafe {
                    let t = &transposed;
                    backward_chunk_avx2(
                        &layout, &off, &inputs, &saved, t, *task, chunk, &dlogits, acc,
                    )
                };
            }
        }
        assert!(logits.iter().all(|v| v.is_finite()));
        assert_eq!(dispatched.params, portable.params);
        assert_eq!(dispatched.folded, portable.folded);
        if avx2 {
            assert_eq!(avx2_built.params, portable.params);
            assert_eq!(avx2_built.folded, portable.folded);
        }
        assert!(dispatched.folded.iter().any(|&g| g != 0.0));
    }

    #[test]
    fn balanced_chunks_are_equal_and_fixed_ones_keep_training_sizes() {
        let workers = rayon::current_num_threads().max(1);
        // Training's sizes: 1000 and 500 rows per shape in batches of 16.
        for n in [1000, 500, 300] {
            assert_eq!(chunk_rows(Chunking::Fixed, n, 16), BLOCK_ROWS);
        }
        for (n, shapes) in [(300, 1), (300, 3), (1000, 16), (40, 1), (5000, 2)] {
            let rows = chunk_rows(Chunking::Balanced, n, shapes);
            let chunks = n.div_ceil(rows);
            assert!(rows <= BLOCK_ROWS, "{n} x {shapes}: {rows} rows");
            // Equal up to rounding: the last chunk is short by less than one row per chunk.
            assert!(
                chunks * rows - n < chunks,
                "{n} x {shapes}: {chunks} of {rows}"
            );
            let wanted = workers.div_ceil(shapes).min(n.div_ceil(MIN_BALANCED_ROWS));
            assert!(
                chunks >= wanted,
                "{n} x {shapes}: {chunks} chunks, {workers} workers"
            );
        }
        // One shape of 300 points on two workers: two tasks of 150, not 256 and 44.
        if workers == 2 {
            assert_eq!(chunk_rows(Chunking::Balanced, 300, 1), 150);
        }
    }
}
