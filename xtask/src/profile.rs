//! Profiles as data: `xtask/profiles/<paper>/{smoke,quick,full}.toml`, embedded in the binary so
//! that a run needs no file, and the resolution of a run's config from a profile (or `--config
//! FILE`), `--set key=value` overrides and `--seed`.
//!
//! Resolution parses the source into the paper's config type (unknown keys are errors naming the
//! key and the file), serialises it back into a complete TOML tree (every default filled in),
//! applies each `--set` to a key that must exist in that tree, and parses again, so a typo or a
//! wrong type in an override is an error naming the key.

use anyhow::{Context, anyhow, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The built-in profiles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Profile {
    /// Seconds: every stage exercised at toy scale (the tests' profile).
    Smoke,
    /// Every table and figure at reduced scale (about 30 minutes for all three papers on 2
    /// cores).
    Quick,
    /// The paper's scale.
    Full,
}

impl Profile {
    /// The name used in folders and files.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::Smoke => "smoke",
            Self::Quick => "quick",
            Self::Full => "full",
        }
    }
}

/// Where a run's config comes from.
pub(crate) enum Source<'a> {
    /// A built-in profile: its name (for errors) and text.
    Builtin { name: String, text: &'static str },
    /// A TOML file given with `--config`.
    File(&'a std::path::Path),
    /// The resolved config of an existing run (`--run`).
    Resolved { name: String, value: toml::Value },
}

/// Resolves a config of type `C` from `source`, then `sets` (`key.path=value`, applied in
/// order), then `seed` (every stage table's `seed`).
pub(crate) fn resolve<C: Serialize + DeserializeOwned>(
    source: Source<'_>,
    sets: &[String],
    seed: Option<u64>,
) -> anyhow::Result<C> {
    let (origin, parsed): (String, C) = match source {
        Source::Builtin { name, text } => {
            let value = parse_text::<C>(text, &name)?;
            (name, value)
        }
        Source::File(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading the config {}", path.display()))?;
            let name = path.display().to_string();
            let value = parse_text::<C>(&text, &name)?;
            (name, value)
        }
        Source::Resolved { name, value } => {
            let parsed = from_value::<C>(value, &name)?;
            (name, parsed)
        }
    };
    let mut tree =
        toml::Value::try_from(&parsed).context("serialising the config into a TOML tree")?;
    for set in sets {
        apply_set(&mut tree, set)?;
    }
    if let Some(seed) = seed {
        apply_seed(&mut tree, seed)?;
    }
    check_reals(&tree).map_err(|(key, x)| {
        anyhow!(
            "{origin} with the overrides: key `{key}`: {x} is not a finite number of magnitude \
             at most {MAX_REAL:e}"
        )
    })?;
    from_value(tree, &format!("{origin} with the overrides")).map_err(|e| anyhow!("{e:#}"))
}

/// Largest magnitude of a real number in a config. The largest in the profiles is the M545
/// pump's supply pressure, 2.5e7 Pa; a value beyond 1e9 is a typo, and this bound keeps every
/// product of two config values far inside f64's range. Each library checks its own ranges too;
/// this is the pipeline's one rule for all of them.
pub(crate) const MAX_REAL: f64 = 1e9;

/// The path and value of the first real number in `tree` that is not finite or exceeds
/// [`MAX_REAL`].
fn check_reals(tree: &toml::Value) -> Result<(), (String, f64)> {
    let mut first = None;
    visit_leaves(tree, "", &mut |path, value| {
        if let toml::Value::Float(x) = value
            && !(x.is_finite() && x.abs() <= MAX_REAL)
            && first.is_none()
        {
            first = Some((path.to_string(), *x));
        }
    });
    first.map_or(Ok(()), Err)
}

/// Calls `f` with the dotted path (`a.b[2].c`) and the value of every leaf of `tree` (neither a
/// table nor an array), in order.
pub(crate) fn visit_leaves(tree: &toml::Value, path: &str, f: &mut dyn FnMut(&str, &toml::Value)) {
    match tree {
        toml::Value::Table(t) => {
            for (k, v) in t {
                visit_leaves(
                    v,
                    &if path.is_empty() { k.clone() } else { format!("{path}.{k}") },
                    f,
                );
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                visit_leaves(v, &format!("{path}[{i}]"), f);
            }
        }
        leaf => f(path, leaf),
    }
}

fn parse_text<C: DeserializeOwned>(text: &str, origin: &str) -> anyhow::Result<C> {
    let de = toml::Deserializer::parse(text).with_context(|| format!("parsing {origin}"))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        anyhow!("{origin}: key `{path}`: {}", e.into_inner())
    })
}

