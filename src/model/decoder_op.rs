//! The fused occupancy decoder ([`fused_decoder`]) as a burn operation on the `flex` backend,
//! with its hand-written backward pass registered with burn's autodiff, so training and
//! inversion run f_c as one operation instead of a few hundred small generic ones.
//!
//! Other backends (the optional GPU one) keep the module's generic forward pass.

use super::fused_decoder::{self, Chunking, DecoderInputs, DecoderLayout, SavedForward};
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
#[derive(Clone, Debug, PartialEq)]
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
}

/// The fused decoder as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait FusedDecoderBackend: Backend {
    /// Occupancy logits `[shapes, points]` for `points` `[shapes, points, 3]`, contextual codes
    /// `[shapes, parts, dim_h]`, a per-part attention bias `[shapes, parts]` and the flat
    /// parameters. Differentiable in the codes and the parameters.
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
        params: floats(params),
        shapes: call.shapes,
        points_per_shape: call.points,
        parts: call.parts,
        chunking: call.chunking,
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
        let (logits, _) = fused_decoder::forward(&call.layout, &inputs, false);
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
        let g = fused_decoder::backward(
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
                let (logits, saved) = fused_decoder::forward(&call.layout, &inputs, true);
                let state = FusedState {
                    call: Arc::new(call),
                    inputs: Arc::new(inputs),
                    saved: Arc::new(saved.expect("saved activations")),
                };
                prep.finish(state, tensor(logits, &shape))
            }
            OpsKind::UnTracked(prep) => {
                let (logits, _) = fused_decoder::forward(&call.layout, &inputs, false);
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

    /// A decoder whose parameters train cuts rows as training always did; a frozen one
    /// balances them (see [`Chunking`]).
    fn chunking(&self) -> Chunking {
        if self.encoding.weight.val().is_require_grad() {
            Chunking::Fixed
        } else {
            Chunking::Balanced
        }
    }

    /// Occupancy logits `[B, N]` for points `[B, N, 3]` and contextual codes `[B, m, dim_h]`
    /// through the fused operation; `bias` `[B, m]` masks parts (0 kept, very negative
    /// dropped). The device must be [`supported`].
    pub fn forward_fused(
        &self,
        points: Tensor<3>,
        contextual: Tensor<3>,
        bias: Option<Tensor<2>>,
    ) -> Tensor<2> {
        let [shapes, n, _] = points.dims();
        let [_, parts, dim_h] = contextual.dims();
        let bias = bias.unwrap_or_else(|| Tensor::zeros([shapes, parts], &points.device()));
        let call = DecoderCall {
            layout: self.layout(dim_h),
            shapes,
            points: n,
            parts,
            chunking: self.chunking(),
        };
        let params = self.flat_parameters();
        debug_assert_eq!(params.dims()[0], call.layout.parameters());
        Tensor::from_dispatch(<Dispatch as FusedDecoderBackend>::fused_occupancy(
            points.into_dispatch(),
            contextual.into_dispatch(),
            bias.into_dispatch(),
            params.into_dispatch(),
            call,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::tiny_for_tests as config;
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

    #[test]
    fn fused_decoder_matches_burn_values_and_gradients() {
        for skip in [None, Some(1)] {
            let c = config(skip);
            let device = Device::flex().autodiff();
            device.seed(5);
            let decoder = OccupancyDecoder::new(&c, &device);
            let (b, n, m) = (3, 300, c.parts);
            let contextual =
                Tensor::<3>::random([b, m, c.dim_h], Distribution::Normal(0.0, 1.0), &device);
            let points = Tensor::<3>::random([b, n, 3], Distribution::Uniform(-1.0, 1.0), &device);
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
            assert!(
                worst_relative(&logits, &logits_ref) < 1e-4,
                "logits, skip {skip:?}"
            );
            assert!(
                worst_relative(&ctx, &ctx_ref) < 1e-3,
                "codes, skip {skip:?}"
            );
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
        let c = config(None);
        let device = Device::flex().autodiff();
        device.seed(9);
        let decoder = OccupancyDecoder::new(&c, &device);
        let (b, n, m) = (2, 200, c.parts);
        let contextual =
            Tensor::<3>::random([b, m, c.dim_h], Distribution::Normal(0.0, 1.0), &device);
        let points = Tensor::<3>::random([b, n, 3], Distribution::Uniform(-1.0, 1.0), &device);
        let run = |decoder: &OccupancyDecoder| {
            let ctx = contextual.clone().detach().require_grad();
            let grads = decoder
                .forward_fused(points.clone(), ctx.clone(), None)
                .sum()
                .backward();
            let dctx = values(ctx.grad(&grads).expect("contextual gradient"));
            let has_weight_gradient = decoder.head[0].weight.val().grad(&grads).is_some();
            (dctx, has_weight_gradient)
        };
        let (full, trained) = run(&decoder);
        let frozen_decoder = decoder.clone().no_grad();
        let (frozen, tracked) = run(&frozen_decoder);
        assert!(trained && !tracked);
        // Training keeps its row chunks (and so its rounding); the frozen decoder may cut the
        // rows differently, which changes only the order of the sums.
        assert_eq!(decoder.chunking(), Chunking::Fixed);
        assert_eq!(frozen_decoder.chunking(), Chunking::Balanced);
        assert!(worst_relative(&frozen, &full) < 1e-5);
    }
}
