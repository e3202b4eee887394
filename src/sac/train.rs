//! The SAC training loop on vectorised tasks, with periodic evaluation, actor snapshots, the
//! training episodes kept as datasets (medium-replay is made from them), and resumable
//! checkpoints.
//!
//! Run folder:
//! - `config.json`: the task and the resolved [`SacConfig`];
//! - `eval.jsonl`: one [`EvalRecord`] per evaluation;
//! - `actors/step_NNNNNNNN.safetensors`: the actor at each evaluation (shared SAC layout, with
//!   `train_steps` and `eval_return` metadata);
//! - `episodes/chunk_NNNNNNNN.hdf5`: training episodes finished since the previous
//!   checkpoint, in order; `episodes/partial_NNNNNNNN.hdf5`: the episodes still running at that
//!   checkpoint, cut there (their last step marked truncated);
//! - `checkpoint/`: the latest checkpoint, replaced atomically: networks and Adam states as
//!   burn records at full precision (what a resume loads), the same weights as safetensors
//!   (`actor.safetensors` in the shared layout, `critics.safetensors`, `target.safetensors`),
//!   the replay buffer (`replay.bin`, with its fill and write position), and the step counter
//!   and random-generator states (`state.json`).
//!
//! At every checkpoint the episodes still running end there (cut, their last step marked
//! truncated: a truncation, so the critics still bootstrap through it) and the copies start
//! new episodes from seeds the checkpoint records. A run that is killed therefore resumes from
//! its last checkpoint exactly as a run that was never stopped goes on (same machine).
//!
//! A checkpoint without its replay buffer (`replay.bin`: hundreds of MB at 1M transitions,
//! the one part too large for a repository) is a *portable* checkpoint: resumed from it, the
//! run first refills the buffer with `max(learning_starts, batch_size)` steps of the actor's
//! own sampled actions, without gradient steps, and then learns on. That run is not the one
//! that would have gone on with the buffer; `state.json` lists the steps where it happened
//! (`portable_resumes`), so that a retrain (medium-replay) can repeat them.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::Optimizer;
use burn::record::{BinFileRecorder, FullPrecisionSettings, Recorder};
use burn::tensor::backend::AutodiffBackend;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::{ReplayBuffer, SacConfig, SacLearner};
use crate::dataset::{
    Dataset, DatasetError, DatasetMeta, EpisodeData, ReadOptions, read_d4rl, write_d4rl,
};
use crate::policy::SacActor;
use crate::task::{Task, TaskError, VecTask};

/// One evaluation of the deterministic policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// Environment steps so far.
    pub step: usize,
    /// Mean return over the evaluation episodes.
    pub mean_return: f64,
    /// Standard deviation of the returns.
    pub std_return: f64,
    /// Normalised score of the mean return.
    pub normalized_score: f64,
    /// Seconds since the run started (this process).
    pub wall_secs: f64,
    /// Environment steps per second since the last evaluation.
    pub steps_per_sec: f64,
    /// The actor snapshot file.
    pub actor: String,
}

/// What a training run left.
#[derive(Debug, Clone)]
pub struct SacRun {
    /// The run folder.
    pub dir: PathBuf,
    /// Every evaluation, in order.
    pub evals: Vec<EvalRecord>,
}

/// Errors of a SAC run.
#[derive(Debug, thiserror::Error)]
pub enum SacRunError {
    /// Settings outside their ranges.
    #[error("SAC config: {0}")]
    Settings(crate::validation::InvalidSettings),
    /// A folder that holds another run.
    #[error("SAC config: {0}")]
    Config(String),
    /// The task failed.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// Writing or reading episode files failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Checkpoint I/O failed.
    #[error("{path}: {detail}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        detail: String,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> SacRunError {
    SacRunError::Io {
        path: path.display().to_string(),
        detail: e.to_string(),
    }
}

