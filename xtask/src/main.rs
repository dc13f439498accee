//! `cargo xtask`: excavo's thin orchestrator.
//!
//! It parses arguments, calls library functions and shows results; no algorithm lives here. Today it
//! provides `tidy` (the repository's own lint); `collect`, `train`, `eval`, `bench` and
//! `reproduce-paper` arrive with the issues that build their stages.

mod layering;
mod tidy;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// excavo's task runner.
#[derive(Debug, Parser)]
#[command(name = "cargo xtask", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check formatting, clippy, crate layering, file headers, banned attributes, manifests and
    /// the architecture doc.
    Tidy {
        /// Skip `cargo clippy` (the slowest check; `cargo test` runs tidy this way).
        #[arg(long)]
        no_clippy: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Tidy { no_clippy } => {
            tidy::run(&project_root(), tidy::Options { clippy: !no_clippy })
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// The workspace root: the parent of this crate's manifest folder.
pub(crate) fn project_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(1)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The cargo that runs us (as cargo-xtask recommends), falling back to the one on PATH.
pub(crate) fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string())
}
