//! A run directory: what was trained, with what, and the trained networks.
//!
//! ```text
//! RUN/run.json              RunManifest: format, library version, algo, task, dataset, extrinsic files, config
//! RUN/config.toml           the resolved TrainConfig (for people; run.json is what is read)
//! RUN/<component>.safetensors   networks (PyTorch layout) and statistics, metadata: format,
//!                           library version, algo, task, component
//! RUN/extrinsic_<k>.safetensors copies of the extrinsic actors
//! RUN/curves/<stage>.csv    loss curves
//! ```
//! A component file is written (temporary name, then rename) when its stage ends, so a killed
//! `train` resumes at the first missing one. Loading checks the format, library version, algo
//! and task of every file against the manifest, and its tensors (sizes, finite values, and the
//! `checksum` of the metadata: FNV-1a over names, shapes and values, which every stored file
//! must carry), and fails with a message naming the file; `train` trains a stage whose file
//! fails again.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Algo, TrainConfig};
use crate::dataset::ColumnStats;
use crate::nn::{DenseMlp, LayoutError, NamedTensor, TensorFile};

/// Version of the run layout; bumped when files change meaning.
pub const RUN_FORMAT: u32 = 1;

/// The library version that writes and accepts runs.
pub const LIBRARY_VERSION: &str = env!("CARGO_PKG_VERSION");

/// What `run.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunManifest {
    /// [`RUN_FORMAT`] of the writer.
    pub format: u32,
    /// Library version of the writer.
    pub library_version: String,
    /// The algorithm.
    pub algo: Algo,
    /// The task the dataset is of.
    pub task: String,
    /// The dataset as given: `train`'s paths joined by ` + `, or an experiment cell's
    /// `NAME:PATH+PATH` (its `[[datasets]]` entry, paths relative to the experiment file); see
    /// [`Self::dataset_paths`].
    pub dataset: String,
    /// Transitions in the dataset.
    pub transitions: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// The extrinsic policy files as given (copied into the run as `extrinsic_<k>`).
    pub extrinsic: Vec<String>,
    /// The resolved configuration.
    pub config: TrainConfig,
    /// The dataset's own reference returns (its Minari metadata), when it carries them:
    /// evaluations in a DeepMind Control task normalise with them
    /// ([`crate::task::TaskSpec::score_reference`]) and report the other normalisation too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset_reference: Option<crate::task::ReferenceScores>,
    /// How each model stage's training ended (epochs, best epoch, patience or budget), written
    /// when the run's training ends; empty in runs made before it was recorded. Not part of
    /// the run's identity: a resumed run records it again.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub stages: std::collections::BTreeMap<String, crate::model::early_stop::StageStop>,
}

/// Errors of run directories.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A file could not be read or written.
    #[error("{file}: {detail}")]
    Io {
        /// The file.
        file: String,
        /// What failed.
        detail: String,
    },
    /// A failure whose message names its file already.
    #[error("{0}")]
    Named(String),
    /// A file does not belong to this run or this library.
    #[error("{file}: {detail}")]
    Mismatch {
        /// The file.
        file: String,
        /// What differs and what was expected.
        detail: String,
    },
}

impl From<crate::nn::TensorFileError> for RunError {
    /// Keeps the file and the detail apart, so the path is printed once.
    fn from(e: crate::nn::TensorFileError) -> Self {
        match e {
            crate::nn::TensorFileError::Io { file, detail } => Self::Io { file, detail },
            crate::nn::TensorFileError::Layout { file, detail } => Self::Mismatch { file, detail },
        }
    }
}

fn io(file: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Io {
        file: file.display().to_string(),
        detail: e.to_string(),
    }
}

/// Writes `bytes` to `path` through a temporary name, removed again when the write fails.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    }
    crate::atomic_file::write(path, bytes).map_err(|e| io(path, e))
}

