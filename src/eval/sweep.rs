//! Planning-time sweeps: trained runs evaluated again at other planner settings (kappa, beta,
//! K_Q, ...), which act at planning time only and so need no retraining. Each (run, setting)
//! is evaluated into `RUN/sweep/<setting>/eval.json`; a finished one is kept, so a killed sweep
//! resumes. The table over them (score, ESS / N and p_t of every run at every setting, and
//! their mean and sample spread over the runs) can be kept as compact JSON that outlives
//! `runs/`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::EvalError;
use super::trained::{
    EvalConfig, EvalObserver, EvalSummary, evaluate_into, mean_sample_std, stored_summary,
};
use crate::algo::ArmConfig;
use crate::algo::agent::LoadedRun;
use crate::algo::checkpoint::{RunError, RunManifest};
use crate::planner::{PlannerConfig, ReturnScale};

/// Planner and arm settings laid over a trained run's own; a key left out keeps the run's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanningOverrides {
    /// Rollouts per step, N (`planner.rollouts`).
    pub rollouts: Option<usize>,
    /// Horizon, H (`planner.horizon`).
    pub horizon: Option<usize>,
    /// MPPI inverse temperature (`planner.kappa`).
    pub kappa: Option<f64>,
    /// The scale kappa applies to (`planner.return_scale`: `spread` or `raw`).
    pub return_scale: Option<ReturnScale>,
    /// Mixing with the previous plan (`planner.beta`).
    pub beta: Option<f64>,
    /// Mixing with the previous plan for the extrinsic arms (`planner.extrinsic_beta`).
    pub extrinsic_beta: Option<f64>,
    /// Probe rollouts per arm and step (`planner.bandit_min_rollouts`).
    pub bandit_min_rollouts: Option<usize>,
    /// BC proposal candidates, K_Q (`arms.k_q`).
    pub k_q: Option<usize>,
    /// BC proposal std scale, sigma_M (`arms.sigma_m`).
    pub sigma_m: Option<f64>,
}

impl PlanningOverrides {
    /// The run's settings with these laid over them.
    pub fn apply(&self, planner: &PlannerConfig, arms: &ArmConfig) -> (PlannerConfig, ArmConfig) {
        let (mut p, mut a) = (planner.clone(), arms.clone());
        if let Some(n) = self.rollouts {
            p.rollouts = n;
        }
        if let Some(h) = self.horizon {
            p.horizon = h;
        }
        if let Some(k) = self.kappa {
            p.kappa = k;
        }
        if let Some(s) = self.return_scale {
            p.return_scale = s;
        }
        if let Some(b) = self.beta {
            p.beta = b;
        }
        if let Some(b) = self.extrinsic_beta {
            p.extrinsic_beta = Some(b);
        }
        if let Some(m) = self.bandit_min_rollouts {
            p.bandit_min_rollouts = m;
        }
        if let Some(k) = self.k_q {
            a.k_q = k;
        }
        if let Some(s) = self.sigma_m {
            a.sigma_m = s;
        }
        (p, a)
    }
}

/// One setting of a sweep: its name (the folder under `RUN/sweep/`) and what it changes.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSetting {
    /// Folder name and table row: `default` for no change, else each key (underscores
    /// dropped) and its value as written, joined by `_` (`kappa=1,k_q=10` -> `kappa_1_kq_10`).
    pub name: String,
    /// The changes.
    pub overrides: PlanningOverrides,
}

/// Errors of sweeps.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A setting's text could not be read.
    #[error("setting '{text}': {detail}")]
    Setting {
        /// The text as given.
        text: String,
        /// What is wrong.
        detail: String,
    },
    /// A run could not be read.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A run has no planner to sweep.
    #[error("{run}: a {algo} run plans nothing; a sweep changes planner settings")]
    NotPlanner {
        /// The run directory.
        run: String,
        /// Its algorithm.
        algo: String,
    },
    /// A setting puts a run's planner outside its valid ranges.
    #[error("{run}, setting '{setting}': {detail}")]
    OutOfRange {
        /// The run directory.
        run: String,
        /// The setting's name.
        setting: String,
        /// The settings outside their ranges.
        detail: String,
    },
    /// An evaluation failed.
    #[error("{run}, setting '{setting}': {source}")]
    Eval {
        /// The run directory.
        run: String,
        /// The setting's name.
        setting: String,
        /// What failed.
        source: Box<EvalError>,
    },
    /// The kept table could not be read or written, or does not fit this sweep.
    #[error("{file}: {detail}")]
    Keep {
        /// The kept JSON file.
        file: String,
        /// What failed or what was expected.
        detail: String,
    },
}

