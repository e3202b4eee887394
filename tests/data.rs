//! Datasets: the reference data reads as its manifest says, formats round-trip, bad input is
//! refused with errors that name the file, the key and what was expected.

use std::path::{Path, PathBuf};

use hdf5_metno::File;
use lmbope::dataset::{
    Dataset, DatasetError, MinariDescription, ReadOptions, read, read_all, write_d4rl, write_minari,
};
use ndarray::{Array1, Array2};

use crate::util::{lmbope_err, lmbope_ok, shared_data};

/// Writes a small D4RL-layout file: `episodes` episodes of `len` steps, hopper-sized unless
/// `obs_dim` says otherwise; `edit` may change the arrays before they are written.
fn write_small(
    path: &Path,
    episodes: usize,
    len: usize,
    obs_dim: usize,
    edit: impl FnOnce(&mut Arrays),
) {
    let t = episodes * len;
    let mut a = Arrays {
        obs: Array2::from_shape_fn((t, obs_dim), |(i, j)| (i * 10 + j) as f32 * 0.01),
        next: Array2::from_shape_fn((t, obs_dim), |(i, j)| ((i + 1) * 10 + j) as f32 * 0.01),
        act: Array2::from_shape_fn((t, 3), |(i, j)| ((i + j) % 7) as f32 * 0.1 - 0.3),
        rew: Array1::from_shape_fn(t, |i| i as f32 * 0.5),
        term: Array1::from_shape_fn(t, |i| i % len == len - 1 && (i / len).is_multiple_of(2)),
        time: Array1::from_shape_fn(t, |i| i % len == len - 1 && (i / len) % 2 == 1),
        keys: vec![
            "observations",
            "next_observations",
            "actions",
            "rewards",
            "terminals",
            "timeouts",
        ],
    };
    // Episode ends: the next observation of an episode's last step is not the next row.
    for e in 0..episodes {
        a.next.row_mut(e * len + len - 1).fill(99.0);
    }
    edit(&mut a);
    let f = File::create(path).expect("create");
    let w = |k: &str| a.keys.contains(&k);
    if w("observations") {
        f.new_dataset_builder()
            .with_data(&a.obs)
            .create("observations")
            .expect("obs");
    }
    if w("next_observations") {
        f.new_dataset_builder()
            .with_data(&a.next)
            .create("next_observations")
            .expect("next");
    }
    if w("actions") {
        f.new_dataset_builder()
            .with_data(&a.act)
            .create("actions")
            .expect("act");
    }
    if w("rewards") {
        f.new_dataset_builder()
            .with_data(&a.rew)
            .create("rewards")
            .expect("rew");
    }
    if w("terminals") {
        f.new_dataset_builder()
            .with_data(&a.term)
            .create("terminals")
            .expect("term");
    }
    if w("timeouts") {
        f.new_dataset_builder()
            .with_data(&a.time)
            .create("timeouts")
            .expect("time");
    }
    let env: hdf5_metno::types::VarLenUnicode = "Hopper-v5".parse().expect("str");
    f.new_attr::<hdf5_metno::types::VarLenUnicode>()
        .create("env_id")
        .expect("attr")
        .write_scalar(&env)
        .expect("attr");
}

struct Arrays {
    obs: Array2<f32>,
    next: Array2<f32>,
    act: Array2<f32>,
    rew: Array1<f32>,
    term: Array1<bool>,
    time: Array1<bool>,
    keys: Vec<&'static str>,
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn small_file_reads_into_episodes() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("small.hdf5");
    write_small(&p, 3, 4, 11, |_| {});
    let ds = read(&p, ReadOptions::default()).expect("read");
    assert_eq!(
        (
            ds.num_episodes(),
            ds.num_transitions(),
            ds.obs_dim(),
            ds.act_dim()
        ),
        (3, 12, 11, 3)
    );
    assert_eq!(ds.meta.task.as_deref(), Some("hopper"));
    let e = ds.episode(0);
    assert_eq!(e.observations.len(), 5 * 11);
    assert_eq!(
        e.observations[4 * 11],
        99.0,
        "the last observation comes from next_observations"
    );
    assert!(e.terminated());
    assert!(ds.episode(1).truncations[3]);
}

#[test]
fn unmarked_boundaries_and_cut_data_end_episodes_truncated() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("unmarked.hdf5");
    // Remove the flag at the end of episode 0: next_observations still shows the boundary.
    // And the data stops in the middle of the last episode.
    write_small(&p, 3, 4, 11, |a| {
        a.term[3] = false;
        a.term[11] = false;
    });
    let ds = read(&p, ReadOptions::default()).expect("read");
    assert_eq!(ds.num_episodes(), 3);
    assert!(ds.episode(0).truncations[3] && !ds.episode(0).terminated());
    assert!(ds.episode(2).truncations[3]);
    assert_eq!(ds.meta.unmarked_episode_ends, 2);
}

