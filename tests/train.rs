//! `train`, `eval` and `model-report` from the command line on a small recorded hopper
//! dataset, and the bad inputs they must refuse before any long work.

use std::path::Path;

use lmbope::nn::DenseMlp;
use lmbope::policy::{Dense, SacActor, UniformRandom};
use lmbope::task::Task;

use crate::util::{hdf5_guard, lmbope_err, lmbope_ok};

const TINY: &str = r#"
[latent]
hidden = [16]
max_epochs = 2
[ensemble]
heads = 2
[ensemble.fit]
hidden = [16]
max_epochs = 2
[bc]
hidden = [16]
max_epochs = 2
[value.fit]
hidden = [16]
max_epochs = 2
[fqe]
hidden = [16]
max_steps = 30
warm_start_steps = 10
log_every = 10
[planner]
rollouts = 8
horizon = 3
"#;

fn actor(obs: usize, act: usize) -> SacActor {
    let dense = |out, inp, seed| {
        let named = DenseMlp::random(&[inp, out], seed).to_named("l");
        Dense {
            out,
            inp,
            weight: named[0].data.clone(),
            bias: named[1].data.clone(),
        }
    };
    SacActor {
        hidden: vec![dense(16, obs, 1)],
        mean: dense(act, 16, 2),
        log_std: dense(act, 16, 3),
        log_std_min: -20.0,
        log_std_max: 2.0,
        metadata: Default::default(),
    }
}

/// A D4RL file of random hopper episodes, a tiny config, and two actors (one of walker2d's
/// sizes) in `dir`.
fn setup(dir: &Path) {
    let mut task = lmbope::task::make("hopper").expect("hopper");
    let s = task.spec().clone();
    let mut pol = UniformRandom::new(s.action_low.clone(), s.action_high.clone(), 0);
    let seeds: Vec<u64> = (0..6).collect();
    let ds = lmbope::eval::record_episodes(&mut task, &mut pol, &seeds, 40).expect("episodes");
    {
        let _g = hdf5_guard();
        lmbope::dataset::write_d4rl(&ds, &dir.join("data.hdf5")).expect("write");
    }
    std::fs::write(dir.join("tiny.toml"), TINY).expect("config");
    actor(11, 3)
        .save(&dir.join("actor.safetensors"))
        .expect("actor");
    actor(17, 6)
        .save(&dir.join("walker.safetensors"))
        .expect("actor");
}

fn p(dir: &Path, f: &str) -> String {
    dir.join(f).display().to_string()
}

/// `lmbope train` of `algo` on the hopper file `data` with config `cfg` into `out`.
fn train_hopper(data: &str, algo: &str, cfg: &str, out: &str, extrinsic: Option<&str>) {
    let mut args = vec![
        "train",
        "--dataset",
        data,
        "--task",
        "hopper",
        "--algo",
        algo,
        "--config",
        cfg,
        "--out",
        out,
        "--quiet",
    ];
    if let Some(x) = extrinsic {
        args.extend(["--extrinsic", x]);
    }
    lmbope_ok(&args);
}

