//! SAC actors (the shared layout), and `data generate` end to end on a tiny budget, including
//! a kill and a resume.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lmbope::dataset::{ReadOptions, read};
use lmbope::eval::run_episode;
use lmbope::nn::{NamedTensor, TensorFile};
use lmbope::policy::{SacActor, SacPolicy};
use lmbope::task::make;

use crate::util::{lmbope_err, lmbope_ok, shared_data};

/// The reference SAC actors load, and acting with them in our hopper gives about the return
/// their makers measured (gymnasium 1.4 / MuJoCo 4.0 there, 3.17 here).
#[test]
fn shared_sac_actors_act_as_measured() {
    let Some(root) = shared_data() else { return };
    let mut task = make("hopper").expect("task");
    for (name, tolerance) in [("sac-expert", 0.15), ("sac-medium", 0.15)] {
        let actor = SacActor::load(&root.join(format!("hopper/policies/{name}.safetensors")))
            .expect("actor");
        assert_eq!((actor.obs_dim(), actor.act_dim()), (11, 3));
        let measured: f64 = actor.metadata["eval_return"].parse().expect("eval_return");
        let mut policy = SacPolicy::new(actor, true, 0);
        let n = 5;
        let mean = (0..n)
            .map(|s| {
                run_episode(&mut task, &mut policy, s, 1000)
                    .expect("episode")
                    .episode_return
            })
            .sum::<f64>()
            / n as f64;
        assert!(
            (mean - measured).abs() < tolerance * measured,
            "{name}: {mean:.1} here vs {measured:.1} measured by its maker"
        );
    }
}

#[test]
fn actor_files_with_the_wrong_layout_are_refused() {
    let d = tempfile::tempdir().expect("tempdir");
    let p = d.path().join("bad.safetensors");
    let t = |name: &str, shape: Vec<usize>| NamedTensor {
        name: name.into(),
        data: vec![0.0; shape.iter().product()],
        shape,
    };
    TensorFile {
        tensors: vec![
            t("hidden.0.weight", vec![4, 3]),
            t("hidden.0.bias", vec![4]),
        ],
        metadata: Default::default(),
    }
    .write(&p)
    .expect("write");
    let err = SacActor::load(&p).expect_err("no heads").to_string();
    assert!(
        err.contains("bad.safetensors") && err.contains("mean.weight"),
        "{err}"
    );
    TensorFile {
        tensors: vec![
            t("hidden.0.weight", vec![4, 3]),
            t("hidden.0.bias", vec![4]),
            t("mean.weight", vec![2, 4]),
            t("mean.bias", vec![2]),
            t("log_std.weight", vec![2, 5]),
            t("log_std.bias", vec![2]),
        ],
        metadata: Default::default(),
    }
    .write(&p)
    .expect("write");
    let err = SacActor::load(&p).expect_err("shape").to_string();
    assert!(
        err.contains("log_std.weight") && err.contains("expected [2, 4]"),
        "{err}"
    );
    std::fs::write(&p, b"garbage").expect("write");
    assert!(
        SacActor::load(&p)
            .expect_err("garbage")
            .to_string()
            .contains("not a safetensors file")
    );
}

fn generate_args(out: &str) -> Vec<&str> {
    vec![
        "data",
        "generate",
        "--task",
        "hopper",
        "--out",
        out,
        "--steps",
        "900",
        "--eval-every",
        "300",
        "--size",
        "400",
        "--config",
    ]
}

fn write_config(dir: &Path) -> String {
    // A small network and batch keep the test to seconds; every phase still runs.
    let p = dir.join("tiny.toml");
    std::fs::write(&p, "[sac]\nhidden = [32, 32]\nbatch_size = 64\nlearning_starts = 300\neval_episodes = 2\n\n[generate]\ncollect_envs = 2\n")
        .expect("config");
    p.display().to_string()
}

fn check_outputs(out: &Path) {
    check_outputs_made(out, true);
}

