//! `quadtrack clean`: removes the shared memory and iceoryx2 files that killed runs left behind;
//! runs with a live process are left alone.

use link::ipc::Scope;

/// Arguments of `quadtrack clean`.
#[derive(Debug, clap::Args)]
pub struct CleanArgs {
    /// Only this run (by default every run with no live process).
    #[arg(long)]
    pub run: Option<String>,
}

/// Runs `quadtrack clean`.
pub fn run(args: CleanArgs) -> anyhow::Result<()> {
    let scopes = match args.run {
        Some(run) => vec![Scope::new(&run)?],
        None => Scope::existing(),
    };
    if scopes.is_empty() {
        eprintln!("nothing to clean");
    }
    for scope in scopes {
        let run = scope.run().to_owned();
        let Some(_claim) = scope.claim()? else {
            eprintln!("run {run}: its orchestrator is running; left alone");
            continue;
        };
        let alive = scope.alive_nodes()?;
        if alive > 0 {
            eprintln!("run {run}: {alive} processes are alive; left alone");
            continue;
        }
        let removed = scope.clean()?;
        eprintln!("run {run}: removed {} leftover files and its iceoryx2 root", removed.len());
    }
    Ok(())
}
