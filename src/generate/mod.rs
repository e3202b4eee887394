//! `data generate`: D4RL's recipe on any task. Train SAC (evaluating the deterministic policy
//! every K steps and keeping each evaluated actor); expert = the best actor; medium = the first
//! actor whose return reaches a fraction (default 1/3) of the expert's; low and medium-expert
//! likewise (1/6, 0.8) for the extrinsic-quality ablation. Then the datasets: random (uniform
//! actions), medium and expert (each actor's own stochastic actions), medium-replay (SAC's
//! training episodes up to the medium checkpoint, in order, the last ones cut there), and
//! medium-expert (medium followed by expert). Each is a Minari-compatible folder under
//! `OUT/lmbope/`, so `MINARI_DATASETS_PATH=OUT` loads `lmbope/TASK-QUALITY-v0`.
//!
//! Every phase resumes: training from its checkpoint, and each output is written under a
//! temporary name and skipped when it exists. [`kept`] keeps the small part of a run (actors,
//! learning curve, a portable checkpoint) where a repository can hold it, so that a run can be
//! carried on from there on another machine.
//!
//! [`remake`] rebuilds the datasets of a kept generation (its `summary.json`, `generate.toml`
//! and `policies/`, small enough for the repository) on a machine that lost the run: the kept
//! actors collect random, medium and expert again, and SAC is trained again only as far as the
//! medium actor's step, whose replay is medium-replay. Everything is seeded, so the remade
//! datasets are the kept ones; the summary lists every figure that came out otherwise.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub mod card;
pub mod kept;

use crate::dataset::{
    Dataset, DatasetError, DatasetMeta, EpisodeData, MinariDescription, ReadOptions, read,
    read_d4rl, write_minari,
};
use crate::policy::{Policy, SacActor, SacPolicy, UniformRandom};
use crate::sac::{
    EvalRecord, SacConfig, SacRunError, TrainEvent, checkpoint_info, read_evals, train_sac,
    train_sac_repeating,
};
use crate::task::{ReferenceScores, Task, TaskError, TaskFamily, VecTask};

/// Settings of `data generate` (TOML section `[generate]`; SAC's in `[sac]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateConfig {
    /// Transitions per dataset (random, medium, expert; medium-expert has twice as many).
    /// Default 1000000, as D4RL.
    pub size: usize,
    /// medium = first actor reaching this fraction of the way to the expert's return, from 0
    /// (gymnasium; the worst evaluation if negative) or from the random policy's return (DMC).
    /// Default 1/3.
    pub medium_fraction: f64,
    /// Per task, a normalised score the medium actor is picked by instead: the first
    /// evaluation reaching it (D4RL v2's medium datasets sit at other fractions of their
    /// experts than D4RL's stated third: walker2d's at 58%). Tasks not listed use
    /// `medium_fraction`. Default none.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub medium_score: std::collections::BTreeMap<String, f64>,
    /// low = first actor reaching this fraction. Default 1/6.
    pub low_fraction: f64,
    /// medium-expert actor = first actor reaching this fraction. Default 0.8.
    pub medium_expert_fraction: f64,
    /// Task copies stepped in parallel while collecting. Default 8.
    pub collect_envs: usize,
    /// Threads for collecting (0: one per core). Default 0.
    pub threads: usize,
    /// Seed of the collection episodes. Default 0.
    pub seed: u64,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        Self {
            size: 1_000_000,
            medium_fraction: 1.0 / 3.0,
            medium_score: std::collections::BTreeMap::new(),
            low_fraction: 1.0 / 6.0,
            medium_expert_fraction: 0.8,
            collect_envs: 8,
            threads: 0,
            seed: 0,
        }
    }
}

/// The TOML file of `data generate --config`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateFile {
    /// SAC settings.
    pub sac: SacConfig,
    /// Generation settings.
    pub generate: GenerateConfig,
}

/// An actor kept for a quality.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorChoice {
    /// low, medium, medium-expert, expert.
    pub quality: String,
    /// Training step of the snapshot.
    pub train_steps: usize,
    /// Its measured deterministic return (mean over the evaluation episodes).
    pub eval_return: f64,
    /// Normalised score of that return.
    pub normalized_score: f64,
    /// Where it is saved (shared SAC actor layout).
    pub file: String,
    /// Mean deterministic return measured again after training, on the episodes logged to
    /// `episode_logs` (other seeds than SAC's evaluations).
    pub measured_return: f64,
    /// Folder of MCAP logs of those episodes.
    pub episode_logs: String,
}

