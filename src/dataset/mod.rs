//! Offline datasets: episodes of (N+1 observations, N actions, rewards, terminations,
//! truncations), read from D4RL HDF5 files and Minari datasets, written as Minari-compatible
//! datasets or D4RL files, and viewed as transitions for training.

mod d4rl;
pub mod episode_log;
mod error;
mod hdf5_io;
mod info;
mod minari;
mod stats;
mod transitions;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

pub use d4rl::{read_d4rl, write_d4rl};
pub use error::DatasetError;
pub use info::DatasetInfo;
pub use minari::{MinariDescription, read_minari, write_minari};
pub use stats::{ColumnStats, DatasetStats};
pub use transitions::Transitions;

use crate::task::ReferenceScores;

/// Which of `num_episodes` episodes are held out for validation: a seeded `fraction` of them
/// (rounded, at least one and never all when there are two or more; none of a single episode).
/// The one rule behind [`Dataset::split`] and the row-level split of every fit, so that all the
/// models of a run and `model-report` hold out the same episodes.
pub fn held_out_episodes(num_episodes: usize, fraction: f64, seed: u64) -> Vec<bool> {
    let mut order: Vec<usize> = (0..num_episodes).collect();
    order.shuffle(&mut Pcg64Mcg::seed_from_u64(seed));
    let n_val = if num_episodes >= 2 {
        let n = ((num_episodes as f64) * fraction.clamp(0.0, 1.0)).round() as usize;
        n.clamp(1, num_episodes - 1)
    } else {
        0
    };
    let mut held_out = vec![false; num_episodes];
    for &i in &order[..n_val] {
        held_out[i] = true;
    }
    held_out
}

/// Where a dataset was read from and what is known about it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// The file(s) or folder(s) it was read from.
    pub sources: Vec<String>,
    /// The simulator id recorded in the file (`Hopper-v5`), if any.
    pub env_id: Option<String>,
    /// The lmbope task it belongs to, when known (from `env_id` or the Minari id).
    pub task: Option<String>,
    /// D4RL quality (`random`, `medium`, ...), if recorded.
    pub quality: Option<String>,
    /// The behaviour policy's name, if recorded.
    pub policy: Option<String>,
    /// The generator's seed recorded in the file, if any.
    pub seed: Option<i64>,
    /// The Minari dataset id, if any.
    pub dataset_id: Option<String>,
    /// Reference scores the dataset carries (Minari `ref_min_score` / `ref_max_score`).
    pub reference_scores: Option<ReferenceScores>,
    /// Episode ends found on read that the file did not mark (D4RL pitfalls): a
    /// `next_observations[t]` that is not `observations[t+1]`, or data ending mid-episode.
    /// Such episodes end truncated.
    pub unmarked_episode_ends: usize,
    /// Episodes dropped because they held NaN or infinite values (`--drop-nonfinite`).
    pub dropped_nonfinite_episodes: usize,
    /// Transitions dropped because the file had no next observation for them (D4RL files
    /// without `next_observations`: the last step of each episode).
    pub dropped_last_steps: usize,
}

/// One episode's arrays, owned; the unit a reader hands to [`Dataset::push_episode`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeData {
    /// (N+1) x obs_dim, row-major.
    pub observations: Vec<f32>,
    /// N x act_dim.
    pub actions: Vec<f32>,
    /// N rewards.
    pub rewards: Vec<f32>,
    /// N flags: the episode terminated after this step.
    pub terminations: Vec<bool>,
    /// N flags: the episode was truncated after this step.
    pub truncations: Vec<bool>,
    /// Optional N x nq MuJoCo positions before each step.
    pub qpos: Option<Vec<f64>>,
    /// Optional N x nv MuJoCo velocities before each step.
    pub qvel: Option<Vec<f64>>,
}

/// A borrowed view of one episode.
#[derive(Debug, Clone, Copy)]
pub struct Episode<'a> {
    /// (N+1) x obs_dim.
    pub observations: &'a [f32],
    /// N x act_dim.
    pub actions: &'a [f32],
    /// N rewards.
    pub rewards: &'a [f32],
    /// N termination flags.
    pub terminations: &'a [bool],
    /// N truncation flags.
    pub truncations: &'a [bool],
}

