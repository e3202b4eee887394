//! `lmbope bench ...`: speed figures, printed as a table or JSON.

use std::time::Instant;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use lmbope::policy::{Policy, UniformRandom};
use lmbope::task::{TASK_NAMES, Task, VecTask, make};
use serde::Serialize;

/// Benchmark subcommands.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Environment steps per second, one copy and vectorised, per task.
    Env(EnvArgs),
    /// SAC gradient steps per second (batch 256, 2x256 networks) and the whole training loop.
    Sac(SacArgs),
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
            println!(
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
        println!("{}", serde_json::to_string_pretty(&figures)?);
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
        let s = task.step(&policy.act(&obs))?;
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
            .collect();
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

fn sac(args: SacArgs) -> Result<()> {
    use lmbope::nn::TrainBackend;
    use lmbope::sac::{ReplayBuffer, SacConfig, SacLearner};
    use rand::SeedableRng;
    let mut task = make(&args.task)?;
    let spec = task.spec().clone();
    let cfg = SacConfig::default();
    let dev = Default::default();
    let mut learner = SacLearner::<TrainBackend>::new(&cfg, spec.obs_dim, spec.act_dim, &dev);
    let mut buffer = ReplayBuffer::new(20_000, spec.obs_dim, spec.act_dim);
    let mut policy = UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), 0);
    let mut obs = task.reset(0)?;
    let mut ep = 0;
    for _ in 0..10_000 {
        let a = policy.act(&obs);
        let s = task.step(&a)?;
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        buffer.push(&f(&obs), &f(&a), s.reward as f32, &f(&s.obs), s.terminated);
        obs = if s.terminated || s.truncated {
            ep += 1;
            task.reset(ep)?
        } else {
            s.obs
        };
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
    if args.json {
        println!(
            "{}",
            serde_json::json!({"task": args.task, "batch_size": cfg.batch_size, "hidden": cfg.hidden, "updates_per_sec": ups, "ms_per_update": 1e3 / ups, "ms_per_action": act_ms})
        );
    } else {
        println!(
            "SAC on {}: {:.1} gradient steps/s ({:.2} ms each), batch {}, hidden {:?}; acting {:.3} ms per step",
            args.task,
            ups,
            1e3 / ups,
            cfg.batch_size,
            cfg.hidden,
            act_ms
        );
    }
    Ok(())
}
