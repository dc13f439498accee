//! zhu-rocks' pipeline: the dataset of Sec. VI-A recorded in the rock world (shardable by
//! trajectory), split for dynamics learning; image encoders pretrained on auxiliary tasks;
//! every model of Table I and Fig. 5 trained, then evaluated on the test split (Table I,
//! Figs. 5-6); then the MPC evaluation over the final model (Table II, Fig. 7).

mod dynamics;
mod mpc;
mod report;

use std::path::PathBuf;

use anyhow::Context as _;
use excavo_plan::collection::{self, CollectionConfig, CollectionPolicy, CollectionSummary};
use excavo_plan::dataset::{DatasetConfig, DatasetReport, prepare_dataset};
use excavo_plan::path::Depth;
use serde::{Deserialize, Serialize};

use crate::figures::{self, Bar, Chart};
use crate::papers::{PaperName, numbers};
use crate::pipeline::{Paper, RunView, Sharding, Stage, StageEnv, StageOutput};
use crate::profile::Profile;
use crate::report::{Ours, Row, Section};
use crate::stats;

/// The pipeline.
pub(crate) struct ZhuRocks;

/// Its config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Config {
    /// The data collection.
    pub(crate) collect: CollectionConfig,
    /// The dataset for dynamics learning.
    pub(crate) dataset: DatasetConfig,
    /// The image encoders' pretraining on auxiliary tasks.
    pub(crate) pretrain: dynamics::PretrainStage,
    /// The dynamics models' training.
    pub(crate) dynamics: excavo_plan::dynamics_study::StudyConfig,
    /// The MPC evaluation (Table II; absent in runs made before it: the paper's settings).
    #[serde(default)]
    pub(crate) mpc: excavo_plan::mpc_evaluation::EvaluationConfig,
}

/// The collection's log in its stage folder.
const LOG: &str = "rocks.mcap";

impl Paper for ZhuRocks {
    type Config = Config;
    const NAME: &'static str = "zhu-rocks";
    const TITLE: &'static str =
        "zhu-rocks — Excavation of Fragmented Rocks with Multi-modal Model-based RL";

