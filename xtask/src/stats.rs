//! The statistics reports print beside the papers' numbers (shared/reports.md): means with the
//! sample standard deviation and a t-interval of the mean, Wilson intervals for proportions.

use serde::{Deserialize, Serialize};

/// A mean over `n` trials with its spread and 95 % interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct MeanStat {
    /// Mean.
    pub(crate) mean: f64,
    /// Sample standard deviation (n - 1); 0 for one trial.
    pub(crate) std: f64,
    /// Trials.
    pub(crate) n: u64,
    /// 95 % t-interval of the mean (the mean itself for one trial).
    pub(crate) ci95: [f64; 2],
}

/// A proportion `k / n` with its Wilson 95 % interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Proportion {
    /// Successes.
    pub(crate) k: u64,
    /// Trials.
    pub(crate) n: u64,
    /// `k / n` (0 when n = 0).
    pub(crate) p: f64,
    /// Wilson 95 % interval.
    pub(crate) ci95: [f64; 2],
}

/// Mean, standard deviation and t-interval of `values` (`None` when empty).
pub(crate) fn mean_stat(values: &[f64]) -> Option<MeanStat> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Some(MeanStat { mean, std: 0.0, n: 1, ci95: [mean, mean] });
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    let half = t_975(n - 1) * std / (n as f64).sqrt();
    Some(MeanStat { mean, std, n: n as u64, ci95: [mean - half, mean + half] })
}

/// Mean and standard deviation of `values` with a seeded percentile-bootstrap 95 % interval of the
/// mean (2,000 resamples): for skewed, bounded data such as masses, whose t-interval would reach
/// below zero (shared/reports.md).
pub(crate) fn bootstrap_mean(values: &[f64], seed: u64) -> Option<MeanStat> {
    use rand::RngExt;
    let mut stat = mean_stat(values)?;
    if values.len() < 2 {
        return Some(stat);
    }
    let mut rng = excavo_sim::rng_from_seed(seed);
    let n = values.len();
    let mut means: Vec<f64> = (0..2000)
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    stat.ci95 = [means[49], means[1949]];
    Some(stat)
}

/// The ratio of sums `sum(num) / sum(den)` over trials (e.g. grams per action: every trial's
/// mass over every trial's actions) with a seeded percentile-bootstrap 95 % interval (2,000
/// resamples of the trials), as `(ratio, n, interval)`. `None` when empty, the lengths differ or
/// the denominators sum to 0.
pub(crate) fn bootstrap_ratio(num: &[f64], den: &[f64], seed: u64) -> Option<(f64, u64, [f64; 2])> {
    use rand::RngExt;
    let n = num.len();
    let total: f64 = den.iter().sum();
    if n == 0 || den.len() != n || total <= 0.0 {
        return None;
    }
    let ratio = num.iter().sum::<f64>() / total;
    let mut rng = excavo_sim::rng_from_seed(seed);
    let mut ratios: Vec<f64> = (0..2000)
        .map(|_| {
            let (mut a, mut b) = (0.0, 0.0);
            for _ in 0..n {
                let i = rng.random_range(0..n);
                a += num[i];
                b += den[i];
            }
            if b > 0.0 { a / b } else { ratio }
        })
        .collect();
    ratios.sort_by(f64::total_cmp);
    let ci95 = if n < 2 { [ratio, ratio] } else { [ratios[49], ratios[1949]] };
    Some((ratio, n as u64, ci95))
}

/// The difference `A - B` of two model rows' mean losses over the same test units, with a seeded
/// two-level percentile bootstrap (2,000 resamples): the test units (trajectories) resampled
/// together for both rows, since both are measured on them, and each row's training seeds
/// resampled on their own. `a[s][t]` is seed `s`'s loss on unit `t`, `weights[t]` the unit's
/// share of the mean (its windows). The interval covers both where the models come from and
/// what they were tested on; `n` is the number of test units. `None` without data or when a
/// seed's losses do not cover the units.
pub(crate) fn paired_difference(
    a: &[Vec<f64>],
    b: &[Vec<f64>],
    weights: &[f64],
    seed: u64,
) -> Option<MeanStat> {
    use rand::RngExt;
    let units = weights.len();
    let fits = |r: &[Vec<f64>]| !r.is_empty() && r.iter().all(|s| s.len() == units);
    if units == 0 || !fits(a) || !fits(b) {
        return None;
    }
    let row_mean = |r: &[Vec<f64>], seeds: &[usize], picked: &[usize]| {
        let total: f64 = picked.iter().map(|&t| weights[t]).sum::<f64>().max(f64::MIN_POSITIVE);
        seeds
            .iter()
            .map(|&s| picked.iter().map(|&t| weights[t] * r[s][t]).sum::<f64>() / total)
            .sum::<f64>()
            / seeds.len() as f64
    };
    let all_units: Vec<usize> = (0..units).collect();
    let (sa, sb): (Vec<usize>, Vec<usize>) = ((0..a.len()).collect(), (0..b.len()).collect());
    let mean = row_mean(a, &sa, &all_units) - row_mean(b, &sb, &all_units);
    let mut rng = excavo_sim::rng_from_seed(seed);
    let mut draws: Vec<f64> = (0..2000)
        .map(|_| {
            let picked: Vec<usize> = (0..units).map(|_| rng.random_range(0..units)).collect();
            let ra: Vec<usize> = (0..a.len()).map(|_| rng.random_range(0..a.len())).collect();
            let rb: Vec<usize> = (0..b.len()).map(|_| rng.random_range(0..b.len())).collect();
            row_mean(a, &ra, &picked) - row_mean(b, &rb, &picked)
        })
        .collect();
    let m = draws.iter().sum::<f64>() / draws.len() as f64;
    let std =
        (draws.iter().map(|d| (d - m).powi(2)).sum::<f64>() / (draws.len() - 1) as f64).sqrt();
    draws.sort_by(f64::total_cmp);
    Some(MeanStat { mean, std, n: units as u64, ci95: [draws[49], draws[1949]] })
}

