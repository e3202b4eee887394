//! `lmbope bench ...`: speed figures, printed as a table or JSON.

use std::time::Instant;

use crate::output::outln;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use lmbope::policy::{Policy, UniformRandom};
use lmbope::task::{TASK_NAMES, Task, VecTask, make};
use serde::Serialize;

/// Benchmark subcommands.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Environment steps per second, one copy and vectorised, per task.
    Env(EnvArgs),
    /// SAC gradient steps per second (batch 256, 2x256 networks, two learner threads) and acting time.
    Sac(SacArgs),
    /// Planning step time for N in {100, 1000}, H in {5, 10, 15}, K_Q = 10, 2x256 MLPs, on
    /// the latent model (latent 9) and the observation-space model (obs 11), each with K = 1
    /// and 3 dynamics heads, 1 and 2 threads.
    Plan(PlanArgs),
    /// Training samples per second of every model stage (latent model at each head count,
    /// observation ensemble, BC, value regression, FQE) on a dataset, through the stages' own
    /// training functions; `scripts/bench_train_torch.py` times a PyTorch loop of the same
    /// sizes beside it.
    Train(TrainBenchArgs),
    /// The recorder's cost: the same evaluation of a trained run with and without the Rerun
    /// recorder (per-step planner reports, episode scores, PCA at the end).
    Record(RecordArgs),
}

/// Arguments of `bench train`.
#[derive(Args)]
pub struct TrainBenchArgs {
    /// The dataset (D4RL HDF5, Minari folder or MCAP); default the demo's embedded cut.
    #[arg(
        long,
        default_value = "experiments/demo_data/hopper-medium-replay-15k.hdf5"
    )]
    dataset: std::path::PathBuf,
    /// Epochs of each supervised stage.
    #[arg(long, default_value_t = 3)]
    epochs: usize,
    /// TD steps of FQE.
    #[arg(long, default_value_t = 2000)]
    fqe_steps: usize,
    /// Latent head counts to time (above one: with and without bootstrap).
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 3])]
    latent_heads: Vec<usize>,
    /// Heads of the observation ensemble.
    #[arg(long, default_value_t = 3)]
    ensemble_heads: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `bench record`.
#[derive(Args)]
pub struct RecordArgs {
    /// A run directory made by `lmbope train` (a planning variant).
    run: std::path::PathBuf,
    /// Episodes per measurement.
    #[arg(long, default_value_t = 4)]
    episodes: usize,
    /// Steps per episode at most.
    #[arg(long, default_value_t = 300)]
    max_steps: usize,
    /// Repetitions of each measurement (the fastest counts).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `bench plan`.
#[derive(Args)]
pub struct PlanArgs {
    /// Rollout counts.
    #[arg(long, value_delimiter = ',', default_values_t = vec![100, 1000])]
    rollouts: Vec<usize>,
    /// Horizons.
    #[arg(long, value_delimiter = ',', default_values_t = vec![5, 10, 15])]
    horizons: Vec<usize>,
    /// Thread counts.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 2])]
    threads: Vec<usize>,
    /// Dynamics heads K of both models (each rollout follows one head; its reward is the mean
    /// over the heads).
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 3])]
    heads: Vec<usize>,
    /// Planning steps timed per cell (after one warm-up step).
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `bench sac`.
#[derive(Args)]
pub struct SacArgs {
    /// Task.
    #[arg(long, default_value = "hopper")]
    task: String,
    /// Gradient steps to time.
    #[arg(long, default_value_t = 300)]
    updates: usize,
    /// Transitions in the replay buffer while timing (10,000 random-policy steps, repeated
    /// to this many): 1000000 measures a D4RL-budget run's buffer at full size.
    #[arg(long, default_value_t = 10_000)]
    buffer: usize,
    /// Steps of the whole SAC loop to time after the gradient steps (sampled action, task step,
    /// buffer push, one gradient step), for environment steps per second; 0: none.
    #[arg(long, default_value_t = 300)]
    loop_steps: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `bench env`.
#[derive(Args)]
pub struct EnvArgs {
    /// Tasks to measure (default: all).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// Control steps per measurement (split over the copies in the vectorised runs).
    #[arg(long, default_value_t = 5000)]
    steps: usize,
    /// Copies in the vectorised runs.
    #[arg(long, default_value_t = 16)]
    copies: usize,
    /// Thread counts of the vectorised runs.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 2])]
    threads: Vec<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct EnvFigure {
    task: String,
    /// Steps/s of one copy on one thread, uniform random actions, resets included.
    single_steps_per_sec: f64,
    /// (threads, total steps/s) of `copies` copies stepped together.
    vectorized: Vec<VecFigure>,
}

#[derive(Serialize)]
struct VecFigure {
    threads: usize,
    copies: usize,
    steps_per_sec: f64,
}

/// Runs a benchmark subcommand.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Env(a) => env(a),
        BenchCommand::Sac(a) => sac(a),
        BenchCommand::Plan(a) => plan(a),
        BenchCommand::Train(a) => train(a),
        BenchCommand::Record(a) => record(a),
    }
}

