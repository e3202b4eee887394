//! Evaluation: running policies (and, later, planners) in a task and scoring the episodes.

use serde::{Deserialize, Serialize};

pub mod calibration;
pub mod model_quality;
pub mod model_report;
pub mod pca;
pub mod sweep;
pub mod trained;

use std::path::Path;

use crate::dataset::DatasetError;
use crate::dataset::episode_log::{EpisodeLogWriter, EpisodeSummary, StepLog};
use crate::policy::Policy;
use crate::task::{ReferenceScores, Task, TaskError};

/// The outcome of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The episode's seed (start state and policy noise).
    pub seed: u64,
    /// Sum of rewards.
    pub episode_return: f64,
    /// Normalised score of the return (see [`crate::task::ReferenceScores`]).
    pub normalized_score: f64,
    /// Steps taken.
    pub steps: usize,
    /// Whether the episode ended by termination (not by the time limit).
    pub terminated: bool,
    /// Seconds spent choosing actions (planning), over the episode.
    pub act_secs: f64,
}

/// Runs one episode of `policy` in `task` from `task.reset(seed)`, for at most `max_steps`
/// steps (the task's own time limit applies as well).
pub fn run_episode(
    task: &mut dyn Task,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: usize,
) -> Result<EpisodeResult, EvalError> {
    run_episode_logged(task, policy, seed, max_steps, None)
}

/// [`run_episode`], its score normalised with `reference` instead of the task's own (see
/// [`crate::task::TaskSpec::score_reference`]).
pub fn run_episode_scored(
    task: &mut dyn Task,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: usize,
    reference: &ReferenceScores,
) -> Result<EpisodeResult, EvalError> {
    let opts = EpisodeOptions {
        max_steps,
        log: None,
        reference: Some(reference),
        with_poses: false,
    };
    run_episode_observed(task, policy, seed, &opts, &mut |_, _| {})
}

/// How [`run_episode_observed`] runs and scores an episode.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeOptions<'a> {
    /// Steps at most (the task's own time limit applies as well).
    pub max_steps: usize,
    /// Where to write the MCAP episode log, if anywhere.
    pub log: Option<&'a Path>,
    /// Reference returns of the normalised score; None: the task's own.
    pub reference: Option<&'a ReferenceScores>,
    /// Give observers the robot's geom poses at every step ([`StepInfo::poses`]).
    pub with_poses: bool,
}

/// Errors of a logged episode.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The task failed.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// Writing the episode log failed.
    #[error(transparent)]
    Log(#[from] DatasetError),
    /// The policy's networks do not fit the task's observations.
    #[error("policy: {0}")]
    Policy(#[from] crate::nn::ShapeError),
    /// Evaluation settings outside their ranges.
    #[error("evaluation settings: {0}")]
    Settings(crate::validation::InvalidSettings),
    /// A folder or file of the evaluation could not be written.
    #[error("{file}: {detail}")]
    Io {
        /// The path.
        file: String,
        /// What failed.
        detail: String,
    },
}

/// [`run_episode`], also writing an MCAP episode log (steps with MuJoCo states, and the
/// summary) to `log` when given.
pub fn run_episode_logged(
    task: &mut dyn Task,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: usize,
    log: Option<&Path>,
) -> Result<EpisodeResult, EvalError> {
    let opts = EpisodeOptions {
        max_steps,
        log,
        reference: None,
        with_poses: false,
    };
    run_episode_observed(task, policy, seed, &opts, &mut |_, _| {})
}

/// One executed step, as observers see it.
#[derive(Debug, Clone, Copy)]
pub struct StepInfo<'a> {
    /// Step index in the episode.
    pub step: usize,
    /// The observation the action was chosen for.
    pub obs: &'a [f64],
    /// The action.
    pub action: &'a [f64],
    /// The reward it got.
    pub reward: f64,
    /// The return so far, this step included.
    pub episode_return: f64,
    /// The robot's geom poses at the state the action was chosen for, when the episode was
    /// asked for them ([`EpisodeOptions::with_poses`]) and the task can draw its robot.
    pub poses: Option<&'a crate::task::GeomPoses>,
}