/// `k` of `n` with the Wilson score interval at 95 %.
pub(crate) fn proportion(k: u64, n: u64) -> Proportion {
    if n == 0 {
        return Proportion { k, n, p: 0.0, ci95: [0.0, 1.0] };
    }
    let z = 1.959_963_984_540_054_f64;
    let nf = n as f64;
    let p = k as f64 / nf;
    let denom = 1.0 + z * z / nf;
    let centre = (p + z * z / (2.0 * nf)) / denom;
    let half = z * (p * (1.0 - p) / nf + z * z / (4.0 * nf * nf)).sqrt() / denom;
    Proportion { k, n, p, ci95: [(centre - half).max(0.0), (centre + half).min(1.0)] }
}

/// A least-squares line `y = intercept + slope x` with the slope's 95 % t-interval (df n - 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LineFit {
    /// The slope.
    pub(crate) slope: f64,
    /// Its 95 % interval (infinite for two points).
    pub(crate) slope_ci95: [f64; 2],
    /// Points.
    pub(crate) n: u64,
}

impl LineFit {
    /// Whether the slope is positive or negative by its 95 % interval (`None`: not decided,
    /// always so for two points).
    pub(crate) fn sign(&self) -> Option<bool> {
        interval_sign(self.slope_ci95)
    }
}

/// The least-squares line through `(x, y)` (`None` for fewer than two points, unequal lengths
/// or no spread in x).
pub(crate) fn line_fit(x: &[f64], y: &[f64]) -> Option<LineFit> {
    let n = x.len();
    if n < 2 || y.len() != n {
        return None;
    }
    let (mx, my) = (x.iter().sum::<f64>() / n as f64, y.iter().sum::<f64>() / n as f64);
    let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let slope = sxy / sxx;
    let half = if n < 3 {
        f64::INFINITY
    } else {
        let residual: f64 = x.iter().zip(y).map(|(a, b)| (b - my - slope * (a - mx)).powi(2)).sum();
        t_975(n - 2) * (residual / (n - 2) as f64 / sxx).sqrt()
    };
    Some(LineFit { slope, slope_ci95: [slope - half, slope + half], n: n as u64 })
}

/// The 97.5 % quantile of Student's t with `df` degrees of freedom (exact to 3 decimals).
pub(crate) fn t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        // Cornish-Fisher expansion around the normal quantile: within 1e-3 beyond 30.
        _ => {
            let z = 1.959_963_984_540_054_f64;
            let d = df as f64;
            z + (z.powi(3) + z) / (4.0 * d)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * d * d)
        }
    }
}

/// Whether `b`'s mean lies above `a`'s (`up`) or below it: decided only where the 95 % intervals
/// of the two means, each over at least two values, do not overlap (`None`: "not decided").
pub(crate) fn separated(a: &MeanStat, b: &MeanStat, up: bool) -> Option<bool> {
    let (lo, hi) = if up { (a, b) } else { (b, a) };
    // One value has no interval: it decides nothing.
    if a.n < 2 || b.n < 2 {
        None
    } else if hi.ci95[0] > lo.ci95[1] {
        Some(true)
    } else if hi.ci95[1] < lo.ci95[0] {
        Some(false)
    } else {
        None
    }
}

/// Whether a mean (over at least two values) lies above zero (`Some(true)`) or below it
/// (`Some(false)`) by its 95 % interval; `None` where the interval spans zero.
pub(crate) fn sign(d: &MeanStat) -> Option<bool> {
    if d.n < 2 { None } else { interval_sign(d.ci95) }
}