/// Counters and generators saved in `checkpoint/state.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    step: usize,
    episodes_started: u64,
    rng: Pcg64Mcg,
    learner_rng: Pcg64Mcg,
    last_chunk_step: usize,
    /// The seed each copy's current episode started from (every episode is at its first
    /// step at a checkpoint); empty in checkpoints written before episodes were cut there.
    #[serde(default)]
    episode_seeds: Vec<u64>,
    /// No gradient steps before this step: the buffer refills after a portable resume.
    #[serde(default)]
    refill_until: usize,
    /// Steps at which the run resumed from a portable checkpoint (no replay buffer).
    #[serde(default)]
    portable_resumes: Vec<usize>,
    /// The folder holds every training episode from this step on (`episodes/`); a run
    /// restored from a kept part on another machine has none from before its restore.
    #[serde(default)]
    episodes_from: usize,
}

/// What a run folder's checkpoint says of where the run stands.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointInfo {
    /// Environment steps done.
    pub step: usize,
    /// Steps at which the run resumed from a portable checkpoint (no replay buffer).
    pub portable_resumes: Vec<usize>,
    /// The folder's `episodes/` holds every training episode from this step on.
    pub episodes_from: usize,
}

/// The checkpoint of the SAC run in `dir`, if it has one.
pub fn checkpoint_info(dir: &Path) -> Result<Option<CheckpointInfo>, SacRunError> {
    let p = dir.join("checkpoint").join("state.json");
    if !p.exists() {
        return Ok(None);
    }
    let s: State = serde_json::from_str(&std::fs::read_to_string(&p).map_err(|e| io_err(&p, e))?)
        .map_err(|e| io_err(&p, e))?;
    Ok(Some(CheckpointInfo {
        step: s.step,
        portable_resumes: s.portable_resumes,
        episodes_from: s.episodes_from,
    }))
}

/// Marks the checkpoint of the run in `dir` as carried over from another machine: its
/// `episodes/` holds the training episodes from the checkpoint's step on only.
pub fn mark_carried_over(dir: &Path) -> Result<usize, SacRunError> {
    let p = dir.join("checkpoint").join("state.json");
    let mut s: State =
        serde_json::from_str(&std::fs::read_to_string(&p).map_err(|e| io_err(&p, e))?)
            .map_err(|e| io_err(&p, e))?;
    s.episodes_from = s.step;
    let text = serde_json::to_string_pretty(&s).map_err(|e| io_err(&p, e))?;
    crate::atomic_file::write(&p, text.as_bytes()).map_err(|e| io_err(&p, e))?;
    Ok(s.step)
}

/// Trains SAC in `dir` up to `until` steps as a run that resumed from portable checkpoints at
/// `resumes` did: up to each such step with the buffer, then on from there without it. On the
/// same kind of machine this repeats that run's training episodes exactly (medium-replay of a
/// run carried over from another machine).
pub fn train_sac_repeating<B: AutodiffBackend>(
    task: &str,
    cfg: &SacConfig,
    resumes: &[usize],
    until: usize,
    dir: &Path,
    device: &B::Device,
    on_event: &mut dyn FnMut(TrainEvent),
) -> Result<SacRun, SacRunError> {
    for &r in resumes.iter().filter(|&&r| r < until) {
        let at_r = SacConfig {
            total_steps: r,
            ..cfg.clone()
        };
        train_sac::<B>(task, &at_r, dir, device, on_event)?;
        let info = checkpoint_info(dir)?;
        if info.is_some_and(|i| i.step == r && !i.portable_resumes.contains(&r)) {
            let replay = dir.join("checkpoint").join("replay.bin");
            std::fs::remove_file(&replay).map_err(|e| io_err(&replay, e))?;
        }
    }
    let last = SacConfig {
        total_steps: until,
        ..cfg.clone()
    };
    train_sac::<B>(task, &last, dir, device, on_event)
}

/// The run's `config.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunConfig {
    task: String,
    sac: SacConfig,
    library_version: String,
}

/// Progress events for a display.
#[derive(Debug, Clone)]
pub enum TrainEvent {
    /// Environment steps so far (sent every few hundred steps).
    Step(usize),
    /// An evaluation finished.
    Eval(EvalRecord),
    /// Resumed from a checkpoint at this step.
    Resumed(usize),
    /// Resumed from a portable checkpoint (no replay buffer) at this step: the buffer refills
    /// with the actor's own actions until the second step, then learning goes on.
    ResumedWithoutReplay(usize, usize),
    /// A checkpoint was written at this step.
    Checkpoint(usize),
}

