//! Minari datasets (minari 0.5, HDF5 storage): a folder `NAME-vN/` holding
//! `data/metadata.json` and `data/main_data.hdf5`, the latter with one group `episode_i` per
//! episode (`observations` (N+1, d), `actions` (N, a), `rewards`, `terminations`,
//! `truncations`; attributes `id`, `total_steps`, `seed`).
//!
//! Written datasets load with `minari.load_dataset(ID)` where `MINARI_DATASETS_PATH` points at
//! the folder two levels above (`ROOT/NAMESPACE/NAME-vN`), and read back identically with h5py.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use super::hdf5_io::{
    first_nonfinite, hdf5_err, open, read_f32, read_flags, temp_sibling, write_err, write_f32,
    write_flags, write_int_attr,
};
use super::{Dataset, DatasetError, DatasetMeta, EpisodeData, ReadOptions, task_of_id};
use crate::task::ReferenceScores;

/// The (metadata.json, main_data.hdf5) of a Minari path: the dataset folder, its `data/`
/// folder, or `main_data.hdf5` itself.
fn locate(path: &Path) -> (PathBuf, PathBuf) {
    let data = if path.is_file() {
        path.parent().map(Path::to_path_buf).unwrap_or_default()
    } else if path.join("data").is_dir() {
        path.join("data")
    } else {
        path.to_path_buf()
    };
    (data.join("metadata.json"), data.join("main_data.hdf5"))
}

/// Reads a Minari dataset.
pub fn read_minari(path: &Path, opts: ReadOptions) -> Result<Dataset, DatasetError> {
    let (meta_path, main) = locate(path);
    let metadata = read_metadata(path, &meta_path)?;
    let f = open(&main)?;
    let file = main.display().to_string();
    let names = episode_names(&f, &main, metadata.as_ref())?;
    let mut meta = meta_of(path, &meta_path, metadata.as_ref())?;
    let mut ds: Option<Dataset> = None;
    for name in &names {
        let g = f
            .group(name)
            .map_err(|e| hdf5_err(&main, format!("group '{name}': {e}")))?;
        if g.link_exists("observations") && g.group("observations").is_ok() {
            return Err(DatasetError::Shape {
                what: format!("{file}: key '{name}/observations'"),
                detail: "is a group (Dict or Tuple observation space); only Box observations are supported".into(),
            });
        }
        let (ep, d, a) = read_episode(&main, &g, name)?;
        let nonfinite = [
            ("observations", &ep.observations, d),
            ("actions", &ep.actions, a),
            ("rewards", &ep.rewards, 1),
        ]
        .into_iter()
        .find_map(|(k, v, c)| first_nonfinite(v, c).map(|x| (k, x)));
        if let Some((key, (row, col, value))) = nonfinite {
            if opts.drop_nonfinite {
                meta.dropped_nonfinite_episodes += 1;
                continue;
            }
            return Err(DatasetError::NonFinite {
                file,
                key: format!("{name}/{key}"),
                row,
                col,
                value,
            });
        }
        let ds = ds.get_or_insert_with(|| Dataset::new(d, a, meta.clone()));
        if d != ds.obs_dim() || a != ds.act_dim() {
            return Err(DatasetError::Shape {
                what: format!("{file}: group '{name}'"),
                detail: format!(
                    "has obs/act dims {d}/{a}, earlier episodes {}/{}",
                    ds.obs_dim(),
                    ds.act_dim()
                ),
            });
        }
        ds.push_episode(ep, &format!("{file}: {name}"))?;
    }
    let mut ds = ds.ok_or(DatasetError::Empty(file))?;
    ds.meta.dropped_nonfinite_episodes = meta.dropped_nonfinite_episodes;
    Ok(ds)
}

/// The dataset's `metadata.json`, if it has one; a folder must.
fn read_metadata(path: &Path, meta_path: &Path) -> Result<Option<Value>, DatasetError> {
    Ok(if meta_path.exists() {
        let text = std::fs::read_to_string(meta_path).map_err(|e| DatasetError::Metadata {
            file: meta_path.display().to_string(),
            detail: e.to_string(),
        })?;
        Some(
            serde_json::from_str(&text).map_err(|e| DatasetError::Metadata {
                file: meta_path.display().to_string(),
                detail: format!("not valid JSON: {e}"),
            })?,
        )
    } else if path.is_dir() {
        return Err(DatasetError::Metadata {
            file: meta_path.display().to_string(),
            detail:
                "missing: a Minari dataset folder holds data/metadata.json and data/main_data.hdf5"
                    .into(),
        });
    } else {
        None
    })
}