/// The checksum of tensors: FNV-1a over each tensor's name, shape and values, in name order.
pub fn checksum(tensors: &[NamedTensor]) -> String {
    let mut sorted: Vec<&NamedTensor> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.name.cmp(&b.name));
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut feed = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for t in sorted {
        feed(t.name.as_bytes());
        feed(&[0]);
        for &s in &t.shape {
            feed(&(s as u64).to_le_bytes());
        }
        for v in &t.data {
            feed(&v.to_le_bytes());
        }
    }
    format!("{h:016x}")
}

/// Checks tensors: each holds as many values as its shape says, every value is finite, and
/// the metadata's `checksum` (when present: freshly trained tensors have none yet) matches.
/// Tensors read from a file go through [`verify_stored`], which requires the checksum.
pub fn verify_tensors(
    tensors: &[NamedTensor],
    metadata: &HashMap<String, String>,
) -> Result<(), LayoutError> {
    for t in tensors {
        let n: usize = t.shape.iter().product();
        if n != t.data.len() {
            return Err(LayoutError::Length {
                tensor: t.name.clone(),
                len: t.data.len(),
                shape: t.shape.clone(),
                expected: n,
            });
        }
        if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(LayoutError::NonFinite {
                tensor: t.name.clone(),
                value: t.data[i],
                index: i,
            });
        }
    }
    if let Some(want) = metadata.get("checksum") {
        let got = checksum(tensors);
        if &got != want {
            return Err(LayoutError::Checksum(format!(
                "checksum {got} of the tensors differs from the {want} written with them: the \
                 file was altered or damaged"
            )));
        }
    }
    Ok(())
}

/// Checks tensors read from a stored stage (a run's component, a cache entry): as
/// [`verify_tensors`], and the checksum must be there. This library has written one into
/// every such file, so a file without it was written by something else, or edited (its
/// weights scaled, say): refused rather than trusted.
pub fn verify_stored(
    tensors: &[NamedTensor],
    metadata: &HashMap<String, String>,
) -> Result<(), LayoutError> {
    if !metadata.contains_key("checksum") {
        return Err(LayoutError::Checksum(
            "no checksum in its metadata (every stage file this library writes has one): it \
             was not written by lmbope or was edited"
                .into(),
        ));
    }
    verify_tensors(tensors, metadata)
}

impl RunManifest {
    /// The files of [`Self::dataset`], relative ones joined onto `base` when given (for an
    /// experiment cell, the folder of its experiment file). The two recorded forms: `train`'s
    /// `A + B`, and the experiment runner's `NAME:A+B`, told apart by a name that holds no
    /// path separator and a whole string that is not itself an existing file.
    pub fn dataset_paths(&self, base: Option<&Path>) -> Vec<std::path::PathBuf> {
        let s = self.dataset.as_str();
        let listed: Vec<&str> = match s.split_once(':') {
            Some((name, rest))
                if !name.is_empty()
                    && !name.contains(['/', '\\'])
                    && !rest.is_empty()
                    && !Path::new(s).exists() =>
            {
                rest.split('+').collect()
            }
            _ => s.split(" + ").collect(),
        };
        listed
            .into_iter()
            .map(|p| match base {
                Some(b) if Path::new(p).is_relative() => b.join(p),
                _ => std::path::PathBuf::from(p),
            })
            .collect()
    }

    /// `DIR/run.json`.
    pub fn path(dir: &Path) -> PathBuf {
        dir.join("run.json")
    }

