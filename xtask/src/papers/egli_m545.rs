//! egli-m545's pipeline: the excitation dataset (Sec. III-B) recorded from the ground-truth M545,
//! the actuator model learnt from it (Sec. III-C, Table II, Fig. 6), the TRPO policy trained in
//! the learned simulator (Sec. III-D), and its deployment on a fresh machine variant beside the
//! IK baseline (Sec. IV, Figs. 7-8, Table IV). The report is in `egli_m545/report.rs`.

mod report;

use std::path::PathBuf;

use excavo_rl::tasks::m545_actuator::{self, ActuatorReport, ActuatorTraining};
use excavo_rl::tasks::m545_dyna::{self, DynaConfig, DynaStart};
use excavo_rl::tasks::m545_policy::{self, PolicyReport, PolicyTraining};
use excavo_rl::tasks::m545_tracking::{self, TrackingEvaluation};
use excavo_sim::hydraulic::{self, DatasetConfig, DatasetSummary};
use serde::{Deserialize, Serialize};

use crate::figures::{self, Chart, Series};
use crate::papers::{PaperName, numbers};
use crate::pipeline::{Paper, RunView, Sharding, Stage, StageEnv, StageOutput};
use crate::profile::Profile;
use crate::report::{Ours, Row, Section};

/// The pipeline.
pub(crate) struct EgliM545;

/// Its config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Config {
    /// The data collection.
    pub(crate) collect: DatasetConfig,
    /// The actuator model (the library defaults where a key is left out).
    #[serde(default)]
    pub(crate) train_actuator: ActuatorTraining,
    /// The policy in the learned simulator.
    pub(crate) train_policy: PolicyTraining,
    /// Deployment on the machine variant (the library defaults where a key is left out).
    #[serde(default)]
    pub(crate) evaluate: TrackingEvaluation,
    /// Beyond the paper: Dyna refresh rounds (the library defaults where a key is left out).
    #[serde(default)]
    pub(crate) dyna: DynaConfig,
}

impl Paper for EgliM545 {
    type Config = Config;
    const NAME: &'static str = "egli-m545";
    const TITLE: &'static str = "egli-m545 — Towards RL-Based Hydraulic Excavator Automation";

