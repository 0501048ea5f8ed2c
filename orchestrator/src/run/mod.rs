//! Running a run: `quadtrack train` ([`train`]), the multi-process run it launches and
//! supervises ([`launch`]), the actor and learner process shells ([`process`]), the serial runner
//! ([`serial`]), hosts that join from other machines ([`remote`]) and the router they meet at
//! ([`router`]), child processes ([`spawn`]) and the removal of what dead runs left ([`clean`]).

pub mod bookkeeping;
pub mod clean;
pub mod footprint;
pub mod launch;
pub mod process;
pub mod remote;
pub mod router;
pub mod serial;
pub mod spawn;
pub mod train;