fn env(args: EnvArgs) -> Result<()> {
    let tasks: Vec<String> = if args.tasks.is_empty() {
        TASK_NAMES.iter().map(|s| s.to_string()).collect()
    } else {
        args.tasks.clone()
    };
    if args.steps == 0 || args.copies == 0 {
        bail!("--steps and --copies must be positive");
    }
    let mut figures = Vec::new();
    for name in &tasks {
        let single = single_copy(name, args.steps)?;
        let mut vectorized = Vec::new();
        for &threads in &args.threads {
            vectorized.push(VecFigure {
                threads,
                copies: args.copies,
                steps_per_sec: vector_copies(
                    name,
                    args.copies,
                    threads,
                    (args.steps / args.copies).max(1),
                )?,
            });
        }
        let fig = EnvFigure {
            task: name.clone(),
            single_steps_per_sec: single,
            vectorized,
        };
        if !args.json {
            let v: Vec<String> = fig
                .vectorized
                .iter()
                .map(|v| format!("{} thr: {:.0}", v.threads, v.steps_per_sec))
                .collect();
            outln!(
                "{:<15} single: {:>8.0} steps/s   {} copies: {}",
                name,
                fig.single_steps_per_sec,
                args.copies,
                v.join(", ")
            );
        }
        figures.push(fig);
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&figures)?);
    }
    Ok(())
}

fn single_copy(name: &str, steps: usize) -> Result<f64> {
    let mut task = make(name)?;
    let spec = task.spec().clone();
    let mut policy = UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), 0);
    let mut obs = task.reset(0)?;
    let mut episode = 0;
    let start = Instant::now();
    for _ in 0..steps {
        let s = task.step(&policy.act(&obs)?)?;
        obs = s.obs;
        if s.terminated || s.truncated {
            episode += 1;
            obs = task.reset(episode)?;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

fn vector_copies(name: &str, copies: usize, threads: usize, steps_per_copy: usize) -> Result<f64> {
    let mut vec = VecTask::new(name, copies, threads)?;
    let spec = vec.spec().clone();
    let mut policies: Vec<UniformRandom> = (0..copies as u64)
        .map(|i| UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), i))
        .collect();
    let mut obs = vec.reset(&(0..copies as u64).collect::<Vec<_>>())?;
    let mut next_seed = copies as u64;
    let start = Instant::now();
    for _ in 0..steps_per_copy.max(1) {
        let actions: Vec<Vec<f64>> = policies
            .iter_mut()
            .zip(&obs)
            .map(|(p, o)| p.act(o))
            .collect::<Result<_, _>>()?;
        for (i, r) in vec.step(&actions).into_iter().enumerate() {
            let s = r?;
            obs[i] = if s.terminated || s.truncated {
                next_seed += 1;
                vec.get_mut(i).reset(next_seed)?
            } else {
                s.obs
            };
        }
    }
    Ok((steps_per_copy.max(1) * copies) as f64 / start.elapsed().as_secs_f64())
}

