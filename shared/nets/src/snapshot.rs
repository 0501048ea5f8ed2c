//! Policies as plain data: what the learner broadcasts and actors take up. The bytes of a
//! snapshot on the wire are `link`'s business; this module only turns a network and its
//! statistics into a [`PolicySnapshot`] and back.

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};

use crate::normalize::RunningMeanStd;

/// A policy's weights and the observation statistics the actors normalise with.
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
}

/// The snapshot of a policy (taken without autodiff) and its observation statistics.
pub fn snapshot<M: Module>(model: &M, obs_rms: &RunningMeanStd) -> Result<PolicySnapshot, SnapshotError> {
    let bytes = model.clone().into_record().into_bytes().map_err(|e| SnapshotError::Encode(e.to_string()))?;
    Ok(PolicySnapshot {
        model: bytes.to_vec(),
        obs_mean: obs_rms.mean.clone(),
        obs_var: obs_rms.var.clone(),
        obs_count: obs_rms.count,
    })
}

/// Loads a snapshot into `model` (which gives the architecture) and returns it with the
/// statistics, which must cover `features` features.
pub fn apply<M: Module>(
    model: M,
    snapshot: &PolicySnapshot,
    features: usize,
) -> Result<(M, RunningMeanStd), SnapshotError> {
    let (means, vars) = (snapshot.obs_mean.len(), snapshot.obs_var.len());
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
    Ok((model, rms))
}