/// The actors, their logs and the five datasets; with `full_curve`, SAC's every evaluation.
fn check_outputs_made(out: &Path, full_curve: bool) {
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["actors"].as_array().expect("actors").len(), 4);
    for q in ["low", "medium", "medium-expert", "expert"] {
        let a = SacActor::load(&out.join(format!("policies/sac-{q}.safetensors"))).expect("actor");
        assert_eq!(a.metadata["quality"], q);
        assert!(a.metadata.contains_key("eval_return"));
        let log = lmbope::dataset::episode_log::read_episode_log(
            &out.join(format!("episodes/sac-{q}/episode_000.mcap")),
        )
        .expect("mcap log");
        let s = log.summary.expect("summary");
        assert_eq!(s.steps, log.steps.len());
        assert!(log.steps[0].qpos.is_some());
    }
    for q in [
        "random",
        "medium",
        "medium-replay",
        "medium-expert",
        "expert",
    ] {
        let ds = read(
            &out.join(format!("lmbope/hopper-{q}-v0")),
            ReadOptions::default(),
        )
        .expect("dataset");
        let want = match q {
            "medium-expert" => 800,
            "medium-replay" => ds.num_transitions(),
            _ => 400,
        };
        assert_eq!(ds.num_transitions(), want, "{q}");
        assert_eq!(ds.meta.task.as_deref(), Some("hopper"));
        assert!(ds.meta.reference_scores.is_some());
    }
    if !full_curve {
        return;
    }
    let evals = std::fs::read_to_string(out.join("sac/eval.jsonl")).expect("evals");
    let steps: Vec<u64> = evals
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).expect("line")["step"]
                .as_u64()
                .expect("step")
        })
        .collect();
    assert_eq!(
        steps,
        vec![300, 600, 900],
        "one evaluation per period, none twice"
    );
}

#[test]
fn generate_makes_five_datasets_and_four_actors() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("gen");
    let cfg = write_config(d.path());
    let mut args = generate_args(out.to_str().expect("utf-8"));
    args.push(&cfg);
    let printed = lmbope_ok(&args);
    assert!(
        printed.contains("lmbope/hopper-medium-replay-v0"),
        "{printed}"
    );
    check_outputs(&out);
    // A second run finds everything made and keeps it.
    let again = lmbope_ok(&args);
    assert!(again.contains("summary:"), "{again}");
    // The data card: every dataset's row beside D4RL's, and a sha256 per file that is the
    // file's.
    let d4rl = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../experiments/paper/d4rl_datasets.toml"
    );
    let card = lmbope_ok(&["data", "card", out.to_str().expect("utf-8"), "--d4rl", d4rl]);
    for q in [
        "random",
        "medium",
        "medium-replay",
        "medium-expert",
        "expert",
    ] {
        assert!(
            card.contains(&format!("| lmbope/hopper-{q}-v0 |")),
            "{q}: {card}"
        );
    }
    assert!(
        card.contains("| 44.0 |"),
        "D4RL's hopper-medium beside ours: {card}"
    );
    assert!(
        card.contains("--kept experiments/results/generated/hopper"),
        "{card}"
    );
    let data = out.join("lmbope/hopper-medium-v0/data/main_data.hdf5");
    let sum = lmbope::generate::card::sha256_of(&data).expect("sha256");
    assert_eq!(sum.len(), 64);
    assert!(
        card.contains(&format!(
            "lmbope/hopper-medium-v0/data/main_data.hdf5 | {} | `{sum}` |",
            std::fs::metadata(&data).expect("size").len()
        )),
        "{card}"
    );
}

