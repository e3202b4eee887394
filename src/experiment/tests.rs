use super::*;

const FILE: &str = r#"
name = "t"
figure = "score-vs-parameter"
seeds = [0, 1]
algos = ["mbop", "l-mbop-e"]
[[datasets]]
name = "d"
paths = ["x.hdf5"]
[[extrinsic]]
name = "low"
path = "low.safetensors"
[[extrinsic]]
name = "high"
path = "high.safetensors"
[sweep]
key = "arms.sigma_m"
values = [0.5, 2.0]
[defaults]
planner = { horizon = 4 }
"#;

#[test]
fn the_grid_is_datasets_variants_values_seeds_with_configs_laid_in_order() {
    let e = ExperimentFile::parse(FILE, "t.toml").expect("parses");
    let cells = e.cells();
    assert_eq!(cells.len(), 2 * 2 * 2);
    assert_eq!(cells[0].id, "d__mbop__arms.sigma_m-0.5__seed0");
    let ids: std::collections::HashSet<_> = cells.iter().map(|c| &c.id).collect();
    assert_eq!(ids.len(), cells.len(), "ids are unique");
    let c = e.config_of(&cells[3]).expect("config");
    assert_eq!((c.arms.sigma_m, c.seed, c.planner.horizon), (2.0, 1, 4));
    assert_eq!(c.arms.k_q, 1, "mbop's preset under the defaults");
    assert_eq!(e.extrinsic_of(&cells[4]), ["low", "high"]);
    assert!(e.extrinsic_of(&cells[0]).is_empty());
}

#[test]
fn two_entries_of_one_name_are_refused() {
    let twice = FILE.replace(
        "[[extrinsic]]\nname = \"low\"",
        "[[datasets]]\nname = \"d\"\npaths = [\"y.hdf5\"]\n[[extrinsic]]\nname = \"low\"",
    );
    let e = ExperimentFile::parse(&twice, "t.toml")
        .expect_err("two datasets named d")
        .to_string();
    assert!(
        e.contains("t.toml") && e.contains("[[datasets]] #2: name 'd'"),
        "{e}"
    );
    let twice = FILE.replace("name = \"high\"", "name = \"low\"");
    let e = ExperimentFile::parse(&twice, "t.toml")
        .expect_err("two extrinsic named low")
        .to_string();
    assert!(e.contains("[[extrinsic]] #2: name 'low'"), "{e}");
}

#[test]
fn bad_files_name_the_problem() {
    let e = ExperimentFile::parse(&FILE.replace("algos", "algoz"), "t.toml")
        .expect_err("key")
        .to_string();
    assert!(e.contains("t.toml") && e.contains("algoz"), "{e}");
    let bad = FILE.replace(
        "values = [0.5, 2.0]",
        "values = [0.5, 2.0]\n[eval]\nepisodez = 3",
    );
    assert!(
        ExperimentFile::parse(&bad, "t.toml")
            .expect_err("eval key")
            .to_string()
            .contains("episodez")
    );
    let bad = FILE.replace("key = \"arms.sigma_m\"", "key = \"arms.sigma_mm\"");
    let e = ExperimentFile::parse(&bad, "t.toml").expect("parses");
    let err = e
        .config_of(&e.cells()[0])
        .expect_err("unknown swept key")
        .to_string();
    assert!(err.contains("sigma_mm"), "{err}");
    // Evaluation settings outside their ranges (a 0-episode cell used to count as done).
    for (line, key) in [
        ("episodes = 0", "eval.episodes = 0"),
        ("threads = 0", "eval.threads = 0"),
        ("max_steps = 0", "eval.max_steps = 0"),
    ] {
        let bad = FILE.replace(
            "values = [0.5, 2.0]",
            &format!("values = [0.5, 2.0]\n[eval]\n{line}"),
        );
        let e = ExperimentFile::parse(&bad, "t.toml")
            .expect_err(line)
            .to_string();
        assert!(e.contains("t.toml") && e.contains(key), "{e}");
    }
    // A cell whose config is out of range is refused when its config is made (before any
    // cell runs: `run_experiment` makes every cell's config first).
    let bad = FILE.replace("planner = { horizon = 4 }", "planner = { horizon = 0 }");
    let e = ExperimentFile::parse(&bad, "t.toml").expect("parses");
    let err = e
        .config_of(&e.cells()[0])
        .expect_err("horizon 0")
        .to_string();
    assert!(err.contains("planner.horizon = 0"), "{err}");
    assert!(Shard::parse("2/2").is_err() && Shard::parse("a").is_err());
    assert_eq!(Shard::parse("1/3"), Ok(Shard { index: 1, count: 3 }));
}

#[test]
fn datasets_of_several_tasks_each_get_their_own_extrinsic_policies() {
    let f = FILE.replace(
        "[[extrinsic]]\nname = \"low\"",
        "extrinsic = [\"high\"]\n[[datasets]]\nname = \"w\"\npaths = [\"w.hdf5\"]\nextrinsic = [\"low\"]\n[[extrinsic]]\nname = \"low\"",
    );
    let e = ExperimentFile::parse(&f, "t.toml").expect("parses");
    let of = |d: &str| {
        let c = e
            .cells()
            .into_iter()
            .find(|c| c.dataset == d && c.algo == Algo::LMbopE)
            .expect("cell");
        e.extrinsic_of(&c)
    };
    assert_eq!(
        (of("d"), of("w")),
        (vec!["high".to_string()], vec!["low".to_string()])
    );
    // A name no [[extrinsic]] defines, and a variant whose policies the dataset excludes.
    let bad = f.replace("extrinsic = [\"low\"]\n", "extrinsic = [\"lo\"]\n");
    let err = ExperimentFile::parse(&bad, "t.toml")
        .expect_err("unknown name")
        .to_string();
    assert!(err.contains("dataset 'w'") && err.contains("'lo'"), "{err}");
    let bad = f.replace(
        "algos = [\"mbop\", \"l-mbop-e\"]",
        "algos = [\"mbop\"]\n[[variants]]\nname = \"v\"\nalgo = \"l-mbop-e\"\nextrinsic = [\"high\"]",
    );
    let err = ExperimentFile::parse(&bad, "t.toml")
        .expect_err("no policy left for w")
        .to_string();
    assert!(
        err.contains("w__v__") && err.contains("needs an extrinsic"),
        "{err}"
    );
}

/// Two datasets, `l-mbop` at the preset's latent on `d` and at 24 on `w`: one column.
const PER_DATASET_FILE: &str = r#"
name = "t"
seeds = [0]
algos = ["mbop"]
[[datasets]]
name = "d"
paths = ["x.hdf5"]
[[datasets]]
name = "w"
paths = ["w.hdf5"]
[[variants]]
name = "l-mbop"
algo = "l-mbop"
datasets = ["d"]
[[variants]]
name = "l-mbop"
algo = "l-mbop"
datasets = ["w"]
config = { latent = { latent_dim = 24 } }
"#;

