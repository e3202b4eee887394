//! Merging finished cells: mean and spread over seeds per (dataset, variant, swept value), as
//! a markdown table, a CSV file and the data of the experiment's figure.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::file::first_seen;
use super::status::CellState;
use super::{
    Cell, CellResult, ChangedCell, DataCheck, ExperimentFile, FigureKind, PickedExtrinsic,
    ResolvedPicks,
};
use crate::eval::trained::mean_std;

/// The cells of one (dataset, variant, swept value) over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Group {
    /// Dataset.
    pub dataset: String,
    /// Variant.
    pub variant: String,
    /// Swept value.
    pub sweep_value: Option<String>,
    /// Seeds that finished.
    pub seeds: Vec<u64>,
    /// Mean over seeds of each seed's mean normalised score.
    pub score_mean: f64,
    /// Sample standard deviation over seeds' means (n - 1: the seeds are a sample of training
    /// runs); over episodes when one seed finished.
    pub score_spread: f64,
    /// Mean over seeds of the converged p_t, when planned with a bandit.
    pub converged_p_t: Option<f64>,
    /// Mean over seeds of the MPPI effective sample size over N (1: uniform weights, the
    /// planner only averages its proposals), for planning variants.
    #[serde(default)]
    pub ess_fraction: Option<f64>,
    /// Episodes in all.
    pub episodes: usize,
    /// Seconds the group's cells spent training, summed (a stage taken from the cache counts
    /// nothing, so the sum over groups is the grid's training time).
    #[serde(default)]
    pub train_secs: f64,
    /// Seconds the group's cells spent in their evaluation episodes, summed.
    #[serde(default)]
    pub eval_secs: f64,
    /// Seconds per training stage, summed over the group's cells that timed their stages
    /// (a stage is counted in the cell that trained it, never where the cache served it).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub stage_secs: BTreeMap<String, f64>,
    /// Mean over seeds of the score by the other reference (a DMC dataset's cells: the task's
    /// R_max of 1000), where every cell reported one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub other_score_mean: Option<f64>,
}

/// What `experiment report` produces.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The groups, in grid order.
    pub groups: Vec<Group>,
    /// Cells finished / in the grid.
    pub finished: usize,
    /// Cells in the grid.
    pub cells: usize,
    /// The datasets' extrinsic policies that `extrinsic_pick` chose from the BC cells.
    #[serde(default)]
    pub picks: Vec<PickedExtrinsic>,
    /// Finished cells left out because their dataset's extrinsic pick waits for BC cells.
    #[serde(default)]
    pub waiting: Vec<String>,
    /// Finished cells in the table that timed their stages (see [`Group::stage_secs`]).
    #[serde(default)]
    pub stage_timed: usize,
    /// Markdown table.
    pub markdown: String,
    /// CSV (one row per group).
    pub csv: String,
    /// Finished cells left out of the table because their stored inputs differ from what the
    /// file makes of them (or were never recorded), with what differs.
    pub stale: Vec<ChangedCell>,
}

impl Report {
    /// Seconds of training of the finished cells in the table, summed over the groups.
    pub fn train_secs(&self) -> f64 {
        // A fold from +0.0: an empty sum of f64 is -0.0, which prints as "-0.00 h".
        self.groups.iter().fold(0.0, |t, g| t + g.train_secs)
    }

    /// Seconds of evaluation of the finished cells in the table, summed over the groups.
    pub fn eval_secs(&self) -> f64 {
        self.groups.iter().fold(0.0, |t, g| t + g.eval_secs)
    }