/// What a generation made, for comparing two runs: every evaluation's return, every kept
/// and snapshot actor (weights and metadata), and every dataset's arrays.
fn made(
    out: &Path,
) -> (
    Vec<f64>,
    Vec<(String, SacActor)>,
    Vec<lmbope::dataset::Dataset>,
) {
    let curve = std::fs::read_to_string(out.join("sac/eval.jsonl"))
        .expect("evals")
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).expect("line")["mean_return"]
                .as_f64()
                .expect("return")
        })
        .collect();
    let mut actors = Vec::new();
    for dir in ["policies", "sac/actors"] {
        let mut files: Vec<_> = std::fs::read_dir(out.join(dir))
            .expect("actors")
            .map(|e| e.expect("entry").path())
            .collect();
        files.sort();
        for f in files {
            let name = f.file_name().expect("name").to_string_lossy().into_owned();
            actors.push((name, SacActor::load(&f).expect("actor")));
        }
    }
    let datasets = [
        "random",
        "medium",
        "medium-replay",
        "medium-expert",
        "expert",
    ]
    .iter()
    .map(|q| {
        read(
            &out.join(format!("lmbope/hopper-{q}-v0")),
            ReadOptions::default(),
        )
        .expect("dataset")
    })
    .collect();
    (curve, actors, datasets)
}

/// A generation killed after its first checkpoint and resumed makes what one that ran
/// straight through makes (same seed, same machine): the checkpoint cuts the running episodes
/// and records the seeds of the next ones, so nothing of the resumed run depends on the kill.
#[test]
fn a_killed_generate_resumes_as_if_never_stopped() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("gen");
    let cfg = write_config(d.path());
    let straight = d.path().join("straight");
    let mut straight_args = generate_args(straight.to_str().expect("utf-8"));
    straight_args.push(&cfg);
    lmbope_ok(&straight_args);
    let mut args = generate_args(out.to_str().expect("utf-8"));
    args.push(&cfg);
    let mut child = Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let state = out.join("sac/checkpoint/state.json");
    let t = Instant::now();
    while !state.exists() && t.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill");
    let _ = child.wait();
    assert!(state.exists(), "a checkpoint was written before the kill");
    assert!(!out.join("summary.json").exists(), "killed before the end");
    let printed = lmbope_ok(&args);
    assert!(printed.contains("summary:"), "{printed}");
    check_outputs(&out);
    let (curve, actors, datasets) = made(&out);
    let (want_curve, want_actors, want_datasets) = made(&straight);
    assert_eq!(curve, want_curve, "learning curve");
    assert_eq!(actors.len(), want_actors.len());
    for ((name, a), (_, b)) in actors.iter().zip(&want_actors) {
        assert_eq!(a, b, "{name}");
    }
    same_datasets(datasets, want_datasets);
}

/// The datasets of two generations hold the same episodes and metadata (but for the folders
/// they were read from).
fn same_datasets(
    datasets: Vec<lmbope::dataset::Dataset>,
    want_datasets: Vec<lmbope::dataset::Dataset>,
) {
    assert_eq!(datasets.len(), want_datasets.len());
    for (mut a, mut b) in datasets.into_iter().zip(want_datasets) {
        let quality = a.meta.quality.clone();
        // The folders they were read from differ; the rest must not.
        for m in [&mut a.meta, &mut b.meta] {
            m.sources.clear();
            if let Some(r) = &mut m.reference_scores {
                r.source.clear();
            }
        }
        assert_eq!(a.meta, b.meta, "{quality:?}");
        assert_eq!(a.num_episodes(), b.num_episodes(), "{quality:?}");
        for (i, (x, y)) in a.episodes().zip(b.episodes()).enumerate() {
            assert_eq!(x.observations, y.observations, "{quality:?} episode {i}");
            assert_eq!(x.actions, y.actions, "{quality:?} episode {i}");
            assert_eq!(x.rewards, y.rewards, "{quality:?} episode {i}");
            assert_eq!(x.terminations, y.terminations, "{quality:?} episode {i}");
            assert_eq!(x.truncations, y.truncations, "{quality:?} episode {i}");
        }
    }
}

