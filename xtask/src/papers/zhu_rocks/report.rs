//! zhu-rocks' dynamics-learning report: the pretraining, Table I beside the paper's, the
//! parameter counts, Fig. 5 (the (l, k) grid of the RNN and the FF models), Fig. 6 (predictions
//! along a test trajectory) and the training time with the full profile's estimate.

use excavo_plan::dataset::DatasetReport;
use excavo_plan::dynamics_evaluation::TestErrors;

use super::Config;
use excavo_plan::dynamics_study::Variant;

use super::dynamics::{EvalSummary, PretrainSummary, TrainSummary};
use crate::figures::{self, Chart, HeatPanel, SnapshotPanel};
use crate::papers::{PaperName, numbers};
use crate::pipeline::{Paper, RunView};
use crate::profile::Profile;
use crate::report::{Ours, Row, Section, fmt_num};
use crate::stats::{self, MeanStat};

/// The report's dynamics part.
pub(crate) fn dynamics_section(
    view: &RunView<'_, Config>,
    section: &mut Section,
) -> anyhow::Result<()> {
    let paper = numbers(PaperName::ZhuRocks)?;
    let pre: PretrainSummary = view.summary("pretrain")?;
    let trained: TrainSummary = view.summary("train-dynamics")?;
    let eval: EvalSummary = view.summary("evaluate-dynamics")?;
    let data: DatasetReport = view.summary("dataset")?;
    let c = view.config;
    let (l, k) = (c.dataset.window.history, c.dataset.window.horizon);

    section.heading("Pretrained image encoders (ours, standing in for ImageNet)");
    section.text(format!(
        "ImageNet weights cannot be fetched here, and the paper suggests the better experiment: \
         pretrain the image encoder on an auxiliary excavation task. {} images of {} fresh piles \
         (seed {}, none a pile of the dataset), the bucket at a dig path's start and after up to \
         {} random primitives; targets normalised per output on the training piles. `explained` is \
         1 - MSE / MSE of predicting the training mean, on the held-out piles.",
        pre.images, c.pretrain.data.piles, c.pretrain.data.seed, c.pretrain.data.primitives
    ));
    let mut rows = Vec::new();
    for t in &pre.tasks {
        let name = t.task.name();
        rows.push(Row::new(
            format!("{name}: outputs per image"),
            "",
            Ours::Value { value: t.outputs as f64 },
        ));
        rows.push(Row::new(
            format!("{name}: images train / validation"),
            "",
            Ours::Text { text: format!("{} / {}", t.samples[0], t.samples[1]) },
        ));
        rows.push(Row::new(
            format!("{name}: validation MSE (baseline {})", fmt_num(t.baseline_mse)),
            "",
            Ours::Value { value: t.val_mse },
        ));
        rows.push(Row::new(
            format!(
                "{name}: explained (best epoch {} of {})",
                t.fit.best_epoch + 1,
                t.fit.epochs.len()
            ),
            "",
            Ours::Value { value: t.explained() },
        ));
    }
    section.table("pretraining", "Table: the auxiliary tasks.", rows);
    for t in &pre.tasks {
        let last = t.fit.epochs.last().map_or(f64::NAN, |e| e.train_loss);
        if t.explained() < 0.05 {
            let cause = match t.task {
                excavo_plan::pretraining::PretrainTask::HeightMap => {
                    " A likely cause: excavo's camera shades each surface by its normal under one \
                     light, with no shadows, so an image shows the rocks' slopes and outlines more \
                     than their heights."
                }
                excavo_plan::pretraining::PretrainTask::Reconstruction => {
                    " The likely cause: too few training piles for what carries to a new pile."
                }
            };
            section.text(format!(
                "Found: the {} encoder explains {} of the held-out piles' variance while its training \
                 loss falls to {}: it memorises the {} training piles without features that carry to \
                 new ones.{cause} The rows below that start from it start from features that do not \
                 generalise.",
                t.task.name(),
                fmt_num(t.explained()),
                fmt_num(last),
                c.pretrain.data.piles - (c.pretrain.data.piles as f64 * c.pretrain.validation).round() as usize
            ));
        }
    }

    // Table I.
    section.heading(format!("Table I: test loss (1) at l = {l}, k = {k}"));
    section.text(format!(
        "Loss (1) in physical units (m, rad, N; weights 10 on the pose, 1 on the force, read as \
         mean over predicted steps of sum_d c_d e_d^2, the reading under which the paper's example \
         gives 0.33), on {} test trajectories ({} windows), mean ± std over {} per row. \
         Training: RNN stage 1 {} at horizon 1, stage 2 {} at horizon {k} (the paper: 200 and \
         100 epochs), batch {}, the best validation epoch kept.",
        eval.test.0,
        eval.test.1,
        count(c.dynamics.seeds, "seed"),
        count(c.dynamics.stage1.epochs, "epoch"),
        count(c.dynamics.stage2.epochs, "epoch"),
        c.dynamics.stage1.batch_size
    ));
    let of = |v: Variant, f: &dyn Fn(&TestErrors) -> f64| -> Vec<f64> {
        eval.models
            .iter()
            .filter(|m| m.unit.variant == v)
            .filter_map(|m| m.errors.as_ref().map(f))
            .collect()
    };
    let loss = |v: Variant| stats::mean_stat(&of(v, &|e| e.all.loss));
    let table_key = |v: Variant| match v {
        Variant::All => Some("table1.all"),
        Variant::ReconstructionFrozen => Some("table1.pretrained_cnn"),
        Variant::NoVision => Some("table1.no_vision"),
        Variant::NoTactile => Some("table1.no_tactile"),
        Variant::Neither => Some("table1.neither"),
        _ => None,
    };
    let label = |v: Variant| match v {
        Variant::All => "all modalities",
        Variant::ReconstructionFrozen => {
            "all modalities w/ pretrained CNN (ours: reconstruction pretraining, frozen)"
        }
        Variant::NoVision => "no vision",
        Variant::NoTactile => "no tactile",
        Variant::Neither => "no vision nor tactile",
        Variant::HeightMapFrozen => "all w/ height-map pretrained CNN, frozen (ours)",
        Variant::HeightMapTuned => "all w/ height-map pretrained CNN, fine-tuned (ours)",
        _ => "",
    };
    let mut rows = Vec::new();
    let mut detail = Vec::new();
    for v in Variant::TABLE {
        let Some(m) = loss(v) else { continue };
        let mut row = Row::new(label(v), "", Ours::Mean(m));
        if let Some(key) = table_key(v) {
            row = row.paper(paper.get(key)?);
        }
        rows.push(row);
        for (what, unit, f) in [
            (
                "position error",
                "mm",
                &(|e: &TestErrors| e.all.position_mm) as &dyn Fn(&TestErrors) -> f64,
            ),
            ("angle error", "rad", &|e: &TestErrors| e.all.angle_rad),
            ("force error", "N", &|e: &TestErrors| e.all.force_n),
        ] {
            if let Some(s) = stats::mean_stat(&of(v, f)) {
                detail.push(Row::new(format!("{}: {what}", label(v)), unit, Ours::Mean(s)));
            }
        }
    }
    section.table("table1", "Table I: test loss per modality set (ours over seeds).", rows);
    section.table(
        "table1_errors",
        "Table: mean absolute errors per predicted step, same models.",
        detail,
    );
    // Why vision may not help here: what the images tell of the pile, from the pretraining.
    let height =
        pre.tasks.iter().find(|t| t.task == excavo_plan::pretraining::PretrainTask::HeightMap);
    let vision_why = height.map_or(String::new(), |t| {
        format!(
            ". What an image tells of the pile: an encoder trained to read the height map from \
             it explains {} of new piles' heights (pretraining, above)",
            fmt_num(t.explained())
        )
    });
    let claim_less = |section: &mut Section, claim: &str, a: Variant, b: Variant, why_not: &str| {
        let (Some(x), Some(y)) = (loss(a), loss(b)) else {
            section.claim(claim, None, "not measured at this scale");
            return;
        };
        let overlap = x.ci95[1] >= y.ci95[0] && y.ci95[1] >= x.ci95[0];
        let holds = x.mean < y.mean;
        section.claim(
            claim,
            Some(holds),
            format!(
                "{} {} vs {} {} (n = {}){}{}",
                label(a),
                fmt_mean(&x),
                label(b),
                fmt_mean(&y),
                x.n,
                if overlap { "; the 95 % intervals overlap" } else { "" },
                if holds { "" } else { why_not }
            ),
        );
    };
    claim_less(
        section,
        "vision decreases the loss (Table I)",
        Variant::All,
        Variant::NoVision,
        &vision_why,
    );
    claim_less(section, "touch decreases the loss (Table I)", Variant::All, Variant::NoTactile, "");
    claim_less(
        section,
        "vision plays a smaller role than touch: no vision beats no tactile (Table I)",
        Variant::NoVision,
        Variant::NoTactile,
        "",
    );
    claim_less(
        section,
        "features learned on another task are worse than end-to-end ones (Table I)",
        Variant::All,
        Variant::ReconstructionFrozen,
        "",
    );
    claim_less(
        section,
        "an auxiliary excavation task gives better visual features (the paper's conjecture; ours: height-map pretraining, fine-tuned)",
        Variant::HeightMapTuned,
        Variant::All,
        &vision_why,
    );
    if let Some(all) = loss(Variant::All) {
        let force: Vec<f64> =
            of(Variant::All, &|e| e.all.loss_force / e.all.loss.max(f64::MIN_POSITIVE));
        let share = stats::mean_stat(&force).map_or(f64::NAN, |m| m.mean);
        let force_n =
            stats::mean_stat(&of(Variant::All, &|e| e.all.force_n)).map_or(f64::NAN, |m| m.mean);
        let spread = (data.scaling.std[4].powi(2)
            + data.scaling.std[5].powi(2)
            + data.scaling.std[6].powi(2))
        .sqrt();
        let paper_all = paper.get("table1.all")?.value.unwrap_or(f64::NAN);
        let ratio = all.mean / paper_all;
        section.claim(
            "our losses are on the scale of the paper's (Table I)",
            Some((1.0 / 3.0..=3.0).contains(&ratio)),
            format!(
                "all modalities {} against the paper's {}, {}x. The force terms are {} % of ours: \
                 the force error is {} N per step, where the paper's scale example has 0.10 N, and \
                 the recorded forces spread {} N (std of the force vector over the training \
                 states): the rock world's bucket pushes wooden blocks up to its 60 N halt. The \
                 ranking of the rows, not their absolute values, is what compares.",
                fmt_num(all.mean),
                fmt_num(paper_all),
                fmt_num(ratio),
                fmt_num(100.0 * share),
                fmt_num(force_n),
                fmt_num(spread)
            ),
        );
    }

    if let Some(e) = eval
        .models
        .iter()
        .find(|m| m.unit.variant == Variant::Final)
        .and_then(|m| m.errors.as_ref())
    {
        section.text(format!(
            "The final model for planning (Table II): all modalities trained on train + test, the \
             validation split choosing its epoch, as the paper; on the validation split its loss \
             (1) is {} ({} windows; position {} mm, angle {} rad, force {} N).",
            fmt_num(e.all.loss),
            e.windows,
            fmt_num(e.all.position_mm),
            fmt_num(e.all.angle_rad),
            fmt_num(e.all.force_n)
        ));
    }

    // Parameters.
    let params = |v: Variant, h: Option<usize>| {
        trained
            .models
            .iter()
            .find(|m| m.unit.variant == v && h.is_none_or(|h| m.unit.shape.history == h))
            .map(|m| m.params)
    };
    if let (Some(rnn), Some(ff)) =
        (params(Variant::All, None), params(Variant::FeedForward, Some(1)))
    {
        section.table(
            "parameters",
            "Table: parameters beyond the per-frame encoders (the paper: the RNN about 1/3 of FF with l = 1).",
            vec![
                Row::new("RNN (all modalities)", "", Ours::Value { value: rnn[0] as f64 }),
                Row::new("FF, l = 1", "", Ours::Value { value: ff[0] as f64 }),
                Row::new("ratio RNN / FF(l = 1)", "", Ours::Value { value: rnn[0] as f64 / ff[0] as f64 }),
                Row::new("RNN, in all (with encoders)", "", Ours::Value { value: rnn[1] as f64 }),
            ],
        );
    }

    fig5(view, &eval, &trained, section)?;
    fig6(view, &eval, &data, section)?;
    timing(view, &trained, section)?;
    Ok(())
}

