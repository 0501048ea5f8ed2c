//! The student's convolutions (valid padding, square kernel and stride, one group, no dilation,
//! a ReLU after each) as batched matrix products over blocks of samples.
//!
//! Flex convolves sample by sample, with matrices as narrow as the output image (16 columns for
//! the last layer), and derives the weight gradient from a generic convolution; the student's
//! training step ran at 0.4x PyTorch's. Here the batch is split into one task per thread, each
//! task into blocks of a few samples, and a block's patches (`im2col`, one row per output pixel,
//! [`Geometry::cols`] columns) are built in a scratch buffer that stays in the core's cache:
//! - forward: `out[rows, out_channels] = relu(patches * weight^T + bias)`;
//! - weight gradient: the sum over blocks of `grad^T * patches`, with `grad` masked where the
//!   ReLU was off and the patches built again; bias gradient: the column sums of `grad`;
//! - input gradient (only for a tracked input): `grad * weight`, scattered back to the image.
//!
//! Building the patches twice is cheaper than keeping them: the whole batch's patch matrix is
//! 9-19 MB a layer, zeroing it alone was a fifth of the reference CNN's training step, and the
//! products read it back from memory rather than cache. Blocks of [`BLOCK_BYTES`] made that step
//! 1.3-1.5x faster on one thread and 1.7x on two (alternating runs of both versions; 128 KiB
//! blocks were 15% slower, 1 MiB ones the same).
//!
//! A patch lists its window row by row, each row column by column with all channels of a pixel
//! together, so that on channel-last memory a window row is one contiguous run. The output rows
//! are pixels, so its memory is channel-last, and so is the input gradient; both are returned as
//! the usual `[batch, channels, height, width]` tensors with strides that say so, which
//! element-wise operations keep and the next convolution reads with whole-run copies. (Making
//! the output channel-first instead measured 7% slower on the student's training step.)

use std::mem::MaybeUninit;
use std::ops::Range;

use rayon::prelude::*;

use super::matmul::{PARALLEL_MIN_PRODUCT, matmul, samples_per_task};
use super::tensor;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::{FlexTensor, Layout};
use burn::backend::ops::ConvOptions;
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

/// burn's own convolution and ReLU, for what the kernels here do not cover.
fn fallback<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    bias: FloatTensor<B>,
    stride: usize,
) -> FloatTensor<B> {
    B::relu(B::conv2d(x, weight, Some(bias), ConvOptions::new([stride, stride], [0, 0], [1, 1], 1)))
}

impl FastConv for Flex {
    fn conv2d_relu(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, stride: usize) -> FlexTensor {
        match Geometry::of(&x, &weight, &bias, stride) {
            Some(geometry) => forward(&x, &weight, &bias, geometry),
            None => fallback::<Flex>(x, weight, bias, stride),
        }
    }
}

/// What the backward step keeps: the input, the weight and the output of the forward pass.
#[derive(Debug, Clone)]
struct ConvState {
    x: FlexTensor,
    weight: FlexTensor,
    output: FlexTensor,
    geometry: Geometry,
}

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    type State = ConvState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let ConvState { x, weight, output, geometry } = ops.state;
        let [x_node, weight_node, bias_node] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (weight_grad, bias_grad, input_grad) = backward(&grad, &output, &x, &weight, geometry, x_node.is_some());
        if let Some(node) = weight_node {
            grads.register::<Flex>(node.id, weight_grad);
        }
        if let Some(node) = bias_node {
            grads.register::<Flex>(node.id, bias_grad);
        }
        if let (Some(node), Some(input_grad)) = (x_node, input_grad) {
            grads.register::<Flex>(node.id, input_grad);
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
            return fallback::<Self>(x, weight, bias, stride);
        };
        let (x, x_node) = x.into_parts();
        let (weight, weight_node) = weight.into_parts();
        let (bias, bias_node) = bias.into_parts();
        let output = forward(&x, &weight, &bias, geometry);
        match ConvBackward.prepare::<C>([x_node, weight_node, bias_node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(ConvState { x, weight, output: output.clone(), geometry }, output),
            OpsKind::UnTracked(prep) => prep.finish(output),
        }
    }
}