    /// Where the training time went: a markdown table of minutes per stage and dataset, summed
    /// over the cells that timed their stages (empty when none did, as in results written
    /// before stages were timed). Kept out of [`Report::markdown`], whose table is the same
    /// on every run of the same grid, while wall times are not.
    pub fn stage_minutes_table(&self) -> String {
        let mut stages: Vec<&String> = self
            .groups
            .iter()
            .flat_map(|g| g.stage_secs.keys())
            .collect();
        stages.sort();
        stages.dedup();
        if stages.is_empty() {
            return String::new();
        }
        let mut md = format!(
            "Training minutes by stage ({} of {} finished cells timed their stages; a stage \
             counts in the cell that trained it, not where the cache served it):\n\n| dataset |",
            self.stage_timed, self.finished
        );
        for s in &stages {
            md.push_str(&format!(" {s} |"));
        }
        md.push_str(" all |\n");
        md.push_str(&"|---".repeat(stages.len() + 2));
        md.push_str("|\n");
        // Datasets whose cells all came before stage timing (or from the cache) have no row.
        let timed = self.groups.iter().filter(|g| !g.stage_secs.is_empty());
        for d in first_seen(timed.map(|g| &g.dataset)) {
            let row: Vec<f64> = stages
                .iter()
                .map(|s| {
                    // From +0: an empty f64 sum is -0, which prints as "-0.0".
                    self.groups
                        .iter()
                        .filter(|g| &g.dataset == d)
                        .filter_map(|g| g.stage_secs.get(*s))
                        .fold(0.0, |a, b| a + b)
                })
                .collect();
            md.push_str(&format!("| {d} |"));
            for v in &row {
                md.push_str(&format!(" {:.1} |", v / 60.0));
            }
            md.push_str(&format!(" {:.1} |\n", row.iter().sum::<f64>() / 60.0));
        }
        md
    }
}

pub use crate::eval::trained::mean_sample_std;

/// Reads the finished cells of `exp` under `out` and merges them; with `data`, a cell made on
/// other data than the file's now is left out as stale (see [`super::cell_states`]).
pub fn report(
    exp: &ExperimentFile,
    out: &Path,
    data: Option<&DataCheck>,
) -> Result<(Report, Vec<CellResult>), super::ExperimentError> {
    // The extrinsic picks as the table's own BC cells decide them (a stale BC cell decides
    // nothing).
    let (resolved, states) = super::status::cell_states(exp, out, data)?;
    let exp = &resolved.file;
    let cells = exp.cells();
    let mut results = Vec::new();
    let mut stale: Vec<ChangedCell> = Vec::new();
    let mut waiting: Vec<String> = Vec::new();
    for (c, state) in states {
        match state {
            CellState::Finished(r) => results.push(*r),
            CellState::Stale(changes) => stale.push(ChangedCell {
                cell: c.id,
                changes,
                retrain: false,
            }),
            CellState::Waiting => waiting.push(c.id),
            CellState::Missing => {}
        }
    }
    let groups = groups_of(&cells, &results);
    let sweep_key = exp.sweep.as_ref().map(|s| s.key.clone());
    let mut md = table_markdown(exp, &cells, &groups, results.len());
    md.push_str(&picks_markdown(&resolved, &waiting, &cells));
    md.push_str(&references_markdown(&results));
    md.push_str(&leads_markdown(&results));
    if let Some(rule) = &exp.contest {
        let contests = super::planner_contest::planner_contest(exp, &results, rule)?;
        md.push_str(&super::planner_contest::contest_markdown(&contests, rule));
    }
    md.push_str(&notes_markdown(&results, &stale));
    let csv = csv_of(&groups, sweep_key.as_deref());
    Ok((
        Report {
            groups,
            finished: results.len(),
            cells: cells.len(),
            picks: resolved.picked.clone(),
            waiting,
            stage_timed: results.iter().filter(|r| !r.stage_secs.is_empty()).count(),
            markdown: md,
            csv,
            stale,
        },
        results,
    ))
}

