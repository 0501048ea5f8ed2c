//! The student's convolutions (valid padding, square kernel and stride, one group, no dilation,
//! a ReLU after each) as three batched matrix products.
//!
//! Flex convolves sample by sample, with matrices as narrow as the output image (16 columns for
//! the last layer), and derives the weight gradient from a generic convolution; the student's
//! training step ran at 0.4x PyTorch's. Here the whole batch is one matrix of patches
//! (`im2col`, one row per output pixel, [`Geometry::rows`] x [`Geometry::cols`]), and
//! - forward: `out[rows, out_channels] = relu(patches * weight^T + bias)`;
//! - weight gradient: `grad^T * patches`, with `grad` masked where the ReLU was off; bias
//!   gradient: the column sums of `grad`;
//! - input gradient (only for a tracked input): `grad * weight`, scattered back to the image.
//!
//! A patch lists its window row by row, each row column by column with all channels of a pixel
//! together, so that on channel-last memory a window row is one contiguous run. The output rows
//! are pixels, so its memory is channel-last, and so is the input gradient; both are returned as
//! the usual `[batch, channels, height, width]` tensors with strides that say so, which
//! element-wise operations keep and the next convolution reads with whole-run copies. (Making
//! the output channel-first instead measured 7% slower on the student's training step.)

use std::sync::Arc;

use rayon::prelude::*;

use super::matmul::{
    PARALLEL_MIN_ELEMENTS, column_sums_by_samples, matmul_by_samples, repeat_rows, samples_per_task,
    transposed_product_by_samples,
};
use super::{tensor, values};

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::{FlexTensor, Layout};
use burn::backend::ops::{ActivationOps, ConvOptions, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Bytes, DType, Dispatch, Flex, backend_extension};
use burn::tensor::{Shape, Tensor};

/// Convolutions with hand-written kernels.
#[backend_extension(Flex, Autodiff)]
pub trait FastConv: Backend {
    /// `relu(x * weight + bias)`: `x` `[batch, channels, height, width]` convolved with `weight`
    /// `[out, channels, k, k]` at `stride`, valid padding, plus `bias` `[out]`, then the ReLU
    /// (fused, so that neither it nor its backward is a pass of its own).
    fn conv2d_relu(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
    ) -> FloatTensor<Self>;
}

/// burn's own convolution, for what the kernels here do not cover.
fn options(stride: usize) -> ConvOptions<2> {
    ConvOptions::new([stride, stride], [0, 0], [1, 1], 1)
}

impl FastConv for Flex {
    fn conv2d_relu(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, stride: usize) -> FlexTensor {
        match Geometry::of(&x, &weight, &bias, stride) {
            Some(geometry) => forward(&patches(&x, geometry), &weight, &bias, geometry),
            None => Flex::relu(Flex::conv2d(x, weight, Some(bias), options(stride))),
        }
    }
}

/// What the backward step keeps: the patch matrix, the weight and the output of the forward pass.
#[derive(Debug, Clone)]
struct ConvState {
    patches: Arc<Vec<f32>>,
    weight: FlexTensor,
    output: FlexTensor,
    geometry: Geometry,
}

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    type State = ConvState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let ConvState { patches, weight, output, geometry } = ops.state;
        let [x_node, weight_node, bias_node] = ops.parents;
        let grad = output_grad(grads.consume::<Flex>(&ops.node), &output, geometry);
        if let Some(node) = weight_node {
            grads.register::<Flex>(node.id, weight_grad(&grad, &patches, geometry));
        }
        if let Some(node) = bias_node {
            grads.register::<Flex>(node.id, bias_grad(&grad, geometry));
        }
        if let Some(node) = x_node {
            grads.register::<Flex>(node.id, input_grad(&grad, &weight, geometry));
        }
    }
}