/// `1 seed`, `3 seeds`.
fn count(n: usize, what: &str) -> String {
    format!("{n} {what}{}", if n == 1 { "" } else { "s" })
}

fn fmt_mean(m: &MeanStat) -> String {
    format!("{} ± {}", fmt_num(m.mean), fmt_num(m.std))
}

/// Fig. 5: heat maps of the RNN's grid and the FF models, a table, and the claims.
fn fig5(
    view: &RunView<'_, Config>,
    eval: &EvalSummary,
    trained: &TrainSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let c = view.config;
    let n = c.dynamics.grid;
    section.heading("Fig. 5: test loss over history length l and horizon k");
    let cell = |l: usize, k: usize| {
        eval.grid.iter().find(|g| g.history == l && g.horizon == k).map(|g| g.all.loss)
    };
    let ff = |l: usize| {
        eval.models
            .iter()
            .find(|m| m.unit.variant == Variant::FeedForward && m.unit.shape.history == l)
            .and_then(|m| m.errors.as_ref().map(|e| e.all.loss))
    };
    let labels: Vec<String> = (1..=n).map(|v| v.to_string()).collect();
    let rnn_panel = HeatPanel {
        title: format!("RNN (one model, trained at l = k = {})", c.dataset.window.history),
        rows: labels.clone(),
        cols: labels.clone(),
        values: (1..=n).map(|l| (1..=n).map(|k| cell(l, k)).collect()).collect(),
    };
    let fk = c.dynamics.ff_horizon;
    let ff_panel = HeatPanel {
        title: format!("FF (one model per l, k = {fk})"),
        rows: labels.clone(),
        cols: labels.clone(),
        values: (1..=n)
            .map(|l| (1..=n).map(|k| if k == fk { ff(l) } else { None }).collect())
            .collect(),
    };
    let dir = view.figures_dir()?;
    let file = figures::render(
        &dir,
        "fig05_loss_grid",
        &Chart::Heatmaps {
            title: "Test loss (1), physical units".into(),
            x_label: "horizon k".into(),
            y_label: "history l".into(),
            panels: vec![rnn_panel, ff_panel],
        },
    )?;
    section.figure(format!("figures/{file}"), "Fig. 5: test loss of the RNN and FF.");
    let mut rows = Vec::new();
    for l in 1..=n {
        let text =
            (1..=n).map(|k| cell(l, k).map_or("—".into(), fmt_num)).collect::<Vec<_>>().join(" / ");
        rows.push(Row::new(format!("RNN, l = {l}, k = 1..{n}"), "", Ours::Text { text }));
    }
    for &l in &c.dynamics.ff_histories {
        if let Some(v) = ff(l) {
            rows.push(Row::new(format!("FF, l = {l}, k = {fk}"), "", Ours::Value { value: v }));
        }
    }
    section.table("fig05", "Table: Fig. 5's cells (seed 0).", rows);
    // Claims: count the pairs that move as the paper says.
    let pairs = |along_l: bool| {
        let (mut ok, mut all) = (0, 0);
        for a in 1..=n {
            for b in 1..n {
                let (x, y) = if along_l {
                    (cell(b, a), cell(b + 1, a))
                } else {
                    (cell(a, b), cell(a, b + 1))
                };
                if let (Some(x), Some(y)) = (x, y) {
                    all += 1;
                    // Longer history: lower; longer horizon: higher.
                    if (along_l && y < x) || (!along_l && y > x) {
                        ok += 1;
                    }
                }
            }
        }
        (ok, all)
    };
    for (claim, along_l) in [
        ("a longer history gives a smaller loss (Fig. 5)", true),
        ("a longer horizon gives a larger loss (Fig. 5)", false),
    ] {
        let (ok, all) = pairs(along_l);
        let mut evidence = format!(
            "{ok} of {all} neighbouring cells of the RNN's grid move that way (holds: at least 3 in 4)"
        );
        if along_l {
            let best: Vec<String> = (1..=n)
                .filter_map(|k| {
                    let (l, v) = (1..=n)
                        .filter_map(|l| cell(l, k).map(|v| (l, v)))
                        .min_by(|a, b| a.1.total_cmp(&b.1))?;
                    let first = cell(1, k)?;
                    Some(format!(
                        "k = {k}: best l = {l} ({} % below l = 1)",
                        fmt_num(100.0 * (1.0 - v / first))
                    ))
                })
                .collect();
            // Mean relative change over k from l = 1 to 2, and from 2 to the longest.
            let change = |a: usize, b: usize| {
                let v: Vec<f64> = (1..=n)
                    .filter_map(|k| Some(100.0 * (cell(b, k)? / cell(a, k)? - 1.0)))
                    .collect();
                stats::mean_stat(&v).map_or(f64::NAN, |m| m.mean)
            };
            evidence.push_str(&format!("; {}", best.join(", ")));
            if n >= 3 {
                evidence.push_str(&format!(
                    "; from l = 1 to 2 the loss changes {} % (mean over k), from l = 2 to {n} {} %",
                    fmt_num(change(1, 2)),
                    fmt_num(change(2, n))
                ));
            }
        }
        section.claim(claim, (all > 0).then_some(ok * 4 >= all * 3), evidence);
    }
    let mut wins = Vec::new();
    for &l in &c.dynamics.ff_histories {
        if let (Some(r), Some(f)) = (cell(l, fk), ff(l)) {
            wins.push((l, r < f, r, f));
        }
    }
    // An FF model whose best epoch is its last was still improving when the schedule ended.
    let still = trained
        .models
        .iter()
        .filter(|m| m.unit.variant == Variant::FeedForward)
        .filter(|m| m.epochs.first().is_some_and(|e| m.best.0 + 1 == *e))
        .count();
    let mut evidence = wins
        .iter()
        .map(|(l, _, r, f)| format!("l = {l}, k = {fk}: RNN {} vs FF {}", fmt_num(*r), fmt_num(*f)))
        .collect::<Vec<_>>()
        .join("; ");
    if still > 0 {
        evidence.push_str(&format!(
            "; {still} of the FF models had their best validation epoch at their last: still \
             improving when this profile's schedule ended"
        ));
    }
    section.claim(
        "the RNN beats FF at every cell (Fig. 5)",
        (!wins.is_empty()).then(|| wins.iter().all(|w| w.1)),
        evidence,
    );
    Ok(())
}

