//! The paper's figure claims judged from kept figure experiments. Each claim of Figures 2-4 is
//! written as data (`experiments/paper/figures.toml`, [`PaperFigures`]): the paper's words, the
//! experiment and kept folder that measure it, and one or more checks a kept result can pass or
//! fail ([`Check`]: a series that stays near its best, rises, peaks inside its range; one point
//! beating another; a converged p_t below or above a mark; each arm leading a share of the
//! steps). `lmbope results` judges every figure and writes the table into the results page and
//! the README, so the verdicts are never typed by hand.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::results_page::{Measured, ResultsPageError, Verdict};
use super::{CellResult, ExperimentFile, Group, report};

/// The paper's figure claims (`experiments/paper/figures.toml`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperFigures {
    /// Where the claims were read (paper, section).
    pub source: String,
    /// One entry per figure panel, in the page's order.
    pub figures: Vec<FigureClaim>,
}

/// One figure's claim and how it is checked.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureClaim {
    /// Short label (`2a`).
    pub id: String,
    /// The claim in the paper's words (shortened).
    pub claim: String,
    /// The experiment file that measures it, relative to the claims file's manifest.
    pub experiment: PathBuf,
    /// Its kept folder (`cells/<id>/result.json`), relative to the manifest.
    pub kept: PathBuf,
    /// The checks; the figure holds when every one does.
    pub checks: Vec<Check>,
}

/// A point of a figure: a variant at a swept value (None: its cells without one).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Point {
    /// The variant.
    pub variant: String,
    /// The swept value as the experiment file writes it (`"1000000"`, `"expert"`).
    #[serde(default)]
    pub value: Option<String>,
}

/// One measurable part of a claim, on one dataset of the figure's experiment.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Check {
    /// The variant's series stays near its best: at least `share` of the swept values score
    /// within `within` (a fraction) of the best mean ("performs well on most sizes").
    Robust {
        /// Dataset.
        dataset: String,
        /// Variant.
        variant: String,
        /// Fraction of the best mean a value may fall short by.
        within: f64,
        /// Fraction of the values that must be within it.
        share: f64,
    },
    /// The series rises along the swept values in the file's order: the last above the first
    /// beyond both spreads, and no step down beyond both spreads.
    Rises {
        /// Dataset.
        dataset: String,
        /// Variant.
        variant: String,
    },
    /// The series' best mean lies strictly inside its range (rises, then falls).
    Peaks {
        /// Dataset.
        dataset: String,
        /// Variant.
        variant: String,
    },
    /// `better` scores above `than` ([`Verdict::of`]: beyond both spreads, or by the means).
    Beats {
        /// Dataset.
        dataset: String,
        /// The point claimed ahead.
        better: Point,
        /// The point it beats.
        than: Point,
    },
    /// The converged p_t (mean over seeds) at `at` is below `below` and/or above `above`.
    #[serde(rename = "p_t")]
    ConvergedPt {
        /// Dataset.
        dataset: String,
        /// The point.
        at: Point,
        /// Upper mark, if any.
        #[serde(default)]
        below: Option<f64>,
        /// Lower mark, if any.
        #[serde(default)]
        above: Option<f64>,
    },
    /// Every arm of the variant's cells leads at least `at_least` of the contested planning
    /// steps (mean over the cells): planning follows each policy somewhere.
    ArmsLead {
        /// Dataset.
        dataset: String,
        /// Variant.
        variant: String,
        /// The least share of contested steps per arm.
        at_least: f64,
    },
}

/// How a figure, or one check of it, answers its claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FigureVerdict {
    /// Holds (a comparison: beyond both spreads).
    Holds,
    /// Partly: some checks hold and some do not, or a comparison by the means only.
    Partly,
    /// Does not hold.
    No,
}

impl FigureVerdict {
    /// The word the table prints.
    pub fn word(self) -> &'static str {
        match self {
            FigureVerdict::Holds => "holds",
            FigureVerdict::Partly => "partly",
            FigureVerdict::No => "does not",
        }
    }
}

/// One check's outcome: what was measured, in words, and its verdict (None: cells missing).
#[derive(Debug, Clone, PartialEq)]
pub struct CheckOutcome {
    /// The numbers, e.g. "L-MBOP-E on hopper-medium: 7 of 9 sizes within 20% of 45.6 (at 9)".
    pub text: String,
    /// The verdict, None where a cell it needs has not finished.
    pub verdict: Option<FigureVerdict>,
}

