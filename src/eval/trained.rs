//! Evaluation of a trained run: MPC episodes (or BC episodes) in the run's task, several in
//! parallel, each with its own task copy, planner state and seed, and a JSON summary.

use std::path::PathBuf;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{EpisodeOptions, EpisodeResult, EvalError, StepInfo, run_episode_observed};
use crate::algo::agent::{BcPolicy, LoadedRun, PlanningPolicy};
use crate::planner::PlannerConfig;
use crate::planner::StepReport;
use crate::task::{ReferenceScores, RewardOverride, TaskError};
use crate::validation::{Checker, InvalidSettings, Validate};

/// How a run is evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Episodes. Valid: 1 to [`MAX_EPISODES`]. Default 10.
    pub episodes: usize,
    /// Episodes run at once (threads). Valid: 1 to [`MAX_EPISODES`]. Default 2.
    pub threads: usize,
    /// Seed of episode `i` is `seed + i` (wrapping past `u64::MAX`). Default 1000 (apart from
    /// training seeds).
    pub seed: u64,
    /// Score with this reward (the episodes run in its task) and, when `reward_in_rollouts`,
    /// plan with it too (zero-shot, New-Reward). Default none.
    pub reward: Option<RewardOverride>,
    /// Whether the rollouts use `reward` (false: plan with the model's reward, score with
    /// `reward`). Default true.
    pub reward_in_rollouts: bool,
    /// At most this many steps per episode (the task's limit applies too). Valid: >= 1.
    /// Default none.
    pub max_steps: Option<usize>,
    /// Planner settings instead of the run's (N, H, kappa, ...). Default none.
    pub planner: Option<PlannerConfig>,
    /// Write an MCAP log per episode here. Default none.
    pub log_dir: Option<PathBuf>,
    /// Limit in MiB on the planner's buffers of the episodes that run at once (see
    /// [`PlannerConfig::buffer_bytes`]). Valid: >= 1. Default
    /// [`crate::planner::DEFAULT_MEMORY_LIMIT_MB`] (4096).
    pub memory_limit_mb: u64,
}

/// The most episodes one evaluation runs.
pub const MAX_EPISODES: usize = 1_000_000;

/// The ranges of the evaluation's counts, shared by [`EvalConfig`] and an experiment's
/// `[eval]`: episodes, threads and max steps >= 1, a memory limit >= 1 MiB.
pub fn check_eval_counts(
    c: &mut Checker,
    episodes: usize,
    threads: usize,
    max_steps: Option<usize>,
    memory_limit_mb: u64,
) {
    c.count("episodes", episodes, 1);
    c.count_at_most(
        "episodes",
        episodes,
        MAX_EPISODES,
        "every episode's result is held in memory",
    );
    c.count("threads", threads, 1);
    c.count_at_most(
        "threads",
        threads,
        MAX_EPISODES,
        "one thread an episode at most",
    );
    if let Some(m) = max_steps {
        c.count("max_steps", m, 1);
    }
    c.count("memory_limit_mb", memory_limit_mb as usize, 1);
}

impl Validate for EvalConfig {
    fn check(&self, c: &mut Checker) {
        check_eval_counts(
            c,
            self.episodes,
            self.threads,
            self.max_steps,
            self.memory_limit_mb,
        );
        if let Some(p) = &self.planner {
            c.section("planner", p);
        }
    }
}

/// Every setting that shaped an evaluation, as `eval.json` records it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    /// Episodes.
    pub episodes: usize,
    /// Episodes run at once.
    pub threads: usize,
    /// Seed of the first episode.
    pub seed: u64,
    /// Steps per episode at most (the task's limit where none was given).
    pub max_steps: usize,
    /// Reward scored with (None: the task's).
    pub reward: Option<RewardOverride>,
    /// Whether the rollouts used `reward`.
    pub reward_in_rollouts: bool,
    /// The planner's settings (None for `bc`).
    pub planner: Option<PlannerConfig>,
    /// The arms' settings (None for `bc`).
    pub arms: Option<crate::algo::ArmConfig>,
    /// The memory limit the planner was checked against, MiB.
    pub memory_limit_mb: u64,
}

impl EvalSettings {
    /// Whether an evaluation with these settings made the episodes of `episodes` episodes
    /// from `seed` (at most `max_steps` steps; None: the task's limit) with this planner and
    /// these arms (None: a run that does not plan), on the task's own reward: what a resumed
    /// sweep or swap keeps instead of evaluating again. The thread count and the memory limit
    /// do not change an episode, so they are not compared.
    pub fn made_the_episodes_of(
        &self,
        episodes: usize,
        seed: u64,
        max_steps: Option<usize>,
        planner: Option<&PlannerConfig>,
        arms: Option<&crate::algo::ArmConfig>,
    ) -> bool {
        self.episodes == episodes
            && self.seed == seed
            && max_steps.is_none_or(|m| m == self.max_steps)
            && self.reward.is_none()
            && self.planner.as_ref() == planner
            && self.arms.as_ref() == arms
    }
}

