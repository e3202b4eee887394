//! `experiment run / report / slurm` on the shipped demo data at a tiny size: cells, resume,
//! shards, and the recordings read back with rerun-sdk.

use std::path::Path;

use crate::util::{lmbope_ok, repo};

/// Networks, training and evaluation of the tiny experiments: seconds a cell.
const TINY_TRAINING: &str = r#"[defaults]
latent = { hidden = [16], max_epochs = 2 }
ensemble = { heads = 2, fit = { hidden = [16], max_epochs = 2 } }
bc = { hidden = [16], max_epochs = 2 }
value = { fit = { hidden = [16], max_epochs = 2 } }
fqe = { hidden = [16], max_steps = 30, warm_start_steps = 10, log_every = 10 }
planner = { rollouts = 8, horizon = 3 }
[eval]
episodes = 2
max_steps = 15
"#;

/// Runs every shard of `file` into `out`, one after the other.
fn run_shards(file: &Path, out: &Path, count: usize) {
    for i in 0..count {
        let shard = format!("{i}/{count}");
        lmbope_ok(&[
            "experiment",
            "run",
            s(file),
            "--out",
            s(out),
            "--shard",
            &shard,
        ]);
    }
}

/// The demo experiment at a tiny size, written beside the shipped demo data.
fn tiny_experiment(dir: &Path) -> std::path::PathBuf {
    let data = repo().join("experiments/demo_data");
    let text = format!(
        r#"
name = "tiny"
figure = "score-vs-parameter"
seeds = [0, 1]
algos = ["mbop", "l-mbop-e"]
[[datasets]]
name = "hmr"
paths = ["{data}/hopper-medium-replay-15k.hdf5"]
size = 3000
[[extrinsic]]
name = "sac-medium"
path = "{data}/sac-medium.safetensors"
[sweep]
key = "arms.sigma_m"
values = [0.5, 1.0]
{TINY_TRAINING}"#,
        data = data.display()
    );
    let p = dir.join("tiny.toml");
    std::fs::write(&p, text).expect("write");
    p
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn results(out: &Path) -> Vec<(String, String)> {
    let Ok(dir) = std::fs::read_dir(out.join("cells")) else {
        return Vec::new();
    };
    let mut v: Vec<(String, String)> = dir
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let r = e.path().join("result.json");
            let text = std::fs::read_to_string(&r).ok()?;
            let j: serde_json::Value = serde_json::from_str(&text).ok()?;
            Some((
                e.file_name().to_string_lossy().to_string(),
                format!(
                    "{:?}",
                    j["summary"]["episodes"].as_array().map(|a| a
                        .iter()
                        .map(|e| e["episode_return"].as_f64())
                        .collect::<Vec<_>>())
                ),
            ))
        })
        .collect();
    v.sort();
    v
}

/// Entity paths and their row counts of a recording, read with rerun-sdk.
fn entities(rrd: &Path) -> Option<serde_json::Value> {
    let py = match std::env::var("LMBOPE_RRD_PYTHON") {
        Ok(p) => p,
        Err(_) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "LMBOPE_RRD_PYTHON (rerun-sdk 0.36.3) is required under CI: run `make test`"
            );
            eprintln!(
                "SKIPPED: reading {} back needs LMBOPE_RRD_PYTHON (make rrd-venv)",
                rrd.display()
            );
            return None;
        }
    };
    let out = std::process::Command::new(py)
        .arg(repo().join("scripts/rrd_entities.py"))
        .arg(rrd)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("json"))
}

/// The number of episodes in a cell's result.json.
fn r_episodes(out: &Path, id: &str) -> u64 {
    let r: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("cells").join(id).join("result.json")).expect("result"),
    )
    .expect("json");
    r["summary"]["episodes"].as_array().expect("episodes").len() as u64
}

