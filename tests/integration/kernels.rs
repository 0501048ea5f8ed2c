//! The hand-written flex kernels against burn's own operations and libm.

use burn::tensor::{Device, Tensor, TensorData};
use nets::kernels::{tanh, tanh_f32};
use nets::model::StudentInputs;

/// A student network's inputs: a 48 x 64 image and the 18 proprioceptive features.
const STUDENT_48X64: StudentInputs = StudentInputs { height: 48, width: 64, proprio: 18, state: 52 };

/// Inputs across tanh's whole range: the tiny-argument branch, the curved part, saturation,
/// and both signs.
fn inputs() -> Vec<f32> {
    let mut xs: Vec<f32> = (-12_000..=12_000).map(|i| i as f32 * 1e-3).collect();
    xs.extend([0.0, -0.0, 1e-8, -3.9e-4, 4.1e-4, 7.9, 8.0, 20.0, -20.0, f32::MAX, f32::MIN]);
    xs
}

fn values(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 tensor")
}

/// Largest |got - want| / max(|want|, 2^-10) (relative where tanh is not tiny).
fn worst_error(got: &[f32], want: impl Iterator<Item = f32>) -> f32 {
    got.iter().zip(want).map(|(g, w)| (g - w).abs() / w.abs().max(1.0 / 1024.0)).fold(0.0, f32::max)
}

#[test]
fn tanh_matches_libm_to_a_few_ulp() {
    let xs = inputs();
    let got: Vec<f32> = xs.iter().map(|&x| tanh_f32(x)).collect();
    let error = worst_error(&got, xs.iter().map(|x| x.tanh()));
    assert!(error < 1e-6, "worst relative error {error}");
    assert!(tanh_f32(f32::NAN).is_nan());
}

#[test]
fn tanh_forward_and_backward_match_burns_own() {
    let xs = inputs();
    let n = xs.len();
    for device in [Device::flex(), Device::flex().autodiff()] {
        let x = Tensor::<1>::from_data(TensorData::new(xs.clone(), [n]), &device);
        let error = worst_error(&values(tanh(x)), xs.iter().map(|x| x.tanh()));
        assert!(error < 1e-6, "forward on {device:?}: worst relative error {error}");
    }
    // d/dx sum(w * tanh(x)) = w * (1 - tanh(x)^2), with weights so that the incoming gradient is
    // not all ones.
    let device = Device::flex().autodiff();
    let weights: Vec<f32> = (0..n).map(|i| 0.5 + (i % 7) as f32).collect();
    let x = Tensor::<1>::from_data(TensorData::new(xs.clone(), [n]), &device).require_grad();
    let w = Tensor::<1>::from_data(TensorData::new(weights.clone(), [n]), &device);
    let grads = (tanh(x.clone()) * w).sum().backward();
    let got = values(x.grad(&grads).expect("x is tracked"));
    let want = xs.iter().zip(&weights).map(|(x, w)| w * (1.0 - x.tanh() * x.tanh()));
    let error = got.iter().zip(want).map(|(g, w)| (g - w).abs()).fold(0.0, f32::max);
    assert!(error < 1e-5, "backward: worst absolute error {error}");
}

#[test]
fn tanh_of_a_transposed_view_is_element_wise() {
    let device = Device::flex();
    let data: Vec<f32> = (0..12).map(|i| i as f32 * 0.3 - 1.5).collect();
    let x = Tensor::<2>::from_data(TensorData::new(data, [3, 4]), &device).transpose();
    let want: Vec<f32> = x.clone().into_data().try_to_vec::<f32>().expect("f32").iter().map(|v| v.tanh()).collect();
    let got = tanh(x).into_data().try_to_vec::<f32>().expect("f32");
    let error = worst_error(&got, want.into_iter());
    assert!(error < 1e-6, "worst relative error {error}");
}

/// Deterministic values in [-1, 1).
fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    (0..n as u64)
        .map(|i| ((i.wrapping_mul(2_654_435_761).wrapping_add(seed * 97) % 2000) as f32 / 1000.0) - 1.0)
        .collect()
}

