//! The hand-written flex kernels against burn's own operations and libm.

use burn::tensor::{Device, Tensor, TensorData};
use shared::kernels::{tanh, tanh_f32};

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
