//! Export of a policy's weights as safetensors, for PyTorch users.
//!
//! Tensor names are burn's module paths (`trunk.0.weight`, `policy_head.bias`, `log_std`, ...).
//! Two-dimensional weights are transposed to PyTorch's `nn.Linear` layout `[out, in]` (burn stores
//! `[in, out]`); convolution weights already share PyTorch's `[out, in, kh, kw]`. The observation
//! normaliser travels as `obs_mean` and `obs_var`, so `(x - obs_mean) / sqrt(obs_var + 1e-8)`,
//! clipped to ±10, reproduces the policy's input. Further tensors (a probe of inputs and outputs
//! to check another runtime against) may travel beside them.

use std::collections::HashMap;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;
use safetensors::Dtype;
use safetensors::tensor::TensorView;

use nets::normalize::RunningMeanStd;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
#[error("cannot encode safetensors: {0}")]
pub struct ExportError(String);

/// A tensor to write: its name, shape and row-major values.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// The tensor's name in the file.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub data: Vec<f32>,
}

struct Collect {
    path: Vec<String>,
    tensors: Vec<NamedTensor>,
}

impl ModuleVisitor for Collect {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let mut tensor = param.val();
        if D == 2 {
            tensor = tensor.transpose();
        }
        let shape = tensor.dims().to_vec();
        let data = tensor.into_data().try_into_vec::<f32>().unwrap_or_default();
        self.tensors.push(NamedTensor { name: self.path.join("."), shape, data });
    }
}

/// The model's parameters, the observation statistics and `extra`, as safetensors bytes, with
/// `metadata`.
pub fn to_safetensors(
    model: &impl Module,
    obs_rms: &RunningMeanStd,
    extra: Vec<NamedTensor>,
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, ExportError> {
    let mut collect = Collect { path: Vec::new(), tensors: Vec::new() };
    model.visit(&mut collect);
    let statistic = |name: &str, v: &[f64]| NamedTensor {
        name: name.into(),
        shape: vec![obs_rms.features()],
        data: v.iter().map(|&x| x as f32).collect(),
    };
    collect.tensors.push(statistic("obs_mean", &obs_rms.mean));
    collect.tensors.push(statistic("obs_var", &obs_rms.var));
    collect.tensors.extend(extra);
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = collect
        .tensors
        .into_iter()
        .map(|t| (t.name, t.shape, t.data.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views = bytes
        .iter()
        .map(|(name, shape, data)| {
            TensorView::new(Dtype::F32, shape.clone(), data)
                .map(|v| (name.clone(), v))
                .map_err(|e| ExportError(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, Some(metadata)).map_err(|e| ExportError(e.to_string()))
}