/// One dataset made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMade {
    /// random, medium, medium-replay, medium-expert, expert.
    pub quality: String,
    /// Minari id (`lmbope/hopper-medium-v0`).
    pub dataset_id: String,
    /// Folder.
    pub path: String,
    /// Episodes.
    pub episodes: usize,
    /// Transitions.
    pub transitions: usize,
    /// Mean episode return.
    pub return_mean: f64,
    /// Mean normalised score.
    pub normalized_return_mean: f64,
}

/// `summary.json`: what was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateSummary {
    /// Task.
    pub task: String,
    /// SAC environment steps.
    pub sac_steps: usize,
    /// The evaluation curve.
    pub learning_curve: Vec<(usize, f64)>,
    /// Actors kept.
    pub actors: Vec<ActorChoice>,
    /// Datasets made.
    pub datasets: Vec<DatasetMade>,
    /// Reference scores written into the datasets.
    pub reference_scores: ReferenceScores,
    /// Set when the datasets were remade from a kept generation ([`remake`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remade_from: Option<RemadeFrom>,
    /// Steps at which SAC went on from a portable checkpoint (no replay buffer: the run was
    /// carried over to another machine); a retrain repeats them. Empty for a run that kept
    /// its buffer throughout.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub portable_resumes: Vec<usize>,
}

/// Where a remade generation came from, and how closely it matches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemadeFrom {
    /// The kept generation's folder.
    pub kept: String,
    /// SAC steps trained again (up to the medium actor, for medium-replay).
    pub sac_steps_retrained: usize,
    /// Every figure of the remake that differs from the kept summary's (evaluations on the
    /// learning curve, actors' re-measured returns, datasets' sizes and returns, the reference
    /// scores); empty when the remake is the kept generation.
    pub differences: Vec<String>,
}

/// Errors of generation.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// SAC failed.
    #[error(transparent)]
    Sac(#[from] SacRunError),
    /// A dataset failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The task failed.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// Anything else, said plainly.
    #[error("{0}")]
    Other(String),
}

/// Progress of generation, for a display.
#[derive(Debug, Clone)]
pub enum GenerateEvent {
    /// From SAC training.
    Train(TrainEvent),
    /// A dataset is being collected: (quality, transitions so far, target).
    Collect(String, usize, usize),
    /// A phase's output already existed and was kept.
    Skipped(String),
}

/// Runs the whole recipe into `out`.
pub fn generate<B: burn::tensor::backend::AutodiffBackend>(
    task: &str,
    file: &GenerateFile,
    out: &Path,
    device: &B::Device,
    on_event: &mut dyn FnMut(GenerateEvent),
) -> Result<GenerateSummary, GenerateError> {
    check_settings(&file.generate)?;
    let sac_dir = out.join("sac");
    let run = train_sac::<B>(task, &file.sac, &sac_dir, device, &mut |e| {
        on_event(GenerateEvent::Train(e))
    })?;
    let evals = if run.evals.is_empty() {
        read_evals(&sac_dir.join("eval.jsonl"))?
    } else {
        run.evals
    };
    if evals.is_empty() {
        return Err(GenerateError::Other(format!(
            "SAC made no evaluation in {} steps (eval_every = {})",
            file.sac.total_steps, file.sac.eval_every
        )));
    }
    let spec = crate::task::spec(task)?;
    let floor = return_floor(&spec, &evals);
    let medium_score = file.generate.medium_score.get(task).copied();
    let mut actors = choose_actors(&evals, &file.generate, floor, medium_score, out)?;
    measure_actors(task, &mut actors, file.sac.eval_episodes, out)?;
    let info = checkpoint_info(&sac_dir)?;
    let portable_resumes = info
        .as_ref()
        .map(|i| i.portable_resumes.clone())
        .unwrap_or_default();
    let medium_step = actors
        .iter()
        .find(|a| a.quality == "medium")
        .map_or(0, |a| a.train_steps);
    let replay_dir = match &info {
        // Carried over from another machine: the training episodes before the restore stayed
        // there, so medium-replay comes from SAC trained again up to the medium actor.
        Some(i) if i.episodes_from > 0 && !medium_replay_made(out, task) => {
            let dir = out.join("sac-replay");
            let until = medium_step / file.sac.checkpoint_every * file.sac.checkpoint_every;
            train_sac_repeating::<B>(
                task,
                &file.sac,
                &portable_resumes,
                until,
                &dir,
                device,
                &mut |e| on_event(GenerateEvent::Train(e)),
            )?;
            dir
        }
        _ => sac_dir.clone(),
    };
    let summary = GenerateSummary {
        task: task.to_string(),
        sac_steps: file.sac.total_steps,
        learning_curve: evals.iter().map(|e| (e.step, e.mean_return)).collect(),
        reference_scores: reference_scores(task, &spec, &actors),
        actors,
        datasets: Vec::new(),
        remade_from: None,
        portable_resumes,
    };
    let summary = make_datasets(
        task,
        &file.generate,
        &spec,
        summary,
        &replay_dir,
        out,
        on_event,
    )?;
    write_summary(&summary, out)?;
    Ok(summary)
}

