//! The CPU decoder ([`decoder`]) on burn's side: a custom operation on the `flex` backend with
//! its hand-written backward pass registered with burn's autodiff, so training and inversion
//! run f_c as one operation instead of a few hundred small generic ones; and
//! [`OccupancyDecoder::compile`], the same weights for inference.
//!
//! Other backends (the optional GPU one) keep the module's generic forward pass.

use super::decoder::{
    self, Chunking, Decoder, DecoderInputs, DecoderLayout, FrozenWeights, Parameters, SavedForward,
};
use super::kernels::Precision;
use super::layers::OccupancyDecoder;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, backend_extension};
use burn::tensor::{Device, Tensor, TensorData};
use std::sync::Arc;

/// Sizes of one call: the decoder's layout and the batch's dimensions.
#[derive(Clone, Debug)]
pub struct DecoderCall {
    /// The decoder's sizes (fix the flat parameter order).
    pub layout: DecoderLayout,
    /// Shapes in the batch.
    pub shapes: usize,
    /// Query points per shape.
    pub points: usize,
    /// Parts per shape.
    pub parts: usize,
    /// How the rows are cut into tasks.
    pub chunking: Chunking,
    /// How the large products are computed.
    pub precision: Precision,
    /// A frozen decoder's parameters, made ready once; `None`: the `params` operand holds
    /// them.
    pub frozen: Option<Arc<FrozenWeights>>,
}

/// The fused decoder as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait FusedDecoderBackend: Backend {
    /// Occupancy logits `[shapes, points]` for `points` `[shapes, points, 3]`, contextual codes
    /// `[shapes, parts, dim_h]`, a per-part attention bias `[shapes, parts]` and the flat
    /// parameters (empty where `call.frozen` holds them). Differentiable in the codes and the
    /// parameters.
    fn fused_occupancy(
        points: FloatTensor<Self>,
        contextual: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        params: FloatTensor<Self>,
        call: DecoderCall,
    ) -> FloatTensor<Self>;
}

fn floats(t: FloatTensor<Flex>) -> Vec<f32> {
    t.into_data()
        .as_slice::<f32>()
        .expect("the fused decoder runs in f32")
        .to_vec()
}

fn inputs(
    points: FloatTensor<Flex>,
    contextual: FloatTensor<Flex>,
    bias: FloatTensor<Flex>,
    params: FloatTensor<Flex>,
    call: &DecoderCall,
) -> DecoderInputs {
    DecoderInputs {
        points: floats(points),
        contextual: floats(contextual),
        bias: floats(bias),
        params: match &call.frozen {
            Some(frozen) => Parameters::Frozen(Arc::clone(frozen)),
            None => Parameters::Live(floats(params)),
        },
        shapes: call.shapes,
        points_per_shape: call.points,
        parts: call.parts,
        chunking: call.chunking,
        precision: call.precision,
    }
}

fn tensor(values: Vec<f32>, shape: &[usize]) -> FloatTensor<Flex> {
    FloatTensor::<Flex>::from_data(TensorData::new(values, shape.to_vec()))
}

impl FusedDecoderBackend for Flex {
    fn fused_occupancy(
        points: FloatTensor<Self>,
        contextual: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        params: FloatTensor<Self>,
        call: DecoderCall,
    ) -> FloatTensor<Self> {
        let inputs = inputs(points, contextual, bias, params, &call);
        let (logits, _) = decoder::forward(&call.layout, &inputs, false);
        tensor(logits, &[call.shapes, call.points])
    }
}

/// The backward step: the forward pass's inputs and saved activations.
#[derive(Debug)]
struct FusedDecoderBackward;

/// State kept between the passes (shared, never copied).
#[derive(Clone, Debug)]
struct FusedState {
    call: Arc<DecoderCall>,
    inputs: Arc<DecoderInputs>,
    saved: Arc<SavedForward>,
}

impl Backward<Flex, 2> for FusedDecoderBackward {
    type State = FusedState;

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_contextual, node_params] = ops.parents;
        let dlogits = floats(grads.consume::<Flex>(&ops.node));
        let state = ops.state;
        let g = decoder::backward(
            &state.call.layout,
            &state.inputs,
            &state.saved,
            &dlogits,
            node_params.is_some(),
        );
        let call = &state.call;
        if let Some(node) = node_contextual {
            let shape = [call.shapes, call.parts, call.layout.dim_h];
            grads.register::<Flex>(node.id, tensor(g.contextual, &shape));
        }
        if let (Some(node), Some(params)) = (node_params, g.params) {
            let len = params.len();
            grads.register::<Flex>(node.id, tensor(params, &[len]));
        }
    }
}