#[test]
fn experiment_runs_resumes_shards_and_records() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let full = d.join("full");
    // Zero episodes or steps would write 0-episode results that count as finished cells.
    for (flag, key) in [
        ("--episodes", "eval.episodes = 0"),
        ("--max-steps", "eval.max_steps = 0"),
    ] {
        let e =
            crate::util::lmbope_err(&["experiment", "run", s(&file), "--out", s(&full), flag, "0"]);
        assert!(e.contains(key), "{e}");
        assert!(!full.join("cells").exists(), "no cell was started");
    }
    lmbope_ok(&["experiment", "run", s(&file), "--out", s(&full)]);
    let first = results(&full);
    assert_eq!(first.len(), 8, "2 variants x 2 values x 2 seeds: {first:?}");
    // Resume: a finished cell is kept, a missing one is run again with the same outcome.
    let gone = full.join("cells").join(&first[0].0).join("result.json");
    std::fs::remove_file(&gone).expect("remove");
    lmbope_ok(&["experiment", "run", s(&file), "--out", s(&full)]);
    assert_eq!(results(&full), first, "resumed run = first run");
    // Two shards into one folder, then the report, give the same table.
    let sharded = d.join("sharded");
    run_shards(&file, &sharded, 2);
    assert_eq!(results(&sharded), first);
    // --only runs the matching cells and leaves the rest; a pattern matching none is an error.
    let part = d.join("part");
    let only = ["experiment", "run", s(&file), "--out", s(&part), "--only"];
    lmbope_ok(&[&only[..], &["l-mbop-e__arms.sigma_m-0.5"]].concat());
    let want: Vec<_> = first
        .iter()
        .filter(|(id, _)| id.contains("l-mbop-e__arms.sigma_m-0.5"))
        .cloned()
        .collect();
    assert_eq!((want.len(), results(&part)), (2, want.clone()));
    let e = crate::util::lmbope_err(&[&only[..], &["no-such-cell"]].concat());
    assert!(e.contains("'no-such-cell'"), "{e}");
    // `experiment cells` lists the grid in order with each cell's state there.
    let listed = lmbope_ok(&["experiment", "cells", s(&file), "--out", s(&part)]);
    assert!(
        listed.contains("8 cells in")
            && listed.contains("2 finished, 0 stale, 0 waiting, 6 missing"),
        "{listed}"
    );
    let lines = |args: &[&str]| -> Vec<serde_json::Value> {
        lmbope_ok(&[&["experiment", "cells", s(&file), "--json"][..], args].concat())
            .lines()
            .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
            .collect()
    };
    let all = lines(&["--out", s(&part)]);
    let indices: Vec<u64> = all
        .iter()
        .map(|c| c["index"].as_u64().expect("index"))
        .collect();
    assert_eq!(indices, (0..8).collect::<Vec<u64>>());
    let done = lines(&["--out", s(&part), "--state", "finished"]);
    let mut ids: Vec<&str> = done.iter().map(|c| c["id"].as_str().expect("id")).collect();
    ids.sort();
    assert_eq!(
        ids,
        want.iter().map(|(id, _)| id.as_str()).collect::<Vec<_>>()
    );
    assert!(
        done.iter()
            .all(|c| c["score"].is_f64() && c["state"] == "finished")
    );
    assert_eq!(
        lines(&["--out", s(&d.join("nowhere")), "--state", "missing"]).len(),
        8
    );
    // --cache: another folder reuses the first run's stages, training nothing.
    let reuse = d.join("reuse");
    let cache = full.join("cache");
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&reuse),
        "--cache",
        s(&cache),
        "--only",
        "l-mbop-e__arms.sigma_m-0.5",
    ]);
    assert_eq!(results(&reuse), want);
    for (id, _) in &want {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(reuse.join("cells").join(id).join("result.json"))
                .expect("result"),
        )
        .expect("json");
        assert_eq!(
            r["train_secs"].as_f64(),
            Some(0.0),
            "{id}: every stage cached"
        );
        assert!(r.get("stage_secs").is_none(), "{id}: no stage trained here");
    }
    // The cells that trained a stage timed it (cells that differ only in planning settings
    // took theirs from the cache, and the resumed cell found its own stages finished).
    let mut timed: std::collections::BTreeMap<String, usize> = Default::default();
    for (id, _) in &first {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(full.join("cells").join(id).join("result.json"))
                .expect("result"),
        )
        .expect("json");
        if let Some(m) = r["stage_secs"].as_object() {
            for (stage, secs) in m {
                assert!(
                    secs.as_f64().is_some_and(|x| x >= 0.0),
                    "{id}: {stage} {secs}"
                );
                *timed.entry(stage.clone()).or_default() += 1;
            }
        }
    }
    assert!(
        ["dynamics", "latent", "q_c_0"]
            .iter()
            .all(|k| timed.contains_key(*k)),
        "{timed:?}"
    );
    assert!(
        !reuse.join("cache").exists(),
        "the given cache, not OUT/cache"
    );
    let a = lmbope_ok(&["experiment", "report", s(&full)]);
    let b = lmbope_ok(&["experiment", "report", s(&sharded)]);
    assert_eq!(a, b);
    // Where the training time went, per stage, on stderr (wall times stay out of the table).
    let report_err = crate::util::lmbope(&["experiment", "report", s(&full)]);
    let report_err = String::from_utf8_lossy(&report_err.stderr);
    assert!(
        report_err.contains("Training minutes by stage")
            && timed
                .keys()
                .all(|k| report_err.contains(&format!(" {k} |"))),
        "{report_err}"
    );
    assert!(a.contains("| hmr | 0.5 |") && a.contains("l-mbop-e"), "{a}");
    // Every planning cell carries its MPPI effective sample size, in the table and the CSV.
    assert_eq!(a.matches(", ESS/N ").count(), 4, "{a}");
    let csv = std::fs::read_to_string(full.join("report.csv")).expect("csv");
    assert!(
        csv.lines()
            .next()
            .is_some_and(|h| h.ends_with(",ess_fraction,train_secs,eval_secs,other_score_mean")),
        "{csv}"
    );
    // The table says which reference returns its scores stand on (hopper data: D4RL's).
    assert!(a.contains("Scores normalised with:\n\n- hmr: "), "{a}");
    let range = "(0 = return -20.27, 100 = return 3234)";
    assert!(a.contains(range), "D4RL's hopper returns named: {a}");
    // Results written before the returns were recorded: the report solves them from two
    // episodes (the score is linear in the return).
    for (id, _) in &want {
        let p = reuse.join("cells").join(id).join("result.json");
        let mut r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).expect("result")).expect("json");
        let summary = r["summary"].as_object_mut().expect("summary");
        assert!(summary.remove("score_range").is_some(), "{id}: recorded");
        std::fs::write(&p, serde_json::to_string(&r).expect("json")).expect("write");
    }
    let old = lmbope_ok(&["experiment", "report", s(&reuse)]);
    assert!(old.contains(range), "{old}");
    // A result kept without its recording: its tab in report.rrd is drawn from result.json
    // (a note, scores per episode, per-step bands over episodes), and the report names it.
    let (unrecorded, _) = &want[0];
    std::fs::remove_file(reuse.join("cells").join(unrecorded).join("recording.rrd"))
        .expect("the cell was recorded");
    let err = crate::util::lmbope(&["experiment", "report", s(&reuse)]);
    let err = String::from_utf8_lossy(&err.stderr);
    assert!(
        err.contains(&format!(
            "1 of {} finished cell(s) have no recording.rrd (kept without it): their tabs in \
             report.rrd show what result.json holds",
            want.len()
        )) && err.contains(&format!("PCA maps: {unrecorded}\n")),
        "{err}"
    );
    if let Some(e) = entities(&reuse.join("report.rrd")) {
        let e = &e["entities"];
        let rows = |suffix: &str| e[&format!("/cells/{unrecorded}/{suffix}")].as_u64();
        for band in [
            "bandit/p_t",
            "ess",
            "arm_return/bc",
            "arm_return/extrinsic_0",
        ] {
            for part in ["mean", "upper", "lower"] {
                assert!(
                    rows(&format!("{band}/{part}")).is_some_and(|n| n > 0),
                    "{band}: {e}"
                );
            }
        }
        assert_eq!(rows("note"), Some(1), "{e}");
        // One score per episode, as the recording logged them.
        let episodes = r_episodes(&reuse, unrecorded);
        assert_eq!(rows("scores/return"), Some(episodes), "{e}");
        assert_eq!(rows("bandit/p_t/episode_0"), None, "no traces: {e}");
        // The other cell keeps its recording's traces.
        let (recorded, _) = &want[1];
        let path = format!("/cells/{recorded}/bandit/p_t/episode_0");
        assert!(e[&path].as_u64().is_some_and(|n| n > 0), "{path}: {e}");
    }
    // Each group's wall times: every group evaluated, and the run trained (cells that differ
    // from a trained one only in planning settings train nothing).
    let (mut trained, mut groups) = (0.0, 0);
    for row in csv.lines().skip(1) {
        // The last column (other_score_mean) is empty on hopper data.
        let secs: Vec<f64> = row
            .rsplit(',')
            .skip(1)
            .take(2)
            .map(|x| x.parse().expect("seconds"))
            .collect();
        assert!(secs[0] > 0.0, "evaluated: {row}");
        trained += secs[1];
        groups += 1;
    }
    assert!(groups == 4 && trained > 0.0, "{csv}");
    assert!(full.join("report.csv").exists() && full.join("report.md").exists());
    let script = lmbope_ok(&[
        "experiment",
        "slurm",
        s(&file),
        "--shards",
        "4",
        "--out",
        s(&full),
    ]);
    assert!(script.contains("--array=0-3") && script.contains("--shard ${SLURM_ARRAY_TASK_ID}/4"));
    // Recordings: every documented entity of a planning cell holds data; the report has its
    // figure and table.
    let cell = first
        .iter()
        .find(|(id, _)| id.contains("l-mbop-e"))
        .expect("cell")
        .0
        .clone();
    let rrd = full.join("cells").join(&cell).join("recording.rrd");
    assert!(rrd.exists(), "recording renamed from .partial");
    if let Some(e) = entities(&rrd) {
        assert_eq!(e["blueprint"], true, "the layout travels in the file");
        let e = &e["entities"];
        for suffix in [
            "bandit/p_t/episode_0",
            "bandit/p_bc_ge/extrinsic_0/episode_0",
            "arm_return/bc/episode_0",
            "arm_return/extrinsic_0/episode_0",
            "ess/episode_0",
            "reward/episode_0",
            "return/episode_0",
            "scores/return",
            "scores/normalized_score",
            "pca/latent",
            "pca/observation",
        ] {
            let path = format!("/cells/{cell}/{suffix}");
            assert!(
                e[&path].as_u64().is_some_and(|n| n > 0),
                "{path} missing or empty in {e}"
            );
        }
    }
    if let Some(e) = entities(&full.join("report.rrd")) {
        assert_eq!(e["blueprint"], true);
        // It opens on the figure's own timeline, the swept value's.
        assert!(
            e["time_panel"]
                .as_str()
                .is_some_and(|t| t.starts_with("arms.sigma_m")),
            "{e}"
        );
        let e = &e["entities"];
        assert!(e["/tables/results"].as_u64().is_some_and(|n| n > 0), "{e}");
        assert!(
            e["/figures/tiny/hmr_l-mbop-e/mean"]
                .as_u64()
                .is_some_and(|n| n > 0),
            "{e}"
        );
        // The cells' recordings are copied in: one file holds the whole experiment.
        let path = format!("/cells/{cell}/bandit/p_t/episode_0");
        assert!(e[&path].as_u64().is_some_and(|n| n > 0), "{path} in {e}");
    }
}