type Recorder_ = BinFileRecorder<FullPrecisionSettings>;

/// Trains SAC on `task` in `dir` (resuming when `dir` holds a checkpoint of the same task and
/// settings), reporting progress to `on_event`.
pub fn train_sac<B: AutodiffBackend>(
    task: &str,
    cfg: &SacConfig,
    dir: &Path,
    device: &B::Device,
    on_event: &mut dyn FnMut(TrainEvent),
) -> Result<SacRun, SacRunError> {
    {
        let mut c = crate::validation::Checker::new();
        c.section("sac", cfg);
        c.finish().map_err(SacRunError::Settings)?;
    }
    crate::nn::flush_denormals_on_this_thread();
    for sub in ["actors", "episodes"] {
        std::fs::create_dir_all(dir.join(sub)).map_err(|e| io_err(dir, e))?;
    }
    record_run_config(task, cfg, dir, on_event)?;

    let mut envs = VecTask::new(task, cfg.num_envs, cfg.env_threads)?;
    let spec = envs.spec().clone();
    let (d, a) = (spec.obs_dim, spec.act_dim);
    let mut learner = SacLearner::<B>::new(cfg, d, a, device);
    let mut buffer = ReplayBuffer::new(cfg.buffer_size, d, a);
    let mut state = State {
        step: 0,
        episodes_started: 0,
        rng: Pcg64Mcg::seed_from_u64(cfg.seed ^ 0x5eed),
        learner_rng: learner.rng.clone(),
        last_chunk_step: 0,
        episode_seeds: Vec::new(),
        refill_until: 0,
        portable_resumes: Vec::new(),
        episodes_from: 0,
    };
    let mut finished = Dataset::new(d, a, episode_meta(task));
    let ckpt = dir.join("checkpoint");
    if ckpt.join("state.json").exists() {
        state = resume(
            dir,
            cfg,
            &mut learner,
            &mut buffer,
            device,
            &mut finished,
            on_event,
        )?;
    }
    let evals_path = dir.join("eval.jsonl");
    let mut evals = read_evals(&evals_path)?;
    if evals.iter().any(|e| e.step > state.step) {
        // Evaluations a killed run logged after its last checkpoint are made again.
        evals.retain(|e| e.step <= state.step);
        write_evals(&evals_path, &evals)?;
    }

    let n = cfg.num_envs;
    let mut eval_envs = VecTask::new(task, cfg.eval_episodes, cfg.env_threads)?;
    if state.episode_seeds.len() != n {
        state.episode_seeds = (0..n).map(|_| next_seed(cfg, &mut state)).collect();
    }
    let obs = envs.reset(&state.episode_seeds)?;
    let mut running: Vec<EpisodeData> = vec![EpisodeData::default(); n];
    for (r, o) in running.iter_mut().zip(&obs) {
        r.observations.extend(o.iter().map(|&x| x as f32));
    }
    let mut collect = Collecting {
        obs,
        running,
        finished,
    };
    let start = Instant::now();
    let mut last_eval = (Instant::now(), state.step);
    while state.step < cfg.total_steps {
        let flat: Vec<f32> = collect.obs.iter().flatten().map(|&x| x as f32).collect();
        let actions = collect_actions(&mut learner, &mut state, cfg, &spec, &flat, n);
        step_envs(
            &mut envs,
            &actions,
            cfg,
            &mut state,
            &mut collect,
            &mut buffer,
        )?;
        state.step += n;
        if state.step >= cfg.learning_starts && state.step > state.refill_until {
            for _ in 0..n {
                let batch = buffer.sample(cfg.batch_size, &mut state.rng);
                learner.update(&batch);
            }
        }
        if state.step % 500 < n {
            on_event(TrainEvent::Step(state.step));
        }
        if state.step % cfg.eval_every < n {
            let rec = evaluate(&learner, &mut eval_envs, state.step, dir, start, last_eval)?;
            last_eval = (Instant::now(), state.step);
            append_eval(&dir.join("eval.jsonl"), &rec)?;
            on_event(TrainEvent::Eval(rec.clone()));
            evals.push(rec);
        }
        if state.step % cfg.checkpoint_every < n || state.step >= cfg.total_steps {
            write_chunk(&mut envs, cfg, &mut state, &mut collect, dir, task)?;
            state.learner_rng = learner.rng.clone();
            save_checkpoint(&ckpt, &learner, &buffer, &state)?;
            on_event(TrainEvent::Checkpoint(state.step));
        }
    }
    Ok(SacRun {
        dir: dir.to_path_buf(),
        evals,
    })
}