impl<C: CheckpointStrategy> FusedDecoderBackend for Autodiff<Flex, C> {
    fn fused_occupancy(
        points: FloatTensor<Self>,
        contextual: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        params: FloatTensor<Self>,
        call: DecoderCall,
    ) -> FloatTensor<Self> {
        let prepared = FusedDecoderBackward
            .prepare::<C>([contextual.node(), params.node()])
            .compute_bound()
            .stateful();
        let inputs = inputs(
            points.into_primitive(),
            contextual.into_primitive(),
            bias.into_primitive(),
            params.into_primitive(),
            &call,
        );
        let shape = [call.shapes, call.points];
        match prepared {
            OpsKind::Tracked(prep) => {
                let (logits, saved) = decoder::forward(&call.layout, &inputs, true);
                let state = FusedState {
                    call: Arc::new(call),
                    inputs: Arc::new(inputs),
                    saved: Arc::new(saved.expect("saved activations")),
                };
                prep.finish(state, tensor(logits, &shape))
            }
            OpsKind::UnTracked(prep) => {
                let (logits, _) = decoder::forward(&call.layout, &inputs, false);
                prep.finish(tensor(logits, &shape))
            }
        }
    }
}

/// Whether `device` runs the fused decoder (the CPU backend, with or without autodiff).
pub fn supported(device: &Device) -> bool {
    device.clone().without_autodiff() == Device::flex()
}

impl OccupancyDecoder {
    /// The decoder's sizes for contextual codes of width `dim_h`.
    ///
    /// It reads the parameters in the order training always has: burn initialises a parameter
    /// when it is first read, from the seeded device's random stream, so a fresh network's
    /// weights depend on that order (and the bundled model reproduces only with this one).
    pub fn layout(&self, dim_h: usize) -> DecoderLayout {
        let first = self.blocks.first().expect("at least one occupancy layer");
        DecoderLayout {
            d: self.encoding.weight.val().dims()[1] + 3,
            dim_h,
            heads: first.heads,
            ffn: first.ffn_in.weight.val().dims()[1],
            layers: self.blocks.len(),
            head: self.head.iter().map(|l| l.weight.val().dims()[1]).collect(),
            head_skip: self.head_skip,
            frequency: self.frequency as f32,
        }
    }

    /// Every parameter flattened and concatenated in [`DecoderLayout`] order (differentiable:
    /// gradients flow back to the module's parameters).
    pub fn flat_parameters(&self) -> Tensor<1> {
        fn flat<const D: usize>(t: Tensor<D>) -> Tensor<1> {
            let n: usize = t.dims().iter().product();
            t.reshape([n])
        }
        let weight = |l: &burn::nn::Linear| flat(l.weight.val());
        let bias = |l: &burn::nn::Linear| l.bias.as_ref().expect("a bias").val();
        let norm = |n: &burn::nn::LayerNorm| {
            [
                n.gamma.val(),
                n.beta.as_ref().expect("a layer-norm beta").val(),
            ]
        };
        let mut parts = vec![weight(&self.encoding), bias(&self.encoding)];
        for b in &self.blocks {
            parts.extend(norm(&b.norm_attn));
            parts.extend([weight(&b.query), weight(&b.key), weight(&b.value)]);
            parts.extend([weight(&b.out), bias(&b.out)]);
            parts.extend(norm(&b.norm_ffn));
            parts.extend([weight(&b.ffn_in), bias(&b.ffn_in)]);
            parts.extend([weight(&b.ffn_out), bias(&b.ffn_out)]);
        }
        for l in &self.head {
            parts.extend([weight(l), bias(l)]);
        }
        Tensor::cat(parts, 0)
    }

    /// The same weights for inference, as plain buffers.
    pub fn compile(&self) -> Decoder {
        let (layout, params) = self.flat_values();
        Decoder::new(layout, params)
    }

    /// This decoder frozen (inversion), its weights made ready for `precision` once.
    pub fn frozen(&self, precision: Precision) -> FrozenDecoder {
        let (layout, params) = self.flat_values();
        let weights = Arc::new(FrozenWeights::new(&layout, params, precision));
        FrozenDecoder { layout, weights }
    }

    /// The layout and the flat parameters as plain values.
    fn flat_values(&self) -> (DecoderLayout, Vec<f32>) {
        let params = self
            .flat_parameters()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32 weights");
        let dim_h = self.blocks[0].key.weight.val().dims()[0];
        (self.layout(dim_h), params)
    }

