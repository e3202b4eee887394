//! D4RL's flat HDF5 layout: `observations`, `actions`, `rewards`, `terminals`, `timeouts`,
//! optional `next_observations`, `infos/qpos`, `infos/qvel`; episodes back to back, each ending
//! where `terminals | timeouts` is true. The reference data in `../shared/data` uses it.
//!
//! D4RL pitfalls handled on read:
//! - with `next_observations`, an episode's last observation is `next_observations[end]`, never
//!   `observations[end + 1]` (which belongs to the next episode);
//! - an unmarked boundary (`next_observations[t] != observations[t + 1]` with no flag at `t`)
//!   ends the episode there, truncated; so does data that stops mid-episode;
//! - without `next_observations` the last step of each episode has no next state in the file:
//!   it is dropped, and its flags move to the step before (counted in `dropped_last_steps`).

use std::path::Path;

use super::hdf5_io::{
    first_nonfinite, hdf5_err, int_attr, open, read_f32, read_f64, read_flags, str_attr,
    temp_sibling, write_err, write_f32, write_f64, write_flags, write_int_attr, write_str_attr,
};
use super::{Dataset, DatasetError, DatasetMeta, EpisodeData, ReadOptions, task_of_id};

/// `infos/qpos` and `infos/qvel` with their widths.
type States = (Vec<f64>, usize, Vec<f64>, usize);

/// The columns of a D4RL file, their lengths checked against each other.
struct FlatColumns {
    obs: Vec<f32>,
    obs_dim: usize,
    act: Vec<f32>,
    act_dim: usize,
    rew: Vec<f32>,
    terminals: Vec<bool>,
    timeouts: Option<Vec<bool>>,
    next: Option<Vec<f32>>,
    /// `infos/qpos` and `infos/qvel` with their widths, where both have a row per step.
    states: Option<States>,
    /// Steps.
    t: usize,
}

/// Reads a D4RL-layout HDF5 file.
pub fn read_d4rl(path: &Path, opts: ReadOptions) -> Result<Dataset, DatasetError> {
    let f = open(path)?;
    let file = path.display().to_string();
    let cols = read_columns(path, &f)?;
    let bad_rows = nonfinite_rows(&cols, opts, &file)?;
    let mut meta = DatasetMeta {
        sources: vec![file.clone()],
        env_id: str_attr(&f, "env_id"),
        quality: str_attr(&f, "quality"),
        policy: str_attr(&f, "policy"),
        ..Default::default()
    };
    meta.task = meta.env_id.as_deref().and_then(task_of_id);
    meta.seed = int_attr(&f, "seed");
    let mut ds = Dataset::new(cols.obs_dim, cols.act_dim, meta);
    split_episodes(&cols, &bad_rows, &file, &mut ds)?;
    if ds.num_episodes() == 0 {
        return Err(DatasetError::Empty(file));
    }
    Ok(ds)
}

/// Reads every column and checks that they have a row per step.
fn read_columns(path: &Path, f: &hdf5_metno::File) -> Result<FlatColumns, DatasetError> {
    let file = path.display().to_string();
    let (obs, t_obs, obs_dim) = read_f32(path, f, "observations", "(T, obs_dim) float")?;
    let (act, t_act, act_dim) = read_f32(path, f, "actions", "(T, act_dim) float")?;
    let (rew, t_rew, rew_cols) = read_f32(path, f, "rewards", "(T,) float")?;
    if rew_cols != 1 {
        return Err(DatasetError::Shape {
            what: format!("{file}: key 'rewards'"),
            detail: format!("has {rew_cols} columns, expected one reward per step"),
        });
    }
    if !f.link_exists("terminals") {
        return Err(DatasetError::MissingKey {
            file,
            key: "terminals".into(),
            expected: "(T,) bool".into(),
        });
    }
    let terminals = read_flags(path, f, "terminals")?;
    let timeouts = if f.link_exists("timeouts") {
        Some(read_flags(path, f, "timeouts")?)
    } else {
        None
    };
    let next = if f.link_exists("next_observations") {
        let (v, t, d) = read_f32(path, f, "next_observations", "(T, obs_dim) float")?;
        if d != obs_dim {
            return Err(DatasetError::Shape {
                what: format!("{file}: key 'next_observations'"),
                detail: format!("has {d} columns, 'observations' has {obs_dim}"),
            });
        }
        Some((v, t))
    } else {
        None
    };
    let t = t_obs;
    let mut lengths = vec![
        ("actions", t_act),
        ("rewards", t_rew),
        ("terminals", terminals.len()),
    ];
    if let Some(to) = &timeouts {
        lengths.push(("timeouts", to.len()));
    }
    if let Some((_, tn)) = &next {
        lengths.push(("next_observations", *tn));
    }
    if let Some((key, n)) = lengths.iter().find(|(_, n)| *n != t) {
        return Err(DatasetError::Shape {
            what: file.clone(),
            detail: format!(
                "key '{key}' has {n} rows but 'observations' has {t}: every key needs one row per step"
            ),
        });
    }
    if t == 0 {
        return Err(DatasetError::Empty(file));
    }
    Ok(FlatColumns {
        obs,
        obs_dim,
        act,
        act_dim,
        rew,
        terminals,
        timeouts,
        next: next.map(|(v, _)| v),
        states: read_states(path, f, t)?,
        t,
    })
}