/// Whether a 95 % interval lies above zero (`Some(true)`), below it (`Some(false)`), or spans it.
fn interval_sign(ci95: [f64; 2]) -> Option<bool> {
    if ci95[0] > 0.0 {
        Some(true)
    } else if ci95[1] < 0.0 {
        Some(false)
    } else {
        None
    }
}

/// Whether proportion `a` is lower than `b`: `Some(true)` where `a`'s Wilson interval lies wholly
/// below `b`'s, `Some(false)` wholly above, `None` where they overlap ("not decided").
pub(crate) fn proportion_below(a: &Proportion, b: &Proportion) -> Option<bool> {
    if a.ci95[1] < b.ci95[0] {
        Some(true)
    } else if a.ci95[0] > b.ci95[1] {
        Some(false)
    } else {
        None
    }
}

/// All of several decisions: false if any is false, true if every one is true (and there is
/// at least one), else undecided.
pub(crate) fn all_of(parts: &[Option<bool>]) -> Option<bool> {
    if parts.contains(&Some(false)) {
        Some(false)
    } else if !parts.is_empty() && parts.iter().all(|p| *p == Some(true)) {
        Some(true)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_fit_by_hand() {
        // y = 1 + 2x exactly: the slope, with no residual, has a zero-width interval.
        let exact = line_fit(&[0.0, 1.0, 2.0], &[1.0, 3.0, 5.0]).unwrap();
        assert!((exact.slope - 2.0).abs() < 1e-12 && exact.slope_ci95 == [2.0, 2.0]);
        // Residuals -1/6, 1/3, -1/6 about the slope 1.5 line through (0,0), (1,2), (2,3):
        // s^2 = (1/6) / 1, sxx = 2, half = 12.706 * sqrt(1/12).
        let fit = line_fit(&[0.0, 1.0, 2.0], &[0.0, 2.0, 3.0]).unwrap();
        let half = 12.706 * (1.0f64 / 12.0).sqrt();
        assert!((fit.slope - 1.5).abs() < 1e-12, "{fit:?}");
        assert!((fit.slope_ci95[1] - 1.5 - half).abs() < 1e-9, "{fit:?}");
        assert_eq!(fit.sign(), None, "the interval spans zero: {fit:?}");
        assert_eq!(exact.sign(), Some(true));
        let two = line_fit(&[0.0, 1.0], &[0.0, 1.0]).unwrap();
        assert!(two.slope_ci95[1].is_infinite());
        assert_eq!(two.sign(), None);
        assert!(line_fit(&[1.0, 1.0], &[0.0, 1.0]).is_none());
        assert!(line_fit(&[1.0], &[0.0]).is_none());
        assert!(line_fit(&[1.0, 2.0], &[0.0]).is_none());
    }

    #[test]
    fn means_and_t_intervals_by_hand() {
        let s = mean_stat(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.mean, 2.5);
        assert!((s.std - 1.290_994).abs() < 1e-6);
        // 2.5 +- 3.182 * 1.290994 / 2
        assert!((s.ci95[1] - (2.5 + 3.182 * 1.290_994 / 2.0)).abs() < 1e-6);
        assert_eq!(mean_stat(&[]), None);
        assert_eq!(mean_stat(&[5.0]).unwrap().ci95, [5.0, 5.0]);
        assert!((t_975(40) - 2.021).abs() < 1e-3);
        assert!((t_975(100) - 1.984).abs() < 1e-3);
    }

    #[test]
    fn bootstrap_intervals_stay_inside_the_data_and_are_seeded() {
        let masses = [0.0, 0.0, 0.0, 10.0, 150.0, 120.0];
        let s = bootstrap_mean(&masses, 1).unwrap();
        assert_eq!(s, bootstrap_mean(&masses, 1).unwrap());
        assert!(s.ci95[0] >= 0.0 && s.ci95[1] <= 150.0, "{s:?}");
        assert!(s.ci95[0] < s.mean && s.mean < s.ci95[1]);
        assert!(mean_stat(&masses).unwrap().ci95[0] < 0.0, "the t-interval would reach below 0");
    }

    #[test]
    fn a_paired_difference_separates_only_what_the_units_and_seeds_support() {
        // B is A plus 1 on every unit (one seed each): the difference is -1 whatever units
        // are resampled.
        let a = vec![vec![1.0, 5.0, 3.0]];
        let b: Vec<Vec<f64>> = a.iter().map(|s| s.iter().map(|v| v + 1.0).collect()).collect();
        let w = [1.0, 2.0, 1.0];
        let d = paired_difference(&a, &b, &w, 3).unwrap();
        assert!((d.mean + 1.0).abs() < 1e-12 && (d.ci95[0] + 1.0).abs() < 1e-12, "{d:?}");
        assert!((d.ci95[1] + 1.0).abs() < 1e-12 && d.n == 3);
        // Seeds that disagree widen the interval: each row's seeds are resampled on their own.
        let a2 = vec![vec![1.0, 5.0, 3.0], vec![2.0, 4.0, 3.0]];
        let b2: Vec<Vec<f64>> = a2.iter().map(|s| s.iter().map(|v| v + 1.0).collect()).collect();
        let d2 = paired_difference(&a2, &b2, &w, 3).unwrap();
        assert!((d2.mean + 1.0).abs() < 1e-12 && d2.ci95[0] < -1.0 && d2.ci95[1] > -1.0, "{d2:?}");
        // A row that is better on one unit and worse on another does not separate.
        let c = vec![vec![0.0, 6.0, 3.0]];
        let e = vec![vec![2.0, 4.0, 3.0]];
        let d = paired_difference(&c, &e, &[1.0, 1.0, 1.0], 3).unwrap();
        assert!(d.ci95[0] < 0.0 && d.ci95[1] > 0.0, "{d:?}");
        assert_eq!(d, paired_difference(&c, &e, &[1.0, 1.0, 1.0], 3).unwrap(), "seeded");
        // Weights: a unit counted twice moves the mean towards its difference (-2, 2, 0).
        assert!(d.mean.abs() < 1e-12);
        let d = paired_difference(&c, &e, &[1.0, 2.0, 1.0], 3).unwrap();
        assert!((d.mean - 0.5).abs() < 1e-12);
        let d = paired_difference(&c, &e, &[2.0, 1.0, 1.0], 3).unwrap();
        assert!((d.mean + 0.5).abs() < 1e-12, "{d:?}");
        assert!(paired_difference(&c, &[vec![1.0]], &[1.0, 1.0, 1.0], 3).is_none());
    }

    #[test]
    fn decisions_need_separated_intervals() {
        let m = |mean: f64, half: f64| MeanStat {
            mean,
            std: 1.0,
            n: 5,
            ci95: [mean - half, mean + half],
        };
        assert_eq!(separated(&m(0.0, 1.0), &m(3.0, 1.0), true), Some(true));
        assert_eq!(separated(&m(0.0, 1.0), &m(3.0, 1.0), false), Some(false));
        assert_eq!(separated(&m(0.0, 2.0), &m(3.0, 2.0), true), None);
        assert_eq!(sign(&m(1.0, 0.5)), Some(true));
        assert_eq!(sign(&m(-1.0, 0.5)), Some(false));
        assert_eq!(sign(&m(1.0, 2.0)), None);
        assert_eq!(sign(&MeanStat { n: 1, ..m(5.0, 0.0) }), None);
        // 0/10 [0, 28] % against 10/10 [72, 100] %: separated; 2/10 against 6/10 overlap.
        assert_eq!(proportion_below(&proportion(0, 10), &proportion(10, 10)), Some(true));
        assert_eq!(proportion_below(&proportion(10, 10), &proportion(0, 10)), Some(false));
        assert_eq!(proportion_below(&proportion(2, 10), &proportion(6, 10)), None);
        assert_eq!(all_of(&[Some(true), None]), None);
        assert_eq!(all_of(&[Some(true), None, Some(false)]), Some(false));
        assert_eq!(all_of(&[Some(true), Some(true)]), Some(true));
        assert_eq!(all_of(&[]), None);
    }

    #[test]
    fn wilson_intervals_by_hand() {
        // 5 of 10: 0.2366 .. 0.7634.
        let p = proportion(5, 10);
        assert!((p.ci95[0] - 0.2366).abs() < 1e-4 && (p.ci95[1] - 0.7634).abs() < 1e-4);
        // 0 of 20: 0 .. 0.1611.
        let p = proportion(0, 20);
        assert_eq!(p.ci95[0], 0.0);
        assert!((p.ci95[1] - 0.1611).abs() < 1e-4);
        assert_eq!(proportion(0, 0).ci95, [0.0, 1.0]);
    }

    #[test]
    fn a_ratio_of_sums_and_its_interval() {
        // 10 g over 5 actions and 0 g over 5 (a jam): 1 g per action.
        let (r, n, ci) = bootstrap_ratio(&[10.0, 0.0], &[5.0, 5.0], 1).unwrap();
        assert_eq!((r, n), (1.0, 2));
        assert!(ci[0] <= 1.0 && ci[1] >= 1.0 && ci[1] <= 2.0, "{ci:?}");
        // Equal ratios in every trial: a point interval.
        let (_, _, ci) = bootstrap_ratio(&[2.0, 4.0, 6.0], &[1.0, 2.0, 3.0], 1).unwrap();
        assert_eq!(ci, [2.0, 2.0]);
        assert!(bootstrap_ratio(&[1.0], &[0.0], 1).is_none());
        assert!(bootstrap_ratio(&[1.0, 2.0], &[1.0], 1).is_none());
    }
}
