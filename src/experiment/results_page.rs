//! The results page: Table I measured from kept experiment folders beside the paper's numbers,
//! each of the paper's claims judged row by row, as one markdown document. `lmbope results`
//! writes it (`docs/results.md`); a test keeps the committed page equal to what the code makes.
//!
//! What the page reads is data: a manifest (`experiments/results.toml`, [`ResultsManifest`])
//! names the kept experiment of each task and the paper's table ([`PaperTable`], its numbers
//! and its claims as TOML), so a new kept cell or a corrected paper number changes the page
//! without a change of code.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{ExperimentFile, Group, report};

/// The variants of Table I, in this project's column order (the paper prints BC, MBOP, MOPP,
/// L-MBOP-E, MBOP-E, L-MBOP).
pub const TABLE1_VARIANTS: [&str; 6] = ["bc", "mbop", "mopp", "l-mbop", "mbop-e", "l-mbop-e"];

/// The column of each row's extrinsic policy scored alone in the task (the policy the -E
/// cells planned with, as the experiment picked it); claims may name it in `than`.
pub const EXTRINSIC_ALONE: &str = "extrinsic-alone";

/// What the results page is made of (`experiments/results.toml`). Paths are relative to the
/// manifest's folder.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResultsManifest {
    /// The paper's Table I and claims as data (a [`PaperTable`] file).
    pub paper: PathBuf,
    /// One kept experiment per task of Table I.
    pub table1: Vec<Table1Source>,
    /// The paper's figure claims and the experiments that measure them (a
    /// [`super::figure_claims::PaperFigures`] file); none: the page has no figures section.
    #[serde(default)]
    pub figures: Option<PathBuf>,
}

/// Where one task's rows of Table I come from.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table1Source {
    /// The task as Table I names it; the experiment's datasets are named `TASK-QUALITY`
    /// (`hopper-medium-replay`).
    pub task: String,
    /// The experiment file whose cells these are.
    pub file: PathBuf,
    /// The folder that keeps its finished cells (`cells/<id>/result.json`).
    pub kept: PathBuf,
    /// What the rows ran on, one sentence for the page.
    pub data: String,
}

/// The paper's Table I: normalised scores per (dataset quality, task) and the claims it makes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperTable {
    /// Where the numbers were read (paper, table).
    pub source: String,
    /// The rows, in the page's order.
    pub rows: Vec<PaperRow>,
    /// The claims each row is judged on.
    pub claims: Vec<Claim>,
}

/// One row of the paper's Table I.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperRow {
    /// Dataset quality: random, medium, medium-replay or medium-expert.
    pub quality: String,
    /// Task, as [`Table1Source::task`].
    pub task: String,
    /// The paper's score per variant; a variant the paper leaves blank ("-") is absent.
    pub scores: BTreeMap<String, f64>,
}

/// A claim of the paper: `better` scores above the best of `than`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// Short label, `a`, `b`, ...
    pub id: String,
    /// The claim in words, with where the paper makes it.
    pub text: String,
    /// The variant claimed to be ahead.
    pub better: String,
    /// The variants it is claimed to beat: the best of them, judged only where all are measured.
    pub than: Vec<String>,
}

/// Errors of the results page, each naming its file.
#[derive(Debug, thiserror::Error)]
pub enum ResultsPageError {
    /// A file could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not what it should be (TOML errors name their line).
    #[error("{}: {detail}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What was expected.
        detail: String,
    },
    /// An experiment file or its kept folder could not be read.
    #[error("{}: {detail}", file.display())]
    Experiment {
        /// The experiment file.
        file: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

/// A measured cell of Table I: one (dataset, variant) over its finished seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// Mean over seeds of each seed's mean normalised score.
    pub mean: f64,
    /// Sample std over seeds' means; over episodes when one seed finished.
    pub spread: f64,
    /// Seeds that finished.
    pub seeds: usize,
    /// Mean ESS / N, for planners.
    pub ess: Option<f64>,
    /// A fixed policy (the extrinsic one alone), not trained per seed: no spread over seeds.
    pub fixed: bool,
}