fn train(args: TrainBenchArgs) -> Result<()> {
    use lmbope::model::throughput::{ThroughputPlan, measure_stages};
    let ds = super::data::load(std::slice::from_ref(&args.dataset), false)?;
    let plan = ThroughputPlan {
        epochs: args.epochs,
        fqe_steps: args.fqe_steps,
        latent_heads: args.latent_heads.clone(),
        ensemble_heads: args.ensemble_heads,
        ..ThroughputPlan::default()
    };
    // Training runs on one thread: burn-flex's GEMM is built without rayon (Cargo.toml).
    let stages = measure_stages(&ds, &plan)
        .with_context(|| format!("{}: timing the stages", args.dataset.display()))?;
    if args.json {
        outln!(
            "{}",
            serde_json::json!({
                "impl": "lmbope",
                "dataset": args.dataset.display().to_string(),
                "transitions": ds.num_transitions(),
                "obs_dim": ds.obs_dim(),
                "act_dim": ds.act_dim(),
                "batch_size": plan.batch_size,
                "hidden": plan.hidden,
                "threads": 1,
                "stages": stages,
            })
        );
    } else {
        outln!(
            "{} ({} transitions), batch {}, hidden {:?}, one thread",
            args.dataset.display(),
            ds.num_transitions(),
            plan.batch_size,
            plan.hidden
        );
        for s in &stages {
            outln!(
                "  {:<9} heads {} {:<10} {:>10.0} samples/s  ({} epochs of {} rows, {:.1} s)",
                s.stage,
                s.heads,
                if s.bootstrap { "bootstrap" } else { "" },
                s.samples_per_sec,
                s.epochs,
                s.rows,
                s.secs
            );
        }
    }
    Ok(())
}

fn sac(args: SacArgs) -> Result<()> {
    use lmbope::nn::TrainBackend;
    use lmbope::sac::{ReplayBuffer, SacConfig, SacLearner};
    use rand::SeedableRng;
    lmbope::nn::flush_denormals_on_this_thread();
    let mut task = make(&args.task)?;
    let spec = task.spec().clone();
    let cfg = SacConfig::default();
    let dev = Default::default();
    let mut learner = SacLearner::<TrainBackend>::new(&cfg, spec.obs_dim, spec.act_dim, &dev);
    if args.buffer == 0 {
        bail!("--buffer: at least one transition; got 0");
    }
    let mut buffer = ReplayBuffer::new(args.buffer.max(10_000), spec.obs_dim, spec.act_dim);
    let mut policy = UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), 0);
    let mut obs = task.reset(0)?;
    let mut ep = 0;
    let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut rows = Vec::new();
    for _ in 0..10_000 {
        let a = policy.act(&obs)?;
        let s = task.step(&a)?;
        rows.push((f(&obs), f(&a), s.reward as f32, f(&s.obs), s.terminated));
        obs = if s.terminated || s.truncated {
            ep += 1;
            task.reset(ep)?
        } else {
            s.obs
        };
    }
    // The random steps again until the buffer holds `--buffer` rows: sampling cost depends on
    // the buffer's size, not on what it holds.
    for (o, a, r, o2, t) in rows.iter().cycle().take(args.buffer.max(10_000)) {
        buffer.push(o, a, *r, o2, *t);
    }
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    for _ in 0..20 {
        learner.update(&buffer.sample(cfg.batch_size, &mut rng));
    }
    let start = Instant::now();
    for _ in 0..args.updates {
        learner.update(&buffer.sample(cfg.batch_size, &mut rng));
    }
    let secs = start.elapsed().as_secs_f64();
    let ups = args.updates as f64 / secs;
    let o: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
    let t = Instant::now();
    for _ in 0..1000 {
        std::hint::black_box(learner.act_sample(&o, 1));
    }
    let act_ms = t.elapsed().as_secs_f64();
    // The whole loop, as `data generate` runs it: act, step, push, learn.
    let t = Instant::now();
    for _ in 0..args.loop_steps {
        let o: Vec<f32> = f(&obs);
        let a: Vec<f64> = learner
            .act_sample(&o, 1)
            .iter()
            .map(|&x| x as f64)
            .collect();
        let s = task.step(&a)?;
        buffer.push(&o, &f(&a), s.reward as f32, &f(&s.obs), s.terminated);
        learner.update(&buffer.sample(cfg.batch_size, &mut rng));
        obs = if s.terminated || s.truncated {
            ep += 1;
            task.reset(ep)?
        } else {
            s.obs
        };
    }
    let loop_sps =
        (args.loop_steps > 0).then(|| args.loop_steps as f64 / t.elapsed().as_secs_f64());
    if args.json {
        outln!(
            "{}",
            serde_json::json!({"task": args.task, "batch_size": cfg.batch_size, "hidden": cfg.hidden, "buffer": buffer.len(), "updates_per_sec": ups, "ms_per_update": 1e3 / ups, "ms_per_action": act_ms, "loop_env_steps_per_sec": loop_sps})
        );
    } else {
        outln!(
            "SAC on {} (buffer {}): {:.1} gradient steps/s ({:.2} ms each), batch {}, hidden {:?}; acting {:.3} ms per step; the whole loop {} env steps/s",
            args.task,
            buffer.len(),
            ups,
            1e3 / ups,
            cfg.batch_size,
            cfg.hidden,
            act_ms,
            loop_sps.map_or("-".into(), |v| format!("{v:.1}"))
        );
    }
    Ok(())
}

