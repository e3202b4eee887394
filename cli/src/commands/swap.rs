//! `lmbope swap-component`: two runs each given the other's component, both evaluated.

use std::path::PathBuf;

use crate::output::outln;
use anyhow::Result;
use clap::Args;
use lmbope::algo::agent::LoadedRun;
use lmbope::algo::component_swap::swap_component;
use lmbope::eval::trained::{EvalConfig, evaluate_into, stored_summary};

/// Arguments of `swap-component`.
#[derive(Args)]
pub struct SwapArgs {
    /// Run A (a run directory of `lmbope train`, or an experiment cell's `run/`).
    a: PathBuf,
    /// Run B, of the same algorithm and task.
    b: PathBuf,
    /// The component: the stem of one of the runs' `.safetensors` files (bc, q_b, latent,
    /// ensemble, value, ...).
    component: String,
    /// Where the swapped runs go: OUT/a-with-b-COMPONENT and OUT/b-with-a-COMPONENT, each
    /// with its evaluation in eval/.
    #[arg(long)]
    out: PathBuf,
    /// Episodes per swapped run.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Episodes run at once.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1000)]
    seed: u64,
}

/// Runs `swap-component`.
pub fn run(a: SwapArgs) -> Result<()> {
    use lmbope::eval::sweep::run_dir;
    let (ra, rb) = (run_dir(&a.a), run_dir(&a.b));
    let paths = swap_component(&ra, &rb, &a.component, &a.out)?;
    let cfg = EvalConfig {
        episodes: a.episodes,
        threads: a.threads,
        seed: a.seed,
        ..EvalConfig::default()
    };
    for (name, dir) in [("a-with-b", &paths.a_with_b), ("b-with-a", &paths.b_with_a)] {
        let eval = dir.join("eval");
        let run = LoadedRun::load(dir)?;
        let plans = run.manifest.algo != lmbope::algo::Algo::Bc;
        let stored = stored_summary(&eval).filter(|s| {
            s.settings.made_the_episodes_of(
                a.episodes,
                a.seed,
                None,
                plans.then_some(&run.manifest.config.planner),
                plans.then_some(&run.arm_config),
            )
        });
        let s = match stored {
            Some(s) => s,
            None => evaluate_into(
                &run,
                &cfg,
                &eval,
                &super::eval::PrintEpisodes { quiet: true },
            )?,
        };
        outln!(
            "{name} ({} swapped): {:.1} +- {:.1} over {} episodes ({})",
            a.component,
            s.mean_normalized_score,
            s.std_normalized_score,
            s.episodes.len(),
            dir.display()
        );
    }
    Ok(())
}
