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

/// Every numeric leaf of `tree`.
fn leaves(tree: &toml::Value) -> Vec<Leaf> {
    let mut out = Vec::new();
    profile::visit_leaves(tree, "", &mut |path, value| {
        let integer = match value {
            toml::Value::Integer(_) => true,
            toml::Value::Float(_) => false,
            _ => return,
        };
        out.push(Leaf { path: path.to_string(), integer });
    });
    out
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
/// of fields, of (field, value) pairs tried, and the accepted ones as `paper field = value`.
fn walk<P: Paper>(profile: Profile) -> (usize, usize, BTreeSet<String>) {
    let source = Source::Builtin { name: P::NAME.into(), text: P::profile(profile) };
    let config: P::Config = profile::resolve(source, &[], None).unwrap();
    P::validate(&config).unwrap();
    let tree = toml::Value::try_from(&config).unwrap();
    let found = leaves(&tree);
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
    (found.len(), tried, accepted)
}

/// The values the validations accept on purpose: (field pattern, values, why). A pattern
/// matches a field's path (array indices written `[]`) with `*` for any run of characters;
/// values are the trial names of [`trials`]. Every rule must still match an accepted value, so
/// that the list stays true.
const ACCEPTED: &[(&str, &[&str], &str)] = &[
    // Any value of the type.
    ("*seed", &["0", "max"], "a seed is any u64"),
    ("*seeds[]", &["0", "max"], "a seed is any u64"),
    // Schedules where the largest value means "at the end only" or "never".
    ("*checkpoint_every", &["max"], "one checkpoint, at the end"),
    ("*eval_every", &["0", "max"], "0 never evaluates; past the total, once at the end"),
    ("*lr_decay_epochs", &["max"], "past the epochs: a constant rate"),
    ("*fit.patience", &["max"], "past the epochs: no early stop"),
    ("*curriculum.k1_iterations", &["0", "max"], "0: the full factor at once; max: never grows"),
    ("*curriculum.k2_iterations", &["0", "max"], "0: the full factor at once; max: never grows"),
    ("*exploration_hold", &["max"], "one draw per episode (it is redrawn at every start)"),
    ("*batch_size", &["max"], "clamped to the data: one full batch"),
    ("*target_update_interval", &["max"], "the target network stays at its initialisation"),
    // Optimiser and RL ranges that include 0 (PyTorch's, stable-baselines3's).
    ("*adam.beta1", &["0"], "PyTorch's [0, 1)"),
    ("*adam.beta2", &["0"], "PyTorch's [0, 1)"),
    ("*adam.weight_decay", &["0"], "no decay"),
    ("*gamma", &["0"], "a discount in [0, 1]"),
    ("*gae_lambda", &["0"], "GAE's lambda in [0, 1]"),
    ("*exploration_*", &["0"], "epsilon shares and values in [0, 1]"),
    ("*epsilon.linear.*", &["0"], "epsilon in [0, 1]; a 0-episode decay is a step"),
    ("*learning_starts", &["0"], "learning from the first step"),
    ("*cg_damping", &["0"], "no damping of the Fisher matrix"),
    ("*log_std_init", &["-1", "0"], "a log standard deviation, any sign"),
    ("*dqn.eval_episodes", &["0"], "accepted only where eval_every = 0 (never evaluates)"),
    // Coordinates, offsets and limits: any sign.
    ("*bounds.max[]", &["0"], "a pose bound, any sign"),
    ("*bounds.min[]", &["-1", "0"], "a pose bound, any sign"),
    ("*center[]", &["-1", "0"], "a position, any sign"),
    ("*camera.position[]", &["-1", "0"], "a position, any sign"),
    ("*camera.light[]", &["-1", "0"], "a direction component (the vector must not be 0)"),
    ("*home.*", &["-1", "0"], "a pose the arm reaches (checked by inverse kinematics)"),
    ("*boom_pivot_m[]", &["-1", "0"], "a position, any sign"),
    ("*cabin_box_m[]", &["-1", "0"], "a box corner, any sign (ordered)"),
    ("*ground_z_m", &["-1", "0"], "a height, any sign"),
    ("*joint_max[]", &["-1", "0"], "a joint limit, any sign (above joint_min)"),
    ("*joint_min[]", &["-1", "0"], "a joint limit, any sign (below joint_max)"),
    ("*initial_joints[]", &["-1", "0"], "a start inside the joint limits"),
    ("*commissioning.posture[]", &["-1", "0"], "a configuration the arm allows (checked)"),
    ("*excitation.fold_*", &["-1", "0"], "a joint angle in [-pi, pi], any sign"),
    ("*offset_rad", &["-1", "0"], "a linkage's angle offset, any sign"),
    ("*dig_site[]", &["-1", "0"], "an interval, any sign (ordered)"),
    ("*step_start[]", &["-1", "0"], "a position, any sign"),
    ("*base_height", &["-1", "0"], "a height, any sign"),
    ("*start_x", &["0"], "a position inside the dig site"),
    ("*arm_limits[]", &["-1", "0"], "an arm angle limit, any sign (ordered)"),
    ("*start_arms[]", &["0"], "an arm angle inside the limits"),
    ("*path.close_pitch", &["-1", "0"], "a pitch in [-pi, pi]"),
    ("*path.dig_pitch", &["-1", "0"], "a pitch in [-pi, pi]"),
    ("*path.close_rise", &["-1", "0"], "a rise, any sign"),
    ("*path.start_clearance", &["-1", "0"], "a height above the surface, any sign"),
    ("*path.*_length", &["0"], "a phase may be left out (lengths >= 0)"),
    ("*family.dig_pitch[]", &["-1", "0"], "a pitch range in [-pi, pi]"),
    (
        "*cost.weights[]",
        &["-1", "0"],
        "J is maximised: a weight of either sign, the paper's tracking and force weights negative",
    ),
    ("*cost.angle_weight", &["0"], "0: the pitch is not tracked"),
    ("*cost.tolerance", &["0"], "0: no tolerance band"),
    ("*cost.tolerance_scale", &["0"], "0: distances inside the band are free"),
    ("*cost.force_threshold", &["0"], "0: every force is penalised"),
    ("*family.*_length[]", &["0"], "a phase may be left out (lengths >= 0)"),
    ("*height_bins_cm[]", &["-1", "0"], "a bin edge, any sign"),
    // Temperatures in degrees Celsius and temperature laws.
    ("*temp_c", &["-1", "0"], "a temperature in degrees Celsius"),
    ("*oil_temp_range_c[]", &["-1", "0"], "a temperature in degrees Celsius"),
    ("*oil.*_exponent", &["-1", "0"], "a temperature law's exponent, any sign"),
    ("*viscosity_per_k", &["0"], "no temperature dependence"),
    // Rewards and signed speeds (direction).
    ("*rewards.*", &["-1", "0"], "a reward term, any sign"),
    ("*penalty_weight", &["0"], "no penalty"),
    ("*smoothness_weight", &["0"], "plain TRPO: no smoothness term"),
    ("*moving_goals.share", &["0"], "the paper's fixed goals only"),
    ("*moving_goals.hold_s", &["0"], "a goal that moves from the start"),
    ("*wheel_speed", &["-1", "0"], "a signed speed (direction)"),
    ("*drum_speed", &["-1", "0"], "a signed speed (direction)"),
    ("*drive_speed", &["-1", "0"], "a signed speed (direction)"),
    // 0 switches a part off or makes it ideal.
    ("*noise.*", &["0"], "no noise"),
    ("*jitter*", &["0"], "no jitter"),
    ("*restitution", &["0"], "no bounce"),
    ("*rocks.concave", &["0"], "convex rocks only"),
    ("*camera.ambient", &["0"], "no ambient light"),
    ("*actuators.*", &["0"], "an ideal actuator: no delay, dead zone or friction"),
    ("*sensors.*_resolution*", &["0"], "an exact sensor"),
    ("*margin*", &["0"], "no margin"),
    ("*power.*", &["0"], "a consumer that draws nothing"),
    ("*terrain.amplitude", &["0"], "a flat terrain"),
    ("*terrain.slope", &["0"], "a level terrain"),
    ("*repose_angle", &["0"], "regolith that flows flat"),
    ("*variation.*", &["0"], "the nominal machine"),
    ("*drum_soil.damping", &["0"], "an undamped drum-soil contact"),
    ("*drum_soil.friction", &["0"], "a frictionless drum body: the soil pushes, never drags"),
    ("*selection.from_step", &["0"], "every checkpoint's network a candidate"),
    ("*auto_dig_sweep.trials", &["0"], "auto dig at its own setpoint only"),
    ("*dyna.rounds", &["0"], "no refresh rounds"),
    ("*link_mass_kg[]", &["0"], "a massless link"),
    ("*sag_rpm_per_kw", &["0"], "an engine that holds its speed"),
    ("*cooling_w_per_k", &["0"], "no cooling"),
    ("*heat_fraction", &["0"], "no heating"),
    ("*excitation.*", &["0"], "that part of the excitation switched off"),
    ("*mix.*", &["0"], "a policy's share left out (not all 0)"),
    ("*p_follow", &["0"], "a probability"),
    ("*ik.*", &["0"], "a gain or filter switched off"),
    ("*auto_dig.*", &["0"], "a gain or deadband switched off"),
    ("*operator.*", &["0"], "an operator without delay, noise or band"),
    ("*trials.*", &["0"], "a method left out (not all 0)"),
    ("*split.test", &["0"], "no test split"),
    ("*split.validation", &["0"], "no validation split"),
    ("*floor_angle", &["0"], "a flat bucket floor"),
    ("*data.primitives", &["0"], "the approach's image only"),
    ("*step_hold_s", &["0"], "no hold before the step"),
    ("*settle_s", &["0"], "no settling"),
    ("*trench_depth_m", &["0"], "in the trench from the surface down"),
];

/// `path` with every array index dropped: `a[3].b` is `a[].b`.
fn without_indices(path: &str) -> String {
    let mut out = String::new();
    let mut in_index = false;
    for c in path.chars() {
        in_index = match c {
            '[' => true,
            ']' => false,
            _ => in_index,
        };
        if !in_index || c == '[' {
            out.push(c);
        }
    }
    out
}

/// `*` matches any run of characters.
fn glob(pattern: &str, text: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == text,
        Some((head, rest)) => {
            text.starts_with(head) && (head.len()..=text.len()).any(|i| glob(rest, &text[i..]))
        }
    }
}

