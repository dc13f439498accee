//! zhu-rocks' MPC evaluation stage (Sec. VI-C): excavo-plan's `mpc_evaluation` with the final
//! dynamics model (sharded in place, resumable per trial), and its report — Table II beside the
//! paper's, the paper's claims decided on intervals, and Fig. 7's executed paths.

use std::collections::BTreeMap;

use anyhow::Context;
use excavo_plan::DynamicsModel;
use excavo_plan::dataset::DatasetReport;
use excavo_plan::dynamics_study::{Variant, planning_model, units};
use excavo_plan::mpc_evaluation::{
    EvaluationSummary, LearnedModel, MethodConfig, TrialRecord, evaluate as run_trials,
};
use excavo_plan::path::Depth;

use super::{Config, depth_name};
use crate::figures::{self, Chart, Series, SnapshotPanel};
use crate::papers::{PaperName, numbers};
use crate::pipeline::{Paper as _, RunView, StageEnv, StageOutput};
use crate::report::{Ours, Row, Section};
use crate::stats::{self, MeanStat, all_of, proportion_below, sign};

/// Stage `evaluate-mpc`: every method of `config.mpc` on the three evaluation paths, the
/// planners over the final model of `train-dynamics` (its camera input included).
pub(crate) fn evaluate(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let dataset_dir = env.inputs.get("dataset").context("no dataset input")?;
    let report: DatasetReport =
        serde_json::from_slice(&std::fs::read(dataset_dir.join("summary.json"))?)?;
    let train_dir = env.inputs.get("train-dynamics").context("no train-dynamics input")?.clone();
    let unit = units(&config.dynamics, config.dataset.window)
        .into_iter()
        .find(|u| u.variant == Variant::Final)
        .context("the study has no final model")?;
    let file = super::dynamics::model_file(&train_dir, &unit);
    let (study, primitives) = (&config.dynamics, &config.collect.world.primitives);
    let build = || -> excavo_plan::Result<Box<dyn DynamicsModel + Send>> {
        let (model, _) = planning_model(study, primitives, &unit, &file, report.scaling)?;
        Ok(Box::new(model))
    };
    let learned = config
        .mpc
        .methods
        .iter()
        .any(MethodConfig::uses_learned_model)
        .then_some(LearnedModel { build: &build, camera: unit.variant.camera_input() });
    let (shard, dir) = (env.shard, env.dir.clone());
    let summary = run_trials(&config.mpc, &config.collect.world, learned, shard, &dir, env.sink())?;
    let n = summary.trials.len() as f64;
    StageOutput::new(&summary, &[("trials", n)])
}

/// One method's trials on one path.
fn cell<'a>(s: &'a EvaluationSummary, method: &str, depth: Depth) -> Vec<&'a TrialRecord> {
    s.trials.iter().filter(|t| t.method == method && t.depth == depth).collect()
}

/// Paired per-pile differences `a - b` of `metric` over every path, trials that ran in both.
fn paired(
    s: &EvaluationSummary,
    a: &str,
    b: &str,
    metric: impl Fn(&TrialRecord) -> f64,
) -> Option<MeanStat> {
    let of = |m: &str| -> BTreeMap<(Depth, usize), f64> {
        s.trials
            .iter()
            .filter(|t| t.method == m && t.failure.is_none())
            .map(|t| ((t.depth, t.trial), metric(t)))
            .collect()
    };
    let (a, b) = (of(a), of(b));
    let diffs: Vec<f64> = a.iter().filter_map(|(k, v)| b.get(k).map(|w| v - w)).collect();
    stats::mean_stat(&diffs)
}

fn fmt_diff(d: &MeanStat) -> String {
    format!("{:+.3} [{:+.3}, {:+.3}] (n = {})", d.mean, d.ci95[0], d.ci95[1], d.n)
}