impl Episode<'_> {
    /// Steps (transitions) in the episode.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True for an episode of no steps (never stored).
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Sum of rewards.
    pub fn episode_return(&self) -> f64 {
        self.rewards.iter().map(|&r| r as f64).sum()
    }

    /// Whether the episode ended by termination.
    pub fn terminated(&self) -> bool {
        self.terminations.last().copied().unwrap_or(false)
    }
}

/// Episodes stored column-wise: episode `i` owns transitions `starts[i]..starts[i+1]` and
/// observation rows `starts[i] + i ..= starts[i+1] + i`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Provenance and what is known about the data.
    pub meta: DatasetMeta,
    obs_dim: usize,
    act_dim: usize,
    observations: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminations: Vec<bool>,
    truncations: Vec<bool>,
    starts: Vec<usize>,
    /// (nq, nv, qpos, qvel) per transition, when every episode carries them.
    states: Option<(usize, usize, Vec<f64>, Vec<f64>)>,
}

impl Dataset {
    /// An empty dataset of the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize, meta: DatasetMeta) -> Self {
        Self {
            meta,
            obs_dim,
            act_dim,
            observations: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            terminations: Vec::new(),
            truncations: Vec::new(),
            starts: vec![0],
            states: None,
        }
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Number of episodes.
    pub fn num_episodes(&self) -> usize {
        self.starts.len() - 1
    }

    /// Number of transitions (steps).
    pub fn num_transitions(&self) -> usize {
        self.rewards.len()
    }

    /// MuJoCo (nq, nv) when the dataset carries states before each step.
    pub fn state_dims(&self) -> Option<(usize, usize)> {
        self.states.as_ref().map(|s| (s.0, s.1))
    }

