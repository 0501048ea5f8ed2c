//! Fully connected layers, `x * weight + bias`, with the batch split over the threads.
//!
//! Flex multiplies with gemm's own threading, which on two threads left a quarter of the
//! teacher's training step waiting on the other thread. Here each thread multiplies its own rows
//! (forward, input gradient) or sums the weight gradient over its own rows, one task per thread.

use burn::backend::TensorMetadata;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, DType, Dispatch, Flex, backend_extension};
use burn::tensor::{Shape, Tensor};

use super::matmul::{column_sums_by_samples, product_by_samples, transposed_product_by_samples};
use super::{tensor, values};

/// Fully connected layers with hand-written kernels.
#[backend_extension(Flex, Autodiff)]
pub trait FastLinear: Backend {
    /// `x * weight + bias`: `x` `[batch, inputs]`, `weight` `[inputs, outputs]` (burn's `Linear`
    /// layout), `bias` `[outputs]`.
    fn linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The sizes of one product.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dims {
    batch: usize,
    inputs: usize,
    outputs: usize,
}

impl Dims {
    /// The sizes, or `None` where these kernels do not apply (a dtype other than f32, shapes that
    /// do not match).
    fn of(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor) -> Option<Dims> {
        let f32s = [x, weight, bias].iter().all(|t| t.dtype() == DType::F32);
        let (xs, ws, bs) = (x.layout().shape(), weight.layout().shape(), bias.layout().shape());
        let fits = f32s && xs.num_dims() == 2 && ws.num_dims() == 2 && bs.num_dims() == 1;
        (fits && xs[1] == ws[0] && bs[0] == ws[1]).then(|| Dims { batch: xs[0], inputs: ws[0], outputs: ws[1] })
    }
}

/// burn's own operations, for what the kernels here do not cover.
fn fallback<B: Backend>(x: FloatTensor<B>, weight: FloatTensor<B>, bias: FloatTensor<B>) -> FloatTensor<B> {
    let outputs = bias.shape().num_elements();
    B::float_add(B::float_matmul(x, weight), B::float_reshape(bias, Shape::new([1, outputs])))
}

impl FastLinear for Flex {
    fn linear(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        match Dims::of(&x, &weight, &bias) {
            Some(dims) => forward(&x, &weight, &bias, dims),
            None => fallback::<Flex>(x, weight, bias),
        }
    }
}

/// What the backward step keeps: the input and the weight of the forward pass.
#[derive(Debug, Clone)]
struct LinearState {
    x: FlexTensor,
    weight: FlexTensor,
    dims: Dims,
}

#[derive(Debug)]
struct LinearBackward;

impl Backward<Flex, 3> for LinearBackward {
    type State = LinearState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let LinearState { x, weight, dims } = ops.state;
        let [x_node, weight_node, bias_node] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node).to_contiguous();
        let g = values(&grad);
        let rows = (dims.batch, 1);
        if let Some(node) = weight_node {
            // weight_grad[inputs, outputs] = x^T[inputs, batch] * grad[batch, outputs].
            let x = x.to_contiguous();
            let weight_grad = transposed_product_by_samples(rows, (values(&x), dims.inputs), (g, dims.outputs));
            grads.register::<Flex>(node.id, tensor(weight_grad, [dims.inputs, dims.outputs]));
        }
        if let Some(node) = bias_node {
            let sums = column_sums_by_samples(rows, (g, dims.outputs));
            grads.register::<Flex>(node.id, tensor(sums, [dims.outputs]));
        }
        if let Some(node) = x_node {
            // x_grad[batch, inputs] = grad[batch, outputs] * weight^T[outputs, inputs].
            let weight = weight.to_contiguous();
            let weight_t = (values(&weight), 1, dims.outputs);
            let x_grad = product_by_samples(rows, dims.inputs, None, (g, dims.outputs), weight_t);
            grads.register::<Flex>(node.id, tensor(x_grad, [dims.batch, dims.inputs]));
        }
    }
}

impl<C: CheckpointStrategy> FastLinear for Autodiff<Flex, C> {
    fn linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        let Some(dims) = Dims::of(x.primitive(), weight.primitive(), bias.primitive()) else {
            return fallback::<Self>(x, weight, bias);
        };
        let (x, x_node) = x.into_parts();
        let (weight, weight_node) = weight.into_parts();
        let (bias, bias_node) = bias.into_parts();
        match LinearBackward.prepare::<C>([x_node, weight_node, bias_node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let output = forward(&x, &weight, &bias, dims);
                prep.finish(LinearState { x, weight, dims }, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(&x, &weight, &bias, dims)),
        }
    }
}

/// `x * weight + bias`, with or without autodiff: [`FastLinear::linear`] on flex, burn's own
/// operations elsewhere.
pub fn linear(x: Tensor<2>, weight: Tensor<2>, bias: Tensor<1>) -> Tensor<2> {
    if !super::on_flex(&x.device()) {
        return x.matmul(weight) + bias.unsqueeze_dim(0);
    }
    Tensor::from_dispatch(<Dispatch as FastLinear>::linear(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
    ))
}

/// `x * weight + bias`, `[batch, outputs]`.
fn forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor, dims: Dims) -> FlexTensor {
    let (x, weight, bias) = (x.to_contiguous(), weight.to_contiguous(), bias.to_contiguous());
    let weight = (values(&weight), dims.outputs, 1);
    let out = product_by_samples((dims.batch, 1), dims.outputs, Some(values(&bias)), (values(&x), dims.inputs), weight);
    tensor(out, [dims.batch, dims.outputs])
}
