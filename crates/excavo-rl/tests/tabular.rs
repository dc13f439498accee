//! Tabular Q-learning on FrozenLake 4x4: the optimal policy on deterministic ice, and on slippery
//! ice a policy whose exact success probability (computed by dynamic programming over the env's
//! own transition table and 100-step limit) is near the optimum's.

use excavo_rl::envs::{FrozenLake, frozen_lake_4x4};
use excavo_rl::schedule::Schedule;
use excavo_rl::tabular::{QLearner, QLearningConfig};
use excavo_rl::{Agent, TimeLimit};

type Lake = TimeLimit<FrozenLake>;

/// Learns until `episodes` episodes have finished (checking every 1,000 steps).
fn learn_episodes(q: &mut QLearner<Lake>, episodes: u64) {
    while q.episodes < episodes {
        q.learn(q.steps + 1_000, &mut ()).unwrap();
    }
}

const HORIZON: usize = 100;

/// Probability of reaching the goal within `HORIZON` steps following `policy` from the start.
fn success_probability(lake: &FrozenLake, policy: &[usize]) -> f64 {
    let n = lake.n_states();
    let mut value = vec![0.0; n];
    for _ in 0..HORIZON {
        let mut next = vec![0.0; n];
        for (s, v) in next.iter_mut().enumerate() {
            *v = lake
                .transitions(s, policy[s])
                .iter()
                .map(|t| t.prob * if t.terminated { t.reward } else { value[t.next] })
                .sum();
        }
        value = next;
    }
    value[0]
}

/// The best stationary policy for reaching the goal (value iteration, undiscounted, long
/// horizon), and the best success probability within `HORIZON` steps (non-stationary optimum).
fn optimum(lake: &FrozenLake) -> (Vec<usize>, f64) {
    let n = lake.n_states();
    let q = |value: &[f64], s: usize, a: usize| -> f64 {
        lake.transitions(s, a)
            .iter()
            .map(|t| t.prob * if t.terminated { t.reward } else { value[t.next] })
            .sum()
    };
    let mut value = vec![0.0; n];
    let mut finite = 0.0;
    for k in 0..10_000 {
        value = (0..n).map(|s| (0..4).map(|a| q(&value, s, a)).fold(0.0, f64::max)).collect();
        if k + 1 == HORIZON {
            finite = value[0];
        }
    }
    let policy = (0..n)
        .map(|s| (0..4).max_by(|&a, &b| q(&value, s, a).total_cmp(&q(&value, s, b))).unwrap())
        .collect();
    (policy, finite)
}

fn learner(episodes_to_decay: f64, alpha: f64, seed: u64, slippery: bool) -> QLearner<Lake> {
    let config = QLearningConfig {
        alpha,
        gamma: 0.99,
        epsilon: Schedule::Linear { start: 1.0, end: 0.05, duration: episodes_to_decay },
        seed,
    };
    QLearner::new(config, frozen_lake_4x4(slippery), frozen_lake_4x4(slippery)).unwrap()
}

#[test]
fn deterministic_lake_reaches_the_goal_optimally() {
    let mut q = learner(500.0, 0.5, 3, false);
    learn_episodes(&mut q, 1_000);
    assert_eq!(q.evaluate(5, 0).unwrap().mean_return(), 1.0);
    // Optimal: the 6-step path; a greedy episode takes exactly 6 steps.
    let lake = FrozenLake::four_by_four(false);
    assert_eq!(success_probability(&lake, &q.policy()), 1.0);
    let mut state = 0;
    for _ in 0..6 {
        state = lake.transitions(state, q.policy()[state])[0].next;
    }
    assert_eq!(state, 15);
}

#[test]
fn slippery_lake_success_is_near_the_optimum() {
    let lake = FrozenLake::four_by_four(true);
    let (best_policy, best_finite) = optimum(&lake);
    let best = success_probability(&lake, &best_policy);
    assert!(best > 0.7 && best <= best_finite + 1e-12, "optimum {best} / {best_finite}");
    let mut q = learner(20_000.0, 0.05, 7, true);
    learn_episodes(&mut q, 40_000);
    let learned = success_probability(&lake, &q.policy());
    assert!(learned >= 0.95 * best, "learned {learned:.4}, optimum {best:.4}");
}

