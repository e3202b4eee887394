//! `lmbope task` and `lmbope demo`: listing, bad input, and the demo's output.

use lmbope::task::{TASK_NAMES, Task, TaskError, make};

use crate::util::{lmbope_err, lmbope_ok};

#[test]
fn task_list_names_every_task_with_dims() {
    let out = lmbope_ok(&["task", "list", "--json"]);
    let specs: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(specs.len(), TASK_NAMES.len());
    let dims: Vec<(String, u64, u64)> = specs
        .iter()
        .map(|s| {
            (
                s["name"].as_str().expect("name").to_string(),
                s["obs_dim"].as_u64().expect("obs"),
                s["act_dim"].as_u64().expect("act"),
            )
        })
        .collect();
    for want in [
        ("hopper", 11, 3),
        ("halfcheetah", 17, 6),
        ("walker2d", 17, 6),
        ("humanoid-run", 67, 21),
        ("quadruped-run", 78, 12),
    ] {
        assert!(
            dims.contains(&(want.0.to_string(), want.1, want.2)),
            "{want:?} in {dims:?}"
        );
    }
}

#[test]
fn unknown_task_lists_valid_names() {
    let err = lmbope_err(&["task", "replay", "--task", "hoper", "--input", "-"]);
    assert!(
        err.contains("unknown task 'hoper'")
            && err.contains("halfcheetah")
            && err.contains("quadruped-run"),
        "{err}"
    );
}

#[test]
fn replay_rejects_malformed_input_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("bad.json");
    std::fs::write(&p, r#"{"qpos": [1.25], "qvel": []}"#).expect("write");
    let err = lmbope_err(&[
        "task",
        "replay",
        "--task",
        "hopper",
        "--input",
        p.to_str().expect("utf-8"),
    ]);
    assert!(err.contains("bad.json") && err.contains("actions"), "{err}");

    std::fs::write(
        &p,
        r#"{"qpos": [0,1.25,0,0,0,0], "qvel": [0,0,0,0,0,0], "actions": [[0,0]]}"#,
    )
    .expect("write");
    let err = lmbope_err(&[
        "task",
        "replay",
        "--task",
        "hopper",
        "--input",
        p.to_str().expect("utf-8"),
    ]);
    assert!(
        err.contains("actions[0] has 2 components") && err.contains("takes 3"),
        "{err}"
    );

    std::fs::write(
        &p,
        r#"{"qpos": [0,1.25,0], "qvel": [0,0,0,0,0,0], "actions": [[0,0,0]]}"#,
    )
    .expect("write");
    let err = lmbope_err(&[
        "task",
        "replay",
        "--task",
        "hopper",
        "--input",
        p.to_str().expect("utf-8"),
    ]);
    assert!(
        err.contains("3 qpos") && err.contains("expected 6"),
        "{err}"
    );
}

#[test]
fn step_rejects_nan_and_wrong_length_actions() {
    let mut task = make("halfcheetah").expect("task");
    task.reset(0).expect("reset");
    match task.step(&[0.0; 5]) {
        Err(TaskError::ActionLength {
            got: 5,
            expected: 6,
            ..
        }) => {}
        other => panic!("expected ActionLength, got {other:?}"),
    }
    match task.step(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]) {
        Err(TaskError::NonFiniteAction { index: 1, .. }) => {}
        other => panic!("expected NonFiniteAction, got {other:?}"),
    }
    // Out-of-bounds actions are accepted as in gymnasium (MuJoCo clamps the controls), and the
    // control cost is charged on the action as given.
    let big = task.step(&[5.0; 6]).expect("step");
    task.reset(0).expect("reset");
    let edge = task.step(&[1.0; 6]).expect("step");
    assert_eq!(big.obs, edge.obs, "the simulator clamps the controls");
    assert!(
        big.reward < edge.reward,
        "the control cost uses the unclipped action"
    );
}

#[test]
fn stepping_after_the_episode_ended_is_an_error() {
    let mut task = make("hopper").expect("task");
    task.reset(0).expect("reset");
    let mut ended = false;
    for _ in 0..1000 {
        let s = task.step(&[1.0, -1.0, 1.0]).expect("step");
        if s.terminated {
            ended = true;
            break;
        }
    }
    assert!(ended, "a saturated hopper falls");
    assert!(matches!(
        task.step(&[0.0; 3]),
        Err(TaskError::EpisodeOver { .. })
    ));
}

#[test]
fn demo_prints_return_and_score_for_every_task() {
    let out = lmbope_ok(&["demo", "--steps", "50"]);
    for name in TASK_NAMES {
        let line = out
            .lines()
            .find(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("{name} in {out}"));
        let cols: Vec<&str> = line.split_whitespace().collect();
        let ret: f64 = cols[2].parse().expect("return");
        let score: f64 = cols[3].parse().expect("score");
        assert!(ret.is_finite() && score.is_finite(), "{line}");
    }
}

/// A reader that has closed the pipe before the first write (`| head` that has seen enough):
/// the listings, the table printers and the demo end quietly, exit 0, no panic and no error.
/// The pipe's read end is dropped before the child starts, so every write fails for certain.
#[test]
fn a_closed_stdout_pipe_ends_the_output_quietly() {
    let table = crate::util::repo().join("experiments/table1.toml");
    let nowhere = std::env::temp_dir().join("lmbope-closed-pipe-test-never-made");
    let cells = [
        "experiment",
        "cells",
        table.to_str().expect("utf-8 path"),
        "--out",
        nowhere.to_str().expect("utf-8 path"),
        // Without the data (no ../shared/data) its warnings would be on stderr: not this
        // test's matter.
        "--no-data-check",
    ];
    for args in [
        &["task", "list"][..],
        &[
            "task",
            "random-return",
            "--task",
            "hopper",
            "--episodes",
            "1",
        ],
        &["demo", "--steps", "5"],
        &cells,
    ] {
        let (reader, writer) = std::io::pipe().expect("a pipe");
        drop(reader);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_lmbope"))
            .args(args)
            .stdout(writer)
            .output()
            .expect("the lmbope binary runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success() && stderr.is_empty(),
            "lmbope {args:?} on a closed pipe: {} / stderr: {stderr}",
            out.status
        );
    }
}