/// The Table II section.
pub(crate) fn section(view: &RunView<'_, Config>, section: &mut Section) -> anyhow::Result<()> {
    let paper = numbers(PaperName::ZhuRocks)?;
    let s: EvaluationSummary = view.summary("evaluate-mpc")?;
    let c = &view.config.mpc;
    section.heading("MPC excavation (Sec. VI-C, Table II)");
    section.text(format!(
        "Each method tracks the shallow, medium and deep evaluation paths on {} fresh piles per \
         path (pile seeds disjoint from the collection's and the pretraining's; trial t digs the \
         same pile for every method), at most {} primitives, then the open-loop lift and the \
         weighing; a jammed trial weighs 0 and its weight per action counts the actions before \
         the jam, as the paper's. The planners search over the final dynamics model (all \
         modalities). Errors are over the non-jammed trials; intervals are Wilson (jams) and t \
         (means); paired comparisons difference the same piles. Collection paths are drawn from \
         a family that excludes these three{}.",
        c.trials,
        c.episode.max_actions,
        if view.config.collect.family.is_some() {
            ""
        } else {
            " (this run: no family: the collection tracked these three paths on other piles)"
        }
    ));
    let [w1, w2, w3] = c.cost.weights;
    section.text(if c.cost.is_paper() {
        "The planners' objective is the paper's (eq. 2: w = (0.8, -1.05, -1/1500), the 0.015 m \
         tolerance scaled by 0.2, the 17.5 N force knee)."
            .to_string()
    } else {
        format!(
            "The planners' objective is not the paper's: w = ({w1}, {w2}, {w3:.6}), tolerance \
             {} m scaled by {}, force knee {} N (the paper: w = (0.8, -1.05, -1/1500), 0.015 m, \
             0.2, 17.5 N; docs/papers.md says why).",
            c.cost.tolerance, c.cost.tolerance_scale, c.cost.force_threshold
        )
    });
    let mut rows = Vec::new();
    for method in &c.methods {
        let name = method.name();
        let key = method.paper_key();
        let with = |row: Row, metric: &str, d: &str| -> Row {
            match key.as_ref().and_then(|k| paper.get(&format!("table2.{k}.{metric}.{d}")).ok()) {
                Some(v) => row.paper(v),
                None => row,
            }
        };
        for depth in Depth::ALL {
            let d = depth_name(depth);
            let all = cell(&s, &name, depth);
            let ran: Vec<&&TrialRecord> = all.iter().filter(|t| t.failure.is_none()).collect();
            let jammed = ran.iter().filter(|t| t.jammed).count() as u64;
            rows.push(with(
                Row::new(
                    format!("{name}, {d}: jammed"),
                    "",
                    Ours::Proportion(stats::proportion(jammed, ran.len() as u64)),
                ),
                "jam",
                d,
            ));
            let clear: Vec<&&&TrialRecord> = ran.iter().filter(|t| !t.jammed).collect();
            let pos: Vec<f64> = clear.iter().filter_map(|t| t.position_error_cm).collect();
            let ang: Vec<f64> = clear.iter().filter_map(|t| t.angle_error_deg).collect();
            let grams: Vec<f64> = ran.iter().map(|t| t.grams_per_action).collect();
            if let Some(m) = stats::mean_stat(&pos) {
                rows.push(with(
                    Row::new(format!("{name}, {d}: position error"), "cm", Ours::Mean(m)),
                    "pos_err_cm",
                    d,
                ));
            }
            let above: Vec<f64> = ran.iter().filter_map(|t| t.height_above_path_cm).collect();
            if let Some(m) = stats::mean_stat(&above) {
                rows.push(Row::new(
                    format!("{name}, {d}: height above the path (all trials; ours)"),
                    "cm",
                    Ours::Mean(m),
                ));
            }
            if let Some(m) = stats::mean_stat(&ang) {
                rows.push(with(
                    Row::new(format!("{name}, {d}: angle error"), "deg", Ours::Mean(m)),
                    "ang_err_deg",
                    d,
                ));
            }
            if let Some(m) = stats::bootstrap_mean(&grams, c.seed) {
                rows.push(with(
                    Row::new(format!("{name}, {d}: weight per action"), "g", Ours::Mean(m)),
                    "grams_per_action",
                    d,
                ));
            }
            let failed: Vec<&str> = all.iter().filter_map(|t| t.failure.as_deref()).collect();
            if !failed.is_empty() {
                rows.push(Row::new(
                    format!("{name}, {d}: failed trials"),
                    "",
                    Ours::Text { text: format!("{}: {}", failed.len(), failed.join("; ")) },
                ));
            }
        }
    }
    section.table("table2", "Table: Table II, per method and path.", rows);
    let riding: Vec<String> = c
        .methods
        .iter()
        .filter_map(|m| {
            let name = m.name();
            let above: Vec<f64> = s
                .trials
                .iter()
                .filter(|t| t.method == name)
                .filter_map(|t| t.height_above_path_cm)
                .collect();
            stats::mean_stat(&above).map(|a| format!("{name} {:+.1} cm (n = {})", a.mean, a.n))
        })
        .collect();
    if !riding.is_empty() {
        section.text(format!(
            "Mean height of the bucket above its closest path point, over every trial and path \
             (a controller that rides over the pile digs little): {}.",
            riding.join(", ")
        ));
    }
    // Where the paths' drag lies against the bin's floor (z = 0), on the trials' piles (each
    // pile once: every method digs the same piles).
    let mut clearance = Vec::new();
    for depth in Depth::ALL {
        let mut piles = BTreeMap::new();
        for t in s.trials.iter().filter(|t| t.depth == depth) {
            let drag = t.reference.iter().filter(|w| w.phase != excavo_plan::path::Phase::Dig);
            let lowest = drag.map(|w| 100.0 * w.z).fold(f64::INFINITY, f64::min);
            if lowest.is_finite() {
                piles.insert(t.seed, lowest);
            }
        }
        let lowest: Vec<f64> = piles.into_values().collect();
        if let Some(m) = stats::mean_stat(&lowest) {
            let below = lowest.iter().filter(|z| **z < 0.0).count();
            clearance.push(format!(
                "{} {:+.1} cm ({below} of {} piles below the floor)",
                depth_name(depth),
                m.mean,
                m.n
            ));
        }
    }
    if !clearance.is_empty() {
        section.text(format!(
            "The lowest point of each path's drag and close above the bin's floor, mean over the \
             trials' piles (below zero no bucket can follow it): {}.",
            clearance.join(", ")
        ));
    }
    let mut jams: BTreeMap<String, usize> = BTreeMap::new();
    for t in &s.trials {
        if let Some(p) = t.jammed_on {
            *jams.entry(format!("{p:?}")).or_default() += 1;
        }
    }
    if !jams.is_empty() {
        let mut by: Vec<(String, usize)> = jams.into_iter().collect();
        by.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        section.text(format!(
            "The primitive during which each jam happened, over every trial: {}.",
            by.iter().map(|(p, n)| format!("{p} {n}")).collect::<Vec<_>>().join(", ")
        ));
    }
    // Wall-clock figures stay out of the tables (results.json is deterministic for a config).
    let decisions: Vec<String> = c
        .methods
        .iter()
        .filter(|m| matches!(m, MethodConfig::Mpc { .. }))
        .filter_map(|m| {
            let name = m.name();
            let ms: Vec<f64> = s
                .trials
                .iter()
                .filter(|t| t.method == name && t.failure.is_none() && t.actions > 0)
                .map(|t| 1000.0 * t.decision_s)
                .collect();
            stats::mean_stat(&ms).map(|d| format!("{name} {:.0} ms", d.mean))
        })
        .collect();
    if let Some(text) = full_estimate(&s)? {
        section.text(text);
    }
    if !decisions.is_empty() {
        section.text(format!(
            "Mean decision time inside the loop on this machine ({} trials at a time; a primitive \
             takes 1.5 s): {}.",
            c.threads,
            decisions.join(", ")
        ));
    }
    claims(&s, c, section);
    fig7(view, &s, section)
}