impl<C: CheckpointStrategy> FastConv for Autodiff<Flex, C> {
    fn conv2d_relu(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
    ) -> FloatTensor<Self> {
        let Some(geometry) = Geometry::of(x.primitive(), weight.primitive(), bias.primitive(), stride) else {
            return Self::relu(<Self as ModuleOps<Self>>::conv2d(x, weight, Some(bias), options(stride)));
        };
        let (x, x_node) = x.into_parts();
        let (weight, weight_node) = weight.into_parts();
        let (bias, bias_node) = bias.into_parts();
        let patches = patches(&x, geometry);
        match ConvBackward.prepare::<C>([x_node, weight_node, bias_node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let output = forward(&patches, &weight, &bias, geometry);
                let state = ConvState { patches: Arc::new(patches), weight, output: output.clone(), geometry };
                prep.finish(state, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(&patches, &weight, &bias, geometry)),
        }
    }
}

/// [`FastConv::conv2d_relu`] on tensors of the flex backend, with or without autodiff.
pub fn conv2d_relu(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, stride: usize) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as FastConv>::conv2d_relu(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
    ))
}

/// The sizes of one convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Geometry {
    batch: usize,
    channels: usize,
    height: usize,
    width: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    out_height: usize,
    out_width: usize,
}

impl Geometry {
    /// The geometry, or `None` where these kernels do not apply (a dtype other than f32, a
    /// non-square kernel, a kernel larger than the image, shapes that do not match).
    fn of(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor, stride: usize) -> Option<Geometry> {
        let f32s = [x, weight, bias].iter().all(|t| t.dtype() == DType::F32);
        let (xs, ws, bs) = (x.layout().shape(), weight.layout().shape(), bias.layout().shape());
        if !f32s || xs.num_dims() != 4 || ws.num_dims() != 4 || bs.num_dims() != 1 || stride == 0 {
            return None;
        }
        let (kernel, out_channels) = (ws[2], ws[0]);
        let fits = ws[3] == kernel && ws[1] == xs[1] && bs[0] == out_channels && kernel <= xs[2] && kernel <= xs[3];
        fits.then(|| Geometry {
            batch: xs[0],
            channels: xs[1],
            height: xs[2],
            width: xs[3],
            out_channels,
            kernel,
            stride,
            out_height: (xs[2] - kernel) / stride + 1,
            out_width: (xs[3] - kernel) / stride + 1,
        })
    }

    /// Output pixels of one sample.
    fn pixels(&self) -> usize {
        self.out_height * self.out_width
    }

    /// Rows of the patch matrix: output pixels of the batch.
    fn rows(&self) -> usize {
        self.batch * self.pixels()
    }

    /// Columns of the patch matrix: inputs of one output pixel, ordered (row, column, channel).
    fn cols(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }
}

/// The patch matrix, `rows x cols`, row-major, read through `x`'s strides.
fn patches(x: &FlexTensor, g: Geometry) -> Vec<f32> {
    let data: &[f32] = x.storage();
    let strides = x.layout().strides();
    let (s_b, s_c, s_h, s_w) = (strides[0], strides[1], strides[2], strides[3]);
    let offset = x.layout().start_offset() as isize;
    let run = g.kernel * g.channels;
    // A window row is one contiguous run of memory when the pixels' channels are adjacent and
    // the pixels follow each other (channel-last, or a single channel in any layout).
    let contiguous_runs = (g.channels == 1 || s_c == 1) && s_w == g.channels as isize;
    let mut out = vec![0.0f32; g.rows() * g.cols()];
    for_each_sample(&mut out, g.pixels() * g.cols(), |b, sample| {
        for (p, row) in sample.chunks_exact_mut(g.cols()).enumerate() {
            let (oh, ow) = (p / g.out_width, p % g.out_width);
            let corner = offset + b as isize * s_b + (oh * g.stride) as isize * s_h + (ow * g.stride) as isize * s_w;
            for (kh, window_row) in row.chunks_exact_mut(run).enumerate() {
                let start = corner + kh as isize * s_h;
                if contiguous_runs {
                    // An element loop, not `copy_from_slice`: the runs are short (8 floats in the
                    // first layer), and a call to memcpy per run cost more than the copy.
                    let source = &data[start as usize..start as usize + run];
                    window_row.iter_mut().zip(source).for_each(|(d, s)| *d = *s);
                } else {
                    for (kw, pixel) in window_row.chunks_exact_mut(g.channels).enumerate() {
                        for (c, value) in pixel.iter_mut().enumerate() {
                            *value = data[(start + kw as isize * s_w + c as isize * s_c) as usize];
                        }
                    }
                }
            }
        }
    });
    out
}