#[test]
fn variants_sharing_a_name_on_disjoint_datasets_set_a_config_per_dataset() {
    let e = ExperimentFile::parse(PER_DATASET_FILE, "t.toml").expect("parses");
    let ids: Vec<String> = e.cells().into_iter().map(|c| c.id).collect();
    assert_eq!(
        ids,
        [
            "d__mbop__seed0",
            "d__l-mbop__seed0",
            "w__mbop__seed0",
            "w__l-mbop__seed0"
        ]
    );
    assert_eq!(e.variant_names(), ["mbop", "l-mbop"]);
    let latent = |id: &str| {
        let c = e.cells().into_iter().find(|c| c.id == id).expect("cell");
        e.config_of(&c).expect("config").latent.latent_dim
    };
    // `d`'s cell is the plain preset's: its inputs (and a kept result) stay as they were.
    let plain_text =
        PER_DATASET_FILE.replace("algos = [\"mbop\"]", "algos = [\"mbop\", \"l-mbop\"]");
    let head = plain_text.split("[[variants]]").next().expect("head");
    let plain = ExperimentFile::parse(head, "plain.toml").expect("parses");
    let plain_d = plain
        .cells()
        .into_iter()
        .find(|c| c.id == "d__l-mbop__seed0")
        .expect("cell");
    assert_eq!(
        e.config_of(&e.cells()[1]).expect("config"),
        plain.config_of(&plain_d).expect("config")
    );
    assert_eq!(
        (latent("d__l-mbop__seed0"), latent("w__l-mbop__seed0")),
        (9, 24)
    );
    // Overlapping lists (or one list and none), and a name no [[datasets]] defines.
    let err = |text: String| {
        ExperimentFile::parse(&text, "t.toml")
            .expect_err("refused")
            .to_string()
    };
    let e = err(PER_DATASET_FILE.replace("datasets = [\"w\"]", "datasets = [\"w\", \"d\"]"));
    assert!(
        e.contains("'l-mbop'") && e.contains("'d'") && e.contains("disjoint"),
        "{e}"
    );
    let e = err(PER_DATASET_FILE.replace("datasets = [\"d\"]\n", ""));
    assert!(e.contains("'l-mbop'") && e.contains("'w'"), "{e}");
    let e = err(PER_DATASET_FILE.replace("datasets = [\"w\"]", "datasets = [\"walker\"]"));
    assert!(e.contains("'walker'") && e.contains("[[datasets]]"), "{e}");
}

#[test]
fn extrinsic_sweeps_give_each_cell_one_policy() {
    let f = FILE.replace(
        "key = \"arms.sigma_m\"\nvalues = [0.5, 2.0]",
        "key = \"extrinsic\"\nvalues = [\"low\", \"high\"]",
    );
    let e = ExperimentFile::parse(&f, "t.toml").expect("parses");
    let c = e
        .cells()
        .into_iter()
        .find(|c| c.algo == Algo::LMbopE && c.sweep_value.as_deref() == Some("high"))
        .expect("cell");
    assert_eq!(e.extrinsic_of(&c), ["high"]);
    let bad = f.replace("[\"low\", \"high\"]", "[\"low\", \"nope\"]");
    assert!(
        ExperimentFile::parse(&bad, "t.toml")
            .expect_err("unknown")
            .to_string()
            .contains("nope")
    );
}

#[test]
fn a_variant_the_sweep_does_not_touch_runs_once_per_seed() {
    // An extrinsic sweep: MBOP has no extrinsic arm, so it is one cell per seed.
    let f = FILE.replace(
        "key = \"arms.sigma_m\"\nvalues = [0.5, 2.0]",
        "key = \"extrinsic\"\nvalues = [\"low\", \"high\"]",
    );
    let e = ExperimentFile::parse(&f, "t.toml").expect("parses");
    let ids: Vec<String> = e.cells().into_iter().map(|c| c.id).collect();
    assert_eq!(
        ids,
        [
            "d__mbop__seed0",
            "d__mbop__seed1",
            "d__l-mbop-e__extrinsic-low__seed0",
            "d__l-mbop-e__extrinsic-low__seed1",
            "d__l-mbop-e__extrinsic-high__seed0",
            "d__l-mbop-e__extrinsic-high__seed1",
        ]
    );
    // A latent key does not reach MBOP's config as it reads it; it does reach L-MBOP-E's.
    let f = FILE.replace(
        "key = \"arms.sigma_m\"\nvalues = [0.5, 2.0]",
        "key = \"latent.latent_dim\"\nvalues = [9, 15]",
    );
    let e = ExperimentFile::parse(&f, "t.toml").expect("parses");
    let cells = e.cells();
    let mbop: Vec<&Cell> = cells.iter().filter(|c| c.algo == Algo::Mbop).collect();
    assert_eq!(mbop.len(), 2);
    assert!(mbop.iter().all(|c| c.sweep_value.is_none()));
    assert_eq!(cells.len(), 2 + 2 * 2);
    // A key every variant reads keeps the whole grid.
    let e = ExperimentFile::parse(FILE, "t.toml").expect("parses");
    assert!(e.cells().iter().all(|c| c.sweep_value.is_some()));
}

#[test]
fn every_shipped_experiment_file_parses_into_valid_cells() {
    // Read from the folder, so that a new file cannot be left out of the check. The `[sac]` /
    // `[generate]` files, the train config and the results manifest are read by other commands
    // (the manifest has a test of its own, through `lmbope results`).
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("experiments/")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| {
            n.ends_with(".toml")
                && !n.starts_with("generate_")
                && n != "planner_defaults.toml"
                && n != "results.toml"
        })
        .collect();
    names.sort();
    for expected in [
        "component_swap.toml",
        "demo.toml",
        "table1.toml",
        "table1_halfcheetah.toml",
        "table1_humanoid.toml",
        "table1_quadruped.toml",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} in {names:?}"
        );
    }
    for name in &names {
        let text = std::fs::read_to_string(dir.join(name)).expect("readable");
        let e = ExperimentFile::parse(&text, name).unwrap_or_else(|err| panic!("{name}: {err}"));
        let cells = e.cells();
        assert!(!cells.is_empty(), "{name}");
        for c in &cells {
            e.config_of(c).unwrap_or_else(|err| panic!("{name}: {err}"));
            if c.algo.extrinsic() {
                assert!(!e.extrinsic_of(c).is_empty(), "{name}: {}", c.id);
            }
        }
    }
}

#[test]
fn the_component_swap_covers_every_mix_of_model_bc_input_and_critic() {
    // The three parts MBOP and L-MBOP differ in, 2 x 2 x 2: each mix once at the default
    // latent size, so each part's effect is read off a pair of rows that differ in it alone.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let text = std::fs::read_to_string(dir.join("component_swap.toml")).expect("readable");
    let e = ExperimentFile::parse(&text, "component_swap.toml").expect("parses");
    let default_latent = crate::model::latent::LatentConfig::default().latent_dim;
    let mut mixes = std::collections::BTreeMap::new();
    for c in e.cells().iter().filter(|c| c.seed == 0) {
        let cfg = e.config_of(c).expect("config");
        assert!(!c.algo.extrinsic(), "{}: no bandit in the swap", c.id);
        if c.algo.latent() && cfg.latent.latent_dim != default_latent {
            continue;
        }
        let mix = (
            c.algo.latent(),
            c.algo.bc_reads_previous_action(&cfg),
            c.algo.truncated_value(&cfg),
        );
        let prev = mixes.insert((c.dataset.clone(), mix), c.variant.clone());
        assert!(prev.is_none(), "{mix:?} twice: {prev:?} and {}", c.variant);
    }
    assert_eq!(mixes.len(), 8 * e.datasets.len(), "{mixes:?}");
    assert_eq!(
        mixes[&("hopper-medium-replay".to_string(), (true, false, false))],
        "l-mbop"
    );
    assert_eq!(
        mixes[&("hopper-medium-replay".to_string(), (false, true, true))],
        "mbop"
    );
}

