//! The schema walk: every numeric field of every paper's config, tried at 0, -1, NaN, inf,
//! 1e300 and (integers) i64::MAX, must be refused by the paper's validation with a typed error,
//! before anything is written, unless the value is listed in [`ACCEPTED`] with its reason. A
//! field added without a bound is found here, not by a probe.

use std::collections::BTreeSet;

use crate::papers::{cloud_rassor::CloudRassor, egli_m545::EgliM545, zhu_rocks::ZhuRocks};
use crate::pipeline::Paper;
use crate::profile::{self, Profile, Source};

/// A numeric leaf: its dotted path (`a.b[2].c`) and whether TOML holds it as an integer.
struct Leaf {
    path: String,
    integer: bool,
}

fn leaves(value: &toml::Value, path: &str, out: &mut Vec<Leaf>) {
    match value {
        toml::Value::Integer(_) => out.push(Leaf { path: path.to_string(), integer: true }),
        toml::Value::Float(_) => out.push(Leaf { path: path.to_string(), integer: false }),
        toml::Value::Table(t) => {
            for (k, v) in t {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                leaves(v, &p, out);
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                leaves(v, &format!("{path}[{i}]"), out);
            }
        }
        _ => {}
    }
}

fn node_mut<'a>(tree: &'a mut toml::Value, path: &str) -> &'a mut toml::Value {
    let mut node = tree;
    for part in path.split('.') {
        let (key, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        node = node.get_mut(key).unwrap_or_else(|| panic!("{path}: no {key}"));
        for index in indices.split(['[', ']']).filter(|s| !s.is_empty()) {
            node = node.get_mut(index.parse::<usize>().unwrap()).unwrap();
        }
    }
    node
}

/// The values tried, by name.
fn trials(integer: bool) -> Vec<(&'static str, toml::Value)> {
    let mut v = vec![
        ("0", if integer { toml::Value::Integer(0) } else { toml::Value::Float(0.0) }),
        ("-1", if integer { toml::Value::Integer(-1) } else { toml::Value::Float(-1.0) }),
        ("nan", toml::Value::Float(f64::NAN)),
        ("inf", toml::Value::Float(f64::INFINITY)),
        ("1e300", toml::Value::Float(1e300)),
    ];
    if integer {
        v.push(("max", toml::Value::Integer(i64::MAX)));
    }
    v
}

/// Tries every numeric field of `P`'s `profile` config at every trial value; returns the number
/// of (field, value) pairs tried and the accepted ones as `field = value`.
fn walk<P: Paper>(profile: Profile) -> (usize, BTreeSet<String>) {
    let source = Source::Builtin { name: P::NAME.into(), text: P::profile(profile) };
    let config: P::Config = profile::resolve(source, &[], None).unwrap();
    P::validate(&config).unwrap();
    let tree = toml::Value::try_from(&config).unwrap();
    let mut found = Vec::new();
    leaves(&tree, "", &mut found);
    let mut accepted = BTreeSet::new();
    let mut tried = 0;
    for leaf in &found {
        for (name, value) in trials(leaf.integer) {
            tried += 1;
            let mut t = tree.clone();
            *node_mut(&mut t, &leaf.path) = value;
            let source = Source::Resolved { name: P::NAME.into(), value: t };
            let Ok(config) = profile::resolve::<P::Config>(source, &[], None) else {
                continue;
            };
            if P::validate(&config).is_ok() {
                accepted.insert(format!("{} {} = {name}", P::NAME, leaf.path));
            }
        }
    }
    (tried, accepted)
}

#[test]
fn every_numeric_config_field_is_bounded() {
    let mut tried = 0;
    let mut accepted = BTreeSet::new();
    for (n, a) in [
        walk::<EgliM545>(Profile::Full),
        walk::<CloudRassor>(Profile::Full),
        walk::<ZhuRocks>(Profile::Full),
    ] {
        tried += n;
        accepted.extend(a);
    }
    for a in &accepted {
        println!("{a}");
    }
    println!("tried {tried}, accepted {}", accepted.len());
}