/// Remakes a kept generation into `out`: `kept/summary.json` names the actors
/// (`kept/policies/sac-QUALITY.safetensors`) and the learning curve; `file` must hold the
/// settings the kept run was made with (its `generate.toml`). SAC trains only up to the last
/// checkpoint at or before the medium actor's step (medium-replay is its replay up to there);
/// the rest is collection. Differences from the kept figures are listed in the summary's
/// `remade_from`, not refused: a machine whose arithmetic differs gives a close, not an equal,
/// replay.
pub fn remake<B: burn::tensor::backend::AutodiffBackend>(
    task: &str,
    file: &GenerateFile,
    kept: &Path,
    out: &Path,
    device: &B::Device,
    on_event: &mut dyn FnMut(GenerateEvent),
) -> Result<GenerateSummary, GenerateError> {
    check_settings(&file.generate)?;
    let kept_path = kept.join("summary.json");
    let old = read_kept_summary(&kept_path, task)?;
    let medium_step = old
        .actors
        .iter()
        .find(|a| a.quality == "medium")
        .map(|a| a.train_steps)
        .ok_or_else(|| {
            GenerateError::Other(format!(
                "{}: actors: expected a medium actor",
                kept_path.display()
            ))
        })?;
    let mut sac = file.sac.clone();
    sac.total_steps = medium_step / sac.checkpoint_every * sac.checkpoint_every;
    let sac_dir = out.join("sac");
    let run = train_sac_repeating::<B>(
        task,
        &sac,
        &old.portable_resumes,
        sac.total_steps,
        &sac_dir,
        device,
        &mut |e| on_event(GenerateEvent::Train(e)),
    )?;
    let mut differences = Vec::new();
    for e in run.evals.iter().filter(|e| e.step <= sac.total_steps) {
        match old.learning_curve.iter().find(|(s, _)| *s == e.step) {
            Some(&(_, r)) if same(r, e.mean_return) => {}
            Some(&(_, r)) => differences.push(format!(
                "evaluation at step {}: {} (kept {r})",
                e.step, e.mean_return
            )),
            None => differences.push(format!(
                "evaluation at step {}: not on the kept curve",
                e.step
            )),
        }
    }
    let mut actors = copy_kept_actors(&old, kept, out)?;
    measure_actors(task, &mut actors, file.sac.eval_episodes, out)?;
    for (a, k) in actors.iter().zip(&old.actors) {
        if !same(a.measured_return, k.measured_return) {
            differences.push(format!(
                "actor {}: re-measured return {} (kept {})",
                a.quality, a.measured_return, k.measured_return
            ));
        }
    }
    let spec = crate::task::spec(task)?;
    let scores = reference_scores(task, &spec, &actors);
    if scores.min != old.reference_scores.min || scores.max != old.reference_scores.max {
        differences.push(format!(
            "reference scores: [{}, {}] (kept [{}, {}])",
            scores.min, scores.max, old.reference_scores.min, old.reference_scores.max
        ));
    }
    let summary = GenerateSummary {
        task: task.to_string(),
        sac_steps: old.sac_steps,
        learning_curve: old.learning_curve.clone(),
        actors,
        datasets: Vec::new(),
        reference_scores: scores,
        remade_from: None,
        portable_resumes: old.portable_resumes.clone(),
    };
    let mut summary = make_datasets(
        task,
        &file.generate,
        &spec,
        summary,
        &sac_dir,
        out,
        on_event,
    )?;
    differences.extend(dataset_differences(&summary, &old));
    summary.remade_from = Some(RemadeFrom {
        kept: kept.display().to_string(),
        sac_steps_retrained: sac.total_steps,
        differences,
    });
    write_summary(&summary, out)?;
    Ok(summary)
}