/// The weight `[out, channels, k, k]` as the `out x cols` matrix of the patch order.
fn weight_matrix(weight: &FlexTensor, g: Geometry) -> Vec<f32> {
    let weight = weight.to_contiguous();
    let values = values(&weight);
    let mut out = vec![0.0f32; g.out_channels * g.cols()];
    for_each_weight_entry(g, |patch_index, weight_index| out[patch_index] = values[weight_index]);
    out
}

/// Calls `visit(patch_index, weight_index)` for every weight entry: its index in the patch order
/// of [`weight_matrix`] and in the weight's `[out, channels, k, k]` order.
fn for_each_weight_entry(g: Geometry, mut visit: impl FnMut(usize, usize)) {
    let (k, channels) = (g.kernel, g.channels);
    let mut weight_index = 0;
    for o in 0..g.out_channels {
        for c in 0..channels {
            for kh in 0..k {
                for kw in 0..k {
                    visit(o * g.cols() + (kh * k + kw) * channels + c, weight_index);
                    weight_index += 1;
                }
            }
        }
    }
}

/// `relu(patches * weight^T + bias)`, as a channel-last `[batch, out, out_height, out_width]`
/// tensor.
fn forward(patches: &[f32], weight: &FlexTensor, bias: &FlexTensor, g: Geometry) -> FlexTensor {
    let w = weight_matrix(weight, g);
    let bias = bias.to_contiguous();
    let n = g.out_channels;
    let mut out = repeat_rows(values(&bias), g.rows());
    // out[rows, n] += patches[rows, cols] * w^T[cols, n]; w is [n, cols] row-major.
    matmul_by_samples(&mut out, (g.batch, g.pixels()), n, true, (patches, g.cols()), (&w, 1, g.cols()));
    // Written so that NaN stays NaN, as burn's ReLU keeps it.
    out.iter_mut().filter(|v| **v < 0.0).for_each(|v| *v = 0.0);
    channel_last(out, [g.batch, n, g.out_height, g.out_width])
}

/// The gradient at the convolution's output, `rows x out_channels` row-major: `grad` where the
/// ReLU's `output` is positive, else 0.
fn output_grad(grad: FlexTensor, output: &FlexTensor, g: Geometry) -> Vec<f32> {
    let n = g.out_channels;
    let on = output.storage::<f32>();
    let layout = grad.layout();
    let data: &[f32] = grad.storage();
    let strides = layout.strides();
    let channel_last = [(g.pixels() * n) as isize, 1, (g.out_width * n) as isize, n as isize];
    if strides == channel_last && layout.start_offset() == 0 && data.len() >= g.rows() * n {
        // The layout of the next convolution's input gradient: the same order as ours.
        let mut out = vec![0.0f32; g.rows() * n];
        for_each_sample(&mut out, g.pixels() * n, |b, sample| {
            let range = b * g.pixels() * n..(b + 1) * g.pixels() * n;
            let values = sample.iter_mut().zip(&data[range.clone()]).zip(&on[range]);
            values.for_each(|((out, d), y)| *out = if *y > 0.0 { *d } else { 0.0 });
        });
        return out;
    }
    let offset = layout.start_offset() as isize;
    let mut out = vec![0.0f32; g.rows() * n];
    for_each_sample(&mut out, g.pixels() * n, |b, sample| {
        let on = &on[b * g.pixels() * n..];
        for (p, row) in sample.chunks_exact_mut(n).enumerate() {
            let (oh, ow) = (p / g.out_width, p % g.out_width);
            let base = offset + b as isize * strides[0] + oh as isize * strides[2] + ow as isize * strides[3];
            for (c, value) in row.iter_mut().enumerate() {
                if on[p * n + c] > 0.0 {
                    *value = data[(base + c as isize * strides[1]) as usize];
                }
            }
        }
    });
    out
}