#[test]
fn swept_values_map_onto_an_integer_axis_named_after_the_key() {
    let sweep = "key = \"arms.sigma_m\"\nvalues = [0.5, 2.0]";
    for (replacement, axis, xs) in [
        (sweep, "arms.sigma_m x100", vec![50, 200]),
        (
            "key = \"latent.latent_dim\"\nvalues = [3, 9]",
            "latent.latent_dim",
            vec![3, 9],
        ),
        (
            "key = \"extrinsic\"\nvalues = [\"high\", \"low\"]",
            "extrinsic: 0 high, 1 low",
            vec![0, 1],
        ),
    ] {
        let text = FILE.replace(sweep, replacement);
        let e = ExperimentFile::parse(&text, "t.toml").expect("parses");
        assert_eq!(e.sweep_axis(), (axis.to_string(), xs), "{replacement}");
    }
}

const PICK_FILE: &str = r#"
name = "p"
seeds = [0, 1]
algos = ["bc", "mbop-e"]
[[datasets]]
name = "d"
paths = ["x.hdf5"]
extrinsic = ["low", "mid", "high"]
extrinsic_pick = "closest-to-bc"
[[datasets]]
name = "e"
paths = ["y.hdf5"]
extrinsic = ["low", "high"]
[[extrinsic]]
name = "low"
path = "low.safetensors"
score = 10.0
[[extrinsic]]
name = "mid"
path = "mid.safetensors"
score = 30.0
[[extrinsic]]
name = "high"
path = "high.safetensors"
score = 50.0
"#;

#[test]
fn extrinsic_pick_takes_the_policy_closest_to_the_bc_cells_mean() {
    let e = ExperimentFile::parse(PICK_FILE, "p.toml").expect("parses");
    assert!(e.has_picks());
    let bc: Vec<String> = e.pick_bc_cells("d").into_iter().map(|c| c.id).collect();
    assert_eq!(bc, ["d__bc__seed0", "d__bc__seed1"]);
    let score = |s0: f64, s1: Option<f64>| {
        move |c: &Cell| match (c.dataset.as_str(), c.seed) {
            ("d", 0) => Some(s0),
            ("d", 1) => s1,
            _ => None,
        }
    };
    // Mean 38 (36, 40): mid (30) is 8 away, high (50) 12.
    let none = |_: &str| None;
    let r = e.resolve_picks(&score(36.0, Some(40.0)), &none);
    assert!(r.pending.is_empty(), "{:?}", r.pending);
    assert_eq!(r.picked.len(), 1);
    let p = &r.picked[0];
    assert_eq!((p.dataset.as_str(), p.chosen.as_str()), ("d", "mid"));
    assert_eq!((p.bc_mean, p.chosen_score), (38.0, 30.0));
    assert!(p.describe().contains("'mid'") && p.describe().contains("d__bc__seed1"));
    let cell = |ds: &str| {
        r.file
            .cells()
            .into_iter()
            .find(|c| c.dataset == ds && c.algo == Algo::MbopE)
            .expect("cell")
    };
    assert_eq!(r.file.extrinsic_of(&cell("d")), ["mid"]);
    // A dataset without the rule keeps every listed policy.
    assert_eq!(r.file.extrinsic_of(&cell("e")), ["low", "high"]);
    // The mean, not one seed: 36 alone would also pick mid, 44 alone high; mean 40 ties mid
    // and high at 10, and the first listed wins.
    let r = e.resolve_picks(&score(36.0, Some(44.0)), &none);
    assert_eq!(r.picked[0].chosen, "mid");
    let r = e.resolve_picks(&score(46.0, Some(50.0)), &none);
    assert_eq!(r.picked[0].chosen, "high");
    // A BC cell without a score leaves the dataset waiting, naming it.
    let r = e.resolve_picks(&score(36.0, None), &none);
    assert!(r.picked.is_empty());
    assert_eq!(
        r.pending,
        [("d".to_string(), vec!["d__bc__seed1".to_string()])]
    );
    assert_eq!(
        r.file.extrinsic_of(&cell("d")).len(),
        3,
        "undecided: every candidate"
    );
    // A candidate without a `score` takes its measured one, and waits while it has none.
    let unscored = ExperimentFile::parse(&PICK_FILE.replace("score = 50.0\n", ""), "p.toml")
        .expect("a score is optional");
    let r = unscored.resolve_picks(&score(46.0, Some(50.0)), &none);
    assert_eq!(
        r.pending,
        [(
            "d".to_string(),
            vec!["the score of extrinsic 'high'".to_string()]
        )]
    );
    let measured = |n: &str| (n == "high").then_some(20.0);
    let r = unscored.resolve_picks(&score(46.0, Some(50.0)), &measured);
    assert_eq!(
        r.picked[0].chosen, "mid",
        "48 is closer to mid's 30 than to 20"
    );
    let measured = |n: &str| (n == "high").then_some(45.0);
    let r = unscored.resolve_picks(&score(46.0, Some(50.0)), &measured);
    assert_eq!(
        (r.picked[0].chosen.as_str(), r.picked[0].chosen_score),
        ("high", 45.0)
    );
}

#[test]
fn extrinsic_pick_needs_candidates_a_bc_variant_and_no_extrinsic_sweep() {
    let err = |text: String| {
        ExperimentFile::parse(&text, "p.toml")
            .expect_err("refused")
            .to_string()
    };
    let e = err(PICK_FILE.replace("algos = [\"bc\", \"mbop-e\"]", "algos = [\"mbop-e\"]"));
    assert!(e.contains("'d'") && e.contains("bc"), "{e}");
    let e = err(PICK_FILE.replace("extrinsic = [\"low\", \"mid\", \"high\"]\n", ""));
    assert!(e.contains("'d'") && e.contains("extrinsic"), "{e}");
    let e = err(format!(
        "{PICK_FILE}[sweep]\nkey = \"extrinsic\"\nvalues = [\"low\", \"high\"]\n"
    ));
    assert!(e.contains("extrinsic_pick") && e.contains("sweep"), "{e}");
    let e = err(PICK_FILE.replace("closest-to-bc", "closest"));
    assert!(e.contains("closest"), "{e}");
}

#[test]
fn the_stage_minutes_table_has_rows_only_for_timed_datasets() {
    let group = |dataset: &str, stages: &[(&str, f64)]| Group {
        dataset: dataset.into(),
        variant: "mbop".into(),
        sweep_value: None,
        seeds: vec![0],
        score_mean: 0.0,
        score_spread: 0.0,
        converged_p_t: None,
        ess_fraction: None,
        episodes: 1,
        train_secs: 0.0,
        eval_secs: 0.0,
        stage_secs: stages.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        other_score_mean: None,
    };
    let report = Report {
        groups: vec![
            group("old", &[]),
            group("new", &[("bc", 120.0)]),
            group("new", &[("latent", 300.0)]),
        ],
        finished: 3,
        cells: 3,
        picks: Vec::new(),
        waiting: Vec::new(),
        stage_timed: 2,
        markdown: String::new(),
        csv: String::new(),
        stale: Vec::new(),
    };
    let t = report.stage_minutes_table();
    assert!(t.contains("| new | 2.0 | 5.0 | 7.0 |"), "{t}");
    assert!(!t.contains("| old |") && !t.contains("-0.0"), "{t}");
}