/// The kept generation's summary, of `task`.
fn read_kept_summary(kept_path: &Path, task: &str) -> Result<GenerateSummary, GenerateError> {
    let old: GenerateSummary = std::fs::read_to_string(kept_path)
        .map_err(|e| GenerateError::Other(format!("{}: {e}", kept_path.display())))
        .and_then(|t| {
            serde_json::from_str(&t).map_err(|e| {
                GenerateError::Other(format!(
                    "{}: expected a `data generate` summary: {e}",
                    kept_path.display()
                ))
            })
        })?;
    if old.task != task {
        return Err(GenerateError::Other(format!(
            "{}: task: expected {task}, the kept generation is of {}",
            kept_path.display(),
            old.task
        )));
    }
    Ok(old)
}

/// The kept actors copied into `out/policies/`, their returns to be measured again.
fn copy_kept_actors(
    old: &GenerateSummary,
    kept: &Path,
    out: &Path,
) -> Result<Vec<ActorChoice>, GenerateError> {
    std::fs::create_dir_all(out.join("policies"))
        .map_err(|e| GenerateError::Other(e.to_string()))?;
    let mut actors = Vec::new();
    for a in &old.actors {
        let from = kept
            .join("policies")
            .join(format!("sac-{}.safetensors", a.quality));
        let actor = SacActor::load(&from)
            .map_err(|e| GenerateError::Other(format!("{}: {e}", from.display())))?;
        let file = out
            .join("policies")
            .join(format!("sac-{}.safetensors", a.quality));
        actor
            .save(&file)
            .map_err(|e| GenerateError::Other(format!("{}: {e}", file.display())))?;
        actors.push(ActorChoice {
            file: file.display().to_string(),
            measured_return: f64::NAN,
            episode_logs: String::new(),
            ..a.clone()
        });
    }
    Ok(actors)
}

/// How the remade datasets differ from the kept summary's (episodes, transitions, mean return).
fn dataset_differences(summary: &GenerateSummary, old: &GenerateSummary) -> Vec<String> {
    let mut differences = Vec::new();
    for d in &summary.datasets {
        match old.datasets.iter().find(|k| k.quality == d.quality) {
            Some(k)
                if k.episodes == d.episodes
                    && k.transitions == d.transitions
                    && same(k.return_mean, d.return_mean) => {}
            Some(k) => differences.push(format!(
                "{}: {} episodes, {} transitions, return {} (kept {}, {}, {})",
                d.quality,
                d.episodes,
                d.transitions,
                d.return_mean,
                k.episodes,
                k.transitions,
                k.return_mean
            )),
            None => differences.push(format!("{}: not in the kept summary", d.quality)),
        }
    }
    differences
}

/// Whether `out` already holds the medium-replay dataset.
fn medium_replay_made(out: &Path, task: &str) -> bool {
    out.join("lmbope")
        .join(format!("{task}-medium-replay-v0"))
        .exists()
}

/// Equal up to the last digits JSON keeps (the kept summary is read back from text).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

fn check_settings(g: &GenerateConfig) -> Result<(), GenerateError> {
    if !(0.0 < g.low_fraction
        && g.low_fraction <= g.medium_fraction
        && g.medium_fraction <= g.medium_expert_fraction
        && g.medium_expert_fraction <= 1.0)
    {
        return Err(GenerateError::Other(
            "generate: expected 0 < low_fraction <= medium_fraction <= medium_expert_fraction <= 1"
                .into(),
        ));
    }
    if let Some((task, s)) = g.medium_score.iter().find(|(_, s)| !s.is_finite()) {
        return Err(GenerateError::Other(format!(
            "generate: medium_score.{task} = {s}: expected a finite normalised score"
        )));
    }
    if g.size == 0 || g.collect_envs == 0 {
        return Err(GenerateError::Other(
            "generate: size and collect_envs must be positive".into(),
        ));
    }
    Ok(())
}

/// The datasets' reference scores: D4RL's on gymnasium; on DMC (SPEC: R_max = the dataset's
/// expert return when it has one) the random policy's mean and the expert actor's return.
fn reference_scores(
    task: &str,
    spec: &crate::task::TaskSpec,
    actors: &[ActorChoice],
) -> ReferenceScores {
    let expert_return = actors
        .iter()
        .find(|a| a.quality == "expert")
        .map_or(0.0, |a| a.eval_return);
    match spec.family {
        TaskFamily::Gymnasium => spec.reference_scores.clone(),
        TaskFamily::DmControl => ReferenceScores {
            min: spec.reference_scores.min,
            max: expert_return,
            source: format!("{task}: uniform-random mean / this generation's expert return"),
        },
    }
}