/// Fig. 6: the x-z path, true and predicted future positions at four instants, and the images.
fn fig6(
    view: &RunView<'_, Config>,
    eval: &EvalSummary,
    _data: &DatasetReport,
    section: &mut Section,
) -> anyhow::Result<()> {
    let Some(along) = &eval.along else { return Ok(()) };
    let log = view.stage_dir("collect")?.join(super::LOG);
    let read = excavo_sim::rocks::read_log_file(&log)?;
    let trajectory = read.value.trajectories.iter().find(|t| t.id == along.trajectory);
    let mut panels = Vec::new();
    let mut worst = 0.0f64;
    for s in &along.snapshots {
        let image = trajectory
            .and_then(|t| t.steps.get(s.step))
            .and_then(|st| st.image.as_ref())
            .map(|im| (im.width, im.height, im.data.clone()))
            .unwrap_or((1, 1, vec![255; 3]));
        let predicted: Vec<(f64, f64, f64)> = s
            .predicted
            .iter()
            .zip(&s.truth)
            .map(|(p, t)| {
                let e = 1000.0
                    * ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2) + (p[2] - t[2]).powi(2))
                        .sqrt();
                worst = worst.max(e);
                (p[0], p[2], e)
            })
            .collect();
        panels.push(SnapshotPanel {
            title: format!("state {}", s.step),
            path: along.path.clone(),
            now: s.step,
            truth: s.truth.iter().map(|t| (t[0], t[2])).collect(),
            predicted,
            image,
        });
    }
    section.heading("Fig. 6: predictions along a test trajectory");
    let dir = view.figures_dir()?;
    let file = figures::render(
        &dir,
        "fig06_predictions",
        &Chart::Snapshots {
            title: format!("Test trajectory {}: RNN (all modalities, seed 0)", along.trajectory),
            value_label: format!("position error, 0 to {} mm", fmt_num(worst)),
            panels,
        },
    )?;
    section.figure(
        format!("figures/{file}"),
        "Fig. 6: the bucket's x-z path (solid: past; faint: future), the next true positions \
         (blue crosses) and the predicted ones coloured by position error, above the camera image \
         of each instant.",
    );
    Ok(())
}

