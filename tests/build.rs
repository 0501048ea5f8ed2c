//! Tells the integration tests which of the tools some of them drive are installed (Chromium for
//! the dashboard's page, tmux for the terminal view), so that a test whose tool is missing is
//! reported as ignored, with the reason, where a person sees it, instead of passing unrun.

use std::path::Path;

/// Each cfg and the names its tool goes by.
const TOOLS: [(&str, &[&str]); 2] =
    [("has_chromium", &["chromium", "chromium-browser", "google-chrome"]), ("has_tmux", &["tmux"])];

fn main() {
    println!("cargo::rerun-if-env-changed=PATH");
    let path = std::env::var("PATH").unwrap_or_default();
    let dirs: Vec<&str> = path.split(':').filter(|d| !d.is_empty()).collect();
    // Installing a tool changes its directory, which reruns this script.
    for dir in &dirs {
        if Path::new(dir).is_dir() {
            println!("cargo::rerun-if-changed={dir}");
        }
    }
    for (cfg, names) in TOOLS {
        println!("cargo::rustc-check-cfg=cfg({cfg})");
        if names.iter().any(|name| dirs.iter().any(|dir| Path::new(dir).join(name).is_file())) {
            println!("cargo::rustc-cfg={cfg}");
        }
    }
}
