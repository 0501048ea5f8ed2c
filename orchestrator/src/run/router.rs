//! The run's zenoh router, as the learner machine opens it and as other hosts reach it: its
//! endpoint and its security file, read and checked once, before anything is started.

use std::path::Path;

use link::net::{Endpoint, Router};
use link::security::Security;

/// The run's router at `endpoint`, reached as the security file at `security` says: the file is
/// read and checked here, once, before anything is started.
pub fn router(endpoint: &Endpoint, security: Option<&Path>) -> anyhow::Result<Router> {
    let security = security.map(Security::load).transpose()?;
    Ok(Router::connecting(endpoint.clone(), security)?)
}

/// The run's router to open on this machine at `endpoint`, secured as the file at `security` says.
pub fn listening_router(endpoint: &Endpoint, security: Option<&Path>) -> anyhow::Result<Router> {
    let security = security.map(Security::load).transpose()?;
    Ok(Router::listening(endpoint.clone(), security)?)
}
