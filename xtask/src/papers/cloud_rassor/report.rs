//! cloud-rassor's report section: the simulator check, the 2D and 3D learning curves (Figs. 6-7,
//! 11-12), and the evaluation table of efficiency, balance and charge beside the paper's
//! numbers with the drum-height, efficiency and volume curves (Figs. 13-16).

use excavo_rl::dqn::DqnConfig;
use excavo_rl::log::EpisodeRecord;
use excavo_rl::tasks::selection::{Candidate, VALIDATION_FIRST_SEED};
use excavo_rl::tasks::training::{ActionGaps, DqnTraining3d, SeedRun2d, SeedRun3d, Training};
use excavo_rl::tasks::trench3d::Outcome3d;
use excavo_rl::tasks::trials::{Evaluation3d, Method, TrialMetrics, TrialSeries};
use excavo_sim::regolith::{CycleSummary, OperatorConfig, read_log_2d};

use super::Config;
use crate::figures::{self, Bar, Chart, Series};
use crate::papers::{PaperName, numbers};
use crate::pipeline::RunView;
use crate::report::{Ours, PaperNumbers, Row, Section};
use crate::stats::{self, MeanStat, all_of, separated};

/// Palette index per method, the same in every figure (the paper: learner red, auto dig green,
/// teleoperation blue).
fn colour(method: Method) -> usize {
    match method {
        Method::Learner => 0,
        Method::AutoDig => 1,
        Method::Teleoperation => 2,
    }
}

fn label(method: Method) -> &'static str {
    match method {
        Method::Learner => "DQN learner",
        Method::AutoDig => "auto dig",
        Method::Teleoperation => "teleoperation (our operator model)",
    }
}

/// The report section.
pub(super) fn section(view: &RunView<'_, Config>) -> anyhow::Result<Section> {
    let paper = numbers(PaperName::CloudRassor)?;
    let mut section = Section::default();
    section.cite(&paper);
    simulator_check(view, &paper, &mut section)?;
    learning_2d(view, &mut section)?;
    learning_3d(view, &paper, &mut section)?;
    evaluation(view, &paper, &mut section)?;
    Ok(section)
}

fn value(v: f64) -> Ours {
    Ours::Value { value: v }
}

fn simulator_check(
    view: &RunView<'_, Config>,
    paper: &PaperNumbers,
    section: &mut Section,
) -> anyhow::Result<()> {
    let two: CycleSummary = view.summary("cycle-2d")?;
    let three: CycleSummary = view.summary("cycle-3d")?;
    section.heading("Simulator check: a scripted excavation cycle");
    section.text(
        "Both drums held 3 cm below the surface by a proportional script on the pseudo \
         time-of-flight heights while the robot drives forward, until the drums are full, the \
         robot leaves the dig site or the time is up: each simulator end to end (terrain, drums, \
         currents, power, battery, logs). Not one of the paper's controllers.",
    );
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
        rows.push(Row::new(format!("{name}: mean bus power"), "W", value(s.mean_power_w)));
        let row = Row::new(format!("{name}: drum speed"), "rad/s", value(drum));
        rows.push(if name == "3D" { row.paper(paper.get("sim3d.drum_speed")?) } else { row });
    }
    section.table("cycle", "Table: one scripted cycle per simulator.", rows);
    let log = view.stage_dir("cycle-2d")?.join("cycle2d.mcap");
    let log = read_log_2d(&excavo_sim::mcap_log::read_file(&log)?)?.whole()?;
    let (mut front, mut rear) = (Vec::new(), Vec::new());
    for s in &log.samples {
        front.push((s.time_s, 100.0 * s.readings.drum_heights[0]));
        rear.push((s.time_s, 100.0 * s.readings.drum_heights[1]));
    }
    let file = figures::render(
        &view.figures_dir()?,
        "cycle2d_drum_heights",
        &Chart::Lines {
            title: "2D scripted cycle: drum heights above the surface".into(),
            x_label: "time (s)".into(),
            y_label: "drum height above surface (cm)".into(),
            series: vec![
                Series { name: "front".into(), colour: 0, points: front, band: None },
                Series { name: "rear".into(), colour: 1, points: rear, band: None },
            ],
        },
    )?;
    section.figure(format!("figures/{file}"), "2D scripted cycle: pseudo time-of-flight heights.");
    section.claim(
        "regolith is excavated in both simulators (the premise of Secs. III and IV)",
        Some(two.volume_m3.iter().sum::<f64>() > 0.0 && three.volume_m3.iter().sum::<f64>() > 0.0),
        format!(
            "2D {:.0} cm³ in {:.0} s, 3D {:.0} cm³ in {:.0} s",
            1e6 * two.volume_m3.iter().sum::<f64>(),
            two.simulated_s,
            1e6 * three.volume_m3.iter().sum::<f64>(),
            three.simulated_s
        ),
    );
    Ok(())
}

/// A curve's `(x, mean)` points and its `(x, low, high)` band.
type MeanBand = (Vec<(f64, f64)>, Vec<(f64, f64, f64)>);

/// Per seed, the mean of `value(episode)` over the episodes ending in each of `bins` equal
/// ranges of env steps; then the mean over seeds and a band of one standard deviation.
fn binned_curve(runs: &[Vec<(u64, f64)>], total_steps: u64, bins: usize) -> MeanBand {
    let width = (total_steps as f64 / bins as f64).max(1.0);
    let mut per_bin: Vec<Vec<f64>> = vec![Vec::new(); bins];
    for run in runs {
        let mut sums = vec![(0.0, 0usize); bins];
        for &(step, v) in run {
            let b = (((step.max(1) - 1) as f64 / width) as usize).min(bins - 1);
            sums[b].0 += v;
            sums[b].1 += 1;
        }
        for (b, (sum, n)) in sums.into_iter().enumerate() {
            if n > 0 {
                per_bin[b].push(sum / n as f64);
            }
        }
    }
    let (mut points, mut band) = (Vec::new(), Vec::new());
    for (b, values) in per_bin.iter().enumerate() {
        if let Some(s) = stats::mean_stat(values) {
            let x = (b as f64 + 0.5) * width;
            points.push((x, s.mean));
            band.push((x, s.mean - s.std, s.mean + s.std));
        }
    }
    (points, band)
}

/// A learning-curve figure of one quantity per episode.
fn curve_figure(
    view: &RunView<'_, Config>,
    stem: &str,
    title: &str,
    y_label: &str,
    runs: &[Vec<(u64, f64)>],
    total_steps: u64,
) -> anyhow::Result<String> {
    let (points, band) = binned_curve(runs, total_steps, 40);
    figures::render(
        &view.figures_dir()?,
        stem,
        &Chart::Lines {
            title: title.into(),
            x_label: "env steps".into(),
            y_label: y_label.into(),
            series: vec![Series {
                name: format!("mean over {} seeds (band: 1 std)", runs.len()),
                colour: 0,
                points,
                band: Some(band),
            }],
        },
    )
}

fn per_episode(episodes: &[EpisodeRecord], f: impl Fn(&EpisodeRecord) -> f64) -> Vec<(u64, f64)> {
    episodes.iter().map(|e| (e.step, f(e))).collect()
}

/// Mean of the first and the last fifth of each seed's episodes (of `f`), over seeds.
fn first_and_last(runs: &[Vec<(u64, f64)>]) -> (Option<MeanStat>, Option<MeanStat>) {
    let fifth = |run: &Vec<(u64, f64)>, last: bool| {
        let k = (run.len() / 5).max(1).min(run.len());
        let part = if last { &run[run.len() - k..] } else { &run[..k] };
        part.iter().map(|p| p.1).sum::<f64>() / part.len().max(1) as f64
    };
    let firsts: Vec<f64> = runs.iter().filter(|r| !r.is_empty()).map(|r| fifth(r, false)).collect();
    let lasts: Vec<f64> = runs.iter().filter(|r| !r.is_empty()).map(|r| fifth(r, true)).collect();
    (stats::mean_stat(&firsts), stats::mean_stat(&lasts))
}