#[test]
fn without_next_observations_the_last_step_is_dropped() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("nonext.hdf5");
    write_small(&p, 2, 4, 11, |a| {
        a.keys.retain(|k| *k != "next_observations")
    });
    let ds = read(&p, ReadOptions::default()).expect("read");
    assert_eq!(ds.num_transitions(), 6);
    assert_eq!(ds.meta.dropped_last_steps, 2);
    assert!(
        ds.episode(0).terminated(),
        "the end reason stays with the episode"
    );
}

#[test]
fn missing_key_names_file_and_key() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("nokey.hdf5");
    write_small(&p, 2, 4, 11, |a| a.keys.retain(|k| *k != "actions"));
    let err = read(&p, ReadOptions::default())
        .expect_err("no actions")
        .to_string();
    assert!(
        err.contains("nokey.hdf5")
            && err.contains("missing key 'actions'")
            && err.contains("act_dim"),
        "{err}"
    );
}

#[test]
fn arrays_of_different_lengths_are_refused() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("lengths.hdf5");
    write_small(&p, 2, 4, 11, |a| a.rew = Array1::zeros(7));
    let err = read(&p, ReadOptions::default())
        .expect_err("lengths")
        .to_string();
    assert!(
        err.contains("lengths.hdf5")
            && err.contains("'rewards' has 7 rows")
            && err.contains("has 8"),
        "{err}"
    );
}

#[test]
fn nan_is_refused_with_its_place_unless_dropped() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("nan.hdf5");
    write_small(&p, 3, 4, 11, |a| a.obs[[5, 2]] = f32::NAN);
    let err = read(&p, ReadOptions::default()).expect_err("nan");
    assert!(
        matches!(err, DatasetError::NonFinite { row: 5, col: 2, .. }),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("nan.hdf5")
            && msg.contains("'observations'")
            && msg.contains("--drop-nonfinite"),
        "{msg}"
    );
    let ds = read(
        &p,
        ReadOptions {
            drop_nonfinite: true,
        },
    )
    .expect("dropped");
    assert_eq!(
        (ds.num_episodes(), ds.meta.dropped_nonfinite_episodes),
        (2, 1)
    );
    let cli = lmbope_err(&["data", "info", s(&p)]);
    assert!(cli.contains("--drop-nonfinite"), "{cli}");
    let ok = lmbope_ok(&["data", "info", "--drop-nonfinite", s(&p)]);
    assert!(ok.contains("1 episodes dropped for NaN/inf"), "{ok}");
}

#[test]
fn dims_that_do_not_fit_the_task_are_refused() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("dims.hdf5");
    write_small(&p, 2, 4, 5, |_| {});
    let err = lmbope_err(&["data", "info", s(&p)]);
    assert!(
        err.contains("dims.hdf5")
            && err.contains("observations of 5 dims")
            && err.contains("task hopper (observations 11"),
        "{err}"
    );
}

#[test]
fn empty_truncated_and_foreign_files_are_refused() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("empty.hdf5");
    write_small(&p, 0, 4, 11, |_| {});
    assert!(matches!(
        read(&p, ReadOptions::default()),
        Err(DatasetError::Empty(_))
    ));

    let good = d.path().join("good.hdf5");
    write_small(&good, 3, 4, 11, |_| {});
    let bytes = std::fs::read(&good).expect("read");
    let cut = d.path().join("cut.hdf5");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let err = read(&cut, ReadOptions::default())
        .expect_err("truncated")
        .to_string();
    assert!(err.contains("cut.hdf5"), "{err}");

    let text = d.path().join("text.hdf5");
    std::fs::write(&text, "not hdf5").expect("write");
    let err = read(&text, ReadOptions::default())
        .expect_err("not hdf5")
        .to_string();
    assert!(
        err.contains("text.hdf5") && err.contains("not an HDF5 file"),
        "{err}"
    );

    let err = read(&d.path().join("nope.hdf5"), ReadOptions::default())
        .expect_err("missing")
        .to_string();
    assert!(
        err.contains("not found") && err.contains("nope.hdf5"),
        "{err}"
    );
}

fn same_episodes(a: &Dataset, b: &Dataset) {
    assert_eq!(a.num_episodes(), b.num_episodes());
    for (x, y) in a.episodes().zip(b.episodes()) {
        assert_eq!(x.observations, y.observations);
        assert_eq!(x.actions, y.actions);
        assert_eq!(x.rewards, y.rewards);
        assert_eq!(x.terminations, y.terminations);
        assert_eq!(x.truncations, y.truncations);
    }
}