/// `extrinsic_pick = "closest-to-bc"`: a planner cell selected alone runs its dataset's BC
/// cells first (every seed's, as the pick needs), measures a candidate the file gives no score,
/// guides itself with the policy whose score is closest to their mean, and the report says
/// which and why.
#[test]
fn an_extrinsic_pick_runs_the_bc_cells_first_and_uses_the_closest_policy() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let data = repo().join("experiments/demo_data");
    let file = d.join("pick.toml");
    // One actor under two names and scores: the choice is the file's, not the actor's.
    let text = format!(
        r#"
name = "pick"
seeds = [0, 1]
algos = ["bc", "mbop-e"]
[[datasets]]
name = "hmr"
paths = ["{data}/hopper-medium-replay-15k.hdf5"]
size = 3000
extrinsic = ["far", "near"]
extrinsic_pick = "closest-to-bc"
[[extrinsic]]
name = "far"
path = "{data}/sac-medium.safetensors"
score = 500.0
[[extrinsic]]
name = "near"
path = "{data}/sac-medium.safetensors"
{TINY_TRAINING}"#,
        data = data.display()
    );
    std::fs::write(&file, text).expect("write");
    let out = d.join("out");
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&out),
        "--only",
        "hmr__mbop-e__seed0",
    ]);
    let done: Vec<String> = results(&out).into_iter().map(|(id, _)| id).collect();
    assert_eq!(
        done,
        ["hmr__bc__seed0", "hmr__bc__seed1", "hmr__mbop-e__seed0"],
        "the pick's BC cells ran first, the other planner cell did not"
    );
    let read = |id: &str| -> serde_json::Value {
        let p = out.join("cells").join(id).join("result.json");
        serde_json::from_str(&std::fs::read_to_string(p).expect("result")).expect("json")
    };
    let bc_mean = (read("hmr__bc__seed0")["summary"]["mean_normalized_score"]
        .as_f64()
        .expect("score")
        + read("hmr__bc__seed1")["summary"]["mean_normalized_score"]
            .as_f64()
            .expect("score"))
        / 2.0;
    // "near" has no score in the file: measured alone in the task, as the cells are evaluated.
    let kept = std::fs::read_to_string(out.join("extrinsic/near.json")).expect("measured");
    let kept: serde_json::Value = serde_json::from_str(&kept).expect("json");
    assert_eq!(
        kept["episode_scores"].as_array().map(Vec::len),
        Some(2),
        "{kept}"
    );
    assert_eq!(kept["task"], "hopper");
    // On the BC cells' reference returns, so that the pick compares like with like.
    assert_eq!(
        kept["reference"]["source"],
        read("hmr__bc__seed0")["summary"]["score_reference"]
    );
    let near = kept["score"].as_f64().expect("score");
    let expected = if (bc_mean - 500.0).abs() < (bc_mean - near).abs() {
        "far"
    } else {
        "near"
    };
    let used = read("hmr__mbop-e__seed0")["inputs"]["extrinsic"].clone();
    assert_eq!(used.as_array().map(Vec::len), Some(1), "one policy: {used}");
    assert_eq!(used[0]["name"], expected, "BC mean {bc_mean}");
    lmbope_ok(&["experiment", "report", s(&out), "--file", s(&file)]);
    let md = std::fs::read_to_string(out.join("report.md")).expect("report");
    assert!(
        md.contains(&format!("hmr: extrinsic '{expected}'")) && md.contains("hmr__bc__seed1"),
        "{md}"
    );
    // Two shards, one after the other: shard 0 runs shard 1's BC cell for its planner cell,
    // shard 1 finds the pick decided; the cells are those of the run above.
    let sharded = d.join("sharded");
    run_shards(&file, &sharded, 2);
    let both = results(&sharded);
    assert_eq!(both.len(), 4, "{both:?}");
    let first = results(&out);
    for cell in &first {
        assert!(both.contains(cell), "{cell:?} differs between the runs");
    }
    // Without its BC cells' results the report leaves the planner cell out, and says why.
    std::fs::remove_file(out.join("cells/hmr__bc__seed1/result.json")).expect("remove");
    lmbope_ok(&["experiment", "report", s(&out), "--file", s(&file)]);
    let md = std::fs::read_to_string(out.join("report.md")).expect("report");
    assert!(
        md.contains(
            "not yet picked (waits for hmr__bc__seed1); its finished cells with an \
                     extrinsic arm are left out until then: hmr__mbop-e__seed0"
        ) && !md.contains("left out**"),
        "{md}"
    );
}