/// The convolution kernel and burn's own `conv2d` and `relu` on the same inputs: the output, and the
/// gradients of input, weight and bias of `sum(out * upstream)`.
fn check_conv(batch: usize, channels: usize, image: [usize; 2], out: usize, kernel: usize, stride: usize) {
    use burn::tensor::module::conv2d;
    use burn::tensor::ops::ConvOptions;
    use nets::kernels::conv2d_relu;

    let device = Device::flex().autodiff();
    let [h, w] = image;
    let x = pseudo_random(batch * channels * h * w, 1);
    let weight = pseudo_random(out * channels * kernel * kernel, 2);
    let bias = pseudo_random(out, 3);
    let leaves = || {
        (
            Tensor::<4>::from_data(TensorData::new(x.clone(), [batch, channels, h, w]), &device).require_grad(),
            Tensor::<4>::from_data(TensorData::new(weight.clone(), [out, channels, kernel, kernel]), &device)
                .require_grad(),
            Tensor::<1>::from_data(TensorData::new(bias.clone(), [out]), &device).require_grad(),
        )
    };
    let (x1, w1, b1) = leaves();
    let (x2, w2, b2) = leaves();
    let ours = conv2d_relu(x1.clone(), w1.clone(), b1.clone(), stride);
    let theirs = burn::tensor::activation::relu(conv2d(
        x2.clone(),
        w2.clone(),
        Some(b2.clone()),
        ConvOptions::new([stride; 2], [0, 0], [1, 1], 1),
    ));
    let what = format!("{batch}x{channels}x{h}x{w} * {out}x{kernel}x{kernel} stride {stride}");
    assert_eq!(ours.dims(), theirs.dims(), "{what}: output shape");
    let close = |a: Tensor<4>, b: Tensor<4>, part: &str| {
        let (a, b) = (a.into_data().try_to_vec::<f32>().expect("f32"), b.into_data().try_to_vec::<f32>().expect("f32"));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-3, "{what}: {part} differs by up to {worst}");
    };
    close(ours.clone(), theirs.clone(), "output");
    // An element-wise product after the convolution, so that the upstream gradient is not all
    // ones and arrives through an operation on the channel-last output.
    let upstream =
        Tensor::<4>::from_data(TensorData::new(pseudo_random(ours.shape().num_elements(), 4), ours.dims()), &device);
    let ours_grads = (ours * upstream.clone()).sum().backward();
    let theirs_grads = (theirs * upstream).sum().backward();
    close(x1.grad(&ours_grads).expect("x"), x2.grad(&theirs_grads).expect("x"), "input gradient");
    close(w1.grad(&ours_grads).expect("w"), w2.grad(&theirs_grads).expect("w"), "weight gradient");
    let bias_grads = [b1.grad(&ours_grads).expect("b"), b2.grad(&theirs_grads).expect("b")];
    let [a, b] = bias_grads.map(|t| t.into_data().try_to_vec::<f32>().expect("f32"));
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-3, "{what}: bias gradient differs by up to {worst}");
}

#[test]
fn convolution_matches_burns_own_forward_and_backward() {
    check_conv(3, 1, [20, 20], 4, 8, 4);
    check_conv(2, 3, [9, 7], 5, 4, 2);
    check_conv(2, 4, [5, 5], 3, 3, 1);
    check_conv(1, 2, [4, 4], 2, 4, 3);
}

#[test]
fn convolution_split_into_tasks_and_blocks_matches_burns_own() {
    // 40 samples of 64 KiB of patches each: two tasks of 20 samples on two threads, each in
    // blocks of 8, 8 and 4 samples (the kernels' blocks hold 512 KiB of patches).
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a pool");
    pool.install(|| check_conv(40, 4, [34, 34], 32, 4, 2));
}

#[test]
fn stacked_convolutions_read_the_channel_last_output() {
    use nets::kernels::conv2d_relu;
    let device = Device::flex();
    let x = Tensor::<4>::from_data(TensorData::new(pseudo_random(2 * 20 * 20, 5), [2, 1, 20, 20]), &device);
    let w1 = Tensor::<4>::from_data(TensorData::new(pseudo_random(6 * 16, 6), [6, 1, 4, 4]), &device);
    let w2 = Tensor::<4>::from_data(TensorData::new(pseudo_random(3 * 6 * 9, 7), [3, 6, 3, 3]), &device);
    let (b1, b2) = (Tensor::<1>::zeros([6], &device), Tensor::<1>::ones([3], &device));
    let ours = conv2d_relu(conv2d_relu(x.clone(), w1.clone(), b1.clone(), 2), w2.clone(), b2.clone(), 1);
    let options = |s| burn::tensor::ops::ConvOptions::new([s, s], [0, 0], [1, 1], 1);
    let relu = burn::tensor::activation::relu;
    let first = relu(burn::tensor::module::conv2d(x, w1, Some(b1), options(2)));
    let theirs = relu(burn::tensor::module::conv2d(first, w2, Some(b2), options(1)));
    let (a, b) =
        (ours.into_data().try_to_vec::<f32>().expect("f32"), theirs.into_data().try_to_vec::<f32>().expect("f32"));
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-3, "stacked convolutions differ by up to {worst}");
}

