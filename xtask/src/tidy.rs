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
    /// Run `cargo machete` (unused dependencies; `.ci/run` installs it).
    pub(crate) machete: bool,
}

/// The cargo-machete `.ci/run` installs (the newest that builds on Rust 1.89-1.95).
pub(crate) const MACHETE_VERSION: &str = "0.9.1";

/// Each crate's source folder, as the architecture doc's code map names the crate.
const CRATE_SOURCES: &[(&str, &str)] = &[
    ("excavo-nn", "crates/excavo-nn/src"),
    ("excavo-sim", "crates/excavo-sim/src"),
    ("excavo-plan", "crates/excavo-plan/src"),
    ("excavo-rl", "crates/excavo-rl/src"),
    ("excavo-hw", "crates/excavo-hw/src"),
    ("excavo-tests", "tests"),
    ("xtask", "xtask/src"),
];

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
    let doc = std::fs::read_to_string(root.join("docs/architecture.md"))
        .context("reading docs/architecture.md")?;
    findings.extend(unmentioned_files(root, &doc, &files));
    if options.machete {
        check_unused_dependencies(root, &mut findings)?;
    }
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
    let skip = ["target", "runs", ".git", ".venv", "node_modules"];
    let read =
        |p: &PathBuf| matches!(p.extension().and_then(|e| e.to_str()), Some("rs" | "toml" | "md"));
    Ok(crate::run_dir::files_below(root, &skip)?.into_iter().filter(read).collect())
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

/// Rust files of a crate's sources that its `### crate` section of the architecture doc does not
/// name (by file stem, as a whole word); `lib.rs`, `main.rs` and `mod.rs` are the crate itself.
fn unmentioned_files(root: &Path, doc: &str, files: &[PathBuf]) -> Vec<String> {
    let sections = doc_sections(doc);
    let mut findings = Vec::new();
    for path in files {
        let rel = path.strip_prefix(root).unwrap_or(path);
        let Some((krate, _)) = CRATE_SOURCES.iter().find(|(_, dir)| rel.starts_with(dir)) else {
            continue;
        };
        if rel.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let stem = rel.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        if matches!(stem, "lib" | "main" | "mod") {
            continue;
        }
        let text = sections.get(*krate).map(String::as_str).unwrap_or_default();
        if !mentions(text, stem) {
            findings.push(format!(
                "{}: not mentioned in the `### {krate}` section of docs/architecture.md",
                rel.display()
            ));
        }
    }
    findings
}

/// The text under each `### name` heading (up to the next `##` or `###`).
fn doc_sections(doc: &str) -> std::collections::BTreeMap<String, String> {
    let mut sections = std::collections::BTreeMap::new();
    let mut current: Option<String> = None;
    for line in doc.lines() {
        if let Some(name) = line.strip_prefix("### ") {
            current = Some(name.trim().trim_matches('`').to_string());
            sections.insert(current.clone().unwrap_or_default(), String::new());
        } else if line.starts_with("## ") {
            current = None;
        } else if let Some(name) = &current
            && let Some(text) = sections.get_mut(name)
        {
            text.push_str(line);
            text.push('\n');
        }
    }
    sections
}

/// Whether `word` occurs in `text` with no identifier character on either side.
fn mentions(text: &str, word: &str) -> bool {
    let ident = |c: char| c.is_ascii_alphanumeric() || c == '_';
    text.match_indices(word).any(|(i, _)| {
        let before = text[..i].chars().next_back();
        let after = text[i + word.len()..].chars().next();
        !before.is_some_and(ident) && !after.is_some_and(ident)
    })
}