/// A report with no finished cell sums its wall time to +0 ("0.00 h"), not to the empty f64
/// sum's -0 ("-0.00 h").
#[test]
fn an_empty_report_has_zero_wall_time_not_minus_zero() {
    let report = Report {
        groups: Vec::new(),
        finished: 0,
        cells: 3,
        picks: Vec::new(),
        waiting: Vec::new(),
        stage_timed: 0,
        markdown: String::new(),
        csv: String::new(),
        stale: Vec::new(),
    };
    assert_eq!(
        format!("{:.2} {:.2}", report.train_secs(), report.eval_secs()),
        "0.00 0.00"
    );
}

/// A run reads each dataset entry once: the second request is served without the file (the
/// pick's measurement and up to three batches of cells ask for the same entry).
#[test]
fn a_run_reads_each_dataset_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    crate::dataset::write_d4rl(
        &crate::dataset::tests::synthetic(&[3, 2]),
        &dir.path().join("x.hdf5"),
    )
    .expect("write");
    let exp = ExperimentFile::parse(FILE, "t.toml").expect("file");
    let reads = DatasetReads::default();
    let first = reads
        .get(&exp, &exp.datasets[0], dir.path())
        .expect("first read");
    std::fs::remove_file(dir.path().join("x.hdf5")).expect("remove");
    let again = reads
        .get(&exp, &exp.datasets[0], dir.path())
        .expect("served from the first read");
    assert!(Rc::ptr_eq(&first, &again));
    assert_eq!(again.num_transitions(), 5);
    // Another entry (here: another size) is another read, and names the missing file.
    let mut cut = exp.datasets[0].clone();
    cut.size = Some(3);
    let e = reads
        .get(&exp, &cut, dir.path())
        .expect_err("the file is gone")
        .to_string();
    assert!(
        e.to_string().starts_with("t: dataset 'd': ") && e.to_string().contains("x.hdf5"),
        "{e}"
    );
}

/// The -E presets unmix the extrinsic arm (`extrinsic_beta = 0`); a variant that spells the
/// paper's mix out (`extrinsic_beta` equal to `beta`) gets the cell inputs of a config without
/// the key, so the cells measured before the presets changed still match it, and the unmixed
/// default does not.
#[test]
fn a_variant_spelling_the_paper_mix_out_matches_cells_measured_before_the_key() {
    let inputs = |cfg: TrainConfig| {
        CellInputs::new(
            cfg,
            DatasetInputs {
                name: "d".into(),
                paths: vec!["x.hdf5".into()],
                transitions: 10,
                fingerprint: "f".into(),
            },
            Vec::new(),
            EvalInputs {
                episodes: 2,
                seed: 1000,
                max_steps: None,
                reward: None,
                reward_in_rollouts: true,
            },
        )
    };
    let over: toml::Table = toml::from_str("[planner]\nextrinsic_beta = 0.5").expect("toml");
    let paper = base_config(Algo::LMbopE, &[&over], "t").expect("config");
    assert_eq!(paper.planner.extrinsic_beta, Some(0.5));
    let unmixed = base_config(Algo::LMbopE, &[], "t").expect("config");
    assert_eq!(unmixed.planner.extrinsic_beta, Some(0.0));
    let mut before = unmixed.clone();
    before.planner.extrinsic_beta = None;
    let before = inputs(before);
    // As stored before the key existed: no `extrinsic_beta` in the JSON.
    let stored: CellInputs =
        serde_json::from_str(&serde_json::to_string(&before).expect("json")).expect("reads");
    assert!(
        !serde_json::to_string(&stored)
            .expect("json")
            .contains("extrinsic_beta")
    );
    assert_eq!(inputs(paper), stored);
    assert_ne!(inputs(unmixed), stored);

    // The report's check of a kept result against the file treats it alike.
    let file = r#"
name = "t"
figure = "table"
seeds = [0]
algos = ["l-mbop-e"]
datasets = [{ name = "d", paths = ["x.hdf5"], extrinsic = ["low"] }]
extrinsic = [{ name = "low", path = "low.safetensors" }]
[[variants]]
name = "l-mbop-e-paper-mix"
algo = "l-mbop-e"
config = { planner = { extrinsic_beta = 0.5 } }
"#;
    let exp = ExperimentFile::parse(file, "t.toml").expect("parses");
    let cells = exp.cells();
    let stale_at = |variant: &str, mix: Option<f64>, path: &str| {
        let cell = cells
            .iter()
            .find(|c| c.variant == variant)
            .expect("cell")
            .clone();
        let mut config = exp.config_of(&cell).expect("config");
        config.planner.extrinsic_beta = mix;
        let mut stored = inputs(config);
        stored.extrinsic = vec![ExtrinsicInputs {
            name: "low".into(),
            path: path.into(),
            fingerprint: "e".into(),
        }];
        stored.eval = eval_inputs(&exp, &cell);
        status::stale_keys(&exp, &finished(&cell, "l-mbop-e", stored), None)
    };
    let stale = |variant: &str, mix: Option<f64>| stale_at(variant, mix, "low.safetensors");
    // The actor's file moved: one change, the extrinsic list (its weights are not read here).
    let moved = stale_at("l-mbop-e", Some(0.0), "old/low.safetensors");
    assert_eq!(moved.len(), 1, "{moved:?}");
    assert!(moved[0].starts_with("extrinsic: "), "{moved:?}");
    // Measured before the key existed (no extrinsic_beta): the paper-mix variant's cell.
    assert_eq!(stale("l-mbop-e-paper-mix", None), Vec::<String>::new());
    assert_eq!(stale("l-mbop-e", Some(0.0)), Vec::<String>::new());
    assert_eq!(
        stale("l-mbop-e", None).len(),
        1,
        "{:?}",
        stale("l-mbop-e", None)
    );
}

/// With the data read (`DataCheck`), a finished cell made on other data than the file's now
/// is stale, as `experiment run` finds it; without the data only the settings are compared,
/// and an entry that cannot be read is named, not an error.
#[test]
fn a_cell_made_on_other_data_is_stale_when_the_data_is_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("x.hdf5");
    let data = crate::dataset::tests::synthetic(&[3, 2]);
    crate::dataset::write_d4rl(&data, &path).expect("write");
    let exp = ExperimentFile::parse(FILE, "t.toml").expect("file");
    let cell = exp
        .cells()
        .into_iter()
        .find(|c| c.variant == "mbop")
        .expect("an mbop cell");
    let t = data.transitions();
    let stored = CellInputs::new(
        exp.config_of(&cell).expect("config"),
        DatasetInputs {
            name: "d".into(),
            paths: vec!["x.hdf5".into()],
            transitions: t.len(),
            fingerprint: crate::algo::train::data_fingerprint(&t),
        },
        Vec::new(),
        eval_inputs(&exp, &cell),
    );
    let result = finished(&cell, "mbop", stored);
    let same = DataCheck::read(&exp, dir.path());
    assert!(same.unread.is_empty(), "{:?}", same.unread);
    assert_eq!(
        status::stale_keys(&exp, &result, Some(&same)),
        Vec::<String>::new()
    );

    // The data remade (another episode length): stale by fingerprint and count.
    crate::dataset::write_d4rl(&crate::dataset::tests::synthetic(&[3, 3]), &path).expect("write");
    let remade = DataCheck::read(&exp, dir.path());
    let changes = status::stale_keys(&exp, &result, Some(&remade));
    // In key order, as the runner names them.
    assert_eq!(changes.len(), 2, "{changes:?}");
    assert!(
        changes[0].starts_with("dataset.fingerprint: "),
        "{changes:?}"
    );
    assert_eq!(changes[1], "dataset.transitions: 5 -> 6", "{changes:?}");
    assert_eq!(
        status::stale_keys(&exp, &result, None),
        Vec::<String>::new()
    );

    // No data: the entry is named, and the cell judged by the settings alone.
    std::fs::remove_file(&path).expect("remove");
    let absent = DataCheck::read(&exp, dir.path());
    assert_eq!(absent.unread.len(), 1);
    assert_eq!(absent.unread[0].0, "d");
    assert!(absent.unread[0].1.contains("x.hdf5"), "{:?}", absent.unread);
    assert_eq!(
        status::stale_keys(&exp, &result, Some(&absent)),
        Vec::<String>::new()
    );
}

