//! The planner part of the latent-model contest (docs/guide/contest.md): for each algorithm of
//! a grid, every configuration (variant and swept value) is scored by its mean normalised score
//! over all its cells (the tuning datasets and seeds), and the best one becomes the algorithm's
//! preset; within a margin of the best, the one that changes fewest of the planner's knobs
//! (kappa, K_Q) from today's preset wins. The rule is written in the experiment file's
//! `[contest]` section before any cell runs, and the report applies it to the finished cells.

use serde::{Deserialize, Serialize};

use super::{Cell, CellResult, ExperimentFile};
use crate::algo::{Algo, TrainConfig};
use crate::validation::{Checker, Real, Validate};

/// How the winner of each algorithm is chosen (an experiment file's `[contest]` section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerContestRule {
    /// Normalised points within which a configuration nearer the preset beats the best.
    /// Valid: >= 0. Default 1.
    pub margin: f64,
    /// Mean ESS / N below which a configuration is flagged: its planner acted on about one
    /// rollout, so its score says little about planning. Valid: 0..=1. Default 0.02.
    pub min_ess_fraction: f64,
}

impl Default for PlannerContestRule {
    fn default() -> Self {
        Self {
            margin: 1.0,
            min_ess_fraction: 0.02,
        }
    }
}

impl Validate for PlannerContestRule {
    fn check(&self, c: &mut Checker) {
        c.real("margin", self.margin, Real::AtLeast(0.0));
        c.real(
            "min_ess_fraction",
            self.min_ess_fraction,
            Real::Closed(0.0, 1.0),
        );
    }
}

/// One configuration of an algorithm: a variant at one swept value, over all its cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Configuration {
    /// The variant.
    pub variant: String,
    /// The swept value (as written), if the grid sweeps.
    pub sweep_value: Option<String>,
    /// The planner's MPPI temperature in its cells.
    pub kappa: f64,
    /// The arms' K_Q in its cells.
    pub k_q: usize,
    /// How many of (kappa, K_Q) differ from the algorithm's preset.
    pub knobs_off_preset: usize,
    /// Its cells in the grid.
    pub cells: usize,
    /// Of those, the finished ones.
    pub finished: usize,
    /// Mean normalised score over the finished cells (each cell's mean over its episodes).
    pub mean_score: f64,
    /// Sample standard deviation (n - 1) of the cells' scores.
    pub std_score: f64,
    /// Mean ESS / N over the finished cells.
    pub mean_ess_fraction: f64,
    /// Mean p_t over the finished cells (1 for a planner of one arm).
    pub mean_p_t: f64,
}

/// The contest of one algorithm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlgoContest {
    /// The algorithm.
    pub algo: Algo,
    /// Its configurations, in grid order.
    pub configurations: Vec<Configuration>,
    /// The index of the winner in `configurations`; None until every cell has finished.
    pub winner: Option<usize>,
}

/// Applies `rule` to the finished cells `results` of `exp`: one contest per algorithm that
/// plans (BC has nothing to tune), in the grid's order.
pub fn planner_contest(
    exp: &ExperimentFile,
    results: &[CellResult],
    rule: &PlannerContestRule,
) -> Result<Vec<AlgoContest>, super::ExperimentError> {
    let cells = exp.cells();
    let mut contests: Vec<AlgoContest> = Vec::new();
    for cell in cells.iter().filter(|c| c.algo != Algo::Bc) {
        let cfg = exp.config_of(cell)?;
        let contest = match contests.iter_mut().find(|a| a.algo == cell.algo) {
            Some(a) => a,
            None => {
                contests.push(AlgoContest {
                    algo: cell.algo,
                    configurations: Vec::new(),
                    winner: None,
                });
                contests.last_mut().expect("just pushed")
            }
        };
        let same =
            |k: &Configuration| k.variant == cell.variant && k.sweep_value == cell.sweep_value;
        if let Some(k) = contest.configurations.iter_mut().find(|k| same(k)) {
            k.cells += 1;
        } else {
            contest.configurations.push(configuration_of(cell, &cfg));
        }
    }
    for contest in &mut contests {
        for k in &mut contest.configurations {
            summarise(k, results);
        }
        contest.winner = winner(&contest.configurations, rule.margin);
    }
    Ok(contests)
}

/// A configuration with its settings and no cells counted beyond `cell`'s.
fn configuration_of(cell: &Cell, cfg: &TrainConfig) -> Configuration {
    let preset = TrainConfig::preset(cell.algo);
    let knobs_off_preset = usize::from(cfg.planner.kappa != preset.planner.kappa)
        + usize::from(cfg.arms.k_q != preset.arms.k_q);
    Configuration {
        variant: cell.variant.clone(),
        sweep_value: cell.sweep_value.clone(),
        kappa: cfg.planner.kappa,
        k_q: cfg.arms.k_q,
        knobs_off_preset,
        cells: 1,
        finished: 0,
        mean_score: f64::NAN,
        std_score: f64::NAN,
        mean_ess_fraction: f64::NAN,
        mean_p_t: f64::NAN,
    }
}