    /// Episode `i`.
    pub fn episode(&self, i: usize) -> Episode<'_> {
        let (a, b) = (self.starts[i], self.starts[i + 1]);
        Episode {
            observations: &self.observations[(a + i) * self.obs_dim..(b + i + 1) * self.obs_dim],
            actions: &self.actions[a * self.act_dim..b * self.act_dim],
            rewards: &self.rewards[a..b],
            terminations: &self.terminations[a..b],
            truncations: &self.truncations[a..b],
        }
    }

    /// Every episode in order.
    pub fn episodes(&self) -> impl Iterator<Item = Episode<'_>> {
        (0..self.num_episodes()).map(|i| self.episode(i))
    }

    /// The MuJoCo state (qpos, qvel) before step `t` of episode `i`, when known.
    pub fn state(&self, i: usize, t: usize) -> Option<(&[f64], &[f64])> {
        let (nq, nv, qpos, qvel) = self.states.as_ref()?;
        let k = self.starts[i] + t;
        Some((&qpos[k * nq..(k + 1) * nq], &qvel[k * nv..(k + 1) * nv]))
    }

    /// Appends an episode after checking its shapes; `what` names it in errors.
    pub fn push_episode(&mut self, ep: EpisodeData, what: &str) -> Result<(), DatasetError> {
        let n = ep.rewards.len();
        let bad = |m: String| DatasetError::Shape {
            what: what.to_string(),
            detail: m,
        };
        if n == 0 {
            return Err(bad("the episode has no steps".into()));
        }
        if ep.observations.len() != (n + 1) * self.obs_dim {
            return Err(bad(format!(
                "{} observation values for {n} steps of {} dims: expected (N+1) x obs_dim = {}",
                ep.observations.len(),
                self.obs_dim,
                (n + 1) * self.obs_dim
            )));
        }
        if ep.actions.len() != n * self.act_dim {
            return Err(bad(format!(
                "{} action values for {n} steps of {} dims: expected {}",
                ep.actions.len(),
                self.act_dim,
                n * self.act_dim
            )));
        }
        if ep.terminations.len() != n || ep.truncations.len() != n {
            return Err(bad(format!(
                "{} rewards, {} terminations, {} truncations: expected one of each per step",
                n,
                ep.terminations.len(),
                ep.truncations.len()
            )));
        }
        if let Some(t) = (0..n - 1).find(|&t| ep.terminations[t]) {
            return Err(bad(format!(
                "terminated at step {t}, before its last step {}",
                n - 1
            )));
        }
        // States: kept only while every episode has them.
        match (&ep.qpos, &ep.qvel, self.num_episodes()) {
            (Some(q), Some(v), 0) if q.len() % n == 0 && v.len() % n == 0 => {
                self.states = Some((q.len() / n, v.len() / n, q.clone(), v.clone()));
            }
            (Some(q), Some(v), _) => match &mut self.states {
                Some((nq, nv, sq, sv)) if q.len() == n * *nq && v.len() == n * *nv => {
                    sq.extend_from_slice(q);
                    sv.extend_from_slice(v);
                }
                _ => self.states = None,
            },
            _ => self.states = None,
        }
        self.observations.extend_from_slice(&ep.observations);
        self.actions.extend_from_slice(&ep.actions);
        self.rewards.extend_from_slice(&ep.rewards);
        self.terminations.extend_from_slice(&ep.terminations);
        self.truncations.extend_from_slice(&ep.truncations);
        self.starts.push(self.rewards.len());
        Ok(())
    }

    /// Copies episode `i` out as owned data.
    pub fn episode_data(&self, i: usize) -> EpisodeData {
        let e = self.episode(i);
        let (qpos, qvel) = match &self.states {
            Some((nq, nv, q, v)) => {
                let (a, b) = (self.starts[i], self.starts[i + 1]);
                (
                    Some(q[a * nq..b * nq].to_vec()),
                    Some(v[a * nv..b * nv].to_vec()),
                )
            }
            None => (None, None),
        };
        EpisodeData {
            observations: e.observations.to_vec(),
            actions: e.actions.to_vec(),
            rewards: e.rewards.to_vec(),
            terminations: e.terminations.to_vec(),
            truncations: e.truncations.to_vec(),
            qpos,
            qvel,
        }
    }

    /// Appends every episode of `other` (same dims), e.g. medium + expert = medium-expert.
    pub fn extend(&mut self, other: &Dataset) -> Result<(), DatasetError> {
        if other.obs_dim != self.obs_dim || other.act_dim != self.act_dim {
            return Err(DatasetError::Mismatch(format!(
                "cannot join datasets of (obs {}, act {}) and (obs {}, act {}) dims: {} + {}",
                self.obs_dim,
                self.act_dim,
                other.obs_dim,
                other.act_dim,
                self.meta.sources.join(", "),
                other.meta.sources.join(", ")
            )));
        }
        for i in 0..other.num_episodes() {
            self.push_episode(
                other.episode_data(i),
                &format!("episode {i} of {}", other.meta.sources.join(", ")),
            )?;
        }
        let m = &other.meta;
        self.meta.sources.extend(m.sources.iter().cloned());
        self.meta.unmarked_episode_ends += m.unmarked_episode_ends;
        self.meta.dropped_nonfinite_episodes += m.dropped_nonfinite_episodes;
        self.meta.dropped_last_steps += m.dropped_last_steps;
        if self.meta.task != m.task {
            self.meta.task = None;
        }
        if self.meta.quality != m.quality {
            self.meta.quality = match (&self.meta.quality, &m.quality) {
                (Some(a), Some(b)) => Some(format!("{a}+{b}")),
                _ => None,
            };
        }
        Ok(())
    }

    /// A dataset of the episodes `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Dataset {
        let mut out = Dataset::new(self.obs_dim, self.act_dim, self.meta.clone());
        for &i in indices {
            // Episodes of a valid dataset stay valid.
            let _ = out.push_episode(self.episode_data(i), "selected episode");
        }
        out
    }

    /// About `size` transitions, whole episodes first: episodes are taken in a seeded random
    /// order while they fit; the next one is cut to fill the rest, its last kept step marked
    /// truncated. Datasets smaller than `size` are returned whole.
    pub fn subsample(&self, size: usize, seed: u64) -> Dataset {
        if size >= self.num_transitions() {
            return self.clone();
        }
        let mut order: Vec<usize> = (0..self.num_episodes()).collect();
        order.shuffle(&mut Pcg64Mcg::seed_from_u64(seed));
        let mut out = Dataset::new(self.obs_dim, self.act_dim, self.meta.clone());
        for i in order {
            let left = size - out.num_transitions();
            if left == 0 {
                break;
            }
            let mut ep = self.episode_data(i);
            let n = ep.rewards.len();
            if n > left {
                ep.observations.truncate((left + 1) * self.obs_dim);
                ep.actions.truncate(left * self.act_dim);
                ep.rewards.truncate(left);
                ep.terminations.truncate(left);
                ep.truncations.truncate(left);
                ep.terminations[left - 1] = false;
                ep.truncations[left - 1] = true;
                if let (Some(q), Some(v), Some((nq, nv))) =
                    (&mut ep.qpos, &mut ep.qvel, self.state_dims())
                {
                    q.truncate(left * nq);
                    v.truncate(left * nv);
                }
            }
            let _ = out.push_episode(ep, "sub-sampled episode");
        }
        out
    }

    /// Splits by episode into (train, validation): a seeded `fraction` of the episodes (at
    /// least one when there are two or more) go to validation.
    pub fn split(&self, fraction: f64, seed: u64) -> (Dataset, Dataset) {
        let held_out = held_out_episodes(self.num_episodes(), fraction, seed);
        let (val, train): (Vec<usize>, Vec<usize>) =
            (0..held_out.len()).partition(|&i| held_out[i]);
        (self.select(&train), self.select(&val))
    }

    /// Summary figures (`lmbope data info`).
    pub fn info(&self) -> DatasetInfo {
        DatasetInfo::of(self)
    }

    /// The transition view for training.
    pub fn transitions(&self) -> Transitions {
        Transitions::of(self)
    }

    /// Per-column statistics for standardisation.
    pub fn stats(&self) -> DatasetStats {
        DatasetStats::of(self)
    }

    /// Checks that the observation and action sizes fit `spec`.
    pub fn check_fits(&self, spec: &crate::task::TaskSpec) -> Result<(), DatasetError> {
        if self.obs_dim != spec.obs_dim || self.act_dim != spec.act_dim {
            return Err(DatasetError::Mismatch(format!(
                "{}: observations of {} dims and actions of {} dims do not fit task {} \
                 (observations {}, actions {})",
                self.meta.sources.join(", "),
                self.obs_dim,
                self.act_dim,
                spec.name,
                spec.obs_dim,
                spec.act_dim
            )));
        }
        Ok(())
    }
}