    fn profile(profile: Profile) -> &'static str {
        crate::profiles!("zhu-rocks", profile)
    }

    fn validate(config: &Config) -> anyhow::Result<()> {
        config.collect.validate()?;
        config.dataset.window.validate()?;
        config.dataset.split.validate()?;
        config.pretrain.data.validate()?;
        let image_shape = excavo_plan::dynamics_study::image_encoder().image_shape();
        config.pretrain.training().validate(image_shape)?;
        for (part, world) in
            [("collect", &config.collect.world), ("pretrain.data", &config.pretrain.data.world)]
        {
            excavo_plan::dynamics_study::check_camera(world).with_context(|| part.to_string())?;
        }
        config.dynamics.validate(config.dataset.window)?;
        config.mpc.validate(&config.collect.world).context("mpc")?;
        if config.mpc.path != config.collect.path {
            anyhow::bail!(
                "mpc.path must be collect.path: the evaluation tracks the collection's path shape \
                 (the family draws around it)"
            );
        }
        let collection: std::collections::BTreeSet<u64> =
            (0..config.collect.trajectories).map(|i| config.collect.trajectory_seed(i)).collect();
        let pretraining: std::collections::BTreeSet<u64> =
            (0..config.pretrain.data.piles).map(|i| config.pretrain.data.pile_seed(i)).collect();
        excavo_plan::mpc_evaluation::check_disjoint_seeds(
            &config.mpc,
            &[("collection", collection), ("pretraining", pretraining)],
        )
        .context("mpc")?;
        Ok(())
    }

    fn stages() -> Vec<Stage<Config>> {
        vec![
            Stage {
                name: "collect",
                inputs: &[],
                sharding: Sharding::Runs,
                // The thread count changes how fast, not what: it is left out of the hash.
                config: |c| {
                    let mut v = serde_json::to_value(&c.collect)?;
                    if let Some(o) = v.as_object_mut() {
                        o.remove("threads");
                    }
                    Ok(v)
                },
                run: collect,
                merge: Some(merge),
                resume_ignores: &[],
            },
            Stage {
                name: "dataset",
                inputs: &["collect"],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::to_value(&c.dataset)?),
                run: dataset,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "pretrain",
                inputs: &[],
                sharding: Sharding::None,
                // The thread count changes how fast, not what.
                config: |c| {
                    let mut v = serde_json::to_value(&c.pretrain)?;
                    if let Some(d) = v.get_mut("data").and_then(|d| d.as_object_mut()) {
                        d.remove("threads");
                    }
                    Ok(v)
                },
                run: dynamics::pretrain,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "train-dynamics",
                inputs: &["collect", "dataset", "pretrain"],
                // One model per unit: a cluster trains them side by side in the run folder.
                sharding: Sharding::InPlace,
                // The thread count changes how fast, not what.
                config: |c| {
                    let mut v = serde_json::to_value(&c.dynamics)?;
                    if let Some(o) = v.as_object_mut() {
                        o.remove("threads");
                    }
                    Ok(v)
                },
                run: dynamics::train,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "evaluate-dynamics",
                inputs: &["collect", "dataset", "train-dynamics"],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::json!({ "grid": c.dynamics.grid })),
                run: dynamics::evaluate,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "evaluate-mpc",
                inputs: &["dataset", "train-dynamics"],
                // One trial per unit, each resumable: a cluster runs them side by side.
                sharding: Sharding::InPlace,
                // The thread count changes how fast, not what.
                config: |c| {
                    let mut v = serde_json::to_value(&c.mpc)?;
                    if let Some(o) = v.as_object_mut() {
                        o.remove("threads");
                    }
                    Ok(v)
                },
                run: mpc::evaluate,
                merge: None,
                resume_ignores: &[],
            },
        ]
    }

    fn report(view: &RunView<'_, Config>) -> anyhow::Result<Section> {
        let paper = numbers(PaperName::ZhuRocks)?;
        let s: CollectionSummary = view.summary("collect")?;
        let c = &view.config.collect;
        let mut section = Section::default();
        section.cite(&paper);
        section.heading("Data collection (Sec. VI-A)");
        section.text(format!(
            "Trajectories in excavo's simulated rock world (standing in for the physical Franka and \
             wooden blocks): a freshly settled pile each, a shallow / medium / deep reference path in \
             turn, one collection policy each, at most {} primitives, {}.",
            c.max_actions,
            if c.images { "the overhead image recorded with every state" } else { "no images" }
        ));
        let n = s.trajectories.len();
        let value = |v: f64| Ours::Value { value: v };
        let primitives: usize = s.trajectories.iter().map(|t| t.states - 1).sum();
        let jams = s.trajectories.iter().filter(|t| t.jammed).count();
        let rows = vec![
            Row::new("trajectories", "", value(n as f64)).paper(paper.get("dataset.trajectories")?),
            Row::new(
                "collection policies",
                "",
                Ours::Text {
                    text: CollectionPolicy::ALL
                        .iter()
                        .filter(|p| s.trajectories.iter().any(|t| t.policy == **p))
                        .map(|p| p.name())
                        .collect::<Vec<_>>()
                        .join(", "),
                },
            )
            .paper(paper.get("dataset.policies")?),
            Row::new("states (with images)", "", value(s.states() as f64)),
            Row::new("primitives executed", "", value(primitives as f64)),
            Row::new(
                "trajectories ending in a jam",
                "",
                Ours::Proportion(stats::proportion(jams as u64, n as u64)),
            ),
            Row::new("simulated time", "s", value(s.simulated_s())),
        ];
        section.table("dataset", "Table: the recorded dataset.", rows);

        let mut rows = Vec::new();
        let mut jam_bars = Vec::new();
        let mut mass_bars = Vec::new();
        for (colour, policy) in CollectionPolicy::ALL.into_iter().enumerate() {
            let ts: Vec<_> = s.trajectories.iter().filter(|t| t.policy == policy).collect();
            if ts.is_empty() {
                continue;
            }
            let k = ts.len() as u64;
            let jammed = ts.iter().filter(|t| t.jammed).count() as u64;
            let masses: Vec<f64> = ts.iter().map(|t| 1000.0 * t.mass_kg).collect();
            let lengths: Vec<f64> = ts.iter().map(|t| (t.states - 1) as f64).collect();
            let share = stats::proportion(k, n as u64);
            let jam = stats::proportion(jammed, k);
            let mass = stats::bootstrap_mean(&masses, c.seed);
            rows.push(Row::new(
                format!("{}: share of trajectories", policy.name()),
                "",
                Ours::Proportion(share),
            ));
            rows.push(Row::new(format!("{}: jammed", policy.name()), "", Ours::Proportion(jam)));
            if let Some(m) = mass {
                rows.push(Row::new(
                    format!("{}: excavated mass (jammed = 0; bootstrap interval)", policy.name()),
                    "g",
                    Ours::Mean(m),
                ));
                mass_bars.push(Bar {
                    label: policy.name().into(),
                    colour,
                    value: m.mean,
                    interval: Some((m.ci95[0], m.ci95[1])),
                });
            }
            if let Some(l) = stats::mean_stat(&lengths) {
                rows.push(Row::new(
                    format!("{}: primitives per trajectory", policy.name()),
                    "",
                    Ours::Mean(l),
                ));
            }
            jam_bars.push(Bar {
                label: policy.name().into(),
                colour,
                value: 100.0 * jam.p,
                interval: Some((100.0 * jam.ci95[0], 100.0 * jam.ci95[1])),
            });
        }
        for depth in [Depth::Shallow, Depth::Medium, Depth::Deep] {
            let ts: Vec<_> = s.trajectories.iter().filter(|t| t.depth == depth).collect();
            let jammed = ts.iter().filter(|t| t.jammed).count() as u64;
            rows.push(Row::new(
                format!("{} paths: jammed", depth_name(depth)),
                "",
                Ours::Proportion(stats::proportion(jammed, ts.len() as u64)),
            ));
        }
        // The baselines per depth beside Table II: the collection runs them on the evaluation's
        // path shapes (on other piles), so their jams and grams per action are on the paper's
        // footing; the paper's Follow jams more the deeper the path.
        let paper = numbers(PaperName::ZhuRocks)?;
        let baselines = [
            (CollectionPolicy::Follow, "follow"),
            (CollectionPolicy::ClosedLoop, "closed_loop"),
            (CollectionPolicy::OpenLoop, "open_loop"),
        ];
        for (policy, key) in baselines {
            for depth in [Depth::Shallow, Depth::Medium, Depth::Deep] {
                let ts: Vec<_> = s
                    .trajectories
                    .iter()
                    .filter(|t| t.depth == depth && t.policy == policy)
                    .collect();
                let d = depth_name(depth);
                let jammed = ts.iter().filter(|t| t.jammed).count() as u64;
                rows.push(
                    Row::new(
                        format!("{} on {d} paths: jammed", policy.name()),
                        "",
                        Ours::Proportion(stats::proportion(jammed, ts.len() as u64)),
                    )
                    .paper(paper.get(&format!("table2.{key}.jam.{d}"))?),
                );
                let grams: Vec<f64> = ts.iter().map(|t| 1000.0 * t.mass_kg).collect();
                let actions: Vec<f64> = ts.iter().map(|t| (t.states - 1) as f64).collect();
                if let Some((value, n, ci95)) = stats::bootstrap_ratio(&grams, &actions, c.seed) {
                    rows.push(
                        Row::new(
                            format!(
                                "{} on {d} paths: weight per action (jammed = 0; all mass over all actions)",
                                policy.name()
                            ),
                            "g",
                            Ours::Estimate { value, n, ci95 },
                        )
                        .paper(paper.get(&format!("table2.{key}.grams_per_action.{d}"))?),
                    );
                }
            }
        }
        section.table("policies", "Table: per collection policy and per path depth.", rows);
        let dir = view.figures_dir()?;
        let file = figures::render(
            &dir,
            "dataset_jams_by_policy",
            &Chart::Bars {
                title: "Trajectories ending in a jam, by collection policy".into(),
                y_label: "jammed (%, Wilson 95 % interval)".into(),
                bars: jam_bars,
            },
        )?;
        section.figure(format!("figures/{file}"), "Jams per collection policy.");
        let file = figures::render(
            &dir,
            "dataset_mass_by_policy",
            &Chart::Bars {
                title: "Excavated mass per trajectory, by collection policy".into(),
                y_label: "mass (g; jammed = 0; 95 % interval of the mean)".into(),
                bars: mass_bars,
            },
        )?;
        section.figure(format!("figures/{file}"), "Excavated mass per collection policy.");
        let missing: Vec<&str> = CollectionPolicy::ALL
            .iter()
            .filter(|p| !s.trajectories.iter().any(|t| t.policy == **p))
            .map(|p| p.name())
            .collect();
        section.claim(
            "the dataset mixes random actions, Follow, Closed-loop, Open-loop and stochastic Follow (Sec. VI-A)",
            Some(missing.is_empty()),
            if missing.is_empty() {
                format!("all five policies occur in the {n} trajectories")
            } else {
                format!("missing at this scale ({n} trajectories): {}", missing.join(", "))
            },
        );
        dataset_section(view, &s, &mut section)?;
        report::dynamics_section(view, &mut section)?;
        mpc::section(view, &mut section)?;
        Ok(section)
    }
}