fn write_summary(summary: &GenerateSummary, out: &Path) -> Result<(), GenerateError> {
    let p = out.join("summary.json");
    let text =
        serde_json::to_string_pretty(summary).map_err(|e| GenerateError::Other(e.to_string()))?;
    crate::atomic_file::write(&p, text.as_bytes())
        .map_err(|e| GenerateError::Other(format!("{}: {e}", p.display())))
}

/// The five datasets from `summary`'s actors and the SAC run in `sac_dir` (each kept when it
/// exists), added to the summary; the caller writes it once it is complete.
fn make_datasets(
    task: &str,
    g: &GenerateConfig,
    spec: &crate::task::TaskSpec,
    mut summary: GenerateSummary,
    sac_dir: &Path,
    out: &Path,
    on_event: &mut dyn FnMut(GenerateEvent),
) -> Result<GenerateSummary, GenerateError> {
    let scores = summary.reference_scores.clone();
    let actors = &summary.actors;
    let mut made = Vec::new();
    let root = out.join("lmbope");
    let actor_of = |q: &str| -> Result<SacActor, GenerateError> {
        let a = actors
            .iter()
            .find(|a| a.quality == q)
            .ok_or_else(|| GenerateError::Other(format!("no {q} actor")))?;
        SacActor::load(Path::new(&a.file)).map_err(|e| GenerateError::Other(e.to_string()))
    };
    for quality in [
        "random",
        "medium",
        "expert",
        "medium-replay",
        "medium-expert",
    ] {
        let id = format!("lmbope/{task}-{quality}-v0");
        let path = root.join(format!("{task}-{quality}-v0"));
        if !path.exists() {
            let mut ds = match quality {
                "random" => {
                    let mk = |seed| -> Box<dyn Policy> {
                        Box::new(UniformRandom::new(
                            spec.action_low.clone(),
                            spec.action_high.clone(),
                            seed,
                        ))
                    };
                    collect(task, g, quality, &mk, on_event)?
                }
                "medium" | "expert" => {
                    let actor = actor_of(quality)?;
                    let mk = |seed| -> Box<dyn Policy> {
                        Box::new(SacPolicy::new(actor.clone(), false, seed))
                    };
                    collect(task, g, quality, &mk, on_event)?
                }
                "medium-replay" => {
                    let step = actors
                        .iter()
                        .find(|a| a.quality == "medium")
                        .map_or(0, |a| a.train_steps);
                    replay_until(sac_dir, task, step, spec.obs_dim, spec.act_dim)?
                }
                _ => {
                    let mut m = read(
                        &root.join(format!("{task}-medium-v0")),
                        ReadOptions::default(),
                    )?;
                    m.extend(&read(
                        &root.join(format!("{task}-expert-v0")),
                        ReadOptions::default(),
                    )?)?;
                    m
                }
            };
            ds.meta.task = Some(task.to_string());
            ds.meta.quality = Some(quality.to_string());
            ds.meta.reference_scores = Some(scores.clone());
            let desc = MinariDescription {
                action_low: Some(spec.action_low.clone()),
                action_high: Some(spec.action_high.clone()),
                algorithm_name: if quality == "random" {
                    "uniform".into()
                } else {
                    format!("sac {quality}")
                },
                code_permalink: "lmbope data generate".into(),
                author: "lmbope".into(),
            };
            write_minari(&ds, &path, &desc)?;
        } else {
            on_event(GenerateEvent::Skipped(quality.to_string()));
        }
        let ds = read(&path, ReadOptions::default())?;
        let info = ds.info();
        made.push(DatasetMade {
            quality: quality.to_string(),
            dataset_id: id,
            path: path.display().to_string(),
            episodes: info.episodes,
            transitions: info.transitions,
            return_mean: info.return_mean,
            normalized_return_mean: scores.normalize(info.return_mean),
        });
    }
    summary.datasets = made;
    Ok(summary)
}