/// The evaluation summary kept in `dir/eval.json`; None when there is none or it does not read
/// (then the caller evaluates again and replaces it).
pub fn stored_summary(dir: &std::path::Path) -> Option<EvalSummary> {
    let text = std::fs::read_to_string(dir.join("eval.json")).ok()?;
    serde_json::from_str(&text).ok()
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            episodes: 10,
            threads: 2,
            seed: 1000,
            reward: None,
            reward_in_rollouts: true,
            max_steps: None,
            planner: None,
            log_dir: None,
            memory_limit_mb: crate::planner::DEFAULT_MEMORY_LIMIT_MB,
        }
    }
}

/// What an evaluation measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// The run directory.
    pub run: String,
    /// Its algorithm.
    pub algo: String,
    /// The task the episodes ran in.
    pub task: String,
    /// Each episode.
    pub episodes: Vec<EpisodeResult>,
    /// Mean return.
    pub mean_return: f64,
    /// Standard deviation of the returns (population).
    pub std_return: f64,
    /// Mean normalised score.
    pub mean_normalized_score: f64,
    /// Standard deviation of the normalised scores.
    pub std_normalized_score: f64,
    /// Where the scores' reference returns come from.
    pub score_reference: String,
    /// Those returns, (min, max): the returns that score 0 and 100 (absent in summaries
    /// written before they were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score_range: Option<(f64, f64)>,
    /// The scores by the reference the ones above did not use, where the training dataset
    /// carries reference returns of its own that differ from the task's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub other_normalization: Option<OtherNormalization>,
    /// Wall time of the evaluation.
    pub wall_secs: f64,
    /// Milliseconds of action choice (planning) per step, over all episodes.
    pub planning_ms_per_step: f64,
    /// What the planner did, over all steps of all episodes (None for `bc`).
    pub planning: Option<PlanningStats>,
    /// Every setting of the evaluation (empty in summaries written before it existed).
    #[serde(default)]
    pub settings: EvalSettings,
}

/// An evaluation's scores by a second reference (see [`EvalSummary::other_normalization`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OtherNormalization {
    /// Where its reference returns come from.
    pub source: String,
    /// Those returns, (min, max) (absent in summaries written before they were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<(f64, f64)>,
    /// Mean normalised score.
    pub mean_normalized_score: f64,
    /// Standard deviation of the normalised scores.
    pub std_normalized_score: f64,
}

/// Means over every planning step of an evaluation: whether MPPI weighted the rollouts or
/// only averaged them, and which arm the bandit followed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanningStats {
    /// The planner's settings the episodes ran with.
    pub settings: PlannerConfig,
    /// Mean effective sample size of the MPPI weights.
    pub mean_effective_sample_size: f64,
    /// The same over N (1: uniform weights, the planner only averages proposals).
    pub mean_ess_fraction: f64,
    /// Mean p_t, the fraction of rollouts that followed the BC arm.
    pub mean_p_t: f64,
}

/// The task name a run is evaluated in: its own, or the task of a reward override.
pub fn eval_task(run_task: &str, reward: Option<RewardOverride>) -> Result<String, TaskError> {
    match reward {
        None => Ok(run_task.to_string()),
        Some(RewardOverride::HopperJump) if run_task == "hopper" => Ok("hopper-jump".into()),
        Some(r) => Err(TaskError::Model(format!(
            "reward {r:?} is defined for hopper runs; this run is of '{run_task}'"
        ))),
    }
}

/// Mean and sample standard deviation (n - 1 in the denominator, so that three seeds do not
/// understate the spread of training runs); the deviation of one value is 0.
pub fn mean_sample_std(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, 0.0);
    }
    let ss = v.iter().map(|x| (x - m).powi(2)).sum::<f64>();
    (m, (ss / (n - 1) as f64).sqrt())
}

/// Mean and population standard deviation.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