#[test]
fn a_killed_run_resumes_without_losing_or_repeating_cells() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let killed = d.join("killed");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args([
            "experiment",
            "run",
            s(&file),
            "--out",
            s(&killed),
            "--no-record",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    // Kill it as soon as the first cell has finished.
    loop {
        if !results(&killed).is_empty() || child.try_wait().expect("wait").is_some() {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let _ = child.wait();
    let before = results(&killed);
    assert!(!before.is_empty());
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&killed),
        "--no-record",
    ]);
    let after = results(&killed);
    assert_eq!(after.len(), 8, "every cell once: {after:?}");
    for b in &before {
        assert!(after.contains(b), "finished work kept: {b:?}");
    }
    let clean = d.join("clean");
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&clean),
        "--no-record",
    ]);
    assert_eq!(results(&clean), after, "resumed run = uninterrupted run");
}

/// One run writes a folder at a time: a second is refused at once, naming the first's pid and
/// command; the shards of a run go side by side (each cell run once); a folder that holds
/// another experiment's results is refused unless asked to be reused.
#[test]
fn one_run_writes_a_folder_shards_share_it_and_another_experiment_is_refused() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let busy = d.join("busy");
    // Long enough episodes that the first run is still going when the second starts.
    let mut first = std::process::Command::new(env!("CARGO_BIN_EXE_lmbope"))
        .args([
            "experiment",
            "run",
            s(&file),
            "--out",
            s(&busy),
            "--no-record",
            "--episodes",
            "20",
            "--max-steps",
            "300",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    let lock = busy.join(".lmbope-run.lock");
    while std::fs::read_to_string(&lock).map_or(true, |t| t.is_empty()) {
        assert!(
            first.try_wait().expect("wait").is_none(),
            "the first run ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    for extra in [&[][..], &["--shard", "0/2"][..]] {
        let mut args = vec![
            "experiment",
            "run",
            s(&file),
            "--out",
            s(&busy),
            "--no-record",
        ];
        args.extend_from_slice(extra);
        let err = crate::util::lmbope_err(&args);
        assert!(
            err.contains(&format!("is being written by pid {}", first.id()))
                && err.contains("experiment run"),
            "{err}"
        );
    }
    assert!(
        first.try_wait().expect("wait").is_none(),
        "the refusals came while the first run went on"
    );
    let _ = first.kill();
    let _ = first.wait();
    // Two shards at once share the folder.
    let sharded = d.join("sharded");
    let shards: Vec<_> = ["0/2", "1/2"]
        .iter()
        .map(|sh| {
            std::process::Command::new(env!("CARGO_BIN_EXE_lmbope"))
                .args([
                    "experiment",
                    "run",
                    s(&file),
                    "--out",
                    s(&sharded),
                    "--no-record",
                    "--shard",
                    sh,
                ])
                .output_async()
        })
        .collect();
    for sh in shards {
        let o = sh.wait_with_output().expect("shard");
        let log = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{log}");
        // Output to a file (a Slurm log) still says how far the run is.
        assert!(
            log.contains("/4 cells,") && log.contains("elapsed, ~"),
            "{log}"
        );
    }
    assert_eq!(results(&sharded).len(), 8, "every cell once");
    // Another experiment's folder.
    let other = d.join("other.toml");
    let text = std::fs::read_to_string(&file).expect("read");
    std::fs::write(&other, text.replace("name = \"tiny\"", "name = \"other\"")).expect("write");
    let err = crate::util::lmbope_err(&["experiment", "run", s(&other), "--out", s(&sharded)]);
    assert!(
        err.contains("holds the results of experiment 'tiny'") && err.contains("--reuse-folder"),
        "{err}"
    );
    // An extrinsic policy of another task's shape is refused before any cell runs (it was
    // refused at the first cell with an extrinsic arm, after the others).
    let mut walker = lmbope::policy::SacActor::load(
        &repo().join("experiments/demo_data/sac-medium.safetensors"),
    )
    .expect("actor");
    walker.hidden[0].inp = 17;
    walker.hidden[0].weight = vec![0.0; walker.hidden[0].out * 17];
    walker.save(&d.join("walker.safetensors")).expect("save");
    let wrong = d.join("wrong.toml");
    std::fs::write(
        &wrong,
        text.replace("name = \"tiny\"", "name = \"wrong\"").replace(
            &format!(
                "{}/sac-medium.safetensors",
                repo().join("experiments/demo_data").display()
            ),
            &d.join("walker.safetensors").display().to_string(),
        ),
    )
    .expect("write");
    let fresh = d.join("fresh");
    let err = crate::util::lmbope_err(&["experiment", "run", s(&wrong), "--out", s(&fresh)]);
    assert!(
        err.contains("'sac-medium'")
            && err.contains("maps 17 observations")
            && err.contains("no cell was run"),
        "{err}"
    );
    assert!(results(&fresh).is_empty());
}

/// Spawning with the output captured, for commands that run side by side.
trait OutputAsync {
    fn output_async(&mut self) -> std::process::Child;
}

impl OutputAsync for std::process::Command {
    fn output_async(&mut self) -> std::process::Child {
        self.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn")
    }
}

#[test]
fn the_demo_experiment_runs_at_a_tiny_size_and_its_recordings_hold_every_entity() {
    let t = tempfile::tempdir().expect("tmp");
    let out = t.path().join("demo");
    let demo = repo().join("experiments/demo.toml");
    lmbope_ok(&[
        "experiment",
        "run",
        s(&demo),
        "--out",
        s(&out),
        "--episodes",
        "1",
        "--max-steps",
        "8",
    ]);
    let table = lmbope_ok(&["experiment", "report", s(&out)]);
    assert!(
        table.contains("| hopper-medium-replay-15k |") && table.contains("l-mbop-e"),
        "{table}"
    );
    // Where each arm led: the two-arm planner's cell only, a row per arm.
    assert!(
        table.contains("Where each arm led")
            && table.contains("| hopper-medium-replay-15k__l-mbop-e__seed0 | bc |")
            && table.contains("| hopper-medium-replay-15k__l-mbop-e__seed0 | extrinsic_0 |")
            && !table.contains("__mbop__seed0 | bc |"),
        "{table}"
    );
    // Listed against the file, the cells match only with the run's own overrides.
    let cells = |extra: &[&str]| {
        let mut args = vec!["experiment", "cells", s(&demo), "--out", s(&out)];
        args.extend_from_slice(extra);
        lmbope_ok(&args)
    };
    assert!(cells(&[]).contains("0 finished, 3 stale"), "{}", cells(&[]));
    let matched = cells(&["--episodes", "1", "--max-steps", "8"]);
    assert!(matched.contains("3 finished, 0 stale"), "{matched}");
    let cell = "hopper-medium-replay-15k__l-mbop-e__seed0";
    if let Some(e) = entities(&out.join("cells").join(cell).join("recording.rrd")) {
        assert_eq!(e["blueprint"], true);
        for suffix in [
            "bandit/p_t/episode_0",
            "ess/episode_0",
            "return/episode_0",
            "scores/return",
            "pca/latent",
            "robot/world/floor",
        ] {
            let path = format!("/cells/{cell}/{suffix}");
            assert!(
                e["entities"][&path].as_u64().is_some_and(|n| n > 0),
                "{path}: {e}"
            );
        }
        // The robot: each body geom's shape once and its pose at each of the 8 steps; the
        // maps' marker of the current state at each step.
        for suffix in [
            "robot/episode_0/torso_geom",
            "robot/episode_0/thigh_geom",
            "robot/episode_0/leg_geom",
            "robot/episode_0/foot_geom",
        ] {
            let path = format!("/cells/{cell}/{suffix}");
            assert_eq!(e["entities"][&path].as_u64(), Some(1 + 8), "{path}: {e}");
        }
        for map in ["latent", "observation"] {
            let path = format!("/cells/{cell}/pca/{map}/now/episode_0");
            assert_eq!(e["entities"][&path].as_u64(), Some(8), "{path}: {e}");
        }
    }
    if let Some(e) = entities(&out.join("report.rrd")) {
        assert!(
            e["entities"]["/tables/results"]
                .as_u64()
                .is_some_and(|n| n > 0),
            "{e}"
        );
    }
}

/// Issue 11: cells keyed by what they depend on. A changed file over an old folder is refused
/// naming the cells and keys (the folder's copy of the file untouched), `--rerun-changed`
/// reruns exactly those (keeping the trained runs when only evaluation settings changed), the
/// report leaves stale cells out by name, every result and recording carries its provenance,
/// and `experiment diff` names the keys that differ between two folders.
#[test]
fn changed_cells_are_refused_rerun_on_request_and_diffed() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let out = d.join("out");
    lmbope_ok(&["experiment", "run", s(&file), "--out", s(&out)]);
    let first = results(&out);
    let cell = "hmr__mbop__arms.sigma_m-0.5__seed0";
    let result = |o: &Path| -> serde_json::Value {
        let p = o.join("cells").join(cell).join("result.json");
        serde_json::from_str(&std::fs::read_to_string(p).expect("result")).expect("json")
    };
    let r = result(&out);
    let prov = &r["provenance"];
    let commit = prov["git_commit"].as_str().expect("commit");
    assert!(commit.len() == 40 || commit == "unknown", "{prov}");
    assert!(
        prov["command_line"]
            .as_array()
            .is_some_and(|a| a.iter().any(|x| x == "experiment")),
        "{prov}"
    );
    assert!(
        prov["started"].as_str().is_some_and(|t| t.ends_with('Z')),
        "{prov}"
    );
    // The CPU, whose vector kernels change a trained stage's floating point.
    assert!(
        prov["cpu"].as_str().is_some_and(|c| c.contains("; ")),
        "{prov}"
    );
    assert_eq!(r["inputs"]["config"]["planner"]["horizon"], 3);
    assert_eq!(r["inputs"]["eval"]["episodes"], 2);
    assert!(r["inputs"]["dataset"]["fingerprint"].as_str().is_some());
    if let Some(e) = entities(&out.join("cells").join(cell).join("recording.rrd")) {
        let names = e["entities"].as_object().expect("entities");
        assert!(
            names.contains_key("/__properties/provenance")
                && names.contains_key("/__properties/inputs"),
            "{e}"
        );
        // Every stage's loss curve (streamed as it trained).
        for stage in ["dynamics", "bc", "value"] {
            for side in ["train", "validation"] {
                let k = format!("/cells/{cell}/training/{stage}/{side}");
                assert!(names.contains_key(&k), "{k}: {e}");
            }
        }
    }
    // A changed default: refused, naming cells and keys; nothing changes in the folder.
    let text = std::fs::read_to_string(&file).expect("file");
    std::fs::write(&file, text.replace("horizon = 3", "horizon = 4")).expect("write");
    let e = crate::util::lmbope_err(&["experiment", "run", s(&file), "--out", s(&out)]);
    assert!(
        e.contains("8 finished cell(s)")
            && e.contains(cell)
            && e.contains("config.planner.horizon: 3 -> 4")
            && e.contains("--rerun-changed"),
        "{e}"
    );
    let copy = std::fs::read_to_string(out.join("experiment.toml")).expect("copy");
    assert!(copy.contains("horizon = 3"), "the old copy stays");
    assert_eq!(results(&out), first);
    let listed = lmbope_ok(&[
        "experiment",
        "cells",
        s(&file),
        "--out",
        s(&out),
        "--state",
        "stale",
    ]);
    assert!(
        listed.contains("0 finished, 8 stale")
            && listed.contains(cell)
            && listed.contains("config.planner.horizon: 3 -> 4"),
        "{listed}"
    );
    // The report of the new file over the old folder: no cell mixed in silently.
    let rep = crate::util::lmbope(&["experiment", "report", s(&out), "--file", s(&file)]);
    let warn = String::from_utf8_lossy(&rep.stderr);
    assert!(
        rep.status.success() && warn.contains("8 finished cell(s) left out"),
        "{warn}"
    );
    let md = std::fs::read_to_string(out.join("report.md")).expect("report");
    assert!(
        md.contains("0 of 8 cells finished") && md.contains(cell),
        "{md}"
    );
    // --rerun-changed: every cell again, now at horizon 4.
    let old = d.join("old");
    copy_dir(&out, &old);
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&out),
        "--rerun-changed",
    ]);
    assert_eq!(result(&out)["inputs"]["config"]["planner"]["horizon"], 4);
    assert_eq!(results(&out).len(), 8);
    // Only the evaluation changes: the trained runs stay.
    let stage = out.join("cells").join(cell).join("run/bc.safetensors");
    let before = std::fs::metadata(&stage)
        .and_then(|m| m.modified())
        .expect("mtime");
    let text = std::fs::read_to_string(&file).expect("file");
    std::fs::write(&file, text.replace("episodes = 2", "episodes = 1")).expect("write");
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&out),
        "--rerun-changed",
    ]);
    let after = std::fs::metadata(&stage)
        .and_then(|m| m.modified())
        .expect("mtime");
    assert_eq!(before, after, "the run was not trained again");
    assert_eq!(
        result(&out)["summary"]["episodes"].as_array().map(Vec::len),
        Some(1)
    );
    // A changed latent default: only the latent planner's cells changed (MBOP trains no
    // latent model).
    let text = std::fs::read_to_string(&file).expect("file");
    let latent = "latent = { hidden = [16], max_epochs = 2 }";
    assert!(text.contains(latent));
    std::fs::write(
        &file,
        text.replace(latent, "latent = { hidden = [16], max_epochs = 3 }"),
    )
    .expect("write");
    let e = crate::util::lmbope_err(&["experiment", "run", s(&file), "--out", s(&out)]);
    assert!(
        e.contains("4 finished cell(s)")
            && e.contains("hmr__l-mbop-e__arms.sigma_m-0.5__seed0")
            && !e.contains(cell)
            && e.contains("config.latent.max_epochs: 2 -> 3"),
        "{e}"
    );
    std::fs::write(&file, text).expect("write");
    // Two folders compared.
    let diff = lmbope_ok(&["experiment", "diff", s(&old), s(&out)]);
    assert!(
        diff.contains("8 differ")
            && diff.contains("inputs.config.planner.horizon (8 cells)")
            && diff.contains("inputs.eval.episodes (8 cells)"),
        "{diff}"
    );
    let per_cell = lmbope_ok(&["experiment", "diff", s(&old), s(&out), "--cells"]);
    assert!(per_cell.contains(&format!("{cell}:")), "{per_cell}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("dir").flatten() {
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).expect("copy");
        }
    }
}