/// A model section an algorithm never trains (the latent model of MBOP, the ensemble of
/// L-MBOP-E) does not make its finished cells stale, in the runner's check or the report's;
/// the section the algorithm trains does.
#[test]
fn a_section_the_algorithm_never_reads_does_not_make_its_cells_stale() {
    let exp = ExperimentFile::parse(FILE, "t.toml").expect("file");
    let cell_of = |algo: &str| {
        exp.cells()
            .into_iter()
            .find(|c| c.variant == algo)
            .expect("a cell")
    };
    let latent = |c: &mut TrainConfig| c.latent.latent_dim = 24;
    let ensemble = |c: &mut TrainConfig| c.ensemble.heads = 7;
    for (algo, unread, read) in [
        (
            "mbop",
            &latent as &dyn Fn(&mut TrainConfig),
            &ensemble as &dyn Fn(&mut TrainConfig),
        ),
        ("l-mbop-e", &ensemble, &latent),
    ] {
        let cell = cell_of(algo);
        let now = inputs_of(&exp, &cell, &|_| {});
        let kept = inputs_of(&exp, &cell, unread);
        assert_ne!(kept.key, now.key, "the key hashes the config as stored");
        assert!(kept.matches(&now, cell.algo), "{algo}");
        assert!(kept.changes(&now, cell.algo).is_empty(), "{algo}");
        assert!(kept.same_training(&now, cell.algo), "{algo}");
        assert_eq!(
            status::stale_keys(&exp, &finished(&cell, algo, kept), None),
            Vec::<String>::new(),
            "{algo}"
        );
        let changed = inputs_of(&exp, &cell, read);
        assert!(!changed.matches(&now, cell.algo), "{algo}");
        assert!(!changed.same_training(&now, cell.algo), "{algo}");
        let keys = changed.changes(&now, cell.algo);
        assert_eq!(keys.len(), 1, "{algo}: {keys:?}");
        assert_eq!(
            status::stale_keys(&exp, &finished(&cell, algo, changed), None).len(),
            1,
            "{algo}"
        );
    }
}

/// A finished result of `cell` made from `inputs` (its scores zero): what the checks of stored
/// inputs against a file read.
fn finished(cell: &Cell, algo: &str, inputs: CellInputs) -> CellResult {
    serde_json::from_value(serde_json::json!({
        "cell": cell,
        "summary": {"run": "r", "algo": algo, "task": "hopper", "episodes": [],
            "mean_return": 0.0, "std_return": 0.0, "mean_normalized_score": 0.0,
            "std_normalized_score": 0.0, "score_reference": "s", "wall_secs": 0.0,
            "planning_ms_per_step": 0.0, "planning": null},
        "converged_p_t": null,
        "train_secs": 0.0,
        "inputs": inputs,
    }))
    .expect("a result")
}

/// The inputs `exp` makes of `cell` now (its dataset's file `x.hdf5`, as the files of these
/// tests name it), with `edit` applied to its config.
fn inputs_of(exp: &ExperimentFile, cell: &Cell, edit: &dyn Fn(&mut TrainConfig)) -> CellInputs {
    let mut config = exp.config_of(cell).expect("config");
    edit(&mut config);
    CellInputs::new(
        config,
        DatasetInputs {
            name: cell.dataset.clone(),
            paths: vec!["x.hdf5".into()],
            transitions: 10,
            fingerprint: "f".into(),
        },
        exp.extrinsic_of(cell)
            .into_iter()
            .map(|n| ExtrinsicInputs {
                path: format!("{n}.safetensors"),
                name: n,
                fingerprint: "e".into(),
            })
            .collect(),
        eval_inputs(exp, cell),
    )
}

/// `experiment keep`: finished cells go over compact and once, stale ones stay behind, and a
/// kept folder restores into an empty one.
#[test]
fn finished_cells_are_kept_compact_once_and_stale_ones_left_behind() {
    let exp = ExperimentFile::parse(FILE, "t.toml").expect("file");
    let cells: Vec<Cell> = exp
        .cells()
        .into_iter()
        .filter(|c| c.variant == "mbop")
        .collect();
    let from = tempfile::tempdir().expect("temp dir");
    let to = tempfile::tempdir().expect("temp dir");
    let current = finished(&cells[0], "mbop", inputs_of(&exp, &cells[0], &|_| {}));
    let stale = finished(
        &cells[1],
        "mbop",
        inputs_of(&exp, &cells[1], &|c| c.ensemble.heads = 7),
    );
    for r in [&current, &stale] {
        let text = serde_json::to_string_pretty(r).expect("json");
        crate::algo::checkpoint::write_atomic(&result_path(from.path(), &r.cell), text.as_bytes())
            .expect("write");
    }
    let k = keep::keep_cells(&exp, from.path(), to.path(), None).expect("kept");
    assert_eq!(k.copied, vec![cells[0].id.clone()]);
    assert_eq!(k.stale, vec![cells[1].id.clone()]);
    let text = std::fs::read_to_string(result_path(to.path(), &cells[0])).expect("kept");
    assert_eq!(text.lines().count(), 1, "compact");
    assert_eq!(
        read_result(&result_path(to.path(), &cells[0])).expect("reads"),
        current
    );
    assert!(!result_path(to.path(), &cells[1]).exists());
    let again = keep::keep_cells(&exp, from.path(), to.path(), None).expect("again");
    assert_eq!((again.copied.len(), again.unchanged), (0, 1));
    // Back the other way: what the runner would skip on a machine that lost runs/.
    let back = tempfile::tempdir().expect("temp dir");
    let restored = keep::keep_cells(&exp, to.path(), back.path(), None).expect("restored");
    assert_eq!(restored.copied, vec![cells[0].id.clone()]);
    // A source without cells/ is named.
    let empty = tempfile::tempdir().expect("temp dir");
    let e = keep::keep_cells(&exp, empty.path(), to.path(), None)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("no cells/"), "{e}");
}