impl From<&Group> for Measured {
    fn from(g: &Group) -> Self {
        Self {
            mean: g.score_mean,
            spread: g.score_spread,
            seeds: g.seeds.len(),
            ess: g.ess_fraction,
            fixed: false,
        }
    }
}

/// How a row answers a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Ahead by more than both spreads over seeds, with 2 or more seeds each (a fixed policy
    /// has no spread over seeds).
    Beyond,
    /// Ahead by the means only.
    MeanOnly,
    /// Behind, or level at the table's one decimal.
    No,
}

impl Verdict {
    /// `a` against `b` (the same rule for our cells and, without spreads, the paper's).
    pub fn of(a: &Measured, b: &Measured) -> Self {
        if round1(a.mean) <= round1(b.mean) {
            Verdict::No
        } else if [a, b].iter().all(|m| m.fixed || m.seeds >= 2)
            && a.mean - b.mean > a.spread.max(b.spread)
        {
            Verdict::Beyond
        } else {
            Verdict::MeanOnly
        }
    }

    fn word(v: Option<Self>) -> &'static str {
        match v {
            Some(Verdict::Beyond) => "yes",
            Some(Verdict::MeanOnly) => "mean",
            Some(Verdict::No) => "no",
            None => "-",
        }
    }
}

fn round1(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// One row of Table I as the page shows it.
#[derive(Debug, Clone)]
pub struct Table1Row {
    /// Dataset quality.
    pub quality: String,
    /// Task.
    pub task: String,
    /// Our cells per variant (absent: no finished cell), and under [`EXTRINSIC_ALONE`] the
    /// picked extrinsic policy's score alone.
    pub measured: BTreeMap<String, Measured>,
    /// The picked extrinsic policy's name.
    pub extrinsic: Option<String>,
    /// The paper's numbers per variant.
    pub paper: BTreeMap<String, f64>,
    /// Per claim (in [`PaperTable::claims`]' order): ours, then the paper's own numbers'.
    pub verdicts: Vec<(Option<Verdict>, Option<Verdict>)>,
}

/// How much of one task's experiment is kept.
#[derive(Debug, Clone)]
pub struct SourceStatus {
    /// The manifest's entry, its paths joined to the manifest's folder.
    pub source: Table1Source,
    /// The task's finished cells in the table.
    pub finished: usize,
    /// The task's cells in the experiment's grid.
    pub cells: usize,
    /// Finished cells left out: made with other settings than the file's now.
    pub stale: usize,
    /// Finished -E cells left out until their dataset's BC cells decide the extrinsic pick.
    pub waiting: usize,
}

/// Table I and what stands behind it.
#[derive(Debug, Clone)]
pub struct Table1 {
    /// The paper's table and claims.
    pub paper: PaperTable,
    /// The rows, in the paper file's order.
    pub rows: Vec<Table1Row>,
    /// Per task, the kept experiment.
    pub sources: Vec<SourceStatus>,
    /// Figures 2-4, each claim judged from its kept experiment (empty when the manifest
    /// names no figures file).
    pub figures: Vec<super::figure_claims::FigureJudgement>,
}

fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ResultsPageError> {
    let text = std::fs::read_to_string(path).map_err(|source| ResultsPageError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| ResultsPageError::Invalid {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

impl PaperTable {
    /// Reads and checks a paper table: every variant a Table I variant, every claim's variants
    /// too, and no (quality, task) twice.
    pub fn read(path: &Path) -> Result<Self, ResultsPageError> {
        let t: PaperTable = read_toml(path)?;
        let bad = |detail: String| ResultsPageError::Invalid {
            path: path.to_path_buf(),
            detail,
        };
        let known = |v: &str| TABLE1_VARIANTS.contains(&v);
        let expected = TABLE1_VARIANTS.join(", ");
        for (i, r) in t.rows.iter().enumerate() {
            if let Some(k) = r.scores.keys().find(|k| !known(k)) {
                return Err(bad(format!(
                    "rows[{i}] ({} {}): scores.{k} is not a Table I variant (expected one of \
                     {expected})",
                    r.quality, r.task
                )));
            }
            if let Some(v) = r.scores.values().find(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "rows[{i}] ({} {}): a score of {v} (expected a finite number)",
                    r.quality, r.task
                )));
            }
            if t.rows[..i]
                .iter()
                .any(|o| o.quality == r.quality && o.task == r.task)
            {
                return Err(bad(format!(
                    "rows[{i}]: {} {} is listed twice",
                    r.quality, r.task
                )));
            }
        }
        for (i, c) in t.claims.iter().enumerate() {
            if let Some(v) = std::iter::once(&c.better)
                .chain(&c.than)
                .find(|v| !known(v) && v.as_str() != EXTRINSIC_ALONE)
            {
                return Err(bad(format!(
                    "claims[{i}] ({}): '{v}' is not a Table I variant (expected one of \
                     {expected}, or {EXTRINSIC_ALONE})",
                    c.id
                )));
            }
            if c.than.is_empty() {
                return Err(bad(format!(
                    "claims[{i}] ({}): `than` is empty (expected the variants it beats)",
                    c.id
                )));
            }
        }
        Ok(t)
    }
}

/// The claim's verdict on one row's scores: `better` against the best of `than`, None where a
/// cell is missing.
fn judge(claim: &Claim, cells: &BTreeMap<String, Measured>) -> Option<Verdict> {
    let better = cells.get(&claim.better)?;
    let than: Option<Vec<&Measured>> = claim.than.iter().map(|v| cells.get(v)).collect();
    let best = than?.into_iter().max_by(|a, b| a.mean.total_cmp(&b.mean))?;
    Some(Verdict::of(better, best))
}

/// One kept experiment of Table I: its groups and extrinsic picks of the task's datasets go
/// into `groups` and `picks`, and its cells' state is returned.
fn read_source(
    root: &Path,
    s: &Table1Source,
    paper: &PaperTable,
    groups: &mut BTreeMap<(String, String), Measured>,
    picks: &mut BTreeMap<String, (String, f64)>,
) -> Result<SourceStatus, ResultsPageError> {
    let file = root.join(&s.file);
    let err = |detail: String| ResultsPageError::Experiment {
        file: file.clone(),
        detail,
    };
    let exp = ExperimentFile::read(&file).map_err(|e| err(e.to_string()))?;
    let kept = root.join(&s.kept);
    if !kept.join("cells").is_dir() {
        return Err(err(format!(
            "its kept folder {} has no cells/ (expected the experiment's finished cells)",
            kept.display()
        )));
    }
    let (rep, results) = report(&exp, &kept, None).map_err(|e| err(e.to_string()))?;
    // One file may hold several tasks (hopper and walker2d): count this task's cells.
    let datasets: Vec<String> = paper
        .rows
        .iter()
        .filter(|r| r.task == s.task)
        .map(|r| format!("{}-{}", r.task, r.quality))
        .collect();
    let ours = |d: &String| datasets.contains(d);
    let cells = exp.cells();
    let dataset_of = |id: &String| {
        cells
            .iter()
            .find(|c| &c.id == id)
            .map(|c| c.dataset.clone())
            .unwrap_or_default()
    };
    for g in rep.groups.iter().filter(|g| g.sweep_value.is_none()) {
        if ours(&g.dataset) {
            groups.insert((g.dataset.clone(), g.variant.clone()), g.into());
        }
    }
    for p in rep.picks.iter().filter(|p| ours(&p.dataset)) {
        picks.insert(p.dataset.clone(), (p.chosen.clone(), p.chosen_score));
    }
    Ok(SourceStatus {
        source: Table1Source {
            file: root.join(&s.file),
            kept: root.join(&s.kept),
            ..s.clone()
        },
        finished: results.iter().filter(|r| ours(&r.cell.dataset)).count(),
        cells: cells.iter().filter(|c| ours(&c.dataset)).count(),
        stale: rep
            .stale
            .iter()
            .filter(|c| ours(&dataset_of(&c.cell)))
            .count(),
        waiting: rep
            .waiting
            .iter()
            .filter(|id| ours(&dataset_of(id)))
            .count(),
    })
}

/// Reads the manifest at `manifest`, its paper table and every kept experiment, and builds
/// Table I. A kept cell made with other settings than its file's now is left out (counted in
/// [`SourceStatus::stale`]); the data the cells read is not needed.
pub fn table1(manifest: &Path) -> Result<Table1, ResultsPageError> {
    let m: ResultsManifest = read_toml(manifest)?;
    let root = manifest.parent().unwrap_or(Path::new("."));
    let paper = PaperTable::read(&root.join(&m.paper))?;
    let mut groups: BTreeMap<(String, String), Measured> = BTreeMap::new();
    // Per dataset, the extrinsic policy its BC cells picked, with its score alone.
    let mut picks: BTreeMap<String, (String, f64)> = BTreeMap::new();
    let mut sources = Vec::new();
    for (i, s) in m.table1.iter().enumerate() {
        if m.table1[..i].iter().any(|o| o.task == s.task) {
            return Err(ResultsPageError::Invalid {
                path: manifest.to_path_buf(),
                detail: format!("table1[{i}]: task '{}' is listed twice", s.task),
            });
        }
        sources.push(read_source(root, s, &paper, &mut groups, &mut picks)?);
    }
    let mut rows = Vec::new();
    for (i, r) in paper.rows.iter().enumerate() {
        if !m.table1.iter().any(|s| s.task == r.task) {
            return Err(ResultsPageError::Invalid {
                path: manifest.to_path_buf(),
                detail: format!(
                    "the paper's rows[{i}] is on task '{}', which no [[table1]] entry names",
                    r.task
                ),
            });
        }
        let dataset = format!("{}-{}", r.task, r.quality);
        let mut measured: BTreeMap<String, Measured> = TABLE1_VARIANTS
            .iter()
            .filter_map(|v| {
                groups
                    .get(&(dataset.clone(), v.to_string()))
                    .map(|g| (v.to_string(), g.clone()))
            })
            .collect();
        let pick = picks.get(&dataset);
        if let Some((_, score)) = pick {
            measured.insert(
                EXTRINSIC_ALONE.to_string(),
                Measured {
                    mean: *score,
                    spread: 0.0,
                    seeds: 1,
                    ess: None,
                    fixed: true,
                },
            );
        }
        // The paper's numbers judged by the same rule, as one seed each (no spreads).
        let paper_cells: BTreeMap<String, Measured> = r
            .scores
            .iter()
            .map(|(v, &mean)| {
                (
                    v.clone(),
                    Measured {
                        mean,
                        spread: 0.0,
                        seeds: 1,
                        ess: None,
                        fixed: false,
                    },
                )
            })
            .collect();
        let verdicts = paper
            .claims
            .iter()
            .map(|c| (judge(c, &measured), judge(c, &paper_cells)))
            .collect();
        rows.push(Table1Row {
            quality: r.quality.clone(),
            task: r.task.clone(),
            measured,
            extrinsic: pick.map(|(name, _)| name.clone()),
            paper: r.scores.clone(),
            verdicts,
        });
    }
    let figures = match &m.figures {
        Some(f) => {
            let claims = super::figure_claims::PaperFigures::read(&root.join(f))?;
            super::figure_claims::judge_figures(root, &claims)?
        }
        None => Vec::new(),
    };
    Ok(Table1 {
        paper,
        rows,
        sources,
        figures,
    })
}

fn display_name(variant: &str) -> String {
    variant.to_uppercase()
}

fn measured_text(c: Option<&Measured>) -> String {
    let Some(c) = c else {
        return "-".into();
    };
    let mut s = format!("{:.1}", c.mean);
    if c.seeds >= 2 {
        let _ = write!(s, " ± {:.1}", c.spread);
        if c.seeds == 2 {
            s.push_str(" (2 seeds)");
        }
    } else {
        s.push_str(" (1 seed)");
    }
    if let Some(e) = c.ess {
        let _ = write!(s, " [{e:.2}]");
    }
    s
}

impl Table1 {
    /// Table I as a markdown table: our cells, the paper's numbers in our column order, and
    /// per claim our verdict.
    pub fn markdown(&self) -> String {
        let names: Vec<String> = TABLE1_VARIANTS.iter().map(|v| display_name(v)).collect();
        let ids: Vec<String> = self
            .paper
            .claims
            .iter()
            .map(|c| format!("({})", c.id))
            .collect();
        let mut md = format!(
            "| dataset | task | {} | extrinsic alone | the paper: {} | claims {} |\n",
            names.join(" | "),
            names.join(" / "),
            ids.join(" ")
        );
        md.push_str(&"|---".repeat(TABLE1_VARIANTS.len() + 5));
        md.push_str("|\n");
        for r in &self.rows {
            let ours: Vec<String> = TABLE1_VARIANTS
                .iter()
                .map(|v| measured_text(r.measured.get(*v)))
                .collect();
            let paper: Vec<String> = TABLE1_VARIANTS
                .iter()
                .map(|v| r.paper.get(*v).map_or("-".into(), |x| format!("{x:.1}")))
                .collect();
            let verdicts: Vec<&str> = r.verdicts.iter().map(|v| Verdict::word(v.0)).collect();
            let alone = match (r.measured.get(EXTRINSIC_ALONE), &r.extrinsic) {
                (Some(m), Some(name)) => format!("{:.1} ({name})", m.mean),
                _ => "-".into(),
            };
            let _ = writeln!(
                md,
                "| {} | {} | {} | {alone} | {} | {} |",
                r.quality,
                r.task,
                ours.join(" | "),
                paper.join(" / "),
                verdicts.join(" ")
            );
        }
        md
    }

    /// Per claim: the rows where it holds beyond the spreads, by the means only, or not, the
    /// rows not yet measured, and on how many rows the paper's own numbers support it.
    pub fn claims_markdown(&self) -> String {
        let mut md = String::from(
            "| claim | yes (beyond both spreads) | mean (by the means only) | no | not measured \
             | the paper's own numbers: ahead on |\n|---|---|---|---|---|---|\n",
        );
        for (k, c) in self.paper.claims.iter().enumerate() {
            let mut by: BTreeMap<&str, Vec<String>> = BTreeMap::new();
            let mut paper_ahead = 0;
            let mut paper_rows = 0;
            for r in &self.rows {
                let (ours, theirs) = r.verdicts[k];
                by.entry(Verdict::word(ours))
                    .or_default()
                    .push(format!("{}-{}", r.task, r.quality));
                if let Some(t) = theirs {
                    paper_rows += 1;
                    paper_ahead += usize::from(t != Verdict::No);
                }
            }
            let cell = |w: &str, names: bool| {
                let list = by.get(w).map(Vec::as_slice).unwrap_or(&[]);
                if names && !list.is_empty() {
                    format!("{}: {}", list.len(), list.join(", "))
                } else {
                    list.len().to_string()
                }
            };
            let _ = writeln!(
                md,
                "| ({}) {} | {} | {} | {} | {} | {paper_ahead} of {paper_rows} rows |",
                c.id,
                c.text,
                cell("yes", true),
                cell("mean", true),
                cell("no", true),
                cell("-", false),
            );
        }
        md
    }

    /// Per task: the experiment file, its kept cells and what the rows ran on.
    pub fn sources_markdown(&self) -> String {
        let mut md = String::from(
            "| task | experiment | kept cells | finished / in the grid | left out | ran on |\n\
             |---|---|---|---|---|---|\n",
        );
        for s in &self.sources {
            let mut left = Vec::new();
            if s.stale > 0 {
                left.push(format!("{} made with other settings", s.stale));
            }
            if s.waiting > 0 {
                left.push(format!("{} waiting for their BC cells", s.waiting));
            }
            let _ = writeln!(
                md,
                "| {} | `{}` | `{}` | {} / {} | {} | {} |",
                s.source.task,
                s.source.file.display(),
                s.source.kept.display(),
                s.finished,
                s.cells,
                if left.is_empty() {
                    "none".to_string()
                } else {
                    left.join(", ")
                },
                s.source.data
            );
        }
        md
    }
}

/// The markers around the README's block of claim counts, which `lmbope results` rewrites.
pub const README_BLOCK: (&str, &str) = ("<!-- results:claims -->", "<!-- results:end -->");

/// The README's markers around the figures' table.
pub const README_FIGURES_BLOCK: (&str, &str) =
    ("<!-- results:figures -->", "<!-- results:figures-end -->");

impl Table1 {
    /// Per claim, on how many rows it holds beyond the spreads, by the means only, or not, and
    /// the rows not measured: the README's short form of [`Table1::claims_markdown`].
    pub fn claims_counts_markdown(&self) -> String {
        let mut md = String::from(
            "| claim | rows where it holds beyond both spreads | by the means only | no | not \
             measured |\n|---|---|---|---|---|\n",
        );
        for (k, c) in self.paper.claims.iter().enumerate() {
            let count =
                |v: Option<Verdict>| self.rows.iter().filter(|r| r.verdicts[k].0 == v).count();
            let _ = writeln!(
                md,
                "| ({}) {} | {} | {} | {} | {} |",
                c.id,
                c.text,
                count(Some(Verdict::Beyond)),
                count(Some(Verdict::MeanOnly)),
                count(Some(Verdict::No)),
                count(None)
            );
        }
        md
    }
}

/// `text` with what stands between the markers [`README_BLOCK`] replaced by `block`; None
/// where the markers are missing or out of order.
pub fn with_readme_block(text: &str, block: &str) -> Option<String> {
    with_block(text, README_BLOCK, block)
}

/// `text` with what stands between `markers` replaced by `block`; None where the markers are
/// missing or out of order.
pub fn with_block(text: &str, markers: (&str, &str), block: &str) -> Option<String> {
    let (start, end) = markers;
    let a = text.find(start)? + start.len();
    let b = a + text[a..].find(end)?;
    Some(format!("{}\n{}{}", &text[..a], block, &text[b..]))
}

/// The whole results page of `t`, read through the manifest at `manifest`
/// (`experiments/results.toml`), as `lmbope results` writes it.
pub fn results_page(t: &Table1, manifest: &Path) -> String {
    let mut md = String::from("# Results\n\n");
    let _ = writeln!(
        md,
        "Written by `lmbope results` from the kept experiments that `{}` names and the paper's \
         numbers ({}); a test fails when this page and the command's output differ, so it is \
         never edited by hand.\n",
        manifest.display(),
        t.paper.source
    );
    md.push_str("## Table I\n\n");
    md.push_str(
        "Normalised score (0: the random policy, 100: the task's expert reference): the mean over \
         training seeds of each seed's mean over its evaluation episodes, ± the sample standard \
         deviation of the seeds' means (n - 1; \"(1 seed)\": the deviation over that seed's \
         episodes). `[0.12]`: the planner's mean MPPI effective sample size over N (1: uniform \
         weights, the planner only averages its proposals). `-`: no finished cell. `extrinsic \
         alone`: the extrinsic policy the -E cells planned with (picked per dataset by the \
         paper's rule, the SAC actor closest to the BC cells' mean score), scored alone in the \
         task (the experiment file's `score`, or the runner's measurement over the file's \
         episodes); one fixed policy, so without a spread over seeds. The paper's numbers are \
         in our column order. Claims: `yes` ahead by more than both spreads (2 or \
         more seeds each), `mean` ahead by the means only, `no` behind or level at one decimal, \
         `-` a cell missing.\n\n",
    );
    md.push_str(&t.markdown());
    md.push_str("\n## The paper's claims, row by row\n\n");
    md.push_str(
        "The last column judges the paper's own numbers by the same rule (without spreads, \
         which the paper does not give).\n\n",
    );
    md.push_str(&t.claims_markdown());
    md.push_str("\n## What the rows stand on\n\n");
    md.push_str(&t.sources_markdown());
    if !t.figures.is_empty() {
        md.push_str("\n## Figures 2-4: the paper's claims\n\n");
        md.push_str(
            "Each figure's claim as `experiments/paper/figures.toml` writes it down, checked on \
             the figure's kept cells (a stale cell is left out): `holds` every check does (a \
             comparison beyond both spreads), `partly` some do or a comparison holds by the \
             means only, `does not` none does, `not measured` a check's cells are not all kept \
             yet.\n\n",
        );
        md.push_str(&super::figure_claims::figures_markdown(&t.figures));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(mean: f64, spread: f64, seeds: usize) -> Measured {
        Measured {
            mean,
            spread,
            seeds,
            ess: None,
            fixed: false,
        }
    }

    #[test]
    fn a_fixed_policy_needs_no_seeds_to_be_beaten_beyond_the_spread() {
        let alone = Measured {
            fixed: true,
            ..cell(15.0, 0.0, 1)
        };
        assert_eq!(Verdict::of(&cell(20.0, 2.0, 3), &alone), Verdict::Beyond);
        assert_eq!(Verdict::of(&cell(16.0, 2.0, 3), &alone), Verdict::MeanOnly);
        assert_eq!(Verdict::of(&cell(20.0, 2.0, 1), &alone), Verdict::MeanOnly);
    }

    #[test]
    fn a_claim_holds_beyond_the_spreads_only_with_two_seeds_each() {
        assert_eq!(
            Verdict::of(&cell(10.0, 1.0, 3), &cell(8.0, 0.5, 3)),
            Verdict::Beyond
        );
        assert_eq!(
            Verdict::of(&cell(10.0, 3.0, 3), &cell(8.0, 0.5, 3)),
            Verdict::MeanOnly
        );
        assert_eq!(
            Verdict::of(&cell(10.0, 0.1, 1), &cell(8.0, 0.1, 3)),
            Verdict::MeanOnly
        );
        // Level at the table's one decimal reads as level.
        assert_eq!(
            Verdict::of(&cell(10.04, 0.0, 3), &cell(10.01, 0.0, 3)),
            Verdict::No
        );
    }

    #[test]
    fn a_claim_against_several_is_judged_against_their_best_and_only_when_all_are_measured() {
        let claim = Claim {
            id: "a".into(),
            text: String::new(),
            better: "l-mbop-e".into(),
            than: vec!["bc".into(), "mbop".into()],
        };
        let mut cells: BTreeMap<String, Measured> = BTreeMap::new();
        cells.insert("l-mbop-e".into(), cell(20.0, 1.0, 3));
        cells.insert("bc".into(), cell(5.0, 1.0, 3));
        assert_eq!(judge(&claim, &cells), None);
        cells.insert("mbop".into(), cell(19.5, 1.0, 3));
        assert_eq!(judge(&claim, &cells), Some(Verdict::MeanOnly));
    }

    #[test]
    fn a_paper_table_with_an_unknown_variant_is_refused_by_file_row_and_key() {
        let dir = std::env::temp_dir().join(format!("lmbope-paper-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("paper.toml");
        std::fs::write(
            &path,
            "source = \"x\"\nclaims = []\n[[rows]]\nquality = \"random\"\ntask = \"hopper\"\n\
             scores = { bc = 0.8, mpob = 10.8 }\n",
        )
        .expect("write");
        let e = PaperTable::read(&path).expect_err("refused").to_string();
        assert!(
            e.contains("paper.toml") && e.contains("rows[0]") && e.contains("scores.mpob"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