/// Issue 11, comparison: two versions of an experiment in one recording (scores side by side,
/// the per-step mean and spread of the planner's signals over episodes and seeds), the groups
/// without a counterpart named, and folders that cannot be aligned refused.
#[test]
fn versions_of_an_experiment_compare_in_one_recording() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let text = std::fs::read_to_string(&file).expect("file");
    let (a, b, c) = (d.join("v1"), d.join("v2"), d.join("other"));
    // Run with an evaluation override: the folder's copy of the file carries it, so its
    // report takes the cells as they ran (not as stale against the file's `[eval]`).
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&a),
        "--no-record",
        "--episodes",
        "1",
    ]);
    let rep = crate::util::lmbope(&["experiment", "report", s(&a)]);
    let warn = String::from_utf8_lossy(&rep.stderr);
    assert!(rep.status.success() && !warn.contains("left out"), "{warn}");
    let v2 = d.join("v2.toml");
    std::fs::write(
        &v2,
        text.replace("values = [0.5, 1.0]", "values = [1.0, 2.0]"),
    )
    .expect("write");
    lmbope_ok(&["experiment", "run", s(&v2), "--out", s(&b), "--no-record"]);
    let rrd = d.join("cmp.rrd");
    let md = lmbope_ok(&["experiment", "compare", s(&a), s(&b), "--out", s(&rrd)]);
    assert!(md.contains("| group | v1 | v2 |"), "{md}");
    assert!(md.contains("hmr / mbop = 1.0 | "), "{md}");
    assert!(
        md.contains("No counterpart") && md.contains("hmr / mbop = 2.0"),
        "{md}"
    );
    assert!(d.join("cmp.md").exists());
    if let Some(e) = entities(&rrd) {
        let names = e["entities"].as_object().expect("entities");
        for k in [
            "/summary/score/v1/mean",
            "/summary/score/v2/upper",
            "/summary/p_t/v1/hmr_l-mbop-e_1.0/mean",
            "/summary/ess/v2/hmr_mbop_2.0/lower",
            "/summary/arm_return/extrinsic_0/v1/hmr_l-mbop-e_0.5/mean",
            "/tables/comparison",
        ] {
            assert!(names.contains_key(k), "{k}: {e}");
        }
        assert_eq!(e["blueprint"], true);
        // It opens on the timeline of the scores side by side.
        assert_eq!(e["time_panel"], "group", "{e}");
    }
    // The same bands in one folder's report, beside the cells' per-episode lines.
    if let Some(e) = entities(&a.join("report.rrd")) {
        let names = e["entities"].as_object().expect("entities");
        assert!(names.contains_key("/summary/p_t/hmr_mbop_0.5/mean"), "{e}");
    }
    // Another experiment over other datasets cannot be aligned with these.
    let other = d.join("other.toml");
    std::fs::write(
        &other,
        text.replace("name = \"hmr\"", "name = \"elsewhere\""),
    )
    .expect("write");
    lmbope_ok(&[
        "experiment",
        "run",
        s(&other),
        "--out",
        s(&c),
        "--no-record",
    ]);
    let e = crate::util::lmbope_err(&["experiment", "compare", s(&a), s(&c), "--out", s(&rrd)]);
    assert!(e.contains("cannot align") && e.contains("other"), "{e}");
}

