//! The training pipeline of a run: the stages its algorithm needs, in order, each saved when it
//! ends (see [`super::checkpoint`]). Stages: `latent` (latent model) or `dynamics`
//! (observation ensemble), then `bc`, then `value` (MBOP's truncated return) or `q_b`, then
//! `q_c_<k>` for each extrinsic policy. A rerun with the same inputs skips finished stages.

use std::path::Path;
use std::time::Instant;

use super::checkpoint::{
    Component, RunError, RunManifest, component_path, ensemble_component, ensemble_from,
    latent_component, latent_from, read_curve, write_curve,
};
use super::{Algo, ConfigError, SplitStage, TrainConfig};
use crate::dataset::{ColumnStats, Dataset, Transitions};
use crate::model::DynamicsModel;
use crate::model::early_stop::{StageStop, StopRule};
use crate::model::ensemble::train_ensemble;
use crate::model::fit::{EpochLoss, FitData, FitLoss, fit_mlp};
use crate::model::fqe::{FqeData, fit_fqe};
use crate::model::inference::LatentModel;
use crate::model::latent::train_latent;
use crate::nn::{DenseMlp, TrainBackend};
use crate::planner::arms::SacArm;
use crate::policy::ExtrinsicPolicy;
use crate::validation::Validate;

/// What a run trains on.
pub struct TrainInput<'a> {
    /// The dataset.
    pub dataset: &'a Dataset,
    /// Its path as given (recorded in the manifest).
    pub dataset_path: String,
    /// The task it is of.
    pub task: String,
    /// The algorithm.
    pub algo: Algo,
    /// The resolved configuration.
    pub config: TrainConfig,
    /// Extrinsic actors with the paths they were read from.
    pub extrinsic: Vec<(String, ExtrinsicPolicy)>,
    /// A folder of finished stages shared between runs, keyed by a hash of everything a
    /// stage's result depends on (data, its config section, seed, upstream stages); None: no
    /// sharing. L-MBOP and L-MBOP-E on the same data share the latent model, BC and Q_b.
    pub cache: Option<std::path::PathBuf>,
    /// Limit in MiB on the planner's buffers of one episode with the run's planner settings
    /// (checked before training, so a run that could never be evaluated is not trained).
    /// Usually [`crate::planner::DEFAULT_MEMORY_LIMIT_MB`].
    pub memory_limit_mb: u64,
}

/// Progress of a training run, for progress bars and logs.
#[derive(Debug, Clone)]
pub enum TrainEvent<'a> {
    /// A stage begins; `epochs` is its length in epochs (or logged steps for FQE).
    Start {
        /// The stage.
        stage: &'a str,
        /// Its length.
        epochs: usize,
    },
    /// One epoch (or FQE log interval) ended.
    Epoch {
        /// The stage.
        stage: &'a str,
        /// Its losses.
        loss: EpochLoss,
    },
    /// A stage's result was taken from the cache.
    Cached {
        /// The stage.
        stage: &'a str,
    },
    /// A finished stage's file failed its check (truncated, altered, non-finite): it is
    /// trained again.
    Damaged {
        /// The stage.
        stage: &'a str,
        /// What the check found.
        detail: String,
    },
    /// A stage ended (or was found finished: `secs` is None).
    Done {
        /// The stage.
        stage: &'a str,
        /// Its wall time.
        secs: Option<f64>,
    },
    /// How a stage's training ended, read from its stored curve (after `Done` or `Cached`;
    /// absent for a stage without a stored curve).
    Stopped {
        /// The stage.
        stage: &'a str,
        /// Epochs, best epoch and reason, head by head.
        stop: &'a StageStop,
    },
}