/// A generation's kept part (summary.json, generate.toml, policies/: what the repository keeps
/// of a DMC run) remakes the same datasets in a new folder, training SAC again only up to the
/// medium actor's step; other settings than the kept run's are refused.
#[test]
fn a_kept_generation_is_remade_as_it_was() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("gen");
    // Learning from step 100, so the medium actor (at 300 steps or later) and the replay up to
    // it come from SAC's updates, whose arithmetic the remake must repeat.
    let cfg = d.path().join("early.toml");
    std::fs::write(&cfg, "[sac]\nhidden = [32, 32]\nbatch_size = 64\nlearning_starts = 100\neval_episodes = 2\n\n[generate]\ncollect_envs = 2\n")
        .expect("config");
    let cfg = cfg.display().to_string();
    let mut args = generate_args(out.to_str().expect("utf-8"));
    args.push(&cfg);
    lmbope_ok(&args);
    let kept = d.path().join("kept");
    std::fs::create_dir_all(kept.join("policies")).expect("kept/");
    for f in ["summary.json", "generate.toml"] {
        std::fs::copy(out.join(f), kept.join(f)).expect("copy");
    }
    for q in ["low", "medium", "medium-expert", "expert"] {
        let f = format!("policies/sac-{q}.safetensors");
        std::fs::copy(out.join(&f), kept.join(&f)).expect("copy actor");
    }
    let remade = d.path().join("remade");
    let remade_s = remade.to_str().expect("utf-8");
    let kept_s = kept.to_str().expect("utf-8");
    let printed = lmbope_ok(&[
        "data", "generate", "--task", "hopper", "--out", remade_s, "--kept", kept_s,
    ]);
    assert!(printed.contains("every figure as kept"), "{printed}");
    check_outputs_made(&remade, false);
    let summary = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("json")
    };
    let (a, b) = (summary(&out), summary(&remade));
    assert_eq!(a["datasets"].as_array().map(Vec::len), Some(5));
    for (x, y) in a["datasets"]
        .as_array()
        .expect("datasets")
        .iter()
        .zip(b["datasets"].as_array().expect("datasets"))
    {
        for k in ["quality", "episodes", "transitions", "return_mean"] {
            assert_eq!(x[k], y[k], "{k} of {}", x["quality"]);
        }
    }
    assert_eq!(a["learning_curve"], b["learning_curve"]);
    let medium_step = a["actors"]
        .as_array()
        .expect("actors")
        .iter()
        .find(|x| x["quality"] == "medium")
        .expect("medium")["train_steps"]
        .as_u64()
        .expect("steps");
    assert_eq!(
        b["remade_from"]["sac_steps_retrained"].as_u64(),
        Some(medium_step)
    );
    assert_eq!(b["remade_from"]["differences"], serde_json::json!([]));
    // The remade files hold the kept ones' every transition.
    same_datasets(made(&remade).2, made(&out).2);
    // A remake with other settings would not be the kept datasets.
    let other = d.path().join("other.toml");
    std::fs::write(&other, "[sac]\nhidden = [16, 16]\n").expect("config");
    let err = lmbope_err(&[
        "data",
        "generate",
        "--task",
        "hopper",
        "--out",
        d.path().join("other").to_str().expect("utf-8"),
        "--kept",
        kept_s,
        "--config",
        other.to_str().expect("utf-8"),
    ]);
    assert!(
        err.contains("differ from") && err.contains("generate.toml"),
        "{err}"
    );
    // The kept summary of another task is refused by name.
    let err = lmbope_err(&[
        "data", "generate", "--task", "walker2d", "--out", remade_s, "--kept", kept_s,
    ]);
    assert!(
        err.contains("summary.json: task: expected walker2d"),
        "{err}"
    );
}

/// Every generate config in experiments/ parses with the documented keys.
#[test]
fn experiment_generate_configs_parse() {
    let dir = crate::util::repo().join("experiments");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("experiments/") {
        let p = e.expect("entry").path();
        if p.file_name()
            .is_some_and(|f| f.to_string_lossy().starts_with("generate_"))
        {
            let text = std::fs::read_to_string(&p).expect("read");
            let f: lmbope::generate::GenerateFile =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            lmbope::validation::Validate::validate(&f.sac).expect("valid sac settings");
            n += 1;
        }
    }
    assert!(n >= 1);
}

