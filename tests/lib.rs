//! Helpers shared by the workspace-level integration tests in `it/`.
//!
//! The tests here check what crosses crate boundaries (the README, CI and docs agreeing with the
//! tree; later, whole pipelines from simulation to evaluation). Per-crate behaviour is tested in
//! each crate.

use std::path::{Path, PathBuf};

/// The root of the excavo workspace (the folder holding the top-level `Cargo.toml`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
}

/// Reads a file below the workspace root, panicking with the path on failure (test helper).
pub fn read_workspace_file(relative: &str) -> String {
    let path = workspace_root().join(relative);
    std::fs::read_to_string(&path)
        .unwrap_or_else(|err| panic!("cannot read {}: {err}", path.display()))
}