fn mean_row(quantity: String, unit: &str, values: &[f64]) -> Option<Row> {
    stats::mean_stat(values).map(|s| Row::new(quantity, unit, Ours::Mean(s)))
}

/// The rows of `what` over the first and the last fifth of training; the pair, for a claim.
fn fifth_rows(
    rows: &mut Vec<Row>,
    what: &str,
    (first, last): (Option<MeanStat>, Option<MeanStat>),
) -> Option<(MeanStat, MeanStat)> {
    let (a, b) = (first?, last?);
    rows.push(Row::new(format!("{what}, first fifth of training"), "", Ours::Mean(a)));
    rows.push(Row::new(format!("{what}, last fifth of training"), "", Ours::Mean(b)));
    Some((a, b))
}

/// Whether a mean lies in `[lo, hi]`: decided where its 95 % interval lies wholly inside or
/// wholly outside (None otherwise: "not decided").
fn inside(s: &MeanStat, lo: f64, hi: f64) -> Option<bool> {
    if s.ci95[0] >= lo && s.ci95[1] <= hi {
        Some(true)
    } else if s.ci95[1] < lo || s.ci95[0] > hi {
        Some(false)
    } else {
        None
    }
}

/// `mean [lo, hi]` of a mean and its 95 % interval, `digits` after the point.
fn with_interval(s: &MeanStat, digits: usize) -> String {
    format!("{:.d$} [{:.d$}, {:.d$}]", s.mean, s.ci95[0], s.ci95[1], d = digits)
}

/// The evidence line of a first-fifth / last-fifth claim.
fn fifths(a: &MeanStat, b: &MeanStat, unit: &str) -> String {
    format!(
        "{:.0} [{:.0}, {:.0}] -> {:.0} [{:.0}, {:.0}]{unit} (first and last fifth, 95 % intervals)",
        a.mean, a.ci95[0], a.ci95[1], b.mean, b.ci95[0], b.ci95[1]
    )
}

/// The claim that the learnt greedy policy returns more than a random one, seed by seed.
fn beats_random(section: &mut Section, claim: &str, greedy: &[f64], random: &[f64]) {
    let better = greedy.iter().zip(random).filter(|(g, r)| g > r).count();
    section.claim(
        claim,
        Some(better == greedy.len()),
        format!("greedy above random in {better} of {} seeds", greedy.len()),
    );
}

fn learning_2d(view: &RunView<'_, Config>, section: &mut Section) -> anyhow::Result<()> {
    let t: Training<SeedRun2d> = view.summary("train-2d")?;
    let c = &view.config.train_2d;
    section.heading("2D: tabular Q-learning (Sec. III-B, Figs. 6-7)");
    section.text(format!(
        "Q-learning (alpha {}, gamma {}) over the 256 states of the seven ToF bits and the \
         direction bit, {} env steps per seed, {} seeds; the greedy policy and a uniformly random \
         one are then run on the same {} evaluation episodes per seed.",
        c.q_learning.alpha,
        c.q_learning.gamma,
        c.steps,
        c.seeds.len(),
        c.eval_episodes
    ));
    let lengths: Vec<_> =
        t.runs.iter().map(|r| per_episode(&r.episodes, |e| e.length as f64)).collect();
    let returns: Vec<_> = t.runs.iter().map(|r| per_episode(&r.episodes, |e| e.ret)).collect();
    let file = curve_figure(
        view,
        "fig6_2d_steps_per_episode",
        "2D Q-learning: steps per episode (cf. Fig. 6)",
        "steps per episode",
        &lengths,
        c.steps,
    )?;
    section.figure(format!("figures/{file}"), "2D: steps per episode over training.");
    let file = curve_figure(
        view,
        "fig7_2d_reward_per_episode",
        "2D Q-learning: reward per episode (cf. Fig. 7)",
        "reward per episode",
        &returns,
        c.steps,
    )?;
    section.figure(format!("figures/{file}"), "2D: reward per episode over training.");
    let greedy: Vec<f64> = t.runs.iter().map(|r| r.greedy.mean_return()).collect();
    let random: Vec<f64> = t.runs.iter().map(|r| r.random.mean_return()).collect();
    let mean_length =
        |e: &excavo_rl::Evaluation| mean(&e.lengths.iter().map(|l| *l as f64).collect::<Vec<_>>());
    let greedy_len: Vec<f64> = t.runs.iter().map(|r| mean_length(&r.greedy)).collect();
    let random_len: Vec<f64> = t.runs.iter().map(|r| mean_length(&r.random)).collect();
    let mut rows = Vec::new();
    rows.extend(mean_row("greedy policy: mean return per seed".into(), "", &greedy));
    rows.extend(mean_row("random policy: mean return per seed".into(), "", &random));
    rows.extend(mean_row("greedy policy: steps per episode".into(), "", &greedy_len));
    rows.extend(mean_row("random policy: steps per episode".into(), "", &random_len));
    let steps = fifth_rows(&mut rows, "steps per episode", first_and_last(&lengths));
    let reward = fifth_rows(&mut rows, "reward per episode", first_and_last(&returns));
    let visited: Vec<f64> = t.runs.iter().map(|r| r.states_visited as f64).collect();
    rows.extend(mean_row("states with learned values (of 256)".into(), "", &visited));
    section.table("train_2d", "Table: 2D Q-learning, per seed.", rows);
    beats_random(
        section,
        "Q-learning learns to trench in the 2D simulator (greedy beats random)",
        &greedy,
        &random,
    );
    if let Some((a, b)) = reward {
        section.claim(
            "reward per episode rises over 2D training (Fig. 7)",
            separated(&a, &b, true),
            fifths(&a, &b, ""),
        );
    }
    if let Some((a, b)) = steps {
        let rises = b.mean > a.mean;
        section.claim(
            "steps per episode rise over 2D training (Fig. 6)",
            separated(&a, &b, true),
            fifths(&a, &b, " steps"),
        );
        let (g, r) = (mean(&greedy_len), mean(&random_len));
        if !rises {
            let mut why = format!(
                "Why: a uniformly random policy's episodes last {r:.0} steps and the greedy \
                 policy's {g:.0} (the limit is {}), while training episodes late in training \
                 last {:.0}. ",
                c.task.max_steps, b.mean
            );
            if g > 2.0 * b.mean {
                why += "The learned policy itself stays in the trench far longer than the \
                        training episodes do: it digs as deep as the bins let it see, near the \
                        depth at which a driving drum sticks, so one exploratory action there \
                        ends the episode. The training curve measures exploration at the final \
                        epsilon, not the policy. ";
            } else {
                why += "The learned policy ends its episodes sooner than a random one: it \
                        trades time in the site for regolith per step. ";
            }
            if r > a.mean {
                why += "Nor do our early episodes start short: a random policy seldom buries a \
                        drum deep enough to stick, so it wanders the site for a long time, where \
                        the paper's early learner got stuck.";
            }
            section.text(why);
        }
    }
    Ok(())
}

/// Which of Table 2's values (and its plain DQN) a run's DQN departs from, as a sentence.
fn table_2_departures(dqn: &DqnConfig) -> String {
    let paper = DqnConfig::cloud_rassor();
    let mut departs = Vec::new();
    let mut differs = |name: &str, ours: String, table: String| {
        if ours != table {
            departs.push(format!("{name} {ours} (Table 2: {table})"));
        }
    };
    differs("lr", dqn.learning_rate.to_string(), paper.learning_rate.to_string());
    differs(
        "final epsilon",
        dqn.exploration_final_eps.to_string(),
        paper.exploration_final_eps.to_string(),
    );
    differs("gamma", dqn.gamma.to_string(), paper.gamma.to_string());
    differs("tau", dqn.tau.to_string(), paper.tau.to_string());
    differs("buffer", dqn.buffer_size.to_string(), paper.buffer_size.to_string());
    differs("network", format!("{:?}", dqn.hidden), format!("{:?}", paper.hidden));
    if dqn.double_q {
        departs.push("Double DQN targets (eq. 4 is plain DQN's)".into());
    }
    if departs.is_empty() {
        "These are Table 2's values and eq. (4)'s plain DQN.".into()
    } else {
        format!("This run departs from the paper in: {}.", departs.join("; "))
    }
}