/// What the training envs are collecting: each env's current observation and running
/// episode, and the episodes finished since the last checkpoint.
struct Collecting {
    obs: Vec<Vec<f64>>,
    running: Vec<EpisodeData>,
    finished: Dataset,
}

/// One step of every env: each transition into the replay buffer and its env's running
/// episode; an episode that ends moves to the finished ones and its env starts the next.
fn step_envs(
    envs: &mut VecTask,
    actions: &[Vec<f64>],
    cfg: &SacConfig,
    state: &mut State,
    c: &mut Collecting,
    buffer: &mut ReplayBuffer,
) -> Result<(), SacRunError> {
    let results = envs.step(actions);
    for (i, r) in results.into_iter().enumerate() {
        let s = r?;
        let o32: Vec<f32> = c.obs[i].iter().map(|&x| x as f32).collect();
        let a32: Vec<f32> = actions[i].iter().map(|&x| x as f32).collect();
        let n32: Vec<f32> = s.obs.iter().map(|&x| x as f32).collect();
        buffer.push(&o32, &a32, s.reward as f32, &n32, s.terminated);
        let ep = &mut c.running[i];
        ep.observations.extend_from_slice(&n32);
        ep.actions.extend_from_slice(&a32);
        ep.rewards.push(s.reward as f32);
        ep.terminations.push(s.terminated);
        ep.truncations.push(s.truncated && !s.terminated);
        c.obs[i] = s.obs;
        if s.terminated || s.truncated {
            let done = std::mem::take(ep);
            c.finished.push_episode(done, "training episode")?;
            c.obs[i] = next_episode(i, cfg, state, envs, &mut c.running[i])?;
        }
    }
    Ok(())
}

/// At a checkpoint: the running episodes cut where they are, and every episode finished since
/// the last checkpoint written as one D4RL chunk.
fn write_chunk(
    envs: &mut VecTask,
    cfg: &SacConfig,
    state: &mut State,
    c: &mut Collecting,
    dir: &Path,
    task: &str,
) -> Result<(), SacRunError> {
    cut_episodes(
        cfg,
        state,
        envs,
        &mut c.running,
        &mut c.obs,
        &mut c.finished,
    )?;
    if c.finished.num_episodes() > 0 {
        let chunk = dir
            .join("episodes")
            .join(format!("chunk_{:08}.hdf5", state.step));
        write_d4rl(&c.finished, &chunk)?;
    }
    c.finished = Dataset::new(envs.spec().obs_dim, envs.spec().act_dim, episode_meta(task));
    state.last_chunk_step = state.step;
    Ok(())
}

/// Writes the run's settings to `dir/config.json`, after checking that a run already there is
/// the same one (its task, and settings it may continue with).
fn record_run_config(
    task: &str,
    cfg: &SacConfig,
    dir: &Path,
    on_event: &mut dyn FnMut(TrainEvent),
) -> Result<(), SacRunError> {
    let run_cfg = RunConfig {
        task: task.to_string(),
        sac: cfg.clone(),
        library_version: env!("CARGO_PKG_VERSION").into(),
    };
    let cfg_path = dir.join("config.json");
    let mut old_sac = None;
    if cfg_path.exists() {
        let old: RunConfig = serde_json::from_str(
            &std::fs::read_to_string(&cfg_path).map_err(|e| io_err(&cfg_path, e))?,
        )
        .map_err(|e| io_err(&cfg_path, e))?;
        if old.task != run_cfg.task || !run_cfg.sac.continues(&old.sac) {
            return Err(SacRunError::Config(format!(
                "{} holds a run of task {} with other settings; use another folder or the same settings",
                dir.display(),
                old.task
            )));
        }
        old_sac = Some(old.sac);
        if !dir.join("checkpoint").join("state.json").exists() {
            // Killed before its first checkpoint: a fresh start, the same seeded run.
            on_event(TrainEvent::Resumed(0));
        }
    }
    if old_sac.as_ref() != Some(&run_cfg.sac) {
        // A new run, or one going on with other threads or step budget: record its settings.
        let text = serde_json::to_string_pretty(&run_cfg).map_err(|e| io_err(&cfg_path, e))?;
        crate::algo::checkpoint::write_atomic(&cfg_path, text.as_bytes())
            .map_err(|e| SacRunError::Config(e.to_string()))?;
    }

    Ok(())
}