/// A judged figure.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureJudgement {
    /// Its label.
    pub id: String,
    /// The paper's claim.
    pub claim: String,
    /// Finished (kept, not stale) cells of its experiment, and all its cells.
    pub finished: usize,
    /// All the experiment's cells.
    pub cells: usize,
    /// Each check.
    pub checks: Vec<CheckOutcome>,
    /// The figure's verdict: every check holds, none does, or between (None: a check is
    /// unmeasured).
    pub verdict: Option<FigureVerdict>,
}

/// What a figure's checks read: its groups (dataset, variant, value) and finished cells.
struct Kept<'a> {
    exp: &'a ExperimentFile,
    groups: &'a [Group],
    results: &'a [CellResult],
}

impl Kept<'_> {
    fn group(&self, dataset: &str, p: &Point) -> Option<&Group> {
        self.groups
            .iter()
            .find(|g| g.dataset == dataset && g.variant == p.variant && g.sweep_value == p.value)
    }

    /// The variant's groups on `dataset` in the file's order of swept values.
    fn series(&self, dataset: &str, variant: &str) -> Vec<Option<&Group>> {
        let values = self.exp.sweep_values();
        values
            .iter()
            .map(|v| {
                self.group(
                    dataset,
                    &Point {
                        variant: variant.into(),
                        value: Some(v.clone()),
                    },
                )
            })
            .collect()
    }
}

fn label(p: &Point) -> String {
    match &p.value {
        Some(v) => format!("{} at {v}", p.variant.to_uppercase()),
        None => p.variant.to_uppercase(),
    }
}

fn measured(g: &Group) -> Measured {
    g.into()
}

fn missing(what: String) -> CheckOutcome {
    CheckOutcome {
        text: format!("{what}: not measured"),
        verdict: None,
    }
}

fn holds_if(ok: bool) -> Option<FigureVerdict> {
    Some(if ok {
        FigureVerdict::Holds
    } else {
        FigureVerdict::No
    })
}

impl Check {
    /// Judges the check on a figure's kept results.
    fn judge(&self, k: &Kept<'_>) -> CheckOutcome {
        match self {
            Check::Robust {
                dataset,
                variant,
                within,
                share,
            } => robust(k, dataset, variant, *within, *share),
            Check::Rises { dataset, variant } => rises(k, dataset, variant),
            Check::Peaks { dataset, variant } => peaks(k, dataset, variant),
            Check::Beats {
                dataset,
                better,
                than,
            } => beats(k, dataset, better, than),
            Check::ConvergedPt {
                dataset,
                at,
                below,
                above,
            } => converged_pt(k, dataset, at, *below, *above),
            Check::ArmsLead {
                dataset,
                variant,
                at_least,
            } => arms_lead(k, dataset, variant, *at_least),
        }
    }
}

fn robust(k: &Kept<'_>, dataset: &str, variant: &str, within: f64, share: f64) -> CheckOutcome {
    let Some(s) = complete(&k.series(dataset, variant)) else {
        return missing(format!("{} on {dataset}", variant.to_uppercase()));
    };
    let values = k.exp.sweep_values();
    let (bi, best) = best_of(&s);
    let near = s
        .iter()
        .filter(|g| g.score_mean >= best * (1.0 - within))
        .count();
    CheckOutcome {
        text: format!(
            "{} on {dataset}: {near} of {} values within {:.0}% of the best ({best:.1} at {})",
            variant.to_uppercase(),
            s.len(),
            within * 100.0,
            values[bi]
        ),
        verdict: holds_if(near as f64 >= share * s.len() as f64),
    }
}

fn rises(k: &Kept<'_>, dataset: &str, variant: &str) -> CheckOutcome {
    let Some(s) = complete(&k.series(dataset, variant)) else {
        return missing(format!("{} on {dataset}", variant.to_uppercase()));
    };
    let (first, last) = (measured(s[0]), measured(s[s.len() - 1]));
    let falls = s
        .windows(2)
        .filter(|w| Verdict::of(&measured(w[0]), &measured(w[1])) == Verdict::Beyond)
        .count();
    let verdict = match (Verdict::of(&last, &first), falls) {
        (Verdict::Beyond, 0) => FigureVerdict::Holds,
        (Verdict::No, _) => FigureVerdict::No,
        _ => FigureVerdict::Partly,
    };
    let means: Vec<String> = s.iter().map(|g| format!("{:.1}", g.score_mean)).collect();
    CheckOutcome {
        text: format!(
            "{} on {dataset}: {} ({falls} steps down beyond the spreads)",
            variant.to_uppercase(),
            means.join(" → ")
        ),
        verdict: Some(verdict),
    }
}