/// Checks the inputs against each other before any training: every setting within its range
/// ([`Validate`]), the planner within the memory limit, extrinsic policies given exactly
/// when the algorithm uses them, and their sizes fit the dataset.
pub fn validate(input: &TrainInput<'_>) -> Result<(), ConfigError> {
    let (d, a) = (input.dataset.obs_dim(), input.dataset.act_dim());
    input
        .config
        .validate()
        .map_err(|settings| ConfigError::Settings {
            what: None,
            settings,
        })?;
    if input.algo != Algo::Bc {
        let sizes = input.config.plan_sizes(input.algo, d, a);
        input
            .config
            .planner
            .check_memory(&sizes, 1, input.memory_limit_mb)
            .map_err(|e| ConfigError::Inputs(e.to_string()))?;
    }
    if input.algo.extrinsic() && input.extrinsic.is_empty() {
        return Err(ConfigError::Inputs(format!(
            "{} needs at least one extrinsic policy (--extrinsic FILE)",
            input.algo
        )));
    }
    if !input.algo.extrinsic() && !input.extrinsic.is_empty() {
        return Err(ConfigError::Inputs(format!(
            "{} uses no extrinsic policy; drop --extrinsic or choose mbop-e / l-mbop-e",
            input.algo
        )));
    }
    for (path, actor) in &input.extrinsic {
        if actor.obs_dim() != d || actor.act_dim() != a {
            return Err(ConfigError::Inputs(format!(
                "{path}: the actor maps {} observations to {} actions, but the dataset {} has \
                 obs_dim {d} and act_dim {a}",
                actor.obs_dim(),
                actor.act_dim(),
                input.dataset_path
            )));
        }
    }
    if input.algo == Algo::Bc && input.config.bc_previous_action == Some(true) {
        return Err(ConfigError::Inputs(
            "bc_previous_action = true needs a planner to carry the previous action; the bc \
             variant acts with the BC alone"
                .into(),
        ));
    }
    if input.algo == Algo::Bc && input.config.bc_heads.is_some() {
        return Err(ConfigError::Inputs(
            "bc_heads needs a planner to propose from the heads; the bc variant acts with one \
             policy"
                .into(),
        ));
    }
    if input.algo.latent() && input.config.bc.raw_inputs {
        return Err(ConfigError::Inputs(format!(
            "bc.raw_inputs = true: the {} variant's BC reads latent states, not observations",
            input.algo
        )));
    }
    if input.algo == Algo::Bc && input.config.bc_critic.is_some() {
        return Err(ConfigError::Inputs(
            "bc_critic needs a planner to use the critic; the bc variant acts with the BC alone"
                .into(),
        ));
    }
    if input.dataset.num_transitions() < 2 {
        return Err(ConfigError::Inputs(format!(
            "{}: {} transitions; training needs at least 2",
            input.dataset_path,
            input.dataset.num_transitions()
        )));
    }
    Ok(())
}

/// The manifest a run of `input` has.
pub fn manifest_of(input: &TrainInput<'_>) -> RunManifest {
    RunManifest {
        format: super::checkpoint::RUN_FORMAT,
        library_version: super::checkpoint::LIBRARY_VERSION.into(),
        algo: input.algo,
        task: input.task.clone(),
        dataset: input.dataset_path.clone(),
        transitions: input.dataset.num_transitions(),
        obs_dim: input.dataset.obs_dim(),
        act_dim: input.dataset.act_dim(),
        extrinsic: input.extrinsic.iter().map(|(p, _)| p.clone()).collect(),
        config: input.config.clone(),
        dataset_reference: input.dataset.meta.reference_scores.clone(),
        stages: Default::default(),
    }
}

/// Each transition's previous action in its episode (zeros at the start), n x act_dim.
fn previous_actions(t: &Transitions) -> Vec<f32> {
    let a = t.act_dim;
    let mut prev = vec![0.0f32; t.len() * a];
    for i in 1..t.len() {
        if t.episode[i] == t.episode[i - 1] {
            prev[i * a..(i + 1) * a].copy_from_slice(&t.actions[(i - 1) * a..i * a]);
        }
    }
    prev
}

/// Rows of `x` standardised with `stats` (a copy).
pub(crate) fn standardized(stats: &ColumnStats, x: &[f32]) -> Vec<f32> {
    let d = stats.mean.len();
    let mut out = x.to_vec();
    for row in out.chunks_mut(d) {
        stats.standardize(row);
    }
    out
}

fn concat(x: &[f32], xd: usize, y: &[f32], yd: usize) -> Vec<f32> {
    let n = x.len() / xd.max(1);
    let mut out = Vec::with_capacity(n * (xd + yd));
    for i in 0..n {
        out.extend_from_slice(&x[i * xd..(i + 1) * xd]);
        out.extend_from_slice(&y[i * yd..(i + 1) * yd]);
    }
    out
}

/// `sum_{k < h} gamma^k r_{t+k}` inside each episode.
fn truncated_returns(t: &Transitions, h: usize, gamma: f64, rewards: &[f32]) -> Vec<f32> {
    (0..t.len())
        .map(|i| {
            let mut g = 0.0;
            let mut disc = 1.0;
            for k in 0..h.max(1) {
                let j = i + k;
                if j >= t.len() || t.episode[j] != t.episode[i] {
                    break;
                }
                g += disc * rewards[j] as f64;
                disc *= gamma;
            }
            g as f32
        })
        .collect()
}

/// One stage's work: it reports epochs to the callback and returns the component to save and
/// its loss curve.
type StageWork<'a> =
    dyn FnMut(&mut dyn FnMut(EpochLoss)) -> Result<(Component, Vec<EpochLoss>), RunError> + 'a;

/// FNV-1a, 64 bits: a stable hash for cache keys (the same on every platform and version).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// A fingerprint of a dataset's transitions (observations, actions, rewards, terminations)
/// and their count: `HASH-N`. Cache keys and experiment cells start from it.
pub fn data_fingerprint(t: &Transitions) -> String {
    let mut b = Vec::with_capacity(4 * (t.len() * (t.act_dim + 1) + t.obs.len()));
    for v in t.obs.iter().chain(&t.actions).chain(&t.rewards) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend(t.terminated.iter().map(|&x| x as u8));
    format!("{:016x}-{}", fnv1a(&b), t.len())
}