impl SweepSetting {
    /// The setting of no change.
    pub fn default_setting() -> Self {
        Self {
            name: "default".into(),
            overrides: PlanningOverrides::default(),
        }
    }

    /// Reads `key=value[,key=value...]` (keys of [`PlanningOverrides`]); `default` is no
    /// change. Values are TOML values, and a bare word is read as a string (`return_scale=raw`).
    pub fn parse(text: &str) -> Result<Self, SweepError> {
        let bad = |detail: String| SweepError::Setting {
            text: text.to_string(),
            detail,
        };
        if text.trim() == "default" {
            return Ok(Self::default_setting());
        }
        let mut table = toml::Table::new();
        let mut name = Vec::new();
        for part in text.split(',') {
            let (key, value) = part
                .split_once('=')
                .ok_or_else(|| bad(format!("'{part}' is not key=value")))?;
            let (key, value) = (key.trim(), value.trim());
            if key.is_empty() || value.is_empty() {
                return Err(bad(format!("'{part}' is not key=value")));
            }
            let parsed: toml::Value = format!("v = {value}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_string()));
            if table.insert(key.to_string(), parsed).is_some() {
                return Err(bad(format!("'{key}' is given twice")));
            }
            name.push(format!("{}_{value}", key.replace('_', "")));
        }
        let overrides: PlanningOverrides = table
            .try_into()
            .map_err(|e: toml::de::Error| bad(e.message().to_string()))?;
        Ok(Self {
            name: crate::experiment::path_safe(&name.join("_")),
            overrides,
        })
    }
}

/// The settings of the sensitivity table over a planner's presets, cheapest first (N = 1000
/// costs ten steps); the -E planners also with the paper's mix for their extrinsic arm
/// (`extrinsic_beta=0.5`).
pub fn sensitivity_settings(extrinsic: bool) -> Vec<SweepSetting> {
    let mut texts = vec![
        "kappa=1",
        "kappa=10",
        "return_scale=raw,kappa=0.1",
        "beta=0",
        "beta=0.9",
        "sigma_m=0.5",
        "sigma_m=2",
        "k_q=10",
        "horizon=5",
        "horizon=20",
    ];
    if extrinsic {
        texts.push("extrinsic_beta=0.5");
    }
    texts.push("rollouts=1000");
    texts
        .into_iter()
        .map(|t| SweepSetting::parse(t).expect("the sensitivity settings parse"))
        .collect()
}

/// How every evaluation of a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepEval {
    /// Episodes per (run, setting).
    pub episodes: usize,
    /// Episodes at once.
    pub threads: usize,
    /// Seed of the first episode (the same episodes for every setting).
    pub seed: u64,
    /// Steps per episode at most (None: the task's limit).
    pub max_steps: Option<usize>,
    /// Limit in MiB on the planner's buffers.
    pub memory_limit_mb: u64,
}

/// One run at one setting, as the table keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// Mean normalised score over the episodes.
    pub score: f64,
    /// Mean ESS over N.
    pub ess_fraction: Option<f64>,
    /// Mean p_t (the fraction of rollouts that followed the BC arm).
    pub p_t: Option<f64>,
    /// Episodes.
    pub episodes: usize,
}

impl SweepRow {
    fn of(s: &EvalSummary) -> Self {
        Self {
            score: s.mean_normalized_score,
            ess_fraction: s.planning.as_ref().map(|p| p.mean_ess_fraction),
            p_t: s.planning.as_ref().map(|p| p.mean_p_t),
            episodes: s.episodes.len(),
        }
    }
}

/// The table of a sweep: every run's row at every setting (settings by name, rows by run).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SweepTable {
    /// The run directories, in order.
    pub runs: Vec<String>,
    /// Setting name -> run -> row.
    pub settings: BTreeMap<String, BTreeMap<String, SweepRow>>,
}