/// A run refused before any cell leaves no folder it made; a folder that was there stays.
#[test]
fn a_refused_run_leaves_no_empty_folder_behind() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let out = d.join("never");
    let err = crate::util::lmbope_err(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&out),
        "--episodes",
        "0",
    ]);
    assert!(err.contains("eval.episodes = 0"), "{err}");
    assert!(!out.exists(), "the refused run left {}", out.display());
    let kept = d.join("kept");
    std::fs::create_dir_all(&kept).expect("mkdir");
    crate::util::lmbope_err(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&kept),
        "--episodes",
        "0",
    ]);
    assert!(kept.is_dir(), "a folder that was there before stays");
}

/// Lanes: a cell another process holds is put off, a lane goes on with the other shards'
/// cells after its own, leaves the held one of another shard to its holder, and keeps each
/// finished cell (then the table) in `--keep-to` as it goes.
#[test]
fn lanes_share_out_a_folder_and_keep_cells_as_they_end() {
    let t = tempfile::tempdir().expect("tmp");
    let d = t.path();
    let file = tiny_experiment(d);
    let (out, kept) = (d.join("out"), d.join("kept"));
    // Shard 1's first cell is held by "another process" (a lock of this one).
    let cells: Vec<(usize, String)> = lmbope_ok(&["experiment", "cells", s(&file), "--json"])
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json line");
            (
                v["index"].as_u64().expect("index") as usize,
                v["id"].as_str().expect("id").to_string(),
            )
        })
        .collect();
    let held = cells
        .iter()
        .find(|(i, _)| i % 2 == 1)
        .map(|(_, id)| id.clone())
        .expect("a cell of shard 1");
    let lock = lmbope::output_lock::OutputLock::exclusive(
        &out.join("cells").join(&held),
        ".lmbope-cell.lock",
    )
    .expect("lock");
    let o = crate::util::lmbope(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&out),
        "--no-record",
        "--shard",
        "0/2",
        "--then-others",
        "--keep-to",
        s(&kept),
    ]);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    assert!(
        log.contains(&format!("{held}: being run by pid")) && log.contains("on with the others"),
        "{log}"
    );
    let done = results(&out);
    assert_eq!(done.len(), cells.len() - 1, "every cell but the held one");
    assert!(done.iter().all(|(id, _)| id != &held));
    assert_eq!(results(&kept), done, "each kept as it ended");
    let report = std::fs::read_to_string(kept.join("report.md")).expect("the kept table");
    assert!(report.contains("mbop"), "{report}");
    let compact = std::fs::read_to_string(kept.join("cells").join(&done[0].0).join("result.json"))
        .expect("kept result");
    assert_eq!(compact.lines().count(), 1, "kept compact");
    // Its holder gone, the other lane runs it.
    drop(lock);
    lmbope_ok(&[
        "experiment",
        "run",
        s(&file),
        "--out",
        s(&out),
        "--no-record",
        "--shard",
        "1/2",
        "--then-others",
        "--keep-to",
        s(&kept),
    ]);
    assert_eq!(results(&out).len(), cells.len());
    assert_eq!(results(&kept).len(), cells.len());
    let err = crate::util::lmbope_err(&["experiment", "run", s(&file), "--then-others"]);
    assert!(err.contains("--shard"), "{err}");
}