/// A config section as JSON, for cache keys.
fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// A cache key of the parts, in hex.
fn key_of(parts: &[&str]) -> String {
    format!("{:016x}", fnv1a(parts.join("\u{1f}").as_bytes()))
}

/// The seeds' part of `stage`'s cache key: a split seed (the run's or the stage's own) changes
/// its held-out episodes; unset, the key is the one of runs made before split seeds existed.
fn seed_key(cfg: &TrainConfig, stage: SplitStage) -> String {
    match cfg.stage_split_override(stage) {
        Some(s) => format!("{} split {s}", cfg.seed),
        None => cfg.seed.to_string(),
    }
}

/// The BC stage's cache key. `bc_heads` joins it only when set, so that one-head keys stay
/// those of runs made before the option existed (their cached BCs are reused).
fn bc_key(data_key: &str, cfg: &TrainConfig, model_key: &str, uses_prev: bool) -> String {
    let seed = seed_key(cfg, SplitStage::Bc);
    let (bc, prev) = (json(&cfg.bc), uses_prev.to_string());
    let heads = cfg.bc_heads.map(|k| format!("heads {k}"));
    let mut parts = vec![data_key, "bc", &bc, &seed, model_key, &prev];
    parts.extend(heads.as_deref());
    key_of(&parts)
}

/// Where a stage's cached result lives.
struct CacheSlot {
    dir: std::path::PathBuf,
    key: String,
}

/// Runs a stage unless its component exists and passes its check (or is in the cache), then
/// saves what it made. True when the stage's file is new (trained or copied from the cache).
fn run_stage(
    dir: &Path,
    manifest: &RunManifest,
    name: &str,
    epochs: usize,
    cache: Option<CacheSlot>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
    work: &mut StageWork<'_>,
) -> Result<bool, RunError> {
    let io = |p: &Path, e: std::io::Error| RunError::Io {
        file: p.display().to_string(),
        detail: e.to_string(),
    };
    let own = component_path(dir, name);
    if own.exists() {
        match Component::read(dir, name, manifest) {
            Ok(_) => {
                on_event(TrainEvent::Done {
                    stage: name,
                    secs: None,
                });
                return Ok(false);
            }
            Err(e) => {
                on_event(TrainEvent::Damaged {
                    stage: name,
                    detail: e.to_string(),
                });
                std::fs::remove_file(&own).map_err(|e| io(&own, e))?;
            }
        }
    }
    if let Some(c) = &cache {
        let file = c.dir.join(format!("{}.safetensors", c.key));
        // A damaged cache entry is trained again (and replaced), as a damaged stage is.
        let cached = file
            .exists()
            .then(|| crate::nn::TensorFile::read(&file))
            .and_then(Result::ok)
            .filter(|f| super::checkpoint::verify_stored(&f.tensors, &f.metadata).is_ok());
        if let Some(f) = cached {
            let curve = c.dir.join(format!("{}.csv", c.key));
            if curve.exists() {
                let to = dir.join("curves").join(format!("{name}.csv"));
                std::fs::create_dir_all(dir.join("curves")).map_err(|e| io(dir, e))?;
                std::fs::copy(&curve, &to).map_err(|e| io(&to, e))?;
            }
            Component { tensors: f.tensors }.write(dir, name, manifest)?;
            on_event(TrainEvent::Cached { stage: name });
            return Ok(true);
        }
    }
    on_event(TrainEvent::Start {
        stage: name,
        epochs,
    });
    let start = Instant::now();
    let (c, curve) = work(&mut |loss| on_event(TrainEvent::Epoch { stage: name, loss }))?;
    // A diverged training is an error here, not a file that every later load refuses.
    super::checkpoint::verify_tensors(&c.tensors, &Default::default()).map_err(|detail| {
        RunError::Named(format!(
            "stage {name} produced unusable weights ({detail}); its training diverged: lower \
             its learning rate"
        ))
    })?;
    write_curve(dir, name, &curve)?;
    c.write(dir, name, manifest)?;
    if let Some(slot) = &cache {
        std::fs::create_dir_all(&slot.dir).map_err(|e| io(&slot.dir, e))?;
        let stored = slot.dir.join(format!("{}.safetensors", slot.key));
        let from = component_path(dir, name);
        let csv = dir.join("curves").join(format!("{name}.csv"));
        let to = slot.dir.join(format!("{}.csv", slot.key));
        // The curve first: a reader takes the stage when its tensors are there.
        for (from, to) in [(csv, to), (from, stored)] {
            crate::atomic_file::copy(&from, &to).map_err(|e| io(&to, e))?;
        }
    }
    on_event(TrainEvent::Done {
        stage: name,
        secs: Some(start.elapsed().as_secs_f64()),
    });
    Ok(true)
}