#[test]
fn linear_matches_burns_own_forward_and_backward() {
    use nets::kernels::linear;
    let device = Device::flex().autodiff();
    let (batch, inputs, outputs) = (37, 19, 11);
    let leaves = || {
        (
            Tensor::<2>::from_data(TensorData::new(pseudo_random(batch * inputs, 8), [batch, inputs]), &device)
                .require_grad(),
            Tensor::<2>::from_data(TensorData::new(pseudo_random(inputs * outputs, 9), [inputs, outputs]), &device)
                .require_grad(),
            Tensor::<1>::from_data(TensorData::new(pseudo_random(outputs, 10), [outputs]), &device).require_grad(),
        )
    };
    let (x1, w1, b1) = leaves();
    let (x2, w2, b2) = leaves();
    let ours = linear(x1.clone(), w1.clone(), b1.clone());
    let theirs = x2.clone().matmul(w2.clone()) + b2.clone().unsqueeze_dim::<2>(0);
    let upstream =
        Tensor::<2>::from_data(TensorData::new(pseudo_random(batch * outputs, 11), [batch, outputs]), &device);
    let flat = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().expect("f32");
    let worst = |a: Vec<f32>, b: Vec<f32>| a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(worst(flat(ours.clone()), flat(theirs.clone())) < 1e-4, "output");
    let ours_grads = (ours * upstream.clone()).sum().backward();
    let theirs_grads = (theirs * upstream).sum().backward();
    let grad2 = |t: &Tensor<2>, g| flat(t.grad(g).expect("tracked"));
    assert!(worst(grad2(&x1, &ours_grads), grad2(&x2, &theirs_grads)) < 1e-4, "input gradient");
    assert!(worst(grad2(&w1, &ours_grads), grad2(&w2, &theirs_grads)) < 1e-4, "weight gradient");
    let bias = |t: &Tensor<1>, g| t.grad(g).expect("tracked").into_data().try_to_vec::<f32>().expect("f32");
    assert!(worst(bias(&b1, &ours_grads), bias(&b2, &theirs_grads)) < 1e-4, "bias gradient");
}

#[test]
fn student_inference_split_over_two_threads_matches_one_pass() {
    use nets::model::CnnConfig;
    let device = Device::flex();
    let net =
        CnnConfig::default().init(STUDENT_48X64, &[0.1, 0.0, 0.0, 0.0], &device.clone().autodiff()).expect("fits");
    let net = burn::module::Module::valid(&net);
    let batch = 5;
    let depth =
        Tensor::<4>::from_data(TensorData::new(pseudo_random(batch * 48 * 64, 12), [batch, 1, 48, 64]), &device);
    let proprio = Tensor::<2>::from_data(TensorData::new(pseudo_random(batch * 18, 13), [batch, 18]), &device);
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a pool");
        let out = pool.install(|| net.forward(depth.clone(), proprio.clone(), None));
        let mut values = out.mean.into_data().try_to_vec::<f32>().expect("f32");
        values.extend(out.value.into_data().try_to_vec::<f32>().expect("f32"));
        values
    };
    let (one, two) = (on(1), on(2));
    assert_eq!(one.len(), batch * 5);
    let worst = one.iter().zip(&two).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-5, "two threads (half a batch each) differ from one pass by up to {worst}");
}

/// The outputs of both networks, flattened: the means, then the values.
#[cfg(feature = "ndarray")]
fn policy_values(out: nets::model::PolicyOutput) -> Vec<f32> {
    let mut values = out.mean.into_data().try_to_vec::<f32>().expect("f32");
    values.extend(out.value.into_data().try_to_vec::<f32>().expect("f32"));
    values
}

#[cfg(feature = "ndarray")]
#[test]
fn networks_on_ndarray_use_burns_own_operations_and_match_flex() {
    use burn::module::Module;
    use nets::model::{Activation, CnnConfig, MlpConfig};
    // The benchmark's second backend: the kernels are flex's, so there the networks take burn's
    // own operations instead, and must compute the same.
    #[allow(deprecated)]
    let ndarray = Device::ndarray();
    let flex = Device::flex();
    let batch = 3;
    let student = CnnConfig::default().init(STUDENT_48X64, &[0.1, 0.0, 0.0, 0.0], &flex).expect("fits");
    let depth = pseudo_random(batch * 48 * 64, 14);
    let proprio = pseudo_random(batch * 18, 15);
    let run_student = |device: &Device| {
        let depth = Tensor::<4>::from_data(TensorData::new(depth.clone(), [batch, 1, 48, 64]), device);
        let proprio = Tensor::<2>::from_data(TensorData::new(proprio.clone(), [batch, 18]), device);
        policy_values(student.clone().to_device(device).forward(depth, proprio, None))
    };
    let teacher =
        MlpConfig { hidden: vec![32, 32], activation: Activation::Tanh, initial_log_std: 0.0, critic_hidden: None }
            .init(10, &[0.0; 4], &flex)
            .expect("fits");
    let obs = pseudo_random(batch * 10, 16);
    let run_teacher = |device: &Device| {
        let obs = Tensor::<2>::from_data(TensorData::new(obs.clone(), [batch, 10]), device);
        policy_values(teacher.clone().to_device(device).forward(obs))
    };
    for (what, on_flex, on_ndarray) in
        [("student", run_student(&flex), run_student(&ndarray)), ("teacher", run_teacher(&flex), run_teacher(&ndarray))]
    {
        assert_eq!(on_flex.len(), batch * 5, "{what}");
        let worst = on_flex.iter().zip(&on_ndarray).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-4, "{what} on ndarray differs from flex by up to {worst}");
    }
}