    /// Occupancy logits `[B, N]` for points `[B, N, 3]` and contextual codes `[B, m, dim_h]`
    /// through the fused operation, rows cut into tasks as `chunking` says; `bias` `[B, m]`
    /// masks parts (0 kept, very negative dropped). The device must be [`supported`].
    pub fn forward_fused(
        &self,
        points: Tensor<3>,
        contextual: Tensor<3>,
        bias: Option<Tensor<2>>,
        chunking: Chunking,
        precision: Precision,
    ) -> Tensor<2> {
        let dim_h = contextual.dims()[2];
        let call = DecoderCall::new(
            self.layout(dim_h),
            &points,
            &contextual,
            chunking,
            precision,
        );
        let params = self.flat_parameters();
        debug_assert_eq!(params.dims()[0], call.layout.parameters());
        call.run(points, contextual, bias, params)
    }
}

/// A frozen occupancy decoder for the fused operation: its parameters flattened and its
/// weights made ready for its precision once, instead of at each of an inversion's steps.
#[derive(Clone, Debug)]
pub struct FrozenDecoder {
    layout: DecoderLayout,
    weights: Arc<FrozenWeights>,
}

impl FrozenDecoder {
    /// [`OccupancyDecoder::forward_fused`] of the frozen decoder with every part kept, at the
    /// precision it was frozen for: differentiable in the codes alone.
    pub fn forward(
        &self,
        points: Tensor<3>,
        contextual: Tensor<3>,
        chunking: Chunking,
    ) -> Tensor<2> {
        let precision = self.weights.precision();
        let mut call = DecoderCall::new(
            self.layout.clone(),
            &points,
            &contextual,
            chunking,
            precision,
        );
        call.frozen = Some(Arc::clone(&self.weights));
        let params = Tensor::zeros([0], &points.device());
        call.run(points, contextual, None, params)
    }
}

impl DecoderCall {
    fn new(
        layout: DecoderLayout,
        points: &Tensor<3>,
        contextual: &Tensor<3>,
        chunking: Chunking,
        precision: Precision,
    ) -> Self {
        let [shapes, n, _] = points.dims();
        Self {
            layout,
            shapes,
            points: n,
            parts: contextual.dims()[1],
            chunking,
            precision,
            frozen: None,
        }
    }