/// What an evaluation reports while it runs, from its worker threads: recorders and progress
/// bars implement it. Episode `i` is the i-th of the evaluation (seed `cfg.seed + i`).
pub trait EvalObserver: Sync {
    /// Whether the observer draws the robot: then it gets the task's scene before the first
    /// episode and every step's geom poses ([`StepInfo::poses`]).
    fn wants_poses(&self) -> bool {
        false
    }
    /// The robot's drawable geoms, once before the first episode (when [`Self::wants_poses`]).
    fn on_scene(&self, _scene: &crate::task::Scene) {}
    /// After every step; `report` is what the planner computed for it (None for BC).
    fn on_step(&self, _episode: usize, _step: &StepInfo<'_>, _report: Option<&StepReport>) {}
    /// After every episode.
    fn on_episode(&self, _episode: usize, _result: &EpisodeResult) {}
}

/// An observer that ignores everything.
pub struct NoObserver;

impl EvalObserver for NoObserver {}

/// Evaluates `run`, telling `observer` what happens.
pub fn evaluate_run(
    run: &LoadedRun,
    cfg: &EvalConfig,
    observer: &dyn EvalObserver,
) -> Result<EvalSummary, EvalError> {
    let task_name = eval_task(&run.manifest.task, cfg.reward)?;
    let spec = crate::task::spec(&task_name)?;
    let planner_cfg = cfg
        .planner
        .clone()
        .unwrap_or_else(|| run.manifest.config.planner.clone());
    check_evaluation(run, cfg, &spec, &task_name, &planner_cfg)?;
    // A task of its own for the scene, because each episode makes its task on the pool's
    // thread; the cost is one model compile per evaluation, against thousands of steps.
    if observer.wants_poses()
        && let Some(scene) = crate::task::Task::scene(&crate::task::make(&task_name)?)
    {
        observer.on_scene(&scene);
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads.max(1))
        .build()
        .map_err(|e| TaskError::Model(e.to_string()))?;
    let start = Instant::now();
    // The dataset's reference applies to its own reward, not a relabelled one.
    let dataset_reference = run
        .manifest
        .dataset_reference
        .as_ref()
        .filter(|_| cfg.reward.is_none());
    let reference = spec.score_reference(dataset_reference);
    let episodes = EpisodeRun {
        run,
        cfg,
        task_name: &task_name,
        spec: &spec,
        planner_cfg: &planner_cfg,
        max_steps: cfg.max_steps.unwrap_or(spec.max_episode_steps),
        reference,
        observer,
    };
    let results: Vec<Result<PlayedEpisode, EvalError>> = pool.install(|| {
        (0..cfg.episodes)
            .into_par_iter()
            .map(|i| episodes.play(i))
            .collect()
    });
    let played = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    let other = [dataset_reference, Some(&spec.reference_scores)]
        .into_iter()
        .flatten()
        .find(|r| (r.min, r.max) != (reference.min, reference.max));
    Ok(episodes.summary(played, other, start.elapsed().as_secs_f64()))
}

/// Refuses an evaluation that cannot run: a run of other sizes than the task's, settings out
/// of range, a planner over the memory limit, a log folder that cannot be made.
fn check_evaluation(
    run: &LoadedRun,
    cfg: &EvalConfig,
    spec: &crate::task::TaskSpec,
    task_name: &str,
    planner_cfg: &PlannerConfig,
) -> Result<(), EvalError> {
    if spec.obs_dim != run.manifest.obs_dim || spec.act_dim != run.manifest.act_dim {
        return Err(TaskError::Model(format!(
            "{}: the run has obs_dim {} / act_dim {}, task '{task_name}' has {} / {}",
            run.dir.display(),
            run.manifest.obs_dim,
            run.manifest.act_dim,
            spec.obs_dim,
            spec.act_dim
        ))
        .into());
    }
    cfg.validate().map_err(EvalError::Settings)?;
    if run.manifest.algo != crate::algo::Algo::Bc {
        let mut train_cfg = run.manifest.config.clone();
        train_cfg.arms = run.arm_config.clone();
        let sizes = train_cfg.plan_sizes(run.manifest.algo, spec.obs_dim, spec.act_dim);
        planner_cfg
            .check_memory(&sizes, cfg.threads.min(cfg.episodes), cfg.memory_limit_mb)
            .map_err(|e| EvalError::Settings(InvalidSettings(vec![e])))?;
    }
    if let Some(d) = &cfg.log_dir {
        std::fs::create_dir_all(d).map_err(|e| EvalError::Io {
            file: d.display().to_string(),
            detail: format!("cannot create the episode log folder: {e}"),
        })?;
    }
    Ok(())
}

/// An episode's result, and the sums of ESS and p_t over its planning steps with their count.
type PlayedEpisode = (EpisodeResult, (f64, f64, usize));

/// What every episode of one evaluation shares.
struct EpisodeRun<'a> {
    run: &'a LoadedRun,
    cfg: &'a EvalConfig,
    task_name: &'a str,
    spec: &'a crate::task::TaskSpec,
    planner_cfg: &'a PlannerConfig,
    max_steps: usize,
    reference: &'a ReferenceScores,
    observer: &'a dyn EvalObserver,
}