/// Options for reading datasets.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReadOptions {
    /// Drop episodes that hold NaN or infinite values instead of refusing the file.
    pub drop_nonfinite: bool,
}

/// The lmbope task of a simulator id (`Hopper-v5` -> `hopper`) or a Minari dataset id
/// (`mujoco/hopper/medium-v0` -> `hopper`).
pub fn task_of_id(id: &str) -> Option<String> {
    let l = id.to_ascii_lowercase();
    let known = [
        ("hopper", "hopper"),
        ("halfcheetah", "halfcheetah"),
        ("half_cheetah", "halfcheetah"),
        ("walker2d", "walker2d"),
        ("humanoid-run", "humanoid-run"),
        ("humanoid_run", "humanoid-run"),
        ("humanoid-walk", "humanoid-walk"),
        ("humanoid_walk", "humanoid-walk"),
        ("quadruped-run", "quadruped-run"),
        ("quadruped_run", "quadruped-run"),
        ("quadruped-walk", "quadruped-walk"),
        ("quadruped_walk", "quadruped-walk"),
    ];
    known
        .iter()
        .find(|(k, _)| l.contains(k))
        .map(|(_, t)| t.to_string())
}

/// Reads one dataset, detecting its format: a Minari dataset folder (with `data/metadata.json`
/// and `data/main_data.hdf5`), a Minari `main_data.hdf5`, or a flat D4RL HDF5 file.
pub fn read(path: &std::path::Path, opts: ReadOptions) -> Result<Dataset, DatasetError> {
    if path.is_dir() || path.file_name().is_some_and(|n| n == "main_data.hdf5") {
        return read_minari(path, opts);
    }
    if !path.exists() {
        return Err(DatasetError::NotFound(path.display().to_string()));
    }
    if hdf5_io::is_minari_file(path)? {
        return read_minari(path, opts);
    }
    read_d4rl(path, opts)
}

/// Reads several datasets and joins them in order (walker2d's medium-expert is
/// `medium.hdf5` then `expert.hdf5`).
pub fn read_all(paths: &[std::path::PathBuf], opts: ReadOptions) -> Result<Dataset, DatasetError> {
    let Some((first, rest)) = paths.split_first() else {
        return Err(DatasetError::NotFound("no dataset path given".into()));
    };
    let mut ds = read(first, opts)?;
    for p in rest {
        ds.extend(&read(p, opts)?)?;
    }
    Ok(ds)
}

#[cfg(test)]
pub(crate) mod tests;
