//! zhu-rocks' pipeline: the dataset of Sec. VI-A recorded in the rock world (shardable by
//! trajectory). Dynamics learning (Table I, Figs. 5-6) and the MPC evaluation (Table II) build on
//! it.

use std::path::PathBuf;

use excavo_plan::collection::{self, CollectionConfig, CollectionPolicy, CollectionSummary};
use excavo_plan::path::Depth;
use serde::{Deserialize, Serialize};

use crate::figures::{self, Bar, Chart};
use crate::papers::{PaperName, numbers};
use crate::pipeline::{Paper, RunView, Stage, StageEnv, StageOutput};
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
        Ok(config.collect.validate()?)
    }

    fn stages() -> Vec<Stage<Config>> {
        vec![Stage {
            name: "collect",
            inputs: &[],
            shardable: true,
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
        }]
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

fn depth_name(depth: Depth) -> &'static str {
    match depth {
        Depth::Shallow => "shallow",
        Depth::Medium => "medium",
        Depth::Deep => "deep",
    }
}