fn plan(args: PlanArgs) -> Result<()> {
    use lmbope::planner::throughput::{PlanBench, measure_planning};
    let bench = PlanBench {
        rollouts: args.rollouts,
        horizons: args.horizons,
        threads: args.threads,
        heads: args.heads,
        steps: args.steps,
    };
    let json = args.json;
    let mut printed: Result<()> = Ok(());
    let (peaks, figures) = measure_planning(&bench, &mut |fig, peak_gflops| {
        if json || printed.is_err() {
            return;
        }
        printed = (|| -> Result<()> {
            outln!(
                "{:<28} N {:>5} H {:>3} thr {}: {:>8.2} ms/step {:>7.1} Hz {:>8.1} MFLOP {:>6.1} GFLOP/s ({:.0}% of GEMM peak {:.1}), peak RSS {} MiB (buffers est. {:.1} MiB)",
                fig.model,
                fig.rollouts,
                fig.horizon,
                fig.threads,
                fig.ms_per_step,
                fig.hz,
                fig.mflop_per_step,
                fig.gflop_per_sec,
                100.0 * fig.fraction_of_gemm_peak,
                peak_gflops,
                fig.peak_rss_mb.map_or("?".into(), |m| format!("{m:.1}")),
                fig.estimated_buffer_mb
            );
            Ok(())
        })();
    })?;
    printed?;
    if json {
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"gemm_peak": peaks, "cells": figures})
            )?
        );
    }
    Ok(())
}

fn record(a: RecordArgs) -> Result<()> {
    use lmbope::algo::agent::LoadedRun;
    use lmbope::eval::trained::{EvalConfig, NoObserver, evaluate_run};
    let run = LoadedRun::load(&a.run)?;
    let cfg = EvalConfig {
        episodes: a.episodes,
        threads: 1,
        max_steps: Some(a.max_steps),
        ..Default::default()
    };
    let dir = tempfile_dir()?;
    let (mut plain, mut recorded) = (f64::INFINITY, f64::INFINITY);
    let mut steps = 0;
    for r in 0..a.repeats.max(1) {
        let t = std::time::Instant::now();
        let s = evaluate_run(&run, &cfg, &NoObserver)?;
        plain = plain.min(t.elapsed().as_secs_f64());
        steps = s.episodes.iter().map(|e| e.steps).sum::<usize>();
        let t = std::time::Instant::now();
        let layout = lmbope_viz::Layout {
            figures: vec![],
            tables: vec![],
            cells: vec![lmbope_viz::CellTab::Recorded("bench".into())],
            summaries: vec![],
            timeline: None,
        };
        let rec = lmbope_viz::Recorder::create(
            &dir.join(format!("bench_{r}.rrd")),
            "lmbope-bench",
            &layout,
        )?;
        evaluate_run(&run, &cfg, &rec.cell("bench"))?;
        rec.log_pca("bench");
        rec.finish()?;
        recorded = recorded.min(t.elapsed().as_secs_f64());
    }
    let _ = std::fs::remove_dir_all(&dir);
    let overhead = 100.0 * (recorded - plain) / plain;
    let json = serde_json::json!({
        "run": a.run.display().to_string(),
        "steps": steps,
        "without_recorder_ms_per_step": 1e3 * plain / steps.max(1) as f64,
        "with_recorder_ms_per_step": 1e3 * recorded / steps.max(1) as f64,
        "overhead_percent": overhead,
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        outln!(
            "{} steps: {:.3} ms/step without the recorder, {:.3} with it ({overhead:+.1}%)",
            steps,
            1e3 * plain / steps.max(1) as f64,
            1e3 * recorded / steps.max(1) as f64
        );
    }
    Ok(())
}

/// A fresh folder under the system's temporary directory.
fn tempfile_dir() -> Result<std::path::PathBuf> {
    let d = std::env::temp_dir().join(format!("lmbope-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}