/// The full profile's evaluation cost, from this run's wall time per trial of each method the
/// full profile also runs.
fn full_estimate(s: &EvaluationSummary) -> anyhow::Result<Option<String>> {
    let full: Config = crate::profile::resolve(
        crate::profile::Source::Builtin {
            name: "full".into(),
            text: super::ZhuRocks::profile(crate::profile::Profile::Full),
        },
        &[],
        None,
    )?;
    let mut cpu_s = 0.0;
    let mut missing = Vec::new();
    for m in &full.mpc.methods {
        let name = m.name();
        let walls: Vec<f64> = s
            .trials
            .iter()
            .filter(|t| t.method == name && t.wall_s > 0.0)
            .map(|t| t.wall_s)
            .collect();
        match stats::mean_stat(&walls) {
            Some(w) => cpu_s += w.mean * (3 * full.mpc.trials) as f64,
            None => missing.push(name),
        }
    }
    if cpu_s == 0.0 {
        return Ok(None);
    }
    Ok(Some(format!(
        "The full profile's evaluation ({} trials per method and path), estimated from this run's \
         wall time per trial: {:.1} CPU hours (one trial per thread){}.",
        full.mpc.trials,
        cpu_s / 3600.0,
        if missing.is_empty() {
            String::new()
        } else {
            format!(", without the methods this run did not measure ({})", missing.join(", "))
        }
    )))
}