/// A run's kept part, taken while it runs (`data keep`: no replay buffer, only the actors
/// that can still be picked), carries the run on in a new folder (another machine): SAC goes on
/// from the portable checkpoint, medium-replay is trained again from step 0 (the training
/// episodes stayed behind), and the recipe finishes. Keeping again into the same folder
/// brings it up to date; a kept part of other settings is refused.
#[test]
fn an_unfinished_run_is_carried_on_from_its_kept_part() {
    let _hdf5 = crate::util::hdf5_guard();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("gen");
    let cfg = write_config(d.path());
    let mut args = generate_args(out.to_str().expect("utf-8"));
    args.push(&cfg);
    args[7] = "300";
    let kept = d.path().join("kept");
    let kept_s = kept.to_str().expect("utf-8").to_string();
    args.extend(["--keep-to", kept_s.as_str()]);
    let printed = lmbope_ok(&args);
    assert!(printed.contains("kept the finished run"), "{printed}");
    assert!(kept.join("summary.json").exists());
    assert!(kept.join("policies/sac-medium.safetensors").exists());
    // The same folder as it stood at its last checkpoint, before the recipe's end.
    std::fs::remove_file(out.join("summary.json")).expect("rm");
    std::fs::remove_file(kept.join("summary.json")).expect("rm");
    std::fs::remove_dir_all(kept.join("policies")).expect("rm");
    let printed = lmbope_ok(&[
        "data",
        "keep",
        "--from",
        out.to_str().expect("utf-8"),
        "--to",
        &kept_s,
        "--json",
    ]);
    let p: serde_json::Value = serde_json::from_str(&printed).expect("json");
    assert_eq!(p["step"], 300);
    assert_eq!(p["finished"], false, "{printed}");
    assert!(p["bytes"].as_u64().expect("bytes") < 2_000_000, "{printed}");
    assert!(!kept.join("sac/checkpoint/replay.bin").exists());
    assert!(kept.join("sac/checkpoint/state.json").exists());
    assert!(
        out.join("sac/checkpoint/replay.bin").exists(),
        "the run's own is left"
    );
    // Carry the run on to 900 steps in a new folder, from the kept part alone.
    let mut settings = std::fs::read_to_string(kept.join("generate.toml")).expect("toml");
    settings = settings.replace("total_steps = 300", "total_steps = 900");
    std::fs::write(kept.join("generate.toml"), &settings).expect("toml");
    let moved = d.path().join("moved");
    let moved_s = moved.to_str().expect("utf-8");
    let printed = lmbope_ok(&[
        "data", "generate", "--task", "hopper", "--out", moved_s, "--kept", &kept_s,
    ]);
    assert!(printed.contains("summary:"), "{printed}");
    check_outputs_made(&moved, false);
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(moved.join("summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(summary["portable_resumes"], serde_json::json!([300]));
    assert_eq!(summary["sac_steps"], 900);
    let curve: Vec<u64> = summary["learning_curve"]
        .as_array()
        .expect("curve")
        .iter()
        .map(|p| p[0].as_u64().expect("step"))
        .collect();
    assert_eq!(curve, vec![300, 600, 900]);
    // The learning curve's first point is the kept one, to the digit.
    let kept_curve = std::fs::read_to_string(kept.join("sac/eval.jsonl")).expect("kept curve");
    let kept_first: serde_json::Value =
        serde_json::from_str(kept_curve.lines().next().expect("line")).expect("json");
    assert_eq!(summary["learning_curve"][0][1], kept_first["mean_return"]);
    // Settings of another run are refused by name.
    std::fs::write(
        kept.join("generate.toml"),
        settings.replace("seed = 0", "seed = 5"),
    )
    .expect("toml");
    let err = lmbope_err(&["data", "keep", "--from", moved_s, "--to", &kept_s]);
    assert!(err.contains("another generation's settings"), "{err}");
}