    /// Reads and checks `DIR/run.json`.
    pub fn read(dir: &Path) -> Result<Self, RunError> {
        let p = Self::path(dir);
        let text = std::fs::read_to_string(&p).map_err(|e| {
            io(
                &p,
                format!(
                    "{e} (is {} a run directory made by `lmbope train`?)",
                    dir.display()
                ),
            )
        })?;
        // Check the version fields before the rest, so an old layout gets the version message.
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| io(&p, e))?;
        let format = v.get("format").and_then(|f| f.as_u64());
        let version = v.get("library_version").and_then(|f| f.as_str());
        if format != Some(RUN_FORMAT as u64) || version != Some(LIBRARY_VERSION) {
            return Err(RunError::Mismatch {
                file: p.display().to_string(),
                detail: format!(
                    "made by lmbope {} (run format {}); this is lmbope {LIBRARY_VERSION} (run \
                     format {RUN_FORMAT}): train the run again with this version",
                    version.unwrap_or("?"),
                    format.map_or("?".into(), |f| f.to_string())
                ),
            });
        }
        serde_json::from_value(v).map_err(|e| io(&p, e))
    }

    /// Writes `DIR/run.json` and `DIR/config.toml`.
    pub fn write(&self, dir: &Path) -> Result<(), RunError> {
        let json = serde_json::to_string_pretty(self).map_err(|e| io(dir, e))?;
        write_atomic(&Self::path(dir), json.as_bytes())?;
        let toml = toml::to_string(&self.config).map_err(|e| io(dir, e))?;
        write_atomic(&dir.join("config.toml"), toml.as_bytes())
    }

    /// Metadata stamped into each component file.
    fn metadata(&self, component: &str) -> HashMap<String, String> {
        HashMap::from([
            ("format".into(), RUN_FORMAT.to_string()),
            ("library_version".into(), LIBRARY_VERSION.into()),
            ("algo".into(), self.algo.name().into()),
            ("task".into(), self.task.clone()),
            ("component".into(), component.into()),
        ])
    }
}

/// A component's tensors under construction or as read.
#[derive(Debug, Clone, Default)]
pub struct Component {
    /// The tensors.
    pub tensors: Vec<NamedTensor>,
}

impl Component {
    /// Adds a network under `prefix`.
    pub fn push_net(&mut self, prefix: &str, net: &DenseMlp) {
        self.tensors.extend(net.to_named(prefix));
    }

    /// Adds statistics as `NAME.mean` / `NAME.std`.
    pub fn push_stats(&mut self, name: &str, s: &ColumnStats) {
        for (suffix, v) in [("mean", &s.mean), ("std", &s.std)] {
            self.tensors.push(NamedTensor {
                name: format!("{name}.{suffix}"),
                shape: vec![v.len()],
                data: v.iter().map(|&x| x as f32).collect(),
            });
        }
    }

    /// Adds a scalar.
    pub fn push_scalar(&mut self, name: &str, v: f32) {
        self.tensors.push(NamedTensor {
            name: name.into(),
            shape: vec![1],
            data: vec![v],
        });
    }

    /// The network under `prefix`.
    pub fn net(&self, file: &Path, prefix: &str) -> Result<DenseMlp, RunError> {
        DenseMlp::from_named(prefix, &self.tensors).map_err(|d| RunError::Mismatch {
            file: file.display().to_string(),
            detail: d.to_string(),
        })
    }

    /// Statistics `NAME.mean` / `NAME.std`.
    pub fn stats(&self, file: &Path, name: &str) -> Result<ColumnStats, RunError> {
        let get = |suffix: &str| {
            self.tensors
                .iter()
                .find(|t| t.name == format!("{name}.{suffix}"))
                .map(|t| t.data.iter().map(|&x| x as f64).collect::<Vec<f64>>())
                .ok_or_else(|| RunError::Mismatch {
                    file: file.display().to_string(),
                    detail: format!("no tensor '{name}.{suffix}'"),
                })
        };
        Ok(ColumnStats {
            mean: get("mean")?,
            std: get("std")?,
        })
    }

    /// Writes the component `name` of the run in `dir`.
    pub fn write(&self, dir: &Path, name: &str, m: &RunManifest) -> Result<(), RunError> {
        let p = component_path(dir, name);
        let mut metadata = m.metadata(name);
        metadata.insert("checksum".into(), checksum(&self.tensors));
        TensorFile {
            tensors: self.tensors.clone(),
            metadata,
        }
        .write(&p)
        .map_err(RunError::from)
    }