/// The state of the checkpoint in `dir/checkpoint`, loaded into `learner` and `buffer`; the
/// episodes a checkpoint written before cuts recorded go into `finished`.
#[allow(clippy::too_many_arguments)]
fn resume<B: AutodiffBackend>(
    dir: &Path,
    cfg: &SacConfig,
    learner: &mut SacLearner<B>,
    buffer: &mut ReplayBuffer,
    device: &B::Device,
    finished: &mut Dataset,
    on_event: &mut dyn FnMut(TrainEvent),
) -> Result<State, SacRunError> {
    let ckpt = dir.join("checkpoint");
    let (mut state, with_replay) = load_checkpoint(&ckpt, learner, buffer, device)?;
    // Checkpoints written before episodes were cut there: the episodes that were running
    // enter the record cut.
    let partial = dir
        .join("episodes")
        .join(format!("partial_{:08}.hdf5", state.step));
    if partial.exists() {
        finished.extend(&read_d4rl(&partial, ReadOptions::default())?)?;
    }
    if with_replay {
        on_event(TrainEvent::Resumed(state.step));
    } else {
        if state.portable_resumes.last() != Some(&state.step) {
            state.portable_resumes.push(state.step);
            state.refill_until = state.step + cfg.learning_starts.max(cfg.batch_size);
        }
        on_event(TrainEvent::ResumedWithoutReplay(
            state.step,
            state.refill_until,
        ));
    }
    Ok(state)
}

/// The actions of the `n` environments: uniform random before `learning_starts`, then
/// sampled from the actor.
fn collect_actions<B: AutodiffBackend>(
    learner: &mut SacLearner<B>,
    state: &mut State,
    cfg: &SacConfig,
    spec: &crate::task::TaskSpec,
    flat: &[f32],
    n: usize,
) -> Vec<Vec<f64>> {
    let a = spec.act_dim;
    if state.step < cfg.learning_starts {
        (0..n)
            .map(|_| {
                (0..a)
                    .map(|j| {
                        state
                            .rng
                            .random_range(spec.action_low[j]..=spec.action_high[j])
                    })
                    .collect()
            })
            .collect()
    } else {
        let act = learner.act_sample(flat, n);
        act.chunks(a)
            .map(|c| c.iter().map(|&x| x as f64).collect())
            .collect()
    }
}

fn episode_meta(task: &str) -> DatasetMeta {
    DatasetMeta {
        task: Some(task.to_string()),
        policy: Some("sac replay buffer".into()),
        ..Default::default()
    }
}

/// Ends the episodes still running at a checkpoint (see the module's docs) into `finished`;
/// a copy whose episode has just begun keeps it, so no seed is drawn twice.
fn cut_episodes(
    cfg: &SacConfig,
    state: &mut State,
    envs: &mut VecTask,
    running: &mut [EpisodeData],
    obs: &mut [Vec<f64>],
    finished: &mut Dataset,
) -> Result<(), SacRunError> {
    for i in 0..running.len() {
        if running[i].rewards.is_empty() {
            continue;
        }
        let mut done = std::mem::take(&mut running[i]);
        let last = done.rewards.len() - 1;
        done.truncations[last] = true;
        finished.push_episode(done, "training episode cut at a checkpoint")?;
        obs[i] = next_episode(i, cfg, state, envs, &mut running[i])?;
    }
    Ok(())
}

/// Starts copy `i`'s next episode from the next seed (recorded for a checkpoint) into the
/// empty `running` record, returning its first observation.
fn next_episode(
    i: usize,
    cfg: &SacConfig,
    state: &mut State,
    envs: &mut VecTask,
    running: &mut EpisodeData,
) -> Result<Vec<f64>, SacRunError> {
    let seed = next_seed(cfg, state);
    state.episode_seeds[i] = seed;
    let obs = envs.get_mut(i).reset(seed)?;
    running.observations.extend(obs.iter().map(|&x| x as f32));
    Ok(obs)
}