/// One setting's figures over the runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SettingSummary {
    /// The setting.
    pub setting: String,
    /// Each run's score, in the runs' order (None: not evaluated).
    pub scores: Vec<Option<f64>>,
    /// Mean score over the runs that have one.
    pub mean: f64,
    /// Sample standard deviation of the runs' scores.
    pub spread: f64,
    /// Mean ESS / N over the runs.
    pub ess_fraction: Option<f64>,
    /// Mean p_t over the runs.
    pub p_t: Option<f64>,
}

fn mean_of(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

impl SweepTable {
    /// The summary of each named setting, in the order given (settings the table lacks are
    /// left out).
    pub fn summaries(&self, order: &[String]) -> Vec<SettingSummary> {
        order
            .iter()
            .filter_map(|name| {
                let rows = self.settings.get(name)?;
                let scores: Vec<Option<f64>> = self
                    .runs
                    .iter()
                    .map(|r| rows.get(r).map(|x| x.score))
                    .collect();
                let have: Vec<f64> = scores.iter().flatten().copied().collect();
                let (mean, spread) = mean_sample_std(&have);
                Some(SettingSummary {
                    setting: name.clone(),
                    scores,
                    mean,
                    spread,
                    ess_fraction: mean_of(rows.values().map(|x| x.ess_fraction)),
                    p_t: mean_of(rows.values().map(|x| x.p_t)),
                })
            })
            .collect()
    }

    /// Reads a kept table.
    pub fn read(file: &Path) -> Result<Self, SweepError> {
        let keep = |detail: String| SweepError::Keep {
            file: file.display().to_string(),
            detail,
        };
        let text = std::fs::read_to_string(file).map_err(|e| keep(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| {
            keep(format!(
                "not a sweep table ({{\"runs\": [...], \"settings\": {{...}}}}): {e}"
            ))
        })
    }

    /// Whether a table of `runs` may be kept in `file`: a file there must be of the same
    /// runs, in the same order (checked before a sweep starts, so that no evaluation is lost
    /// to a refused keep). Returns the kept table, if any.
    pub fn check_keep(file: &Path, runs: &[String]) -> Result<Option<Self>, SweepError> {
        if !file.exists() {
            return Ok(None);
        }
        let old = Self::read(file)?;
        if old.runs != runs {
            return Err(SweepError::Keep {
                file: file.display().to_string(),
                detail: format!(
                    "field 'runs' holds {:?}, this sweep's runs are {runs:?}; keep it in \
                     another file",
                    old.runs
                ),
            });
        }
        Ok(Some(old))
    }

    /// Adds this table's settings to the table kept in `file` (replacing the settings both
    /// have) and writes it back whole through a temporary name; a file of other runs is
    /// refused. Returns the merged table.
    pub fn keep_into(&self, file: &Path) -> Result<Self, SweepError> {
        let mut kept = if let Some(old) = Self::check_keep(file, &self.runs)? {
            old
        } else {
            Self {
                runs: self.runs.clone(),
                settings: BTreeMap::new(),
            }
        };
        for (k, v) in &self.settings {
            kept.settings.insert(k.clone(), v.clone());
        }
        let keep_error = |at: &Path, e: &dyn std::fmt::Display| SweepError::Keep {
            file: at.display().to_string(),
            detail: e.to_string(),
        };
        let json = serde_json::to_string(&kept).map_err(|e| keep_error(file, &e))?;
        if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| keep_error(dir, &e))?;
        }
        crate::atomic_file::write(file, format!("{json}\n").as_bytes())
            .map_err(|e| keep_error(file, &e))?;
        Ok(kept)
    }
}

/// What a sweep is doing.
#[derive(Debug)]
pub enum SweepEvent<'a> {
    /// A (run, setting) evaluation starts.
    Evaluating {
        /// The run directory.
        run: &'a Path,
        /// The setting.
        setting: &'a str,
        /// Why: no evaluation yet, or the stored one was made with other settings.
        stale: bool,
    },
    /// A (run, setting) has its row (evaluated now or kept from before).
    Row {
        /// The run directory.
        run: &'a Path,
        /// The setting.
        setting: &'a str,
        /// Its figures.
        row: &'a SweepRow,
        /// Whether it was read from a finished evaluation.
        kept: bool,
    },
}