fn learning_3d(
    view: &RunView<'_, Config>,
    paper: &PaperNumbers,
    section: &mut Section,
) -> anyhow::Result<()> {
    let t: Training<SeedRun3d> = view.summary("train-3d")?;
    let c = &view.config.train_3d;
    section.heading("3D: DQN (Sec. VI-A, Figs. 11-12)");
    section.text(format!(
        "{} (lr {}, final epsilon {}, gamma {}, tau {}, buffer {}, {:?}) for {} env steps per \
         seed ({} physics frames of {:.3} s each), {} seeds. {}",
        if c.dqn.double_q { "Double DQN" } else { "DQN" },
        c.dqn.learning_rate,
        c.dqn.exploration_final_eps,
        c.dqn.gamma,
        c.dqn.tau,
        c.dqn.buffer_size,
        c.dqn.hidden,
        c.dqn.total_steps,
        c.task.frames_per_step,
        c.task.sim.dt,
        c.seeds.len(),
        table_2_departures(&c.dqn),
    ));
    let total = c.dqn.total_steps;
    let returns: Vec<_> = t.runs.iter().map(|r| per_episode(&r.episodes, |e| e.ret)).collect();
    let lengths: Vec<_> =
        t.runs.iter().map(|r| per_episode(&r.episodes, |e| e.length as f64)).collect();
    let efficiency: Vec<Vec<(u64, f64)>> = t
        .runs
        .iter()
        .map(|r| {
            r.episodes.iter().zip(&r.stats).map(|(e, s)| (e.step, s.efficiency_cm3_per_j)).collect()
        })
        .collect();
    for (stem, title, y, runs, caption) in [
        (
            "fig11_3d_return",
            "3D DQN: return per episode",
            "return",
            &returns,
            "3D: return per episode.",
        ),
        (
            "fig11_3d_steps_per_episode",
            "3D DQN: steps per episode (cf. Fig. 11)",
            "steps per episode",
            &lengths,
            "3D: steps per episode over training.",
        ),
        (
            "fig12_3d_efficiency",
            "3D DQN: efficiency per episode (cf. Fig. 12)",
            "efficiency (cm³/J)",
            &efficiency,
            "3D: excavation efficiency (volume over bus energy) per training episode.",
        ),
    ] {
        let file = curve_figure(view, stem, title, y, runs, total)?;
        section.figure(format!("figures/{file}"), caption);
    }
    let episodes: Vec<f64> = t.runs.iter().map(|r| r.episodes.len() as f64).collect();
    let mean_len: Vec<f64> =
        lengths.iter().map(|run| mean(&run.iter().map(|p| p.1).collect::<Vec<_>>())).collect();
    let greedy: Vec<f64> = t.runs.iter().map(|r| r.greedy.mean_return()).collect();
    let random: Vec<f64> = t.runs.iter().map(|r| r.random.mean_return()).collect();
    let full: u64 = t
        .runs
        .iter()
        .map(|r| r.stats.iter().filter(|s| s.outcome == Outcome3d::Full).count() as u64)
        .sum();
    let all: u64 = t.runs.iter().map(|r| r.stats.len() as u64).sum();
    let mut rows = vec![
        Row::new("env steps per seed", "", value(total as f64)).paper(paper.get("dqn.steps")?),
    ];
    rows.extend(mean_row("training episodes per seed".into(), "", &episodes));
    if let Some(r) = mean_row("mean steps per training episode".into(), "", &mean_len) {
        rows.push(r.paper(paper.get("dqn.steps_per_episode")?));
    }
    rows.push(Row::new(
        "training episodes ending with full drums",
        "",
        Ours::Proportion(stats::proportion(full, all)),
    ));
    if let Some((a, b)) = fifth_rows(&mut rows, "steps per episode", first_and_last(&lengths)) {
        section.claim(
            "steps per episode fall over 3D training as the learner fills the drums sooner (Fig. 11)",
            separated(&a, &b, false),
            fifths(&a, &b, " steps"),
        );
    }
    rows.extend(mean_row("greedy policy: mean return per seed".into(), "", &greedy));
    rows.extend(mean_row("random policy: mean return per seed".into(), "", &random));
    for run in &t.runs {
        let Some(g) = run.action_gaps else { continue };
        let name = format!("seed {}, one greedy episode ({} steps)", run.seed, g.steps);
        rows.push(Row::new(
            format!("{name}: median gap between the best and the second-best action value"),
            "",
            value(g.median_gap),
        ));
        rows.push(Row::new(format!("{name}: largest action value"), "", value(g.max_value)));
    }
    section.table("train_3d", "Table: 3D DQN training, per seed.", rows);
    selection(c, &t, section);
    let gaps: Vec<ActionGaps> = t.runs.iter().filter_map(|r| r.action_gaps).collect();
    if !gaps.is_empty() {
        let range = |f: fn(&ActionGaps) -> f64| {
            let v = gaps.iter().map(f);
            (v.clone().fold(f64::INFINITY, f64::min), v.fold(f64::NEG_INFINITY, f64::max))
        };
        let span = |(lo, hi): (f64, f64), digits: usize| {
            if lo == hi {
                format!("{lo:.digits$}")
            } else {
                format!("{lo:.digits$} to {hi:.digits$}")
            }
        };
        let gap = span(range(|g| g.median_gap), 3);
        let largest = span(range(|g| g.max_value), 1);
        section.text(format!(
            "Along one greedy episode per seed, the median gap between the best and the \
             second-best action value is {gap}, where the largest values are {largest} (a step \
             reward of 1 at gamma {} discounts to about {:.0}): the greedy choice rests on \
             differences of that size.",
            c.dqn.gamma,
            1.0 / (1.0 - f64::from(c.dqn.gamma)),
        ));
    }
    beats_random(
        section,
        "DQN learns the 3D trenching task (greedy beats random)",
        &greedy,
        &random,
    );
    Ok(())
}

/// Which network each seed deploys where the run selects, against its last one.
fn selection(c: &DqnTraining3d, t: &Training<SeedRun3d>, section: &mut Section) {
    let Some(s) = &c.selection else { return };
    section.text(format!(
        "Beyond the paper, which deploys its converged learner: each seed deploys the network of \
         the checkpoint (every {} steps, from step {}) that fills the most of {} greedy \
         validation episodes (seeds from {VALIDATION_FIRST_SEED}, disjoint from training's and \
         the trials'), the most efficient over its filled episodes among equals.",
        c.checkpoint_every, s.from_step, s.episodes
    ));
    let mut rows = Vec::new();
    let describe = |c: &Candidate| {
        if c.filled == 0 {
            format!("0 of {} filled", c.episodes)
        } else {
            format!(
                "{} of {} filled, {:.2} cm³/J over the filled",
                c.filled, c.episodes, c.filled_efficiency
            )
        }
    };
    for run in &t.runs {
        let Some(log) = &run.selection else { continue };
        let at = |step: u64| log.candidates.iter().find(|c| c.step == step);
        let chosen = at(log.chosen_step).map_or_else(|| "not scored".into(), describe);
        rows.push(Row::new(
            format!("seed {}: deployed the network of step {}", run.seed, log.chosen_step),
            "",
            Ours::Text { text: chosen },
        ));
        if let Some(last) = log.candidates.last().filter(|l| l.step != log.chosen_step) {
            rows.push(Row::new(
                format!("seed {}: the last network (step {})", run.seed, last.step),
                "",
                Ours::Text { text: describe(last) },
            ));
        }
    }
    section.table("train_3d_selection", "Table: the network each seed deploys.", rows);
}