impl EpisodeRun<'_> {
    /// Plays episode `i` (seed `cfg.seed + i`) with the run's planner, or its BC policy.
    fn play(&self, i: usize) -> Result<PlayedEpisode, EvalError> {
        let (cfg, spec, observer) = (self.cfg, self.spec, self.observer);
        let seed = cfg.seed.wrapping_add(i as u64);
        let mut task = crate::task::make(self.task_name)?;
        let (low, high) = (spec.action_low.clone(), spec.action_high.clone());
        let log = cfg
            .log_dir
            .as_ref()
            .map(|d| d.join(format!("episode_{i:04}.mcap")));
        let opts = EpisodeOptions {
            max_steps: self.max_steps,
            log: log.as_deref(),
            reference: Some(self.reference),
            with_poses: observer.wants_poses(),
        };
        let plan_reward = cfg.reward.filter(|_| cfg.reward_in_rollouts);
        let mut sums = (0.0f64, 0.0f64, 0usize);
        let r = match self
            .run
            .planner(self.planner_cfg, spec.termination, plan_reward)
        {
            Some(p) => {
                let mut policy = PlanningPolicy::new(p, low, high);
                run_episode_observed(
                    &mut task,
                    &mut policy,
                    seed,
                    &opts,
                    &mut |p: &PlanningPolicy<'_>, s| {
                        if let Some(r) = &p.last {
                            sums.0 += r.effective_sample_size;
                            sums.1 += r.p_bc;
                            sums.2 += 1;
                        }
                        observer.on_step(i, s, p.last.as_ref())
                    },
                )?
            }
            None => {
                let mut policy = BcPolicy {
                    net: self.run.bc.clone(),
                    low,
                    high,
                };
                run_episode_observed(
                    &mut task,
                    &mut policy,
                    seed,
                    &opts,
                    &mut |_: &BcPolicy, s| observer.on_step(i, s, None),
                )?
            }
        };
        observer.on_episode(i, &r);
        Ok((r, sums))
    }

    /// The summary of the played episodes (`other`: a second normalisation to report beside).
    fn summary(
        &self,
        played: Vec<PlayedEpisode>,
        other: Option<&ReferenceScores>,
        wall_secs: f64,
    ) -> EvalSummary {
        let (run, cfg, planner_cfg) = (self.run, self.cfg, self.planner_cfg);
        let (episodes, sums): (Vec<EpisodeResult>, Vec<(f64, f64, usize)>) =
            played.into_iter().unzip();
        let planned: usize = sums.iter().map(|s| s.2).sum();
        let planning = (planned > 0).then(|| {
            let ess = sums.iter().map(|s| s.0).sum::<f64>() / planned as f64;
            PlanningStats {
                mean_effective_sample_size: ess,
                mean_ess_fraction: ess / planner_cfg.rollouts.max(1) as f64,
                mean_p_t: sums.iter().map(|s| s.1).sum::<f64>() / planned as f64,
                settings: planner_cfg.clone(),
            }
        });
        let returns: Vec<f64> = episodes.iter().map(|e| e.episode_return).collect();
        let scores: Vec<f64> = episodes.iter().map(|e| e.normalized_score).collect();
        let (mean_return, std_return) = mean_std(&returns);
        let (mean_normalized_score, std_normalized_score) = mean_std(&scores);
        let steps: usize = episodes.iter().map(|e| e.steps).sum();
        let act: f64 = episodes.iter().map(|e| e.act_secs).sum();
        let plans = run.manifest.algo != crate::algo::Algo::Bc;
        EvalSummary {
            run: run.dir.display().to_string(),
            algo: run.manifest.algo.name().into(),
            task: self.task_name.to_string(),
            episodes,
            mean_return,
            std_return,
            mean_normalized_score,
            std_normalized_score,
            score_reference: self.reference.source.clone(),
            score_range: Some((self.reference.min, self.reference.max)),
            other_normalization: other.map(|r| {
                let (mean_normalized_score, std_normalized_score) =
                    mean_std(&returns.iter().map(|&g| r.normalize(g)).collect::<Vec<_>>());
                OtherNormalization {
                    source: r.source.clone(),
                    range: Some((r.min, r.max)),
                    mean_normalized_score,
                    std_normalized_score,
                }
            }),
            wall_secs,
            planning_ms_per_step: 1e3 * act / steps.max(1) as f64,
            planning,
            settings: EvalSettings {
                episodes: cfg.episodes,
                threads: cfg.threads,
                seed: cfg.seed,
                max_steps: self.max_steps,
                reward: cfg.reward,
                reward_in_rollouts: cfg.reward_in_rollouts,
                planner: plans.then(|| planner_cfg.clone()),
                arms: plans.then(|| run.arm_config.clone()),
                memory_limit_mb: cfg.memory_limit_mb,
            },
        }
    }
}