/// One group per (dataset, variant, swept value) with finished cells, in grid order: the mean
/// and sample spread of its seeds' scores and its other figures.
fn groups_of(cells: &[Cell], results: &[CellResult]) -> Vec<Group> {
    let mut groups: Vec<Group> = Vec::new();
    for c in cells {
        let key = (&c.dataset, &c.variant, &c.sweep_value);
        if groups
            .iter()
            .any(|g| (&g.dataset, &g.variant, &g.sweep_value) == key)
        {
            continue;
        }
        let rs: Vec<&CellResult> = results
            .iter()
            .filter(|r| (&r.cell.dataset, &r.cell.variant, &r.cell.sweep_value) == key)
            .collect();
        if rs.is_empty() {
            continue;
        }
        let means: Vec<f64> = rs.iter().map(|r| r.summary.mean_normalized_score).collect();
        let (score_mean, mut score_spread) = mean_sample_std(&means);
        if rs.len() == 1 {
            score_spread = rs[0].summary.std_normalized_score;
        }
        let pts: Vec<f64> = rs.iter().filter_map(|r| r.converged_p_t).collect();
        let ess: Vec<f64> = rs
            .iter()
            .filter_map(|r| r.summary.planning.as_ref().map(|p| p.mean_ess_fraction))
            .collect();
        let other: Option<Vec<f64>> = rs
            .iter()
            .map(|r| {
                r.summary
                    .other_normalization
                    .as_ref()
                    .map(|o| o.mean_normalized_score)
            })
            .collect();
        groups.push(Group {
            dataset: c.dataset.clone(),
            variant: c.variant.clone(),
            sweep_value: c.sweep_value.clone(),
            seeds: rs.iter().map(|r| r.cell.seed).collect(),
            score_mean,
            score_spread,
            converged_p_t: (!pts.is_empty()).then(|| mean_std(&pts).0),
            ess_fraction: (!ess.is_empty()).then(|| mean_std(&ess).0),
            episodes: rs.iter().map(|r| r.summary.episodes.len()).sum(),
            train_secs: rs.iter().map(|r| r.train_secs).sum(),
            eval_secs: rs.iter().map(|r| r.summary.wall_secs).sum(),
            stage_secs: rs.iter().fold(BTreeMap::new(), |mut m, r| {
                for (k, v) in &r.stage_secs {
                    *m.entry(k.clone()).or_insert(0.0) += v;
                }
                m
            }),
            other_score_mean: other.map(|v| mean_std(&v).0),
        });
    }
    groups
}

/// The title, the sentence on what the figures are, and the table: a row per (dataset, swept
/// value), a column per variant.
fn table_markdown(
    exp: &ExperimentFile,
    cells: &[Cell],
    groups: &[Group],
    finished: usize,
) -> String {
    let variants = exp.variant_names();
    let mut md = format!(
        "# {}\n\n{}\n\nNormalised score, mean ± sample std over seeds' means (episodes in brackets; one seed: the std over its episodes), and for \
         planners the mean MPPI effective sample size over N (ESS/N; 1: uniform weights); {} \
         of {} cells finished.\n\n",
        exp.name,
        exp.description,
        finished,
        cells.len()
    );
    let sweep_key = exp.sweep.as_ref().map(|s| s.key.clone());
    let row_keys = first_seen(cells.iter().map(|c| (&c.dataset, &c.sweep_value)));
    md.push_str("| dataset |");
    if let Some(k) = &sweep_key {
        md.push_str(&format!(" {k} |"));
    }
    for v in &variants {
        md.push_str(&format!(" {v} |"));
    }
    md.push('\n');
    md.push_str(&"|---".repeat(1 + usize::from(sweep_key.is_some()) + variants.len()));
    md.push_str("|\n");
    for &(d, val) in &row_keys {
        md.push_str(&format!("| {d} |"));
        if sweep_key.is_some() {
            md.push_str(&format!(" {} |", val.clone().unwrap_or_default()));
        }
        for v in &variants {
            match groups
                .iter()
                .find(|g| &g.dataset == d && &g.variant == v && &g.sweep_value == val)
            {
                Some(g) => {
                    md.push_str(&format!(
                        " {:.1} ± {:.1} ({})",
                        g.score_mean, g.score_spread, g.episodes
                    ));
                    if let Some(e) = g.ess_fraction {
                        md.push_str(&format!(", ESS/N {e:.2}"));
                    }
                    // The heatmap's own values: the converged p_t beside the score.
                    match g.converged_p_t {
                        Some(p) if exp.figure == FigureKind::PtHeatmap => {
                            md.push_str(&format!(", p_t {p:.2} |"))
                        }
                        _ => md.push_str(" |"),
                    }
                }
                None => md.push_str(" - |"),
            }
        }
        md.push('\n');
    }
    md
}

/// The extrinsic picks made and those still waiting, with the cells they leave out.
fn picks_markdown(resolved: &ResolvedPicks, waiting: &[String], cells: &[Cell]) -> String {
    let mut md = String::new();
    if !resolved.picked.is_empty() || !resolved.pending.is_empty() {
        md.push_str("\nExtrinsic policies picked by the BC's score (`extrinsic_pick`):\n\n");
        for p in &resolved.picked {
            md.push_str(&format!("- {}\n", p.describe()));
        }
        for (d, missing) in &resolved.pending {
            let left_out: Vec<&str> = waiting
                .iter()
                .filter(|id| cells.iter().any(|c| &c.id == *id && &c.dataset == d))
                .map(String::as_str)
                .collect();
            md.push_str(&format!(
                "- {d}: not yet picked (waits for {}){}\n",
                missing.join(", "),
                if left_out.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; its finished cells with an extrinsic arm are left out until then: {}",
                        left_out.join(", ")
                    )
                }
            ));
        }
    }
    md
}

