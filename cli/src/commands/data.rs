//! `lmbope data ...`: inspect and convert datasets.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use lmbope::dataset::{
    Dataset, MinariDescription, ReadOptions, read_all, write_d4rl, write_minari,
};
use lmbope::task::spec;

/// Data subcommands.
#[derive(Subcommand)]
pub enum DataCommand {
    /// Episodes, transitions, dims, return statistics, flags and task of a dataset.
    Info(InfoArgs),
    /// Converts between D4RL HDF5 files and Minari dataset folders.
    Convert(ConvertArgs),
}

/// Arguments of `data info`.
#[derive(Args)]
pub struct InfoArgs {
    /// D4RL `.hdf5` files or Minari dataset folders; several are joined in order
    /// (walker2d's medium-expert: medium.hdf5 expert.hdf5).
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Drop episodes holding NaN or infinite values instead of refusing the file.
    #[arg(long)]
    drop_nonfinite: bool,
}

/// Arguments of `data convert`.
#[derive(Args)]
pub struct ConvertArgs {
    /// Inputs (joined in order), then the output: a `.hdf5` file (D4RL layout) or a Minari
    /// dataset folder named `NAME-vN` (loads with `minari.load_dataset("PARENT/NAME-vN")`).
    #[arg(required = true, num_args = 2..)]
    paths: Vec<PathBuf>,
    /// Drop episodes holding NaN or infinite values instead of refusing the input.
    #[arg(long)]
    drop_nonfinite: bool,
}

/// Runs a data subcommand.
pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Info(a) => info(a),
        DataCommand::Convert(a) => convert(a),
    }
}

/// Reads and checks the inputs against their task, when the task is known.
pub fn load(paths: &[PathBuf], drop_nonfinite: bool) -> Result<Dataset> {
    let ds = read_all(paths, ReadOptions { drop_nonfinite })?;
    if let Some(task) = &ds.meta.task {
        ds.check_fits(&spec(task)?)?;
    }
    Ok(ds)
}

fn info(a: InfoArgs) -> Result<()> {
    let ds = load(&a.paths, a.drop_nonfinite)?;
    let i = ds.info();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&i)?);
        return Ok(());
    }
    let opt = |o: &Option<String>| o.clone().unwrap_or_else(|| "unknown".into());
    println!("dataset       {}", i.sources.join(" + "));
    println!(
        "task          {} (env id {}, quality {})",
        opt(&i.task),
        opt(&i.env_id),
        opt(&i.quality)
    );
    if let Some(id) = &i.dataset_id {
        println!("minari id     {id}");
    }
    println!(
        "episodes      {} ({} terminated, {} truncated), mean length {:.1}",
        i.episodes, i.terminations, i.truncations, i.mean_episode_length
    );
    println!("transitions   {}", i.transitions);
    println!(
        "dims          observations {}, actions {}{}",
        i.obs_dim,
        i.act_dim,
        if i.has_states {
            ", with MuJoCo states"
        } else {
            ""
        }
    );
    println!(
        "return        mean {:.3}, std {:.3}, min {:.3}, max {:.3}",
        i.return_mean, i.return_std, i.return_min, i.return_max
    );
    if let Some(s) = i.normalized_return_mean {
        println!("score         {s:.2} (normalised mean return, task reference scores)");
    }
    if let Some(s) = i.dataset_normalized_return_mean {
        println!(
            "score         {s:.2} (normalised mean return, the dataset's own reference scores)"
        );
    }
    if i.unmarked_episode_ends + i.dropped_nonfinite_episodes + i.dropped_last_steps > 0 {
        println!(
            "repairs       {} unmarked episode ends, {} episodes dropped for NaN/inf, {} last steps dropped (no next observation)",
            i.unmarked_episode_ends, i.dropped_nonfinite_episodes, i.dropped_last_steps
        );
    }
    Ok(())
}

fn convert(a: ConvertArgs) -> Result<()> {
    let (out, inputs) = a.paths.split_last().context("an output path")?;
    let mut ds = load(inputs, a.drop_nonfinite)?;
    let is_file = out.extension().is_some_and(|e| e == "hdf5" || e == "h5");
    if is_file {
        write_d4rl(&ds, out)?;
    } else {
        if out.exists() {
            bail!("{} already exists", out.display());
        }
        let bounds = ds.meta.task.as_deref().and_then(|t| spec(t).ok());
        let desc = MinariDescription {
            action_low: bounds.as_ref().map(|s| s.action_low.clone()),
            action_high: bounds.as_ref().map(|s| s.action_high.clone()),
            algorithm_name: ds.meta.policy.clone().unwrap_or_else(|| "unknown".into()),
            code_permalink: "lmbope data convert".into(),
            author: "lmbope".into(),
        };
        if ds.meta.reference_scores.is_none() {
            ds.meta.reference_scores = bounds.map(|s| s.reference_scores);
        }
        write_minari(&ds, out, &desc)?;
    }
    eprintln!(
        "wrote {} episodes, {} transitions to {}",
        ds.num_episodes(),
        ds.num_transitions(),
        out.display()
    );
    Ok(())
}
