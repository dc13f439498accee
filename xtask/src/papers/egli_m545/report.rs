//! egli-m545's report sections beyond the dataset and Table II: the open-loop rollout (Fig. 6),
//! the policy's learning curves, deployment (Figs. 7-8, Table IV, the sim-to-real gap), and the
//! Dyna refresh rounds beyond the paper.

use std::collections::BTreeMap;

use excavo_rl::tasks::m545_actuator::ActuatorReport;
use excavo_rl::tasks::m545_dyna::DynaReport;
use excavo_rl::tasks::m545_policy::{PolicyReport, ReachEvaluation};
use excavo_rl::tasks::m545_sim::OpenLoopRollout;
use excavo_rl::tasks::m545_tracking::{ControllerRuns, Deployment, TrackingReport};
use excavo_sim::hydraulic::tracking::{
    PUSH_SETPOINT, PUSH_WINDOW_S, SETTLING_BAND_M, TrackingMetrics, TrackingTrace, held_share,
};

use super::{Config, HOLDS_STILL_M, JOINTS};
use crate::figures::{self, Chart, Series};
use crate::papers::{PaperName, numbers};
use crate::pipeline::RunView;
use crate::report::{Ours, Row, Section};
use crate::stats::mean_stat;

/// A reaching policy ends at least this share of its episodes within 10 cm of the goal (#24's
/// target; the paper shows no training result).
const REACHED_SHARE: f64 = 80.0;

/// A policy whose six-circle |e|avg in the learned simulator is below this tracks there.
const SIM_TRACKING_M: f64 = 0.2;

/// A controller whose contact never reaches this speed (m/s) on any circle has not moved.
const MOVED_M_S: f64 = 0.01;

/// "1 seed", "4 seeds".
fn seeds(n: usize) -> String {
    if n == 1 { "1 seed".into() } else { format!("{n} seeds") }
}

fn value(v: f64) -> Ours {
    Ours::Value { value: v }
}

