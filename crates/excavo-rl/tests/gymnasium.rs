//! excavo-rl's envs against trajectories recorded from Gymnasium (`tests/gymnasium/gen_reference.py`,
//! versions in its `requirements.txt`).
//!
//! Every recorded step is checked from Gymnasium's float64 state before it: the state after it to
//! 1e-12 relative, the observation to f32 rounding, reward and end flags exactly (rewards to 1e-12
//! where they are not integral). NumPy's and the system libm's `sin`/`cos` may differ in the last
//! bit, and CartPole under a balancing controller amplifies that to 1e-3 within 400 steps, so
//! free-running replays are checked over their first 100 steps only.

use excavo_rl::envs::{self, FrozenLake};
use excavo_rl::{Env, Step};
use serde::Deserialize;

#[derive(Deserialize)]
struct Reference {
    episodes: Vec<Episode>,
    frozen_lake: LakeTables,
}

/// `table[state][action]`: `(prob, next, reward, terminated)` outcomes.
type LakeTable = Vec<Vec<Vec<(f64, usize, f64, bool)>>>;

#[derive(Deserialize)]
struct LakeTables {
    slippery: LakeTable,
    deterministic: LakeTable,
}

#[derive(Deserialize)]
struct Episode {
    env: String,
    initial_state: Vec<f64>,
    steps: Vec<RefStep>,
}

const FREE_RUNNING_STEPS: usize = 100;

#[derive(Deserialize)]
#[serde(untagged)]
enum RefAction {
    Discrete(usize),
    Continuous(Vec<f32>),
}