/// Seed of BC head `h`'s initialisation and batches: head 0's is the one-head BC's, so one
/// head trains what runs made before `bc_heads` trained.
fn bc_head_seed(seed: u64, h: usize) -> u64 {
    (seed ^ 0xbc).wrapping_add(0x9e37_79b9_7f4a_7c15u64.wrapping_mul(h as u64))
}

/// How stage `name` of a run with `cfg` was to stop: early stopping on its fit's settings, or
/// FQE's step rule for the critics `q_b` and `q_c_<k>`; None for a name that is no stage.
pub fn stop_rule(cfg: &TrainConfig, name: &str) -> Option<StopRule> {
    let patience = |patience: usize, max_epochs: usize| StopRule::Patience {
        patience,
        max_epochs: max_epochs.max(1),
    };
    match name {
        "latent" => Some(patience(cfg.latent.patience, cfg.latent.max_epochs)),
        "dynamics" => Some(patience(
            cfg.ensemble.fit.patience,
            cfg.ensemble.fit.max_epochs,
        )),
        "bc" => Some(patience(cfg.bc.patience, cfg.bc.max_epochs)),
        "value" => Some(patience(cfg.value.fit.patience, cfg.value.fit.max_epochs)),
        n if n == "q_b"
            || n.strip_prefix("q_c_")
                .is_some_and(|k| k.parse::<usize>().is_ok()) =>
        {
            Some(StopRule::Steps {
                by_rule: cfg.fqe.td_steps_by_rule(),
                max_steps: cfg.fqe.max_steps.max(1),
            })
        }
        _ => None,
    }
}

/// How stage `name` of the run in `dir` ended, from its stored curve and [`stop_rule`]; None
/// when the stage has no stored curve.
pub fn stage_stop(
    dir: &Path,
    cfg: &TrainConfig,
    name: &str,
) -> Result<Option<StageStop>, RunError> {
    let Some(rule) = stop_rule(cfg, name) else {
        return Ok(None);
    };
    Ok(read_curve(dir, name)?.map(|curve| {
        let losses: Vec<(usize, f64)> = curve.iter().map(|e| (e.epoch, e.validation)).collect();
        StageStop::of(rule, &losses)
    }))
}

/// How every stage of the run in `dir` ended: what its `run.json` recorded, or, for a run made
/// before that was recorded, what its stored curves say.
pub fn stage_stops(
    dir: &Path,
    m: &RunManifest,
) -> Result<std::collections::BTreeMap<String, StageStop>, RunError> {
    if !m.stages.is_empty() {
        return Ok(m.stages.clone());
    }
    let mut out = std::collections::BTreeMap::new();
    let names = ["latent", "dynamics", "bc", "value", "q_b"]
        .map(String::from)
        .into_iter()
        .chain((0..m.extrinsic.len()).map(|k| format!("q_c_{k}")));
    for name in names {
        if let Some(s) = stage_stop(dir, &m.config, &name)? {
            out.insert(name, s);
        }
    }
    Ok(out)
}