/// The file's `episode_<i>` groups in episode order, as many as the metadata says.
fn episode_names(
    f: &hdf5_metno::File,
    main: &Path,
    metadata: Option<&Value>,
) -> Result<Vec<String>, DatasetError> {
    let file = main.display().to_string();
    let mut names: Vec<(usize, String)> = f
        .member_names()
        .map_err(|e| hdf5_err(main, e))?
        .into_iter()
        .filter_map(|n| {
            n.strip_prefix("episode_")
                .and_then(|i| i.parse().ok())
                .map(|i| (i, n.clone()))
        })
        .collect();
    names.sort();
    if let Some(total) = metadata.and_then(|m| m["total_episodes"].as_u64())
        && total as usize != names.len()
    {
        return Err(DatasetError::Shape {
            what: file.clone(),
            detail: format!(
                "metadata.json says total_episodes = {total}, the file holds {} episode groups",
                names.len()
            ),
        });
    }
    if names.is_empty() {
        return Err(DatasetError::Empty(file));
    }
    Ok(names.into_iter().map(|(_, n)| n).collect())
}

/// What the metadata says of the dataset (ids, task, policy, reference scores).
fn meta_of(
    path: &Path,
    meta_path: &Path,
    metadata: Option<&Value>,
) -> Result<DatasetMeta, DatasetError> {
    let mut meta = DatasetMeta {
        sources: vec![path.display().to_string()],
        ..Default::default()
    };
    if let Some(m) = metadata {
        meta.dataset_id = m["dataset_id"].as_str().map(str::to_string);
        meta.env_id = m["env_spec"]
            .as_str()
            .and_then(|s| serde_json::from_str::<Value>(s).ok())
            .and_then(|spec| spec["id"].as_str().map(str::to_string));
        meta.policy = m["algorithm_name"].as_str().map(str::to_string);
        meta.quality = m["lmbope_quality"].as_str().map(str::to_string);
        meta.task = m["lmbope_task"]
            .as_str()
            .map(str::to_string)
            .or_else(|| meta.env_id.as_deref().and_then(task_of_id))
            .or_else(|| meta.dataset_id.as_deref().and_then(task_of_id));
        meta.reference_scores = reference_scores(m, meta_path)?;
    }
    Ok(meta)
}

/// One episode group's columns, their lengths checked, with its observation and action sizes.
fn read_episode(
    main: &Path,
    g: &hdf5_metno::Group,
    name: &str,
) -> Result<(EpisodeData, usize, usize), DatasetError> {
    let file = main.display().to_string();
    let (obs, rows, d) = read_f32(main, g, "observations", "(N+1, obs_dim) float")?;
    let (act, arows, a) = read_f32(main, g, "actions", "(N, act_dim) float")?;
    let (rew, n, _) = read_f32(main, g, "rewards", "(N,) float")?;
    for key in ["terminations", "truncations"] {
        if !g.link_exists(key) {
            return Err(DatasetError::MissingKey {
                file: file.clone(),
                key: format!("{name}/{key}"),
                expected: "(N,) bool".into(),
            });
        }
    }
    let term = read_flags(main, g, "terminations")?;
    let trunc = read_flags(main, g, "truncations")?;
    if rows != n + 1 || arows != n || term.len() != n || trunc.len() != n {
        return Err(DatasetError::Shape {
            what: format!("{file}: group '{name}'"),
            detail: format!(
                "observations {rows}, actions {arows}, rewards {n}, terminations {}, truncations {} rows: \
                     expected N+1 observations and N of everything else",
                term.len(),
                trunc.len()
            ),
        });
    }
    let ep = EpisodeData {
        observations: obs,
        actions: act,
        rewards: rew,
        terminations: term,
        truncations: trunc,
        ..Default::default()
    };
    Ok((ep, d, a))
}

/// The reference scores of a Minari metadata file, when it has them: both numbers, finite,
/// and `ref_min_score < ref_max_score` (a normalised score divides by their difference).
fn reference_scores(m: &Value, meta_path: &Path) -> Result<Option<ReferenceScores>, DatasetError> {
    let (lo, hi) = (&m["ref_min_score"], &m["ref_max_score"]);
    if lo.is_null() && hi.is_null() {
        return Ok(None);
    }
    let bad = |detail: String| DatasetError::Hdf5 {
        file: meta_path.display().to_string(),
        detail,
    };
    let number = |key: &str, v: &Value| {
        v.as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad(format!("{key} = {v}: expected a finite number")))
    };
    let (min, max) = (number("ref_min_score", lo)?, number("ref_max_score", hi)?);
    if min >= max {
        return Err(bad(format!(
            "ref_min_score = {min}, ref_max_score = {max}: expected ref_min_score < \
             ref_max_score (scores are normalised by their difference)"
        )));
    }
    Ok(Some(ReferenceScores {
        min,
        max,
        source: format!("Minari metadata of {}", meta_path.display()),
    }))
}