/// `relu(x * weight + bias)`, with or without autodiff: [`FastConv::conv2d_relu`] on flex, burn's
/// own operations elsewhere.
pub fn conv2d_relu(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, stride: usize) -> Tensor<4> {
    if !super::on_flex(&x.device()) {
        let options = ConvOptions::new([stride, stride], [0, 0], [1, 1], 1);
        return burn::tensor::activation::relu(burn::tensor::module::conv2d(x, weight, Some(bias), options));
    }
    Tensor::from_dispatch(<Dispatch as FastConv>::conv2d_relu(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
    ))
}

/// Bytes of patches a block of samples holds at most (at least one sample): with the block's
/// output rows and gradients, well inside the development machine's 2 MB of L2 cache a core.
const BLOCK_BYTES: usize = 512 << 10;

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
    /// non-square or empty kernel, a kernel larger than the image, no channels, shapes that do
    /// not match).
    fn of(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor, stride: usize) -> Option<Geometry> {
        let f32s = [x, weight, bias].iter().all(|t| t.dtype() == DType::F32);
        let (xs, ws, bs) = (x.layout().shape(), weight.layout().shape(), bias.layout().shape());
        if !f32s || xs.num_dims() != 4 || ws.num_dims() != 4 || bs.num_dims() != 1 || stride == 0 {
            return None;
        }
        let (kernel, out_channels) = (ws[2], ws[0]);
        let fits = ws[3] == kernel && ws[1] == xs[1] && bs[0] == out_channels && kernel <= xs[2] && kernel <= xs[3];
        // Empty channels would make the blocks' chunks empty too: left to burn.
        let fits = fits && kernel > 0 && out_channels > 0 && xs[1] > 0;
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

    /// Output pixels of one sample: rows of its patch matrix.
    fn pixels(&self) -> usize {
        self.out_height * self.out_width
    }

    /// Columns of the patch matrix: inputs of one output pixel, ordered (row, column, channel).
    fn cols(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }

    /// Values of one input image.
    fn image(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Samples of one parallel task: one task per thread when the product is large enough.
    fn samples_per_task(&self) -> usize {
        samples_per_task(self.batch, self.pixels() * self.cols() * self.out_channels, PARALLEL_MIN_PRODUCT)
    }

    /// Samples of one block, whose patches fit [`BLOCK_BYTES`] (all of a smaller batch).
    fn samples_per_block(&self) -> usize {
        (BLOCK_BYTES / (self.pixels() * self.cols() * size_of::<f32>()).max(1)).clamp(1, self.batch.max(1))
    }

    /// The blocks of parallel task `task`, in order, as ranges of samples.
    ///
    /// Every buffer the kernels return starts uninitialised and is written block by block while
    /// the block is in cache, rather than zeroed in a pass of its own (such passes over the
    /// batch's buffers were a sixth of the student's training step).
    fn blocks(&self, task: usize) -> impl Iterator<Item = Range<usize>> + use<> {
        let (per_task, per_block, batch) = (self.samples_per_task(), self.samples_per_block(), self.batch);
        let samples = task * per_task..((task + 1) * per_task).min(batch);
        samples.clone().step_by(per_block).map(move |start| start..(start + per_block).min(samples.end))
    }
}

/// The patch matrix of `samples`, `samples.len() * pixels` rows of `cols`, row-major, into `out`,
/// read through `x`'s strides.
fn write_patches(x: &FlexTensor, g: Geometry, samples: Range<usize>, out: &mut [f32]) {
    let data: &[f32] = x.storage();
    let strides = x.layout().strides();
    let (s_b, s_c, s_h, s_w) = (strides[0], strides[1], strides[2], strides[3]);
    let offset = x.layout().start_offset() as isize;
    let run = g.kernel * g.channels;
    // A window row is one contiguous run of memory when the pixels' channels are adjacent and
    // the pixels follow each other (channel-last, or a single channel in any layout).
    let contiguous_runs = (g.channels == 1 || s_c == 1) && s_w == g.channels as isize;
    for (b, sample) in samples.zip(out.chunks_exact_mut(g.pixels() * g.cols())) {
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
    }
}

/// The weight `[out, channels, k, k]` as the `out x cols` matrix of the patch order.
fn weight_matrix(weight: &FlexTensor, g: Geometry) -> Vec<f32> {
    let weight = weight.to_contiguous();
    let values = super::values(&weight);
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
fn forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor, g: Geometry) -> FlexTensor {
    let w = weight_matrix(weight, g);
    let bias = bias.to_contiguous();
    let bias = super::values(&bias);
    let (n, cols, per_sample) = (g.out_channels, g.cols(), g.pixels() * g.out_channels);
    let mut out = Vec::with_capacity(g.batch * per_sample);
    let tasks = out.spare_capacity_mut().par_chunks_mut(g.samples_per_task() * per_sample);
    tasks.enumerate().for_each(|(task, out)| {
        let mut scratch = vec![0.0f32; g.samples_per_block() * g.pixels() * cols];
        for block in g.blocks(task) {
            let local = block.start - task * g.samples_per_task()..block.end - task * g.samples_per_task();
            let out = &mut out[local.start * per_sample..local.end * per_sample];
            // The product adds to the bias, written row by row while the block is in cache.
            out.chunks_exact_mut(n).for_each(|row| _ = row.write_copy_of_slice(bias));
            // SAFETY: every row of the block was written just above.
            let out = unsafe { out.assume_init_mut() };
            let patches = &mut scratch[..block.len() * g.pixels() * cols];
            write_patches(x, g, block, patches);
            // out[rows, n] += patches[rows, cols] * w^T[cols, n]; w is [n, cols] row-major.
            matmul(out, out.len() / n, n, cols, true, (patches, cols, 1), (&w, 1, cols));
            // Written so that NaN stays NaN, as burn's ReLU keeps it.
            out.iter_mut().filter(|v| **v < 0.0).for_each(|v| *v = 0.0);
        }
    });
    // SAFETY: the tasks' chunks cover the capacity, their blocks cover the chunks, and every row
    // of every block was written above.
    unsafe { out.set_len(g.batch * per_sample) };
    channel_last(out, [g.batch, n, g.out_height, g.out_width])
}

/// The gradients of the weight, the bias and, when `input` is set, of `x`, given the gradient
/// `grad` at the output `output`.
fn backward(
    grad: &FlexTensor,
    output: &FlexTensor,
    x: &FlexTensor,
    weight: &FlexTensor,
    g: Geometry,
    input: bool,
) -> (FlexTensor, FlexTensor, Option<FlexTensor>) {
    let w = weight_matrix(weight, g);
    let (n, cols, pixels, image) = (g.out_channels, g.cols(), g.pixels(), g.image());
    let per_task = g.samples_per_task();
    let mut input_grad = Vec::with_capacity(if input { g.batch * image } else { 0 });
    let input_chunks: Vec<Option<&mut [MaybeUninit<f32>]>> = if input {
        input_grad.spare_capacity_mut().chunks_mut(per_task * image).map(Some).collect()
    } else {
        (0..g.batch.div_ceil(per_task)).map(|_| None).collect()
    };
    let partials: Vec<(Vec<f32>, Vec<f32>)> = input_chunks
        .into_par_iter()
        .enumerate()
        .map(|(task, mut input_chunk)| {
            let (mut weight_sums, mut bias_sums) = (vec![0.0f32; n * cols], vec![0.0f32; n]);
            let mut out_grad = vec![0.0f32; g.samples_per_block() * pixels * n];
            let mut scratch = vec![0.0f32; g.samples_per_block() * pixels * cols];
            for block in g.blocks(task) {
                let rows = block.len() * pixels;
                let out_grad = &mut out_grad[..rows * n];
                masked_output_grad(grad, output, g, block.clone(), out_grad);
                let patches = &mut scratch[..rows * cols];
                write_patches(x, g, block.clone(), patches);
                // weight_sums[n, cols] += out_grad^T[n, rows] * patches[rows, cols].
                matmul(&mut weight_sums, n, cols, rows, true, (out_grad, 1, n), (patches, cols, 1));
                for row in out_grad.chunks_exact(n) {
                    bias_sums.iter_mut().zip(row).for_each(|(s, v)| *s += v);
                }
                if let Some(input_chunk) = input_chunk.as_deref_mut() {
                    let local = block.start - task * per_task..block.end - task * per_task;
                    let dx = &mut input_chunk[local.start * image..local.end * image];
                    dx.fill(MaybeUninit::new(0.0));
                    // SAFETY: zeroed just above.
                    let dx = unsafe { dx.assume_init_mut() };
                    // The patches are done with: their buffer takes their gradient,
                    // patch_grad[rows, cols] = out_grad[rows, n] * w[n, cols].
                    let patch_grad = patches;
                    matmul(patch_grad, rows, cols, n, false, (out_grad, n, 1), (&w, cols, 1));
                    scatter_patches(patch_grad, g, dx);
                }
            }
            (weight_sums, bias_sums)
        })
        .collect();
    if input {
        // SAFETY: the tasks' chunks cover the capacity, their blocks cover the chunks, and every
        // block was zeroed above.
        unsafe { input_grad.set_len(g.batch * image) };
    }
    let (mut weight_sums, mut bias_sums) = (vec![0.0f32; n * cols], vec![0.0f32; n]);
    for (weights, biases) in &partials {
        weight_sums.iter_mut().zip(weights).for_each(|(s, p)| *s += p);
        bias_sums.iter_mut().zip(biases).for_each(|(s, p)| *s += p);
    }
    // Back from the patch order to the weight's.
    let mut weight_grad = vec![0.0f32; n * cols];
    for_each_weight_entry(g, |patch_index, weight_index| weight_grad[weight_index] = weight_sums[patch_index]);
    (
        tensor(weight_grad, [n, g.channels, g.kernel, g.kernel]),
        tensor(bias_sums, [n]),
        input.then(|| channel_last(input_grad, [g.batch, g.channels, g.height, g.width])),
    )
}

/// The gradient at the output pixels of `samples`, `rows x out_channels` row-major, into `out`:
/// `grad` where the ReLU's `output` (channel-last, from [`forward`]) is positive, else 0.
fn masked_output_grad(grad: &FlexTensor, output: &FlexTensor, g: Geometry, samples: Range<usize>, out: &mut [f32]) {
    let n = g.out_channels;
    let per_sample = g.pixels() * n;
    let on = &output.storage::<f32>()[samples.start * per_sample..samples.end * per_sample];
    let layout = grad.layout();
    let data: &[f32] = grad.storage();
    let strides = layout.strides();
    let channel_last = [per_sample as isize, 1, (g.out_width * n) as isize, n as isize];
    if strides == channel_last && data.len() >= layout.start_offset() + g.batch * per_sample {
        // The layout of the next convolution's input gradient: the same order as ours.
        let start = layout.start_offset() + samples.start * per_sample;
        let values = out.iter_mut().zip(&data[start..start + samples.len() * per_sample]).zip(on);
        values.for_each(|((out, d), y)| *out = if *y > 0.0 { *d } else { 0.0 });
        return;
    }
    let offset = layout.start_offset() as isize;
    for ((b, sample), on) in samples.zip(out.chunks_exact_mut(per_sample)).zip(on.chunks_exact(per_sample)) {
        for (p, (row, on)) in sample.chunks_exact_mut(n).zip(on.chunks_exact(n)).enumerate() {
            let (oh, ow) = (p / g.out_width, p % g.out_width);
            let base = offset + b as isize * strides[0] + oh as isize * strides[2] + ow as isize * strides[3];
            for (c, (value, y)) in row.iter_mut().zip(on).enumerate() {
                *value = if *y > 0.0 { data[(base + c as isize * strides[1]) as usize] } else { 0.0 };
            }
        }
    }
}

/// Adds the rows of `patch_grad` back over the windows they came from, into the zeroed
/// channel-last images `dx`.
fn scatter_patches(patch_grad: &[f32], g: Geometry, dx: &mut [f32]) {
    let run = g.kernel * g.channels;
    let samples = patch_grad.chunks_exact(g.pixels() * g.cols()).zip(dx.chunks_exact_mut(g.image()));
    for (sample, dx) in samples {
        for (p, row) in sample.chunks_exact(g.cols()).enumerate() {
            let (oh, ow) = (p / g.out_width, p % g.out_width);
            for (kh, window_row) in row.chunks_exact(run).enumerate() {
                let start = ((oh * g.stride + kh) * g.width + ow * g.stride) * g.channels;
                dx[start..start + run].iter_mut().zip(window_row).for_each(|(d, v)| *d += v);
            }
        }
    }
}

/// A `[batch, channels, height, width]` tensor over channel-last `values`.
fn channel_last(values: Vec<f32>, [batch, channels, height, width]: [usize; 4]) -> FlexTensor {
    let strides = [height * width * channels, 1, width * channels, channels].map(|s| s as isize).to_vec();
    let shape = Shape::new([batch, channels, height, width]);
    FlexTensor::new(Bytes::from_elems(values), Layout::new(shape, strides, 0), DType::F32)
}