/// The rule that accepts `value` at `path` (indices already written `[]`).
fn rule_for(path: &str, value: &str) -> Option<usize> {
    ACCEPTED.iter().position(|(pattern, values, _)| glob(pattern, path) && values.contains(&value))
}

#[test]
fn every_numeric_config_field_is_bounded() {
    let (mut fields, mut tried) = (0, 0);
    let mut accepted = BTreeSet::new();
    for (f, n, a) in [
        walk::<EgliM545>(Profile::Full),
        walk::<CloudRassor>(Profile::Full),
        walk::<ZhuRocks>(Profile::Full),
    ] {
        fields += f;
        tried += n;
        accepted.extend(a);
    }
    let mut used = vec![false; ACCEPTED.len()];
    let mut unexplained = Vec::new();
    for a in &accepted {
        let (field, value) = a.split_once(" = ").unwrap();
        let path = field.split_once(' ').unwrap().1;
        let normalised = without_indices(path);
        match rule_for(&normalised, value) {
            Some(i) => used[i] = true,
            None => unexplained.push(a.clone()),
        }
    }
    println!(
        "{fields} numeric fields, {tried} (field, value) pairs tried; {} accepted",
        accepted.len()
    );
    assert!(tried > 3000, "the walk found {tried} pairs: the schema walk is broken");
    assert!(
        unexplained.is_empty(),
        "values accepted without a bound or a rule in ACCEPTED:\n{}",
        unexplained.join("\n")
    );
    let stale: Vec<&str> =
        ACCEPTED.iter().zip(&used).filter(|(_, u)| !**u).map(|(r, _)| r.0).collect();
    assert!(stale.is_empty(), "rules that accept nothing any more: {stale:?}");
}