fn dataset_id(out: &Path) -> Result<String, DatasetError> {
    let bad = |why: &str| DatasetError::Write {
        path: out.display().to_string(),
        detail: why.to_string(),
    };
    let name = out
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| bad("no folder name"))?;
    let version_ok = name
        .rsplit_once("-v")
        .is_some_and(|(_, v)| !v.is_empty() && v.chars().all(|c| c.is_ascii_digit()));
    if !version_ok {
        return Err(bad(
            "a Minari dataset folder is named NAME-vN (e.g. hopper-medium-v0)",
        ));
    }
    let ns = out
        .parent()
        .and_then(|p| p.file_name())
        .and_then(|n| n.to_str())
        .filter(|n| !n.is_empty() && *n != "." && *n != "..");
    Ok(match ns {
        Some(ns) => format!("{ns}/{name}"),
        None => name.to_string(),
    })
}

/// The Minari (gymnasium `serialize_space`) string of a float32 Box; unbounded where no
/// bounds are given. Python's JSON spells the infinities `Infinity` and `-Infinity`.
fn box_space(dim: usize, low: Option<&[f64]>, high: Option<&[f64]>) -> String {
    let list = |b: Option<&[f64]>, inf: f64| {
        (0..dim)
            .map(|i| {
                let x = b.map_or(inf, |b| b[i]);
                if x.is_finite() {
                    format!("{x:?}")
                } else if x > 0.0 {
                    "Infinity".to_string()
                } else {
                    "-Infinity".to_string()
                }
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "{{\"type\": \"Box\", \"dtype\": \"float32\", \"shape\": [{dim}], \"low\": [{}], \"high\": [{}]}}",
        list(low, f64::NEG_INFINITY),
        list(high, f64::INFINITY)
    )
}

/// How a Minari dataset is described beyond its arrays.
#[derive(Debug, Clone, Default)]
pub struct MinariDescription {
    /// Action bounds (for the action space); unbounded when absent.
    pub action_low: Option<Vec<f64>>,
    /// Upper action bounds.
    pub action_high: Option<Vec<f64>>,
    /// `algorithm_name`.
    pub algorithm_name: String,
    /// `code_permalink`.
    pub code_permalink: String,
    /// `author`.
    pub author: String,
}

/// Writes a Minari dataset folder at `out` (named `NAME-vN`), atomically: built under a
/// temporary name beside it, then renamed. Fails if `out` exists.
pub fn write_minari(
    ds: &Dataset,
    out: &Path,
    desc: &MinariDescription,
) -> Result<(), DatasetError> {
    if out.exists() {
        return Err(write_err(
            out,
            "already exists; remove it or choose another name",
        ));
    }
    let id = dataset_id(out)?;
    let tmp = temp_sibling(out);
    let _ = std::fs::remove_dir_all(&tmp);
    let result = write_minari_to(ds, &tmp, out, &id, desc);
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, out).map_err(|e| write_err(out, e))
}

fn write_minari_to(
    ds: &Dataset,
    tmp: &Path,
    out: &Path,
    id: &str,
    desc: &MinariDescription,
) -> Result<(), DatasetError> {
    let data = tmp.join("data");
    std::fs::create_dir_all(&data).map_err(|e| write_err(out, e))?;
    let main = data.join("main_data.hdf5");
    let f = hdf5_metno::File::create(&main).map_err(|e| write_err(out, e))?;
    let d = ds.obs_dim();
    for (i, e) in ds.episodes().enumerate() {
        let g = f
            .create_group(&format!("episode_{i}"))
            .map_err(|e| write_err(out, e))?;
        write_int_attr(out, &g, "id", i as i64)?;
        write_int_attr(out, &g, "total_steps", e.len() as i64)?;
        write_f32(out, &g, "observations", e.observations, d)?;
        write_f32(out, &g, "actions", e.actions, ds.act_dim())?;
        write_f32(out, &g, "rewards", e.rewards, 0)?;
        write_flags(out, &g, "terminations", e.terminations)?;
        write_flags(out, &g, "truncations", e.truncations)?;
        g.create_group("infos").map_err(|e| write_err(out, e))?;
    }
    f.close().map_err(|e| write_err(out, e))?;
    let m = &ds.meta;
    let mut meta = json!({
        "total_episodes": ds.num_episodes(),
        "total_steps": ds.num_transitions(),
        "data_format": "hdf5",
        "jpeg_encoding": true,
        "observation_space": box_space(d, None, None),
        "action_space": box_space(ds.act_dim(), desc.action_low.as_deref(), desc.action_high.as_deref()),
        "dataset_id": id,
        "code_permalink": desc.code_permalink,
        "author": [desc.author],
        "author_email": [""],
        "algorithm_name": desc.algorithm_name,
        "minari_version": "0.5.4",
        "num_episodes_average_score": 100,
        "dataset_size": 0.0,
    });
    if let Some(r) = &m.reference_scores {
        meta["ref_min_score"] = json!(r.min);
        meta["ref_max_score"] = json!(r.max);
    }
    if let Some(t) = &m.task {
        meta["lmbope_task"] = json!(t);
    }
    if let Some(q) = &m.quality {
        meta["lmbope_quality"] = json!(q);
    }
    let text = serde_json::to_string(&meta).map_err(|e| write_err(out, e))?;
    std::fs::write(data.join("metadata.json"), text).map_err(|e| write_err(out, e))
}