/// `infos/qpos` and `infos/qvel` with their widths, where both are there with a row per step.
fn read_states(
    path: &Path,
    f: &hdf5_metno::File,
    t: usize,
) -> Result<Option<States>, DatasetError> {
    if !f.link_exists("infos") {
        return Ok(None);
    }
    let g = f
        .group("infos")
        .map_err(|e| hdf5_err(path, format!("group 'infos': {e}")))?;
    if !(g.link_exists("qpos") && g.link_exists("qvel")) {
        return Ok(None);
    }
    let (q, qs) = read_f64(path, &g, "qpos")?;
    let (v, vs) = read_f64(path, &g, "qvel")?;
    Ok((qs.first() == Some(&t) && vs.first() == Some(&t)).then(|| {
        (
            q,
            qs[1..].iter().product::<usize>(),
            v,
            vs[1..].iter().product::<usize>(),
        )
    }))
}

/// The rows holding a non-finite value (to drop with their episode), or the first such value
/// as an error unless `opts.drop_nonfinite`.
fn nonfinite_rows(
    cols: &FlatColumns,
    opts: ReadOptions,
    file: &str,
) -> Result<Vec<bool>, DatasetError> {
    let mut bad_rows = vec![false; cols.t];
    let mut checks: Vec<(&str, &[f32], usize)> = vec![
        ("observations", &cols.obs, cols.obs_dim),
        ("actions", &cols.act, cols.act_dim),
        ("rewards", &cols.rew, 1),
    ];
    if let Some(v) = &cols.next {
        checks.push(("next_observations", v, cols.obs_dim));
    }
    for (key, values, width) in checks {
        if let Some((row, col, value)) = first_nonfinite(values, width) {
            if !opts.drop_nonfinite {
                return Err(DatasetError::NonFinite {
                    file: file.to_string(),
                    key: key.to_string(),
                    row,
                    col,
                    value,
                });
            }
            for (i, v) in values.iter().enumerate() {
                if !v.is_finite() {
                    bad_rows[i / width] = true;
                }
            }
        }
    }
    Ok(bad_rows)
}

/// Cuts the rows into episodes (see the module docs for the boundaries) and pushes them.
fn split_episodes(
    cols: &FlatColumns,
    bad_rows: &[bool],
    file: &str,
    ds: &mut Dataset,
) -> Result<(), DatasetError> {
    let (t, obs_dim, obs) = (cols.t, cols.obs_dim, &cols.obs);
    let mut start = 0;
    let mut dropped = 0;
    for i in 0..t {
        let flag_term = cols.terminals[i];
        let flag_time = cols.timeouts.as_ref().is_some_and(|to| to[i]);
        let unmarked = match &cols.next {
            // Rows with NaN are dropped below, not taken for boundaries.
            Some(nv)
                if i + 1 < t && !flag_term && !flag_time && !bad_rows[i] && !bad_rows[i + 1] =>
            {
                nv[i * obs_dim..(i + 1) * obs_dim] != obs[(i + 1) * obs_dim..(i + 2) * obs_dim]
            }
            _ => false,
        };
        let last = i + 1 == t;
        if !(flag_term || flag_time || unmarked || last) {
            continue;
        }
        let end = i; // inclusive
        if (unmarked || last) && !flag_term && !flag_time {
            ds.meta.unmarked_episode_ends += 1;
        }
        let range = start..=end;
        start = end + 1;
        if range.clone().any(|k| bad_rows[k]) {
            ds.meta.dropped_nonfinite_episodes += 1;
            continue;
        }
        if cols.next.is_none() {
            // The next state of the last step is not in the file: that step is dropped.
            dropped += 1;
        }
        if let Some(ep) = episode_of(cols, range, flag_term) {
            ds.push_episode(ep, &format!("{file}: episode ending at row {end}"))?;
        }
    }
    ds.meta.dropped_last_steps = dropped;
    Ok(())
}