fn collect(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let log = env.file(LOG);
    let shard = env.shard;
    let summary = collection::collect(&config.collect, shard, &log, env.sink())?;
    output(&summary)
}

fn merge(
    config: &Config,
    shards: &[PathBuf],
    env: &mut StageEnv<'_>,
) -> anyhow::Result<StageOutput> {
    let mut parts = Vec::new();
    for dir in shards {
        let bytes = std::fs::read(dir.join("summary.json"))?;
        let summary: CollectionSummary = serde_json::from_slice(&bytes)?;
        parts.push((summary, dir.join(LOG)));
    }
    let summary = collection::merge(&config.collect, &parts, &env.file(LOG))?;
    output(&summary)
}

fn dataset(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let dir = env.inputs.get("collect").cloned().ok_or_else(|| anyhow::anyhow!("no collect"))?;
    let bytes = std::fs::read(dir.join("summary.json"))?;
    let collected: CollectionSummary = serde_json::from_slice(&bytes)?;
    let (report, _) = prepare_dataset(&dir.join(LOG), &collected.trajectories, &config.dataset)?;
    let s = &report.split;
    StageOutput::new(
        &report,
        &[
            ("train", s.train.len() as f64),
            ("validation", s.validation.len() as f64),
            ("test", s.test.len() as f64),
        ],
    )
}