/// A wrong key or value in `[defaults]`, a variant's config or the swept key is named by its
/// layer and key path, with no line of the merged config (which is not the user's file), and
/// `experiment cells` refuses such a file as the runner does.
#[test]
fn a_wrong_key_is_named_by_its_layer_and_path() {
    let defaults = FILE.replace("planner = { horizon = 4 }", "arms = { kapa = 2.0 }");
    let exp = ExperimentFile::parse(&defaults, "t.toml").expect("parses");
    let cell = exp.cells().remove(0);
    let e = exp.config_of(&cell).expect_err("refused").to_string();
    assert!(
        e.starts_with("t: [defaults] arms.kapa: unknown field `kapa`"),
        "{e}"
    );
    assert!(!e.contains("line"), "{e}");
    let dir = tempfile::tempdir().expect("temp dir");
    let Err(listed) = cell_states(&exp, dir.path(), None) else {
        panic!("cells refuses the file");
    };
    assert!(
        listed.to_string().contains("[defaults] arms.kapa"),
        "{listed}"
    );

    let sweep = FILE.replace("key = \"arms.sigma_m\"", "key = \"arms.sigma\"");
    let exp = ExperimentFile::parse(&sweep, "t.toml").expect("parses");
    let e = exp
        .config_of(&exp.cells()[0])
        .expect_err("refused")
        .to_string();
    assert!(
        e.starts_with("t: [sweep] key = \"arms.sigma\" arms.sigma: unknown field `sigma`"),
        "{e}"
    );
    let typed = FILE.replace(
        "planner = { horizon = 4 }",
        "planner = { horizon = \"four\" }",
    );
    let exp = ExperimentFile::parse(&typed, "t.toml").expect("parses");
    let e = exp
        .config_of(&exp.cells()[0])
        .expect_err("refused")
        .to_string();
    assert!(
        e.starts_with("t: [defaults] planner.horizon: invalid type"),
        "{e}"
    );
}

/// The results page on a hand-made kept folder: the means and sample spreads over seeds, and
/// the claims judged from them (beyond the spreads, by the means only, not measured).
#[test]
fn the_results_page_judges_claims_from_hand_made_cells() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    let file = r#"
name = "hand"
figure = "table"
seeds = [0, 1, 2]
algos = ["bc", "mbop", "l-mbop"]
[[datasets]]
name = "hopper-medium"
paths = ["x.hdf5"]
"#;
    std::fs::write(d.join("hand.toml"), file).expect("write");
    std::fs::write(
        d.join("paper.toml"),
        r#"
source = "a hand-made table"
[[rows]]
quality = "medium"
task = "hopper"
scores = { bc = 1.0, mbop = 2.0, l-mbop = 3.0, l-mbop-e = 4.0 }
[[claims]]
id = "b"
text = "L-MBOP beats MBOP"
better = "l-mbop"
than = ["mbop"]
[[claims]]
id = "m"
text = "MBOP beats BC"
better = "mbop"
than = ["bc"]
[[claims]]
id = "c"
text = "L-MBOP-E beats L-MBOP"
better = "l-mbop-e"
than = ["l-mbop"]
"#,
    )
    .expect("write");
    std::fs::write(
        d.join("results.toml"),
        "paper = \"paper.toml\"\n[[table1]]\ntask = \"hopper\"\nfile = \"hand.toml\"\n\
         kept = \"kept\"\ndata = \"hand-made cells\"\n",
    )
    .expect("write");
    let exp = ExperimentFile::read(&d.join("hand.toml")).expect("file");
    // Seeds' mean scores: BC 10, 12, 14 (sample std 2); MBOP 11, 12, 13 (1); L-MBOP 20 x 3.
    let scores = |variant: &str| match variant {
        "bc" => [10.0, 12.0, 14.0],
        "mbop" => [11.0, 12.0, 13.0],
        _ => [20.0, 20.0, 20.0],
    };
    for cell in exp.cells() {
        let mut r = finished(&cell, cell.algo.name(), inputs_of(&exp, &cell, &|_| {}));
        r.summary.mean_normalized_score = scores(&cell.variant)[cell.seed as usize];
        let text = serde_json::to_string(&r).expect("json");
        crate::algo::checkpoint::write_atomic(
            &result_path(&d.join("kept"), &cell),
            text.as_bytes(),
        )
        .expect("write");
    }
    let t = results_page::table1(&d.join("results.toml")).expect("table");
    let row = &t.rows[0];
    let bc = &row.measured["bc"];
    assert!(
        (bc.mean - 12.0).abs() < 1e-12 && (bc.spread - 2.0).abs() < 1e-12,
        "{bc:?}"
    );
    use results_page::Verdict::{Beyond, MeanOnly, No};
    // (b) 20 against 12 +- 1: beyond; MBOP against BC: 12 = 12, level; (c) no L-MBOP-E cell.
    assert_eq!(row.verdicts[0], (Some(Beyond), Some(MeanOnly)));
    assert_eq!(row.verdicts[1], (Some(No), Some(MeanOnly)));
    assert_eq!(row.verdicts[2], (None, Some(MeanOnly)));
    assert_eq!(t.sources[0].finished, 9);
    let page = results_page::results_page(&t, &d.join("results.toml"));
    assert!(
        page.contains("| medium | hopper | 12.0 ± 2.0 | 12.0 ± 1.0 | - | 20.0 ± 0.0 | - | - | - |"),
        "{page}"
    );
}

/// A cell whose model stage ran out of budget is named under the report's table.
#[test]
fn the_report_names_the_model_stages_that_ended_at_their_budget() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    let file = "name = \"b\"\nfigure = \"table\"\nseeds = [0]\nalgos = [\"mbop\", \"l-mbop\"]\n\
                [[datasets]]\nname = \"d\"\npaths = [\"x.hdf5\"]\n";
    std::fs::write(d.join("b.toml"), file).expect("write");
    let exp = ExperimentFile::read(&d.join("b.toml")).expect("file");
    use crate::model::early_stop::{StageStop, StopRule};
    for cell in exp.cells() {
        let mut r = finished(&cell, cell.algo.name(), inputs_of(&exp, &cell, &|_| {}));
        let rule = StopRule::Patience {
            patience: 2,
            max_epochs: 3,
        };
        // L-MBOP's latent model still falls at its last epoch; MBOP's ensemble stopped.
        let curve: &[(usize, f64)] = if cell.algo == Algo::LMbop {
            &[(0, 3.0), (1, 2.0), (2, 1.0)]
        } else {
            &[(0, 1.0), (1, 2.0), (2, 3.0)]
        };
        r.stages.insert("model".into(), StageStop::of(rule, curve));
        let text = serde_json::to_string(&r).expect("json");
        crate::algo::checkpoint::write_atomic(&result_path(d, &cell), text.as_bytes())
            .expect("write");
    }
    let (rep, _) = report::report(&exp, d, None).expect("report");
    assert!(
        rep.markdown
            .contains("**1 model stage(s) ended at their budget**")
            && rep.markdown.contains(
                "- `d__l-mbop__seed0`: model: 3 epochs, best 2, ended at its budget of 3"
            ),
        "{}",
        rep.markdown
    );
    assert!(
        !rep.markdown.contains("d__mbop__seed0`: model"),
        "{}",
        rep.markdown
    );
}