/// Which reference returns the scores stand on, per dataset (a DMC dataset's own, with the
/// task's beside them).
fn references_markdown(results: &[CellResult]) -> String {
    let mut md = String::new();
    // A second reference recorded without its returns (by a summary written before they were)
    // is the same one as recorded with them: listed once, with them.
    let mut references: Vec<Reference> = Vec::new();
    for r in results {
        let s = &r.summary;
        let entry = Reference {
            dataset: r.cell.dataset.clone(),
            primary: with_range(&s.score_reference, reference_range(s)),
            other: s
                .other_normalization
                .as_ref()
                .map(|o| (o.source.clone(), o.range)),
        };
        entry.add_to(&mut references);
    }
    if !references.is_empty() {
        md.push_str("\nScores normalised with:\n\n");
        for e in &references {
            md.push_str(&e.line());
        }
    }
    md
}

/// Where each arm led the planning, per cell that measured it (nothing when none did, so that
/// reports of results kept before it existed stay as they were).
fn leads_markdown(results: &[CellResult]) -> String {
    let rows: String = results
        .iter()
        .filter_map(|r| r.arm_lead.as_ref().map(|l| l.markdown(&r.cell.id)))
        .collect();
    if rows.is_empty() {
        return rows;
    }
    format!(
        "\nWhere each arm led: at each planning step where two or more arms had rollouts, the arm \
         of the highest mean rollout return leads; the state features are means over the steps \
         it led, and \"followed\" is the fraction of those steps whose executed action was \
         closest to the leader's mean first action.\n\n\
         | cell | arm | led | state where it led | followed |\n|---|---|---|---|---|\n{rows}"
    )
}

/// The notes under the table: model stages that ended at their budget, and finished cells
/// left out as stale.
fn notes_markdown(results: &[CellResult], stale: &[ChangedCell]) -> String {
    let mut md = String::new();
    // Model stages that ran out of budget have not converged: name them under the table.
    let unconverged: Vec<String> = results
        .iter()
        .flat_map(|r| {
            r.stages
                .iter()
                .filter(|(_, s)| s.at_budget())
                .map(|(stage, s)| format!("- `{}`: {stage}: {}", r.cell.id, s.describe()))
        })
        .collect();
    if !unconverged.is_empty() {
        md.push_str(&format!(
            "\n**{} model stage(s) ended at their budget** (not converged; raise their \
             `max_epochs`):\n\n{}\n",
            unconverged.len(),
            unconverged.join("\n")
        ));
    }
    if !stale.is_empty() {
        md.push_str(&format!(
            "\n**{} finished cell(s) left out**: their results were made with other settings \
             than this file's (stored -> now); rerun them with `lmbope experiment run FILE \
             --out OUT --rerun-changed`.\n",
            stale.len()
        ));
        for c in stale {
            md.push_str(&format!("\n- `{}`: {}", c.cell, c.changes.join("; ")));
        }
        md.push('\n');
    }
    md
}

/// The groups as CSV, one line each.
fn csv_of(groups: &[Group], sweep_key: Option<&str>) -> String {
    let mut csv = String::from(
        "dataset,variant,sweep_key,sweep_value,seeds,episodes,score_mean,score_spread,converged_p_t,ess_fraction,train_secs,eval_secs,other_score_mean\n",
    );
    for g in groups {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{:.4},{:.4},{},{},{:.3},{:.3},{}\n",
            g.dataset,
            g.variant,
            sweep_key.unwrap_or_default(),
            g.sweep_value.clone().unwrap_or_default(),
            g.seeds.len(),
            g.episodes,
            g.score_mean,
            g.score_spread,
            g.converged_p_t.map_or(String::new(), |p| format!("{p:.4}")),
            g.ess_fraction.map_or(String::new(), |e| format!("{e:.4}")),
            g.train_secs,
            g.eval_secs,
            g.other_score_mean
                .map_or(String::new(), |m| format!("{m:.4}"))
        ));
    }
    csv
}

/// The reference returns one dataset's scores stand on, as report.md lists them.
struct Reference {
    dataset: String,
    /// The primary reference with its returns.
    primary: String,
    /// The second reference's source and returns (None where a summary did not record them).
    other: Option<(String, Option<(f64, f64)>)>,
}