fn read_json<T: serde::de::DeserializeOwned>(
    view: &RunView<'_, Config>,
    stage: &str,
    file: &str,
) -> anyhow::Result<T> {
    let path = view.stage_dir(stage)?.join(file);
    let bytes = std::fs::read(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(serde_json::from_slice(&bytes)?)
}

/// Fig. 6: the model rolled forward on its own predictions against the machine.
pub(super) fn rollout_section(
    view: &RunView<'_, Config>,
    section: &mut Section,
) -> anyhow::Result<()> {
    let r: ActuatorReport = view.summary("train-actuator")?;
    let trace: OpenLoopRollout = read_json(view, "train-actuator", "rollout.json")?;
    let s = &r.rollout;
    section.heading("Open-loop rollout of the actuator model (Fig. 6)");
    section.text(format!(
        "From the recorded state at t = {:.1} s (the first held-out test block), the model gets the \
         recorded setpoints, engine speed and oil temperature and is rolled forward {:.1} s on its \
         own predicted velocities and positions; the machine's recording beside it.",
        s.start_s, s.duration_s
    ));
    let mut rows = Vec::new();
    for (j, joint) in JOINTS.iter().enumerate() {
        let unit = if j == 2 { "mm" } else { "mrad" };
        rows.push(Row::new(
            format!("{joint}: position RMSE"),
            unit,
            value(1e3 * s.position_rmse[j]),
        ));
        rows.push(Row::new(
            format!("{joint}: position error at the end"),
            unit,
            value(1e3 * s.final_position_error[j]),
        ));
        rows.push(Row::new(
            format!("{joint}: machine's travel in the rollout"),
            unit,
            value(1e3 * s.machine_travel[j]),
        ));
    }
    section.table("rollout", "Table: open-loop rollout errors (cf. Fig. 6).", rows);
    let dir = view.figures_dir()?;
    for (j, joint) in JOINTS.iter().enumerate() {
        let line = |name: &str, colour: usize, data: &[[f64; 4]]| Series {
            name: name.into(),
            colour,
            points: trace.time_s.iter().zip(data).map(|(t, q)| (*t, q[j])).collect(),
            band: None,
        };
        let file = figures::render(
            &dir,
            &format!("rollout_{joint}"),
            &Chart::Lines {
                title: format!("Open-loop rollout: {joint}"),
                x_label: "time (s)".into(),
                y_label: if j == 2 { "position (m)".into() } else { "position (rad)".into() },
                series: vec![
                    line("machine", 0, &trace.machine_pos),
                    line("model (own predictions)", 1, &trace.model_pos),
                ],
            },
        )?;
        section.figure(
            format!("figures/{file}"),
            format!("{joint}: model against machine, same setpoints (Fig. 6)."),
        );
    }
    // Over every window of the test blocks (the first alone where a run predates them).
    let windows: Vec<[f64; 4]> = if s.windows_end_error_share.is_empty() {
        vec![std::array::from_fn(|j| s.final_position_error[j] / s.machine_travel[j].max(1e-9))]
    } else {
        s.windows_end_error_share.clone()
    };
    let mut rows = Vec::new();
    let (mut means, mut lowers, mut uppers) = ([0.0; 4], [0.0; 4], [0.0; 4]);
    for (j, joint) in JOINTS.iter().enumerate() {
        let shares: Vec<f64> = windows.iter().map(|w| 100.0 * w[j]).collect();
        if let Some(stat) = crate::stats::mean_stat(&shares) {
            (means[j], lowers[j], uppers[j]) = (stat.mean, stat.ci95[0], stat.ci95[1]);
            rows.push(Row::new(
                format!("{joint}: end error / travel over the test windows"),
                "%",
                Ours::Mean(stat),
            ));
        }
    }
    section.table(
        "rollout_windows",
        format!(
            "Table: the same rollout from every {:.1} s window of the test blocks, back to back \
             ({} windows): the end error as a share of the machine's travel in the window.",
            s.duration_s,
            windows.len()
        ),
        rows,
    );
    let worst = means.iter().copied().fold(0.0, f64::max);
    let upper = uppers.iter().copied().fold(0.0, f64::max);
    // Holds when every joint's interval lies below 20 %, fails when one's lies above it.
    let holds = if upper < 20.0 {
        Some(true)
    } else if lowers.iter().any(|l| *l >= 20.0) {
        Some(false)
    } else {
        None
    };
    section.claim(
        "the accumulated error of the rollout is small over a large range of motion (Fig. 6)",
        holds,
        format!(
            "over {} windows of {:.1} s the mean end error is at most {:.0} % of the joint's \
             travel (threshold 20 %; per joint {:.0} / {:.0} / {:.0} / {:.0} %, the largest \
             upper 95 % bound {:.0} %)",
            windows.len(),
            s.duration_s,
            worst,
            means[0],
            means[1],
            means[2],
            means[3],
            upper
        ),
    );
    Ok(())
}

/// The policy's training: learning curves and reaching in the learned simulator.
pub(super) fn policy_section(
    view: &RunView<'_, Config>,
    section: &mut Section,
) -> anyhow::Result<()> {
    let r: PolicyReport = view.summary("train-policy")?;
    let c = &view.config.train_policy;
    section.heading("Policy training in the learned simulator (Sec. III-D)");
    section.text(format!(
        "TRPO + GAE, policy and value MLPs {:?} ReLU, gamma {}, rollouts of {} steps ({} arms \
         stepping together), {} steps per seed ({} iterations); the curriculum k_c1, k_c2 from 1 to {} over {} and {} iterations; \
         episodes of {} s at 10 Hz over the actuator model at 100 Hz, goals at most {} m from the \
         start{}; noise as the paper's; exploration std starting at {:.3}, each draw held {} agent \
         steps; {}. Seeds: {:?}. Reaching is measured afterwards with the mean \
         action, without noise, at the final curriculum, over {} episodes per seed.",
        c.trpo.hidden,
        c.trpo.gamma,
        c.trpo.n_steps * c.trpo.n_envs,
        c.trpo.n_envs,
        c.trpo.total_steps,
        c.trpo.total_steps.div_ceil((c.trpo.n_steps * c.trpo.n_envs) as u64),
        c.reach.curriculum.k_max,
        c.reach.curriculum.k1_iterations,
        c.reach.curriculum.k2_iterations,
        c.reach.episode_s,
        c.reach.max_goal_distance_m,
        moving_goals_text(&c.reach.moving_goals),
        f64::from(c.trpo.log_std_init).exp(),
        c.trpo.exploration_hold,
        smoothness_text(c),
        c.seeds,
        c.eval_episodes,
    ));
    let dists: Vec<f64> = r.runs.iter().map(|x| x.reach.mean_final_distance_m).collect();
    let within: Vec<f64> = r
        .runs
        .iter()
        .map(|x| 100.0 * x.reach.within_10cm as f64 / x.reach.episodes.max(1) as f64)
        .collect();
    let term: Vec<f64> = r
        .runs
        .iter()
        .map(|x| 100.0 * x.reach.terminated as f64 / x.reach.episodes.max(1) as f64)
        .collect();
    // Summaries written before these were measured have none.
    let closest: Vec<f64> = r.runs.iter().filter_map(|x| x.reach.mean_closest_m).collect();
    let start: Vec<f64> = r.runs.iter().filter_map(|x| x.reach.mean_start_distance_m).collect();
    let setpoint: Vec<f64> = r.runs.iter().filter_map(|x| x.reach.final_setpoint).collect();
    let stat =
        |v: &[f64]| mean_stat(v).map_or(Ours::Text { text: "not measured".into() }, Ours::Mean);
    let rows = vec![
        Row::new(
            "mean distance to the goal at the episode's start: holding still (per-seed means)",
            "m",
            stat(&start),
        ),
        Row::new(
            "mean distance to the goal at the episode's end (per-seed means)",
            "m",
            stat(&dists),
        ),
        Row::new("episodes ending within 10 cm of the goal", "%", stat(&within)),
        Row::new("episodes ended by a limit or collision", "%", stat(&term)),
        Row::new("closest approach to the goal (per-seed means)", "m", stat(&closest)),
        Row::new(
            "largest valve setpoint |u| over the episode's last 2 s (per-seed means)",
            "",
            stat(&setpoint),
        ),
    ];
    section.table("policy", "Table: reaching in the learned simulator after training.", rows);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (mean_dist, share) = (mean(&dists), mean(&within));
    let stds: Vec<f64> =
        r.runs.iter().filter_map(|x| x.curve.last().and_then(|p| p.policy_std)).collect();
    // Only what the run measured: the exploration's end and, where the policies fail, how
    // far the simulator they trained in moves on its own (the holding-still table).
    let why = if share >= REACHED_SHARE {
        String::new()
    } else {
        let rest: Option<TrackingReport> = view.summary("evaluate").ok();
        // The simulator's own drift, only where it is large enough to explain anything.
        let drift = rest
            .map(|t| 100.0 * mean(&t.rest.learned_sim_m))
            .filter(|cm| *cm > 100.0 * HOLDS_STILL_M)
            .map(|cm| {
                format!(
                    "; with every setpoint zero that simulator moves the contact {cm:.0} cm on \
                     average (the holding-still table)"
                )
            })
            .unwrap_or_default();
        let approach = if closest.is_empty() || setpoint.is_empty() {
            String::new()
        } else {
            format!(
                "; on the way it comes within {:.2} m of the goal on average, and over the last \
                 2 s its largest setpoint is {:.2} on average (1 = a valve fully open)",
                mean(&closest),
                mean(&setpoint),
            )
        };
        format!(
            "{approach}; the policies' standard deviation ended at {:.3} (mean over seeds){drift}",
            mean(&stds)
        )
    };
    section.claim(
        "TRPO learns to reach the goal in the learned simulator (Sec. III-D; ours: the paper shows no training result)",
        Some(share >= REACHED_SHARE),
        format!(
            "the mean-action policy ends {share:.0} % of its episodes within 10 cm of the goal \
             over {} (holds from {REACHED_SHARE:.0} %), {mean_dist:.2} m from it on average; \
             {:.0} % of its episodes end by a limit or collision{why}",
            seeds(dists.len()),
            mean(&term)
        ),
    );
    let dir = view.figures_dir()?;
    let series = r
        .runs
        .iter()
        .enumerate()
        .map(|(i, run)| Series {
            name: format!("seed {}", run.seed),
            colour: i,
            points: run
                .curve
                .iter()
                .filter_map(|p| p.eval_return.map(|v| (p.step as f64, v)))
                .collect(),
            band: None,
        })
        .collect();
    let file = figures::render(
        &dir,
        "policy_learning_curve",
        &Chart::Lines {
            title: "TRPO in the learned simulator".into(),
            x_label: "env steps".into(),
            y_label: "mean-action evaluation return (k = 1)".into(),
            series,
        },
    )?;
    section.figure(
        format!("figures/{file}"),
        "Evaluation return of the mean action over training (the evaluation env keeps k_c1 = k_c2 = 1, so the curve is comparable across the curriculum).",
    );
    Ok(())
}

/// Whether a controller moved: its fastest contact speed, averaged over the circles, reaches
/// [`MOVED_M_S`].
fn moved(r: &ControllerRuns) -> bool {
    r.mean.v_max_m_s >= MOVED_M_S
}

/// A run's time shift and what is left at it, where the contact moved: a still contact aligns
/// with no shift of a moving target.
fn moved_lag(r: &ControllerRuns) -> Option<(f64, f64)> {
    r.lag.filter(|_| moved(r))
}

/// Per joint, the share of the steps pushed for a second beyond the breakaway after which the
/// joint stood still, pooled over `runs` (the machine holds none; a learned simulator's model
/// may): "boom 0 % of 1377, dipper 40 % of 5699, ...".
fn held_while_pushed(runs: &[&ControllerRuns]) -> Ours {
    let (mut held, mut pushed) = ([0u64; 4], [0u64; 4]);
    for r in runs {
        for j in 0..4 {
            held[j] += r.held_while_pushed.0[j];
            pushed[j] += r.held_while_pushed.1[j];
        }
    }
    if pushed.iter().all(|p| *p == 0) {
        return Ours::Text { text: "- (no joint pushed that long)".into() };
    }
    let text = (0..4)
        .map(|j| match held_share(&held, &pushed)[j] {
            Some(share) => format!("{} {:.0} % of {}", JOINTS[j], 100.0 * share, pushed[j]),
            None => format!("{} never pushed", JOINTS[j]),
        })
        .collect::<Vec<_>>()
        .join(", ");
    Ours::Text { text }
}

fn runs_rows(
    prefix: &str,
    runs: &[&ControllerRuns],
    paper_key: Option<&str>,
) -> anyhow::Result<Vec<Row>> {
    let paper = numbers(PaperName::EgliM545)?;
    let stat = |f: fn(&ControllerRuns) -> Option<f64>| {
        let v: Vec<f64> = runs.iter().filter_map(|r| f(r)).collect();
        mean_stat(&v).map_or(Ours::Text { text: "- (never moved)".into() }, Ours::Mean)
    };
    let mut rows = vec![
        Row::new(format!("{prefix}: |e|avg"), "cm", stat(|r| Some(100.0 * r.mean.e_avg_m))),
        Row::new(format!("{prefix}: |e|max"), "cm", stat(|r| Some(100.0 * r.mean.e_max_m))),
        Row::new(format!("{prefix}: |v|max"), "cm/s", stat(|r| Some(100.0 * r.mean.v_max_m_s))),
        Row::new(format!("{prefix}: rho"), "s", stat(|r| r.mean.rho_s)),
        // Ours: how much of the error is dither and how much lag.
        Row::new(
            format!("{prefix}: setpoint reversals (ours)"),
            "per s and joint",
            stat(|r| r.setpoint_reversals_per_s),
        ),
        Row::new(
            format!("{prefix}: time shift that best aligns contact and target (ours)"),
            "s",
            stat(|r| moved_lag(r).map(|l| l.0)),
        ),
        Row::new(
            format!("{prefix}: |e|avg at that shift (ours)"),
            "cm",
            stat(|r| moved_lag(r).map(|l| 100.0 * l.1)),
        ),
        Row::new(
            format!(
                "{prefix}: joints standing still after setpoints beyond {PUSH_SETPOINT} one way \
                 for {PUSH_WINDOW_S} s (ours; the machine's valves move every one)"
            ),
            "% of such steps",
            held_while_pushed(runs),
        ),
    ];
    if let Some(key) = paper_key {
        for (row, field) in rows.iter_mut().zip(["e_avg_cm", "e_max_cm", "v_max_cm_s", "rho_s"]) {
            row.paper = Some(paper.get(&format!("table4.{key}.{field}"))?);
        }
    }
    Ok(rows)
}

/// Deployment: Table IV, the step, the sim-to-real gap, Figs. 7-8.
pub(super) fn tracking_section(
    view: &RunView<'_, Config>,
    section: &mut Section,
) -> anyhow::Result<()> {
    let r: TrackingReport = view.summary("evaluate")?;
    let c = &view.config.evaluate;
    section.heading("Deployment on the machine (Sec. IV, Table IV)");
    section.text(format!(
        "The policies, trained only in the learned simulator, run at 100 Hz on a fresh variant of \
         the ground-truth M545 (variant seed {}, geometry spread {}, hydraulics spread {}; the data \
         came from the nominal machine), their observations built from its sensors. The IK \
         baseline has the variant's geometry and cylinder-joint conversion, PI loops on cylinder \
         speed and a feed-forward table commissioned on the variant with constant setpoints per \
         joint and direction (onset delays {:?} samples at 100 Hz), and is given the spline's \
         velocities. Six circles of radius 0.5 m at a mean speed of 0.1 m/s (peak 0.1875 m/s), \
         each after a 2 s hold at its start; errors on the true contact point. Learned rows: mean \
         over policy seeds of each seed's six-circle average, with the seeds' 95 % interval.",
        c.variant_seed, c.variation.geometry, c.variation.hydraulics, r.table_delays
    ));
    let learned: Vec<&ControllerRuns> = r.learned.iter().collect();
    let sim: Vec<&ControllerRuns> = r.learned_sim.iter().collect();
    let mut rows = runs_rows("learned, on the machine", &learned, Some("learned"))?;
    rows.extend(runs_rows("IK baseline, on the machine", &[&r.ik], Some("ik"))?);
    rows.extend(runs_rows("learned, in the learned simulator", &sim, None)?);
    rows.extend(runs_rows("IK baseline, in the learned simulator", &[&r.ik_sim], None)?);
    let violations: u64 = r.learned.iter().map(|x| x.violation_steps).sum();
    rows.push(Row::new(
        "learned: steps in a forbidden state (all seeds, all runs)",
        "",
        value(violations as f64),
    ));
    rows.push(Row::new("IK: steps in a forbidden state", "", value(r.ik.violation_steps as f64)));
    section.table(
        "table4",
        "Table: trajectory tracking over the six circles (cf. Table IV).",
        rows,
    );

    let mut step_rows = Vec::new();
    let fmt_settle = |s: Option<f64>| s.map_or("never".to_string(), |t| format!("{t:.2}"));
    for runs in std::iter::once(&r.ik).chain(&r.learned) {
        step_rows.push(Row::new(
            format!("{}: overshoot", runs.controller),
            "cm",
            value(100.0 * runs.step.overshoot_m),
        ));
        step_rows.push(Row::new(
            format!("{}: settling time into ±{:.0} cm", runs.controller, 100.0 * SETTLING_BAND_M),
            "s",
            Ours::Text { text: fmt_settle(runs.step.settling_time_s) },
        ));
        step_rows.push(Row::new(
            format!("{}: error at the end", runs.controller),
            "cm",
            value(100.0 * runs.step.final_error_m),
        ));
    }
    section.table("step", "Table: the 1 m step in x (cf. Fig. 7).", step_rows);

    let rest = &r.rest;
    let cm = |v: &[f64]| v.iter().map(|x| 100.0 * x).collect::<Vec<f64>>();
    let mean_of = |v: &[f64]| mean_stat(&cm(v)).map_or(value(f64::NAN), Ours::Mean);
    section.text(format!(
        "Holding still: every setpoint zero from each reference's start for as long as it lasts \
         ({:.0}-{:.0} s), on the machine and in the learned simulator the policies were trained \
         in.",
        rest.duration_s.iter().copied().fold(f64::INFINITY, f64::min),
        rest.duration_s.iter().copied().fold(0.0, f64::max),
    ));
    section.table(
        "rest",
        "Table: contact displacement with every setpoint zero (ours; over the step and the six circles' starts).",
        vec![
            Row::new("on the machine", "cm", mean_of(&rest.machine_m)),
            Row::new("in the learned simulator", "cm", mean_of(&rest.learned_sim_m)),
        ],
    );

    let traces: BTreeMap<String, TrackingTrace> = read_json(view, "evaluate", "traces.json")?;
    let dir = view.figures_dir()?;
    if let Some(first) = r.learned.first() {
        let step_of = |name: &str| traces.get(&format!("{name} / step"));
        let mut series = Vec::new();
        if let Some(t) = step_of(&first.controller) {
            series.push(Series {
                name: "target".into(),
                colour: 5,
                points: t.time_s.iter().zip(&t.target).map(|(s, p)| (*s, p[0])).collect(),
                band: None,
            });
        }
        for (i, name) in [first.controller.as_str(), "IK"].iter().enumerate() {
            if let Some(t) = step_of(name) {
                series.push(Series {
                    name: name.to_string(),
                    colour: i,
                    points: t.time_s.iter().zip(&t.contact).map(|(s, p)| (*s, p[0])).collect(),
                    band: None,
                });
            }
        }
        let file = figures::render(
            &dir,
            "step_response",
            &Chart::Lines {
                title: "1 m position step in x".into(),
                x_label: "time (s)".into(),
                y_label: "shovel x (m)".into(),
                series,
            },
        )?;
        section.figure(
            format!("figures/{file}"),
            "Shovel x during the step on the machine (cf. Fig. 7, top).",
        );
        let mut series = Vec::new();
        for (k, circle) in (1..=6).map(|i| format!("circle {i}")).enumerate() {
            let path = |name: &str, colour: usize, label: &str, target: bool| {
                traces.get(&format!("{name} / {circle}")).map(|t| Series {
                    name: if k == 0 { label.to_string() } else { String::new() },
                    colour,
                    points: (t.hold_steps..t.contact.len())
                        .map(|i| {
                            let p = if target { t.target[i] } else { t.contact[i] };
                            (p[0], p[1])
                        })
                        .collect(),
                    band: None,
                })
            };
            series.extend(path(&first.controller, 5, "target", true));
            series.extend(path(&first.controller, 0, &first.controller, false));
            series.extend(path("IK", 1, "IK", false));
        }
        let file = figures::render(
            &dir,
            "circles",
            &Chart::Lines {
                title: "Six circles on the machine".into(),
                x_label: "shovel x (m)".into(),
                y_label: "shovel z (m)".into(),
                series,
            },
        )?;
        section.figure(
            format!("figures/{file}"),
            "Paths of the shovel over the six targets (cf. Fig. 8, top).",
        );
    }

    let mean_of = |runs: &[ControllerRuns], f: fn(&ControllerRuns) -> f64| {
        runs.iter().map(f).sum::<f64>() / runs.len().max(1) as f64
    };
    let learned_e = mean_of(&r.learned, |x| x.mean.e_avg_m);
    let sim_e = mean_of(&r.learned_sim, |x| x.mean.e_avg_m);
    let paper = numbers(PaperName::EgliM545)?;
    let paper_e = paper.get("table4.learned.e_avg_cm")?.value.unwrap_or(f64::NAN) / 100.0;
    let tracks = learned_e <= 2.0 * paper_e;
    let mean_cm = |v: &[f64]| 100.0 * v.iter().sum::<f64>() / v.len().max(1) as f64;
    // A controller whose fastest contact speed stays below 1 cm/s on every circle has not
    // moved: comparing its error with another's decides nothing.
    let any_moved = r.learned.iter().any(moved);
    let v_max = r.learned.iter().map(|x| x.mean.v_max_m_s).fold(0.0, f64::max);
    let why = if tracks {
        String::new()
    } else {
        // Where the policy tracks as badly in the simulator it trained in, the cause is its
        // training, not the transfer.
        let transfer = if sim_e >= 0.5 * learned_e {
            "no better where it was trained"
        } else {
            "better where it was trained: the transfer loses the difference"
        };
        let drift = mean_cm(&r.rest.learned_sim_m);
        let drift = if drift > 100.0 * HOLDS_STILL_M {
            format!(
                "; with every setpoint zero the learned simulator moves the contact {drift:.0} cm \
                 on average where the machine moves {:.1} cm (the holding-still table)",
                mean_cm(&r.rest.machine_m)
            )
        } else {
            String::new()
        };
        let reversals = r
            .learned
            .iter()
            .filter(|x| moved(x))
            .filter_map(|x| x.setpoint_reversals_per_s)
            .reduce(f64::min);
        let reversals = match (reversals, r.ik.setpoint_reversals_per_s) {
            (Some(l), Some(ik)) => format!(
                "; its setpoints reverse sign {l:.1} times a second per joint (fewest over \
                 the seeds that moved; the IK's {ik:.1})"
            ),
            _ => String::new(),
        };
        let lags: Vec<(f64, f64)> = r.learned.iter().filter_map(moved_lag).collect();
        let lag = if lags.is_empty() {
            String::new()
        } else {
            let n = lags.len() as f64;
            format!(
                "; it follows the circles {:.1} s late on average (the time shift that best \
                 aligns contact and target), and {:.1} cm of its error is left at that shift",
                lags.iter().map(|l| l.0).sum::<f64>() / n,
                100.0 * lags.iter().map(|l| l.1).sum::<f64>() / n,
            )
        };
        format!(
            "; on the same references in the learned simulator its |e|avg is {:.1} cm: it tracks \
             {transfer}; its fastest contact speed is {:.1} cm/s (largest over seeds){lag}\
             {reversals}{drift}",
            100.0 * sim_e,
            100.0 * v_max,
        )
    };
    section.claim(
        "the learned controller tracks the six circles on the machine (Table IV: |e|avg 7.8 cm)",
        Some(tracks),
        format!(
            "|e|avg {:.1} cm over {} (holds within twice the paper's, {:.1} cm){why}",
            100.0 * learned_e,
            seeds(r.learned.len()),
            200.0 * paper_e
        ),
    );
    let ik_paper = |key: &str| -> anyhow::Result<f64> {
        Ok(paper.get(key)?.value.unwrap_or(f64::NAN) / 100.0)
    };
    let (ik_avg, ik_max) = (ik_paper("table4.ik.e_avg_cm")?, ik_paper("table4.ik.e_max_cm")?);
    let ik = &r.ik.mean;
    section.claim(
        "the IK baseline tracks the six circles on the machine (Table IV: |e|avg 1.4 cm, |e|max 3.6 cm)",
        Some(
            ik.e_avg_m <= 2.0 * ik_avg && ik.e_max_m <= 2.0 * ik_max && r.ik.violation_steps == 0,
        ),
        format!(
            "|e|avg {:.2} cm, |e|max {:.2} cm, {} steps in a forbidden state (holds within twice \
             the paper's, {:.1} / {:.1} cm, with none)",
            100.0 * ik.e_avg_m,
            100.0 * ik.e_max_m,
            r.ik.violation_steps,
            200.0 * ik_avg,
            200.0 * ik_max
        ),
    );
    section.claim(
        "the IK controller tracks the circles more accurately than the learned controller (Table IV: 1.4 vs 7.8 cm)",
        any_moved.then_some(r.ik.mean.e_avg_m < learned_e),
        format!(
            "|e|avg IK {:.1} cm, learned {:.1} cm (mean over {}){}",
            100.0 * r.ik.mean.e_avg_m,
            100.0 * learned_e,
            seeds(r.learned.len()),
            if any_moved {
                String::new()
            } else {
                format!(
                    "; undecided: the learned controller does not move (|v|max below {:.0} cm/s \
                     on every seed)",
                    100.0 * MOVED_M_S
                )
            }
        ),
    );
    // The gap is only meaningful for a policy that tracks where it was trained.
    let tracks_in_sim = sim_e < SIM_TRACKING_M;
    section.claim(
        "the learned controller transfers from the learned simulator to the machine (ours: the paper could not measure the gap)",
        tracks_in_sim.then_some(learned_e <= (2.0 * sim_e).max(sim_e + 0.02)),
        format!(
            "|e|avg on the machine {:.1} cm against {:.1} cm in the learned simulator (holds when at \
             most twice, or within 2 cm; undecided while the policy does not track in the learned \
             simulator, |e|avg >= {:.0} cm)",
            100.0 * learned_e,
            100.0 * sim_e,
            100.0 * SIM_TRACKING_M
        ),
    );
    Ok(())
}

/// The moving goals' share and timing, when the training has any (ours).
fn moving_goals_text(m: &excavo_rl::tasks::m545_reach::MovingGoals) -> String {
    if m.share == 0.0 {
        return String::new();
    }
    format!(
        "; in {:.0} % of the episodes the goal moves (ours): it holds {} s at the start's \
         contact, then travels the contact's path to a second allowed configuration at a mean \
         {} m/s, timed as the circles",
        100.0 * m.share,
        m.hold_s,
        m.mean_speed_m_s
    )
}

/// How the policy is kept smooth: eq. (2)'s change term in the reward, TRPO's smoothness term
/// on the mean action, both, or neither (penalty weight 0).
fn smoothness_text(c: &excavo_rl::tasks::m545_policy::PolicyTraining) -> String {
    let reward = if c.reach.penalty_weight == 0.0 {
        "eq. (2) without its penalty terms (weight 0)".to_string()
    } else if c.reach.change_in_reward {
        format!("eq. (2) with its penalty terms at weight {}", c.reach.penalty_weight)
    } else {
        format!(
            "eq. (2) with its input term at weight {} and without its change term",
            c.reach.penalty_weight
        )
    };
    if c.trpo.smoothness_weight > 0.0 {
        format!(
            "{reward}; the policy step charges the mean action's squared change between steps \
             at weight {} (ours, CAPS's temporal term)",
            c.trpo.smoothness_weight
        )
    } else {
        reward
    }
}

/// A number read from a controller's runs.
type RunsValue = fn(&ControllerRuns) -> f64;

/// The per-seed mean of `f` over `runs`, as a report cell.
fn seeds_mean(runs: &[ControllerRuns], f: RunsValue) -> Ours {
    let v: Vec<f64> = runs.iter().map(f).collect();
    mean_stat(&v).map_or(Ours::Text { text: "-".into() }, Ours::Mean)
}

/// The reaching evaluations' mean final distance (cm) and share within 10 cm, as cells.
fn reach_cells(evals: &[&ReachEvaluation]) -> (Ours, Ours) {
    let d: Vec<f64> = evals.iter().map(|e| 100.0 * e.mean_final_distance_m).collect();
    let (k, n) = evals.iter().fold((0, 0), |(k, n), e| (k + e.within_10cm, n + e.episodes));
    (
        mean_stat(&d).map_or(Ours::Text { text: "-".into() }, Ours::Mean),
        Ours::Proportion(crate::stats::proportion(k, n)),
    )
}

/// A paired comparison over seeds: `Some(true)` when the 95 % interval of the per-seed
/// differences `after - before` lies below 0, `Some(false)` above, `None` when it holds 0 or
/// there are fewer than two seeds.
fn paired_decrease(before: &[f64], after: &[f64]) -> (Option<bool>, String) {
    let d: Vec<f64> = after.iter().zip(before).map(|(a, b)| 100.0 * (a - b)).collect();
    match mean_stat(&d) {
        Some(s) if s.n >= 2 => {
            let decided = if s.ci95[1] < 0.0 {
                Some(true)
            } else if s.ci95[0] > 0.0 {
                Some(false)
            } else {
                None
            };
            (
                decided,
                format!(
                    "{:+.1} cm [{:+.1}, {:+.1}] over {} seeds",
                    s.mean, s.ci95[0], s.ci95[1], s.n
                ),
            )
        }
        Some(s) => (None, format!("{:+.1} cm on 1 seed", s.mean)),
        None => (None, "no seeds".into()),
    }
}

/// Beyond the paper: the Dyna refresh rounds against round 0 (the evaluate stage).
pub(super) fn dyna_section(
    view: &RunView<'_, Config>,
    section: &mut Section,
) -> anyhow::Result<()> {
    let d: DynaReport = view.summary("dyna")?;
    if d.rounds.is_empty() {
        return Ok(());
    }
    let c = &view.config.dyna;
    let first: TrackingReport = view.summary("evaluate")?;
    let trained: PolicyReport = view.summary("train-policy")?;
    section.heading("Dyna refresh rounds (beyond the paper: its future work)");
    section.text(format!(
        "Each round deploys every policy on the machine variant of the deployment section for \
         {} reaching episodes of its training task (starts and goals drawn as in training, on the \
         machine's kinematics; never Table IV's references), retrains the actuator model with the \
         stage's settings on the excitation recording plus every deployment so far (as training \
         rows; the test blocks stay the recording's), fine-tunes each policy from its weights for \
         {} env steps at the curriculum's final factors (its last standard deviation, a fresh \
         value function), and evaluates again. Round 0 is the deployment section. Reaching on the \
         machine is measured by the next round's deployment, so the last round has none. \
         Seeds' 95 % intervals; reaching shares with Wilson intervals.",
        c.episodes, c.fine_tune_steps
    ));
    let mut rows = Vec::new();
    let evals = |r: &PolicyReport| r.runs.iter().map(|x| x.reach.clone()).collect::<Vec<_>>();
    let mut rounds: Vec<(usize, &TrackingReport, Vec<ReachEvaluation>)> =
        vec![(0, &first, evals(&trained))];
    for r in &d.rounds {
        rounds.push((r.round, &r.tracking, evals(&r.policies)));
    }
    for (i, (round, tracking, sim_reach)) in rounds.iter().enumerate() {
        let p = format!("round {round}");
        if let Some(next) = d.rounds.get(i) {
            let m: Vec<&Deployment> = next.deployments.iter().map(|s| &s.deployment).collect();
            let cm = |f: fn(&Deployment) -> Option<f64>| {
                let v: Vec<f64> = m.iter().filter_map(|x| f(x)).map(|v| 100.0 * v).collect();
                mean_stat(&v).map_or(Ours::Text { text: "not measured".into() }, Ours::Mean)
            };
            let (k, n) = m.iter().fold((0, 0), |(k, n), x| (k + x.within_10cm, n + x.episodes));
            let stopped: u64 = m.iter().map(|x| x.terminated).sum();
            rows.extend([
                Row::new(
                    format!("{p}: reaching on the machine, start distance (holding still)"),
                    "cm",
                    cm(|x| x.mean_start_distance_m),
                ),
                Row::new(
                    format!("{p}: reaching on the machine, final distance"),
                    "cm",
                    cm(|x| Some(x.mean_final_distance_m)),
                ),
                Row::new(
                    format!("{p}: reaching on the machine, within 10 cm"),
                    "",
                    Ours::Proportion(crate::stats::proportion(k, n)),
                ),
                Row::new(
                    format!("{p}: reaching on the machine, episodes ended in a forbidden state"),
                    "",
                    value(stopped as f64),
                ),
            ]);
        }
        let (dist, share) = reach_cells(&sim_reach.iter().collect::<Vec<_>>());
        rows.push(Row::new(
            format!("{p}: reaching in its learned simulator, final distance"),
            "cm",
            dist,
        ));
        rows.push(Row::new(
            format!("{p}: reaching in its learned simulator, within 10 cm"),
            "",
            share,
        ));
        let circles: [(&str, &str, RunsValue); 3] = [
            ("|e|avg", "cm", |x| 100.0 * x.mean.e_avg_m),
            ("|e|max", "cm", |x| 100.0 * x.mean.e_max_m),
            ("|v|max", "cm/s", |x| 100.0 * x.mean.v_max_m_s),
        ];
        for (name, unit, f) in circles {
            rows.push(Row::new(
                format!("{p}: circles on the machine, {name}"),
                unit,
                seeds_mean(&tracking.learned, f),
            ));
        }
        rows.push(Row::new(
            format!("{p}: circles in its learned simulator, |e|avg"),
            "cm",
            seeds_mean(&tracking.learned_sim, |x| 100.0 * x.mean.e_avg_m),
        ));
        rows.push(Row::new(
            format!("{p}: IK baseline's circles in its learned simulator, |e|avg"),
            "cm",
            value(100.0 * tracking.ik_sim.mean.e_avg_m),
        ));
        rows.push(Row::new(
            format!(
                "{p}: IK baseline in its learned simulator, joints standing still after \
                 setpoints beyond {PUSH_SETPOINT} for {PUSH_WINDOW_S} s"
            ),
            "% of such steps",
            held_while_pushed(&[&tracking.ik_sim]),
        ));
        let forbidden: u64 = tracking.learned.iter().map(|x| x.violation_steps).sum();
        rows.push(Row::new(
            format!("{p}: steps in a forbidden state on the machine (all seeds)"),
            "",
            value(forbidden as f64),
        ));
        if let Some(r) = d.rounds.iter().find(|r| r.round == *round) {
            rows.push(Row::new(
                format!("{p}: actuator model's training rows from deployments"),
                "",
                value(r.actuator.deployment_rows as f64),
            ));
            let ratio: f64 =
                (0..4).map(|j| r.actuator.mlp_rmse[j] / r.actuator.ridge_rmse[j]).sum::<f64>()
                    / 4.0;
            rows.push(Row::new(
                format!("{p}: actuator MLP / ridge test RMSE (mean over joints)"),
                "",
                value(ratio),
            ));
        }
    }
    section.table("dyna", "Table: Dyna refresh rounds (ours).", rows);
    let Some(last) = d.rounds.last() else { return Ok(()) };
    let e = |t: &TrackingReport| t.learned.iter().map(|x| x.mean.e_avg_m).collect::<Vec<f64>>();
    let gap = |t: &TrackingReport| {
        t.learned
            .iter()
            .zip(&t.learned_sim)
            .map(|(m, s)| (m.mean.e_avg_m - s.mean.e_avg_m).abs())
            .collect::<Vec<f64>>()
    };
    let (decided, text) = paired_decrease(&e(&first), &e(&last.tracking));
    section.claim(
        "the refresh rounds lower the learned controller's |e|avg on the circles (ours)",
        decided,
        format!(
            "round {} minus round 0, per seed: {text} (decided when the interval excludes 0)",
            last.round
        ),
    );
    let (decided, text) = paired_decrease(&gap(&first), &gap(&last.tracking));
    section.claim(
        "the refresh rounds narrow the sim-to-real gap (ours: |machine - learned simulator| of the circles' |e|avg)",
        decided,
        format!("round {} minus round 0, per seed: {text} (decided when the interval excludes 0)", last.round),
    );
    last_round_claim(section, last.round, &last.tracking)
}

/// The last round's controller against Table IV: each of |e|avg, |e|max and |v|max within
/// twice the paper's over the seeds' 95 % interval, and no forbidden step. Holds when every
/// upper bound is inside and no step was forbidden; does not hold when a lower bound is outside
/// or a step was; not decided otherwise.
fn last_round_claim(
    section: &mut Section,
    round: usize,
    tracking: &TrackingReport,
) -> anyhow::Result<()> {
    let paper = numbers(PaperName::EgliM545)?;
    let forbidden: u64 = tracking.learned.iter().map(|x| x.violation_steps).sum();
    let mut parts = Vec::new();
    let (mut inside, mut outside) = (forbidden == 0, forbidden > 0);
    type Metric = fn(&TrackingMetrics) -> f64;
    let metrics: [(&str, &str, &str, Metric); 3] = [
        ("|e|avg", "table4.learned.e_avg_cm", "cm", |m| m.e_avg_m),
        ("|e|max", "table4.learned.e_max_cm", "cm", |m| m.e_max_m),
        ("|v|max", "table4.learned.v_max_cm_s", "cm/s", |m| m.v_max_m_s),
    ];
    for (name, key, unit, get) in metrics {
        let bound = 2.0 * paper.get(key)?.value.unwrap_or(f64::NAN);
        let values: Vec<f64> = tracking.learned.iter().map(|x| 100.0 * get(&x.mean)).collect();
        let Some(s) = mean_stat(&values) else { return Ok(()) };
        inside &= s.ci95[1] <= bound;
        outside |= s.ci95[0] > bound;
        parts.push(format!(
            "{name} {:.1} {unit} [{:.1}, {:.1}] against at most {bound:.1}",
            s.mean, s.ci95[0], s.ci95[1]
        ));
    }
    let decided = if outside { Some(false) } else { inside.then_some(true) };
    section.claim(
        "the refreshed controller tracks the six circles within twice Table IV (ours: the last round's policies on the machine)",
        decided,
        format!(
            "round {round}, over {}: {}; {forbidden} steps in a forbidden state (none allowed); \
             decided when every interval is inside or one is outside",
            seeds(tracking.learned.len()),
            parts.join(", ")
        ),
    );
    Ok(())
}