#[test]
fn train_eval_and_model_report_from_the_command_line() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    setup(d);
    let (data, cfg) = (p(d, "data.hdf5"), p(d, "tiny.toml"));
    for (algo, extra) in [
        ("l-mbop-e", Some(p(d, "actor.safetensors"))),
        ("mbop", None),
    ] {
        let run = p(d, algo);
        train_hopper(&data, algo, &cfg, &run, extra.as_deref());
        assert!(
            d.join(algo).join("config.toml").exists(),
            "resolved config saved"
        );
        assert!(
            d.join(algo).join("curves/bc.csv").exists(),
            "loss curve written"
        );
        let out = lmbope_ok(&[
            "eval",
            &run,
            "--episodes",
            "2",
            "--max-steps",
            "12",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("json summary");
        assert_eq!(v["episodes"].as_array().map(Vec::len), Some(2));
        assert_eq!(v["algo"], algo);
        assert!(v["planning_ms_per_step"].as_f64().is_some_and(|x| x > 0.0));
        // What the planner did, for reading scores: ESS / N and p_t, with its settings.
        let planning = &v["planning"];
        if algo == "bc" {
            assert!(planning.is_null(), "{out}");
        } else {
            let frac = planning["mean_ess_fraction"].as_f64().expect("ESS / N");
            let p_t = planning["mean_p_t"].as_f64().expect("p_t");
            assert!(frac > 0.0 && frac <= 1.0 + 1e-9, "{frac}");
            assert!((0.0..=1.0).contains(&p_t), "{p_t}");
            assert_eq!(planning["settings"]["return_scale"], "spread");
        }
        assert!(d.join(algo).join("eval/eval.json").exists());
        assert!(
            d.join(algo)
                .join("eval/episodes/episode_0001.mcap")
                .exists()
        );
    }
    let report = lmbope_ok(&[
        "model-report",
        &p(d, "l-mbop-e"),
        &p(d, "mbop"),
        "--dataset",
        &data,
        "--horizon",
        "3",
        "--stride",
        "5",
        "--task-episodes",
        "1",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&report).expect("json");
    assert_eq!(v[0]["model"], "latent");
    assert_eq!(v[1]["model"], "observation");
    // Each critic's calibration: Q_b on the data, Q_c against its policy run in the task,
    // MBOP's truncated value on the data.
    let critics: Vec<(String, String, u64)> = v
        .as_array()
        .expect("runs")
        .iter()
        .flat_map(|r| r["critics"].as_array().cloned().unwrap_or_default())
        .map(|c| {
            (
                c["critic"].as_str().unwrap_or("").to_string(),
                c["against"].as_str().unwrap_or("").to_string(),
                c["calibration"]["points"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    let names: Vec<(&str, &str)> = critics
        .iter()
        .map(|(c, a, _)| (c.as_str(), a.as_str()))
        .collect();
    assert_eq!(
        names,
        [("q_b", "dataset"), ("q_c_0", "task"), ("value", "dataset")],
        "{report}"
    );
    assert!(
        critics.iter().all(|c| c.2 > 0),
        "pairs compared: {critics:?}"
    );
    // --task-episodes 0 leaves Q_c out (nothing to compare it with) instead of a row of NaNs.
    let no_task = lmbope_ok(&[
        "model-report",
        &p(d, "l-mbop-e"),
        "--dataset",
        &data,
        "--horizon",
        "3",
        "--task-episodes",
        "0",
        "--json",
    ]);
    let v0: serde_json::Value = serde_json::from_str(&no_task).expect("json");
    let names0: Vec<&str> = v0[0]["critics"]
        .as_array()
        .expect("critics")
        .iter()
        .map(|c| c["critic"].as_str().unwrap_or(""))
        .collect();
    assert_eq!(names0, ["q_b"], "{no_task}");
    let spread = v[1]["report"]["disagreement"]
        .as_array()
        .expect("disagreement per h");
    assert_eq!(spread.len(), 3);
    assert!(
        spread.iter().all(|x| x.as_f64().is_some_and(|x| x > 0.0)),
        "independently initialised heads disagree: {spread:?}"
    );
    // A run whose stages hold out different episodes has no one held-out set to report on.
    let split_cfg = p(d, "split.toml");
    std::fs::write(
        &split_cfg,
        format!("stage_split_seeds = {{ bc = 1 }}\n{TINY}"),
    )
    .expect("cfg");
    let split_run = p(d, "mbop-split");
    train_hopper(&data, "mbop", &split_cfg, &split_run, None);
    let e = lmbope_err(&["model-report", &split_run, "--horizon", "3"]);
    assert!(
        e.contains("mbop-split") && e.contains("stage_split_seeds") && e.contains("--dataset"),
        "{e}"
    );
    // Zero-shot reward: evaluated in hopper-jump.
    let out = lmbope_ok(&[
        "eval",
        &p(d, "l-mbop-e"),
        "--episodes",
        "1",
        "--max-steps",
        "5",
        "--reward",
        "hopper-jump",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    assert_eq!(v["task"], "hopper-jump");
}

#[test]
fn bad_inputs_are_refused_with_the_file_and_what_was_expected() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    setup(d);
    let (data, run) = (p(d, "data.hdf5"), p(d, "run"));
    let base = [
        "train",
        "--dataset",
        &data,
        "--task",
        "hopper",
        "--out",
        &run,
    ];
    let with = |extra: &[&str]| {
        let mut v: Vec<&str> = base.to_vec();
        v.extend(extra);
        lmbope_err(&v)
    };
    let e = with(&["--algo", "mbop-x"]);
    assert!(e.contains("mbop-x") && e.contains("l-mbop-e"), "{e}");
    std::fs::write(d.join("bad.toml"), "[planner]\nhorizn = 3\n").expect("write");
    let e = with(&["--algo", "mbop", "--config", &p(d, "bad.toml")]);
    assert!(
        e.contains("bad.toml") && e.contains("horizn") && e.contains("rollouts"),
        "{e}"
    );
    let e = with(&["--algo", "l-mbop-e"]);
    assert!(e.contains("extrinsic"), "{e}");
    let e = with(&[
        "--algo",
        "l-mbop-e",
        "--extrinsic",
        &p(d, "walker.safetensors"),
    ]);
    assert!(
        e.contains("walker.safetensors") && e.contains("obs_dim 11"),
        "{e}"
    );
    // A NaN weight is refused by file before any training.
    let mut nan = actor(11, 3);
    nan.mean.weight[0] = f32::NAN;
    nan.save(&d.join("nan.safetensors")).expect("save");
    let e = with(&[
        "--algo",
        "l-mbop-e",
        "--extrinsic",
        &p(d, "nan.safetensors"),
    ]);
    assert!(
        e.contains("nan.safetensors") && e.contains("expected finite weights"),
        "{e}"
    );
    std::fs::write(d.join("junk.safetensors"), b"not a tensor file").expect("write");
    let e = with(&[
        "--algo",
        "l-mbop-e",
        "--extrinsic",
        &p(d, "junk.safetensors"),
    ]);
    assert!(e.contains("junk.safetensors"), "{e}");
    let e = lmbope_err(&[
        "train",
        "--dataset",
        &data,
        "--task",
        "walker2d",
        "--out",
        &run,
        "--algo",
        "bc",
    ]);
    assert!(e.contains("walker2d") || e.contains("17"), "{e}");
    assert!(
        !d.join("run").join("bc.safetensors").exists(),
        "nothing trained"
    );
    let e = lmbope_err(&["eval", &p(d, "nothing-here")]);
    assert!(e.contains("run.json"), "{e}");
}

#[test]
fn reference_onnx_actor_acts_as_its_safetensors_twin() {
    let Some(data) = crate::util::shared_data() else {
        return;
    };
    let pol = data.join("hopper/policies");
    let onnx = lmbope::policy::MlpPolicy::from_onnx(&pol.join("sac-medium.onnx")).expect("onnx");
    let sac = SacActor::load(&pol.join("sac-medium.safetensors")).expect("sac");
    for i in 0..5 {
        let obs: Vec<f32> = (0..11)
            .map(|j| ((i * 11 + j) as f32 * 0.37).sin())
            .collect();
        let (a, b) = (
            onnx.actions(&lmbope::nn::Rows::one(obs.clone()))
                .expect("shape"),
            sac.deterministic(&obs),
        );
        for (u, v) in a.as_slice().iter().zip(&b) {
            assert!((u - v).abs() < 1e-5, "{u} vs {v}");
        }
    }
    // As an extrinsic arm, end to end.
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    setup(d);
    let (run, onnx_path) = (
        p(d, "run"),
        pol.join("sac-medium.onnx").display().to_string(),
    );
    lmbope_ok(&[
        "train",
        "--dataset",
        &p(d, "data.hdf5"),
        "--task",
        "hopper",
        "--algo",
        "mbop-e",
        "--extrinsic",
        &onnx_path,
        "--config",
        &p(d, "tiny.toml"),
        "--out",
        &run,
        "--quiet",
    ]);
    let out = lmbope_ok(&[
        "eval",
        &run,
        "--episodes",
        "1",
        "--max-steps",
        "5",
        "--json",
    ]);
    assert!(out.contains("\"algo\": \"mbop-e\""), "{out}");
}

/// Issue 12's probes from the command line: every bad setting is refused naming its key
/// before work starts, a damaged stage is retrained on resume, evaluations record their
/// settings and replace old logs, messages name the path.
#[test]
fn settings_are_checked_before_work_from_the_command_line() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    setup(d);
    let (data, cfg, run) = (p(d, "data.hdf5"), p(d, "tiny.toml"), p(d, "run"));
    let train = |config: &str, extra: &[&str]| {
        let mut v = vec![
            "train",
            "--dataset",
            &data,
            "--task",
            "hopper",
            "--algo",
            "l-mbop",
            "--config",
            config,
            "--out",
            &run,
            "--quiet",
        ];
        v.extend(extra);
        v.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    fn args(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }
    std::fs::write(d.join("nan.toml"), format!("{TINY}\nkappa = nan\n")).expect("write");
    let e = lmbope_err(&args(&train(&p(d, "nan.toml"), &[])));
    assert!(
        e.contains("nan.toml") && e.contains("planner.kappa = NaN"),
        "{e}"
    );
    assert!(!d.join("run/run.json").exists(), "nothing written");
    lmbope_ok(&args(&train(&cfg, &[])));
    let e = lmbope_err(&args(&train(&cfg, &["--seed", "3"])));
    assert!(e.contains("config.seed: 0 -> 3"), "{e}");
    for (flag, value, key) in [
        ("--episodes", "0", "episodes = 0"),
        ("--max-steps", "0", "max_steps = 0"),
        ("--threads", "0", "threads = 0"),
        ("--kappa", "nan", "planner.kappa = NaN"),
        // A negative number is a value to judge, not another flag.
        ("--kappa", "-2", "planner.kappa = -2"),
        ("--beta", "2", "planner.beta = 2"),
        ("--rollouts", "0", "planner.rollouts = 0"),
        ("--horizon", "0", "planner.horizon = 0"),
        ("--k-q", "0", "arms.k_q = 0"),
        // Sizes whose products overflowed (a panic in a debug build, a wrapped size in a
        // release one) are refused by name.
        (
            "--rollouts",
            "9223372036854775807",
            "planner.rollouts = 9223372036854775807",
        ),
        (
            "--horizon",
            "18446744073709551615",
            "planner.horizon = 18446744073709551615",
        ),
        (
            "--k-q",
            "18446744073709551615",
            "arms.k_q = 18446744073709551615",
        ),
        ("--episodes", "100000000000", "episodes = 100000000000"),
        ("--threads", "100000000000", "threads = 100000000000"),
    ] {
        let e = lmbope_err(&["eval", &run, flag, value]);
        assert!(e.contains(key), "{flag} {value}: {e}");
    }
    let e = lmbope_err(&[
        "eval",
        &run,
        "--rollouts",
        "1000000",
        "--memory-limit-mb",
        "64",
    ]);
    assert!(e.contains("planner.rollouts") && e.contains("MiB"), "{e}");
    assert!(!d.join("run/eval/eval.json").exists(), "no phantom result");
    // A truncated stage file: refused by eval with its path, retrained by train.
    let bc = d.join("run/bc.safetensors");
    let bytes = std::fs::read(&bc).expect("bc");
    std::fs::write(&bc, &bytes[..bytes.len() / 2]).expect("truncate");
    let e = lmbope_err(&["eval", &run, "--episodes", "1"]);
    assert_eq!(e.matches("bc.safetensors").count(), 1, "the path once: {e}");
    let out = crate::util::lmbope(&args(&train(&cfg, &[])));
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && log.contains("bc: the finished stage's file failed"),
        "{log}"
    );
    // The largest seed runs (the episodes' seeds wrap).
    lmbope_ok(&[
        "eval",
        &run,
        "--episodes",
        "2",
        "--max-steps",
        "3",
        "--seed",
        "18446744073709551615",
    ]);
    // Logs of an earlier evaluation go; the summary records the settings.
    lmbope_ok(&["eval", &run, "--episodes", "3", "--max-steps", "5"]);
    let json = lmbope_ok(&[
        "eval",
        &run,
        "--episodes",
        "1",
        "--max-steps",
        "6",
        "--kappa",
        "1.5",
        "--bandit-min-rollouts",
        "2",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    assert_eq!(v["settings"]["max_steps"], 6);
    assert_eq!(v["settings"]["planner"]["kappa"], 1.5);
    assert_eq!(v["settings"]["planner"]["bandit_min_rollouts"], 2);
    let logs = std::fs::read_dir(d.join("run/eval/episodes"))
        .expect("logs")
        .count();
    assert_eq!(logs, 1);
    // An output folder that cannot be made is named as such (it read "MuJoCo model").
    std::fs::write(d.join("file"), "x").expect("write");
    let bad_out = p(d, "file/eval");
    let e = lmbope_err(&["eval", &run, "--episodes", "1", "--out", &bad_out]);
    assert!(
        e.contains("file/eval") && e.contains("output folder"),
        "{e}"
    );
    assert!(!e.contains("MuJoCo"), "{e}");
}

#[test]
fn bench_plan_reports_peak_memory_per_cell() {
    let out = lmbope_ok(&[
        "bench",
        "plan",
        "--rollouts",
        "20",
        "--horizons",
        "2",
        "--threads",
        "1",
        "--steps",
        "1",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let cells = v["cells"].as_array().expect("cells");
    // Both models at K = 1 and 3 heads (the default `--heads 1,3`).
    assert_eq!(cells.len(), 4);
    let heads: Vec<u64> = cells.iter().filter_map(|c| c["heads"].as_u64()).collect();
    assert_eq!(heads, [1, 1, 3, 3]);
    for c in cells {
        assert!(
            c["estimated_buffer_mb"].as_f64().is_some_and(|m| m > 0.0),
            "{c}"
        );
        if std::path::Path::new("/proc/self/clear_refs").exists() {
            assert!(c["peak_rss_mb"].as_f64().is_some_and(|m| m > 0.0), "{c}");
        }
    }
}