/// Fills `k`'s figures from the finished cells among `results` that belong to it.
fn summarise(k: &mut Configuration, results: &[CellResult]) {
    // A result carries its cell, so its variant and value say whose it is.
    let mine: Vec<&CellResult> = results
        .iter()
        .filter(|r| r.cell.variant == k.variant && r.cell.sweep_value == k.sweep_value)
        .collect();
    k.finished = mine.len();
    if mine.is_empty() {
        return;
    }
    let scores: Vec<f64> = mine
        .iter()
        .map(|r| r.summary.mean_normalized_score)
        .collect();
    (k.mean_score, k.std_score) = crate::eval::trained::mean_sample_std(&scores);
    let mean = |f: &dyn Fn(&crate::eval::trained::PlanningStats) -> f64| {
        let v: Vec<f64> = mine
            .iter()
            .filter_map(|r| r.summary.planning.as_ref().map(f))
            .collect();
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    k.mean_ess_fraction = mean(&|p| p.mean_ess_fraction);
    k.mean_p_t = mean(&|p| p.mean_p_t);
}

/// The highest mean score wins; within `margin` of it, the configuration with the fewest knobs
/// off the preset (then the higher score). None while any configuration has cells to run.
fn winner(configurations: &[Configuration], margin: f64) -> Option<usize> {
    if configurations.is_empty() || configurations.iter().any(|k| k.finished < k.cells) {
        return None;
    }
    let best = configurations
        .iter()
        .map(|k| k.mean_score)
        .fold(f64::NEG_INFINITY, f64::max);
    (0..configurations.len())
        .filter(|&i| configurations[i].mean_score >= best - margin)
        .min_by(|&a, &b| {
            let (ka, kb) = (&configurations[a], &configurations[b]);
            ka.knobs_off_preset
                .cmp(&kb.knobs_off_preset)
                .then(kb.mean_score.total_cmp(&ka.mean_score))
        })
}

/// The contest's section of the report: per algorithm, each configuration's figures and the
/// winner (or how many cells are still to run).
pub fn contest_markdown(contests: &[AlgoContest], rule: &PlannerContestRule) -> String {
    let mut md = format!(
        "\n## The contest's choice\n\nPer algorithm, each configuration's mean normalised score \
         over all its cells (datasets and seeds; ± the sample std over cells), mean ESS / N and \
         p_t. The highest mean wins; within {} points of it, the one with the fewest knobs \
         (kappa, K_Q) off the preset. ESS / N below {} is marked (!): the planner acted on about \
         one rollout.\n\n| algorithm | variant | kappa | K_Q | off preset | cells | score | ESS / N \
         | p_t | |\n|---|---|---|---|---|---|---|---|---|---|\n",
        rule.margin, rule.min_ess_fraction
    );
    for c in contests {
        for (i, k) in c.configurations.iter().enumerate() {
            let figures = if k.finished == 0 {
                "- | - | -".to_string()
            } else {
                let flag = if k.mean_ess_fraction < rule.min_ess_fraction {
                    " (!)"
                } else {
                    ""
                };
                format!(
                    "{:.1} ± {:.1} | {:.3}{flag} | {:.2}",
                    k.mean_score, k.std_score, k.mean_ess_fraction, k.mean_p_t
                )
            };
            let mark = if c.winner == Some(i) {
                "**chosen**"
            } else {
                ""
            };
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {}/{} | {figures} | {mark} |\n",
                c.algo.name(),
                k.variant,
                k.kappa,
                k.k_q,
                k.knobs_off_preset,
                k.finished,
                k.cells
            ));
        }
    }
    for c in contests.iter().filter(|c| c.winner.is_none()) {
        let left: usize = c.configurations.iter().map(|k| k.cells - k.finished).sum();
        md.push_str(&format!(
            "\n{}: no choice yet, {left} cells to run.",
            c.algo.name()
        ));
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(variant: &str, score: f64, off: usize, finished: usize) -> Configuration {
        Configuration {
            variant: variant.into(),
            sweep_value: None,
            kappa: 3.0,
            k_q: 3,
            knobs_off_preset: off,
            cells: 6,
            finished,
            mean_score: score,
            std_score: 0.0,
            mean_ess_fraction: 0.1,
            mean_p_t: 1.0,
        }
    }

    #[test]
    fn the_best_wins_unless_one_nearer_the_preset_is_within_the_margin() {
        let ks = [config("a", 50.0, 2, 6), config("b", 52.0, 1, 6)];
        assert_eq!(winner(&ks, 1.0), Some(1), "2 points clear");
        let ks = [config("a", 51.5, 0, 6), config("b", 52.0, 1, 6)];
        assert_eq!(winner(&ks, 1.0), Some(0), "nearer the preset, within 1");
        let ks = [
            config("a", 51.5, 1, 6),
            config("b", 52.0, 1, 6),
            config("c", 51.8, 1, 6),
        ];
        assert_eq!(winner(&ks, 1.0), Some(1), "equally near: the higher score");
        let ks = [config("a", 51.5, 0, 5), config("b", 52.0, 1, 6)];
        assert_eq!(winner(&ks, 1.0), None, "a cell still to run");
    }
}