    /// Reads component `name` of the run in `dir`, checking that it belongs to the run.
    pub fn read(dir: &Path, name: &str, m: &RunManifest) -> Result<Self, RunError> {
        let p = component_path(dir, name);
        let f = TensorFile::read(&p)?;
        for (k, want) in m.metadata(name) {
            let got = f.metadata.get(&k).map(String::as_str).unwrap_or("(none)");
            if got != want {
                return Err(RunError::Mismatch {
                    file: p.display().to_string(),
                    detail: format!(
                        "metadata '{k}' is '{got}', expected '{want}': the file belongs to \
                         another run, algorithm or library version"
                    ),
                });
            }
        }
        verify_stored(&f.tensors, &f.metadata).map_err(|e| RunError::Mismatch {
            file: p.display().to_string(),
            detail: e.to_string(),
        })?;
        Ok(Self { tensors: f.tensors })
    }
}

/// Tensor prefix of BC head `h` in the `bc` component: `bc`, then `bc_1`, `bc_2`, ...
pub fn bc_head_prefix(h: usize) -> String {
    if h == 0 {
        "bc".into()
    } else {
        format!("bc_{h}")
    }
}

/// `DIR/NAME.safetensors`.
pub fn component_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.safetensors"))
}

/// Writes a loss curve as CSV (`step,train,validation`) to `DIR/curves/NAME.csv`.
pub fn write_curve(
    dir: &Path,
    name: &str,
    curve: &[crate::model::fit::EpochLoss],
) -> Result<(), RunError> {
    let mut s = String::from("step,train,validation\n");
    for e in curve {
        s.push_str(&format!("{},{},{}\n", e.epoch, e.train, e.validation));
    }
    write_atomic(
        &dir.join("curves").join(format!("{name}.csv")),
        s.as_bytes(),
    )
}

/// The loss curve `DIR/curves/NAME.csv` as [`write_curve`] wrote it; None when there is none
/// (a stage taken from a cache entry made without one).
pub fn read_curve(
    dir: &Path,
    name: &str,
) -> Result<Option<Vec<crate::model::fit::EpochLoss>>, RunError> {
    let p = dir.join("curves").join(format!("{name}.csv"));
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(&p, e)),
    };
    let mut curve = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let bad = || RunError::Mismatch {
            file: p.display().to_string(),
            detail: format!("line {}: '{line}'; expected `step,train,validation`", i + 1),
        };
        let v: Vec<&str> = line.split(',').collect();
        let [step, train, validation] = v[..] else {
            return Err(bad());
        };
        curve.push(crate::model::fit::EpochLoss {
            epoch: step.parse().map_err(|_| bad())?,
            train: train.parse().map_err(|_| bad())?,
            validation: validation.parse().map_err(|_| bad())?,
        });
    }
    Ok(Some(curve))
}

use crate::model::inference::{LatentModel, ObservationModel};

/// The latent model's tensors: `e.*`, `d.*`, `f<k>.*`, `obs_stats.*`, `reward_stats.*`, and
/// the scalar `residual` (1) for a residual transition (absent, as in files made before it
/// existed: a direct one).
pub fn latent_component(m: &LatentModel) -> Component {
    let mut c = Component::default();
    c.push_net("e", &m.encoder);
    c.push_net("d", &m.decoder);
    for (k, h) in m.heads.iter().enumerate() {
        c.push_net(&format!("f{k}"), h);
    }
    c.push_stats("obs_stats", &m.obs_stats);
    c.push_stats("reward_stats", &m.reward_stats);
    if m.residual {
        c.push_scalar("residual", 1.0);
    }
    c
}