/// `experiment adopt`: a re-run cell whose episodes return the same takes the kept cell's
/// place (the kept one moved aside, the result pointing at its new folder); one whose returns
/// differ, or that has no recording yet, is left alone.
#[test]
fn re_run_cells_with_equal_returns_adopt_their_recordings() {
    use crate::eval::EpisodeResult;
    let exp = ExperimentFile::parse(FILE, "t.toml").expect("file");
    let cells: Vec<Cell> = exp.cells().into_iter().take(3).collect();
    let root = tempfile::tempdir().expect("temp dir");
    let (src, dst) = (root.path().join("rerec"), root.path().join("kept"));
    let with_returns = |cell: &Cell, run: &Path, rs: &[f64]| {
        let mut r = finished(cell, "mbop", inputs_of(&exp, cell, &|_| {}));
        r.summary.run = run
            .join("cells")
            .join(&cell.id)
            .join("run")
            .display()
            .to_string();
        r.summary.episodes = rs
            .iter()
            .enumerate()
            .map(|(i, &x)| EpisodeResult {
                seed: 1000 + i as u64,
                episode_return: x,
                normalized_score: 0.0,
                steps: 10,
                terminated: false,
                act_secs: 0.0,
            })
            .collect();
        let text = serde_json::to_string_pretty(&r).expect("json");
        crate::algo::checkpoint::write_atomic(&result_path(run, cell), text.as_bytes())
            .expect("write");
    };
    // Cell 0 re-runs equal, cell 1 differs in the last digit, cell 2 has no re-run yet.
    for (i, c) in cells.iter().enumerate() {
        with_returns(c, &dst, &[1.0, 2.5]);
        if i < 2 {
            with_returns(c, &src, &[1.0, if i == 0 { 2.5 } else { 2.5000001 }]);
            std::fs::write(src.join("cells").join(&c.id).join("recording.rrd"), b"rrd")
                .expect("rrd");
        }
    }
    let dry = adopt::adopt_recordings(&src, &dst, true).expect("dry run");
    assert_eq!(dry.adopted, vec![cells[0].id.clone()]);
    assert!(
        !dst.join("cells")
            .join(&cells[0].id)
            .join("recording.rrd")
            .exists()
    );
    let done = adopt::adopt_recordings(&src, &dst, false).expect("adopts");
    assert_eq!(done.adopted, dry.adopted);
    assert_eq!(done.differ.len(), 1);
    assert_eq!(done.differ[0].0, cells[1].id);
    assert_eq!(done.waiting, 1);
    let cell0 = dst.join("cells").join(&cells[0].id);
    assert!(cell0.join("recording.rrd").exists());
    assert!(
        root.path()
            .join("kept.kept")
            .join(&cells[0].id)
            .join("result.json")
            .exists()
    );
    let r = read_result(&cell0.join("result.json")).expect("adopted result");
    assert_eq!(r.summary.run, cell0.join("run").display().to_string());
    assert!(
        !dst.join("cells")
            .join(&cells[1].id)
            .join("recording.rrd")
            .exists()
    );
    // Adopted cells have their recording now: a second pass moves nothing.
    let again = adopt::adopt_recordings(&src, &dst, false).expect("again");
    assert!(again.adopted.is_empty());
    let e = adopt::adopt_recordings(&root.path().join("none"), &dst, true)
        .expect_err("no source")
        .to_string();
    assert!(e.contains("none") && e.contains("cells/"), "{e}");
}