    /// The fused operation for this call; `bias` `None` keeps every part.
    fn run(
        self,
        points: Tensor<3>,
        contextual: Tensor<3>,
        bias: Option<Tensor<2>>,
        params: Tensor<1>,
    ) -> Tensor<2> {
        let bias =
            bias.unwrap_or_else(|| Tensor::zeros([self.shapes, self.parts], &points.device()));
        Tensor::from_dispatch(<Dispatch as FusedDecoderBackend>::fused_occupancy(
            points.into_dispatch(),
            contextual.into_dispatch(),
            bias.into_dispatch(),
            params.into_dispatch(),
            self,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{SpaghettiConfig, tiny_for_tests as config};
    use crate::model::layers::BlendSource;
    use crate::model::network::{keep_bias, mask_bias};
    use burn::module::Module;
    use burn::tensor::Distribution;
    use burn::tensor::Gradients as TensorGradients;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().unwrap()
    }

    /// Every parameter's gradient in [`DecoderLayout`] order, one entry per tensor.
    fn parameter_gradients(decoder: &OccupancyDecoder, grads: &TensorGradients) -> Vec<Vec<f32>> {
        let weight = |l: &burn::nn::Linear| l.weight.val();
        let bias = |l: &burn::nn::Linear| l.bias.as_ref().unwrap().val();
        let matrix = |t: Tensor<2>| values(t.grad(grads).expect("a gradient"));
        let vector = |t: Tensor<1>| values(t.grad(grads).expect("a gradient"));
        let mut out = Vec::new();
        out.push(matrix(weight(&decoder.encoding)));
        out.push(vector(bias(&decoder.encoding)));
        for b in &decoder.blocks {
            out.push(vector(b.norm_attn.gamma.val()));
            out.push(vector(b.norm_attn.beta.as_ref().unwrap().val()));
            for l in [&b.query, &b.key, &b.value, &b.out] {
                out.push(matrix(weight(l)));
            }
            out.push(vector(bias(&b.out)));
            out.push(vector(b.norm_ffn.gamma.val()));
            out.push(vector(b.norm_ffn.beta.as_ref().unwrap().val()));
            out.push(matrix(weight(&b.ffn_in)));
            out.push(vector(bias(&b.ffn_in)));
            out.push(matrix(weight(&b.ffn_out)));
            out.push(vector(bias(&b.ffn_out)));
        }
        for l in &decoder.head {
            out.push(matrix(weight(l)));
            out.push(vector(bias(l)));
        }
        out
    }

    fn worst_relative(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / scale)
            .fold(0.0, f32::max)
    }

    fn assert_close(got: &[f32], want: &[f32], tolerance: f32, what: &str) {
        let error = worst_relative(got, want);
        assert!(error < tolerance, "{what}: {error:e}");
    }

    /// The tiny preset's decoder (head skip `skip`) on the autodiff CPU device seeded with
    /// `seed`, random contextual codes `[b, m, dim_h]` and points `[b, n, 3]`.
    fn random_decoder(
        skip: Option<usize>,
        seed: u64,
        b: usize,
        n: usize,
    ) -> (SpaghettiConfig, OccupancyDecoder, Tensor<3>, Tensor<3>) {
        let c = config(skip);
        let device = Device::flex().autodiff();
        device.seed(seed);
        let decoder = OccupancyDecoder::new(&c, &device);
        let contextual = Tensor::<3>::random(
            [b, c.parts, c.dim_h],
            Distribution::Normal(0.0, 1.0),
            &device,
        );
        let points = Tensor::<3>::random([b, n, 3], Distribution::Uniform(-1.0, 1.0), &device);
        (c, decoder, contextual, points)
    }

    #[test]
    fn the_cpu_decoder_matches_burn_values_and_gradients() {
        for skip in [None, Some(1)] {
            let (b, n) = (3, 300);
            let (c, decoder, contextual, points) = random_decoder(skip, 5, b, n);
            let (device, m) = (points.device(), c.parts);
            let weights = Tensor::<2>::random([b, n], Distribution::Normal(0.0, 1.0), &device);
            let keep: Vec<f32> = (0..b * m).map(|i| f32::from(i % 3 != 1)).collect();
            let keep = Tensor::<2>::from_data(TensorData::new(keep, [b, m]), &device);

            let run = |fused: bool| {
                let ctx = contextual.clone().detach().require_grad();
                let logits = if fused {
                    decoder.forward_fused(
                        points.clone(),
                        ctx.clone(),
                        Some(keep_bias(keep.clone())),
                        Chunking::Fixed,
                        Precision::F32,
                    )
                } else {
                    let kv = decoder.keys_values(ctx.clone());
                    decoder.forward(points.clone(), &kv, Some(mask_bias(keep.clone())))
                };
                let grads = (logits.clone() * weights.clone()).sum().backward();
                let dctx = values(ctx.grad(&grads).expect("contextual gradient"));
                (values(logits), dctx, parameter_gradients(&decoder, &grads))
            };
            let (logits_ref, ctx_ref, params_ref) = run(false);
            let (logits, ctx, params) = run(true);
            assert_close(
                &logits,
                &logits_ref,
                1e-4,
                &format!("logits, skip {skip:?}"),
            );
            assert_close(&ctx, &ctx_ref, 1e-3, &format!("codes, skip {skip:?}"));
            let lengths: Vec<usize> = params.iter().map(Vec::len).collect();
            assert_eq!(lengths, decoder.layout(c.dim_h).segments());
            for (i, (got, want)) in params.iter().zip(&params_ref).enumerate() {
                let error = worst_relative(got, want);
                assert!(error < 1e-3, "parameter {i}: {error:e}, skip {skip:?}");
            }
        }
    }

    #[test]
    fn frozen_decoder_gives_the_same_code_gradients_without_parameter_gradients() {
        let (_, decoder, contextual, points) = random_decoder(None, 9, 2, 200);
        let run = |decoder: &OccupancyDecoder, chunking: Chunking| {
            let ctx = contextual.clone().detach().require_grad();
            let grads = decoder
                .forward_fused(points.clone(), ctx.clone(), None, chunking, Precision::F32)
                .sum()
                .backward();
            let dctx = values(ctx.grad(&grads).expect("contextual gradient"));
            let has_weight_gradient = decoder.head[0].weight.val().grad(&grads).is_some();
            (dctx, has_weight_gradient)
        };
        // Training keeps its row chunks (and so its rounding); inversion's frozen decoder cuts
        // the rows to keep every worker busy, which changes only the order of the sums.
        let (full, trained) = run(&decoder, Chunking::Fixed);
        let (frozen, tracked) = run(&decoder.clone().no_grad(), Chunking::Balanced);
        assert!(trained && !tracked);
        assert!(worst_relative(&frozen, &full) < 1e-5);
    }

    /// A decoder frozen once computes what the fused operation computes from the module's
    /// parameters at every call, at both precisions (up to its faster exponential).
    #[test]
    fn weights_made_ready_once_give_the_same_logits_and_code_gradients() {
        let (_, decoder, contextual, points) = random_decoder(Some(1), 13, 2, 300);
        let decoder = decoder.no_grad();
        for precision in [Precision::F32, Precision::Bf16] {
            let frozen = decoder.frozen(precision);
            let run = |once: bool| {
                let ctx = contextual.clone().detach().require_grad();
                let (p, c) = (points.clone(), ctx.clone());
                let logits = if once {
                    frozen.forward(p, c, Chunking::Balanced)
                } else {
                    decoder.forward_fused(p, c, None, Chunking::Balanced, precision)
                };
                let grads = (logits.clone() * logits.clone()).sum().backward();
                let dctx = values(ctx.grad(&grads).expect("contextual gradient"));
                (values(logits), dctx)
            };
            let (logits, dctx) = run(true);
            let (logits_live, dctx_live) = run(false);
            assert!(dctx.iter().any(|g| *g != 0.0), "codes get gradients");
            assert_close(
                &logits,
                &logits_live,
                1e-5,
                &format!("logits, {precision:?}"),
            );
            assert_close(&dctx, &dctx_live, 1e-5, &format!("codes, {precision:?}"));
        }
    }

    /// bf16 products (where the CPU has them) give the f32 decoder's logits and gradients to
    /// within bf16's rounding, and are really taken.
    #[test]
    fn bf16_products_follow_the_f32_decoder() {
        let (c, decoder, contextual, points) = random_decoder(Some(1), 11, 3, 300);
        let run = |precision: Precision| {
            let ctx = contextual.clone().detach().require_grad();
            let logits = decoder.forward_fused(
                points.clone(),
                ctx.clone(),
                None,
                Chunking::Fixed,
                precision,
            );
            let grads = (logits.clone() * logits.clone()).sum().backward();
            let dctx = values(ctx.grad(&grads).expect("contextual gradient"));
            (values(logits), dctx, parameter_gradients(&decoder, &grads))
        };
        let (logits, ctx, params) = run(Precision::F32);
        let (logits_bf16, ctx_bf16, params_bf16) = run(Precision::Bf16);
        if Precision::Bf16.on_this_cpu() == Precision::F32 {
            assert_eq!((&logits, &ctx), (&logits_bf16, &ctx_bf16));
            return;
        }
        assert_ne!(logits, logits_bf16, "the bf16 products were taken");
        assert!(worst_relative(&logits_bf16, &logits) < 1e-2, "logits");
        assert!(worst_relative(&ctx_bf16, &ctx) < 3e-2, "codes");
        assert_eq!(params.len(), decoder.layout(c.dim_h).segments().len());
        for (i, (got, want)) in params_bf16.iter().zip(&params).enumerate() {
            let error = worst_relative(got, want);
            assert!(error < 3e-2, "parameter {i}: {error:e}");
        }
    }

    /// Inference ([`OccupancyDecoder::compile`]) computes burn's generic decoder, attention
    /// blends and attention read-outs included, with its faster exponential.
    #[test]
    fn the_compiled_decoder_matches_burn_with_blends_and_attention() {
        for skip in [None, Some(1)] {
            let c = config(skip);
            let device = Device::flex();
            device.seed(3);
            let decoder = OccupancyDecoder::new(&c, &device);
            let compiled = decoder.compile();
            let m = c.parts;
            let codes: Vec<Tensor<3>> = (0..2)
                .map(|_| Tensor::random([1, m, c.dim_h], Distribution::Normal(0.0, 1.0), &device))
                .collect();
            let points =
                Tensor::<3>::random([1, 300, 3], Distribution::Uniform(-1.0, 1.0), &device);
            let p: Vec<[f32; 3]> = values(points.clone())
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            let flat: Vec<Vec<f32>> = codes.iter().map(|t| values(t.clone())).collect();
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
            let folded = compiled.fold(&[(&flat[0], 0.3), (&flat[1], 0.7)]);
            let logits = compiled.forward(&folded, &p);
            let attention = compiled.attention(&folded, &p);
            assert!(
                worst_relative(&logits, &values(reference.logits)) < 1e-4,
                "logits, skip {skip:?}"
            );
            assert!(
                worst_relative(&attention, &values(reference.attention)) < 1e-4,
                "attention, skip {skip:?}"
            );
            // The combined pass gives exactly what the two passes give.
            assert_eq!(
                compiled.forward_with_attention(&folded, &p),
                (logits, attention)
            );
        }
    }
}
