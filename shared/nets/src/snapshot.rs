//! Policies as plain data: what the learner broadcasts and actors take up. The bytes of a
//! snapshot on the wire are `link`'s business; this module only turns a network and its
//! statistics into a [`PolicySnapshot`] and back.

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Tensor};
use serde::{Deserialize, Serialize};

use crate::normalize::RunningMeanStd;

/// A policy's weights and the statistics the actors normalise observations and scale rewards with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicySnapshot {
    /// The policy network as a burn `ModuleRecord` in burnpack bytes (encoded as one byte
    /// string, not byte by byte).
    #[serde(with = "serde_bytes")]
    pub model: Vec<u8>,
    /// Mean of each normalised feature.
    pub obs_mean: Vec<f64>,
    /// Variance of each normalised feature.
    pub obs_var: Vec<f64>,
    /// Samples behind the statistics.
    pub obs_count: f64,
    /// Statistics of the discounted return, which rewards are divided by.
    pub return_rms: RunningMeanStd,
}

/// Why a snapshot could not be made or applied.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// The weights could not be serialised.
    #[error("cannot serialise the policy: {0}")]
    Encode(String),
    /// The weights do not decode, or do not fit the network.
    #[error("weights do not fit the network: {0}")]
    Mismatch(String),
    /// A weight or statistic is NaN or infinite.
    #[error("the policy holds a NaN or an infinity")]
    NonFinite,
}

/// Whether every parameter of `model` and every statistic is a finite number. A policy that fails
/// this is never published, taken up, saved or evaluated.
pub fn is_finite<M: Module>(model: &M, obs_rms: &RunningMeanStd, return_rms: &RunningMeanStd) -> bool {
    struct Finite(bool);
    impl ModuleVisitor for Finite {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.0 {
                self.0 = param.val().is_finite().all().into_scalar::<bool>();
            }
        }
    }
    let mut finite = Finite(true);
    model.visit(&mut finite);
    finite.0 && obs_rms.is_finite() && return_rms.is_finite()
}

/// The snapshot of a policy (taken without autodiff) and its statistics.
pub fn snapshot<M: Module>(
    model: &M,
    obs_rms: &RunningMeanStd,
    return_rms: &RunningMeanStd,
) -> Result<PolicySnapshot, SnapshotError> {
    if !is_finite(model, obs_rms, return_rms) {
        return Err(SnapshotError::NonFinite);
    }
    let bytes = model.clone().into_record().into_bytes().map_err(|e| SnapshotError::Encode(e.to_string()))?;
    Ok(PolicySnapshot {
        model: bytes.to_vec(),
        obs_mean: obs_rms.mean.clone(),
        obs_var: obs_rms.var.clone(),
        obs_count: obs_rms.count,
        return_rms: return_rms.clone(),
    })
}

/// A policy taken up from a snapshot: the network and its statistics.
pub struct Applied<M> {
    /// The network.
    pub model: M,
    /// Observation statistics.
    pub obs_rms: RunningMeanStd,
    /// Return statistics.
    pub return_rms: RunningMeanStd,
}

/// Loads a snapshot into `model` (which gives the architecture) and returns it with the
/// statistics, which must cover `features` observation features and one return; a snapshot with
/// a NaN or an infinity is refused.
pub fn apply<M: Module>(model: M, snapshot: &PolicySnapshot, features: usize) -> Result<Applied<M>, SnapshotError> {
    let (means, vars) = (snapshot.obs_mean.len(), snapshot.obs_var.len());
    if snapshot.return_rms.features() != 1 || snapshot.return_rms.var.len() != 1 {
        return Err(SnapshotError::Mismatch("return statistics of other than one feature".into()));
    }
    if means != features || vars != features {
        return Err(SnapshotError::Mismatch(format!(
            "statistics of {means} means and {vars} variances for {features} features"
        )));
    }
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(snapshot.model.clone()))
        .map_err(|e| SnapshotError::Mismatch(e.to_string()))?;
    let model = model.try_load_record(record).map_err(|e| SnapshotError::Mismatch(e.to_string()))?;
    let rms =
        RunningMeanStd { mean: snapshot.obs_mean.clone(), var: snapshot.obs_var.clone(), count: snapshot.obs_count };
    if !is_finite(&model, &rms, &snapshot.return_rms) {
        return Err(SnapshotError::NonFinite);
    }
    Ok(Applied { model, obs_rms: rms, return_rms: snapshot.return_rms.clone() })
}
