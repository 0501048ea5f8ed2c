//! Kernels added to burn's flex backend through burn's backend-extension mechanism, where flex's
//! own are the bottleneck of training.
//!
//! Flex computes `tanh` one element at a time with libm and its autodiff backward computes `tanh`
//! of the input a second time, then `1 - y^2` in three more passes: on the teacher's reference
//! network that was 57% of a training step. [`tanh`] instead evaluates a rational approximation
//! that the compiler vectorises, and its backward reuses the forward output in one fused pass
//! (`grad * (1 - y^2)`). Other dtypes than f32 fall back to flex's own operations. [`conv`]
//! does the same for the student's convolutions and [`linear`] for every fully connected layer.

pub mod conv;
pub mod linear;
mod matmul;

pub use conv::conv2d_relu;
pub use linear::linear;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::flex::{FlexTensor, Layout};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Bytes, DType, Dispatch, Flex, backend_extension};
use burn::tensor::{Device, Shape, Tensor};

/// Element-wise operations with hand-written kernels.
#[backend_extension(Flex, Autodiff)]
pub trait FastActivations: Backend {
    /// Hyperbolic tangent, element-wise.
    fn fast_tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl FastActivations for Flex {
    fn fast_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        if x.dtype() != DType::F32 {
            return Flex::float_tanh(x);
        }
        let mut y = contiguous(x);
        let (start, end) = y.layout().contiguous_offsets().expect("a contiguous tensor has contiguous offsets");
        for_each_chunk(&mut y.storage_mut::<f32>()[start..end], |values| {
            values.iter_mut().for_each(|v| *v = tanh_f32(*v))
        });
        y
    }
}

/// The backward step of [`FastActivations::fast_tanh`]; its state is the forward output.
#[derive(Debug)]
struct TanhBackward;

impl Backward<Flex, 1> for TanhBackward {
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let output = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| tanh_input_grad(grad, &output));
    }
}

impl<C: CheckpointStrategy> FastActivations for Autodiff<Flex, C> {
    fn fast_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (primitive, node) = x.into_parts();
        // The output is the state: flex tensors share storage, so keeping it costs no copy, and
        // the backward needs no recomputation.
        match TanhBackward.prepare::<C>([node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let output = Flex::fast_tanh(primitive);
                prep.finish(output.clone(), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fast_tanh(primitive)),
        }
    }
}

/// A contiguous f32 tensor of `shape` holding `values`.
fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D]) -> FlexTensor {
    FlexTensor::new(Bytes::from_elems(values), Layout::contiguous(Shape::new(shape)), DType::F32)
}

/// The elements of a contiguous f32 tensor.
fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("a contiguous f32 tensor")
}

/// `tanh`, with or without autodiff: [`FastActivations::fast_tanh`] on flex, burn's own
/// elsewhere.
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !on_flex(&x.device()) {
        return x.tanh();
    }
    Tensor::from_dispatch(<Dispatch as FastActivations>::fast_tanh(x.into_dispatch()))
}

/// Whether `device` is flex's, with or without autodiff: the backend the kernels are written for.
/// On any other (`quadtrack bench learner` times burn's ndarray backend) the networks use burn's
/// own operations.
fn on_flex(device: &Device) -> bool {
    device.clone().without_autodiff() == Device::flex()
}

/// `grad * (1 - output^2)`, the gradient of tanh's input given its output's.
fn tanh_input_grad(grad: FlexTensor, output: &FlexTensor) -> FlexTensor {
    let fused =
        grad.dtype() == DType::F32 && output.dtype() == DType::F32 && grad.layout().shape() == output.layout().shape();
    let output_values = output.as_slice::<f32>().filter(|_| fused);
    let Some(output_values) = output_values else {
        let one_minus_square =
            Flex::float_add_scalar(Flex::float_neg(Flex::float_mul(output.clone(), output.clone())), 1.0f32.into());
        return Flex::float_mul(grad, one_minus_square);
    };
    let mut grad = contiguous(grad);
    let (start, end) = grad.layout().contiguous_offsets().expect("a contiguous tensor has contiguous offsets");
    let grad_values = &mut grad.storage_mut::<f32>()[start..end];
    for_each_chunk_pair(grad_values, output_values, |g, y| {
        g.iter_mut().zip(y).for_each(|(g, y)| *g *= 1.0 - y * y);
    });
    grad
}

/// `x` with a contiguous layout; the same storage when it already has one.
fn contiguous(x: FlexTensor) -> FlexTensor {
    if x.layout().contiguous_offsets().is_some() { x } else { x.to_contiguous() }
}

/// Elements per parallel task: large enough that a task outweighs rayon's scheduling.
const CHUNK: usize = 16 * 1024;

/// Applies `kernel` to `values` in chunks, in parallel on rayon's current pool.
fn for_each_chunk(values: &mut [f32], kernel: impl Fn(&mut [f32]) + Sync + Send) {
    use rayon::prelude::*;
    values.par_chunks_mut(CHUNK).for_each(kernel);
}

/// Applies `kernel` to matching chunks of `values` and `other`, in parallel on rayon's current
/// pool.
fn for_each_chunk_pair(values: &mut [f32], other: &[f32], kernel: impl Fn(&mut [f32], &[f32]) + Sync + Send) {
    use rayon::prelude::*;
    values.par_chunks_mut(CHUNK).zip(other.par_chunks(CHUNK)).for_each(|(v, o)| kernel(v, o));
}

/// tanh(x) by the rational approximation x P(x^2) / Q(x^2) of Eigen's `ptanh_float` (minimax on
/// the clamped range, where f32 tanh rounds to +-1 beyond). Branch-free, so loops over it
/// vectorise; within a few ulp of libm (tested).
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const TINY: f32 = 0.0004;
    const ALPHA: [f32; 7] =
        [4.893_524_6e-3, 6.372_619_3e-4, 1.485_722_4e-5, 5.122_297e-8, -8.604_672e-11, 2.000_188e-13, -2.760_768_5e-16];
    const BETA: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let c = x.clamp(-CLAMP, CLAMP);
    let c2 = c * c;
    let mut p = ALPHA[6];
    for a in ALPHA[..6].iter().rev() {
        p = p * c2 + a;
    }
    let mut q = BETA[3];
    for b in BETA[..3].iter().rev() {
        q = q * c2 + b;
    }
    // Below TINY, tanh(x) = x to f32 precision, and the ratio would lose relative accuracy.
    if x.abs() < TINY { x } else { c * p / q }
}
