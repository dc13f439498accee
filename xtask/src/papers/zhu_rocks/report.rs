//! zhu-rocks' dynamics-learning report: the pretraining, Table I beside the paper's, the
//! parameter counts, Fig. 5 (the (l, k) grid of the RNN and the FF models), Fig. 6 (predictions
//! along a test trajectory) and the training time with the full profile's estimate.

use excavo_plan::dataset::DatasetReport;
use excavo_plan::dynamics_evaluation::TestErrors;

use super::Config;
use excavo_plan::dynamics_study::Variant;
use excavo_plan::image_readout::PatchChannels;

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
    if !pre.readouts.is_empty() {
        section.text(format!(
            "What the images carry of the pile, without a network: a ridge regression from the \
             7 x 7 pixel patch around where the camera sees each height-map point to that point's \
             height (rocks and floor, the bucket not counted), fitted on the training piles' \
             images and scored on the held-out piles'. The camera: {} x {} px over the bin, light \
             from {:?}{}.",
            c.pretrain.data.world.camera.resolution[0],
            c.pretrain.data.world.camera.resolution[1],
            c.pretrain.data.world.camera.light,
            if c.pretrain.data.world.camera.shadows { ", with shadows" } else { ", no shadows" },
        ));
        let rows = pre
            .readouts
            .iter()
            .map(|r| {
                Row::new(
                    format!(
                        "{} patches: R² of the height, {} ({} / {} points)",
                        r.channels.name(),
                        if r.visible_only {
                            "where the bucket does not hide it"
                        } else {
                            "all points"
                        },
                        r.rows[0],
                        r.rows[1]
                    ),
                    "",
                    Ours::Value { value: r.r2 },
                )
            })
            .collect();
        section.table("image_readout", "Table: a linear reader's R², held-out piles.", rows);
    }
    for t in &pre.tasks {
        let last = t.fit.epochs.last().map_or(f64::NAN, |e| e.train_loss);
        if t.explained() < 0.05 {
            section.text(format!(
                "Found: the {} encoder explains {} of the held-out piles' variance while its training \
                 loss falls to {}: what it learns on the {} training piles does not carry to new \
                 ones (its best validation epoch is {} of {}). The rows below that start from it \
                 start from features that do not generalise.",
                t.task.name(),
                fmt_num(t.explained()),
                fmt_num(last),
                c.pretrain.data.piles - (c.pretrain.data.piles as f64 * c.pretrain.validation).round() as usize,
                t.fit.best_epoch + 1,
                t.fit.epochs.len()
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
         100 epochs), batch {}, the best validation epoch kept; {} of {} trajectories recorded. \
         The kinematic baseline (current pose plus each primitive's nominal displacement, the \
         last force held; no learning) is measured on the same windows. A comparison between \
         rows holds only when the 95 % bootstrap interval of their difference (the test \
         trajectories resampled for both rows alike, each row's seeds on their own) excludes 0.",
        eval.test.0,
        eval.test.1,
        count(c.dynamics.seeds, "seed"),
        count(c.dynamics.stage1.epochs, "epoch"),
        count(c.dynamics.stage2.epochs, "epoch"),
        c.dynamics.stage1.batch_size,
        data.read,
        c.collect.trajectories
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
        Variant::AllRgbd => "all modalities, RGB-D camera (ours)",
        Variant::NoTactileRgbd => "no tactile, RGB-D camera (ours)",
        _ => "",
    };
    let kinematic = eval.kinematic.as_ref();
    let mut rows = Vec::new();
    let mut detail = Vec::new();
    for v in Variant::TABLE {
        let Some(m) = loss(v) else { continue };
        let mut row = Row::new(label(v), "", Ours::Mean(m));
        if let Some(key) = table_key(v) {
            row = row.paper(paper.get(key)?);
        }
        rows.push(row);
        for (what, unit, f) in ERRORS {
            if let Some(s) = stats::mean_stat(&of(v, &f)) {
                detail.push(Row::new(format!("{}: {what}", label(v)), unit, Ours::Mean(s)));
            }
        }
    }
    if let Some(e) = kinematic {
        rows.push(Row::new(KINEMATIC, "", Ours::Value { value: e.all.loss }));
        for (what, unit, f) in ERRORS {
            detail.push(Row::new(
                format!("{KINEMATIC}: {what}"),
                unit,
                Ours::Value { value: f(e) },
            ));
        }
    }
    section.table("table1", "Table I: test loss per modality set (ours over seeds).", rows);
    section.table(
        "table1_errors",
        "Table: mean absolute errors per predicted step, same models.",
        detail,
    );
    table1_parts(section, &paper, &eval, &of)?;

    // Claims, decided by intervals over the test trajectories and the seeds.
    let r2 = |channels: PatchChannels, visible: bool| {
        pre.readouts
            .iter()
            .find(|r| r.channels == channels && r.visible_only == visible)
            .map(|r| fmt_num(r.r2))
    };
    let height_encoder = pre
        .tasks
        .iter()
        .find(|t| t.task == excavo_plan::pretraining::PretrainTask::HeightMap)
        .map(|t| fmt_num(t.explained()));
    let visible = |channels: PatchChannels| {
        r2(channels, true)
            .map_or(String::new(), |v| format!(" ({v} where the bucket does not hide them)"))
    };
    let vision_why =
        match (r2(PatchChannels::Rgb, false), r2(PatchChannels::Height, false), height_encoder) {
            (Some(rgb), Some(height), Some(enc)) => format!(
                ". What an image tells of the pile (pretraining, above): a linear reader of 7 x 7 \
             colour patches explains {rgb} of new piles' heights{}, of height-image patches \
             {height}{}; the encoder trained to read the height map from the colour image \
             explains {enc}",
                visible(PatchChannels::Rgb),
                visible(PatchChannels::Height),
            ),
            _ => String::new(),
        };
    // How well a row fits its training windows against what carries to the validation ones
    // (standardised loss: the last stage's last epoch, and its best validation epoch; mean over
    // seeds), the measured side of "why" for rows that add a modality.
    let fit_of = |v: Variant| -> Option<(f64, f64)> {
        let pairs: Vec<(f64, f64)> = trained
            .models
            .iter()
            .filter(|m| m.unit.variant == v)
            .filter_map(|m| Some((m.curves.last()?.last()?.0, m.best.1?)))
            .collect();
        let n = pairs.len() as f64;
        (n > 0.0).then(|| {
            (pairs.iter().map(|p| p.0).sum::<f64>() / n, pairs.iter().map(|p| p.1).sum::<f64>() / n)
        })
    };
    let fit_why = |a: Variant, b: Variant| match (fit_of(a), fit_of(b)) {
        (Some((ta, va)), Some((tb, vb))) => format!(
            ". Fit (standardised loss, last training epoch / best validation epoch, mean over \
             seeds): {} {} / {}, {} {} / {}; the images change the training loss by {:+.0} % and \
             the validation loss by {:+.0} %",
            label(a),
            fmt_num(ta),
            fmt_num(va),
            label(b),
            fmt_num(tb),
            fmt_num(vb),
            100.0 * (ta / tb - 1.0),
            100.0 * (va / vb - 1.0),
        ),
        _ => String::new(),
    };
    let claim_less = |section: &mut Section, claim: &str, a: Variant, b: Variant, why_not: &str| {
        let (Some(x), Some(y)) = (loss(a), loss(b)) else {
            section.claim(claim, None, "not measured at this scale");
            return;
        };
        let d = per_trajectory(&eval, a, pose_and_force)
            .zip(per_trajectory(&eval, b, pose_and_force))
            .and_then(|(pa, pb)| stats::paired_difference(&pa.0, &pb.0, &pa.1, 7));
        let holds = decide_below(d.as_ref());
        section.claim(
            claim,
            holds,
            format!(
                "{} {} vs {} {} (n = {} seeds){}{}",
                label(a),
                fmt_mean(&x),
                label(b),
                fmt_mean(&y),
                x.n,
                fmt_difference(d.as_ref()),
                if holds == Some(false) { why_not } else { "" }
            ),
        );
    };
    let vision_claims = [
        (
            "vision decreases the loss with touch: all modalities below no vision (Table I)",
            Variant::All,
            Variant::NoVision,
        ),
        (
            "vision decreases the loss without touch: no tactile below neither (Table I)",
            Variant::NoTactile,
            Variant::Neither,
        ),
        (
            "with an RGB-D camera, vision decreases the loss with touch: all (RGB-D) below no vision (ours)",
            Variant::AllRgbd,
            Variant::NoVision,
        ),
        (
            "with an RGB-D camera, vision decreases the loss without touch: no tactile (RGB-D) below neither (ours)",
            Variant::NoTactileRgbd,
            Variant::Neither,
        ),
    ];
    for (claim, a, b) in vision_claims {
        claim_less(section, claim, a, b, &format!("{vision_why}{}", fit_why(a, b)));
    }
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
    if let (Some(rnn), Some(base)) = (per_trajectory(&eval, Variant::All, pose_part), kinematic) {
        let kin: Vec<Vec<f64>> =
            vec![base.per_trajectory.iter().map(|(_, e)| pose_part(e)).collect()];
        let d = stats::paired_difference(&rnn.0, &kin, &rnn.1, 11);
        section.claim(
            "the learned model predicts the pose better than kinematics (ours: the baseline a model must beat)",
            decide_below(d.as_ref()),
            format!(
                "pose part of loss (1), x 1e-3, at l = {l}, k = {k}: all modalities {} over {}, {KINEMATIC} {}{}",
                fmt_num(
                    stats::mean_stat(&of(Variant::All, &|e| pose_part(&e.all)))
                        .map_or(f64::NAN, |m| m.mean)
                ),
                count(rnn.0.len(), "seed"),
                fmt_num(pose_part(&base.all)),
                fmt_difference(d.as_ref()),
            ),
        );
    }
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
                 states), below the world's {} N halt. The ratios between the rows (above), not \
                 their absolute values, are what compares.",
                fmt_num(all.mean),
                fmt_num(paper_all),
                fmt_num(ratio),
                fmt_num(100.0 * share),
                fmt_num(force_n),
                fmt_num(spread),
                fmt_num(c.collect.world.bucket.jam_force)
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

/// A row's values of a per-model quantity, one per seed.
type RowValues<'a> = dyn Fn(Variant, &dyn Fn(&TestErrors) -> f64) -> Vec<f64> + 'a;

/// The kinematic baseline's name in tables.
const KINEMATIC: &str = "kinematics + last force (no learning)";

/// A per-step error of a model's test errors.
type ErrorOf = fn(&TestErrors) -> f64;

/// The mean absolute errors reported per row.
const ERRORS: [(&str, &str, ErrorOf); 3] = [
    ("position error", "mm", |e| e.all.position_mm),
    ("angle error", "rad", |e| e.all.angle_rad),
    ("force error", "N", |e| e.all.force_n),
];

/// Loss (1) of some errors.
fn pose_and_force(e: &excavo_plan::dataset::PhysicalErrors) -> f64 {
    e.loss
}

/// The pose part of loss (1), in thousandths (the tables' "x 1e-3": a pose part is a few
/// thousandths, below the reports' three decimals).
fn pose_part(e: &excavo_plan::dataset::PhysicalErrors) -> f64 {
    1e3 * (e.loss - e.loss_force)
}

/// Row `v`'s `f` per seed and test trajectory (`[seed][trajectory]`, the trajectories in the
/// first seed's order) and each trajectory's steps: what [`stats::paired_difference`] resamples.
/// `None` when a seed was measured on other trajectories.
fn per_trajectory(
    eval: &EvalSummary,
    v: Variant,
    f: fn(&excavo_plan::dataset::PhysicalErrors) -> f64,
) -> Option<(Vec<Vec<f64>>, Vec<f64>)> {
    let rows: Vec<&TestErrors> = eval
        .models
        .iter()
        .filter(|m| m.unit.variant == v)
        .filter_map(|m| m.errors.as_ref())
        .collect();
    let first = rows.first()?;
    let ids: Vec<u32> = first.per_trajectory.iter().map(|(id, _)| *id).collect();
    if ids.is_empty()
        || rows.iter().any(|r| r.per_trajectory.iter().map(|p| p.0).ne(ids.iter().copied()))
    {
        return None;
    }
    let weights = first.per_trajectory.iter().map(|(_, e)| e.steps as f64).collect();
    Some((
        rows.iter().map(|r| r.per_trajectory.iter().map(|(_, e)| f(e)).collect()).collect(),
        weights,
    ))
}

/// Holds when the difference's interval lies below 0, does not when above, else undecided.
fn decide_below(d: Option<&MeanStat>) -> Option<bool> {
    let d = d?;
    if d.ci95[1] < 0.0 {
        Some(true)
    } else if d.ci95[0] > 0.0 {
        Some(false)
    } else {
        None
    }
}

/// `; difference -0.01 [-0.02, -0.001] over 5 test trajectories and the seeds`.
fn fmt_difference(d: Option<&MeanStat>) -> String {
    d.map_or("; no interval (fewer than two test trajectories measured alike)".into(), |d| {
        format!(
            "; difference {} [{}, {}], 95 % bootstrap interval over {} test trajectories and the seeds",
            fmt_num(d.mean),
            fmt_num(d.ci95[0]),
            fmt_num(d.ci95[1]),
            d.n
        )
    })
}

/// Table I's rows split into loss (1)'s pose and force parts, the standardised loss, and each
/// row's ratio to all modalities beside the paper's ratio.
fn table1_parts(
    section: &mut Section,
    paper: &crate::report::PaperNumbers,
    eval: &EvalSummary,
    of: &RowValues<'_>,
) -> anyhow::Result<()> {
    let paper_all_value = paper.get("table1.all")?;
    let paper_all = paper_all_value.value;
    let all = stats::mean_stat(&of(Variant::All, &|e| e.all.loss)).map(|m| m.mean);
    let mut rows = Vec::new();
    for (v, key) in [
        (Variant::All, "table1.all"),
        (Variant::ReconstructionFrozen, "table1.pretrained_cnn"),
        (Variant::NoVision, "table1.no_vision"),
        (Variant::NoTactile, "table1.no_tactile"),
        (Variant::Neither, "table1.neither"),
        (Variant::HeightMapFrozen, ""),
        (Variant::HeightMapTuned, ""),
        (Variant::AllRgbd, ""),
        (Variant::NoTactileRgbd, ""),
    ] {
        let Some(loss) = stats::mean_stat(&of(v, &|e| e.all.loss)) else { continue };
        let name = v.name();
        for (what, f) in [
            ("pose part (x 1e-3)", (|e: &TestErrors| pose_part(&e.all)) as ErrorOf),
            ("force part", |e| e.all.loss_force),
            ("standardised loss", |e| e.all.loss_standardised),
        ] {
            if let Some(m) = stats::mean_stat(&of(v, &f)) {
                rows.push(Row::new(format!("{name}: {what}"), "", Ours::Mean(m)));
            }
        }
        let Some(all) = all else { continue };
        let mut row =
            Row::new(format!("{name}: ratio to all"), "", Ours::Value { value: loss.mean / all });
        if let (Ok(p), Some(pa)) = (paper.get(key), paper_all)
            && let Some(pv) = p.value
        {
            row = row.paper(crate::report::PaperValue {
                value: Some(pv / pa),
                std: None,
                text: format!("{} ({} / {})", fmt_num(pv / pa), p.text, paper_all_value.text),
                source: "Table I (ratio)".into(),
            });
        }
        rows.push(row);
    }
    if let Some(k) = &eval.kinematic {
        let e = &k.all;
        rows.push(Row::new(
            format!("{KINEMATIC}: pose part (x 1e-3)"),
            "",
            Ours::Value { value: pose_part(e) },
        ));
        rows.push(Row::new(
            format!("{KINEMATIC}: force part"),
            "",
            Ours::Value { value: e.loss_force },
        ));
        rows.push(Row::new(
            format!("{KINEMATIC}: standardised loss"),
            "",
            Ours::Value { value: e.loss_standardised },
        ));
        if let Some(all) = all {
            rows.push(Row::new(
                format!("{KINEMATIC}: ratio to all"),
                "",
                Ours::Value { value: e.loss / all },
            ));
        }
    }
    section.table(
        "table1_parts",
        "Table: loss (1)'s pose part (weight 10 on x, y, z, pitch) and force part, the loss on \
         the standardised state (what training minimises), and each row's loss over all \
         modalities' beside the paper's ratio.",
        rows,
    );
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
    let kin =
        |l: usize, k: usize| eval.kinematic_grid.iter().find(|g| g.history == l && g.horizon == k);
    let labels: Vec<String> = (1..=n).map(|v| v.to_string()).collect();
    let kinematic_panel = HeatPanel {
        title: "kinematics + last force (no learning)".into(),
        rows: labels.clone(),
        cols: labels.clone(),
        values: (1..=n).map(|l| (1..=n).map(|k| kin(l, k).map(|g| g.all.loss)).collect()).collect(),
    };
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
            panels: vec![rnn_panel, ff_panel, kinematic_panel],
        },
    )?;
    section.figure(
        format!("figures/{file}"),
        "Fig. 5: test loss of the RNN, FF and the kinematic baseline.",
    );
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
    let pose_cells = |f: &dyn Fn(usize) -> Option<f64>| {
        (1..=n).map(|k| f(k).map_or("—".into(), fmt_num)).collect::<Vec<_>>().join(" / ")
    };
    let lw = c.dataset.window.history.min(n);
    let rnn_pose = |k: usize| {
        eval.grid.iter().find(|g| g.history == lw && g.horizon == k).map(|g| pose_part(&g.all))
    };
    let kin_pose = |k: usize| kin(lw, k).map(|g| pose_part(&g.all));
    rows.push(Row::new(
        format!("RNN, l = {lw}, k = 1..{n}: pose part (x 1e-3)"),
        "",
        Ours::Text { text: pose_cells(&rnn_pose) },
    ));
    rows.push(Row::new(
        format!("{KINEMATIC}, l = {lw}, k = 1..{n}: pose part (x 1e-3)"),
        "",
        Ours::Text { text: pose_cells(&kin_pose) },
    ));
    section.table("fig05", "Table: Fig. 5's cells (seed 0).", rows);
    // The pose part against kinematics at every horizon, over the test trajectories.
    let mut verdicts = Vec::new();
    let mut evidence = Vec::new();
    for k in 1..=n {
        let (Some(r), Some(b)) =
            (eval.grid.iter().find(|g| g.history == lw && g.horizon == k), kin(lw, k))
        else {
            continue;
        };
        let parts =
            |e: &TestErrors| vec![e.per_trajectory.iter().map(|(_, p)| pose_part(p)).collect()];
        let weights: Vec<f64> = r.per_trajectory.iter().map(|(_, p)| p.steps as f64).collect();
        let same = r.per_trajectory.iter().map(|p| p.0).eq(b.per_trajectory.iter().map(|p| p.0));
        let d =
            same.then(|| stats::paired_difference(&parts(r), &parts(b), &weights, 13)).flatten();
        verdicts.push(decide_below(d.as_ref()));
        evidence.push(format!(
            "k = {k}: {} vs {}{}",
            fmt_num(pose_part(&r.all)),
            fmt_num(pose_part(&b.all)),
            d.map_or(String::new(), |d| format!(
                " (difference [{}, {}])",
                fmt_num(d.ci95[0]),
                fmt_num(d.ci95[1])
            ))
        ));
    }
    let holds = if verdicts.is_empty() || verdicts.contains(&Some(false)) {
        (!verdicts.is_empty()).then_some(false)
    } else if verdicts.iter().all(|v| *v == Some(true)) {
        Some(true)
    } else {
        None
    };
    section.claim(
        "the RNN predicts the pose better than kinematics at every horizon (Fig. 5; ours)",
        holds,
        format!(
            "pose part of loss (1), x 1e-3, RNN (seed 0) vs {KINEMATIC}, at l = {lw}: {}; 95 % bootstrap \
             intervals over the test trajectories",
            evidence.join("; ")
        ),
    );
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
    // The same instants predicted by kinematics: mean position error over the predicted steps.
    let mean_mm = |s: &excavo_plan::dynamics_evaluation::Snapshot| {
        let e: Vec<f64> = s
            .predicted
            .iter()
            .zip(&s.truth)
            .map(|(p, t)| {
                1000.0
                    * ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2) + (p[2] - t[2]).powi(2)).sqrt()
            })
            .collect();
        e.iter().sum::<f64>() / e.len().max(1) as f64
    };
    let rows = along
        .snapshots
        .iter()
        .zip(&along.kinematic)
        .map(|(r, k)| {
            Row::new(
                format!("state {}: RNN / kinematics", r.step),
                "mm",
                Ours::Text { text: format!("{} / {}", fmt_num(mean_mm(r)), fmt_num(mean_mm(k))) },
            )
        })
        .collect();
    section.table(
        "fig06",
        "Table: Fig. 6's instants, mean position error over the predicted steps, the RNN and the \
         kinematic baseline.",
        rows,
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
    for v in Variant::TABLE.into_iter().chain([Variant::FeedForward, Variant::Final]) {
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
    let threads = c.dynamics.threads;
    let stage_s = view.stage_wall_s("train-dynamics");
    section.text(format!(
        "Training time on this machine ({} at a time, one per thread; wall per model):\n\n\
         | model | trained | wall (s) | ms per window and epoch |\n| --- | --- | --- | --- |\n{}\n\n\
         All models: {} s of model training measured{}. The full profile, estimated from this \
         run's cost per window and epoch, its epochs and units, and its dataset scaled by \
         primitives recorded ({}x): {} h of model training, {} h on {} (the full profile's \
         threads; early stopping ignored).",
        count(threads, "model"),
        rows.join("\n"),
        fmt_num(measured),
        stage_s.map_or(String::new(), |w| format!(", the stage {} s wall", fmt_num(w))),
        fmt_num(scale),
        fmt_num(estimate / 3600.0),
        fmt_num(estimate / 3600.0 / full.dynamics.threads.max(1) as f64),
        count(full.dynamics.threads, "thread")
    ));
    Ok(())
}