/// `run_order`: groups first to last, seed by seed inside a group, a (dataset, seed)'s
/// variants together, unordered datasets last; the cells themselves do not change.
#[test]
fn run_order_runs_groups_seed_by_seed_and_leaves_the_cells_as_they_are() {
    let text = r#"
name = "o"
seeds = [0, 1]
algos = ["bc", "mbop"]
run_order = [["c", "a"]]
[[datasets]]
name = "a"
paths = ["a.hdf5"]
[[datasets]]
name = "b"
paths = ["b.hdf5"]
[[datasets]]
name = "c"
paths = ["c.hdf5"]
"#;
    let e = ExperimentFile::parse(text, "o.toml").expect("parses");
    let ordered: Vec<String> = e
        .in_run_order(e.cells())
        .into_iter()
        .map(|c| c.id)
        .collect();
    assert_eq!(
        ordered,
        [
            "c__bc__seed0",
            "c__mbop__seed0",
            "a__bc__seed0",
            "a__mbop__seed0",
            "c__bc__seed1",
            "c__mbop__seed1",
            "a__bc__seed1",
            "a__mbop__seed1",
            "b__bc__seed0",
            "b__bc__seed1",
            "b__mbop__seed0",
            "b__mbop__seed1",
        ]
    );
    let mut same: Vec<Cell> = e.in_run_order(e.cells());
    same.sort_by_key(|c| c.index);
    assert_eq!(same, e.cells(), "only the order changes");
    for (order, says) in [
        (
            r#"[["a", "zz"]]"#,
            "run_order names 'zz', which no [[datasets]] defines",
        ),
        (r#"[["a"], ["a"]]"#, "run_order names 'a' twice"),
    ] {
        let bad = text.replace(r#"[["c", "a"]]"#, order);
        let err = ExperimentFile::parse(&bad, "o.toml")
            .expect_err(order)
            .to_string();
        assert!(err.contains("o.toml") && err.contains(says), "{err}");
    }
}

/// The planner part of the latent-model contest gives every planning variant the same number
/// of cells, at kappa 1, 3 and 10 crossed with two K_Q values, with part 1's model budgets.
#[test]
fn the_planner_contest_gives_every_planning_variant_the_same_cells() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/contest");
    let text = std::fs::read_to_string(dir.join("planners.toml")).expect("readable");
    let e = ExperimentFile::parse(&text, "planners.toml").expect("parses");
    assert!(e.contest.is_some(), "the rule is in the file");
    // Per algorithm: its cells, and its (10 kappa, K_Q) configurations.
    type Knobs = (usize, Vec<(u64, usize)>);
    let mut per_algo: std::collections::BTreeMap<&str, Knobs> = Default::default();
    for c in e.cells() {
        let cfg = e.config_of(&c).expect("config");
        assert_eq!(
            (cfg.latent.max_epochs, cfg.ensemble.fit.max_epochs),
            (100, 100),
            "{}",
            c.id
        );
        let entry = per_algo.entry(c.algo.name()).or_default();
        entry.0 += 1;
        let knobs = ((cfg.planner.kappa * 10.0) as u64, cfg.arms.k_q);
        if !entry.1.contains(&knobs) {
            entry.1.push(knobs);
        }
    }
    assert!(per_algo.len() >= 3, "{per_algo:?}");
    for (algo, (cells, knobs)) in &per_algo {
        assert_eq!(
            *cells, 36,
            "{algo}: 6 configurations x 3 datasets x 2 seeds"
        );
        assert_eq!(knobs.len(), 6, "{algo}: {knobs:?}");
        let kappas: std::collections::BTreeSet<u64> = knobs.iter().map(|k| k.0).collect();
        assert_eq!(kappas, [10, 30, 100].into(), "{algo}");
    }
}

/// A finished cell of `cell` scoring `score` with ESS / N `ess`.
fn scored(cell: &Cell, score: f64, ess: f64) -> CellResult {
    let planning = crate::eval::trained::PlanningStats {
        settings: crate::planner::PlannerConfig::default(),
        mean_effective_sample_size: ess * 100.0,
        mean_ess_fraction: ess,
        mean_p_t: 1.0,
    };
    serde_json::from_value(serde_json::json!({
        "cell": cell,
        "summary": {"run": "r", "algo": cell.algo.name(), "task": "hopper", "episodes": [],
            "mean_return": 0.0, "std_return": 0.0, "mean_normalized_score": score,
            "std_normalized_score": 0.0, "score_reference": "s", "wall_secs": 0.0,
            "planning_ms_per_step": 0.0, "planning": planning},
        "converged_p_t": null,
        "train_secs": 0.0,
    }))
    .expect("a result")
}

/// The contest's rule on a hand-made grid: the best configuration wins, unless one nearer the
/// preset is within the margin; no choice while a cell is missing; a low ESS is marked.
#[test]
fn the_report_chooses_each_algorithms_configuration_by_the_contest_rule() {
    let text = r#"
name = "c"
figure = "score-vs-parameter"
seeds = [0, 1]
datasets = [{ name = "d", paths = ["x.hdf5"] }, { name = "e", paths = ["y.hdf5"] }]
[sweep]
key = "planner.kappa"
values = [1.0, 3.0]
[[variants]]
name = "mbop-kq1"
algo = "mbop"
config = { arms = { k_q = 1 } }
[[variants]]
name = "mbop-kq3"
algo = "mbop"
config = { arms = { k_q = 3 } }
[contest]
margin = 1.0
"#;
    let e = ExperimentFile::parse(text, "c.toml").expect("parses");
    let rule = e.contest.clone().expect("a rule");
    // The preset (kappa 3, K_Q 1) scores 51.5, K_Q 3 at kappa 1 (two knobs off) 52: within
    // 1 point, the preset stays; at 53 the other wins. Seeds differ by 1 point.
    let results = |best: f64| -> Vec<CellResult> {
        e.cells()
            .iter()
            .map(|c| {
                let base = match (c.variant.as_str(), c.sweep_value.as_deref()) {
                    ("mbop-kq1", Some("3.0")) => 51.5,
                    ("mbop-kq3", Some("1.0")) => best,
                    _ => 40.0,
                };
                let ess = if c.variant == "mbop-kq3" { 0.01 } else { 0.2 };
                scored(c, base + c.seed as f64 - 0.5, ess)
            })
            .collect()
    };
    let chosen = |rs: &[CellResult]| {
        let c = planner_contest::planner_contest(&e, rs, &rule).expect("contest");
        assert_eq!(c.len(), 1);
        c[0].winner.map(|i| {
            let k = &c[0].configurations[i];
            (k.variant.clone(), k.kappa, k.finished, k.mean_score)
        })
    };
    assert_eq!(
        chosen(&results(52.0)),
        Some(("mbop-kq1".into(), 3.0, 4, 51.5)),
        "within the margin"
    );
    assert_eq!(
        chosen(&results(53.0)),
        Some(("mbop-kq3".into(), 1.0, 4, 53.0)),
        "clear of it"
    );
    let mut partial = results(53.0);
    partial.pop();
    assert_eq!(chosen(&partial), None, "a cell to run");
    let c = planner_contest::planner_contest(&e, &results(53.0), &rule).expect("contest");
    let md = planner_contest::contest_markdown(&c, &rule);
    assert!(
        md.contains(
            "| mbop | mbop-kq3 | 1 | 3 | 2 | 4/4 | 53.0 ± 0.6 | 0.010 (!) | 1.00 | **chosen** |"
        ),
        "{md}"
    );
    let md = planner_contest::contest_markdown(
        &planner_contest::planner_contest(&e, &partial, &rule).expect("contest"),
        &rule,
    );
    assert!(md.contains("mbop: no choice yet, 1 cells to run."), "{md}");
}

/// The figures' claims judged on a small hand-made set of kept results: each kind of check
/// reads the series it names, a figure holds only when every check does, and a figure whose
/// kept folder does not exist yet is "not measured".
#[test]
fn figure_claims_are_judged_from_hand_made_kept_results() {
    use figure_claims::{FigureVerdict, PaperFigures, figures_markdown, judge_figures};
    let root = tempfile::tempdir().expect("temp dir");
    let exp_text = r#"
name = "fig"
figure = "score-vs-parameter"
seeds = [0, 1]
algos = ["mbop"]
datasets = [{ name = "d", paths = ["x.hdf5"] }]
[sweep]
key = "planner.kappa"
values = [1.0, 3.0, 10.0]
"#;
    std::fs::write(root.path().join("fig.toml"), exp_text).expect("write");
    let exp = ExperimentFile::parse(exp_text, "fig.toml").expect("parses");
    let kept = root.path().join("kept");
    for c in exp.cells() {
        let base = match c.sweep_value.as_deref() {
            Some("1.0") => 40.0,
            Some("3.0") => 45.0,
            _ => 50.0,
        };
        let mut r = scored(&c, base + c.seed as f64 - 0.5, 0.2);
        r.inputs = Some(inputs_of(&exp, &c, &|_| {}));
        let text = serde_json::to_string_pretty(&r).expect("json");
        crate::algo::checkpoint::write_atomic(&result_path(&kept, &c), text.as_bytes())
            .expect("write");
    }
    let claims = r#"
source = "a hand-made paper"
[[figures]]
id = "1"
claim = "it rises, peaks and stays near its best"
experiment = "fig.toml"
kept = "kept"
checks = [
  { kind = "robust", dataset = "d", variant = "mbop", within = 0.2, share = 0.66 },
  { kind = "rises", dataset = "d", variant = "mbop" },
  { kind = "peaks", dataset = "d", variant = "mbop" },
  { kind = "beats", dataset = "d", better = { variant = "mbop", value = "10.0" }, than = { variant = "mbop", value = "1.0" } },
]
[[figures]]
id = "2"
claim = "not run yet"
experiment = "fig.toml"
kept = "nothing-kept"
checks = [{ kind = "rises", dataset = "d", variant = "mbop" }]
"#;
    let path = root.path().join("figures.toml");
    std::fs::write(&path, claims).expect("write");
    let judged =
        judge_figures(root.path(), &PaperFigures::read(&path).expect("reads")).expect("judged");
    let verdicts: Vec<Option<FigureVerdict>> = judged[0].checks.iter().map(|c| c.verdict).collect();
    use FigureVerdict::*;
    assert_eq!(
        verdicts,
        [Some(Holds), Some(Holds), Some(No), Some(Holds)],
        "{:?}",
        judged[0].checks
    );
    assert_eq!(judged[0].verdict, Some(Partly));
    assert_eq!((judged[0].finished, judged[0].cells), (6, 6));
    assert_eq!((judged[1].verdict, judged[1].finished), (None, 0));
    let md = figures_markdown(&judged);
    assert!(
        md.contains(
            "| 1 | it rises, peaks and stays near its best | MBOP on d: 3 of 3 values within 20% of \
             the best (50.0 at 10.0) (holds); MBOP on d: 40.0 → 45.0 → 50.0 (0 steps down beyond \
             the spreads) (holds); MBOP on d: best 50.0 at 10.0 (range 1.0 .. 10.0) (does not); \
             MBOP at 10.0 50.0 ± 0.7 against MBOP at 1.0 40.0 ± 0.7 on d (holds) | partly |"
        ),
        "{md}"
    );
    assert!(md.contains("| not measured (0 of 6 cells kept) |"), "{md}");
    // A check on a dataset the experiment lacks is refused by figure and name.
    std::fs::write(
        &path,
        claims.replace(
            "dataset = \"d\", variant = \"mbop\" }]",
            "dataset = \"e\", variant = \"mbop\" }]",
        ),
    )
    .expect("write");
    let err = judge_figures(root.path(), &PaperFigures::read(&path).expect("reads"))
        .expect_err("refused")
        .to_string();
    assert!(err.contains("figure 2") && err.contains("'e'"), "{err}");
}