/// Runs cargo-machete over the workspace: every unused dependency is a finding.
fn check_unused_dependencies(root: &Path, findings: &mut Vec<String>) -> anyhow::Result<()> {
    let output = match machete().current_dir(root).output() {
        Ok(o) => o,
        Err(e) => bail!("running cargo machete: {e}"),
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if stderr.contains("no such command") {
        findings.push(format!(
            "cargo-machete is not installed (cargo install cargo-machete --version {MACHETE_VERSION} --locked; .ci/run does)"
        ));
        return Ok(());
    }
    let unused = parse_machete(&stdout);
    findings.extend(unused.iter().map(|(krate, dep)| {
        format!("{krate}: unused dependency `{dep}` (cargo machete); remove it from its Cargo.toml")
    }));
    if !output.status.success() && unused.is_empty() {
        findings.push(format!("cargo machete failed: {}", stderr.trim()));
    }
    Ok(())
}

/// `cargo machete`. cargo-machete decides that cargo started it from `CARGO` being set and
/// `CARGO_PKG_NAME` not; under `cargo xtask` or `cargo test` both are set, so the package
/// variable is removed.
fn machete() -> Command {
    let mut c = Command::new(crate::cargo());
    c.arg("machete").env_remove("CARGO_PKG_NAME");
    c
}

/// `(crate, dependency)` pairs from cargo-machete's report (`crate -- path:` then indented deps).
fn parse_machete(stdout: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut krate: Option<String> = None;
    for line in stdout.lines() {
        if let Some((name, _)) = line.split_once(" -- ") {
            krate = Some(name.trim().to_string());
        } else if line.starts_with('\t') || line.starts_with("    ") {
            if let Some(k) = &krate {
                let dep = line.trim();
                if !dep.is_empty() {
                    out.push((k.clone(), dep.to_string()));
                }
            }
        } else if line.trim().is_empty() {
            krate = None;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cargo test` enforces tidy; clippy is left to `cargo xtask tidy` in `.ci/run`, because a
    /// nested clippy would rebuild the whole workspace in check mode inside the test run.
    #[test]
    fn tidy() {
        // cargo-machete runs when .ci/run has installed it (EXCAVO_TIDY_TOOLS=1), which then
        // requires it.
        let machete = std::env::var("EXCAVO_TIDY_TOOLS").is_ok_and(|v| v == "1");
        if let Err(err) = run(&crate::project_root(), Options { clippy: false, machete }) {
            panic!("{err:#}");
        }
    }

    #[test]
    fn a_source_file_the_architecture_doc_does_not_name_is_found() {
        let root = Path::new("/repo");
        let doc = "## Code Map\n\n### excavo-sim\n\n- `stage.rs` and the `hydraulic` module.\n\n### xtask\n\nrun_dir\n";
        let files: Vec<PathBuf> = [
            "crates/excavo-sim/src/lib.rs",
            "crates/excavo-sim/src/stage.rs",
            "crates/excavo-sim/src/hydraulic.rs",
            "crates/excavo-sim/src/hydraulic/dataset.rs",
            "crates/excavo-sim/src/stages.rs",
            "xtask/src/run_dir.rs",
            "xtask/src/pipeline.rs",
        ]
        .iter()
        .map(|f| root.join(f))
        .collect();
        let findings = unmentioned_files(root, doc, &files);
        assert_eq!(findings.len(), 3, "{findings:?}");
        assert!(findings[0].starts_with("crates/excavo-sim/src/hydraulic/dataset.rs"));
        assert!(findings[1].starts_with("crates/excavo-sim/src/stages.rs"), "a whole word");
        assert!(findings[2].starts_with("xtask/src/pipeline.rs"));
    }

    #[test]
    fn cargo_machete_reports_are_read_into_findings() {
        let report = "Analyzing dependencies of crates in this directory...\n\
            cargo-machete found the following unused dependencies in this directory:\n\
            excavo-hw -- ./crates/excavo-hw/Cargo.toml:\n\texcavo-sim\n\tthiserror\n\
            excavo-rl -- ./crates/excavo-rl/Cargo.toml:\n\tsafetensors\n\n\
            If you believe cargo-machete has detected an unused dependency incorrectly,\n";
        let unused = parse_machete(report);
        assert_eq!(
            unused,
            [
                ("excavo-hw".to_string(), "excavo-sim".to_string()),
                ("excavo-hw".into(), "thiserror".into()),
                ("excavo-rl".into(), "safetensors".into()),
            ]
        );
        assert!(
            parse_machete("Analyzing...\ncargo-machete didn't find any unused dependencies\n")
                .is_empty()
        );
    }

    /// On a real broken tree: a crate declaring a dependency it never uses (needs cargo-machete,
    /// which .ci/run installs and then requires with EXCAVO_TIDY_TOOLS=1).
    #[test]
    fn an_unused_dependency_in_a_real_tree_is_found() {
        let required = std::env::var("EXCAVO_TIDY_TOOLS").is_ok_and(|v| v == "1");
        let installed = machete().arg("--version").output().is_ok_and(|o| o.status.success());
        if !installed {
            assert!(!required, "EXCAVO_TIDY_TOOLS=1 but cargo-machete is not installed");
            eprintln!("skipped: cargo-machete is not installed");
            return;
        }
        let dir = std::env::temp_dir().join(format!("excavo-tidy-machete-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("src")).unwrap();
        std::fs::write(
            dir.join("Cargo.toml"),
            "[package]\nname = \"broken\"\nversion = \"0.1.0\"\nedition = \"2024\"\n\n[dependencies]\nserde = \"1\"\n",
        )
        .unwrap();
        std::fs::write(dir.join("src/lib.rs"), "//! Uses nothing.\npub fn f() {}\n").unwrap();
        let mut findings = Vec::new();
        check_unused_dependencies(&dir, &mut findings).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(findings.len(), 1, "{findings:?}");
        assert!(findings[0].contains("broken: unused dependency `serde`"), "{findings:?}");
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