#[test]
fn the_glob_matches_runs_of_characters() {
    assert!(glob("*seed", "collect.seed"));
    assert!(glob("*seed", "evaluate.first_seed"));
    assert!(!glob("*seed", "collect.seeds[]"));
    assert!(glob("*oil.*_exponent", "collect.machine.oil.flow_exponent"));
    assert!(!glob("*oil.*_exponent", "collect.machine.oil.reference_temp_c"));
    assert_eq!(without_indices("a.b[12].c[3]"), "a.b[].c[]");
}

/// The config files shipped beside the profiles (`xtask/configs/<paper>-*.toml`) resolve and
/// validate for their paper.
#[test]
fn the_shipped_config_files_are_valid() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        fn check<P: Paper>(path: &std::path::Path) {
            let config: P::Config = profile::resolve(Source::File(path), &[], None).unwrap();
            P::validate(&config).unwrap();
        }
        if name.starts_with(ZhuRocks::NAME) {
            check::<ZhuRocks>(&path);
        } else if name.starts_with(EgliM545::NAME) {
            check::<EgliM545>(&path);
        } else if name.starts_with(CloudRassor::NAME) {
            check::<CloudRassor>(&path);
        } else {
            panic!("{name}: a config file is named after its paper");
        }
        checked += 1;
    }
    assert!(checked >= 1, "no config files in {}", dir.display());
}