/// `grad^T * patches`, `[out, channels, k, k]`.
fn weight_grad(grad: &[f32], patches: &[f32], g: Geometry) -> FlexTensor {
    let n = g.out_channels;
    // matrix[n, cols] = grad^T[n, rows] * patches[rows, cols].
    let matrix = transposed_product_by_samples((g.batch, g.pixels()), (grad, n), (patches, g.cols()));
    // Back from the patch order to the weight's.
    let mut out = vec![0.0f32; n * g.cols()];
    for_each_weight_entry(g, |patch_index, weight_index| out[weight_index] = matrix[patch_index]);
    tensor(out, [n, g.channels, g.kernel, g.kernel])
}

/// The column sums of `grad`, `[out]`.
fn bias_grad(grad: &[f32], g: Geometry) -> FlexTensor {
    tensor(column_sums_by_samples((g.batch, g.pixels()), (grad, g.out_channels)), [g.out_channels])
}

/// `grad * weight` scattered back over the input image, a channel-last
/// `[batch, channels, height, width]` tensor.
fn input_grad(grad: &[f32], weight: &FlexTensor, g: Geometry) -> FlexTensor {
    let w = weight_matrix(weight, g);
    let mut patch_grad = vec![0.0f32; g.rows() * g.cols()];
    // patch_grad[rows, cols] = grad[rows, n] * w[n, cols].
    matmul_by_samples(
        &mut patch_grad,
        (g.batch, g.pixels()),
        g.cols(),
        false,
        (grad, g.out_channels),
        (&w, g.cols(), 1),
    );
    let image = g.height * g.width * g.channels;
    let mut out = vec![0.0f32; g.batch * image];
    let per_sample = g.pixels() * g.cols();
    let run = g.kernel * g.channels;
    for_each_sample(&mut out, image, |b, dx| {
        let rows = patch_grad[b * per_sample..(b + 1) * per_sample].chunks_exact(g.cols());
        for (p, row) in rows.enumerate() {
            let (oh, ow) = (p / g.out_width, p % g.out_width);
            for (kh, window_row) in row.chunks_exact(run).enumerate() {
                let start = ((oh * g.stride + kh) * g.width + ow * g.stride) * g.channels;
                dx[start..start + run].iter_mut().zip(window_row).for_each(|(d, v)| *d += v);
            }
        }
    });
    channel_last(out, [g.batch, g.channels, g.height, g.width])
}

/// A `[batch, channels, height, width]` tensor over channel-last `values`.
fn channel_last(values: Vec<f32>, [batch, channels, height, width]: [usize; 4]) -> FlexTensor {
    let strides = [height * width * channels, 1, width * channels, channels].map(|s| s as isize).to_vec();
    let shape = Shape::new([batch, channels, height, width]);
    FlexTensor::new(Bytes::from_elems(values), Layout::new(shape, strides, 0), DType::F32)
}

/// Runs `work(sample, chunk)` over consecutive `len`-element chunks of `values`, one sample after
/// another within a task of [`samples_per_task`] samples.
fn for_each_sample(values: &mut [f32], len: usize, work: impl Fn(usize, &mut [f32]) + Sync + Send) {
    let len = len.max(1);
    let per_task = samples_per_task(values.len() / len, len, PARALLEL_MIN_ELEMENTS);
    values.par_chunks_mut(per_task * len).enumerate().for_each(|(task, chunk)| {
        for (i, sample) in chunk.chunks_exact_mut(len).enumerate() {
            work(task * per_task + i, sample);
        }
    });
}