/// The latent model of [`latent_component`]'s tensors.
pub fn latent_from(c: &Component, file: &Path) -> Result<LatentModel, RunError> {
    let mut heads = Vec::new();
    while c
        .tensors
        .iter()
        .any(|t| t.name == format!("f{}.0.weight", heads.len()))
    {
        heads.push(c.net(file, &format!("f{}", heads.len()))?);
    }
    if heads.is_empty() {
        return Err(RunError::Mismatch {
            file: file.display().to_string(),
            detail: "no latent dynamics head 'f0'".into(),
        });
    }
    let residual = match c.tensors.iter().find(|t| t.name == "residual") {
        None => false,
        Some(t) if t.data == [1.0] => true,
        Some(t) => {
            return Err(RunError::Mismatch {
                file: file.display().to_string(),
                detail: format!("tensor 'residual' is {:?}; expected [1.0]", t.data),
            });
        }
    };
    Ok(LatentModel {
        residual,
        obs_stats: c.stats(file, "obs_stats")?,
        reward_stats: c.stats(file, "reward_stats")?,
        encoder: c.net(file, "e")?,
        decoder: c.net(file, "d")?,
        with_disagreement: heads.len() > 1,
        mean_reward_over_heads: false,
        heads,
        parallel: false,
    })
}

/// The observation ensemble's tensors: `h<k>.*` and the three statistics.
pub fn ensemble_component(m: &ObservationModel) -> Component {
    let mut c = Component::default();
    for (k, h) in m.heads.iter().enumerate() {
        c.push_net(&format!("h{k}"), h);
    }
    c.push_stats("obs_stats", &m.obs_stats);
    c.push_stats("delta_stats", &m.delta_stats);
    c.push_stats("reward_stats", &m.reward_stats);
    c
}

/// The observation ensemble of [`ensemble_component`]'s tensors.
pub fn ensemble_from(c: &Component, file: &Path) -> Result<ObservationModel, RunError> {
    let mut heads = Vec::new();
    while c
        .tensors
        .iter()
        .any(|t| t.name == format!("h{}.0.weight", heads.len()))
    {
        heads.push(c.net(file, &format!("h{}", heads.len()))?);
    }
    if heads.is_empty() {
        return Err(RunError::Mismatch {
            file: file.display().to_string(),
            detail: "no ensemble head 'h0'".into(),
        });
    }
    Ok(ObservationModel {
        obs_stats: c.stats(file, "obs_stats")?,
        delta_stats: c.stats(file, "delta_stats")?,
        reward_stats: c.stats(file, "reward_stats")?,
        with_disagreement: heads.len() > 1,
        mean_reward_over_heads: false,
        heads,
        parallel: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(dataset: &str) -> RunManifest {
        RunManifest {
            format: RUN_FORMAT,
            library_version: String::new(),
            algo: Algo::LMbop,
            task: "hopper".into(),
            dataset: dataset.into(),
            transitions: 0,
            obs_dim: 11,
            act_dim: 3,
            extrinsic: Vec::new(),
            config: TrainConfig::default(),
            dataset_reference: None,
            stages: Default::default(),
        }
    }

    #[test]
    fn dataset_paths_read_both_recorded_forms() {
        // `train --dataset a.hdf5 --dataset b.hdf5`.
        let m = manifest("data/a.hdf5 + /abs/b.hdf5");
        assert_eq!(
            m.dataset_paths(None),
            [PathBuf::from("data/a.hdf5"), PathBuf::from("/abs/b.hdf5")]
        );
        assert_eq!(
            m.dataset_paths(Some(Path::new("base"))),
            [
                PathBuf::from("base/data/a.hdf5"),
                PathBuf::from("/abs/b.hdf5")
            ]
        );
        // An experiment cell: `NAME:PATH+PATH`, relative to the experiment file.
        let m = manifest("walker2d-medium-expert:../../d/medium.hdf5+../../d/expert.hdf5");
        assert_eq!(
            m.dataset_paths(Some(Path::new("experiments"))),
            [
                PathBuf::from("experiments/../../d/medium.hdf5"),
                PathBuf::from("experiments/../../d/expert.hdf5")
            ]
        );
        // A path with a colon in a folder's name stays a path.
        let m = manifest("runs/a:b/x.hdf5");
        assert_eq!(m.dataset_paths(None), [PathBuf::from("runs/a:b/x.hdf5")]);
    }
}