impl Reference {
    /// Whether `o` names the same references, a second one's returns missing in one of them
    /// counting as equal.
    fn same_as(&self, o: &Self) -> bool {
        self.dataset == o.dataset
            && self.primary == o.primary
            && match (&self.other, &o.other) {
                (None, None) => true,
                (Some((a, ra)), Some((b, rb))) => {
                    a == b && (ra.is_none() || rb.is_none() || ra == rb)
                }
                _ => false,
            }
    }

    /// `- DATASET: PRIMARY[; also by OTHER in report.csv]`, a line of report.md.
    fn line(&self) -> String {
        match &self.other {
            Some((source, range)) => format!(
                "- {}: {}; also by {} in report.csv\n",
                self.dataset,
                self.primary,
                with_range(source, *range)
            ),
            None => format!("- {}: {}\n", self.dataset, self.primary),
        }
    }

    /// Adds the entry to `list` unless it is there; one there without the second reference's
    /// returns is replaced by this one with them.
    fn add_to(self, list: &mut Vec<Self>) {
        match list.iter_mut().find(|e| e.same_as(&self)) {
            Some(e) if e.other.as_ref().is_some_and(|(_, r)| r.is_none()) => *e = self,
            Some(_) => {}
            None => list.push(self),
        }
    }
}

/// The returns that score 0 and 100 in `s`: as recorded, or, in a summary written before they
/// were, solved from two of its episodes with different returns (the score is linear in the
/// return).
fn reference_range(s: &crate::eval::trained::EvalSummary) -> Option<(f64, f64)> {
    if s.score_range.is_some() {
        return s.score_range;
    }
    let first = s.episodes.first()?;
    let other = s
        .episodes
        .iter()
        .find(|e| (e.episode_return - first.episode_return).abs() > 1e-6)?;
    let slope = (other.normalized_score - first.normalized_score)
        / (other.episode_return - first.episode_return);
    if !slope.is_finite() || slope <= 0.0 {
        return None;
    }
    let min = first.episode_return - first.normalized_score / slope;
    Some((min, min + 100.0 / slope))
}

/// `source (0 = return MIN, 100 = return MAX)`, four significant digits.
fn with_range(source: &str, range: Option<(f64, f64)>) -> String {
    let sig = |x: f64| {
        let digits = if x == 0.0 {
            0
        } else {
            (3 - x.abs().log10().floor() as i32).max(0) as usize
        };
        format!("{x:.digits$}")
    };
    match range {
        Some((lo, hi)) => format!(
            "{source} (0 = return {}, 100 = return {})",
            sig(lo),
            sig(hi)
        ),
        None => source.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::{Reference, mean_sample_std};

    #[test]
    fn the_spread_over_seeds_is_the_sample_std() {
        // 1, 2, 3: population std 0.816, sample std 1.
        let (m, s) = mean_sample_std(&[1.0, 2.0, 3.0]);
        assert!(
            (m - 2.0).abs() < 1e-12 && (s - 1.0).abs() < 1e-12,
            "{m} {s}"
        );
        assert_eq!(mean_sample_std(&[4.0]), (4.0, 0.0));
        assert_eq!(mean_sample_std(&[]), (0.0, 0.0));
    }

    fn entry(dataset: &str, other: Option<Option<(f64, f64)>>) -> Reference {
        Reference {
            dataset: dataset.into(),
            primary: "metadata (0 = return 99.81, 100 = return 768.5)".into(),
            other: other.map(|r| ("random mean / 1000".to_string(), r)),
        }
    }

    #[test]
    fn a_second_reference_without_its_returns_is_listed_once_with_them() {
        let mut list = Vec::new();
        entry("qme", Some(None)).add_to(&mut list);
        entry("qme", Some(Some((99.81, 1000.0)))).add_to(&mut list);
        entry("qme", Some(None)).add_to(&mut list);
        assert_eq!(list.len(), 1);
        assert_eq!(
            list[0].other,
            Some(("random mean / 1000".into(), Some((99.81, 1000.0))))
        );
        // Other returns, another dataset or no second reference: listed apart.
        entry("qme", Some(Some((0.0, 1000.0)))).add_to(&mut list);
        entry("qm", Some(Some((99.81, 1000.0)))).add_to(&mut list);
        entry("qme", None).add_to(&mut list);
        assert_eq!(list.len(), 4);
    }
}