/// The paper's Table II claims, each decided on its intervals.
fn claims(
    s: &EvaluationSummary,
    c: &excavo_plan::mpc_evaluation::EvaluationConfig,
    section: &mut Section,
) {
    let name_of = |key: &str| {
        c.methods.iter().find(|m| m.paper_key().as_deref() == Some(key)).map(MethodConfig::name)
    };
    let jam = |m: &str, d: Depth| {
        let ran: Vec<_> = cell(s, m, d).into_iter().filter(|t| t.failure.is_none()).collect();
        stats::proportion(ran.iter().filter(|t| t.jammed).count() as u64, ran.len() as u64)
    };
    // Wiggling helps: Closed- and Open-loop jam less than Follow on the deep path, where
    // Follow always jams.
    if let (Some(f), Some(cl), Some(op)) =
        (name_of("follow"), name_of("closed_loop"), name_of("open_loop"))
    {
        let (jf, jc, jo) = (jam(&f, Depth::Deep), jam(&cl, Depth::Deep), jam(&op, Depth::Deep));
        let holds = all_of(&[proportion_below(&jc, &jf), proportion_below(&jo, &jf)]);
        let p = |x: &stats::Proportion| {
            format!("{}/{} [{:.0}, {:.0}] %", x.k, x.n, 100.0 * x.ci95[0], 100.0 * x.ci95[1])
        };
        section.claim(
            "wiggling helps: Closed- and Open-loop jam less often than Follow on the deep path (Sec. VI-C)",
            holds,
            format!("deep path jams: Follow {}, Closed-loop {}, Open-loop {}", p(&jf), p(&jc), p(&jo)),
        );
        section.claim(
            "without wiggling, excavation always fails on the deep path (Follow jams in every deep trial)",
            (jf.n > 0).then_some(jf.k == jf.n),
            format!("Follow jammed in {} of {} deep trials", jf.k, jf.n),
        );
    }
    let grams = |t: &TrialRecord| t.grams_per_action;
    // Every planner outperforms every baseline, on weight per action over the same piles.
    let baselines: Vec<String> =
        ["follow", "closed_loop", "open_loop"].iter().filter_map(|k| name_of(k)).collect();
    let planners: Vec<String> = c
        .methods
        .iter()
        .filter(|m| matches!(m, MethodConfig::Mpc { .. }) && m.paper_key().is_some())
        .map(MethodConfig::name)
        .collect();
    if !baselines.is_empty() && !planners.is_empty() {
        let mut outcomes = Vec::new();
        let mut worst: Option<(String, MeanStat)> = None;
        for p in &planners {
            for b in &baselines {
                if let Some(d) = paired(s, p, b, grams) {
                    outcomes.push(sign(&d));
                    if worst.as_ref().is_none_or(|w| d.ci95[0] < w.1.ci95[0]) {
                        worst = Some((format!("{p} - {b}"), d));
                    }
                }
            }
        }
        let holds = all_of(&outcomes);
        let evidence = match &worst {
            Some((pair, d)) => format!(
                "paired differences in weight per action (g) over every path, {} planner-baseline pairs; the least separated: {pair} {}",
                outcomes.len(),
                fmt_diff(d)
            ),
            None => "no pair ran on the same piles".into(),
        };
        section.claim(
            "every planner outperforms every baseline (Sec. VI-C), in weight per action",
            holds,
            evidence,
        );
    }
    // And in jams, pooled over the three paths: every planner's interval below every baseline's.
    let pooled = |m: &str| {
        let ran: Vec<_> =
            s.trials.iter().filter(|t| t.method == m && t.failure.is_none()).collect();
        stats::proportion(ran.iter().filter(|t| t.jammed).count() as u64, ran.len() as u64)
    };
    if !baselines.is_empty() && !planners.is_empty() {
        let mut verdicts = Vec::new();
        for p in &planners {
            for b in &baselines {
                verdicts.push(proportion_below(&pooled(p), &pooled(b)));
            }
        }
        let holds = all_of(&verdicts);
        let list = |ms: &[String]| {
            ms.iter()
                .map(|m| {
                    let j = pooled(m);
                    format!("{m} {}/{}", j.k, j.n)
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        section.claim(
            "every planner jams less often than every baseline, over the three paths (Sec. VI-C)",
            holds,
            format!(
                "jammed trials (Wilson intervals compared pairwise): {}; baselines {}",
                list(&planners),
                list(&baselines)
            ),
        );
    }
    // Ours: what the learned dynamics add, brute force k = 5 over the learned model against
    // dead reckoning on the same piles.
    let kinematic = c.methods.iter().find(|m| {
        matches!(
            m,
            MethodConfig::Mpc {
                planner: excavo_plan::PlannerConfig::BruteForce { horizon: 5 },
                model: excavo_plan::mpc_evaluation::PlanningModel::Kinematics
            }
        )
    });
    if let (Some(k), Some(l)) = (kinematic.map(MethodConfig::name), name_of("brute_force_k5")) {
        let (jl, jk) = (pooled(&l), pooled(&k));
        let holds = proportion_below(&jl, &jk);
        section.claim(
            "the learned dynamics avoid jams that dead reckoning walks into: brute force k = 5 jams less over the learned model than over kinematics (ours)",
            holds,
            format!(
                "jammed over the three paths: learned {}/{} [{:.0}, {:.0}] %, kinematics {}/{} [{:.0}, {:.0}] %",
                jl.k,
                jl.n,
                100.0 * jl.ci95[0],
                100.0 * jl.ci95[1],
                jk.k,
                jk.n,
                100.0 * jk.ci95[0],
                100.0 * jk.ci95[1]
            ),
        );
    }
    let pair_claim = |section: &mut Section, claim: &str, a: &str, b: &str, want: bool| {
        if let (Some(na), Some(nb)) = (name_of(a), name_of(b))
            && let Some(d) = paired(s, &na, &nb, grams)
        {
            let holds = sign(&d).map(|up| up == want);
            section.claim(
                claim,
                holds,
                format!("{na} - {nb}, weight per action (g): {}", fmt_diff(&d)),
            );
        }
    };
    pair_claim(
        section,
        "brute force with k = 5 improves on k = 3 (Sec. VI-C)",
        "brute_force_k5",
        "brute_force_k3",
        true,
    );
    pair_claim(
        section,
        "random shooting improves from k = 5 to k = 7 (Sec. VI-C)",
        "rs_k7",
        "rs_k5",
        true,
    );
    pair_claim(
        section,
        "MCTS gets slightly worse from k = 5 to k = 7 (Sec. VI-C)",
        "mcts_k7",
        "mcts_k5",
        false,
    );
    // Brute force k = 5, RS k = 7 and MCTS k = 5 do not differ significantly.
    let best: Vec<String> =
        ["brute_force_k5", "rs_k7", "mcts_k5"].iter().filter_map(|k| name_of(k)).collect();
    if best.len() == 3 {
        let mut diffs = Vec::new();
        for i in 0..3 {
            for j in i + 1..3 {
                if let Some(d) = paired(s, &best[i], &best[j], grams) {
                    diffs.push((format!("{} - {}", best[i], best[j]), d));
                }
            }
        }
        let separated: Vec<&(String, MeanStat)> =
            diffs.iter().filter(|(_, d)| sign(d).is_some()).collect();
        let holds = if diffs.len() < 3 || diffs.iter().any(|(_, d)| d.n < 2) {
            None
        } else {
            Some(separated.is_empty())
        };
        section.claim(
            "brute force (k = 5), random shooting (k = 7) and MCTS (k = 5) do not differ significantly (Sec. VII)",
            holds,
            diffs.iter().map(|(p, d)| format!("{p}: {}", fmt_diff(d))).collect::<Vec<_>>().join("; "),
        );
    }
}

/// Fig. 7's analogue: each method's executed x-z path on the first deep trial, jams marked in
/// the legend.
fn fig7(
    view: &RunView<'_, Config>,
    s: &EvaluationSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let dir = view.stage_dir("evaluate-mpc")?;
    let mut series = Vec::new();
    for (colour, method) in view.config.mpc.methods.iter().enumerate() {
        let name = method.name();
        let Some(t) =
            cell(s, &name, Depth::Deep).into_iter().find(|t| t.trial == 0 && t.failure.is_none())
        else {
            continue;
        };
        let log = excavo_sim::rocks::read_log_file(&dir.join(&t.log))?.whole()?;
        let Some(traj) = log.trajectories.first() else { continue };
        let points = traj.steps.iter().map(|st| (st.state.pose.x, st.state.pose.z)).collect();
        let label = if t.jammed { format!("{name} (jammed)") } else { name };
        series.push(Series { name: label, colour, points, band: None });
    }
    if series.is_empty() {
        return Ok(());
    }
    // The reference path of that pile, as its trials recorded it.
    let reference =
        s.trials.iter().find(|t| t.depth == Depth::Deep && t.trial == 0 && !t.reference.is_empty());
    if let Some(t) = reference {
        let path = excavo_plan::path::ReferencePath::new(0.0, t.reference.clone())?;
        let points = (0..=50).map(|i| path.at(f64::from(i) / 50.0)).map(|p| (p.x, p.z)).collect();
        let colour = figures::REFERENCE_COLOUR;
        series.insert(0, Series { name: "reference path".into(), colour, points, band: None });
    }
    let file = figures::render(
        &view.figures_dir()?,
        "mpc_deep_paths",
        &Chart::Lines {
            title: "Executed bucket paths on the first deep trial (Fig. 7)".into(),
            x_label: "x (m)".into(),
            y_label: "z (m)".into(),
            series,
        },
    )?;
    section.figure(
        format!("figures/{file}"),
        "Each method's executed x-z path on the first deep trial's pile, and its reference path.",
    );
    fig8(view, s, section)?;
    riding_figure(view, s, section)?;
    force_figure(view, s, section)
}

/// Fig. 8's analogue: the camera frames before the halt of the first jammed planner trial (a
/// baseline's when no planner jammed), with the bucket's x-z path up to each.
fn fig8(
    view: &RunView<'_, Config>,
    s: &EvaluationSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let planners: Vec<String> = view
        .config
        .mpc
        .methods
        .iter()
        .filter(|m| matches!(m, MethodConfig::Mpc { .. }))
        .map(MethodConfig::name)
        .collect();
    let jammed = |planner: bool| {
        s.trials.iter().find(|t| t.jammed && planners.contains(&t.method) == planner)
    };
    let Some(t) = jammed(true).or_else(|| jammed(false)) else { return Ok(()) };
    let dir = view.stage_dir("evaluate-mpc")?;
    let log = excavo_sim::rocks::read_log_file(&dir.join(&t.log))?.whole()?;
    let Some(traj) = log.trajectories.first() else { return Ok(()) };
    let path: Vec<(f64, f64)> =
        traj.steps.iter().map(|st| (st.state.pose.x, st.state.pose.z)).collect();
    let n = traj.steps.len();
    let panels: Vec<SnapshotPanel> = (n.saturating_sub(4)..n)
        .filter_map(|i| {
            let st = &traj.steps[i];
            let image = st.image.as_ref()?;
            Some(SnapshotPanel {
                title: format!(
                    "step {i}{}: |F| {:.1} N",
                    st.action.map(|a| format!(" ({a:?})")).unwrap_or_default(),
                    st.state.force_norm()
                ),
                path: path.clone(),
                now: i,
                truth: Vec::new(),
                predicted: Vec::new(),
                image: (image.width, image.height, image.data.clone()),
            })
        })
        .collect();
    if panels.is_empty() {
        return Ok(());
    }
    let file = figures::render(
        &view.figures_dir()?,
        "mpc_jam_frames",
        &Chart::Snapshots {
            title: format!(
                "{} on the {} path, trial {}: the last states before the halt (Fig. 8)",
                t.method,
                depth_name(t.depth),
                t.trial
            ),
            value_label: "-".into(),
            panels,
        },
    )?;
    let during = t.jammed_on.map_or("its last primitive".to_string(), |p| format!("{p:?}"));
    section.figure(
        format!("figures/{file}"),
        format!(
            "The camera frames of the last four states of a jammed trial ({}, {} path, trial {}; \
             it jammed during {during}), above the bucket's x-z path up to each.",
            t.method,
            depth_name(t.depth),
            t.trial
        ),
    );
    Ok(())
}

/// Which methods a group of the riding figure holds.
type Member = fn(&MethodConfig) -> bool;

/// The method groups the per-trial figures colour by.
fn method_groups() -> [(&'static str, Member); 4] {
    use excavo_plan::mpc_evaluation::PlanningModel;
    [
        ("baselines", |m| !matches!(m, MethodConfig::Mpc { .. })),
        ("planners, learned model", MethodConfig::uses_learned_model),
        ("planners, kinematics", |m| {
            matches!(m, MethodConfig::Mpc { model: PlanningModel::Kinematics, .. })
        }),
        ("planners, oracle", |m| {
            matches!(m, MethodConfig::Mpc { model: PlanningModel::Oracle, .. })
        }),
    ]
}

/// The trials of the methods of `view`'s config that `member` holds.
fn group_trials<'a>(
    view: &RunView<'_, Config>,
    s: &'a EvaluationSummary,
    member: Member,
) -> Vec<&'a TrialRecord> {
    let names: Vec<String> =
        view.config.mpc.methods.iter().filter(|m| member(m)).map(MethodConfig::name).collect();
    s.trials.iter().filter(|t| names.contains(&t.method)).collect()
}

/// Per trial (ours): how high the bucket rode above the path against what it dug.
fn riding_figure(
    view: &RunView<'_, Config>,
    s: &EvaluationSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let mut series = Vec::new();
    for (colour, (name, member)) in method_groups().into_iter().enumerate() {
        let points: Vec<(f64, f64)> = group_trials(view, s, member)
            .into_iter()
            .filter_map(|t| t.height_above_path_cm.map(|h| (h, t.grams_per_action)))
            .collect();
        if !points.is_empty() {
            series.push(Series { name: name.into(), colour, points, band: None });
        }
    }
    if series.is_empty() {
        return Ok(());
    }
    let file = figures::render(
        &view.figures_dir()?,
        "mpc_height_against_weight",
        &Chart::Scatter {
            title: "Height above the path against weight per action, per trial".into(),
            x_label: "mean height above the closest path point (cm)".into(),
            y_label: "weight per action (g; jammed = 0)".into(),
            series,
        },
    )?;
    section.figure(
        format!("figures/{file}"),
        "Per trial: how far above its path the bucket rode, against what it dug per action.",
    );
    Ok(())
}

/// Item 6's scatter: per primitive a planner chose, the contact force its plan predicted against
/// the force measured after it, and how many halts the plan saw coming (predicted above the
/// cost's knee).
fn force_figure(
    view: &RunView<'_, Config>,
    s: &EvaluationSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let knee = excavo_plan::cost::CostConfig::default().force_threshold;
    let mut series = Vec::new();
    let mut lines = Vec::new();
    for (colour, (name, member)) in method_groups().into_iter().enumerate().skip(1) {
        let mut trials = group_trials(view, s, member);
        trials.retain(|t| !t.forces.is_empty());
        let points: Vec<(f64, f64)> =
            trials.iter().flat_map(|t| t.forces.iter().map(|[p, m]| (*p, *m))).collect();
        if points.is_empty() {
            continue;
        }
        let error: Vec<f64> = points.iter().map(|(p, m)| (p - m).abs()).collect();
        let halts: Vec<f64> = trials
            .iter()
            .filter(|t| t.jammed)
            .filter_map(|t| t.forces.last())
            .map(|f| f[0])
            .collect();
        let foreseen = halts.iter().filter(|p| **p > knee).count();
        lines.push(format!(
            "{name}: mean |predicted - measured| {:.1} N over {} primitives; {foreseen} of {} halts predicted above {knee} N",
            error.iter().sum::<f64>() / error.len() as f64,
            error.len(),
            halts.len()
        ));
        series.push(Series { name: name.into(), colour, points, band: None });
    }
    if series.is_empty() {
        return Ok(());
    }
    let file = figures::render(
        &view.figures_dir()?,
        "mpc_force_predicted_against_measured",
        &Chart::Scatter {
            title: "Predicted against measured contact force per chosen primitive".into(),
            x_label: "|F| the plan predicted after the primitive (N)".into(),
            y_label: "|F| measured after it (N)".into(),
            series,
        },
    )?;
    section.figure(
        format!("figures/{file}"),
        "Per primitive a planner chose: the force its plan predicted against the force measured \
         after it (a halt is measured at the jam threshold or above).",
    );
    section
        .text(format!("How well each planner's model foresaw the forces: {}.", lines.join("; ")));
    Ok(())
}