/// The run directory a path names: itself, or an experiment cell's `run/` inside it.
pub fn run_dir(path: &Path) -> PathBuf {
    if !RunManifest::path(path).exists() && RunManifest::path(&path.join("run")).exists() {
        path.join("run")
    } else {
        path.to_path_buf()
    }
}

/// Where a (run, setting) evaluation goes.
pub fn setting_dir(run: &Path, setting: &SweepSetting) -> PathBuf {
    run.join("sweep").join(&setting.name)
}

/// Evaluates every run at every setting, setting-major (each setting gets all its runs before
/// the next starts, so that a partial sweep has whole rows), keeping finished evaluations.
/// Every run and setting is read and checked before the first evaluation.
pub fn run_sweep(
    runs: &[PathBuf],
    settings: &[SweepSetting],
    eval: &SweepEval,
    observer: &dyn EvalObserver,
    on_event: &mut dyn FnMut(SweepEvent<'_>),
) -> Result<SweepTable, SweepError> {
    let runs: Vec<PathBuf> = runs.iter().map(|r| run_dir(r)).collect();
    let mut resolved = Vec::new();
    for run in &runs {
        let m = RunManifest::read(run)?;
        if m.algo == crate::algo::Algo::Bc {
            return Err(SweepError::NotPlanner {
                run: run.display().to_string(),
                algo: m.algo.to_string(),
            });
        }
        let mut per_setting = Vec::new();
        for s in settings {
            let (p, a) = s.overrides.apply(&m.config.planner, &m.config.arms);
            let mut c = crate::validation::Checker::new();
            c.section("planner", &p);
            c.section("arms", &a);
            c.finish().map_err(|e| SweepError::OutOfRange {
                run: run.display().to_string(),
                setting: s.name.clone(),
                detail: e.to_string(),
            })?;
            per_setting.push((p, a));
        }
        resolved.push(per_setting);
    }
    let mut table = SweepTable {
        runs: runs.iter().map(|r| r.display().to_string()).collect(),
        settings: BTreeMap::new(),
    };
    for (si, setting) in settings.iter().enumerate() {
        for (ri, run) in runs.iter().enumerate() {
            let (planner, arms) = &resolved[ri][si];
            let out = setting_dir(run, setting);
            let stored = stored_summary(&out);
            let fail = |source: EvalError| SweepError::Eval {
                run: run.display().to_string(),
                setting: setting.name.clone(),
                source: Box::new(source),
            };
            let (row, kept) = match stored.filter(|s| {
                s.settings.made_the_episodes_of(
                    eval.episodes,
                    eval.seed,
                    eval.max_steps,
                    Some(planner),
                    Some(arms),
                )
            }) {
                Some(s) => (SweepRow::of(&s), true),
                None => {
                    on_event(SweepEvent::Evaluating {
                        run,
                        setting: &setting.name,
                        stale: out.join("eval.json").exists(),
                    });
                    let loaded = LoadedRun::load_with_arms(run, Some(arms))?;
                    let cfg = EvalConfig {
                        episodes: eval.episodes,
                        threads: eval.threads,
                        seed: eval.seed,
                        max_steps: eval.max_steps,
                        planner: Some(planner.clone()),
                        memory_limit_mb: eval.memory_limit_mb,
                        ..EvalConfig::default()
                    };
                    let s = evaluate_into(&loaded, &cfg, &out, observer).map_err(fail)?;
                    (SweepRow::of(&s), false)
                }
            };
            on_event(SweepEvent::Row {
                run,
                setting: &setting.name,
                row: &row,
                kept,
            });
            table
                .settings
                .entry(setting.name.clone())
                .or_default()
                .insert(run.display().to_string(), row);
        }
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_parse_into_typed_overrides_and_folder_names() {
        let s = SweepSetting::parse("return_scale=raw,kappa=0.1").expect("ok");
        assert_eq!(s.name, "returnscale_raw_kappa_0.1");
        assert_eq!(s.overrides.return_scale, Some(ReturnScale::Raw));
        assert_eq!(s.overrides.kappa, Some(0.1));
        let s = SweepSetting::parse("k_q=10").expect("ok");
        assert_eq!((s.name.as_str(), s.overrides.k_q), ("kq_10", Some(10)));
        // An integer where a real is expected is a real.
        assert_eq!(
            SweepSetting::parse("kappa=1").expect("ok").overrides.kappa,
            Some(1.0)
        );
        assert_eq!(SweepSetting::parse("default").expect("ok").name, "default");
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (text, says) in [
            ("kapa=1", "unknown field `kapa`"),
            ("kappa", "is not key=value"),
            ("k_q=1.5", "k_q"),
            ("return_scale=log", "log"),
            ("beta=0,beta=1", "given twice"),
        ] {
            let e = SweepSetting::parse(text).expect_err("refused").to_string();
            assert!(e.contains(text) && e.contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn overrides_change_only_their_keys() {
        let (p0, a0) = (PlannerConfig::default(), ArmConfig::default());
        let s = SweepSetting::parse("horizon=20,sigma_m=2,extrinsic_beta=0.5").expect("ok");
        let (p, a) = s.overrides.apply(&p0, &a0);
        assert_eq!(
            (p.horizon, p.extrinsic_beta, a.sigma_m),
            (20, Some(0.5), 2.0)
        );
        assert_eq!(
            (p.kappa, p.rollouts, a.k_q),
            (p0.kappa, p0.rollouts, a0.k_q)
        );
        assert_eq!(
            SweepSetting::default_setting().overrides.apply(&p0, &a0),
            (p0, a0)
        );
    }

    #[test]
    fn sensitivity_settings_add_the_extrinsic_mix_for_e_planners() {
        let plain: Vec<String> = sensitivity_settings(false)
            .into_iter()
            .map(|s| s.name)
            .collect();
        let e: Vec<String> = sensitivity_settings(true)
            .into_iter()
            .map(|s| s.name)
            .collect();
        assert_eq!(e.len(), plain.len() + 1);
        assert!(e.contains(&"extrinsicbeta_0.5".to_string()));
        assert_eq!(plain.last().map(String::as_str), Some("rollouts_1000"));
        // The kept tables' names are these.
        assert!(plain.contains(&"beta_0.9".to_string()) && plain.contains(&"kq_10".to_string()));
    }

    fn row(score: f64) -> SweepRow {
        SweepRow {
            score,
            ess_fraction: Some(0.5),
            p_t: Some(0.25),
            episodes: 2,
        }
    }

    #[test]
    fn summaries_give_the_sample_spread_over_runs() {
        let mut t = SweepTable {
            runs: vec!["a".into(), "b".into(), "c".into()],
            ..Default::default()
        };
        let rows = t.settings.entry("kappa_1".into()).or_default();
        for (r, s) in [("a", 1.0), ("b", 2.0), ("c", 3.0)] {
            rows.insert(r.into(), row(s));
        }
        t.settings
            .entry("beta_0".into())
            .or_default()
            .insert("b".into(), row(5.0));
        let s = t.summaries(&["kappa_1".into(), "beta_0".into(), "absent".into()]);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].mean, s[0].spread), (2.0, 1.0));
        assert_eq!(s[1].scores, vec![None, Some(5.0), None]);
        assert_eq!((s[1].mean, s[1].spread, s[1].p_t), (5.0, 0.0, Some(0.25)));
    }

    #[test]
    fn keeping_merges_settings_and_refuses_other_runs() {
        let dir = tempfile::tempdir().expect("ok");
        let file = dir.path().join("kept/t.json");
        let mut a = SweepTable {
            runs: vec!["r0".into()],
            ..Default::default()
        };
        a.settings
            .entry("kappa_1".into())
            .or_default()
            .insert("r0".into(), row(1.0));
        a.keep_into(&file).expect("ok");
        let mut b = a.clone();
        b.settings.clear();
        b.settings
            .entry("beta_0".into())
            .or_default()
            .insert("r0".into(), row(2.0));
        let merged = b.keep_into(&file).expect("ok");
        assert_eq!(merged.settings.len(), 2);
        assert_eq!(SweepTable::read(&file).expect("ok"), merged);
        let other = SweepTable {
            runs: vec!["r1".into()],
            ..Default::default()
        };
        let e = other.keep_into(&file).expect_err("refused").to_string();
        assert!(e.contains("t.json") && e.contains("'runs'"), "{e}");
        std::fs::write(&file, "{\"rows\": 1}").expect("ok");
        let e = SweepTable::read(&file).expect_err("refused").to_string();
        assert!(e.contains("not a sweep table"), "{e}");
    }
}
