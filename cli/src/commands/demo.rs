//! `lmbope demo`: the README's first command.

use crate::output::outln;
use anyhow::Result;
use clap::Args;
use lmbope::eval::run_episode;
use lmbope::policy::UniformRandom;
use lmbope::task::{TASK_NAMES, Task, make};

/// Arguments of `demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Steps per episode at most.
    #[arg(long, default_value_t = 1000)]
    steps: usize,
    /// Seed of the start state and the random actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Runs one uniform-random episode on every task and prints return and normalised score.
pub fn run(args: DemoArgs) -> Result<()> {
    outln!(
        "{:<15} {:>6} {:>11} {:>9}  ended by",
        "task",
        "steps",
        "return",
        "score"
    );
    for name in TASK_NAMES {
        let mut task = make(name)?;
        let spec = task.spec().clone();
        let mut policy =
            UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), args.seed);
        let r = run_episode(&mut task, &mut policy, args.seed, args.steps)?;
        let ended = if r.terminated {
            "termination"
        } else if r.steps >= spec.max_episode_steps {
            "time limit"
        } else {
            "--steps"
        };
        outln!(
            "{:<15} {:>6} {:>11.3} {:>9.2}  {ended}",
            name,
            r.steps,
            r.episode_return,
            r.normalized_score
        );
    }
    Ok(())
}
