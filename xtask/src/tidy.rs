//! `cargo xtask tidy`: the repository's own lint, cheapest checks first.
//!
//! Every check collects all its findings before failing, so one run shows everything to fix. The
//! `#[test]` at the bottom runs tidy (without clippy, which `.ci/run` runs through this command) so
//! that `cargo test` enforces it.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

use crate::layering;

/// What `run` does beyond the always-on checks.
pub(crate) struct Options {
    /// Run `cargo clippy --workspace --all-targets -- -D warnings`.
    pub(crate) clippy: bool,
}

/// Runs every tidy check under `root`, failing with all findings listed.
pub(crate) fn run(root: &Path, options: Options) -> anyhow::Result<()> {
    let mut findings = Vec::new();
    check_fmt(root, &mut findings)?;
    let files = source_files(root)?;
    check_files(root, &files, &mut findings)?;
    let metadata = cargo_metadata(root)?;
    let graph = layering::graph_from_metadata(&metadata)?;
    findings.extend(layering::check(&graph));
    check_manifests(root, &metadata, &mut findings)?;
    check_architecture_doc(root, graph.keys(), &mut findings)?;
    if !findings.is_empty() {
        bail!("tidy found {} problem(s):\n  {}", findings.len(), findings.join("\n  "));
    }
    if options.clippy {
        let status = Command::new(crate::cargo())
            .current_dir(root)
            .args(["clippy", "--workspace", "--all-targets", "--locked", "--", "-D", "warnings"])
            .status()
            .context("running cargo clippy")?;
        if !status.success() {
            bail!("cargo clippy found warnings (denied)");
        }
    }
    Ok(())
}

fn check_fmt(root: &Path, findings: &mut Vec<String>) -> anyhow::Result<()> {
    let output = Command::new(crate::cargo())
        .current_dir(root)
        .args(["fmt", "--all", "--", "--check", "-l"])
        .output()
        .context("running cargo fmt")?;
    if !output.status.success() {
        let listed = String::from_utf8_lossy(&output.stdout);
        let files: Vec<&str> = listed.lines().filter(|l| !l.trim().is_empty()).collect();
        if files.is_empty() {
            findings.push(format!(
                "cargo fmt --check failed: {}",
                String::from_utf8_lossy(&output.stderr).trim()
            ));
        }
        for file in files {
            findings.push(format!("{file}: not formatted (run `cargo fmt`)"));
        }
    }
    Ok(())
}

/// Tracked-tree files tidy reads: Rust sources, manifests and docs outside `target/` and `runs/`.
fn source_files(root: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))?
        {
            let path = entry?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if path.is_dir() {
                if !matches!(name, "target" | "runs" | ".git" | ".venv" | "node_modules") {
                    stack.push(path);
                }
            } else if matches!(
                path.extension().and_then(|e| e.to_str()),
                Some("rs" | "toml" | "md")
            ) {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn check_files(root: &Path, files: &[PathBuf], findings: &mut Vec<String>) -> anyhow::Result<()> {
    // Spelled in pieces so that this file does not flag itself.
    let banned = [concat!("#[", "ignore"), concat!("#[", "should_panic")];
    for path in files {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let shown = path.strip_prefix(root).unwrap_or(path).display().to_string();
        let is_rust = path.extension().is_some_and(|e| e == "rs");
        if is_rust && !text.starts_with("//!") {
            findings.push(format!("{shown}: does not open with a `//!` doc comment"));
        }
        for (idx, line) in text.lines().enumerate() {
            if line.ends_with(' ') || line.ends_with('\t') {
                findings.push(format!("{shown}:{}: trailing whitespace", idx + 1));
            }
            if is_rust {
                for pattern in banned {
                    if line.contains(pattern) {
                        findings.push(format!(
                            "{shown}:{}: `{pattern}]` is banned (assert the behaviour instead)",
                            idx + 1
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

fn cargo_metadata(root: &Path) -> anyhow::Result<serde_json::Value> {
    let output = Command::new(crate::cargo())
        .current_dir(root)
        .args(["metadata", "--format-version", "1", "--no-deps", "--locked"])
        .output()
        .context("running cargo metadata")?;
    if !output.status.success() {
        bail!("cargo metadata failed: {}", String::from_utf8_lossy(&output.stderr));
    }
    serde_json::from_slice(&output.stdout).context("parsing cargo metadata")
}

/// Every dependency of a workspace crate is declared once, in `[workspace.dependencies]`.
fn check_manifests(
    root: &Path,
    metadata: &serde_json::Value,
    findings: &mut Vec<String>,
) -> anyhow::Result<()> {
    for package in metadata["packages"].as_array().into_iter().flatten() {
        let Some(manifest) = package["manifest_path"].as_str() else { continue };
        let manifest = Path::new(manifest);
        let shown = manifest.strip_prefix(root).unwrap_or(manifest).display().to_string();
        let text = std::fs::read_to_string(manifest)
            .with_context(|| format!("reading {}", manifest.display()))?;
        let table: toml::Table =
            text.parse().with_context(|| format!("parsing {}", manifest.display()))?;
        for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
            let Some(deps) = table.get(section).and_then(|v| v.as_table()) else { continue };
            for (name, spec) in deps {
                let inherited = spec
                    .as_table()
                    .and_then(|t| t.get("workspace"))
                    .and_then(|w| w.as_bool())
                    .unwrap_or(false);
                if !inherited {
                    findings.push(format!(
                        "{shown}: [{section}] `{name}` must be `{name}.workspace = true` \
                         (pin versions once, in the root Cargo.toml)"
                    ));
                }
            }
        }
        if table.get("lints").is_none() {
            findings.push(format!("{shown}: no [lints] table (use `[lints] workspace = true`)"));
        }
    }
    Ok(())
}

fn check_architecture_doc<'a>(
    root: &Path,
    crates: impl Iterator<Item = &'a String>,
    findings: &mut Vec<String>,
) -> anyhow::Result<()> {
    let path = root.join("docs/architecture.md");
    let doc =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    for krate in crates {
        let has_section = doc.lines().any(|line| {
            line.starts_with("### ")
                && line.trim_start_matches('#').trim().trim_matches('`') == krate
        });
        if !has_section {
            findings
                .push(format!("docs/architecture.md: no `### {krate}` section in the code map"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cargo test` enforces tidy; clippy is left to `cargo xtask tidy` in `.ci/run`, because a
    /// nested clippy would rebuild the whole workspace in check mode inside the test run.
    #[test]
    fn tidy() {
        if let Err(err) = run(&crate::project_root(), Options { clippy: false }) {
            panic!("{err:#}");
        }
    }

    #[test]
    fn banned_attributes_and_missing_headers_are_found() {
        let dir = std::env::temp_dir().join(format!("excavo-tidy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.rs");
        std::fs::write(&bad, format!("fn f() {{}}\n{}]\nfn g() {{}} \n", concat!("#[", "ignore")))
            .unwrap();
        let mut findings = Vec::new();
        check_files(&dir, &[bad], &mut findings).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(findings.len(), 3, "{findings:?}");
        assert!(findings[0].contains("does not open with a `//!`"));
        assert!(findings[1].contains("bad.rs:2:"));
        assert!(findings[2].contains("bad.rs:3: trailing whitespace"));
    }
}