#[derive(Deserialize)]
struct RefStep {
    state: Vec<f64>,
    action: RefAction,
    obs: Vec<f64>,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

fn reference() -> Reference {
    let text = include_str!("gymnasium/reference.json");
    serde_json::from_str(text).unwrap()
}

fn compare(label: &str, i: usize, ours: &Step, theirs: &RefStep, obs_tol: f64) {
    assert_eq!(ours.obs.len(), theirs.obs.len(), "{label} step {i}");
    for (a, b) in ours.obs.iter().zip(&theirs.obs) {
        let (a, b) = (f64::from(*a), *b);
        assert!((a - b).abs() <= obs_tol * (1e-6 + b.abs()), "{label} step {i}: obs {a} vs {b}");
    }
    assert!(
        (ours.reward - theirs.reward).abs() <= 1e-12 * (1.0 + theirs.reward.abs()),
        "{label} step {i}: reward {} vs {}",
        ours.reward,
        theirs.reward
    );
    assert_eq!(ours.terminated, theirs.terminated, "{label} step {i}: terminated");
    assert_eq!(ours.truncated, theirs.truncated, "{label} step {i}: truncated");
}

fn close(label: &str, i: usize, ours: &[f64], theirs: &[f64]) {
    for (a, b) in ours.iter().zip(theirs) {
        assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{label} step {i}: state {a} vs {b}");
    }
}

fn discrete(a: &RefAction) -> usize {
    match a {
        RefAction::Discrete(a) => *a,
        RefAction::Continuous(_) => panic!("expected a discrete action"),
    }
}

fn continuous(a: &RefAction) -> &[f32] {
    match a {
        RefAction::Continuous(a) => a,
        RefAction::Discrete(_) => panic!("expected a continuous action"),
    }
}

/// An env under test: set the physical state, step, read the state back.
trait Replayable {
    fn make() -> Self;
    fn set(&mut self, state: &[f64]);
    fn get(&self) -> Vec<f64>;
    fn act(&mut self, action: &RefAction) -> Step;
}

macro_rules! replayable {
    ($ty:ty, $make:expr, $n:literal, $act:expr) => {
        impl Replayable for $ty {
            fn make() -> Self {
                let mut env = $make;
                env.reset(Some(0)).unwrap();
                env
            }
            fn set(&mut self, s: &[f64]) {
                let state: [f64; $n] = s.try_into().unwrap();
                self.inner.set_state(state);
            }
            fn get(&self) -> Vec<f64> {
                self.inner.state().unwrap().to_vec()
            }
            fn act(&mut self, a: &RefAction) -> Step {
                ($act)(self, a)
            }
        }
    };
}

type Cart = excavo_rl::TimeLimit<envs::CartPole>;
type Pend = excavo_rl::TimeLimit<envs::Pendulum>;
type Car = excavo_rl::TimeLimit<envs::MountainCar>;
replayable!(Cart, envs::cartpole_v1(), 4, |e: &mut Cart, a| e.step(&discrete(a)).unwrap());
replayable!(Pend, envs::pendulum_v1(), 2, |e: &mut Pend, a| e.step(continuous(a)).unwrap());
replayable!(Car, envs::mountain_car_v0(), 2, |e: &mut Car, a| e.step(&discrete(a)).unwrap());

fn check_episode<E: Replayable>(ep: &Episode) {
    // Step by step from Gymnasium's states.
    let mut env = E::make();
    let mut before = ep.initial_state.clone();
    for (i, s) in ep.steps.iter().enumerate() {
        env.set(&before);
        let ours = env.act(&s.action);
        compare(&ep.env, i, &ours, s, 1e-7);
        close(&ep.env, i, &env.get(), &s.state);
        before = s.state.clone();
    }
    // Free-running from the initial state.
    let mut env = E::make();
    env.set(&ep.initial_state);
    for (i, s) in ep.steps.iter().take(FREE_RUNNING_STEPS).enumerate() {
        let ours = env.act(&s.action);
        compare(&ep.env, i, &ours, s, 1e-5);
    }
}

#[test]
fn classic_control_reproduces_gymnasium() {
    let reference = reference();
    let mut seen = std::collections::BTreeSet::new();
    for ep in &reference.episodes {
        seen.insert(ep.env.as_str());
        match ep.env.as_str() {
            "CartPole-v1" => check_episode::<Cart>(ep),
            "Pendulum-v1" => check_episode::<Pend>(ep),
            "MountainCar-v0" => check_episode::<Car>(ep),
            "FrozenLake-v1" => {
                let mut env = envs::frozen_lake_4x4(false);
                env.reset(Some(0)).unwrap();
                for (i, s) in ep.steps.iter().enumerate() {
                    let ours = env.step(&discrete(&s.action)).unwrap();
                    compare(&ep.env, i, &ours, s, 0.0);
                }
            }
            other => panic!("no excavo env for {other}"),
        }
    }
    assert_eq!(seen.len(), 4, "every env has a reference: {seen:?}");
}

#[test]
fn frozen_lake_transition_tables_match_gymnasium() {
    let reference = reference();
    for (slippery, table) in
        [(true, &reference.frozen_lake.slippery), (false, &reference.frozen_lake.deterministic)]
    {
        let lake = FrozenLake::four_by_four(slippery);
        for (s, actions) in table.iter().enumerate() {
            for (a, outcomes) in actions.iter().enumerate() {
                let ours = lake.transitions(s, a);
                assert_eq!(ours.len(), outcomes.len(), "state {s} action {a}");
                for (t, &(p, next, r, done)) in ours.iter().zip(outcomes) {
                    assert!((t.prob - p).abs() < 1e-15, "state {s} action {a}");
                    assert_eq!(
                        (t.next, t.reward, t.terminated),
                        (next, r, done),
                        "state {s} action {a}"
                    );
                }
            }
        }
    }
}

#[test]
fn out_of_range_actions_are_typed_errors() {
    let mut cart = envs::cartpole_v1();
    assert!(matches!(cart.step(&0), Err(excavo_rl::Error::NotReset { .. })));
    cart.reset(Some(0)).unwrap();
    assert!(matches!(cart.step(&2), Err(excavo_rl::Error::InvalidAction { .. })));
    let mut pendulum = envs::pendulum_v1();
    pendulum.reset(Some(0)).unwrap();
    assert!(matches!(pendulum.step(&[f32::NAN]), Err(excavo_rl::Error::InvalidAction { .. })));
    assert!(matches!(pendulum.step(&[0.0, 1.0]), Err(excavo_rl::Error::InvalidAction { .. })));
}

#[test]
fn resets_are_deterministic_for_a_seed() {
    let mut a = envs::pendulum_v1();
    let mut b = envs::pendulum_v1();
    assert_eq!(a.reset(Some(11)).unwrap().0, b.reset(Some(11)).unwrap().0);
    assert_ne!(a.reset(None).unwrap().0, a.reset(Some(11)).unwrap().0);
}