    fn profile(profile: Profile) -> &'static str {
        crate::profiles!("egli-m545", profile)
    }

    fn validate(config: &Config) -> anyhow::Result<()> {
        config.collect.validate()?;
        config.train_actuator.validate()?;
        config.train_policy.validate()?;
        config.evaluate.validate()?;
        config.dyna.validate()?;
        Ok(())
    }

    fn stages() -> Vec<Stage<Config>> {
        vec![
            Stage {
                name: "collect",
                inputs: &[],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::to_value(&c.collect)?),
                run: collect,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "train-actuator",
                inputs: &["collect"],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::to_value(&c.train_actuator)?),
                run: train_actuator,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "train-policy",
                inputs: &["collect", "train-actuator"],
                sharding: Sharding::None,
                config: |c| {
                    Ok(serde_json::json!({
                        "policy": c.train_policy,
                        "actuator_hidden": c.train_actuator.hidden,
                    }))
                },
                run: train_policy,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "evaluate",
                inputs: &["collect", "train-actuator", "train-policy"],
                sharding: Sharding::None,
                config: |c| {
                    Ok(serde_json::json!({
                        "evaluate": c.evaluate,
                        "reach": c.train_policy.reach,
                        "hidden": [c.train_actuator.hidden, c.train_policy.trpo.hidden],
                    }))
                },
                run: evaluate,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "dyna",
                inputs: &["collect", "train-actuator", "train-policy"],
                sharding: Sharding::None,
                config: |c| {
                    Ok(serde_json::json!({
                        "dyna": c.dyna,
                        "actuator": c.train_actuator,
                        "policy": c.train_policy,
                        "evaluate": c.evaluate,
                    }))
                },
                run: dyna,
                merge: None,
                // A round does not depend on how many follow it: more rounds continue from
                // the finished ones (fewer read back the first ones).
                resume_ignores: &["/dyna/rounds"],
            },
        ]
    }

    fn report(view: &RunView<'_, Config>) -> anyhow::Result<Section> {
        let paper = numbers(PaperName::EgliM545)?;
        let s: DatasetSummary = view.summary("collect")?;
        let mut section = Section::default();
        section.cite(&paper);
        section.heading("Data collection (Sec. III-B)");
        section.text(
            "The excitation of eq. (1) over a scripted operator's base signal, recorded at 100 Hz from \
             excavo's ground-truth M545 (standing in for the real machine).",
        );
        let value = |v: f64| Ours::Value { value: v };
        let mut rows = vec![
            Row::new("duration", "s", value(s.duration_s)).paper(paper.get("dataset.duration_s")?),
            Row::new("sample rate", "Hz", value(s.rate_hz)).paper(paper.get("dataset.rate_hz")?),
            Row::new("samples", "", value(s.samples as f64)).paper(paper.get("dataset.samples")?),
            Row::new("steps in ground or self-collision", "", value(s.collision_steps as f64))
                .paper(paper.get("dataset.collisions")?),
            Row::new(
                "lowest shovel clearance above the ground",
                "m",
                value(s.min_ground_clearance_m),
            ),
            Row::new(
                "steps with the clearance reflex",
                "%",
                value(100.0 * s.reflex_steps as f64 / s.samples.max(1) as f64),
            ),
            Row::new(
                "engine speed range",
                "rpm",
                Ours::Text { text: format!("{:.0} .. {:.0}", s.rpm_range[0], s.rpm_range[1]) },
            ),
            Row::new(
                "oil temperature range",
                "°C",
                Ours::Text {
                    text: format!("{:.1} .. {:.1}", s.oil_temp_range_c[0], s.oil_temp_range_c[1]),
                },
            ),
        ];
        for (j, joint) in JOINTS.iter().enumerate() {
            rows.push(
                Row::new(
                    format!("{joint}: share of the joint range visited (past 100 % into the end-stop margin)"),
                    "%",
                    value(100.0 * s.joint_coverage[j]),
                )
                .paper(paper.get("dataset.coverage")?),
            );
            rows.push(Row::new(
                format!("{joint}: samples with the valve saturated at ±1"),
                "%",
                value(100.0 * s.valve_saturation[j]),
            ));
        }
        section.table("dataset", "Table: the recorded dataset.", rows);
        let dir = view.figures_dir()?;
        let series = JOINTS
            .iter()
            .enumerate()
            .map(|(j, joint)| {
                let total = s.joint_histogram[j].iter().sum::<u64>().max(1) as f64;
                let bins = s.joint_histogram[j].len() as f64;
                Series {
                    name: joint.to_string(),
                    colour: j,
                    points: s.joint_histogram[j]
                        .iter()
                        .enumerate()
                        .map(|(b, c)| ((b as f64 + 0.5) / bins, *c as f64 / total))
                        .collect(),
                    band: None,
                }
            })
            .collect();
        let file = figures::render(
            &dir,
            "dataset_joint_coverage",
            &Chart::Lines {
                title: "Joint-range coverage of the excitation dataset".into(),
                x_label: "position within the joint limits (0 = lower, 1 = upper)".into(),
                y_label: "share of samples per bin".into(),
                series,
            },
        )?;
        section.figure(format!("figures/{file}"), "Share of samples per twentieth of each joint's range (cf. Fig. 5's coverage of the motion range).");
        let (j, least) = s
            .joint_coverage
            .iter()
            .copied()
            .enumerate()
            .fold((0, f64::INFINITY), |best, (j, c)| if c < best.1 { (j, c) } else { best });
        let ([lo, hi], [min, max]) = (s.joint_range[j], s.joint_limits[j]);
        section.claim(
            "the base signal covers each joint's motion range (Fig. 5)",
            Some(least >= COVERAGE_CLAIM),
            format!(
                "the least-covered joint, the {}, visits {:.0} % of its range (threshold {:.0} %): \
                 it moved over [{lo:.3}, {hi:.3}] of its limits [{min:.3}, {max:.3}]",
                JOINTS[j],
                100.0 * least,
                100.0 * COVERAGE_CLAIM,
            ),
        );
        actuator_section(view, &mut section)?;
        report::rollout_section(view, &mut section)?;
        report::policy_section(view, &mut section)?;
        report::tracking_section(view, &mut section)?;
        report::dyna_section(view, &mut section)?;
        Ok(section)
    }
}