#[test]
fn minari_and_d4rl_round_trip() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("src.hdf5");
    write_small(&p, 5, 6, 11, |_| {});
    let ds = read(&p, ReadOptions::default()).expect("read");
    let m = d.path().join("ns").join("small-v0");
    write_minari(&ds, &m, &MinariDescription::default()).expect("minari");
    let back = read(&m, ReadOptions::default()).expect("read minari");
    same_episodes(&ds, &back);
    assert_eq!(back.meta.dataset_id.as_deref(), Some("ns/small-v0"));
    assert_eq!(back.meta.task.as_deref(), Some("hopper"));
    let f = d.path().join("again.hdf5");
    write_d4rl(&back, &f).expect("d4rl");
    same_episodes(&ds, &read(&f, ReadOptions::default()).expect("read again"));

    // No temporary leftovers, and an existing output is not overwritten.
    let names: Vec<String> = std::fs::read_dir(d.path().join("ns"))
        .expect("ls")
        .map(|e| e.expect("e").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["small-v0".to_string()]);
    let err = write_minari(&ds, &m, &MinariDescription::default())
        .expect_err("exists")
        .to_string();
    assert!(err.contains("already exists"), "{err}");
    let bad = write_minari(
        &ds,
        &d.path().join("noversion"),
        &MinariDescription::default(),
    )
    .expect_err("name");
    assert!(bad.to_string().contains("NAME-vN"), "{bad}");
    // Reference scores that cannot normalise a score are refused by file and key.
    let meta = m.join("data/metadata.json");
    let text = std::fs::read_to_string(&meta).expect("metadata");
    let mut j: serde_json::Value = serde_json::from_str(&text).expect("json");
    for (lo, hi, want) in [
        (
            serde_json::json!(5.0),
            serde_json::json!(5.0),
            "expected ref_min_score < ref_max_score",
        ),
        (
            serde_json::json!(9.0),
            serde_json::json!(1.0),
            "expected ref_min_score < ref_max_score",
        ),
        (
            serde_json::json!(0.0),
            serde_json::json!("high"),
            "ref_max_score = \"high\": expected a finite number",
        ),
    ] {
        j["ref_min_score"] = lo;
        j["ref_max_score"] = hi;
        std::fs::write(&meta, j.to_string()).expect("write");
        let e = read(&m, ReadOptions::default())
            .expect_err("refused")
            .to_string();
        assert!(e.contains("metadata.json") && e.contains(want), "{e}");
    }
}

#[test]
fn convert_command_writes_minari_folder() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tmp();
    let p = d.path().join("src.hdf5");
    write_small(&p, 2, 3, 11, |_| {});
    let out = d.path().join("lmbope").join("conv-v1");
    lmbope_ok(&["data", "convert", s(&p), s(&out)]);
    assert!(out.join("data/main_data.hdf5").exists() && out.join("data/metadata.json").exists());
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("data/metadata.json")).expect("meta"),
    )
    .expect("json");
    assert_eq!(meta["dataset_id"], "lmbope/conv-v1");
    assert_eq!(meta["total_steps"], 6);
    assert_eq!(meta["ref_min_score"], -20.272305);
    let info = lmbope_ok(&["data", "info", "--json", s(&out)]);
    let v: serde_json::Value = serde_json::from_str(&info).expect("json");
    assert_eq!(v["episodes"], 2);
    assert!(v["dataset_normalized_return_mean"].is_number());
}

/// `data info` on every file of the reference data agrees with its manifest.
#[test]
fn reference_data_matches_its_manifest() {
    let _hdf5 = crate::util::hdf5_guard();
    let Some(root) = shared_data() else { return };
    for task in ["hopper", "walker2d"] {
        let manifest: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(root.join(task).join("manifest.json")).expect("manifest"),
        )
        .expect("json");
        for (quality, m) in manifest["datasets"].as_object().expect("datasets") {
            let files: Vec<PathBuf> = if task == "walker2d" && quality == "medium-expert" {
                vec![
                    root.join("walker2d/medium.hdf5"),
                    root.join("walker2d/expert.hdf5"),
                ]
            } else {
                vec![root.join(m["file"].as_str().expect("file"))]
            };
            let ds = read_all(&files, ReadOptions::default()).expect("read");
            let i = ds.info();
            let what = format!("{task} {quality}");
            assert_eq!(
                i.transitions as u64,
                m["transitions"].as_u64().expect("n"),
                "{what}"
            );
            assert_eq!(
                i.episodes as u64,
                m["episodes"].as_u64().expect("e"),
                "{what}"
            );
            assert_eq!(
                i.terminations as u64,
                m["terminals"].as_u64().expect("t"),
                "{what}"
            );
            assert_eq!(
                i.truncations as u64,
                m["timeouts"].as_u64().expect("t"),
                "{what}"
            );
            let mean = m["episode_return_mean"].as_f64().expect("mean");
            assert!(
                (i.return_mean - mean).abs() < 1e-3 * mean.abs().max(1.0),
                "{what}: {} vs {mean}",
                i.return_mean
            );
            let std = m["episode_return_std"].as_f64().expect("std");
            assert!(
                (i.return_std - std).abs() < 1e-3 * std.max(1.0),
                "{what}: {} vs {std}",
                i.return_std
            );
            assert_eq!(i.task.as_deref(), Some(task));
            assert_eq!(
                i.unmarked_episode_ends, 0,
                "{what}: the reference data marks every end"
            );
        }
    }
}