/// Trains (or resumes) the run of `input` in `dir`.
pub fn train_run(
    input: &TrainInput<'_>,
    dir: &Path,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<RunManifest, RunError> {
    // Nothing invalid may reach run.json: a NaN would be written as null and make the run
    // unreadable.
    let manifest = manifest_of(input);
    validate(input).map_err(|e| RunError::Named(e.to_string()))?;
    let mut manifest = open_run_dir(manifest, dir)?;
    copy_extrinsic(input, dir)?;
    let t = input.dataset.transitions();
    let stats = input.dataset.stats();
    let mut stages = Stages {
        dir,
        manifest: &manifest,
        cfg: &input.config,
        cache: input.cache.as_deref(),
        keys: stage_keys(input, &t),
        stops: Default::default(),
    };
    let latent = train_model(input, &t, &stats, &mut stages, on_event)?;
    let inputs = StageInputs::new(latent.as_ref(), &t, &stats, dir)?;
    train_bc(input, &t, &inputs, &mut stages, on_event)?;
    let cfg = &input.config;
    let rewards: Vec<f32> = match cfg.relabel {
        Some(o) => o
            .relabel(&t.rewards, &t.next_obs, t.obs_dim)
            .into_iter()
            .map(|r| r as f32)
            .collect(),
        None => t.rewards.clone(),
    };
    if input.algo.truncated_value(cfg) {
        train_value(cfg, &t, &inputs, &rewards, &mut stages, on_event)?;
    }
    train_critics(input, &t, &inputs, &rewards, &mut stages, on_event)?;
    let stops = stages.stops;
    manifest.stages = stops;
    manifest.write(dir)?;
    Ok(manifest)
}

/// `manifest`'s run in `dir`: a new directory gets it written; one that holds a run must hold
/// this one (the keys its algorithm reads the same), and keeps it.
fn open_run_dir(manifest: RunManifest, dir: &Path) -> Result<RunManifest, RunError> {
    if !RunManifest::path(dir).exists() {
        std::fs::create_dir_all(dir).map_err(|e| RunError::Io {
            file: dir.display().to_string(),
            detail: e.to_string(),
        })?;
        manifest.write(dir)?;
        return Ok(manifest);
    }
    let mut old = RunManifest::read(dir)?;
    // A run made before manifests recorded the dataset's reference returns is the same run;
    // it records them now, for its evaluations.
    let unrecorded = old.dataset_reference.is_none() && manifest.dataset_reference.is_some();
    if unrecorded {
        old.dataset_reference
            .clone_from(&manifest.dataset_reference);
    }
    // The sections the algorithm never reads may differ (a run kept across a change of the
    // latent default is still the same MBOP run). How stages ended is recorded again as they
    // end, so it is not part of the identity.
    let read = |m: &RunManifest| RunManifest {
        config: m.config.as_read_by(m.algo),
        stages: Default::default(),
        ..m.clone()
    };
    let (old_read, now_read) = (read(&old), read(&manifest));
    if old_read != now_read {
        let differ = crate::diff::differing_keys(&old_read, &now_read);
        return Err(RunError::Mismatch {
            file: RunManifest::path(dir).display().to_string(),
            detail: format!(
                "the directory holds another run ({} on {}); these keys differ (the \
                 directory's, then this run's): {}; choose another --out or delete it",
                old.algo,
                old.dataset,
                differ.join("; ")
            ),
        });
    }
    if unrecorded {
        manifest.write(dir)?;
    }
    Ok(manifest)
}

/// Copies the extrinsic actors into the run (`extrinsic_<k>.safetensors`); a copy that no
/// longer reads back as the given actor is written again.
fn copy_extrinsic(input: &TrainInput<'_>, dir: &Path) -> Result<(), RunError> {
    for (k, (_, actor)) in input.extrinsic.iter().enumerate() {
        let p = dir.join(format!("extrinsic_{k}.safetensors"));
        let intact =
            ExtrinsicPolicy::load(&p).is_ok_and(|c| c.fingerprint() == actor.fingerprint());
        if !intact {
            actor.save(&p)?;
        }
    }
    Ok(())
}

/// Each stage's cache key: the data's fingerprint, then the stage's config and upstream keys.
fn stage_keys(
    input: &TrainInput<'_>,
    t: &Transitions,
) -> std::collections::HashMap<String, String> {
    let cfg = &input.config;
    let data_key = data_fingerprint(t);
    let critic_seed = seed_key(cfg, SplitStage::Critics);
    let relabel = format!("{:?}", cfg.relabel);
    let model_key = if input.algo.latent() {
        key_of(&[&data_key, "latent", &json(&cfg.latent)])
    } else if input.algo.observation_model() {
        key_of(&[
            &data_key,
            "dynamics",
            &json(&cfg.ensemble),
            &seed_key(cfg, SplitStage::Model),
        ])
    } else {
        key_of(&[&data_key, "observations"])
    };
    let uses_prev = input.algo.bc_reads_previous_action(cfg);
    let critic = |stage: &str, section: String| {
        key_of(&[
            &data_key,
            stage,
            &section,
            &relabel,
            &critic_seed,
            &model_key,
        ])
    };
    let mut k = std::collections::HashMap::new();
    k.insert("latent".to_string(), model_key.clone());
    k.insert("dynamics".to_string(), model_key.clone());
    k.insert(
        "bc".to_string(),
        bc_key(&data_key, cfg, &model_key, uses_prev),
    );
    k.insert("value".to_string(), critic("value", json(&cfg.value)));
    k.insert("q_b".to_string(), critic("q_b", json(&cfg.fqe)));
    for (i, (_, actor)) in input.extrinsic.iter().enumerate() {
        let actor_key = format!("{:016x}", fnv1a(&actor.fingerprint()));
        k.insert(
            format!("q_c_{i}"),
            key_of(&[
                &data_key,
                "q_c",
                &json(&cfg.fqe),
                &relabel,
                &critic_seed,
                &model_key,
                &actor_key,
            ]),
        );
    }
    k
}

/// The run's stages as they run: each found finished, taken from the cache or trained, and
/// how each ended (from its stored curve).
struct Stages<'a> {
    dir: &'a Path,
    manifest: &'a RunManifest,
    cfg: &'a TrainConfig,
    cache: Option<&'a Path>,
    keys: std::collections::HashMap<String, String>,
    stops: std::collections::BTreeMap<String, StageStop>,
}

impl Stages<'_> {
    /// Runs stage `name` (see [`run_stage`]) and records how it ended; true when its file is
    /// new.
    fn run(
        &mut self,
        name: &str,
        epochs: usize,
        on_event: &mut dyn FnMut(TrainEvent<'_>),
        work: &mut StageWork<'_>,
    ) -> Result<bool, RunError> {
        let slot = self.cache.map(|c| CacheSlot {
            dir: c.to_path_buf(),
            key: format!(
                "{name}-{}",
                self.keys.get(name).cloned().unwrap_or_default()
            ),
        });
        let new = run_stage(self.dir, self.manifest, name, epochs, slot, on_event, work)?;
        if let Some(stop) = stage_stop(self.dir, self.cfg, name)? {
            on_event(TrainEvent::Stopped {
                stage: name,
                stop: &stop,
            });
            self.stops.insert(name.to_string(), stop);
        }
        Ok(new)
    }
}