fn next_seed(cfg: &SacConfig, state: &mut State) -> u64 {
    state.episodes_started += 1;
    cfg.seed
        .wrapping_mul(1_000_003)
        .wrapping_add(state.episodes_started)
}

/// Mean deterministic return over the evaluation copies (fixed seeds, so evaluations compare).
fn evaluate<B: AutodiffBackend>(
    learner: &SacLearner<B>,
    envs: &mut VecTask,
    step: usize,
    dir: &Path,
    start: Instant,
    last: (Instant, usize),
) -> Result<EvalRecord, SacRunError> {
    let k = envs.len();
    let spec = envs.spec().clone();
    let seeds: Vec<u64> = (0..k as u64).map(|i| 1_000_000_000 + i).collect();
    let mut obs = envs.reset(&seeds)?;
    let mut returns = vec![0.0; k];
    let mut live = vec![true; k];
    while live.iter().any(|&l| l) {
        let flat: Vec<f32> = obs.iter().flatten().map(|&x| x as f32).collect();
        let act = learner.act_deterministic(&flat, k);
        let actions: Vec<Vec<f64>> = act
            .chunks(spec.act_dim)
            .map(|c| c.iter().map(|&x| x as f64).collect())
            .collect();
        for (i, r) in envs.step(&actions).into_iter().enumerate() {
            if !live[i] {
                continue;
            }
            let s = r?;
            returns[i] += s.reward;
            live[i] = !(s.terminated || s.truncated);
            obs[i] = s.obs;
        }
    }
    let mean = returns.iter().sum::<f64>() / k as f64;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / k as f64).sqrt();
    let mut actor: SacActor = learner.actor.to_sac_actor(learner_range(learner));
    for (key, v) in [
        ("env_id", spec.reference.clone()),
        ("task", spec.name.clone()),
        ("train_steps", step.to_string()),
        ("eval_return", format!("{mean:.3}")),
    ] {
        actor.metadata.insert(key.to_string(), v);
    }
    let path = dir
        .join("actors")
        .join(format!("step_{step:08}.safetensors"));
    actor.save(&path).map_err(|e| io_err(&path, e))?;
    let secs = last.0.elapsed().as_secs_f64().max(1e-9);
    Ok(EvalRecord {
        step,
        mean_return: mean,
        std_return: std,
        normalized_score: spec.normalized_score(mean),
        wall_secs: start.elapsed().as_secs_f64(),
        steps_per_sec: (step - last.1) as f64 / secs,
        actor: path.display().to_string(),
    })
}

fn learner_range<B: AutodiffBackend>(l: &SacLearner<B>) -> (f64, f64) {
    l.log_std_range()
}

fn append_eval(path: &Path, rec: &EvalRecord) -> Result<(), SacRunError> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| io_err(path, e))?;
    writeln!(
        f,
        "{}",
        serde_json::to_string(rec).map_err(|e| io_err(path, e))?
    )
    .map_err(|e| io_err(path, e))
}

/// Replaces `eval.jsonl` with `evals` (written under a temporary name, then renamed).
pub fn write_evals(path: &Path, evals: &[EvalRecord]) -> Result<(), SacRunError> {
    let mut text = String::new();
    for e in evals {
        text.push_str(&serde_json::to_string(e).map_err(|x| io_err(path, x))?);
        text.push('\n');
    }
    crate::atomic_file::write(path, text.as_bytes()).map_err(|x| io_err(path, x))
}

/// The evaluations logged so far in `eval.jsonl` (none if absent).
pub fn read_evals(path: &Path) -> Result<Vec<EvalRecord>, SacRunError> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    // A line cut by a kill is ignored; every earlier line is whole.
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