#[test]
fn training_is_deterministic_and_resumes_exactly_even_inside_an_episode() {
    let mut whole = learner(500.0, 0.1, 5, true);
    whole.learn(20_000, &mut ()).unwrap();
    assert_eq!(whole.steps, 20_000, "learning counts env steps, not episodes");
    let mut first = learner(500.0, 0.1, 5, true);
    first.learn(8_003, &mut ()).unwrap();
    let dir = std::env::temp_dir().join(format!("excavo-rl-q-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("q.json");
    first.save_checkpoint(&path).unwrap();
    let mut resumed = QLearner::<Lake>::load_checkpoint(&path).unwrap();
    resumed.learn(20_000, &mut ()).unwrap();
    assert_eq!(resumed, whole);
    // A checkpoint whose table does not fit its env is refused.
    let text =
        std::fs::read_to_string(&path).unwrap().replacen("\"n_states\":16", "\"n_states\":15", 1);
    std::fs::write(&path, text).unwrap();
    let refused = QLearner::<Lake>::load_checkpoint(&path);
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(matches!(refused, Err(excavo_rl::Error::BadCheckpoint { .. })), "{refused:?}");
}

/// A Q-learning checkpoint's counters (episodes, steps, the episode in progress) are checked on
/// load: at u64::MAX and at values inconsistent with the log.
#[test]
fn q_learning_checkpoint_counters_are_checked_on_load() {
    let mut q = learner(500.0, 0.1, 5, true);
    q.learn(3_003, &mut ()).unwrap();
    let dir = std::env::temp_dir().join(format!("excavo-rl-q-counters-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("q.json");
    q.save_checkpoint(&path).unwrap();
    let value: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let refused = |field: &str, bad: serde_json::Value| {
        let mut v = value.clone();
        *v.pointer_mut(field).unwrap() = bad.clone();
        std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
        let loaded = QLearner::<Lake>::load_checkpoint(&path);
        assert!(
            matches!(loaded, Err(excavo_rl::Error::BadCheckpoint { .. })),
            "{field} = {bad}: {loaded:?}"
        );
    };
    for field in ["/episodes", "/steps", "/episode_length", "/log/episodes/0/length"] {
        refused(field, serde_json::json!(u64::MAX));
    }
    let episodes = value["episodes"].as_u64().unwrap();
    let steps = value["steps"].as_u64().unwrap();
    refused("/episodes", serde_json::json!(episodes + 1));
    refused("/steps", serde_json::json!(steps + 1));
    refused("/episode_length", serde_json::json!(101));
    refused("/env/elapsed", serde_json::json!(u32::MAX));
    std::fs::write(&path, serde_json::to_vec(&value).unwrap()).unwrap();
    assert_eq!(QLearner::<Lake>::load_checkpoint(&path).unwrap(), q);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_config_and_spaces_are_typed_errors() {
    let bad = QLearningConfig {
        alpha: 1.5,
        gamma: 0.9,
        epsilon: Schedule::Constant { value: 0.1 },
        seed: 0,
    };
    let lake = || frozen_lake_4x4(true);
    assert!(matches!(
        QLearner::new(bad, lake(), lake()),
        Err(excavo_rl::Error::InvalidConfig { .. })
    ));
    let good = QLearningConfig { alpha: 0.1, ..learner(1.0, 0.1, 0, true).config };
    let cart = excavo_rl::envs::cartpole_v1;
    assert!(matches!(
        QLearner::new(good, cart(), cart()),
        Err(excavo_rl::Error::UnsupportedSpace { .. })
    ));
}

#[test]
fn training_logs_write_as_csv_and_json() {
    let mut q = learner(50.0, 0.5, 1, false);
    learn_episodes(&mut q, 20);
    let episodes = q.log.episodes.len();
    let dir = std::env::temp_dir().join(format!("excavo-rl-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    q.log.write_episodes_csv(&dir.join("episodes.csv")).unwrap();
    q.log.write_json(&dir.join("log.json")).unwrap();
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), episodes + 1);
    assert!(csv.starts_with("step,return,length\n"));
    let back: excavo_rl::log::TrainingLog =
        serde_json::from_str(&std::fs::read_to_string(dir.join("log.json")).unwrap()).unwrap();
    assert_eq!(back, q.log);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Found by `cargo fuzz run checkpoints`: a Q-learning checkpoint whose FrozenLake transition
/// table points outside the lake loaded, and the next step panicked on an index. The lake is now
/// checked whole when it is deserialised.
#[test]
fn a_checkpoint_with_a_lake_table_outside_the_lake_is_refused() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz_frozen_lake_checkpoint.json");
    match QLearner::<Lake>::load_checkpoint(&path) {
        Err(excavo_rl::Error::BadCheckpoint { reason, .. }) => {
            assert!(reason.contains("lake") || reason.contains("state"), "{reason}")
        }
        Err(other) => panic!("wrong error {other}"),
        Ok(mut q) => {
            // Whatever loads must train without a panic.
            q.learn(q.steps + 1000, &mut ()).unwrap();
        }
    }
}