/// A stage's output that does not fit, as an error naming its component file.
fn mismatch<E: std::fmt::Display>(dir: &Path, name: &str) -> impl Fn(E) -> RunError {
    let file = component_path(dir, name).display().to_string();
    move |e: E| RunError::Mismatch {
        file: file.clone(),
        detail: e.to_string(),
    }
}

/// The model stage: the latent model (returned, every later stage reads its states) or the
/// observation ensemble. When it is new (trained again after a damaged file, say), what was
/// trained on the old one goes.
fn train_model(
    input: &TrainInput<'_>,
    t: &Transitions,
    stats: &crate::dataset::DatasetStats,
    stages: &mut Stages<'_>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<Option<LatentModel>, RunError> {
    let (cfg, dir, ds) = (&input.config, stages.dir, input.dataset);
    let dev = Default::default();
    let mut latent: Option<LatentModel> = None;
    let mut model_is_new = false;
    if input.algo.latent() {
        model_is_new = stages.run("latent", cfg.latent.max_epochs, on_event, &mut |tick| {
            let tl = train_latent::<TrainBackend>(ds, &cfg.latent, &dev, &mut |e, tr, va| {
                tick(EpochLoss {
                    epoch: e,
                    train: tr.total,
                    validation: va.total,
                })
            });
            let m = tl
                .to_planner_model(false)
                .map_err(mismatch(dir, "latent"))?;
            let curve = tl
                .curve
                .iter()
                .map(|(e, tr, va)| EpochLoss {
                    epoch: *e,
                    train: tr.total,
                    validation: va.total,
                })
                .collect();
            Ok((latent_component(&m), curve))
        })?;
        let file = component_path(dir, "latent");
        latent = Some(latent_from(
            &Component::read(dir, "latent", stages.manifest)?,
            &file,
        )?);
    }
    if input.algo.observation_model() {
        model_is_new = stages.run(
            "dynamics",
            cfg.ensemble.fit.max_epochs * cfg.ensemble.heads.max(1),
            on_event,
            &mut |tick| {
                let mut curve = Vec::new();
                let (m, curves) = train_ensemble::<TrainBackend>(
                    t,
                    &stats.observations,
                    &cfg.ensemble,
                    cfg.seed,
                    cfg.stage_held_out_seed(SplitStage::Model),
                    &dev,
                    &mut |_, e| tick(*e),
                )
                .map_err(mismatch(dir, "dynamics"))?;
                for c in curves {
                    curve.extend(c);
                }
                Ok((ensemble_component(&m), curve))
            },
        )?;
        let file = component_path(dir, "dynamics");
        ensemble_from(&Component::read(dir, "dynamics", stages.manifest)?, &file)?;
    }
    if model_is_new {
        let later = ["bc".to_string(), "value".into(), "q_b".into()]
            .into_iter()
            .chain((0..input.extrinsic.len()).map(|k| format!("q_c_{k}")));
        for name in later {
            let p = component_path(dir, &name);
            if p.exists() {
                std::fs::remove_file(&p).map_err(|e| RunError::Io {
                    file: p.display().to_string(),
                    detail: e.to_string(),
                })?;
            }
        }
    }
    Ok(latent)
}

/// What the BC policy and the critics read: latent states, or standardised observations whose
/// standardisation is folded into each exported first layer.
struct StageInputs<'a> {
    x: Vec<f32>,
    next_x: Vec<f32>,
    x_dim: usize,
    /// The observations' statistics to fold into first layers (None with a latent).
    fold: Option<&'a ColumnStats>,
}

impl<'a> StageInputs<'a> {
    fn new(
        latent: Option<&LatentModel>,
        t: &Transitions,
        stats: &'a crate::dataset::DatasetStats,
        dir: &Path,
    ) -> Result<Self, RunError> {
        Ok(match latent {
            Some(m) => {
                let err = mismatch(dir, "latent");
                let encode = |obs: &[f32]| -> Result<Vec<f32>, crate::nn::ShapeError> {
                    let rows =
                        crate::nn::Rows::new("observations", obs.to_vec(), t.len(), t.obs_dim)?;
                    Ok(m.encode_rows(&rows)?.into_vec())
                };
                Self {
                    x: encode(&t.obs).map_err(&err)?,
                    next_x: encode(&t.next_obs).map_err(&err)?,
                    x_dim: m.state_dim(),
                    fold: None,
                }
            }
            None => Self {
                x: standardized(&stats.observations, &t.obs),
                next_x: standardized(&stats.observations, &t.next_obs),
                x_dim: t.obs_dim,
                fold: Some(&stats.observations),
            },
        })
    }