/// The return the quality fractions are measured from. Gymnasium: 0, or the worst evaluation
/// where returns go negative early on (D4RL's rule; its reference minimum is near 0 there). A
/// DeepMind Control task: the uniform random policy's mean return (its reference minimum;
/// returns are never negative there, and an evaluation below it is noise): a random policy
/// already returns ~100 in quadruped-walk, so a third of the raw return would make "medium" a
/// random-level policy; from the random return, the fractions are those of the normalised
/// score the tables use.
fn return_floor(spec: &crate::task::TaskSpec, evals: &[EvalRecord]) -> f64 {
    match spec.family {
        TaskFamily::Gymnasium => evals.iter().map(|e| e.mean_return).fold(0.0, f64::min),
        TaskFamily::DmControl => spec.reference_scores.min,
    }
}

/// The evaluation each kept actor comes from: low, medium and medium-expert the first to reach
/// their fraction of the way from `floor` to the best evaluation, expert the best; with
/// `medium_score`, medium the first whose normalised score reaches it.
fn pick_evaluations<'a>(
    evals: &'a [EvalRecord],
    g: &GenerateConfig,
    floor: f64,
    medium_score: Option<f64>,
) -> Result<[(&'static str, &'a EvalRecord); 4], GenerateError> {
    let best = evals
        .iter()
        .max_by(|a, b| a.mean_return.total_cmp(&b.mean_return))
        .ok_or_else(|| GenerateError::Other("no evaluation".into()))?;
    let first_reaching = |f: f64| {
        let target = floor + f * (best.mean_return - floor);
        evals
            .iter()
            .find(|e| e.mean_return >= target)
            .unwrap_or(best)
    };
    let medium = match medium_score {
        Some(s) => evals
            .iter()
            .find(|e| e.normalized_score >= s)
            .unwrap_or(best),
        None => first_reaching(g.medium_fraction),
    };
    Ok([
        ("low", first_reaching(g.low_fraction)),
        ("medium", medium),
        ("medium-expert", first_reaching(g.medium_expert_fraction)),
        ("expert", best),
    ])
}

/// The four actors from the learning curve; copied to `OUT/policies/sac-QUALITY.safetensors`.
fn choose_actors(
    evals: &[EvalRecord],
    g: &GenerateConfig,
    floor: f64,
    medium_score: Option<f64>,
    out: &Path,
) -> Result<Vec<ActorChoice>, GenerateError> {
    let picks = pick_evaluations(evals, g, floor, medium_score)?;
    std::fs::create_dir_all(out.join("policies"))
        .map_err(|e| GenerateError::Other(e.to_string()))?;
    let mut chosen = Vec::new();
    for (q, e) in picks {
        let mut actor =
            SacActor::load(Path::new(&e.actor)).map_err(|x| GenerateError::Other(x.to_string()))?;
        actor.metadata.insert("quality".into(), q.to_string());
        let file = out.join("policies").join(format!("sac-{q}.safetensors"));
        actor
            .save(&file)
            .map_err(|x| GenerateError::Other(x.to_string()))?;
        chosen.push(ActorChoice {
            quality: q.to_string(),
            train_steps: e.step,
            eval_return: e.mean_return,
            normalized_score: e.normalized_score,
            file: file.display().to_string(),
            measured_return: f64::NAN,
            episode_logs: String::new(),
        });
    }
    Ok(chosen)
}

/// Runs each chosen actor deterministically for `episodes` episodes, logging them as MCAP.
fn measure_actors(
    task: &str,
    actors: &mut [ActorChoice],
    episodes: usize,
    out: &Path,
) -> Result<(), GenerateError> {
    let mut env = crate::task::make(task)?;
    for a in actors.iter_mut() {
        let actor =
            SacActor::load(Path::new(&a.file)).map_err(|e| GenerateError::Other(e.to_string()))?;
        let mut policy = SacPolicy::new(actor, true, 0);
        let dir = out.join("episodes").join(format!("sac-{}", a.quality));
        let mut total = 0.0;
        for i in 0..episodes {
            let log = dir.join(format!("episode_{i:03}.mcap"));
            let r = crate::eval::run_episode_logged(
                &mut env,
                &mut policy,
                2_000_000_000 + i as u64,
                usize::MAX,
                Some(&log),
            )
            .map_err(|e| GenerateError::Other(e.to_string()))?;
            total += r.episode_return;
        }
        a.measured_return = total / episodes.max(1) as f64;
        a.episode_logs = dir.display().to_string();
    }
    Ok(())
}