/// The actuator model's errors beside the identity's (Table II) and a linear model's.
fn actuator_section(view: &RunView<'_, Config>, section: &mut Section) -> anyhow::Result<()> {
    let r: ActuatorReport = view.summary("train-actuator")?;
    let c = &view.config.train_actuator;
    section.heading("Actuator model (Sec. III-C, Table II)");
    section.text(format!(
        "An MLP 186 -> {:?} -> 4 (ReLU) from Table I's inputs to the next velocity change, trained \
         by minibatch Adam (batch {}, lr {}, at most {} epochs, early stopping on the validation \
         blocks) on {} rows; validation {} rows, test {} rows, in {} contiguous blocks of the \
         recording. Beside it, on the same test rows: the identity (no velocity change, Table II's \
         baseline) and a ridge regression on the same features (lambda {}). RMSE of the \
         velocity change over 0.01 s. The paper prints Table II \
         as an image only: its numbers are not in our copy.{}",
        c.hidden,
        c.fit.batch_size,
        c.fit.adam.lr,
        c.fit.epochs,
        r.rows[0],
        r.rows[1],
        r.rows[2],
        c.split.blocks,
        c.ridge_lambda,
        if c.still_head {
            format!(
                " Ours beyond the paper: four more outputs, each joint's logit of standing still \
                 at the next step (cross-entropy weight {}); the learned simulator stops a joint \
                 whose logit is positive and that moves no faster than the recording's joints \
                 stopped from. The MLP rows are its velocity-change outputs (the paper's model); \
                 the simulator's step, stops included, is beside them.",
                c.still_weight
            )
        } else {
            String::new()
        },
    ));
    let value = |v: f64| Ours::Value { value: v };
    let mut rows = Vec::new();
    for (j, joint) in JOINTS.iter().enumerate() {
        // The telescope is prismatic.
        let unit = if j == 2 { "mm/s" } else { "mrad/s" };
        let milli = |v: f64| value(1e3 * v);
        rows.push(Row::new(format!("{joint}: identity RMSE"), unit, milli(r.identity_rmse[j])));
        rows.push(Row::new(format!("{joint}: ridge RMSE"), unit, milli(r.ridge_rmse[j])));
        rows.push(Row::new(format!("{joint}: MLP RMSE"), unit, milli(r.mlp_rmse[j])));
        rows.push(Row::new(
            format!("{joint}: MLP / identity"),
            "",
            value(r.mlp_rmse[j] / r.identity_rmse[j]),
        ));
        rows.push(Row::new(
            format!("{joint}: MLP / ridge"),
            "",
            value(r.mlp_rmse[j] / r.ridge_rmse[j]),
        ));
        if let Some(sim) = &r.simulator_rmse {
            rows.push(Row::new(
                format!("{joint}: learned simulator's step RMSE (stops included)"),
                unit,
                milli(sim[j]),
            ));
        }
    }
    rows.push(Row::new(
        "test entries (rows x joints) standing still next",
        "%",
        value(100.0 * r.still_share),
    ));
    if let Some(acc) = r.still_accuracy {
        rows.push(Row::new("still head: entries predicted right", "%", value(100.0 * acc)));
    }
    rows.push(Row::new(
        "epochs run (best)",
        "",
        Ours::Text { text: format!("{} ({})", r.fit.epochs.len(), r.fit.best_epoch + 1) },
    ));
    section.table(
        "actuator",
        "Table: actuator-model errors on the held-out test blocks (cf. Table II).",
        rows,
    );
    let below = |a: &[f64; 4], b: &[f64; 4]| (0..4).filter(|&j| a[j] < b[j]).count();
    let vs_identity = below(&r.mlp_rmse, &r.identity_rmse);
    section.claim(
        "the model performs better than an identity mapping of the current velocities (Table II)",
        Some(vs_identity == 4),
        format!("the MLP's test RMSE is below the identity's for {vs_identity} of 4 joints"),
    );
    let vs_ridge = below(&r.mlp_rmse, &r.ridge_rmse);
    section.claim(
        "the MLP earns its place against a linear model on the same inputs (ours, not the paper's)",
        Some(vs_ridge == 4),
        format!("the MLP's test RMSE is below the ridge regression's for {vs_ridge} of 4 joints"),
    );
    rest_section(&r, section);
    Ok(())
}

/// The contact drift at rest that counts as holding still (m over `RestCheck::duration_s`).
pub(super) const HOLDS_STILL_M: f64 = 0.02;