    /// Folds the observations' standardisation into `net`'s first layer, so that the exported
    /// network reads raw observations.
    fn fold(&self, net: &mut DenseMlp) {
        if let Some(s) = self.fold {
            net.fold_input_standardization(0, &s.mean, &s.std);
        }
    }
}

/// BC: latent variants on z, BC on s, MBOP variants on (s, a_prev); `bc_heads` networks, head
/// 0 the one-head BC itself, head h stored as `bc_h`.
fn train_bc(
    input: &TrainInput<'_>,
    t: &Transitions,
    inputs: &StageInputs<'_>,
    stages: &mut Stages<'_>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<(), RunError> {
    let (cfg, dir) = (&input.config, stages.dir);
    let (x_dim, a) = (inputs.x_dim, t.act_dim);
    let uses_prev = input.algo.bc_reads_previous_action(cfg);
    let dev = Default::default();
    let heads = cfg.bc_head_count();
    stages.run("bc", cfg.bc.max_epochs * heads, on_event, &mut |tick| {
        // `raw_inputs` (refused with a latent): the observations as they are, nothing folded.
        let raw = cfg.bc.raw_inputs;
        let base = if raw { &t.obs } else { &inputs.x };
        let (bx, bd) = if uses_prev {
            (concat(base, x_dim, &previous_actions(t), a), x_dim + a)
        } else {
            (base.clone(), x_dim)
        };
        let loss = match cfg.bc.fixed_std {
            Some(_) if cfg.bc.squash_mean => FitLoss::SquashedMse,
            Some(_) => FitLoss::Mse,
            None => FitLoss::GaussianNll {
                beta: cfg.bc.nll_beta,
            },
        };
        let mut c = Component::default();
        let mut curve = Vec::new();
        for h in 0..heads {
            let data = FitData {
                x: &bx,
                y: &t.actions,
                x_dim: bd,
                y_dim: a,
                episode: &t.episode,
                split_seed: cfg.stage_held_out_seed(SplitStage::Bc),
                bootstrap_seed: None,
            };
            let f = fit_mlp::<TrainBackend>(
                data,
                loss,
                &cfg.bc,
                bc_head_seed(cfg.seed, h),
                &dev,
                &mut |e| tick(*e),
            );
            let mut net =
                DenseMlp::from_named("bc", &f.net.export("bc")).map_err(mismatch(dir, "bc"))?;
            if let Some(sd) = cfg.bc.fixed_std {
                net.append_constant_outputs(&vec![sd.ln() as f32; a]);
                if cfg.bc.squash_mean {
                    net.tanh_outputs = a;
                }
            }
            if !raw {
                inputs.fold(&mut net);
            }
            c.push_net(&super::checkpoint::bc_head_prefix(h), &net);
            curve.extend(f.curve);
        }
        Ok((c, curve))
    })?;
    Ok(())
}

/// MBOP's value: a regression of the truncated return on (x, a).
fn train_value(
    cfg: &TrainConfig,
    t: &Transitions,
    inputs: &StageInputs<'_>,
    rewards: &[f32],
    stages: &mut Stages<'_>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<(), RunError> {
    let (vc, dir, x_dim, a) = (&cfg.value, stages.dir, inputs.x_dim, t.act_dim);
    let dev = Default::default();
    stages.run("value", vc.fit.max_epochs, on_event, &mut |tick| {
        let g = truncated_returns(t, vc.horizon, vc.gamma, rewards);
        let scale = crate::model::fqe::q_scale_of(rewards, 0.0) * vc.horizon.max(1) as f64;
        let y: Vec<f32> = g.iter().map(|&v| (v as f64 / scale) as f32).collect();
        let vx = concat(&inputs.x, x_dim, &t.actions, a);
        let data = FitData {
            x: &vx,
            y: &y,
            x_dim: x_dim + a,
            y_dim: 1,
            episode: &t.episode,
            split_seed: cfg.stage_held_out_seed(SplitStage::Critics),
            bootstrap_seed: None,
        };
        let f = fit_mlp::<TrainBackend>(
            data,
            FitLoss::Mse,
            &vc.fit,
            cfg.seed ^ 0x7a1,
            &dev,
            &mut |e| tick(*e),
        );
        let mut net =
            DenseMlp::from_named("q", &f.net.export("q")).map_err(mismatch(dir, "value"))?;
        net.scale_output(scale as f32);
        inputs.fold(&mut net);
        let mut c = Component::default();
        c.push_net("q", &net);
        Ok((c, f.curve))
    })?;
    Ok(())
}

