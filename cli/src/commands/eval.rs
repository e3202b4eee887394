//! `lmbope eval`: runs a trained run's planner (or BC policy) in its task.

use std::path::PathBuf;

use crate::output::outln;
use anyhow::Result;
use clap::Args;
use lmbope::algo::agent::LoadedRun;
use lmbope::eval::EpisodeResult;
use lmbope::eval::sweep::PlanningOverrides;
use lmbope::eval::trained::{EvalConfig, EvalObserver, evaluate_into};
use lmbope::planner::ReturnScale;

/// Prints a line per finished episode.
pub(crate) struct PrintEpisodes {
    pub(crate) quiet: bool,
}

impl EvalObserver for PrintEpisodes {
    fn on_episode(&self, _episode: usize, r: &EpisodeResult) {
        if !self.quiet {
            eprintln!(
                "episode seed {}: return {:.1} (score {:.1}), {} steps, {:.2} ms/step",
                r.seed,
                r.episode_return,
                r.normalized_score,
                r.steps,
                1e3 * r.act_secs / r.steps.max(1) as f64
            );
        }
    }
}

/// Arguments of `eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// The run directory made by `lmbope train`.
    run: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Episodes run at once.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Zero-shot reward: score with it and plan with it (hopper-jump).
    #[arg(long)]
    reward: Option<String>,
    /// Steps per episode at most.
    #[arg(long)]
    max_steps: Option<usize>,
    /// Rollouts N instead of the run's.
    #[arg(long)]
    rollouts: Option<usize>,
    /// Horizon H instead of the run's.
    #[arg(long)]
    horizon: Option<usize>,
    /// MPPI inverse temperature kappa instead of the run's.
    #[arg(long, allow_negative_numbers = true)]
    kappa: Option<f64>,
    /// The scale kappa applies to instead of the run's: `spread` (returns over their spread
    /// across the step's rollouts) or `raw` (reward units, the paper's form).
    #[arg(long)]
    return_scale: Option<ReturnScale>,
    /// Mixing with the previous plan, beta, instead of the run's.
    #[arg(long, allow_negative_numbers = true)]
    beta: Option<f64>,
    /// Mixing with the previous plan for the extrinsic arms' rollouts instead of the run's
    /// (`planner.extrinsic_beta`; the BC arm keeps beta).
    #[arg(long, allow_negative_numbers = true)]
    extrinsic_beta: Option<f64>,
    /// Probe rollouts every arm gets at each step before the Thompson draws, instead of the
    /// run's (`planner.bandit_min_rollouts`, an exploration floor: the probes feed the bandit,
    /// not the plan; 0 is the paper's sampling).
    #[arg(long)]
    bandit_min_rollouts: Option<usize>,
    /// BC proposal candidates K_Q instead of the run's.
    #[arg(long)]
    k_q: Option<usize>,
    /// BC proposal std scale sigma_M instead of the run's.
    #[arg(long, allow_negative_numbers = true)]
    sigma_m: Option<f64>,
    /// Where the summary (eval.json) and per-episode MCAP logs go (default RUN/eval).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Limit in MiB on the planner's buffers of the episodes that run at once.
    #[arg(long, default_value_t = lmbope::planner::DEFAULT_MEMORY_LIMIT_MB)]
    memory_limit_mb: u64,
}

/// Runs `eval`.
pub fn run(a: EvalArgs) -> Result<()> {
    let manifest = lmbope::algo::checkpoint::RunManifest::read(&a.run)?;
    let overrides = PlanningOverrides {
        rollouts: a.rollouts,
        horizon: a.horizon,
        kappa: a.kappa,
        return_scale: a.return_scale,
        beta: a.beta,
        extrinsic_beta: a.extrinsic_beta,
        bandit_min_rollouts: a.bandit_min_rollouts,
        k_q: a.k_q,
        sigma_m: a.sigma_m,
    };
    let (planner, arms) = overrides.apply(&manifest.config.planner, &manifest.config.arms);
    let run = LoadedRun::load_with_arms(&a.run, Some(&arms))?;
    let out = a.out.clone().unwrap_or_else(|| a.run.join("eval"));
    let cfg = EvalConfig {
        episodes: a.episodes,
        threads: a.threads,
        seed: a.seed,
        reward: a
            .reward
            .as_deref()
            .map(super::train::reward_override)
            .transpose()?,
        reward_in_rollouts: true,
        max_steps: a.max_steps,
        planner: Some(planner),
        log_dir: None,
        memory_limit_mb: a.memory_limit_mb,
    };
    let s = crate::locked::with_output_lock(&out, ".lmbope-eval.lock", || {
        Ok(evaluate_into(
            &run,
            &cfg,
            &out,
            &PrintEpisodes { quiet: a.json },
        )?)
    })?;
    if a.json {
        let json = serde_json::to_string_pretty(&s)?;
        outln!("{json}");
    } else {
        outln!(
            "{} on {}: return {:.1} +- {:.1}, normalised score {:.1} +- {:.1} ({}), {} episodes, \
             {:.2} ms planning per step, {:.1} s",
            s.algo,
            s.task,
            s.mean_return,
            s.std_return,
            s.mean_normalized_score,
            s.std_normalized_score,
            s.score_reference,
            s.episodes.len(),
            s.planning_ms_per_step,
            s.wall_secs
        );
        if let Some(p) = &s.planning {
            outln!(
                "planner: mean ESS {:.1} of N = {} ({:.2}), mean p_t {:.2}",
                p.mean_effective_sample_size,
                p.settings.rollouts,
                p.mean_ess_fraction,
                p.mean_p_t
            );
        }
    }
    Ok(())
}