/// `size` transitions of episodes of the policies `make_policy(seed)`, collected on parallel
/// copies; episodes enter in the order they finish; the last one is cut to fit (truncated).
fn collect(
    task: &str,
    g: &GenerateConfig,
    quality: &str,
    make_policy: &dyn Fn(u64) -> Box<dyn Policy>,
    on_event: &mut dyn FnMut(GenerateEvent),
) -> Result<Dataset, GenerateError> {
    let n = g.collect_envs;
    let mut envs = VecTask::new(task, n, g.threads)?;
    let spec = envs.spec().clone();
    let mut ds = Dataset::new(spec.obs_dim, spec.act_dim, DatasetMeta::default());
    let base = g.seed.wrapping_mul(1_000_003)
        ^ quality
            .bytes()
            .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let mut next = 0u64;
    let mut seeds = Vec::new();
    let mut policies: Vec<Box<dyn Policy>> = Vec::new();
    for _ in 0..n {
        seeds.push(base.wrapping_add(next));
        policies.push(make_policy(base.wrapping_add(next)));
        next += 1;
    }
    let mut obs = envs.reset(&seeds)?;
    let mut eps: Vec<EpisodeData> = obs
        .iter()
        .map(|o| EpisodeData {
            observations: o.iter().map(|&x| x as f32).collect(),
            ..Default::default()
        })
        .collect();
    let mut states: Vec<Vec<(Vec<f64>, Vec<f64>)>> = vec![Vec::new(); n];
    let with_states = quality == "random";
    while ds.num_transitions() < g.size {
        if with_states {
            for (i, s) in states.iter_mut().enumerate() {
                s.push(envs.get_mut(i).state());
            }
        }
        let actions: Vec<Vec<f64>> = policies
            .iter_mut()
            .zip(&obs)
            .map(|(p, o)| p.act(o))
            .collect::<Result<_, _>>()
            .map_err(|e| GenerateError::Other(format!("behaviour policy: {e}")))?;
        let results = envs.step(&actions);
        for (i, r) in results.into_iter().enumerate() {
            let s = r?;
            let e = &mut eps[i];
            e.actions.extend(actions[i].iter().map(|&x| x as f32));
            e.rewards.push(s.reward as f32);
            e.terminations.push(s.terminated);
            e.truncations.push(s.truncated && !s.terminated);
            e.observations.extend(s.obs.iter().map(|&x| x as f32));
            obs[i] = s.obs;
            if s.terminated || s.truncated {
                let mut done = std::mem::take(e);
                if with_states {
                    let st = std::mem::take(&mut states[i]);
                    done.qpos = Some(st.iter().flat_map(|(q, _)| q.iter().copied()).collect());
                    done.qvel = Some(st.iter().flat_map(|(_, v)| v.iter().copied()).collect());
                }
                let left = g.size.saturating_sub(ds.num_transitions());
                if left > 0 {
                    cut(
                        &mut done,
                        left,
                        spec.obs_dim,
                        spec.act_dim,
                        spec.nq,
                        spec.nv,
                    );
                    ds.push_episode(done, "collected episode")?;
                }
                let seed = base.wrapping_add(next);
                next += 1;
                policies[i] = make_policy(seed);
                obs[i] = envs.get_mut(i).reset(seed)?;
                eps[i].observations = obs[i].iter().map(|&x| x as f32).collect();
            }
        }
        if ds.num_transitions() % 1000 < n {
            on_event(GenerateEvent::Collect(
                quality.to_string(),
                ds.num_transitions(),
                g.size,
            ));
        }
    }
    Ok(ds)
}

/// Cuts an episode to at most `left` steps, marking the cut as a truncation.
fn cut(e: &mut EpisodeData, left: usize, d: usize, a: usize, nq: usize, nv: usize) {
    if e.rewards.len() <= left {
        return;
    }
    e.observations.truncate((left + 1) * d);
    e.actions.truncate(left * a);
    e.rewards.truncate(left);
    e.terminations.truncate(left);
    e.truncations.truncate(left);
    e.terminations[left - 1] = false;
    e.truncations[left - 1] = true;
    if let Some(q) = &mut e.qpos {
        q.truncate(left * nq);
    }
    if let Some(v) = &mut e.qvel {
        v.truncate(left * nv);
    }
}