fn peaks(k: &Kept<'_>, dataset: &str, variant: &str) -> CheckOutcome {
    let Some(s) = complete(&k.series(dataset, variant)) else {
        return missing(format!("{} on {dataset}", variant.to_uppercase()));
    };
    let values = k.exp.sweep_values();
    let (bi, best) = best_of(&s);
    CheckOutcome {
        text: format!(
            "{} on {dataset}: best {best:.1} at {} (range {} .. {})",
            variant.to_uppercase(),
            values[bi],
            values[0],
            values[values.len() - 1]
        ),
        verdict: holds_if(bi > 0 && bi + 1 < s.len()),
    }
}

fn beats(k: &Kept<'_>, dataset: &str, better: &Point, than: &Point) -> CheckOutcome {
    let (Some(a), Some(b)) = (k.group(dataset, better), k.group(dataset, than)) else {
        return missing(format!(
            "{} against {} on {dataset}",
            label(better),
            label(than)
        ));
    };
    let verdict = match Verdict::of(&measured(a), &measured(b)) {
        Verdict::Beyond => FigureVerdict::Holds,
        Verdict::MeanOnly => FigureVerdict::Partly,
        Verdict::No => FigureVerdict::No,
    };
    CheckOutcome {
        text: format!(
            "{} {:.1} ± {:.1} against {} {:.1} ± {:.1} on {dataset}",
            label(better),
            a.score_mean,
            a.score_spread,
            label(than),
            b.score_mean,
            b.score_spread
        ),
        verdict: Some(verdict),
    }
}

fn converged_pt(
    k: &Kept<'_>,
    dataset: &str,
    at: &Point,
    below: Option<f64>,
    above: Option<f64>,
) -> CheckOutcome {
    let Some(p) = k.group(dataset, at).and_then(|g| g.converged_p_t) else {
        return missing(format!("p_t of {} on {dataset}", label(at)));
    };
    let mark = match (below, above) {
        (Some(b), Some(a)) => format!("between {a} and {b}"),
        (Some(b), None) => format!("below {b}"),
        (None, Some(a)) => format!("above {a}"),
        (None, None) => "any".into(),
    };
    CheckOutcome {
        text: format!(
            "converged p_t of {} on {dataset}: {p:.2} (claimed {mark})",
            label(at)
        ),
        verdict: holds_if(below.is_none_or(|b| p < b) && above.is_none_or(|a| p > a)),
    }
}

fn arms_lead(k: &Kept<'_>, dataset: &str, variant: &str, at_least: f64) -> CheckOutcome {
    let leads: Vec<_> = k
        .results
        .iter()
        .filter(|r| r.cell.dataset == dataset && r.cell.variant == variant)
        .filter_map(|r| r.arm_lead.as_ref())
        .collect();
    if leads.is_empty() {
        return missing(format!(
            "where each arm of {} led on {dataset}",
            variant.to_uppercase()
        ));
    }
    let mut share: BTreeMap<&str, f64> = BTreeMap::new();
    for l in &leads {
        for a in &l.arms {
            *share.entry(a.arm.as_str()).or_default() += a.led_fraction / leads.len() as f64;
        }
    }
    let parts: Vec<String> = share
        .iter()
        .map(|(arm, s)| format!("{arm} {s:.2}"))
        .collect();
    CheckOutcome {
        text: format!(
            "share of contested steps each arm of {} led on {dataset} ({} cells): {}",
            variant.to_uppercase(),
            leads.len(),
            parts.join(", ")
        ),
        verdict: holds_if(share.len() >= 2 && share.values().all(|&s| s >= at_least)),
    }
}

/// The series when every value has finished cells.
fn complete<'a>(s: &[Option<&'a Group>]) -> Option<Vec<&'a Group>> {
    if s.is_empty() {
        return None;
    }
    s.iter().copied().collect()
}

/// The index and mean of the series' best value (the first of equals).
fn best_of(s: &[&Group]) -> (usize, f64) {
    s.iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |(bi, b), (i, g)| {
            if g.score_mean > b {
                (i, g.score_mean)
            } else {
                (bi, b)
            }
        })
}

/// A figure's verdict from its checks' (None while any is unmeasured).
fn overall(checks: &[CheckOutcome]) -> Option<FigureVerdict> {
    let v: Option<Vec<FigureVerdict>> = checks.iter().map(|c| c.verdict).collect();
    let v = v?;
    if v.is_empty() {
        None
    } else if v.iter().all(|&x| x == FigureVerdict::Holds) {
        Some(FigureVerdict::Holds)
    } else if v.iter().all(|&x| x == FigureVerdict::No) {
        Some(FigureVerdict::No)
    } else {
        Some(FigureVerdict::Partly)
    }
}

