//! cloud-rassor's pipeline: the simulator check, a scripted excavation cycle in the 2D and the 3D
//! simulator. The task environments, Q-learning, DQN, the auto-dig and teleoperation baselines
//! and the efficiency table build on these simulators.

use excavo_sim::regolith::{self, Config2d, Config3d, CycleScript, CycleSummary, read_log_2d};
use serde::{Deserialize, Serialize};

use crate::figures::{self, Chart, Series};
use crate::papers::{PaperName, numbers};
use crate::pipeline::{Paper, RunView, Stage, StageEnv, StageOutput};
use crate::profile::Profile;
use crate::report::{Ours, Row, Section};

/// The pipeline.
pub(crate) struct CloudRassor;

/// Its config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Config {
    /// The 2D cycle.
    pub(crate) cycle_2d: CycleScript,
    /// The 3D cycle.
    pub(crate) cycle_3d: CycleScript,
    /// The 2D simulator (excavo's default unless given).
    #[serde(default)]
    pub(crate) sim2d: Config2d,
    /// The 3D simulator (excavo's default unless given).
    #[serde(default)]
    pub(crate) sim3d: Config3d,
}

impl Paper for CloudRassor {
    type Config = Config;
    const NAME: &'static str = "cloud-rassor";
    const TITLE: &'static str =
        "cloud-rassor — Towards Autonomous Lunar Resource Excavation via Deep RL";

    fn profile(profile: Profile) -> &'static str {
        crate::profiles!("cloud-rassor", profile)
    }

    fn validate(config: &Config) -> anyhow::Result<()> {
        config.cycle_2d.validate()?;
        config.cycle_3d.validate()?;
        config.sim2d.validate()?;
        config.sim3d.validate()?;
        Ok(())
    }

    fn stages() -> Vec<Stage<Config>> {
        vec![
            Stage {
                name: "cycle-2d",
                inputs: &[],
                shardable: false,
                config: |c| Ok(serde_json::json!({ "script": c.cycle_2d, "sim": c.sim2d })),
                run: cycle_2d,
                merge: None,
            },
            Stage {
                name: "cycle-3d",
                inputs: &[],
                shardable: false,
                config: |c| Ok(serde_json::json!({ "script": c.cycle_3d, "sim": c.sim3d })),
                run: cycle_3d,
                merge: None,
            },
        ]
    }

    fn report(view: &RunView<'_, Config>) -> anyhow::Result<Section> {
        let paper = numbers(PaperName::CloudRassor)?;
        let two: CycleSummary = view.summary("cycle-2d")?;
        let three: CycleSummary = view.summary("cycle-3d")?;
        let mut section = Section::default();
        section.cite(&paper);
        section.heading("Simulator check: a scripted excavation cycle");
        section.text(
            "Both drums held 3 cm below the surface by a proportional script on the pseudo \
             time-of-flight heights while the robot drives forward, until the drums are full, the \
             robot leaves the dig site or the time is up. This exercises each simulator end to end; \
             it is not one of the paper's controllers (the learners and the auto-dig and \
             teleoperation baselines are compared in the pipeline that builds on this one).",
        );
        let value = |v: f64| Ours::Value { value: v };
        let mut rows = Vec::new();
        for (name, s, drum) in [
            ("2D", &two, view.config.sim2d.drum_speed),
            ("3D", &three, view.config.cycle_3d.drum_speed),
        ] {
            rows.push(Row::new(format!("{name}: simulated time"), "s", value(s.simulated_s)));
            rows.push(Row::new(
                format!("{name}: regolith taken, front / rear"),
                "cm³",
                Ours::Text {
                    text: format!("{:.0} / {:.0}", 1e6 * s.volume_m3[0], 1e6 * s.volume_m3[1]),
                },
            ));
            rows.push(Row::new(format!("{name}: charge drawn"), "Ah", value(s.used_ah)));
            rows.push(Row::new(format!("{name}: mean bus power"), "W", value(s.mean_power_w)));
            rows.push(Row::new(
                format!("{name}: cumulative volume / mean power"),
                "cm³/W",
                value(s.efficiency_cm3_per_w),
            ));
            rows.push(Row::new(
                format!("{name}: drums full after"),
                "s",
                match s.full_at_s {
                    Some(t) => value(t),
                    None => Ours::Text { text: "not full".into() },
                },
            ));
            let row = Row::new(format!("{name}: drum speed"), "rad/s", value(drum));
            rows.push(if name == "3D" { row.paper(paper.get("sim3d.drum_speed")?) } else { row });
        }
        section.table("cycle", "Table: one scripted cycle per simulator.", rows);
        // Drum heights and cumulative volume over the 2D cycle, from its log.
        let log = view.stage_dir("cycle-2d")?.join("cycle2d.mcap");
        let log = read_log_2d(&excavo_sim::mcap_log::read_file(&log)?)?.whole()?;
        let mut cumulative = 0.0;
        let (mut front, mut rear, mut volume) = (Vec::new(), Vec::new(), Vec::new());
        for s in &log.samples {
            cumulative += s.readings.removed[0] + s.readings.removed[1];
            front.push((s.time_s, 100.0 * s.readings.drum_heights[0]));
            rear.push((s.time_s, 100.0 * s.readings.drum_heights[1]));
            volume.push((s.time_s, 1e6 * cumulative));
        }
        let dir = view.figures_dir()?;
        let file = figures::render(
            &dir,
            "cycle2d_drum_heights",
            &Chart::Lines {
                title: "2D cycle: drum heights above the surface (cf. Figs. 13-14)".into(),
                x_label: "time (s)".into(),
                y_label: "drum height above surface (cm)".into(),
                series: vec![
                    Series { name: "front".into(), colour: 0, points: front, band: None },
                    Series { name: "rear".into(), colour: 1, points: rear, band: None },
                ],
            },
        )?;
        section.figure(format!("figures/{file}"), "2D cycle: pseudo time-of-flight drum heights.");
        let file = figures::render(
            &dir,
            "cycle2d_cumulative_volume",
            &Chart::Lines {
                title: "2D cycle: cumulative regolith volume (cf. Fig. 16)".into(),
                x_label: "time (s)".into(),
                y_label: "cumulative volume (cm³)".into(),
                series: vec![Series {
                    name: "scripted cycle".into(),
                    colour: 2,
                    points: volume,
                    band: None,
                }],
            },
        )?;
        section.figure(format!("figures/{file}"), "2D cycle: cumulative volume.");
        section.claim(
            "regolith is excavated in both simulators (the premise of Secs. III and IV)",
            Some(
                two.volume_m3.iter().sum::<f64>() > 0.0
                    && three.volume_m3.iter().sum::<f64>() > 0.0,
            ),
            format!(
                "2D {:.0} cm³ in {:.0} s, 3D {:.0} cm³ in {:.0} s",
                1e6 * two.volume_m3.iter().sum::<f64>(),
                two.simulated_s,
                1e6 * three.volume_m3.iter().sum::<f64>(),
                three.simulated_s
            ),
        );
        Ok(section)
    }
}

fn cycle_2d(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let log = env.file("cycle2d.mcap");
    let s = regolith::run_cycle_2d(&config.sim2d, &config.cycle_2d, &log, env.sink())?;
    StageOutput::new(&s, &[("steps", s.steps as f64)])
}

fn cycle_3d(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let log = env.file("cycle3d.mcap");
    let s = regolith::run_cycle_3d(&config.sim3d, &config.cycle_3d, &log, env.sink())?;
    StageOutput::new(&s, &[("steps", s.steps as f64)])
}