fn output(summary: &CollectionSummary) -> anyhow::Result<StageOutput> {
    StageOutput::new(
        summary,
        &[
            ("trajectories", summary.trajectories.len() as f64),
            ("states", summary.states() as f64),
            ("simulated_s", summary.simulated_s()),
        ],
    )
}

/// The split and the windows (Sec. VI-B).
fn dataset_section(
    view: &RunView<'_, Config>,
    collected: &CollectionSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let paper = numbers(PaperName::ZhuRocks)?;
    let d: DatasetReport = view.summary("dataset")?;
    let c = &view.config.dataset;
    section.heading("Dataset for dynamics learning (Sec. VI-B)");
    section.text(format!(
        "Split by trajectory, per collection policy and path depth (seed {}); windows of l = {} \
         history states and k = {} predicted ones, each trajectory's start padded with l - 1 \
         copies of its first state (docs/papers.md). State statistics from the training split.",
        c.split.seed, c.window.history, c.window.horizon
    ));
    let value = |v: f64| Ours::Value { value: v };
    let policy_of =
        |id: &u32| collected.trajectories.iter().find(|t| t.id == *id).map(|t| t.policy);
    let policies = |ids: &[u32]| Ours::Text {
        text: CollectionPolicy::ALL
            .iter()
            .filter(|p| ids.iter().any(|id| policy_of(id) == Some(**p)))
            .map(|p| p.name())
            .collect::<Vec<_>>()
            .join(", "),
    };
    let s = &d.split;
    let mut rows = vec![
        Row::new(
            "trajectories read / recorded",
            "",
            Ours::Text { text: format!("{} / {}", d.read, d.expected) },
        ),
        Row::new(
            "trajectories: train / validation / test",
            "",
            Ours::Text {
                text: format!("{} / {} / {}", s.train.len(), s.validation.len(), s.test.len()),
            },
        )
        .paper(paper.get("dataset.split")?),
        Row::new(
            "windows: train / validation / test",
            "",
            Ours::Text { text: format!("{} / {} / {}", d.windows[0], d.windows[1], d.windows[2]) },
        ),
        Row::new("policies in training", "", policies(&s.train)),
        Row::new("policies in validation", "", policies(&s.validation)),
        Row::new("policies in test", "", policies(&s.test)),
        Row::new("trajectories too short for a window", "", value(d.too_short.len() as f64)),
    ];
    if !s.train_only.is_empty() {
        rows.push(Row::new(
            "policies too small to split (training only)",
            "",
            Ours::Text {
                text: s.train_only.iter().map(|p| p.name()).collect::<Vec<_>>().join(", "),
            },
        ));
    }
    if let Some(damage) = &d.damage {
        rows.push(Row::new(
            "log damage (trajectories after it unused)",
            "",
            Ours::Text { text: damage.clone() },
        ));
    }
    section.table("split", "Table: the dataset split.", rows);
    Ok(())
}

fn depth_name(depth: Depth) -> &'static str {
    match depth {
        Depth::Shallow => "shallow",
        Depth::Medium => "medium",
        Depth::Deep => "deep",
    }
}