/// [`run_episode_logged`], calling `on_step(policy, step)` after every step (the policy is
/// passed so that a caller who knows its type can read what it computed).
pub fn run_episode_observed<P: Policy + ?Sized>(
    task: &mut dyn Task,
    policy: &mut P,
    seed: u64,
    opts: &EpisodeOptions<'_>,
    on_step: &mut dyn FnMut(&P, &StepInfo<'_>),
) -> Result<EpisodeResult, EvalError> {
    let max_steps = opts.max_steps;
    let mut obs = task.reset(seed)?;
    policy.reset(seed);
    let spec = task.spec().clone();
    let mut writer = match opts.log {
        Some(p) => Some(EpisodeLogWriter::create(
            p,
            &spec.name,
            spec.control_dt_secs,
        )?),
        None => None,
    };
    let mut episode_return = 0.0;
    let mut steps = 0;
    let mut terminated = false;
    let mut act_secs = 0.0;
    while steps < max_steps {
        let t0 = std::time::Instant::now();
        let action = policy.act(&obs)?;
        act_secs += t0.elapsed().as_secs_f64();
        let (qpos, qvel) = task.state();
        let poses = if opts.with_poses {
            task.geom_poses()
        } else {
            None
        };
        let step = task.step(&action)?;
        if let Some(w) = &mut writer {
            w.log_step(&StepLog {
                step: steps,
                obs: obs.clone(),
                action: action.clone(),
                reward: step.reward,
                terminated: step.terminated,
                truncated: step.truncated,
                qpos: Some(qpos),
                qvel: Some(qvel),
                planner: policy.step_report(),
            })?;
        }
        episode_return += step.reward;
        on_step(
            policy,
            &StepInfo {
                step: steps,
                obs: &obs,
                action: &action,
                reward: step.reward,
                episode_return,
                poses: poses.as_ref(),
            },
        );
        steps += 1;
        terminated = step.terminated;
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    let normalized_score = opts
        .reference
        .unwrap_or(&spec.reference_scores)
        .normalize(episode_return);
    if let Some(w) = writer {
        w.finish(&EpisodeSummary {
            task: spec.name.clone(),
            seed,
            steps,
            episode_return,
            normalized_score: Some(normalized_score),
            final_obs: obs,
        })?;
    }
    Ok(EpisodeResult {
        seed,
        episode_return,
        normalized_score,
        steps,
        terminated,
        act_secs,
    })
}

/// Episodes of `policy` in `task`, one per seed (at most `max_steps` steps each; an episode
/// cut by `max_steps` ends truncated), as a dataset. For small datasets in tests and demos;
/// `lmbope data generate` makes the large ones.
pub fn record_episodes(
    task: &mut dyn Task,
    policy: &mut dyn Policy,
    seeds: &[u64],
    max_steps: usize,
) -> Result<crate::dataset::Dataset, EvalError> {
    use crate::dataset::{Dataset, DatasetMeta, EpisodeData};
    let spec = task.spec().clone();
    let meta = DatasetMeta {
        task: Some(spec.name.clone()),
        env_id: Some(spec.reference.clone()),
        ..Default::default()
    };
    let mut ds = Dataset::new(spec.obs_dim, spec.act_dim, meta);
    for &seed in seeds {
        let mut obs = task.reset(seed)?;
        policy.reset(seed);
        let mut ep = EpisodeData::default();
        ep.observations.extend(obs.iter().map(|&v| v as f32));
        for t in 0..max_steps {
            let a = policy.act(&obs)?;
            let s = task.step(&a)?;
            ep.actions.extend(a.iter().map(|&v| v as f32));
            ep.rewards.push(s.reward as f32);
            ep.terminations.push(s.terminated);
            ep.truncations
                .push(!s.terminated && (s.truncated || t + 1 == max_steps));
            ep.observations.extend(s.obs.iter().map(|&v| v as f32));
            obs = s.obs;
            if s.terminated || s.truncated {
                break;
            }
        }
        ds.push_episode(ep, "recorded episode")?;
    }
    Ok(ds)
}