/// The episode of rows `range` (None when nothing is left of it), its last step terminated
/// when `terminated`, else truncated.
fn episode_of(
    cols: &FlatColumns,
    range: std::ops::RangeInclusive<usize>,
    terminated: bool,
) -> Option<EpisodeData> {
    let (obs_dim, act_dim) = (cols.obs_dim, cols.act_dim);
    let row = |v: &[f32], i: usize, d: usize| v[i * d..(i + 1) * d].to_vec();
    let end = *range.end();
    let mut steps: Vec<usize> = range.collect();
    let mut ep = EpisodeData::default();
    for &k in &steps {
        ep.observations.extend(row(&cols.obs, k, obs_dim));
    }
    match &cols.next {
        Some(nv) => ep.observations.extend(row(nv, end, obs_dim)),
        None => {
            steps.pop();
            if steps.is_empty() {
                return None;
            }
        }
    }
    for &k in &steps {
        ep.actions.extend(row(&cols.act, k, act_dim));
        ep.rewards.push(cols.rew[k]);
        ep.terminations.push(false);
        ep.truncations.push(false);
    }
    let n = steps.len();
    ep.terminations[n - 1] = terminated;
    ep.truncations[n - 1] = !terminated;
    if let Some((q, nq, v, nv)) = &cols.states {
        ep.qpos = Some(
            steps
                .iter()
                .flat_map(|&k| q[k * nq..(k + 1) * nq].iter().copied())
                .collect(),
        );
        ep.qvel = Some(
            steps
                .iter()
                .flat_map(|&k| v[k * nv..(k + 1) * nv].iter().copied())
                .collect(),
        );
    }
    Some(ep)
}

/// Writes a dataset in D4RL's flat layout (with `next_observations`, and `infos/qpos`,
/// `infos/qvel` when the dataset has states), atomically: to a temporary name, then renamed.
pub fn write_d4rl(ds: &Dataset, out: &Path) -> Result<(), DatasetError> {
    let tmp = temp_sibling(out);
    let result = write_d4rl_to(ds, &tmp, out);
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return result;
    }
    std::fs::rename(&tmp, out).map_err(|e| write_err(out, e))
}

fn write_d4rl_to(ds: &Dataset, tmp: &Path, out: &Path) -> Result<(), DatasetError> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| write_err(out, e))?;
    }
    let f = hdf5_metno::File::create(tmp).map_err(|e| write_err(out, e))?;
    let (d, a) = (ds.obs_dim(), ds.act_dim());
    let (mut obs, mut next, mut act, mut rew, mut term, mut time) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for e in ds.episodes() {
        let n = e.len();
        obs.extend_from_slice(&e.observations[..n * d]);
        next.extend_from_slice(&e.observations[d..]);
        act.extend_from_slice(e.actions);
        rew.extend_from_slice(e.rewards);
        term.extend_from_slice(e.terminations);
        // D4RL marks every episode end: a final step that neither terminated nor was truncated
        // (cut data) is written as a timeout.
        let mut tr = e.truncations.to_vec();
        if !e.terminated() {
            tr[n - 1] = true;
        }
        time.extend(tr);
    }
    write_f32(out, &f, "observations", &obs, d)?;
    write_f32(out, &f, "next_observations", &next, d)?;
    write_f32(out, &f, "actions", &act, a)?;
    write_f32(out, &f, "rewards", &rew, 0)?;
    write_flags(out, &f, "terminals", &term)?;
    write_flags(out, &f, "timeouts", &time)?;
    if let (Some((nq, nv)), Some((q, v))) =
        (ds.state_dims(), ds.states.as_ref().map(|s| (&s.2, &s.3)))
    {
        let g = f.create_group("infos").map_err(|e| write_err(out, e))?;
        write_f64(out, &g, "qpos", q, nq)?;
        write_f64(out, &g, "qvel", v, nv)?;
    }
    let m = &ds.meta;
    for (k, v) in [
        ("env_id", &m.env_id),
        ("quality", &m.quality),
        ("policy", &m.policy),
    ] {
        if let Some(v) = v {
            write_str_attr(out, &f, k, v)?;
        }
    }
    if let Some(seed) = m.seed {
        write_int_attr(out, &f, "seed", seed)?;
    }
    f.close().map_err(|e| write_err(out, e))
}