/// The learned simulator with every setpoint zero, from the actuator stage.
fn rest_section(r: &ActuatorReport, section: &mut Section) {
    let d = &r.rest;
    let cm: Vec<f64> = d.contact_m.iter().map(|m| 100.0 * m).collect();
    let Some(stat) = crate::stats::mean_stat(&cm) else {
        return;
    };
    let worst = d.contact_m.iter().copied().fold(0.0f64, f64::max);
    let held = d.contact_m.iter().filter(|m| **m <= HOLDS_STILL_M).count();
    section.text(format!(
        "Holding still: the learned simulator started at rest (closed valves, zero velocity, as \
         reaching episodes start) at {} configurations inside the joint limits, every setpoint \
         zero for {} s (the machine's own holding still is measured in the deployment section).",
        d.contact_m.len(),
        d.duration_s
    ));
    section.table(
        "rest",
        "Table: the learned simulator's contact displacement with every setpoint zero (ours).",
        vec![
            Row::new("largest contact displacement per start", "cm", Ours::Mean(stat)),
            Row::new("worst start", "cm", Ours::Value { value: 100.0 * worst }),
        ],
    );
    section.claim(
        "the learned simulator holds still where the machine does (ours: a contact drift at \
         rest of at most 2 cm over 10 s)",
        Some(held == d.contact_m.len()),
        format!(
            "{held} of {} starts move the contact at most {:.0} cm (the worst {:.1} cm)",
            d.contact_m.len(),
            100.0 * HOLDS_STILL_M,
            100.0 * worst
        ),
    );
}

/// The joints in order.
pub(crate) const JOINTS: [&str; 4] = ["boom", "dipper", "telescope", "shovel"];

/// The share of a joint's range that counts as "covering its motion range" (the 90 %).
const COVERAGE_CLAIM: f64 = 0.9;

fn collect(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let log = env.file("m545.mcap");
    let summary = hydraulic::collect_dataset(&config.collect, &log, env.sink())?;
    StageOutput::new(&summary, &[("samples", summary.samples as f64)])
}

fn train_actuator(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let collected = env.inputs.get("collect").cloned().ok_or_else(|| anyhow::anyhow!("collect"))?;
    let log = collected.join("m545.mcap");
    let dir = env.dir.clone();
    let report =
        m545_actuator::train_actuator_model(&config.train_actuator, &log, &[], &dir, env.sink())?;
    StageOutput::new(&report, &[("epochs", report.fit.epochs.len() as f64)])
}

fn input(env: &StageEnv<'_>, name: &str) -> anyhow::Result<PathBuf> {
    env.inputs.get(name).cloned().ok_or_else(|| anyhow::anyhow!("no input stage {name}"))
}

fn read_summary<T: serde::de::DeserializeOwned>(dir: &std::path::Path) -> anyhow::Result<T> {
    let path = dir.join("summary.json");
    let bytes = std::fs::read(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(serde_json::from_slice(&bytes)?)
}

fn train_policy(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let data: DatasetSummary = read_summary(&input(env, "collect")?)?;
    let actuator_dir = input(env, "train-actuator")?;
    let actuator: ActuatorReport = read_summary(&actuator_dir)?;
    let dir = env.dir.clone();
    let report = m545_policy::train_policy(
        &config.train_policy,
        &actuator_dir.join(&actuator.weights),
        &config.train_actuator.hidden,
        data.rpm_range,
        data.oil_temp_range_c,
        &dir,
        env.sink(),
    )?;
    StageOutput::new(&report, &[("seeds", report.runs.len() as f64)])
}

fn evaluate(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let actuator_dir = input(env, "train-actuator")?;
    let actuator: ActuatorReport = read_summary(&actuator_dir)?;
    let policy_dir = input(env, "train-policy")?;
    let policies: PolicyReport = read_summary(&policy_dir)?;
    let files: Vec<(u64, PathBuf)> =
        policies.runs.iter().map(|r| (r.seed, policy_dir.join(&r.weights))).collect();
    let dir = env.dir.clone();
    let report = m545_tracking::evaluate_tracking(
        &config.evaluate,
        &policies.reach,
        &actuator_dir.join(&actuator.weights),
        &config.train_actuator.hidden,
        &files,
        &config.train_policy.trpo.hidden,
        &dir,
        env.sink(),
    )?;
    StageOutput::new(&report, &[("controllers", (1 + 2 * report.learned.len()) as f64)])
}

fn dyna(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let recording = input(env, "collect")?.join("m545.mcap");
    let policy_dir = input(env, "train-policy")?;
    let policies: PolicyReport = read_summary(&policy_dir)?;
    let start = DynaStart {
        recording: &recording,
        actuator: &config.train_actuator,
        training: &config.train_policy,
        policies: &policies,
        policy_dir: &policy_dir,
        evaluation: &config.evaluate,
    };
    let dir = env.dir.clone();
    let report = m545_dyna::refresh_rounds(&config.dyna, &start, &dir, env.sink())?;
    StageOutput::new(&report, &[("rounds", report.rounds.len() as f64)])
}
