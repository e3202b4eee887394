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

/// One cell of `bench plan`.
#[derive(Serialize)]
struct PlanFigure {
    model: String,
    /// Dynamics heads.
    heads: usize,
    state_dim: usize,
    rollouts: usize,
    horizon: usize,
    k_q: usize,
    threads: usize,
    ms_per_step: f64,
    hz: f64,
    mflop_per_step: f64,
    gflop_per_sec: f64,
    fraction_of_gemm_peak: f64,
    /// The planner's buffer estimate ([`lmbope::planner::PlannerConfig::buffer_bytes`]), MiB.
    estimated_buffer_mb: f64,
    /// The process's resident memory when the cell started, MiB (None without /proc).
    rss_before_mb: Option<f64>,
    /// The process's peak resident memory during the cell, MiB: the peak is reset at the
    /// cell's start through /proc/self/clear_refs (None where Linux does not offer it).
    peak_rss_mb: Option<f64>,
}

/// A `/proc/self/status` field in MiB (`VmRSS`, `VmHWM`).
fn proc_status_mb(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resets the process's peak resident memory to its current value (Linux >= 4.0).
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn plan(args: PlanArgs) -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};

    use lmbope::dataset::ColumnStats;
    use lmbope::nn::DenseMlp;
    use lmbope::planner::models::{GaussianArm, LatentModel, ObservationModel, SacArm};
    use lmbope::planner::{ArmPolicy, DynamicsModel, Planner, PlannerConfig};
    use lmbope::task::TerminationRule;

    // Hopper's sizes; random weights (speed does not depend on them).
    let (obs, act, latent, k_q) = (11usize, 3usize, 9usize, 10usize);
    let counter = Arc::new(AtomicU64::new(0));
    let net = |dims: &[usize], seed: u64| {
        let mut m = DenseMlp::random(dims, seed);
        m.counter = Some(counter.clone());
        m
    };
    let stats = |d: usize| ColumnStats {
        mean: vec![0.0; d],
        std: vec![1.0; d],
    };
    let h = 256;
    // K heads with each rollout's reward the mean over them (the planner's default), so the
    // cost of an ensemble is measured as the planners pay it.
    let latent_model = |k: usize| LatentModel {
        obs_stats: stats(obs),
        reward_stats: stats(1),
        encoder: net(&[obs, h, h, latent], 1),
        decoder: net(&[latent, h, h, obs], 2),
        heads: (0..k)
            .map(|i| net(&[latent + act, h, h, latent + 1], 3 + 10 * i as u64))
            .collect(),
        residual: false,
        with_disagreement: false,
        mean_reward_over_heads: k > 1,
        parallel: true,
    };
    let obs_model = |k: usize| ObservationModel {
        obs_stats: stats(obs),
        delta_stats: stats(obs),
        reward_stats: stats(1),
        heads: (0..k)
            .map(|i| net(&[obs + act, h, h, obs + 1], 4 + 10 * i as u64))
            .collect(),
        with_disagreement: false,
        mean_reward_over_heads: k > 1,
        parallel: true,
    };
    let bc = |input: usize, uses_prev: bool, reads_obs: bool, seed: u64| GaussianArm {
        policies: vec![net(
            &[input + if uses_prev { act } else { 0 }, h, h, 2 * act],
            seed,
        )],
        critic: Some(net(&[input + act, h, h, 1], seed + 100)),
        k_q,
        sigma_m: 1.0,
        value_samples: k_q,
        uses_prev_action: uses_prev,
        reads_observations: reads_obs,
        low: vec![-1.0; act],
        high: vec![1.0; act],
        parallel: true,
    };
    let sac_arm = |critic_in: usize, seed: u64| {
        let mut arm = SacArm {
            trunk: net(&[obs, h, h], seed),
            heads: net(&[h, 2 * act], seed + 1),
            log_std_range: (-20.0, 2.0),
            critic: Some(net(&[critic_in + act, h, h, 1], seed + 2)),
            value_samples: k_q,
            parallel: true,
        };
        arm.trunk.layers.truncate(2);
        arm
    };
    let (bc_latent, bc_obs) = (bc(latent, false, false, 10), bc(obs, true, true, 20));
    let (ext_latent, ext_obs) = (sac_arm(latent, 30), sac_arm(obs, 40));

    // The practical peak: a 256x256 layer on 256 rows per thread (inputs, weights and outputs
    // stay in cache), the best of five rounds. The machine's clock is not visible from inside
    // its VM, so no theoretical peak is claimed.
    let peak = |threads: usize| -> Result<f64> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        let layer = DenseMlp::random(&[h, h], 99);
        let rows = 256 * threads;
        let x = vec![0.5f32; rows * h];
        let reps = 400 / threads;
        let mut best = 0.0f64;
        for _ in 0..5 {
            let t = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(pool.install(|| layer.forward_par(&x, rows, true)))?;
            }
            best = best.max(2.0 * (rows * h * h * reps) as f64 / t.elapsed().as_secs_f64() / 1e9);
        }
        Ok(best)
    };
    let peaks: Vec<(usize, f64)> = args
        .threads
        .iter()
        .map(|&t| Ok((t, peak(t)?)))
        .collect::<Result<_>>()?;

    let mut figures = Vec::new();
    /// A timed planner: its name, model and arms.
    type Timed<'a> = (String, Box<dyn DynamicsModel>, [&'a dyn ArmPolicy; 2]);
    let models: Vec<Timed<'_>> = args
        .heads
        .iter()
        .flat_map(|&k| {
            [
                (
                    format!("latent (L-MBOP-E) K={k}"),
                    Box::new(latent_model(k)) as Box<dyn DynamicsModel>,
                    [&bc_latent as &dyn ArmPolicy, &ext_latent],
                ),
                (
                    format!("observation (MBOP-E) K={k}"),
                    Box::new(obs_model(k)),
                    [&bc_obs, &ext_obs],
                ),
            ]
        })
        .collect();
    for (name, model, arms) in &models {
        let model = model.as_ref();
        for &n in &args.rollouts {
            for &hz in &args.horizons {
                for &(threads, peak_gflops) in &peaks {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()?;
                    let planner = Planner {
                        cfg: PlannerConfig {
                            rollouts: n,
                            horizon: hz,
                            ..Default::default()
                        },
                        model,
                        arms: arms.to_vec(),
                        termination: TerminationRule::Hopper,
                        reward_override: None,
                    };
                    let mut state = planner.start_episode(0);
                    let o = vec![0.1f32; obs];
                    let rss_before_mb = proc_status_mb("VmRSS:");
                    let can_reset = reset_peak_rss();
                    pool.install(|| planner.plan(&o, &mut state))?;
                    counter.store(0, Ordering::Relaxed);
                    let t = Instant::now();
                    for _ in 0..args.steps {
                        std::hint::black_box(pool.install(|| planner.plan(&o, &mut state)))?;
                    }
                    let secs = t.elapsed().as_secs_f64() / args.steps as f64;
                    let peak_rss_mb = can_reset.then(|| proc_status_mb("VmHWM:")).flatten();
                    let sizes = lmbope::planner::PlanSizes {
                        state_dim: model.state_dim(),
                        obs_dim: obs,
                        act_dim: act,
                        widest_layer: h,
                        rows_per_rollout: k_q,
                    };
                    let estimated_buffer_mb =
                        planner.cfg.buffer_bytes(&sizes) as f64 * threads as f64 / (1 << 20) as f64;
                    let flop = 2.0 * counter.load(Ordering::Relaxed) as f64 / args.steps as f64;
                    let gflops = flop / secs / 1e9;
                    let fig = PlanFigure {
                        model: name.clone(),
                        heads: model.heads(),
                        state_dim: model.state_dim(),
                        rollouts: n,
                        horizon: hz,
                        k_q,
                        threads,
                        ms_per_step: secs * 1e3,
                        hz: 1.0 / secs,
                        mflop_per_step: flop / 1e6,
                        gflop_per_sec: gflops,
                        fraction_of_gemm_peak: gflops / peak_gflops,
                        estimated_buffer_mb,
                        rss_before_mb,
                        peak_rss_mb,
                    };
                    if !args.json {
                        outln!(
                            "{:<28} N {:>5} H {:>3} thr {}: {:>8.2} ms/step {:>7.1} Hz {:>8.1} MFLOP {:>6.1} GFLOP/s ({:.0}% of GEMM peak {:.1}), peak RSS {} MiB (buffers est. {:.1} MiB)",
                            fig.model,
                            n,
                            hz,
                            threads,
                            fig.ms_per_step,
                            fig.hz,
                            fig.mflop_per_step,
                            gflops,
                            100.0 * fig.fraction_of_gemm_peak,
                            peak_gflops,
                            fig.peak_rss_mb.map_or("?".into(), |m| format!("{m:.1}")),
                            fig.estimated_buffer_mb
                        );
                    }
                    figures.push(fig);
                }
            }
        }
    }
    if args.json {
        let peaks: Vec<serde_json::Value> = peaks
            .iter()
            .map(|(t, g)| serde_json::json!({"threads": t, "gemm_gflop_per_sec": g}))
            .collect();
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