fn save_checkpoint<B: AutodiffBackend>(
    ckpt: &Path,
    l: &SacLearner<B>,
    buffer: &ReplayBuffer,
    state: &State,
) -> Result<(), SacRunError> {
    let tmp = ckpt.with_file_name("checkpoint.tmp");
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
    let rec = Recorder_::new();
    let e = |p: &Path, err: burn::record::RecorderError| io_err(p, err);
    l.actor
        .clone()
        .save_file(tmp.join("actor"), &rec)
        .map_err(|x| e(&tmp, x))?;
    l.critics
        .clone()
        .save_file(tmp.join("critics"), &rec)
        .map_err(|x| e(&tmp, x))?;
    l.target
        .clone()
        .save_file(tmp.join("target"), &rec)
        .map_err(|x| e(&tmp, x))?;
    l.temperature
        .clone()
        .save_file(tmp.join("temperature"), &rec)
        .map_err(|x| e(&tmp, x))?;
    Recorder::<B>::record(&rec, l.actor_opt.to_record(), tmp.join("actor_opt"))
        .map_err(|x| e(&tmp, x))?;
    Recorder::<B>::record(&rec, l.q1_opt.to_record(), tmp.join("q1_opt"))
        .map_err(|x| e(&tmp, x))?;
    Recorder::<B>::record(&rec, l.q2_opt.to_record(), tmp.join("q2_opt"))
        .map_err(|x| e(&tmp, x))?;
    Recorder::<B>::record(&rec, l.alpha_opt.to_record(), tmp.join("alpha_opt"))
        .map_err(|x| e(&tmp, x))?;
    buffer
        .save(&tmp.join("replay.bin"))
        .map_err(|x| io_err(&tmp, x))?;
    let s = serde_json::to_string_pretty(state).map_err(|x| io_err(&tmp, x))?;
    std::fs::write(tmp.join("state.json"), s).map_err(|x| io_err(&tmp, x))?;
    let old = ckpt.with_file_name("checkpoint.old");
    let _ = std::fs::remove_dir_all(&old);
    if ckpt.exists() {
        std::fs::rename(ckpt, &old).map_err(|x| io_err(ckpt, x))?;
    }
    std::fs::rename(&tmp, ckpt).map_err(|x| io_err(ckpt, x))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Loads a checkpoint into `l` and `buffer`; the flag says whether it held its replay buffer
/// (a portable checkpoint does not, and `buffer` stays empty).
fn load_checkpoint<B: AutodiffBackend>(
    ckpt: &Path,
    l: &mut SacLearner<B>,
    buffer: &mut ReplayBuffer,
    device: &B::Device,
) -> Result<(State, bool), SacRunError> {
    let rec = Recorder_::new();
    let e = |err: burn::record::RecorderError| io_err(ckpt, err);
    l.actor = l
        .actor
        .clone()
        .load_file(ckpt.join("actor"), &rec, device)
        .map_err(e)?;
    l.critics = l
        .critics
        .clone()
        .load_file(ckpt.join("critics"), &rec, device)
        .map_err(e)?;
    l.target = l
        .target
        .clone()
        .load_file(ckpt.join("target"), &rec, device)
        .map_err(e)?;
    l.temperature = l
        .temperature
        .clone()
        .load_file(ckpt.join("temperature"), &rec, device)
        .map_err(e)?;
    l.actor_opt = l
        .actor_opt
        .clone()
        .load_record(Recorder::<B>::load(&rec, ckpt.join("actor_opt"), device).map_err(e)?);
    l.q1_opt = l
        .q1_opt
        .clone()
        .load_record(Recorder::<B>::load(&rec, ckpt.join("q1_opt"), device).map_err(e)?);
    l.q2_opt = l
        .q2_opt
        .clone()
        .load_record(Recorder::<B>::load(&rec, ckpt.join("q2_opt"), device).map_err(e)?);
    l.alpha_opt = l
        .alpha_opt
        .clone()
        .load_record(Recorder::<B>::load(&rec, ckpt.join("alpha_opt"), device).map_err(e)?);
    let replay = ckpt.join("replay.bin");
    let with_replay = replay.exists();
    if with_replay {
        *buffer = ReplayBuffer::load(&replay).map_err(|x| io_err(&replay, x))?;
    }
    let p = ckpt.join("state.json");
    let state: State =
        serde_json::from_str(&std::fs::read_to_string(&p).map_err(|x| io_err(&p, x))?)
            .map_err(|x| io_err(&p, x))?;
    l.rng = state.learner_rng.clone();
    Ok((state, with_replay))
}
