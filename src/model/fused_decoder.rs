//! The occupancy decoder f_c for training: one fused forward pass that keeps what the backward
//! pass needs, and the hand-written backward pass, on row-major `f32` buffers.
//!
//! Same function as [`OccupancyDecoder::forward`](super::layers::OccupancyDecoder::forward)
//! with the keys and values computed inside. As in the inference path, the query projection is
//! folded into the keys (`A_h = W_q,h K_h^T / sqrt(d_h)`, `d x m`) and the output projection into
//! the values (`C_h = V_h W_o,h`, `m x d`) once per shape, so a layer costs `2 d H m` per query
//! instead of `4 d^2`; the backward pass accumulates the gradients of `A` and `C` per shape and
//! unfolds them into `W_q`, `W_o`, the keys and the values at the end. Rows are processed in
//! chunks on the rayon pool, each chunk single-threaded; parameter gradients are summed per
//! worker and then summed in a fixed order.
//!
//! All weights travel as one flat vector in the order of [`DecoderLayout`]; the burn side
//! (`decoder_op`) concatenates the module's parameters in that order.

use super::kernels::{
    MatMut, MatRef, add_column_sums, add_rows, dispatch_simd, fast_sin, gemm, join_columns,
    lane_sum, normalize, relu_gradient, relu_in_place, softmax_in_place,
};
use rayon::prelude::*;

/// Rows per task (at most, with [`Chunking::Balanced`]).
const CHUNK: usize = 256;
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
    pub params: Vec<f32>,
    /// Shapes in the batch.
    pub shapes: usize,
    /// Query points per shape.
    pub points_per_shape: usize,
    /// Parts per shape.
    pub parts: usize,
    /// How the rows are cut into tasks.
    pub chunking: Chunking,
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
        Chunking::Fixed => CHUNK,
        Chunking::Balanced => {
            let workers = rayon::current_num_threads().max(1);
            let chunks = points
                .div_ceil(CHUNK)
                .max(workers.div_ceil(shapes.max(1)))
                .min(points.div_ceil(MIN_BALANCED_ROWS))
                .max(1);
            points.div_ceil(chunks)
        }
    }
}

