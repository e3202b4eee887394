//! Parity with the reference simulators: traces recorded from gymnasium 1.2.3 and dm_control
//! 1.0.50 on MuJoCo 3.17.0 (`scripts/parity_traces.py record`, committed under
//! tests/fixtures/parity) are replayed here; observations and rewards must agree to 1e-6
//! relative (with a 1e-9 absolute floor for values near zero), and the terminated / truncated
//! flags exactly, at every step.

use std::io::Read;

use lmbope::task::replay::{ReplayInput, replay};
use lmbope::task::{TASK_NAMES, make};
use serde::Deserialize;

use crate::util::{lmbope_ok, repo};

#[derive(Deserialize)]
struct RefStep {
    obs: Vec<f64>,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

#[derive(Deserialize)]
struct Trace {
    kind: String,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    initial_obs: Vec<f64>,
    actions: Vec<Vec<f64>>,
    steps: Vec<RefStep>,
}

fn traces(task: &str) -> Vec<Trace> {
    let path = repo().join(format!("tests/fixtures/parity/{task}.json.gz"));
    let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut text = String::new();
    flate2::read::GzDecoder::new(file)
        .read_to_string(&mut text)
        .expect("gzip JSON");
    serde_json::from_str(&text).expect("trace JSON")
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 + 1e-6 * a.abs().max(b.abs())
}

fn assert_close_vec(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(close(*g, *w), "{what}[{i}]: {g} vs reference {w}");
    }
}

fn check_task(name: &str) {
    let mut task = make(name).expect("task");
    let traces = traces(name);
    let total: usize = traces.iter().map(|t| t.steps.len()).sum();
    assert!(total >= 200, "{name}: fixtures hold only {total} steps");
    for tr in &traces {
        let input = ReplayInput {
            qpos: tr.qpos.clone(),
            qvel: tr.qvel.clone(),
            actions: tr.actions.clone(),
        };
        let got = replay(&mut task, &input).expect("replay");
        let what = format!("{name} {} trace", tr.kind);
        assert_close_vec(
            &got.initial_obs,
            &tr.initial_obs,
            &format!("{what} initial obs"),
        );
        assert_eq!(got.steps.len(), tr.steps.len(), "{what}: episode length");
        for (t, (g, w)) in got.steps.iter().zip(&tr.steps).enumerate() {
            assert_close_vec(&g.obs, &w.obs, &format!("{what} step {t} obs"));
            assert!(
                close(g.reward, w.reward),
                "{what} step {t}: reward {} vs {}",
                g.reward,
                w.reward
            );
            assert_eq!(
                (g.terminated, g.truncated),
                (w.terminated, w.truncated),
                "{what} step {t}: flags"
            );
        }
    }
}

#[test]
fn every_task_has_fixtures() {
    for name in TASK_NAMES {
        assert!(!traces(name).is_empty(), "{name}");
    }
}

#[test]
fn parity_hopper() {
    check_task("hopper");
}

#[test]
fn parity_halfcheetah_with_time_limit() {
    check_task("halfcheetah");
    assert!(
        traces("halfcheetah")
            .iter()
            .any(|t| t.steps.last().is_some_and(|s| s.truncated))
    );
}

#[test]
fn parity_walker2d() {
    check_task("walker2d");
}

#[test]
fn parity_hopper_jump() {
    check_task("hopper-jump");
}

#[test]
fn parity_humanoid_walk() {
    check_task("humanoid-walk");
}

#[test]
fn parity_humanoid_run() {
    check_task("humanoid-run");
}

#[test]
fn parity_quadruped_walk() {
    check_task("quadruped-walk");
}

#[test]
fn parity_quadruped_run() {
    check_task("quadruped-run");
}

#[test]
fn terminating_episodes_are_covered() {
    for name in ["hopper", "walker2d"] {
        assert!(
            traces(name)
                .iter()
                .any(|t| t.steps.last().is_some_and(|s| s.terminated)),
            "{name}"
        );
    }
}

/// The command `task replay` over a fixture gives the same lines as the library.
#[test]
fn replay_command_matches_reference() {
    let tr = &traces("walker2d")[0];
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("in.json");
    let body = serde_json::json!({"qpos": tr.qpos, "qvel": tr.qvel, "actions": tr.actions});
    std::fs::write(&input, body.to_string()).expect("write");
    let out = lmbope_ok(&[
        "task",
        "replay",
        "--task",
        "walker2d",
        "--input",
        input.to_str().expect("utf-8"),
    ]);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(lines.len(), tr.steps.len());
    for (g, w) in lines.iter().zip(&tr.steps) {
        let obs: Vec<f64> = serde_json::from_value(g["obs"].clone()).expect("obs");
        assert_close_vec(&obs, &w.obs, "replay command obs");
        assert!(close(g["reward"].as_f64().expect("reward"), w.reward));
        assert_eq!(g["terminated"].as_bool(), Some(w.terminated));
        assert_eq!(g["truncated"].as_bool(), Some(w.truncated));
    }
}