/// The FQE critics: Q_b of the data's own actions (where the algorithm has it), and Q_c of each
/// extrinsic policy. They differ only in the usable rows, the seed and a'.
fn train_critics(
    input: &TrainInput<'_>,
    t: &Transitions,
    inputs: &StageInputs<'_>,
    rewards: &[f32],
    stages: &mut Stages<'_>,
    on_event: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<(), RunError> {
    let (cfg, dir) = (&input.config, stages.dir);
    let (d, a) = (t.obs_dim, t.act_dim);
    let dev = Default::default();
    let fqe_epochs = cfg.fqe.td_steps() / cfg.fqe.log_every.max(1);
    let fqe_stage = |name: &str,
                     usable: &[bool],
                     seed: u64,
                     next_actions: &mut crate::model::fqe::NextActions<'_>,
                     tick: &mut dyn FnMut(EpochLoss)|
     -> Result<(Component, Vec<EpochLoss>), RunError> {
        let data = FqeData {
            x: &inputs.x,
            next_x: &inputs.next_x,
            actions: &t.actions,
            rewards,
            terminated: &t.terminated,
            usable,
            episode: &t.episode,
            split_seed: cfg.stage_held_out_seed(SplitStage::Critics),
            x_dim: inputs.x_dim,
            a_dim: a,
        };
        let f =
            fit_fqe::<TrainBackend>(data, &cfg.fqe, seed, &dev, next_actions, &mut |e| tick(*e))
                .map_err(mismatch(dir, name))?;
        let mut net = f.to_dense("q").map_err(mismatch(dir, name))?;
        inputs.fold(&mut net);
        let mut c = Component::default();
        c.push_net("q", &net);
        Ok((c, f.curve))
    };
    if input.algo.fqe_value(cfg) {
        // SARSA needs a': rows without one that still bootstrap cannot train.
        let usable: Vec<bool> = (0..t.len())
            .map(|i| t.has_next_action[i] || t.terminated[i])
            .collect();
        stages.run("q_b", fqe_epochs, on_event, &mut |tick| {
            fqe_stage(
                "q_b",
                &usable,
                cfg.seed ^ 0x9b,
                &mut |idx, _| Ok(crate::model::fit::gather(&t.next_actions, a, idx)),
                tick,
            )
        })?;
    }
    let all_rows = vec![true; t.len()];
    for (k, (_, actor)) in input.extrinsic.iter().enumerate() {
        let name = format!("q_c_{k}");
        let sac = match actor {
            ExtrinsicPolicy::Sac(s) => {
                Some(SacArm::from_actor(s, None, 1).map_err(mismatch(dir, &name))?)
            }
            ExtrinsicPolicy::Mlp(_) => None,
        };
        stages.run(&name, fqe_epochs, on_event, &mut |tick| {
            fqe_stage(
                &name,
                &all_rows,
                cfg.seed ^ (0x9c + k as u64),
                &mut |idx, rng| {
                    let s2 = crate::nn::Rows::new(
                        "next observations",
                        crate::model::fit::gather(&t.next_obs, d, idx),
                        idx.len(),
                        d,
                    )?;
                    match (&sac, actor) {
                        (Some(arm), _) => arm.sample(&s2, 1, rng).map(crate::nn::Rows::into_vec),
                        (None, ExtrinsicPolicy::Mlp(m)) => {
                            m.actions(&s2).map(crate::nn::Rows::into_vec)
                        }
                        (None, ExtrinsicPolicy::Sac(_)) => Err(crate::nn::ShapeError {
                            what: "SAC actor without its arm".into(),
                            got: 0,
                            rows: idx.len(),
                            cols: d,
                        }),
                    }
                },
                tick,
            )
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::tests::synthetic;

    #[test]
    fn one_head_bc_keys_are_those_made_before_bc_heads() {
        let mut cfg = TrainConfig::default();
        let (bc, seed) = (json(&cfg.bc), cfg.seed.to_string());
        // The key's form before `bc_heads` existed: the cached BCs of earlier runs.
        let before = key_of(&["DATA", "bc", &bc, &seed, "MODEL", "true"]);
        assert_eq!(bc_key("DATA", &cfg, "MODEL", true), before);
        assert_ne!(bc_key("DATA", &cfg, "MODEL", false), before);
        cfg.bc_heads = Some(1);
        let one = bc_key("DATA", &cfg, "MODEL", true);
        cfg.bc_heads = Some(3);
        let three = bc_key("DATA", &cfg, "MODEL", true);
        assert!(one != before && three != before && one != three);
    }

    #[test]
    fn previous_actions_and_truncated_returns_stay_inside_episodes() {
        let ds = synthetic(&[3, 2]);
        let t = ds.transitions();
        let a = t.act_dim;
        let prev = previous_actions(&t);
        assert!(prev[..a].iter().all(|&v| v == 0.0));
        assert_eq!(&prev[a..2 * a], &t.actions[..a]);
        assert!(
            prev[3 * a..4 * a].iter().all(|&v| v == 0.0),
            "episode 2 starts at zero"
        );
        let r = vec![1.0f32; t.len()];
        let g = truncated_returns(&t, 10, 1.0, &r);
        assert_eq!(g, vec![3.0, 2.0, 1.0, 2.0, 1.0]);
    }
}