/// Evaluates `run` into the folder `out`: `out/eval.json` (the summary) and
/// `out/episodes/episode_<i>.mcap`. The logs are written to `out/episodes.partial` and replace
/// the folder's old ones only when every episode finished, so an evaluation never leaves
/// episode logs of another one beside its summary, and a failed one leaves the old
/// evaluation as it was.
pub fn evaluate_into(
    run: &LoadedRun,
    cfg: &EvalConfig,
    out: &std::path::Path,
    observer: &dyn EvalObserver,
) -> Result<EvalSummary, EvalError> {
    let io = |p: &std::path::Path, what: &str, e: std::io::Error| EvalError::Io {
        file: p.display().to_string(),
        detail: format!("{what}: {e}"),
    };
    std::fs::create_dir_all(out).map_err(|e| io(out, "cannot create the output folder", e))?;
    let partial = out.join("episodes.partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial)
            .map_err(|e| io(&partial, "cannot clear an interrupted evaluation's logs", e))?;
    }
    let cfg = EvalConfig {
        log_dir: Some(partial.clone()),
        ..cfg.clone()
    };
    let summary = evaluate_run(run, &cfg, observer).inspect_err(|_| {
        let _ = std::fs::remove_dir_all(&partial);
    })?;
    let (episodes, summary_path) = (out.join("episodes"), out.join("eval.json"));
    if summary_path.exists() {
        std::fs::remove_file(&summary_path)
            .map_err(|e| io(&summary_path, "cannot replace the old summary", e))?;
    }
    if episodes.exists() {
        std::fs::remove_dir_all(&episodes)
            .map_err(|e| io(&episodes, "cannot remove the old episode logs", e))?;
    }
    std::fs::rename(&partial, &episodes).map_err(|e| io(&episodes, "cannot move the logs", e))?;
    let json = serde_json::to_string_pretty(&summary).map_err(|e| EvalError::Io {
        file: summary_path.display().to_string(),
        detail: e.to_string(),
    })?;
    crate::algo::checkpoint::write_atomic(&summary_path, json.as_bytes()).map_err(|e| {
        EvalError::Io {
            file: summary_path.display().to_string(),
            detail: match e {
                crate::algo::checkpoint::RunError::Io { detail, .. } => detail,
                other => other.to_string(),
            },
        }
    })?;
    Ok(summary)
}

#[cfg(test)]
mod size_tests {
    use super::*;
    use crate::algo::{Algo, TrainConfig};
    use crate::validation::Validate;
    use proptest::prelude::*;

    proptest! {
        /// Any value of the evaluation's and the planner's sizes and seed, over their whole
        /// integer ranges: the checks answer (no overflow, no panic), and what they accept
        /// fits the memory limit.
        #[test]
        fn every_size_is_checked_without_a_panic(
            episodes in any::<usize>(),
            threads in any::<usize>(),
            seed in any::<u64>(),
            max_steps in proptest::option::of(any::<usize>()),
            rollouts in any::<usize>(),
            horizon in any::<usize>(),
            k_q in any::<usize>(),
            memory_limit_mb in any::<u64>(),
            algo in proptest::sample::select(vec![Algo::Mbop, Algo::LMbopE, Algo::Mopp]),
        ) {
            let mut train = TrainConfig::default();
            train.arms.k_q = k_q;
            train.planner.rollouts = rollouts;
            train.planner.horizon = horizon;
            let cfg = EvalConfig {
                episodes,
                threads,
                seed,
                max_steps,
                planner: Some(train.planner.clone()),
                memory_limit_mb,
                ..EvalConfig::default()
            };
            let valid = cfg.validate().is_ok() && train.validate().is_ok();
            let sizes = train.plan_sizes(algo, 11, 3);
            let fits = train
                .planner
                .check_memory(&sizes, threads.min(episodes), memory_limit_mb);
            if valid && fits.is_ok() {
                let need = train.planner.buffer_bytes(&sizes) as u128
                    * threads.min(episodes).max(1) as u128;
                prop_assert!(need <= (memory_limit_mb as u128) << 20);
            }
            if let Err(e) = fits {
                prop_assert!(!e.key.is_empty());
            }
        }
    }
}