/// SAC's training episodes up to `step`: every chunk up to the last checkpoint at or before
/// it, then the episodes that were running at that checkpoint, cut there.
fn replay_until(
    sac_dir: &Path,
    task: &str,
    step: usize,
    d: usize,
    a: usize,
) -> Result<Dataset, GenerateError> {
    let dir = sac_dir.join("episodes");
    let mut files: Vec<(usize, PathBuf)> = std::fs::read_dir(&dir)
        .map_err(|e| GenerateError::Other(format!("{}: {e}", dir.display())))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let k = name
                .strip_prefix("chunk_")?
                .strip_suffix(".hdf5")?
                .parse()
                .ok()?;
            Some((k, e.path()))
        })
        .filter(|(k, _)| *k <= step)
        .collect();
    files.sort();
    let mut ds = Dataset::new(
        d,
        a,
        DatasetMeta {
            task: Some(task.to_string()),
            ..Default::default()
        },
    );
    for (_, f) in &files {
        ds.extend(&read_d4rl(f, ReadOptions::default())?)?;
    }
    if let Some((k, _)) = files.last() {
        let partial = dir.join(format!("partial_{k:08}.hdf5"));
        if partial.exists() {
            ds.extend(&read_d4rl(&partial, ReadOptions::default())?)?;
        }
    }
    if ds.num_episodes() == 0 {
        return Err(GenerateError::Other(format!(
            "no SAC training episodes up to step {step} in {}",
            dir.display()
        )));
    }
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// quadruped-walk's first evaluations (every 10k steps, seed 0 of this machine's run).
    fn curve() -> Vec<EvalRecord> {
        [
            203.0, 127.0, 259.0, 127.0, 280.0, 225.0, 53.0, 262.0, 364.0, 277.0, 768.0,
        ]
        .iter()
        .enumerate()
        .map(|(i, &r)| EvalRecord {
            step: 10_000 * (i + 1),
            mean_return: r,
            std_return: 0.0,
            normalized_score: 0.0,
            wall_secs: 0.0,
            steps_per_sec: 0.0,
            actor: format!("step_{i}"),
        })
        .collect()
    }

    #[test]
    fn dmc_qualities_are_fractions_of_the_way_from_the_random_return() {
        let evals = curve();
        let g = GenerateConfig::default();
        let steps = |task: &str| {
            let spec = crate::task::spec(task).expect("spec");
            pick_evaluations(&evals, &g, return_floor(&spec, &evals), None)
                .expect("picks")
                .map(|(q, e)| (q, e.step))
        };
        // From 0, a third of 768 (256) is reached by the early spike at 30k, whose policy
        // the random-level 99.8 of quadruped-walk's random policy would hardly beat.
        assert_eq!(
            steps("hopper"),
            [
                ("low", 10_000),
                ("medium", 30_000),
                ("medium-expert", 110_000),
                ("expert", 110_000)
            ]
        );
        // From the random return: a third of the way is 322.5, first reached at 90k.
        assert_eq!(
            steps("quadruped-walk"),
            [
                ("low", 30_000),
                ("medium", 90_000),
                ("medium-expert", 110_000),
                ("expert", 110_000)
            ]
        );
    }

    /// A task's `medium_score` picks medium by normalised score (the first evaluation reaching
    /// it), leaving the other qualities and the other tasks to the fractions.
    #[test]
    fn a_medium_score_picks_the_first_evaluation_reaching_it() {
        let mut evals = curve();
        for e in &mut evals {
            e.normalized_score = e.mean_return / 10.0;
        }
        let mut g = GenerateConfig::default();
        g.medium_score.insert("walker2d".into(), 36.0);
        let picks = |score| {
            pick_evaluations(&evals, &g, 0.0, score)
                .expect("picks")
                .map(|(q, e)| (q, e.step))
        };
        // 364 (36.4) at 90k is the first to reach 36; a third of 768 (256) is reached at 30k.
        assert_eq!(
            picks(g.medium_score.get("walker2d").copied())[1],
            ("medium", 90_000)
        );
        assert_eq!(
            picks(g.medium_score.get("hopper").copied())[1],
            ("medium", 30_000)
        );
        assert_eq!(picks(Some(36.0))[0], picks(None)[0], "low is unchanged");
        // Without medium_score the settings serialise as before (kept generate.toml files
        // compare by text).
        let text = toml::to_string_pretty(&GenerateConfig::default()).expect("toml");
        assert!(!text.contains("medium_score"), "{text}");
        g.medium_score.insert("hopper".into(), f64::NAN);
        assert!(check_settings(&g).is_err());
    }
}