/// One shape's keys and values and their folded forms, per layer.
#[derive(Clone, Debug)]
struct ShapeFold {
    keys: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
    /// `A` `[d, H m]`.
    scores: Vec<Vec<f32>>,
    /// `C` `[H m, d]`.
    mix: Vec<Vec<f32>>,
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
    folds: Vec<ShapeFold>,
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

/// Forward pass over a batch: logits `[shapes, points]` and, with `save`, what
/// [`backward`] needs.
pub fn forward(
    layout: &DecoderLayout,
    inputs: &DecoderInputs,
    save: bool,
) -> (Vec<f32>, Option<SavedForward>) {
    let off = layout.offsets();
    assert_eq!(inputs.params.len(), off.total, "flat decoder parameters");
    let folds: Vec<ShapeFold> = (0..inputs.shapes)
        .into_par_iter()
        .map(|s| fold_shape(layout, &off, inputs, s))
        .collect();
    let tasks = tasks(inputs);
    let results: Vec<(Vec<f32>, Option<ChunkSaved>)> = tasks
        .par_iter()
        .map(|t| forward_chunk(layout, &off, inputs, &folds[t.shape], *t, save))
        .collect();
    let mut logits = Vec::with_capacity(inputs.shapes * inputs.points_per_shape);
    let mut chunks = Vec::with_capacity(if save { tasks.len() } else { 0 });
    for (l, saved) in results {
        logits.extend(l);
        chunks.extend(saved);
    }
    let saved = save.then_some(SavedForward {
        folds,
        tasks,
        chunks,
    });
    (logits, saved)
}

fn fold_shape(
    layout: &DecoderLayout,
    off: &Offsets,
    inputs: &DecoderInputs,
    s: usize,
) -> ShapeFold {
    let (d, m, dh_all) = (layout.d, inputs.parts, layout.dim_h);
    let heads = layout.heads;
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let p = &inputs.params;
    let ctx = MatRef::new(
        &inputs.contextual[s * m * dh_all..(s + 1) * m * dh_all],
        m,
        dh_all,
    );
    let mut fold = ShapeFold {
        keys: Vec::new(),
        values: Vec::new(),
        scores: Vec::new(),
        mix: Vec::new(),
    };
    for b in &off.blocks {
        let mut keys = vec![0.0f32; m * d];
        let mut values = vec![0.0f32; m * d];
        gemm(
            MatMut::new(&mut keys, m, d),
            ctx,
            MatRef::new(&p[b.key..], dh_all, d),
            false,
            1.0,
        );
        gemm(
            MatMut::new(&mut values, m, d),
            ctx,
            MatRef::new(&p[b.value..], dh_all, d),
            false,
            1.0,
        );
        let mut scores = vec![0.0f32; d * heads * m];
        let mut mix = vec![0.0f32; heads * m * d];
        let wq = MatRef::new(&p[b.query..], d, d);
        let wo = MatRef::new(&p[b.out..], d, d);
        for h in 0..heads {
            gemm(
                MatMut::columns(&mut scores, d, heads * m, h * m, m),
                wq.columns(h * dh, dh),
                MatRef::new(&keys, m, d).columns(h * dh, dh).t(),
                false,
                scale,
            );
            gemm(
                MatMut::new(&mut mix[h * m * d..(h + 1) * m * d], m, d),
                MatRef::new(&values, m, d).columns(h * dh, dh),
                wo.rows(h * dh, dh),
                false,
                1.0,
            );
        }
        fold.keys.push(keys);
        fold.values.push(values);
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
    /// One task's forward pass ([`forward_chunk_portable`], in its AVX-512 or AVX2 build where
    /// the CPU has it).
    fn forward_chunk / forward_chunk_avx512, forward_chunk_avx2 => forward_chunk_portable(
        layout: &DecoderLayout,
        off: &Offsets,
        inputs: &DecoderInputs,
        fold: &ShapeFold,
        task: Task,
        save: bool,
    ) -> (Vec<f32>, Option<ChunkSaved>)
}

#[inline(always)]
fn forward_chunk_portable(
    layout: &DecoderLayout,
    off: &Offsets,
    inputs: &DecoderInputs,
    fold: &ShapeFold,
    task: Task,
    save: bool,
) -> (Vec<f32>, Option<ChunkSaved>) {
    let (d, m, heads, f) = (layout.d, inputs.parts, layout.heads, layout.ffn);
    let hm = heads * m;
    let n = task.rows;
    let p = &inputs.params;
    let first = task.shape * inputs.points_per_shape + task.start;
    let pts = &inputs.points[3 * first..3 * (first + n)];
    let bias = &inputs.bias[task.shape * m..(task.shape + 1) * m];

    let z = encoding_arguments(layout, off, p, pts);
    let mut pe = vec![0.0f32; n * d];
    for r in 0..n {
        let row = &mut pe[r * d..(r + 1) * d];
        row[..3].copy_from_slice(&pts[3 * r..3 * r + 3]);
        for (o, &v) in row[3..].iter_mut().zip(&z[r * (d - 3)..(r + 1) * (d - 3)]) {
            *o = fast_sin(layout.frequency * v);
        }
    }
    let mut x = pe.clone();
    let mut u = vec![0.0f32; n * d];
    let mut blocks = Vec::with_capacity(if save { off.blocks.len() } else { 0 });
    for (l, b) in off.blocks.iter().enumerate() {
        let mut xh1 = vec![0.0f32; n * d];
        let mut rstd1 = vec![0.0f32; n];
        normalize(&x, d, &mut xh1, &mut rstd1);
        affine(
            &xh1,
            &p[b.norm_attn_gamma..b.norm_attn_gamma + d],
            &p[b.norm_attn_beta..b.norm_attn_beta + d],
            &mut u,
        );
        let mut attn = vec![0.0f32; n * hm];
        gemm(
            MatMut::new(&mut attn, n, hm),
            MatRef::new(&u, n, d),
            MatRef::new(&fold.scores[l], d, hm),
            false,
            1.0,
        );
        for group in attn.chunks_exact_mut(m) {
            for (v, b) in group.iter_mut().zip(bias) {
                *v += b;
            }
            softmax_in_place(group);
        }
        add_rows(&mut x, &p[b.out_bias..b.out_bias + d]);
        gemm(
            MatMut::new(&mut x, n, d),
            MatRef::new(&attn, n, hm),
            MatRef::new(&fold.mix[l], hm, d),
            true,
            1.0,
        );
        let mut xh2 = vec![0.0f32; n * d];
        let mut rstd2 = vec![0.0f32; n];
        normalize(&x, d, &mut xh2, &mut rstd2);
        affine(
            &xh2,
            &p[b.norm_ffn_gamma..b.norm_ffn_gamma + d],
            &p[b.norm_ffn_beta..b.norm_ffn_beta + d],
            &mut u,
        );
        let mut hidden = vec![0.0f32; n * f];
        for row in hidden.chunks_exact_mut(f) {
            row.copy_from_slice(&p[b.ffn_in_bias..b.ffn_in_bias + f]);
        }
        gemm(
            MatMut::new(&mut hidden, n, f),
            MatRef::new(&u, n, d),
            MatRef::new(&p[b.ffn_in..], d, f),
            true,
            1.0,
        );
        relu_in_place(&mut hidden);
        add_rows(&mut x, &p[b.ffn_out_bias..b.ffn_out_bias + d]);
        gemm(
            MatMut::new(&mut x, n, d),
            MatRef::new(&hidden, n, f),
            MatRef::new(&p[b.ffn_out..], f, d),
            true,
            1.0,
        );
        if save {
            blocks.push(BlockSaved {
                norm_attn: xh1,
                rstd_attn: rstd1,
                attention: attn,
                norm_ffn: xh2,
                rstd_ffn: rstd2,
                hidden,
            });
        }
    }
    let mut input = vec![0.0f32; n * 2 * d];
    for r in 0..n {
        input[r * 2 * d..r * 2 * d + d].copy_from_slice(&pe[r * d..(r + 1) * d]);
        input[r * 2 * d + d..(r + 1) * 2 * d].copy_from_slice(&x[r * d..(r + 1) * d]);
    }
    let mut head_inputs = Vec::with_capacity(off.head.len());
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
        gemm(
            MatMut::new(&mut next, n, h.output),
            MatRef::new(&current, n, h.input),
            MatRef::new(&p[h.weight..], h.input, h.output),
            true,
            1.0,
        );
        if i < last {
            relu_in_place(&mut next);
        }
        let consumed = std::mem::replace(&mut current, next);
        if save {
            head_inputs.push(consumed);
        }
    }
    let saved = save.then_some(ChunkSaved {
        blocks,
        head_inputs,
    });
    (current, saved)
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
    let work: Vec<(&Task, &ChunkSaved)> = saved.tasks.iter().zip(&saved.chunks).collect();
    // One accumulator per worker, summed in a fixed order: the result does not depend on
    // which thread ran what, so training stays reproducible.
    let partial: Vec<Accumulator> = work
        .par_chunks(per_worker)
        .map(|group| {
            let mut acc = zero();
            for (task, chunk) in group {
                backward_chunk(
                    layout, &off, inputs, saved, **task, chunk, dlogits, &mut acc,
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
        task: Task,
        chunk: &ChunkSaved,
        dlogits: &[f32],
        acc: &mut Accumulator,
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_chunk_portable(
    layout: &DecoderLayout,
    off: &Offsets,
    inputs: &DecoderInputs,
    saved: &SavedForward,
    task: Task,
    chunk: &ChunkSaved,
    dlogits: &[f32],
    acc: &mut Accumulator,
) {
    let (d, m, heads, f) = (layout.d, inputs.parts, layout.heads, layout.ffn);
    let hm = heads * m;
    let n = task.rows;
    let p = &inputs.params;
    let fold = &saved.folds[task.shape];
    let first = task.shape * inputs.points_per_shape + task.start;
    let pts = &inputs.points[3 * first..3 * (first + n)];

    // Head, last layer first.
    let mut grad = dlogits[first..first + n].to_vec();
    let mut dinput = vec![0.0f32; n * 2 * d];
    for (i, h) in off.head.iter().enumerate().rev() {
        let input = &chunk.head_inputs[i];
        if let Some(params) = acc.params.as_mut() {
            gemm(
                MatMut::new(&mut params[h.weight..], h.input, h.output),
                MatRef::new(input, n, h.input).t(),
                MatRef::new(&grad, n, h.output),
                true,
                1.0,
            );
            add_column_sums(&mut params[h.bias..h.bias + h.output], &grad, h.output);
        }
        let mut din = vec![0.0f32; n * h.input];
        gemm(
            MatMut::new(&mut din, n, h.input),
            MatRef::new(&grad, n, h.output),
            MatRef::new(&p[h.weight..], h.input, h.output).t(),
            false,
            1.0,
        );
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
            gemm(
                MatMut::new(&mut params[b.ffn_out..], f, d),
                MatRef::new(&s.hidden, n, f).t(),
                MatRef::new(&dx, n, d),
                true,
                1.0,
            );
        }
        gemm(
            MatMut::new(&mut dh, n, f),
            MatRef::new(&dx, n, d),
            MatRef::new(&p[b.ffn_out..], f, d).t(),
            false,
            1.0,
        );
        relu_gradient(&mut dh, &s.hidden);
        if let Some(params) = acc.params.as_mut() {
            add_column_sums(&mut params[b.ffn_in_bias..b.ffn_in_bias + f], &dh, f);
            affine(
                &s.norm_ffn,
                &p[b.norm_ffn_gamma..b.norm_ffn_gamma + d],
                &p[b.norm_ffn_beta..b.norm_ffn_beta + d],
                &mut u,
            );
            gemm(
                MatMut::new(&mut params[b.ffn_in..], d, f),
                MatRef::new(&u, n, d).t(),
                MatRef::new(&dh, n, f),
                true,
                1.0,
            );
        }
        gemm(
            MatMut::new(&mut du, n, d),
            MatRef::new(&dh, n, f),
            MatRef::new(&p[b.ffn_in..], d, f).t(),
            false,
            1.0,
        );
        layer_norm_backward(
            &du,
            &s.norm_ffn,
            &s.rstd_ffn,
            &p[b.norm_ffn_gamma..b.norm_ffn_gamma + d],
            acc.params.as_mut().map(|params| {
                let (head, tail) = params.split_at_mut(b.norm_ffn_beta);
                (
                    &mut head[b.norm_ffn_gamma..b.norm_ffn_gamma + d],
                    &mut tail[..d],
                )
            }),
            &mut dx,
        );

        // Attention: x2 = x + softmax(LN(x) A + bias) C + b_o.
        if let Some(params) = acc.params.as_mut() {
            add_column_sums(&mut params[b.out_bias..b.out_bias + d], &dx, d);
        }
        let base = (task.shape * layout.layers + l) * 2 * d * hm;
        let (da, dc) = acc.folded[base..base + 2 * d * hm].split_at_mut(d * hm);
        gemm(
            MatMut::new(dc, hm, d),
            MatRef::new(&s.attention, n, hm).t(),
            MatRef::new(&dx, n, d),
            true,
            1.0,
        );
        gemm(
            MatMut::new(&mut dp, n, hm),
            MatRef::new(&dx, n, d),
            MatRef::new(&fold.mix[l], hm, d).t(),
            false,
            1.0,
        );
        for (g, pr) in dp.chunks_exact_mut(m).zip(s.attention.chunks_exact(m)) {
            let dot = g.iter().zip(pr).fold(0.0f32, |acc, (a, b)| acc + a * b);
            for (g, &pv) in g.iter_mut().zip(pr) {
                *g = pv * (*g - dot);
            }
        }
        affine(
            &s.norm_attn,
            &p[b.norm_attn_gamma..b.norm_attn_gamma + d],
            &p[b.norm_attn_beta..b.norm_attn_beta + d],
            &mut u,
        );
        gemm(
            MatMut::new(da, d, hm),
            MatRef::new(&u, n, d).t(),
            MatRef::new(&dp, n, hm),
            true,
            1.0,
        );
        gemm(
            MatMut::new(&mut du, n, d),
            MatRef::new(&dp, n, hm),
            MatRef::new(&fold.scores[l], d, hm).t(),
            false,
            1.0,
        );
        layer_norm_backward(
            &du,
            &s.norm_attn,
            &s.rstd_attn,
            &p[b.norm_attn_gamma..b.norm_attn_gamma + d],
            acc.params.as_mut().map(|params| {
                let (head, tail) = params.split_at_mut(b.norm_attn_beta);
                (
                    &mut head[b.norm_attn_gamma..b.norm_attn_gamma + d],
                    &mut tail[..d],
                )
            }),
            &mut dx,
        );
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
    gemm(
        MatMut::new(&mut params[off.encoding..], 3, w),
        MatRef::new(pts, n, 3).t(),
        MatRef::new(&dz, n, w),
        true,
        1.0,
    );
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
    let p = &inputs.params;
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
            params: wave(layout.offsets().total, 0.77, 0.3),
            shapes,
            points_per_shape: points,
            parts,
            chunking: Chunking::Balanced,
        };
        let off = layout.offsets();
        let (logits, saved) = forward(&layout, &inputs, true);
        let saved = saved.expect("saved forward");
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
        for (task, chunk) in saved.tasks.iter().zip(&saved.chunks) {
            let fold = &saved.folds[task.shape];
            let (a, _) = forward_chunk(&layout, &off, &inputs, fold, *task, false);
            let (b, _) = forward_chunk_portable(&layout, &off, &inputs, fold, *task, false);
            assert_eq!(a, b);
            for (build, acc) in [
                (backward_chunk as BackwardChunk, &mut dispatched),
                (backward_chunk_portable, &mut portable),
            ] {
                build(&layout, &off, &inputs, &saved, *task, chunk, &dlogits, acc);
            }
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: the CPU runs AVX2, checked where `avx2` is set.
                let (c, _) =
                    unsafe { forward_chunk_avx2(&layout, &off, &inputs, fold, *task, false) };
                assert_eq!(a, c);
                let acc = &mut avx2_built;
                // SAFETY: as above.
                unsafe {
                    backward_chunk_avx2(&layout, &off, &inputs, &saved, *task, chunk, &dlogits, acc)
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
            assert_eq!(chunk_rows(Chunking::Fixed, n, 16), CHUNK);
        }
        for (n, shapes) in [(300, 1), (300, 3), (1000, 16), (40, 1), (5000, 2)] {
            let rows = chunk_rows(Chunking::Balanced, n, shapes);
            let chunks = n.div_ceil(rows);
            assert!(rows <= CHUNK, "{n} x {shapes}: {rows} rows");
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