/// Mean and standard deviation over the trials still running at each time of the grid.
fn over_time(series: &[TrialSeries], pick: impl Fn(&TrialSeries) -> &Vec<f64>) -> MeanBand {
    let longest = series.iter().map(|s| s.time_s.len()).max().unwrap_or(0);
    let (mut points, mut band) = (Vec::new(), Vec::new());
    for k in 0..longest {
        let running: Vec<&TrialSeries> = series.iter().filter(|s| s.time_s.len() > k).collect();
        let values: Vec<f64> = running.iter().map(|s| pick(s)[k]).collect();
        if let Some(stat) = stats::mean_stat(&values) {
            let t = running[0].time_s[k];
            points.push((t, stat.mean));
            band.push((t, stat.mean - stat.std, stat.mean + stat.std));
        }
    }
    (points, band)
}

/// One of a trial's series.
type Pick = fn(&TrialSeries) -> &Vec<f64>;

fn front(s: &TrialSeries) -> &Vec<f64> {
    &s.front_height_cm
}

fn rear(s: &TrialSeries) -> &Vec<f64> {
    &s.rear_height_cm
}

fn efficiency_of(s: &TrialSeries) -> &Vec<f64> {
    &s.efficiency
}

fn cumulative(s: &TrialSeries) -> &Vec<f64> {
    &s.cumulative_cm3
}

fn method_figure(
    view: &RunView<'_, Config>,
    e: &Evaluation3d,
    stem: &str,
    title: &str,
    y_label: &str,
    pick: Pick,
) -> anyhow::Result<String> {
    let series = Method::ALL
        .into_iter()
        .filter(|m| !e.of(*m).series.is_empty())
        .map(|m| {
            let (points, band) = over_time(&e.of(m).series, pick);
            Series { name: label(m).into(), colour: colour(m), points, band: Some(band) }
        })
        .collect();
    figures::render(
        &view.figures_dir()?,
        stem,
        &Chart::Lines {
            title: title.into(),
            x_label: "time (s)".into(),
            y_label: y_label.into(),
            series,
        },
    )
}

