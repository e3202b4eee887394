//! `lmbope`: the command-line tool over the lmbope library. Flags are parsed by clap into the
//! structs below, then each command validates them into library objects; errors are printed
//! once, with their causes, and the process exits non-zero.

mod commands;
mod locked;
mod output;

use clap::{Parser, Subcommand};

/// Model-based offline planning (L-MBOP-E and baselines) on MuJoCo tasks.
#[derive(Parser)]
#[command(name = "lmbope", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulated tasks: list them, replay actions from a state, measure random returns.
    #[command(subcommand)]
    Task(commands::task::TaskCommand),
    /// Datasets: inspect, convert, generate.
    #[command(subcommand)]
    Data(commands::data::DataCommand),
    /// Benchmarks that print their figures (JSON with --json).
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
    /// Trains BC, MBOP, MOPP, L-MBOP, MBOP-E or L-MBOP-E on a dataset into a run directory.
    Train(commands::train::TrainArgs),
    /// Runs a trained run in its task: episodes, normalised scores, MCAP logs, JSON summary.
    Eval(commands::eval::EvalArgs),
    /// Model quality on held-out episodes: H-step compounding error, reward error, ensemble
    /// disagreement, for the dynamics models of one or more runs.
    ModelReport(commands::model_report::ModelReportArgs),
    /// Trained runs evaluated again at other planning settings (no retraining), with each
    /// run's score, ESS / N and p_t per setting and their spread over the runs.
    Sweep(commands::sweep::SweepArgs),
    /// Which trained part makes a score: two runs each given the other's component file (bc,
    /// q_b, latent, ...), both evaluated.
    SwapComponent(commands::swap::SwapArgs),
    /// The model part of the presets' contest: latent-model candidates trained on tuning
    /// datasets and chosen by held-out model error against the observation ensemble.
    ModelContest(commands::model_contest::ModelContestArgs),
    /// Experiments: grids of cells from a TOML file, reports, Slurm scripts.
    #[command(subcommand)]
    Experiment(commands::experiment::ExperimentCommand),
    /// Writes the results page (docs/results.md: Table I beside the paper, the claims judged)
    /// from the kept experiments; --check fails where the page is out of date.
    Results(commands::results::ResultsArgs),
    /// Writes the configuration reference (docs/guide/configuration.md) from the documented
    /// config structs; --check fails where the page is out of date.
    ConfigReference(commands::config_reference::ConfigReferenceArgs),
    /// The small embedded demo: a short random-policy episode on every task.
    Demo(commands::demo::DemoArgs),
    /// Serves a recording (or an experiment folder) in Rerun's web viewer over HTTP, for a
    /// browser on another machine (bound to 127.0.0.1 unless --bind says otherwise).
    View(commands::view::ViewArgs),
}

/// glibc's malloc returns freed memory to the system and maps it again on the next request;
/// a planning step frees and re-allocates the same megabyte-sized buffers, so that churn (page
/// faults, `madvise`) cost up to a third of a latent planning step (`bench plan`). Keep freed
/// memory (trim threshold), serve buffers up to 32 MiB from the heap, and grow it 64 MiB at a
/// time. Numerics are untouched; only the resident size keeps its peak.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets malloc's tunables; it is called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

fn main() {
    keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Task(c) => commands::task::run(c),
        Command::Data(c) => commands::data::run(c),
        Command::Bench(c) => commands::bench::run(c),
        Command::Train(a) => commands::train::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::ModelReport(a) => commands::model_report::run(a),
        Command::Sweep(a) => commands::sweep::run(a),
        Command::SwapComponent(a) => commands::swap::run(a),
        Command::ModelContest(a) => commands::model_contest::run(a),
        Command::Experiment(c) => commands::experiment::run(c),
        Command::Results(a) => commands::results::run(a),
        Command::ConfigReference(a) => commands::config_reference::run(a),
        Command::Demo(a) => commands::demo::run(a),
        Command::View(a) => commands::view::run(a),
    };
    if let Err(e) = result {
        // The reader of a listing stopped early (`| head`): what it read is what it wanted.
        if output::reader_gone(&e) {
            return;
        }
        eprintln!("lmbope: error: {e:#}");
        std::process::exit(1);
    }
}
