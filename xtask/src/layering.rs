//! The crate layering of shared/design.md as data, and a checker over a dependency graph.
//!
//! The graph comes from `cargo metadata` in `tidy`; the checker itself is a pure function so that a
//! test can feed it a synthetic graph with a forbidden edge.

use std::collections::BTreeMap;

/// For every workspace crate, the workspace crates it may depend on (any dependency kind).
///
/// Leaves first. A workspace crate missing from this table is itself a violation: adding a crate
/// means deciding where it sits.
pub(crate) const ALLOWED: &[(&str, &[&str])] = &[
    ("excavo-nn", &[]),
    ("excavo-sim", &[]),
    ("excavo-plan", &["excavo-nn", "excavo-sim"]),
    ("excavo-rl", &["excavo-nn", "excavo-sim"]),
    ("excavo-hw", &["excavo-sim"]),
    ("excavo-tests", &["excavo-nn", "excavo-sim", "excavo-plan", "excavo-rl", "excavo-hw"]),
    ("xtask", &["excavo-nn", "excavo-sim", "excavo-plan", "excavo-rl", "excavo-hw"]),
];

/// Dependency edges between workspace crates: crate name -> names of workspace crates it uses.
pub(crate) type Graph = BTreeMap<String, Vec<String>>;

/// Returns one message per broken rule, naming both crates; empty when the graph is allowed.
pub(crate) fn check(graph: &Graph) -> Vec<String> {
    let mut violations = Vec::new();
    for (krate, deps) in graph {
        let Some((_, allowed)) = ALLOWED.iter().find(|(name, _)| name == krate) else {
            violations.push(format!(
                "workspace crate `{krate}` has no entry in the layering table (xtask/src/layering.rs)"
            ));
            continue;
        };
        for dep in deps {
            if !allowed.contains(&dep.as_str()) {
                violations.push(format!("forbidden dependency edge: `{krate}` -> `{dep}`"));
            }
        }
    }
    violations
}

/// Builds the workspace graph from `cargo metadata --format-version 1` JSON.
pub(crate) fn graph_from_metadata(metadata: &serde_json::Value) -> anyhow::Result<Graph> {
    let packages = metadata["packages"]
        .as_array()
        .ok_or_else(|| anyhow::anyhow!("cargo metadata: no `packages` array"))?;
    let members = metadata["workspace_members"]
        .as_array()
        .ok_or_else(|| anyhow::anyhow!("cargo metadata: no `workspace_members` array"))?;
    let member_ids: Vec<&str> = members.iter().filter_map(|id| id.as_str()).collect();
    let workspace: Vec<&serde_json::Value> = packages
        .iter()
        .filter(|p| p["id"].as_str().is_some_and(|id| member_ids.contains(&id)))
        .collect();
    let names: Vec<&str> = workspace.iter().filter_map(|p| p["name"].as_str()).collect();
    let mut graph = Graph::new();
    for package in &workspace {
        let name = package["name"]
            .as_str()
            .ok_or_else(|| anyhow::anyhow!("cargo metadata: a package without a name"))?;
        let mut deps: Vec<String> = package["dependencies"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|d| d["name"].as_str())
            .filter(|d| names.contains(d))
            .map(str::to_string)
            .collect();
        deps.sort();
        deps.dedup();
        graph.insert(name.to_string(), deps);
    }
    Ok(graph)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(edges: &[(&str, &[&str])]) -> Graph {
        edges
            .iter()
            .map(|(k, deps)| (k.to_string(), deps.iter().map(|d| d.to_string()).collect()))
            .collect()
    }

    #[test]
    fn the_designed_layering_passes() {
        let allowed: Vec<(&str, &[&str])> = ALLOWED.to_vec();
        assert!(check(&graph(&allowed)).is_empty());
    }

    #[test]
    fn a_forbidden_edge_fails_with_both_crate_names() {
        let g = graph(&[
            ("excavo-nn", &["excavo-sim"]),
            ("excavo-sim", &[]),
            ("excavo-plan", &["excavo-rl"]),
            ("excavo-rl", &[]),
            ("excavo-hw", &["excavo-nn"]),
        ]);
        let violations = check(&g);
        assert_eq!(
            violations,
            vec![
                "forbidden dependency edge: `excavo-hw` -> `excavo-nn`",
                "forbidden dependency edge: `excavo-nn` -> `excavo-sim`",
                "forbidden dependency edge: `excavo-plan` -> `excavo-rl`",
            ]
        );
    }

    #[test]
    fn nothing_may_depend_on_xtask_and_unknown_crates_are_flagged() {
        let g = graph(&[("excavo-sim", &["xtask"]), ("excavo-new", &[])]);
        let violations = check(&g);
        assert_eq!(violations.len(), 2);
        assert!(violations[0].contains("`excavo-new` has no entry"));
        assert!(violations[1].contains("`excavo-sim` -> `xtask`"));
    }

    #[test]
    fn graph_is_read_from_metadata_json() {
        let metadata = serde_json::json!({
            "workspace_members": ["a-id", "b-id"],
            "packages": [
                {"id": "a-id", "name": "excavo-nn", "dependencies": [{"name": "faer"}]},
                {"id": "b-id", "name": "excavo-hw", "dependencies": [
                    {"name": "excavo-nn"}, {"name": "serde"}, {"name": "excavo-nn"}
                ]},
                {"id": "c-id", "name": "serde", "dependencies": []}
            ]
        });
        let g = graph_from_metadata(&metadata).unwrap();
        assert_eq!(g["excavo-nn"], Vec::<String>::new());
        assert_eq!(g["excavo-hw"], vec!["excavo-nn".to_string()]);
        assert!(!g.contains_key("serde"));
        assert_eq!(check(&g), vec!["forbidden dependency edge: `excavo-hw` -> `excavo-nn`"]);
    }
}