impl PaperFigures {
    /// Reads the claims file at `path`; every check's dataset must be one of its experiment's
    /// (checked when judged, where the experiment is read).
    pub fn read(path: &Path) -> Result<Self, ResultsPageError> {
        let text = std::fs::read_to_string(path).map_err(|source| ResultsPageError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let f: PaperFigures = toml::from_str(&text).map_err(|e| ResultsPageError::Invalid {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        for (i, fig) in f.figures.iter().enumerate() {
            if fig.checks.is_empty() {
                return Err(ResultsPageError::Invalid {
                    path: path.to_path_buf(),
                    detail: format!(
                        "figures[{i}] ({}): no checks (expected at least one)",
                        fig.id
                    ),
                });
            }
        }
        Ok(f)
    }
}

fn dataset_of(c: &Check) -> &str {
    match c {
        Check::Robust { dataset, .. }
        | Check::Rises { dataset, .. }
        | Check::Peaks { dataset, .. }
        | Check::Beats { dataset, .. }
        | Check::ConvergedPt { dataset, .. }
        | Check::ArmsLead { dataset, .. } => dataset,
    }
}

/// Judges every figure of `figures` (paths relative to `root`) from its kept folder; a figure
/// without a kept folder yet is judged on no cells (every check unmeasured).
pub fn judge_figures(
    root: &Path,
    figures: &PaperFigures,
) -> Result<Vec<FigureJudgement>, ResultsPageError> {
    let mut out = Vec::new();
    for f in &figures.figures {
        let file = root.join(&f.experiment);
        let err = |detail: String| ResultsPageError::Experiment {
            file: file.clone(),
            detail,
        };
        let exp = ExperimentFile::read(&file).map_err(|e| err(e.to_string()))?;
        if let Some(c) = f
            .checks
            .iter()
            .find(|c| !exp.datasets.iter().any(|d| d.name == dataset_of(c)))
        {
            return Err(err(format!(
                "figure {}: a check names dataset '{}', which the experiment does not have",
                f.id,
                dataset_of(c)
            )));
        }
        let kept = root.join(&f.kept);
        let (groups, results) = if kept.join("cells").is_dir() {
            let (rep, results) = report(&exp, &kept, None).map_err(|e| err(e.to_string()))?;
            (rep.groups, results)
        } else {
            (Vec::new(), Vec::new())
        };
        let k = Kept {
            exp: &exp,
            groups: &groups,
            results: &results,
        };
        let checks: Vec<CheckOutcome> = f.checks.iter().map(|c| c.judge(&k)).collect();
        out.push(FigureJudgement {
            id: f.id.clone(),
            claim: f.claim.clone(),
            finished: results.len(),
            cells: exp.cells().len(),
            verdict: overall(&checks),
            checks,
        });
    }
    Ok(out)
}

/// The figures' table: one line per figure with the paper's claim, our numbers and the verdict.
pub fn figures_markdown(judged: &[FigureJudgement]) -> String {
    let mut md = String::from(
        "| figure | the paper's claim | ours (kept results) | verdict |\n|---|---|---|---|\n",
    );
    for j in judged {
        let ours: Vec<String> = j
            .checks
            .iter()
            .map(|c| match c.verdict {
                Some(v) => format!("{} ({})", c.text, v.word()),
                None => c.text.clone(),
            })
            .collect();
        let verdict = match j.verdict {
            Some(v) => v.word().to_string(),
            None => format!("not measured ({} of {} cells kept)", j.finished, j.cells),
        };
        md.push_str(&format!(
            "| {} | {} | {} | {verdict} |\n",
            j.id,
            j.claim,
            ours.join("; ")
        ));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(v: Option<FigureVerdict>) -> CheckOutcome {
        CheckOutcome {
            text: String::new(),
            verdict: v,
        }
    }

    #[test]
    fn a_figure_holds_when_every_check_does_and_is_unmeasured_while_one_is() {
        use FigureVerdict::*;
        let all = |v: &[Option<FigureVerdict>]| {
            overall(&v.iter().map(|&x| outcome(x)).collect::<Vec<_>>())
        };
        assert_eq!(all(&[Some(Holds), Some(Holds)]), Some(Holds));
        assert_eq!(all(&[Some(Holds), Some(No)]), Some(Partly));
        assert_eq!(all(&[Some(No), Some(No)]), Some(No));
        assert_eq!(all(&[Some(Partly)]), Some(Partly));
        assert_eq!(all(&[Some(Holds), None]), None);
    }
}