fn from_value<C: DeserializeOwned>(value: toml::Value, origin: &str) -> anyhow::Result<C> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        anyhow!("{origin}: key `{path}`: {}", e.into_inner())
    })
}

/// Applies `key.path=value` to `tree`; the key must exist (so a typo is an error) and the value
/// is TOML (`1.5`, `true`, `[1, 2]`, `"text"`), a bare word being read as a string.
fn apply_set(tree: &mut toml::Value, set: &str) -> anyhow::Result<()> {
    let (key, raw) =
        set.split_once('=').ok_or_else(|| anyhow!("--set `{set}`: expected `key.path=value`"))?;
    let key = key.trim();
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let mut node = tree;
    let parts: Vec<&str> = key.split('.').collect();
    for (depth, part) in parts.iter().enumerate() {
        let table = node.as_table_mut().ok_or_else(|| {
            anyhow!("--set `{set}`: `{}` is not a table", parts[..depth].join("."))
        })?;
        let known: Vec<String> = table.keys().cloned().collect();
        node = table.get_mut(*part).ok_or_else(|| {
            anyhow!(
                "--set `{set}`: unknown key `{}` (known here: {})",
                parts[..=depth].join("."),
                known.join(", ")
            )
        })?;
    }
    *node = value;
    Ok(())
}

/// Sets `seed` in every top-level table that has one.
fn apply_seed(tree: &mut toml::Value, seed: u64) -> anyhow::Result<()> {
    let table = tree.as_table_mut().ok_or_else(|| anyhow!("the config is not a table"))?;
    let seed = i64::try_from(seed).map_err(|_| anyhow!("--seed {seed} does not fit TOML's i64"))?;
    let mut found = false;
    for (_, stage) in table.iter_mut() {
        if let Some(t) = stage.as_table_mut()
            && let Some(s) = t.get_mut("seed")
        {
            *s = toml::Value::Integer(seed);
            found = true;
        }
    }
    if !found {
        bail!("--seed: this config has no stage with a `seed`");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        seed: u64,
        rate: f64,
        #[serde(default)]
        names: Vec<String>,
    }

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Config {
        stage: Inner,
    }

    fn builtin(text: &'static str) -> Source<'static> {
        Source::Builtin { name: "profiles/x/smoke.toml".into(), text }
    }

    #[test]
    fn overrides_apply_to_known_keys_and_defaults_are_filled() {
        let c: Config = resolve(
            builtin("[stage]\nseed = 1\nrate = 0.5\n"),
            &["stage.rate=2".into(), "stage.names=[\"a\"]".into()],
            Some(7),
        )
        .unwrap();
        assert_eq!(c, Config { stage: Inner { seed: 7, rate: 2.0, names: vec!["a".into()] } });
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key_and_the_origin() {
        let err =
            resolve::<Config>(builtin("[stage]\nseed = 1\nrate = 1.0\nsede = 2\n"), &[], None)
                .unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("sede") && text.contains("profiles/x/smoke.toml"), "{text}");
        let err = resolve::<Config>(
            builtin("[stage]\nseed = 1\nrate = 1.0\n"),
            &["stage.sede=1".into()],
            None,
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("unknown key `stage.sede`"), "{err:#}");
        let err = resolve::<Config>(
            builtin("[stage]\nseed = 1\nrate = 1.0\n"),
            &["stage.seed=abc".into()],
            None,
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("stage.seed"), "{err:#}");
        let err = resolve::<Config>(
            builtin("[stage]\nseed = 1\nrate = 1.0\n"),
            &["stage.seed".into()],
            None,
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("key.path=value"), "{err:#}");
    }
}