fn values(trials: &[TrialMetrics], f: impl Fn(&TrialMetrics) -> f64) -> Vec<f64> {
    trials.iter().map(f).collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn evaluation(
    view: &RunView<'_, Config>,
    paper: &PaperNumbers,
    section: &mut Section,
) -> anyhow::Result<()> {
    let e: Evaluation3d = view.summary("evaluate")?;
    let task = &view.config.train_3d.task;
    section.heading("Evaluation: learner, auto dig and teleoperation (Sec. VI-B, Figs. 13-16)");
    section.text(format!(
        "Every method performs the same task: fill both drum pairs to {} kg each on a flat dig \
         site, drums at {} rad/s, trial i of every method from the same seed (start position and \
         arm angles jittered by ±{} m and ±{} rad). The learner's trials cycle through the trained \
         seeds' greedy policies ({}). Auto dig is PD on each arm pair's drum current (setpoint {} A, \
         deadband {} A, wheels at {} rad/s). The teleoperation rows are **our operator model**, not \
         a person: it watches one arm at a time (switching every {} s{}), judges drum height \
         with {} m of noise, reacts after {} s and presses coarse buttons; the paper's numbers \
         beside it are a trained robotics engineer's. Efficiency is the cumulative volume over the cumulative \
         bus energy (cm³/J; the paper prints \"cm³/W\" and computes it \"by dividing cumulative \
         regolith excavated by power\"; our reading, docs/papers.md: the only one under which \
         the paper's charge figure and its ordering agree); the second efficiency row is the \
         other reading, the time average of cumulative volume over the mean bus power since the \
         trial began; balance deviation is the \
         time average of |V_front − V_rear| / mean(V_front, V_rear) after the first 100 cm³; \
         charge compares the mean current (charge over the same period of time).",
        task.fill_target_kg,
        task.drum_speed,
        task.start_jitter_m,
        task.arm_jitter,
        if view.config.train_3d.selection.is_some() {
            "each seed's selected network, above"
        } else {
            "each seed's last network"
        },
        view.config.evaluate.auto_dig.current_setpoint_a,
        view.config.evaluate.auto_dig.deadband_a,
        view.config.evaluate.auto_dig.wheel_speed,
        view.config.evaluate.operator.attention_s,
        if view.config.evaluate.operator.attention_s == OperatorConfig::default().attention_s {
            ", the span at which its front/rear imbalance matches the paper's operator's 62.64 %, \
             docs/papers.md"
        } else {
            ""
        },
        view.config.evaluate.operator.height_noise_m,
        view.config.evaluate.operator.reaction_s,
    ));
    let key = |m: Method| m.name();
    let mut rows = Vec::new();
    let mut bars = Vec::new();
    let mut effs = Vec::new();
    let auto_power = mean(&values(&e.auto_dig.trials, |t| t.mean_power_w));
    let auto_current = mean(&values(&e.auto_dig.trials, TrialMetrics::mean_current_a));
    for m in Method::ALL {
        let trials = &e.of(m).trials;
        if trials.is_empty() {
            continue;
        }
        let name = label(m);
        let n = trials.len() as u64;
        rows.push(
            Row::new(format!("{name}: trials"), "", value(n as f64))
                .paper(paper.get(&format!("trials.{}", key(m)))?),
        );
        let eff = values(trials, |t| t.efficiency_cm3_per_j);
        if let Some(s) = stats::mean_stat(&eff) {
            rows.push(
                Row::new(format!("{name}: efficiency, volume over energy"), "cm³/J", Ours::Mean(s))
                    .paper(paper.get(&format!("efficiency.{}", key(m)))?),
            );
            if let Some(avg) =
                stats::mean_stat(&values(trials, |t| t.time_averaged_efficiency_cm3_per_w))
            {
                rows.push(Row::new(
                    format!("{name}: efficiency, time average of volume over mean power (second reading)"),
                    "cm³/W",
                    Ours::Mean(avg),
                ));
            }
            bars.push(Bar {
                label: name.split(' ').next().unwrap_or(name).into(),
                colour: colour(m),
                value: s.mean,
                interval: Some((s.ci95[0], s.ci95[1])),
            });
            effs.push((m, s));
        }
        if let Some(s) = stats::mean_stat(&values(trials, |t| t.balance_deviation_pct)) {
            rows.push(
                Row::new(format!("{name}: front/rear balance deviation"), "%", Ours::Mean(s))
                    .paper(paper.get(&format!("balance.{}", key(m)))?),
            );
        }
        if let Some(s) = stats::mean_stat(&values(trials, |t| t.charge_ah)) {
            rows.push(Row::new(format!("{name}: charge per trial"), "Ah", Ours::Mean(s)));
        }
        if m != Method::AutoDig && auto_current > 0.0 {
            let current = mean(&values(trials, TrialMetrics::mean_current_a));
            let row = Row::new(
                format!("{name}: charge over the same period, relative to auto dig"),
                "%",
                value(100.0 * (current / auto_current - 1.0)),
            );
            rows.push(if m == Method::Learner {
                row.paper(paper.get("charge.learner_vs_auto_dig")?)
            } else {
                row
            });
        }
        if let Some(s) = stats::mean_stat(&values(trials, |t| t.mean_power_w)) {
            rows.push(Row::new(format!("{name}: mean bus power"), "W", Ours::Mean(s)));
        }
        let [filled, time] = fill_rows(name, trials);
        if let Some(row) = filled {
            let learner = m == Method::Learner;
            rows.push(if learner { row.paper(paper.get("learner.filled")?) } else { row });
        }
        rows.extend(time);
        let wh_per_l: Vec<f64> =
            trials.iter().filter_map(TrialMetrics::energy_wh_per_litre).collect();
        rows.extend(mean_row(format!("{name}: energy per litre (ours)"), "Wh/L", &wh_per_l));
    }
    section.table(
        "evaluation",
        "Table: excavation efficiency, balance and charge per method (mean ± std over trials, 95 % t-interval of the mean).",
        rows,
    );
    let file = figures::render(
        &view.figures_dir()?,
        "efficiency_by_method",
        &Chart::Bars {
            title: "Excavation efficiency by method (95 % interval)".into(),
            y_label: "efficiency (cm³/J)".into(),
            bars,
        },
    )?;
    section.figure(format!("figures/{file}"), "Efficiency per method.");
    for (stem, title, y, caption, pick) in [
        (
            "fig13_front_drum_height",
            "Front drum height above the surface (cf. Fig. 13)",
            "height above surface (cm)",
            "Front drums: mean ± 1 std over trials still running.",
            front as Pick,
        ),
        (
            "fig14_rear_drum_height",
            "Rear drum height above the surface (cf. Fig. 14)",
            "height above surface (cm)",
            "Rear drums: mean ± 1 std over trials still running.",
            rear,
        ),
        (
            "fig15_efficiency",
            "Efficiency over the trenching task (cf. Fig. 15)",
            "efficiency (cm³/J)",
            "Efficiency (cumulative volume over cumulative energy) over time, mean ± 1 std.",
            efficiency_of,
        ),
        (
            "fig16_cumulative_volume",
            "Cumulative volume excavated (cf. Fig. 16)",
            "cumulative volume (cm³)",
            "Cumulative volume over time, mean ± 1 std.",
            cumulative,
        ),
    ] {
        let file = method_figure(view, &e, stem, title, y, pick)?;
        section.figure(format!("figures/{file}"), caption);
    }
    ordering(&e, &effs, auto_power, section);
    setpoint_sweep(&e, view.config.evaluate.auto_dig.current_setpoint_a, section);
    behaviour(&e, section);
    per_policy(&e, section);
    scale_and_charge(&e, &effs, paper, section)?;
    Ok(())
}

/// The rows of `name`'s trials that filled the drums and of their time to full drums.
fn fill_rows(name: &str, trials: &[TrialMetrics]) -> [Option<Row>; 2] {
    let full = trials.iter().filter(|t| t.outcome == Outcome3d::Full).count() as u64;
    let filled = (!trials.is_empty()).then(|| {
        Row::new(
            format!("{name}: trials that filled the drums"),
            "",
            Ours::Proportion(stats::proportion(full, trials.len() as u64)),
        )
    });
    let times = times_to_full(trials);
    [filled, mean_row(format!("{name}: time to full drums (filled trials)"), "s", &times)]
}

/// The filled trials' times to full drums (the others have none).
fn times_to_full(trials: &[TrialMetrics]) -> Vec<f64> {
    trials.iter().filter_map(|t| t.time_to_full_s).collect()
}

/// Their mean, where a trial filled.
fn mean_time_to_full(trials: &[TrialMetrics]) -> Option<f64> {
    let t = times_to_full(trials);
    (!t.is_empty()).then(|| mean(&t))
}

fn efficiency_stat(trials: &[TrialMetrics]) -> Option<MeanStat> {
    stats::mean_stat(&values(trials, |t| t.efficiency_cm3_per_j))
}

fn filled_only(trials: &[TrialMetrics]) -> Vec<TrialMetrics> {
    trials.iter().filter(|t| t.outcome == Outcome3d::Full).cloned().collect()
}

/// Whether `higher`'s efficiency is above `lower`'s (95 % intervals apart). A trial that ends
/// unfilled (out of bounds, tilted, timed out) has not done the task, and one that ends early
/// scores its light early drums: where there are such trials, it must hold over the filled
/// trials alone as well.
fn efficiency_above(lower: &[TrialMetrics], higher: &[TrialMetrics]) -> Option<bool> {
    let (Some(lo), Some(hi)) = (efficiency_stat(lower), efficiency_stat(higher)) else {
        return None;
    };
    let all = separated(&lo, &hi, true);
    let (fl, fh) = (filled_only(lower), filled_only(higher));
    if fl.len() == lower.len() && fh.len() == higher.len() {
        return all;
    }
    match (efficiency_stat(&fl), efficiency_stat(&fh)) {
        (Some(lo), Some(hi)) => all_of(&[all, separated(&lo, &hi, true)]),
        _ => None,
    }
}

/// Auto dig from other starting setpoints beside the learner: how much the comparison rests on
/// the one setting the paper leaves to auto dig's operator.
fn setpoint_sweep(e: &Evaluation3d, setpoint_a: f64, section: &mut Section) {
    if e.auto_dig_sweep.is_empty() {
        return;
    }
    let mut points: Vec<(f64, &[TrialMetrics])> =
        e.auto_dig_sweep.iter().map(|p| (p.setpoint_a, p.trials.as_slice())).collect();
    points.push((setpoint_a, &e.auto_dig.trials));
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rows = Vec::new();
    let mut verdicts = Vec::new();
    for (a, trials) in points {
        let name = format!("auto dig from {a} A");
        let Some(s) = efficiency_stat(trials) else { continue };
        rows.push(Row::new(format!("{name}: efficiency"), "cm³/J", Ours::Mean(s)));
        rows.extend(fill_rows(&name, trials).into_iter().flatten());
        if !e.learner.trials.is_empty() {
            let above = efficiency_above(trials, &e.learner.trials);
            let verdict = match above {
                Some(true) => "the learner above",
                Some(false) => "auto dig above",
                None => "not decided",
            };
            verdicts.push(format!("{a} A: {verdict}"));
        }
    }
    section.table(
        "auto_dig_setpoints",
        "Table: auto dig from other starting setpoints, on the same seeds (the operator's steps \
         as in the main trials).",
        rows,
    );
    if !verdicts.is_empty() {
        section.text(format!(
            "The learner's efficiency against auto dig's by auto dig's starting setpoint (95 % \
             intervals): {}.",
            verdicts.join("; ")
        ));
    }
}

/// What each method does (the paper's description of its learner), and its claim lines.
fn behaviour(e: &Evaluation3d, section: &mut Section) {
    let mut rows = Vec::new();
    let mut stat = |m: Method,
                    trials: &[TrialMetrics],
                    what: &str,
                    unit: &str,
                    f: &dyn Fn(&TrialMetrics) -> f64| {
        let s = stats::mean_stat(&values(trials, f));
        if let Some(s) = s {
            rows.push(Row::new(format!("{}: {what}", label(m)), unit, Ours::Mean(s)));
        }
        s
    };
    let mut learner = Vec::new();
    for m in Method::ALL {
        let all = &e.of(m).trials;
        let height = "mean drum height above the surface";
        let front = stat(m, all, &format!("front {height}"), "cm", &|t| t.mean_drum_height_cm[0]);
        let rear = stat(m, all, &format!("rear {height}"), "cm", &|t| t.mean_drum_height_cm[1]);
        let moving = stat(m, all, "share of time moving", "%", &|t| 100.0 * t.moving_share);
        stat(m, all, "distance driven", "m", &|t| t.distance_m);
        let both = "share of time both drum pairs dig";
        stat(m, all, both, "%", &|t| 100.0 * t.both_digging_share);
        // Balance is measured once a trial has taken 100 cm³: trials that took less have none.
        let dug: Vec<TrialMetrics> =
            all.iter().filter(|t| t.total_volume_cm3() >= 100.0).cloned().collect();
        let what = "front/rear balance deviation (trials that took 100 cm³)";
        let balance = stat(m, &dug, what, "%", &|t| t.balance_deviation_pct);
        if m == Method::Learner {
            learner = vec![front, rear, moving, balance];
        }
    }
    if rows.is_empty() {
        return;
    }
    section.table(
        "behaviour",
        "Table: what each method does (mean ± std over trials, 95 % t-interval of the mean); \
         moving is faster than 2 cm/s along the dig axis.",
        rows,
    );
    let [Some(front), Some(rear), Some(moving), Some(balance)] = learner[..] else {
        section.claim(
            "the learner moves constantly while only skimming the surface (Sec. VI-A)",
            None,
            "no learner trials",
        );
        return;
    };
    // Constantly: moving at least 80 % of the time; skimming: both pairs' mean tooth depth
    // within the top 3 cm.
    let skim = |s: &MeanStat| inside(s, -3.0, 0.5);
    let constant = inside(&moving, 80.0, f64::INFINITY);
    let holds = all_of(&[constant, skim(&front), skim(&rear)]);
    section.claim(
        "the learner moves constantly while only skimming the surface (Sec. VI-A; ours: moving \
         ≥ 80 % of the time, both pairs' mean height within [−3, 0.5] cm)",
        holds,
        format!(
            "moving {:.0} [{:.0}, {:.0}] % of the time; mean heights front {:.1} [{:.1}, {:.1}] \
             cm, rear {:.1} [{:.1}, {:.1}] cm",
            moving.mean,
            moving.ci95[0],
            moving.ci95[1],
            front.mean,
            front.ci95[0],
            front.ci95[1],
            rear.mean,
            rear.ci95[0],
            rear.ci95[1]
        ),
    );
    let balanced = inside(&balance, f64::NEG_INFINITY, 20.0);
    section.claim(
        "the learner balances the drums (Sec. VI-B: 3.64 %; ours: deviation ≤ 20 %)",
        balanced,
        format!("{:.1} [{:.1}, {:.1}] %", balance.mean, balance.ci95[0], balance.ci95[1]),
    );
}

/// The learner's trials by the training seed whose policy drove them, so that one stuck seed
/// shows instead of being averaged away.
fn per_policy(e: &Evaluation3d, section: &mut Section) {
    let trials = &e.learner.trials;
    let policies: std::collections::BTreeSet<usize> =
        trials.iter().filter_map(|t| t.policy).collect();
    let mut rows = Vec::new();
    // Each policy's mean distance and efficiency over its filled trials, and its mean
    // efficiency over all its trials.
    let mut filled_means = Vec::new();
    let mut run_means = Vec::new();
    for p in policies {
        let mine: Vec<TrialMetrics> =
            trials.iter().filter(|t| t.policy == Some(p)).cloned().collect();
        run_means.push(mean(&values(&mine, |t| t.efficiency_cm3_per_j)));
        let filled = filled_only(&mine);
        if !filled.is_empty() {
            filled_means.push((
                mean(&values(&filled, |t| t.distance_m)),
                mean(&values(&filled, |t| t.efficiency_cm3_per_j)),
            ));
        }
        let n = mine.len() as u64;
        let count = |o: Outcome3d| mine.iter().filter(|t| t.outcome == o).count() as u64;
        let name = format!("policy of training run {p}");
        rows.push(Row::new(
            format!("{name}: trials that filled"),
            "",
            Ours::Proportion(stats::proportion(count(Outcome3d::Full), n)),
        ));
        rows.push(Row::new(
            format!("{name}: trials out of bounds"),
            "",
            Ours::Proportion(stats::proportion(count(Outcome3d::OutOfBounds), n)),
        ));
        for (what, unit, f) in [
            (
                "efficiency",
                "cm³/J",
                (|t: &TrialMetrics| t.efficiency_cm3_per_j) as fn(&TrialMetrics) -> f64,
            ),
            ("mean front drum height", "cm", |t| t.mean_drum_height_cm[0]),
            ("mean rear drum height", "cm", |t| t.mean_drum_height_cm[1]),
            ("distance driven", "m", |t| t.distance_m),
        ] {
            rows.extend(mean_row(format!("{name}: {what}"), unit, &values(&mine, f)));
        }
    }
    if !rows.is_empty() {
        section.table("learner_by_policy", "Table: the learner's trials by training run.", rows);
    }
    distance_and_efficiency(&filled_means, e, section);
    across_runs(&run_means, e, section);
}

/// Whether another training run would beat auto dig: the trials of one policy are alike, so
/// the trial interval speaks for these policies only; one point per training run speaks for
/// the training.
fn across_runs(run_means: &[f64], e: &Evaluation3d, section: &mut Section) {
    let Some((runs, auto, holds)) = runs_against(run_means, &e.auto_dig.trials) else { return };
    let above = run_means.iter().filter(|m| **m > auto.ci95[1]).count();
    let each: Vec<String> = run_means.iter().map(|m| format!("{m:.2}")).collect();
    section.claim(
        "a training run's learner is more efficient than auto dig (one point per training run: \
         the mean over its policy's trials)",
        holds,
        format!(
            "{} over {} runs ({}) against auto dig's {} cm³/J; {above} of {} runs above auto \
             dig's interval",
            with_interval(&runs, 2),
            runs.n,
            each.join(", "),
            with_interval(&auto, 2),
            runs.n,
        ),
    );
}

/// Whether the policies that drive farther dig more efficiently: a line through each policy's
/// (mean distance, mean efficiency) over its filled trials (a policy's trials are alike, so the
/// policies, not the trials, are the independent points).
fn distance_and_efficiency(policies: &[(f64, f64)], e: &Evaluation3d, section: &mut Section) {
    let (distance, efficiency): (Vec<f64>, Vec<f64>) = policies.iter().copied().unzip();
    let Some(fit) = stats::line_fit(&distance, &efficiency) else { return };
    let auto = mean(&values(&e.auto_dig.trials, |t| t.distance_m));
    let pairs: Vec<String> = policies.iter().map(|(d, f)| format!("{d:.2} m: {f:.2}")).collect();
    let reading = match fit.sign() {
        Some(true) => "the policies that drive farther fill more efficiently",
        Some(false) => "the policies that drive farther fill less efficiently",
        None => "not decided whether driving farther goes with efficiency",
    };
    let interval = if fit.slope_ci95[1].is_finite() {
        format!("95 % interval [{:.2}, {:.2}]", fit.slope_ci95[0], fit.slope_ci95[1])
    } else {
        "no interval from two points".to_string()
    };
    section.text(format!(
        "Distance driven and efficiency over the filled trials, per policy ({}; cm³/J): a \
         least-squares slope of {:+.2} cm³/J per metre, {interval}, over {} policies: \
         {reading}. Auto dig drives {auto:.2} m per trial.",
        pairs.join(", "),
        fit.slope,
        fit.n,
    ));
}

/// The runs' mean efficiency and auto dig's, and whether the runs lie above it by their
/// intervals; `None` for fewer than two runs or no auto dig trial.
fn runs_against(
    run_means: &[f64],
    auto: &[TrialMetrics],
) -> Option<(MeanStat, MeanStat, Option<bool>)> {
    let (runs, auto) = (stats::mean_stat(run_means)?, efficiency_stat(auto)?);
    (runs.n >= 2).then(|| (runs, auto, separated(&auto, &runs, true)))
}

/// Whether a mean's 95 % interval lies within a factor 2 of the paper's value (outside it:
/// does not hold; across a bound: not decided).
fn within_2x(s: &MeanStat, theirs: f64) -> Option<bool> {
    inside(s, 0.5 * theirs, 2.0 * theirs)
}

/// The scale and charge checks: each method within 2x of the paper's efficiency, and
/// the learner's charge over the same period above auto dig's.
fn scale_and_charge(
    e: &Evaluation3d,
    effs: &[(Method, MeanStat)],
    paper: &PaperNumbers,
    section: &mut Section,
) -> anyhow::Result<()> {
    let mut within = Vec::new();
    let mut verdicts = Vec::new();
    for (m, s) in effs {
        let Some(theirs) = paper.get(&format!("efficiency.{}", m.name()))?.value else {
            continue;
        };
        let verdict = within_2x(s, theirs);
        verdicts.push(verdict);
        let mut line = format!(
            "{} {} against {theirs:.2} ({:.2}x [{:.2}, {:.2}])",
            label(*m),
            with_interval(s, 2),
            s.mean / theirs,
            s.ci95[0] / theirs,
            s.ci95[1] / theirs
        );
        // Energy is power times time, so at our power and volume the paper's efficiency is a
        // time to full drums: where ours is not inside 2x, the two times say how far apart.
        let filled = filled_only(&e.of(*m).trials);
        if verdict != Some(true)
            && let (Some(t), Some(eff)) = (mean_time_to_full(&filled), efficiency_stat(&filled))
        {
            line += &format!(
                ", where the paper's value at our power means {:.0} s to full drums against \
                 our {t:.1} s",
                t * eff.mean / theirs
            );
        }
        within.push(line);
    }
    if !within.is_empty() {
        section.claim(
            "each method's efficiency is within 2x of the paper's (ours: the scale of our power \
             model against the paper's unpublished one; 95 % intervals of our mean)",
            stats::all_of(&verdicts),
            within.join("; "),
        );
    }
    let current =
        |m: Method| stats::mean_stat(&values(&e.of(m).trials, TrialMetrics::mean_current_a));
    if let (Some(l), Some(a)) = (current(Method::Learner), current(Method::AutoDig)) {
        let mut evidence = format!(
            "mean bus current {} A against {} A ({:+.0} %)",
            with_interval(&l, 1),
            with_interval(&a, 1),
            100.0 * (l.mean / a.mean - 1.0)
        );
        // At equal volumes, the efficiency ratio times the current ratio is the ratio of the
        // times taken: what the paper's figures imply against what ours took.
        let to_full = |m: Method| mean_time_to_full(&e.of(m).trials);
        let (el, ea, charge) = (
            paper.get("efficiency.learner")?.value,
            paper.get("efficiency.auto_dig")?.value,
            paper.get("charge.learner_vs_auto_dig")?.value,
        );
        if let (Some(tl), Some(ta), Some(el), Some(ea), Some(charge)) =
            (to_full(Method::Learner), to_full(Method::AutoDig), el, ea, charge)
        {
            evidence += &format!(
                "; auto dig takes {:.2}x the learner's time to full drums ({ta:.1} s against \
                 {tl:.1} s), where the paper's efficiencies and charge imply {:.1}x",
                ta / tl,
                el / ea * (1.0 + charge / 100.0)
            );
        }
        section.claim(
            "the learner draws more charge than auto dig over the same period (Sec. VI-B: \
             +155.40 %)",
            separated(&a, &l, true),
            evidence,
        );
    }
    Ok(())
}

/// The paper's ordering claim, and what our numbers say about why it holds or not.
fn ordering(e: &Evaluation3d, effs: &[(Method, MeanStat)], auto_power: f64, section: &mut Section) {
    let get = |m: Method| effs.iter().find(|(k, _)| *k == m).map(|(_, s)| *s);
    let (Some(l), Some(a), Some(t)) =
        (get(Method::Learner), get(Method::AutoDig), get(Method::Teleoperation))
    else {
        section.claim(
            "efficiency: learner > auto dig > teleoperation (Sec. VI-B)",
            None,
            "a method has no trials in this profile",
        );
        return;
    };
    let of = |m: Method| e.of(m).trials.as_slice();
    let learner_above = efficiency_above(of(Method::AutoDig), of(Method::Learner));
    let holds =
        all_of(&[learner_above, efficiency_above(of(Method::Teleoperation), of(Method::AutoDig))]);
    let mut evidence = format!(
        "{} / {} / {} cm³/J",
        with_interval(&l, 2),
        with_interval(&a, 2),
        with_interval(&t, 2)
    );
    let filled = Method::ALL.map(|m| filled_only(of(m)));
    if Method::ALL.iter().zip(&filled).any(|(m, f)| f.len() < of(*m).len()) {
        let shown: Vec<String> = filled
            .iter()
            .map(|f| efficiency_stat(f).map_or("none".into(), |s| with_interval(&s, 2)))
            .collect();
        evidence +=
            &format!("; over the trials that filled the drums: {} cm³/J", shown.join(" / "));
    }
    if holds.is_none() {
        evidence += if filled.iter().any(Vec::is_empty) {
            " (a method has no filled trial to compare)"
        } else {
            " (an interval overlaps its neighbour's)"
        };
    }
    section.claim("efficiency: learner > auto dig > teleoperation (Sec. VI-B)", holds, evidence);
    section.text(why(e, learner_above == Some(true), auto_power));
}

/// The measured differences between the learner and auto dig behind the ordering, and what
/// they mean. Every clause is guarded by the data it needs.
fn why(e: &Evaluation3d, learner_wins: bool, auto_power: f64) -> String {
    let (learner, auto) = (&e.learner.trials, &e.auto_dig.trials);
    let (lf, af) = (filled_only(learner), filled_only(auto));
    let power = |trials: &[TrialMetrics]| mean(&values(trials, |t| t.mean_power_w));
    let learner_power = power(learner);
    let mut text = format!(
        "Why: the learner's mean bus power is {learner_power:.0} W against auto dig's \
         {auto_power:.0} W ({:+.0} %). Trials that filled the drums: learner {} of {}, auto dig \
         {} of {}. ",
        100.0 * (learner_power / auto_power - 1.0),
        lf.len(),
        learner.len(),
        af.len(),
        auto.len()
    );
    let time = |trials: &[TrialMetrics]| mean(&values(trials, |t| t.duration_s));
    let wh_per_l = |trials: &[TrialMetrics]| {
        mean(&trials.iter().filter_map(TrialMetrics::energy_wh_per_litre).collect::<Vec<_>>())
    };
    let eff = |trials: &[TrialMetrics]| mean(&values(trials, |t| t.efficiency_cm3_per_j));
    let rate = |trials: &[TrialMetrics]| {
        mean(&values(trials, |t| t.total_volume_cm3() / t.duration_s.max(f64::MIN_POSITIVE)))
    };
    text += &format!(
        "Over all trials: learner {:.0} cm³/s at {learner_power:.0} W, auto dig {:.0} cm³/s at \
         {auto_power:.0} W (efficiency is the ratio of the two). ",
        rate(learner),
        rate(auto)
    );
    if !lf.is_empty() && !af.is_empty() {
        text += &format!(
            "Over the filled trials: {:.1} s against {:.1} s to full drums, {:.0} W against \
             {:.0} W, {:.3} Wh/L against {:.3} Wh/L, efficiency {:.2} against {:.2} cm³/J. ",
            time(&lf),
            time(&af),
            power(&lf),
            power(&af),
            wh_per_l(&lf),
            wh_per_l(&af),
            eff(&lf),
            eff(&af),
        );
    }
    // Where the energy goes, per trial.
    let part =
        |trials: &[TrialMetrics], i: usize| mean(&values(trials, |t| t.energy_parts_j[i])) / 1e3;
    if !learner.is_empty() && !auto.is_empty() {
        text += &format!(
            "Energy per trial, drums / arms / wheels / the rest: learner {:.1} / {:.1} / {:.1} / \
             {:.1} kJ, auto dig {:.1} / {:.1} / {:.1} / {:.1} kJ. ",
            part(learner, 0),
            part(learner, 1),
            part(learner, 2),
            part(learner, 3),
            part(auto, 0),
            part(auto, 1),
            part(auto, 2),
            part(auto, 3)
        );
    }
    let pair =
        |trials: &[TrialMetrics], i: usize| mean(&values(trials, |t| t.mean_drum_height_cm[i]));
    let balance = |trials: &[TrialMetrics]| mean(&values(trials, |t| t.balance_deviation_pct));
    let (learner_balance, filled_balance) = (balance(learner), balance(&lf));
    text += &format!(
        "Mean drum heights above the surface, front / rear: learner {:.1} / {:.1} cm, auto dig \
         {:.1} / {:.1} cm; the learner's balance deviation is {learner_balance:.0} % ({} in its \
         filled trials). ",
        pair(learner, 0),
        pair(learner, 1),
        pair(auto, 0),
        pair(auto, 1),
        if lf.is_empty() { "none".to_string() } else { format!("{filled_balance:.0} %") }
    );
    if learner_wins {
        text += &format!(
            "The learner scores above auto dig because it takes regolith {:.2}x as fast at {:.2}x \
             the power.",
            rate(learner) / rate(auto),
            learner_power / auto_power
        );
        return text;
    }
    text += &format!(
        "The learner does not score above auto dig: over all trials it spends {:.3} Wh/L against \
         auto dig's {:.3} Wh/L",
        wh_per_l(learner),
        wh_per_l(auto)
    );
    if (lf.len() < learner.len() || af.len() < auto.len()) && !lf.is_empty() && !af.is_empty() {
        text += &format!(
            ", over the filled trials {:.3} against {:.3} Wh/L",
            wh_per_l(&lf),
            wh_per_l(&af)
        );
    }
    text += ". Table 1's rewards pay for captures and full drums and nothing for energy. ";
    if !lf.is_empty() && filled_balance > 50.0 {
        text += "Even where it fills, it digs with one drum pair at a time: the stage the paper \
                 describes before its learner converged to skimming the surface while moving \
                 (Sec. VI, on Fig. 18: 'the learner tends to prioritize one set of drums at a \
                 time'). ";
    }
    let unfilled: Vec<TrialMetrics> =
        learner.iter().filter(|t| t.outcome != Outcome3d::Full).cloned().collect();
    if !unfilled.is_empty() {
        let policies: std::collections::BTreeSet<usize> =
            unfilled.iter().filter_map(|t| t.policy).collect();
        let policies: Vec<String> = policies.iter().map(|i| i.to_string()).collect();
        let volume = |i: usize| mean(&values(&unfilled, |t| t.volume_cm3[i]));
        let (front, rear) = (volume(0), volume(1));
        text += &format!(
            "The {} learner trials that did not fill came from the greedy policies of training \
             runs {} (in the order of the seeds) and ended with {front:.0} / {rear:.0} cm³ in the \
             front / rear pairs on average",
            unfilled.len(),
            policies.join(", ")
        );
        let count = |o: Outcome3d| unfilled.iter().filter(|t| t.outcome == o).count();
        let timed_out = count(Outcome3d::TimeLimit);
        let ends: Vec<String> = [
            (timed_out, "at the time limit"),
            (count(Outcome3d::OutOfBounds), "out of bounds"),
            (count(Outcome3d::Tilted), "tilted"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        text += &format!(" ({})", ends.join(", "));
        let one_sided = unfilled
            .iter()
            .filter(|t| {
                t.volume_cm3[0].min(t.volume_cm3[1]) < 0.1 * t.volume_cm3[0].max(t.volume_cm3[1])
            })
            .count();
        if one_sided > 0 {
            text += &format!(
                "; {one_sided} of them took less than a tenth of one pair's volume in the other"
            );
        }
        text +=
            if timed_out == unfilled.len() { "; every one ran to the time limit." } else { "." };
    }
    text.trim_end().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(efficiency: f64, outcome: Outcome3d) -> TrialMetrics {
        TrialMetrics {
            seed: 0,
            policy: None,
            outcome,
            frames: 1,
            duration_s: 30.0,
            volume_cm3: [1.0, 1.0],
            charge_ah: 0.1,
            mean_power_w: 500.0,
            energy_j: 1.0,
            efficiency_cm3_per_j: efficiency,
            time_averaged_efficiency_cm3_per_w: 0.0,
            balance_deviation_pct: 0.0,
            time_to_full_s: None,
            mean_drum_height_cm: [0.0; 2],
            std_drum_height_cm: [0.0; 2],
            distance_m: 0.0,
            moving_share: 0.0,
            both_digging_share: 0.0,
            energy_parts_j: [0.0; 4],
        }
    }

    fn trials(efficiencies: &[(f64, Outcome3d)]) -> Vec<TrialMetrics> {
        efficiencies.iter().map(|(e, o)| trial(*e, *o)).collect()
    }

    #[test]
    fn training_runs_beat_auto_dig_only_by_the_interval_over_runs() {
        use Outcome3d::Full;
        let auto = trials(&[(3.0, Full), (3.1, Full), (3.05, Full), (3.0, Full), (3.1, Full)]);
        // The quick run's four selected policies: each trial interval is narrow, the runs' not.
        let (runs, _, holds) = runs_against(&[3.38, 3.04, 3.33, 3.80], &auto).unwrap();
        assert_eq!((runs.n, holds), (4, None), "{runs:?}");
        assert_eq!(runs_against(&[3.5, 3.6, 3.55, 3.52], &auto).unwrap().2, Some(true));
        assert_eq!(runs_against(&[2.5, 2.6, 2.55], &auto).unwrap().2, Some(false));
        assert!(runs_against(&[3.9], &auto).is_none(), "one run decides nothing");
        assert!(runs_against(&[3.5, 3.6], &[]).is_none());
    }

    #[test]
    fn within_2x_of_the_paper_is_decided_by_the_interval() {
        let stat = |mean: f64, lo: f64, hi: f64| MeanStat { mean, std: 0.0, n: 50, ci95: [lo, hi] };
        // The full run's learner and teleoperation, and a teleoperation across the bound.
        assert_eq!(within_2x(&stat(3.40, 3.34, 3.45), 3.80), Some(true));
        assert_eq!(within_2x(&stat(2.24, 2.18, 2.31), 1.06), Some(false));
        assert_eq!(within_2x(&stat(2.10, 2.05, 2.15), 1.06), None);
        assert_eq!(within_2x(&stat(1.5, 1.4, 1.6), 3.80), Some(false), "below half");
        let verdicts = [Some(true), None];
        assert_eq!(stats::all_of(&verdicts), None);
    }

    #[test]
    fn an_efficiency_carried_by_unfilled_trials_is_not_decided() {
        use Outcome3d::{Full, OutOfBounds};
        let auto = trials(&[(3.0, Full), (3.1, Full), (2.9, Full), (3.0, Full)]);
        let filled_above = trials(&[(3.5, Full), (3.6, Full), (3.4, Full), (3.5, Full)]);
        assert_eq!(efficiency_above(&auto, &filled_above), Some(true));
        assert_eq!(efficiency_above(&filled_above, &auto), Some(false));
        // Above over all trials only because two left the site early with light drums.
        let mut early = trials(&[(3.0, Full), (3.05, Full)]);
        early.extend(trials(&[(3.8, OutOfBounds), (3.9, OutOfBounds), (3.85, OutOfBounds)]));
        early.extend(trials(&[(3.8, OutOfBounds), (3.9, OutOfBounds), (3.85, OutOfBounds)]));
        let all = efficiency_stat(&early).unwrap();
        assert_eq!(separated(&efficiency_stat(&auto).unwrap(), &all, true), Some(true));
        assert_eq!(efficiency_above(&auto, &early), None);
        // No filled trial at all: nothing to decide on.
        let none = trials(&[(5.0, OutOfBounds), (5.1, OutOfBounds)]);
        assert_eq!(efficiency_above(&auto, &none), None);
    }
}
