//! The README promises one test command; CI must run exactly that command, and the GitHub workflow
//! must run the same script, so that what a new user runs is what CI proves.

use excavo_tests::read_workspace_file;

/// The test command as the README states it: the first fenced line that runs `cargo test`.
fn readme_test_command() -> String {
    let readme = read_workspace_file("README.md");
    readme
        .lines()
        .map(str::trim)
        .find(|line| line.starts_with("cargo test"))
        .expect("README.md names a `cargo test` command")
        .to_string()
}

#[test]
fn ci_script_runs_the_readme_test_command() {
    let command = readme_test_command();
    let ci = read_workspace_file(".ci/run");
    assert!(
        ci.lines().any(|line| line.trim() == command),
        ".ci/run must run the README's test command `{command}` on a line of its own"
    );
    assert!(ci.contains("set -euo pipefail"), ".ci/run must stop on the first failure");
    assert!(ci.contains("cargo xtask tidy"), ".ci/run must run `cargo xtask tidy`");
}

#[test]
fn github_workflow_runs_the_ci_script() {
    let workflow = read_workspace_file(".github/workflows/ci.yml");
    assert!(workflow.contains("bash .ci/run"), "the workflow must run `bash .ci/run`");
}