/// Training time per model kind, and the full profile's estimate from it.
fn timing(
    view: &RunView<'_, Config>,
    trained: &TrainSummary,
    section: &mut Section,
) -> anyhow::Result<()> {
    let c = view.config;
    let d: DatasetReport = view.summary("dataset")?;
    let full: Config = crate::profile::resolve(
        crate::profile::Source::Builtin {
            name: "full".into(),
            text: super::ZhuRocks::profile(Profile::Full),
        },
        &[],
        None,
    )?;
    // Seconds per training window and epoch, per variant (windows of its own shape scale alike).
    let mut rows: Vec<String> = Vec::new();
    let mut estimate = 0.0;
    let train_windows = d.windows[0].max(1) as f64;
    // The full dataset's windows, scaled by primitives recorded (trajectories x length).
    let scale = (full.collect.trajectories * full.collect.max_actions) as f64
        / (c.collect.trajectories * c.collect.max_actions).max(1) as f64;
    let mut measured = 0.0;
    let kinds = [
        Variant::All,
        Variant::NoVision,
        Variant::NoTactile,
        Variant::Neither,
        Variant::HeightMapFrozen,
        Variant::HeightMapTuned,
        Variant::ReconstructionFrozen,
        Variant::FeedForward,
        Variant::Final,
    ];
    for v in kinds {
        let ms: Vec<_> = trained.models.iter().filter(|m| m.unit.variant == v).collect();
        if ms.is_empty() {
            continue;
        }
        let wall: f64 = ms.iter().map(|m| m.wall_s).sum();
        measured += wall;
        let epochs: f64 = ms.iter().map(|m| m.epochs.iter().sum::<usize>() as f64).sum();
        let per = wall / (epochs * train_windows).max(1.0);
        let full_epochs = match v {
            Variant::FeedForward => full.dynamics.ff.epochs,
            _ => full.dynamics.stage1.epochs + full.dynamics.stage2.epochs,
        } as f64;
        let full_units = match v {
            Variant::FeedForward => full.dynamics.ff_histories.len(),
            Variant::Final => 1,
            _ => full.dynamics.seeds,
        } as f64;
        estimate += per * full_epochs * full_units * train_windows * scale;
        rows.push(format!(
            "| {} | {} | {} | {} |",
            v.name(),
            ms.len(),
            fmt_num(wall),
            fmt_num(1e3 * per)
        ));
    }
    // Times vary run to run: a text table, kept out of results.json.
    section.text(format!(
        "Training time on this machine (the models one after another):\n\n\
         | model | trained | wall (s) | ms per window and epoch |\n| --- | --- | --- | --- |\n{}\n\n\
         All models: {} s measured. The full profile, estimated from this run's cost per window \
         and epoch, its epochs and units, and its dataset scaled by primitives recorded ({}x): \
         {} h on this machine, one model after another (early stopping ignored).",
        rows.join("\n"),
        fmt_num(measured),
        fmt_num(scale),
        fmt_num(estimate / 3600.0)
    ));
    Ok(())
}
