//! The contract over all six variants: train on a tiny hopper dataset for a few steps, save,
//! load, plan an episode; plus checkpoint checks and determinism.

use super::agent::LoadedRun;
use super::checkpoint::{Component, RunManifest, component_path};
use super::train::{TrainInput, train_run, validate};
use super::*;
use crate::dataset::Dataset;
use crate::eval::trained::{EvalConfig, NoObserver, evaluate_run};
use crate::nn::DenseMlp;
use crate::policy::{Dense, ExtrinsicPolicy, SacActor, UniformRandom};
use crate::task::Task;

/// Random-policy hopper episodes.
pub(crate) fn hopper_random(episodes: usize, max_steps: usize) -> Dataset {
    let mut task = crate::task::make("hopper").expect("hopper");
    let spec = task.spec().clone();
    let mut pol = UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), 0);
    let seeds: Vec<u64> = (0..episodes as u64).collect();
    crate::eval::record_episodes(&mut task, &mut pol, &seeds, max_steps).expect("episodes")
}

fn random_actor(obs: usize, act: usize) -> SacActor {
    let dense = |out, inp, seed| {
        let m = DenseMlp::random(&[inp, out], seed);
        let named = m.to_named("l");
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

fn tiny(algo: Algo) -> TrainConfig {
    let text = r#"
        [latent]
        hidden = [16]
        max_epochs = 2
        batch_size = 64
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
        max_steps = 20
        warm_start_steps = 5
        log_every = 10
        batch_size = 32
        [planner]
        rollouts = 8
        horizon = 3
    "#;
    TrainConfig::from_toml(algo, text, "tiny").expect("tiny config")
}

fn input(ds: &Dataset, algo: Algo) -> TrainInput<'_> {
    TrainInput {
        dataset: ds,
        dataset_path: "memory".into(),
        task: "hopper".into(),
        algo,
        config: tiny(algo),
        extrinsic: if algo.extrinsic() {
            vec![(
                "actor".into(),
                ExtrinsicPolicy::Sac(random_actor(ds.obs_dim(), ds.act_dim())),
            )]
        } else {
            vec![]
        },
        cache: None,
        memory_limit_mb: crate::planner::DEFAULT_MEMORY_LIMIT_MB,
    }
}

fn eval_cfg() -> EvalConfig {
    EvalConfig {
        episodes: 2,
        threads: 2,
        max_steps: Some(15),
        ..Default::default()
    }
}

#[test]
fn every_variant_trains_saves_loads_and_plans_deterministically() {
    let ds = hopper_random(6, 40);
    let root = tempfile::tempdir().expect("tmp");
    for algo in ALGOS {
        let dir = root.path().join(algo.name());
        let inp = input(&ds, algo);
        validate(&inp).expect("valid inputs");
        let mut stages = Vec::new();
        train_run(&inp, &dir, &mut |e| {
            if let train::TrainEvent::Done { stage, secs } = e {
                stages.push((stage.to_string(), secs.is_some()));
            }
        })
        .expect("trains");
        assert!(stages.iter().all(|(_, ran)| *ran), "{algo}: {stages:?}");
        let run = LoadedRun::load(&dir).expect("loads");
        assert_eq!(run.model.is_some(), algo != Algo::Bc, "{algo}");
        assert_eq!(
            run.arms.len(),
            if algo == Algo::Bc {
                0
            } else {
                1 + usize::from(algo.extrinsic())
            }
        );
        let a = evaluate_run(&run, &eval_cfg(), &NoObserver).expect("evaluates");
        let b = evaluate_run(&run, &eval_cfg(), &NoObserver).expect("evaluates");
        assert_eq!(a.episodes.len(), 2);
        assert!(
            a.episodes
                .iter()
                .all(|e| e.steps > 0 && e.episode_return.is_finite())
        );
        let ret = |s: &crate::eval::trained::EvalSummary| {
            s.episodes
                .iter()
                .map(|e| e.episode_return)
                .collect::<Vec<_>>()
        };
        assert_eq!(ret(&a), ret(&b), "{algo}: same seed, same episodes");
        // A rerun finds every stage finished.
        let mut again = Vec::new();
        train_run(&inp, &dir, &mut |e| {
            if let train::TrainEvent::Done { secs, .. } = e {
                again.push(secs.is_none());
            }
        })
        .expect("resumes");
        assert!(again.iter().all(|&kept| kept), "{algo}: nothing retrained");
    }
    // A checkpoint of another variant is refused, naming the file and the field.
    let (bc_src, dst) = (root.path().join("l-mbop"), root.path().join("mbop"));
    std::fs::copy(component_path(&bc_src, "bc"), component_path(&dst, "bc")).expect("copy");
    let e = LoadedRun::load(&dst).err().expect("refused").to_string();
    assert!(
        e.contains("bc.safetensors") && e.contains("algo") && e.contains("l-mbop"),
        "{e}"
    );
    // Another library version is refused.
    let p = RunManifest::path(&bc_src);
    let text = std::fs::read_to_string(&p).expect("read");
    std::fs::write(&p, text.replace(checkpoint::LIBRARY_VERSION, "0.0.0-old")).expect("write");
    let e = LoadedRun::load(&bc_src).err().expect("refused").to_string();
    assert!(e.contains("run.json") && e.contains("0.0.0-old"), "{e}");
    // A model section the algorithm never trains may differ: the run resumes as itself, nothing
    // retrained; the section it trains may not.
    let edit = |c: &mut TrainConfig, section: &str| match section {
        "latent" => c.latent.latent_dim += 1,
        _ => c.ensemble.heads += 1,
    };
    for (algo, unread, read) in [
        (Algo::Mopp, "latent", "ensemble"),
        (Algo::LMbopE, "ensemble", "latent"),
    ] {
        let dir = root.path().join(algo.name());
        let mut inp = input(&ds, algo);
        edit(&mut inp.config, unread);
        let mut retrained = Vec::new();
        train_run(&inp, &dir, &mut |e| {
            if let train::TrainEvent::Done {
                stage,
                secs: Some(_),
            } = e
            {
                retrained.push(stage.to_string());
            }
        })
        .expect("resumes");
        assert!(retrained.is_empty(), "{algo}: {retrained:?}");
        let mut inp = input(&ds, algo);
        edit(&mut inp.config, read);
        let e = train_run(&inp, &dir, &mut |_| {})
            .expect_err("refused")
            .to_string();
        assert!(
            e.contains("another run") && e.contains(&format!("config.{read}.")),
            "{algo}: {e}"
        );
    }
    // Another config in the same directory is refused before training.
    let ds2 = hopper_random(3, 20);
    let e = train_run(&input(&ds2, Algo::Bc), &root.path().join("bc"), &mut |_| {})
        .expect_err("refused")
        .to_string();
    assert!(e.contains("another run"), "{e}");
}

/// `bc.raw_inputs`: a standardised BC cannot see a constant shift of an observation column
/// (the column's mean moves with it); one fitted on raw observations does.
#[test]
fn a_raw_input_bc_sees_the_shift_that_standardisation_removes() {
    let ds = hopper_random(4, 30);
    let shift = 50.0f32;
    let mut shifted = Dataset::new(ds.obs_dim(), ds.act_dim(), ds.meta.clone());
    for i in 0..ds.num_episodes() {
        let mut data = ds.episode_data(i);
        for row in data.observations.chunks_mut(ds.obs_dim()) {
            row[0] += shift;
        }
        shifted.push_episode(data, "shifted").expect("episode");
    }
    let root = tempfile::tempdir().expect("tmp");
    let bc_of = |ds: &Dataset, raw: bool, name: &str| {
        let mut inp = input(ds, Algo::Bc);
        inp.config.bc.raw_inputs = raw;
        let dir = root.path().join(name);
        let m = train_run(&inp, &dir, &mut |_| {}).expect("trains");
        Component::read(&dir, "bc", &m)
            .expect("reads")
            .net(&component_path(&dir, "bc"), "bc")
            .expect("bc net")
    };
    let x = ds.episode(0).observations[..3 * ds.obs_dim()].to_vec();
    let mut x_shifted = x.clone();
    for row in x_shifted.chunks_mut(ds.obs_dim()) {
        row[0] += shift;
    }
    let gap = |raw: bool| {
        let a = bc_of(&ds, raw, &format!("plain-{raw}"))
            .forward(&crate::nn::Rows::of_cols("x", x.clone(), x.len() / 3).expect("rows"))
            .expect("forward")
            .into_vec();
        let b = bc_of(&shifted, raw, &format!("shifted-{raw}"))
            .forward(
                &crate::nn::Rows::of_cols("x", x_shifted.clone(), x_shifted.len() / 3)
                    .expect("rows"),
            )
            .expect("forward")
            .into_vec();
        a.iter()
            .zip(&b)
            .map(|(u, v)| (u - v).abs())
            .fold(0.0f32, f32::max)
    };
    let (standardised, raw) = (gap(false), gap(true));
    assert!(
        standardised < 1e-3,
        "standardised BC moved by {standardised}"
    );
    assert!(raw > 1e-2, "raw-input BC moved only by {raw}");
}

#[test]
fn a_fixed_std_bc_fits_its_mean_by_mse_and_outputs_the_set_log_sigma() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let mut inp = input(&ds, Algo::Mbop);
    inp.config.bc.fixed_std = Some(0.2);
    // Trains `inp` into `dir` and reads its BC net back from the stage file.
    let trained_bc = |inp: &TrainInput<'_>, dir: &std::path::Path| {
        let m = train_run(inp, dir, &mut |_| {}).expect("trains");
        Component::read(dir, "bc", &m)
            .expect("reads")
            .net(&component_path(dir, "bc"), "bc")
            .expect("bc net")
    };
    let net = trained_bc(&inp, root.path());
    let (obs, act) = (ds.obs_dim(), ds.act_dim());
    assert_eq!(net.output(), 2 * act, "(mu, log sigma) as every BC");
    let x: Vec<f32> = (0..3 * (obs + act))
        .map(|i| (i as f32 * 0.37).sin() * 3.0)
        .collect();
    let out = net
        .forward(&crate::nn::Rows::of_cols("x", x.clone(), x.len() / 3).expect("rows"))
        .expect("forward")
        .into_vec();
    for row in out.chunks(2 * act) {
        for &ls in &row[act..] {
            assert!((ls - 0.2f32.ln()).abs() < 1e-6, "log sigma {ls}");
        }
    }
    assert!(
        out.chunks(2 * act).any(|r| r[..act] != out[..act]),
        "the mean still reads its input"
    );
    // d3rlpy's BC: the mean squashed by tanh, stored with the net.
    let root = tempfile::tempdir().expect("tmp");
    inp.config.bc.squash_mean = true;
    let net = trained_bc(&inp, root.path());
    assert_eq!(net.tanh_outputs, act);
    let big: Vec<f32> = x.iter().map(|v| v * 1e3).collect();
    let out = net
        .forward(&crate::nn::Rows::of_cols("x", big.clone(), big.len() / 3).expect("rows"))
        .expect("forward")
        .into_vec();
    assert!(
        out.chunks(2 * act)
            .all(|r| r[..act].iter().all(|m| m.abs() <= 1.0)),
        "{out:?}"
    );
}

/// Keys added after runs were made stay out of the JSON at their defaults: the configs, and
/// the cache keys and experiment cell inputs hashed from them, of earlier runs do not change.
#[test]
fn keys_added_later_leave_default_configs_as_they_were() {
    let json = serde_json::to_string(&TrainConfig::preset(Algo::Mopp)).expect("json");
    for key in [
        "fixed_std",
        "squash_mean",
        "prune_threshold",
        "prune_min_kept",
        "bc_critic",
        "bc_heads",
        "raw_inputs",
        "extrinsic_beta",
        "split_seed",
        "stage_split_seeds",
    ] {
        assert!(!json.contains(key), "{key} in {json}");
    }
    let mut c = TrainConfig::preset(Algo::Mopp);
    c.bc.fixed_std = Some(0.2);
    c.planner.prune_threshold = Some(0.5);
    c.planner.prune_min_kept = 4;
    c.planner.extrinsic_beta = Some(0.0);
    c.bc_critic = Some(BcCritic::TruncatedReturn);
    c.bc_heads = Some(3);
    c.split_seed = Some(4);
    c.resolve();
    let json = serde_json::to_string(&c).expect("json");
    let back: TrainConfig = serde_json::from_str(&json).expect("reads back");
    assert_eq!(back, c);
    let plain: TrainConfig =
        serde_json::from_str(&serde_json::to_string(&TrainConfig::default()).expect("json"))
            .expect("reads back");
    assert_eq!(plain, TrainConfig::default());
}

#[test]
fn bc_critic_swaps_the_critic_stage_between_variants() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let cache = root.path().join("cache");
    let stages = |algo: Algo, critic: Option<BcCritic>, dir: &str| {
        let mut inp = input(&ds, algo);
        inp.config.bc_critic = critic;
        inp.cache = Some(cache.clone());
        let mut trained = Vec::new();
        let mut cached = Vec::new();
        train_run(&inp, &root.path().join(dir), &mut |e| match e {
            train::TrainEvent::Start { stage, .. } => trained.push(stage.to_string()),
            train::TrainEvent::Cached { stage } => cached.push(stage.to_string()),
            _ => {}
        })
        .expect("trains");
        let run = LoadedRun::load(&root.path().join(dir)).expect("loads");
        let critics: Vec<String> = run
            .critics()
            .expect("critics")
            .into_iter()
            .map(|c| c.name)
            .collect();
        (trained, cached, critics)
    };
    // The algorithms' own critics.
    let (trained, _, critics) = stages(Algo::Mbop, None, "mbop");
    assert_eq!(trained, ["dynamics", "bc", "value"]);
    assert_eq!(critics, ["value"]);
    let (trained, _, critics) = stages(Algo::LMbop, None, "l-mbop");
    assert_eq!(trained, ["latent", "bc", "q_b"]);
    assert_eq!(critics, ["q_b"]);
    // Swapped: MBOP with FQE shares its model and BC with the MBOP run and trains Q_b alone.
    let (trained, cached, critics) = stages(Algo::Mbop, Some(BcCritic::Fqe), "mbop-fqe");
    assert_eq!(
        (trained, cached),
        (
            vec!["q_b".to_string()],
            vec!["dynamics".to_string(), "bc".into()]
        )
    );
    assert_eq!(critics, ["q_b"]);
    // The latent planner with MBOP's truncated-return value on (z, a).
    let (trained, cached, critics) =
        stages(Algo::LMbop, Some(BcCritic::TruncatedReturn), "l-mbop-value");
    assert_eq!(
        (trained, cached),
        (
            vec!["value".to_string()],
            vec!["latent".to_string(), "bc".into()]
        )
    );
    assert_eq!(critics, ["value"]);
    let run = LoadedRun::load(&root.path().join("l-mbop-value")).expect("loads");
    assert_eq!(
        run.manifest.config.bc_critic,
        Some(BcCritic::TruncatedReturn)
    );
}

/// MBOP's BC ensemble: `bc_heads = K` trains K BC networks in the `bc` stage, head 0 the
/// one-head BC itself (so the one-head key and file are untouched), and the planner's BC arm
/// proposes from all of them; `bc` refuses the key.
#[test]
fn bc_heads_trains_k_policies_whose_first_is_the_one_head_bc() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let cache = root.path().join("cache");
    let run = |heads: Option<usize>, dir: &str| {
        let mut inp = input(&ds, Algo::Mbop);
        inp.config.bc_heads = heads;
        inp.cache = Some(cache.clone());
        let mut trained = Vec::new();
        train_run(&inp, &root.path().join(dir), &mut |e| {
            if let train::TrainEvent::Start { stage, .. } = e {
                trained.push(stage.to_string());
            }
        })
        .expect("trains");
        let d = root.path().join(dir);
        let m = RunManifest::read(&d).expect("manifest");
        let c = Component::read(&d, "bc", &m).expect("bc");
        (trained, c, d)
    };
    let (_, one, _) = run(None, "one");
    let (trained, three, dir) = run(Some(3), "three");
    assert_eq!(trained, ["bc"], "the model and value come from the cache");
    let net = |c: &Component, p: &str| c.net(std::path::Path::new("bc"), p).expect("head").layers;
    assert_eq!(
        net(&three, "bc"),
        net(&one, "bc"),
        "head 0 is the one-head BC"
    );
    assert_ne!(net(&three, "bc_1"), net(&three, "bc"));
    assert_ne!(net(&three, "bc_2"), net(&three, "bc_1"));
    assert!(
        one.net(std::path::Path::new("bc"), "bc_1").is_err(),
        "one head stores one net"
    );
    // It plans, with the heads read back.
    let loaded = LoadedRun::load(&dir).expect("loads");
    let s = evaluate_run(&loaded, &eval_cfg(), &NoObserver).expect("plans");
    assert_eq!(s.episodes.len(), 2);
    // The BC alone acts with one policy.
    let mut bc = input(&ds, Algo::Bc);
    bc.config.bc_heads = Some(2);
    let e = validate(&bc).expect_err("bc with heads").to_string();
    assert!(e.contains("bc_heads"), "{e}");
    let e = TrainConfig::from_toml(Algo::Mbop, "bc_heads = 0\n", "h.toml")
        .expect_err("0 heads")
        .to_string();
    assert!(e.contains("bc_heads") && e.contains("1 to 16"), "{e}");
}

#[test]
fn checkpoint_components_round_trip() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let inp = input(&ds, Algo::LMbop);
    let m = train_run(&inp, root.path(), &mut |_| {}).expect("trains");
    let c = Component::read(root.path(), "latent", &m).expect("reads");
    let file = component_path(root.path(), "latent");
    let lat = checkpoint::latent_from(&c, &file).expect("latent");
    let mut again = checkpoint::latent_component(&lat).tensors;
    let mut read = c.tensors.clone();
    again.sort_by(|a, b| a.name.cmp(&b.name));
    read.sort_by(|a, b| a.name.cmp(&b.name));
    assert_eq!(again.len(), read.len());
    for (x, y) in again.iter().zip(&read) {
        assert_eq!((&x.name, &x.shape), (&y.name, &y.shape));
        for (u, v) in x.data.iter().zip(&y.data) {
            assert!((u - v).abs() <= 1e-6 * u.abs().max(1.0), "{}", x.name);
        }
    }
}

#[test]
fn inputs_that_do_not_fit_are_refused_before_training() {
    let ds = hopper_random(2, 10);
    let mut inp = input(&ds, Algo::LMbopE);
    inp.extrinsic = vec![(
        "walker.safetensors".into(),
        ExtrinsicPolicy::Sac(random_actor(17, 6)),
    )];
    let mut bc = input(&ds, Algo::Bc);
    bc.config.bc_critic = Some(BcCritic::Fqe);
    assert!(
        validate(&bc)
            .expect_err("no critic")
            .to_string()
            .contains("bc_critic")
    );
    // A latent variant's BC reads z: raw observations would be silently ignored.
    let mut latent = input(&ds, Algo::LMbop);
    latent.config.bc.raw_inputs = true;
    let e = validate(&latent).expect_err("reads z").to_string();
    assert!(e.contains("bc.raw_inputs") && e.contains("l-mbop"), "{e}");
    let e = validate(&inp).expect_err("dims").to_string();
    assert!(e.contains("walker.safetensors") && e.contains("17"), "{e}");
    inp.extrinsic.clear();
    assert!(
        validate(&inp)
            .expect_err("needs one")
            .to_string()
            .contains("extrinsic")
    );
    let mut bc = input(&ds, Algo::Bc);
    bc.extrinsic = vec![("a".into(), ExtrinsicPolicy::Sac(random_actor(11, 3)))];
    assert!(validate(&bc).is_err());
}

#[test]
fn runs_share_stages_through_the_cache() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let cache = root.path().join("cache");
    let mut first = input(&ds, Algo::LMbopE);
    first.cache = Some(cache.clone());
    train_run(&first, &root.path().join("a"), &mut |_| {}).expect("trains");
    let mut second = input(&ds, Algo::LMbop);
    second.cache = Some(cache.clone());
    let mut cached = Vec::new();
    train_run(&second, &root.path().join("b"), &mut |e| {
        if let train::TrainEvent::Cached { stage } = e {
            cached.push(stage.to_string());
        }
    })
    .expect("trains");
    assert_eq!(cached, ["latent", "bc", "q_b"]);
    LoadedRun::load(&root.path().join("b")).expect("a run of its own algorithm");
    // Another seed shares nothing.
    let mut third = input(&ds, Algo::LMbop);
    third.config.seed = 5;
    third.config.resolve();
    third.cache = Some(cache.clone());
    let cached_stages = |inp: &TrainInput, name: &str| {
        let mut n = 0;
        train_run(inp, &root.path().join(name), &mut |e| {
            if let train::TrainEvent::Cached { .. } = e {
                n += 1;
            }
        })
        .expect("trains");
        n
    };
    assert_eq!(cached_stages(&third, "c"), 0);
    // The first run's seed with another held-out split shares nothing either: every stage
    // early-stops on other episodes (the latent model's key holds its config, the BC's the
    // seeds).
    let mut fourth = input(&ds, Algo::LMbop);
    fourth.config.split_seed = Some(5);
    fourth.config.resolve();
    assert_eq!(
        (
            fourth.config.held_out_seed(),
            fourth.config.latent.split_seed
        ),
        (5, Some(5))
    );
    fourth.cache = Some(cache.clone());
    assert_eq!(cached_stages(&fourth, "d"), 0);
    let mut bc = input(&ds, Algo::Bc);
    bc.cache = Some(cache);
    assert_eq!(cached_stages(&bc, "e"), 0);
    assert_eq!(
        cached_stages(&bc, "f"),
        1,
        "the same BC comes from the cache"
    );
    bc.config.split_seed = Some(5);
    assert_eq!(cached_stages(&bc, "g"), 0);
}

/// `stage_split_seeds` parts one stage's held-out episodes from the rest: the first run's
/// model is shared while its BC and critics retrain on another split, and a model split of
/// its own retrains everything (every later stage reads its states).
#[test]
fn a_stage_split_of_its_own_retrains_that_stage_only() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let cache = root.path().join("cache");
    let run = |cfg: &dyn Fn(&mut TrainConfig), name: &str| {
        let mut inp = input(&ds, Algo::LMbop);
        cfg(&mut inp.config);
        inp.config.resolve();
        inp.cache = Some(cache.clone());
        let mut cached = Vec::new();
        train_run(&inp, &root.path().join(name), &mut |e| {
            if let train::TrainEvent::Cached { stage } = e {
                cached.push(stage.to_string());
            }
        })
        .expect("trains");
        (inp.config, cached)
    };
    let (_, cached) = run(&|_| {}, "a");
    assert!(cached.is_empty());
    let (c, cached) = run(&|c| c.stage_split_seeds.bc = Some(5), "b");
    assert_eq!(cached, ["latent", "q_b"], "only the BC trains again");
    assert_eq!(
        (
            c.stage_held_out_seed(SplitStage::Bc),
            c.stage_held_out_seed(SplitStage::Critics),
            c.latent.split_seed
        ),
        (5, 0, None)
    );
    let (_, cached) = run(&|c| c.stage_split_seeds.critics = Some(5), "c");
    assert_eq!(cached, ["latent", "bc"], "only the critics train again");
    let (c, cached) = run(&|c| c.stage_split_seeds.model = Some(5), "d");
    assert!(cached.is_empty(), "{cached:?}");
    assert_eq!(c.latent.split_seed, Some(5));
    // A stage's own split wins over the run's.
    let (c, cached) = run(
        &|c| {
            c.split_seed = Some(5);
            c.stage_split_seeds.model = Some(0);
        },
        "e",
    );
    assert_eq!((c.latent.split_seed, c.held_out_seed()), (Some(0), 5));
    assert!(cached.is_empty(), "{cached:?}");
    let (_, cached) = run(&|c| c.stage_split_seeds.model = Some(5), "f");
    assert_eq!(cached, ["latent", "bc", "q_b"], "the same parts again");
    let saved = std::fs::read_to_string(root.path().join("f/run.json")).expect("run.json");
    assert!(saved.contains("stage_split_seeds"), "{saved}");
    assert!(
        !std::fs::read_to_string(root.path().join("a/run.json"))
            .expect("run.json")
            .contains("stage_split_seeds")
    );
}

/// Issue 12's probes of the training settings: each value outside its range is refused by
/// name with its range, from a config file (where `train` used to accept it, or panic later).
#[test]
fn every_setting_outside_its_range_is_refused_by_key() {
    let table: [(&str, &str, &str); 32] = [
        ("[planner]\nkappa = nan", "planner.kappa", "finite"),
        ("[planner]\nkappa = inf", "planner.kappa", "finite"),
        ("[planner]\nkappa = -1.0", "planner.kappa", ">= 0"),
        ("[planner]\nrollouts = 0", "planner.rollouts", ">= 1"),
        ("[planner]\nhorizon = 0", "planner.horizon", ">= 1"),
        ("[planner]\nbeta = 1.5", "planner.beta", "[0, 1]"),
        ("[planner]\nbeta = nan", "planner.beta", "[0, 1]"),
        (
            "[planner]\nextrinsic_beta = -0.1",
            "planner.extrinsic_beta",
            "[0, 1]",
        ),
        (
            "[planner]\nprune_keep_fraction = 0.0",
            "planner.prune_keep_fraction",
            "(0, 1]",
        ),
        (
            "[planner]\nprune_threshold = -0.1",
            "planner.prune_threshold",
            ">= 0",
        ),
        (
            "[planner]\nprune_min_kept = 0",
            "planner.prune_min_kept",
            ">= 1",
        ),
        ("[arms]\nk_q = 0", "arms.k_q", ">= 1"),
        ("[arms]\nsigma_m = -0.5", "arms.sigma_m", ">= 0"),
        ("[arms]\nvalue_samples = 0", "arms.value_samples", ">= 1"),
        ("[bc]\nlearning_rate = 0.0", "bc.learning_rate", "> 0"),
        ("[bc]\nmax_epochs = 0", "bc.max_epochs", ">= 1"),
        (
            "[bc]\nvalidation_fraction = 1.5",
            "bc.validation_fraction",
            "(0, 1)",
        ),
        ("[bc]\nbatch_size = 0", "bc.batch_size", ">= 1"),
        ("[bc]\nnll_beta = 2.0", "bc.nll_beta", "[0, 1]"),
        ("[bc]\nadam_epsilon = 0.0", "bc.adam_epsilon", "(0, 0.01]"),
        ("[fqe]\ngamma = 1.5", "fqe.gamma", "[0, 1)"),
        ("[fqe]\nmax_steps = 0", "fqe.max_steps", ">= 1"),
        ("[fqe]\ntau = 0.0", "fqe.tau", "(0, 1]"),
        ("[value]\ngamma = 1.5", "value.gamma", "[0, 1]"),
        ("[latent]\nlatent_dim = 0", "latent.latent_dim", ">= 1"),
        ("[bc]\nfixed_std = 0.001", "bc.fixed_std", "a number in ["),
        ("[bc]\nfixed_std = 20.0", "bc.fixed_std", "a number in ["),
        (
            "[bc]\nsquash_mean = true",
            "bc.squash_mean",
            "without fixed_std",
        ),
        (
            "[value.fit]\nsquash_mean = true",
            "value.fit.squash_mean",
            "only [bc]",
        ),
        // Only the BC reads it: in another fit it would be ignored, so it is refused.
        (
            "[ensemble.fit]\nfixed_std = 0.2",
            "ensemble.fit.fixed_std",
            "only [bc]",
        ),
        (
            "[value.fit]\nraw_inputs = true",
            "value.fit.raw_inputs",
            "only [bc]",
        ),
        (
            "[ensemble.fit]\nhidden = [64, 0]",
            "ensemble.fit.hidden",
            ">= 1",
        ),
    ];
    for (text, key, range) in table {
        let e = TrainConfig::from_toml(Algo::LMbopE, text, "probe.toml")
            .expect_err(&format!("{text} is refused"))
            .to_string();
        assert!(
            e.contains("probe.toml") && e.contains(&format!("{key} = ")) && e.contains(range),
            "{text}: {e}"
        );
    }
    // Every problem is named at once, not the first only.
    let e = TrainConfig::from_toml(Algo::Mbop, "[planner]\nrollouts = 0\nhorizon = 0", "x")
        .expect_err("two")
        .to_string();
    assert!(
        e.contains("2 settings") && e.contains("planner.horizon"),
        "{e}"
    );
    // A value of the wrong type names its line and key.
    let e = TrainConfig::from_toml(Algo::Mbop, "[planner]\nrollouts = \"8\"", "t.toml")
        .expect_err("type")
        .to_string();
    assert!(
        e.contains("t.toml") && e.contains("line 2") && e.contains("rollouts"),
        "{e}"
    );
}

/// A config set in code (not read from a file) is checked by `train_run` itself: nothing
/// invalid reaches `run.json`, where a NaN would be written as null and lock the run.
#[test]
fn train_run_refuses_invalid_settings_before_writing_anything() {
    let ds = hopper_random(2, 10);
    let root = tempfile::tempdir().expect("tmp");
    let mut inp = input(&ds, Algo::LMbop);
    inp.config.planner.kappa = f64::NAN;
    let e = train_run(&inp, &root.path().join("r"), &mut |_| {})
        .expect_err("refused")
        .to_string();
    assert!(e.contains("planner.kappa = NaN"), "{e}");
    assert!(!root.path().join("r").join("run.json").exists());
    // A planner whose buffers exceed the limit is refused with the estimate.
    let mut big = input(&ds, Algo::LMbop);
    big.config.planner.rollouts = 1_000_000;
    big.config.latent.hidden = vec![256, 256];
    let e = validate(&big).expect_err("too big").to_string();
    assert!(
        e.contains("planner.rollouts") && e.contains("MiB") && e.contains("4096"),
        "{e}"
    );
    big.memory_limit_mb = 1 << 20;
    validate(&big).expect("within a raised limit");
}

/// A damaged stage file is trained again on resume (and what read the old model with it),
/// and refused with its path at loading.
#[test]
fn damaged_stage_files_are_retrained_on_resume_and_refused_on_load() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let inp = input(&ds, Algo::LMbop);
    let dir = root.path().join("r");
    let m = train_run(&inp, &dir, &mut |_| {}).expect("trains");
    let bc = component_path(&dir, "bc");
    let len = std::fs::metadata(&bc).expect("bc").len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&bc)
        .and_then(|f| f.set_len(len / 2))
        .expect("truncate");
    let e = LoadedRun::load(&dir).err().expect("refused").to_string();
    assert!(e.contains("bc.safetensors"), "{e}");
    let events = |dir: &std::path::Path| {
        let mut ev = Vec::new();
        train_run(&inp, dir, &mut |e| match e {
            train::TrainEvent::Damaged { stage, .. } => ev.push(format!("damaged {stage}")),
            train::TrainEvent::Start { stage, .. } => ev.push(format!("train {stage}")),
            _ => {}
        })
        .expect("resumes");
        ev
    };
    assert_eq!(events(&dir), ["damaged bc", "train bc"]);
    LoadedRun::load(&dir).expect("usable again");
    // Non-finite weights with a matching checksum: refused as well.
    let mut c = Component::read(&dir, "q_b", &m).expect("q_b");
    c.tensors[0].data[0] = f32::NAN;
    c.write(&dir, "q_b", &m).expect("write");
    let e = LoadedRun::load(&dir).err().expect("refused").to_string();
    assert!(
        e.contains("q_b.safetensors") && e.contains("non-finite"),
        "{e}"
    );
    // Weights scaled x10 with the checksum taken out of the metadata: refused, not trusted.
    let qb = component_path(&dir, "q_b");
    let mut f = crate::nn::TensorFile::read(&qb).expect("q_b");
    f.metadata.remove("checksum");
    for t in &mut f.tensors {
        for v in &mut t.data {
            *v = if v.is_finite() { *v * 10.0 } else { 0.0 };
        }
    }
    f.write(&qb).expect("write");
    let e = LoadedRun::load(&dir).err().expect("refused").to_string();
    assert!(
        e.contains("q_b.safetensors") && e.contains("no checksum"),
        "{e}"
    );
    // One flipped value: the checksum finds it. A new latent model makes BC and Q_b stale.
    let latent = component_path(&dir, "latent");
    let mut bytes = std::fs::read(&latent).expect("latent");
    let last = bytes.len() - 4;
    bytes[last] ^= 0x01;
    std::fs::write(&latent, bytes).expect("write");
    let e = LoadedRun::load(&dir).err().expect("refused").to_string();
    assert!(
        e.contains("latent.safetensors") && e.contains("checksum"),
        "{e}"
    );
    assert_eq!(
        events(&dir),
        ["damaged latent", "train latent", "train bc", "train q_b"]
    );
}

/// Two runs in one directory: the refusal names the keys that differ.
#[test]
fn a_directory_of_another_run_names_the_keys_that_differ() {
    let ds = hopper_random(2, 10);
    let root = tempfile::tempdir().expect("tmp");
    train_run(&input(&ds, Algo::Bc), root.path(), &mut |_| {}).expect("trains");
    let mut other = input(&ds, Algo::Bc);
    other.config.planner.kappa = 2.0;
    let e = train_run(&other, root.path(), &mut |_| {})
        .expect_err("refused")
        .to_string();
    assert!(e.contains("config.planner.kappa: 3.0 -> 2.0"), "{e}");
}

/// The evaluation's settings are checked first and recorded in the summary; an evaluation
/// into a folder replaces its old episode logs.
#[test]
fn evaluation_settings_are_checked_recorded_and_logs_replaced() {
    use crate::eval::trained::evaluate_into;
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let dir = root.path().join("r");
    train_run(&input(&ds, Algo::LMbop), &dir, &mut |_| {}).expect("trains");
    let run = LoadedRun::load(&dir).expect("loads");
    let bad: [(EvalConfig, &str); 5] = [
        (
            EvalConfig {
                episodes: 0,
                ..eval_cfg()
            },
            "episodes = 0",
        ),
        (
            EvalConfig {
                threads: 0,
                ..eval_cfg()
            },
            "threads = 0",
        ),
        (
            EvalConfig {
                max_steps: Some(0),
                ..eval_cfg()
            },
            "max_steps = 0",
        ),
        (
            EvalConfig {
                planner: Some(crate::planner::PlannerConfig {
                    kappa: f64::INFINITY,
                    ..Default::default()
                }),
                ..eval_cfg()
            },
            "planner.kappa = inf",
        ),
        (
            EvalConfig {
                memory_limit_mb: 0,
                ..eval_cfg()
            },
            "memory_limit_mb = 0",
        ),
    ];
    let out = root.path().join("eval");
    for (cfg, key) in bad {
        let e = evaluate_into(&run, &cfg, &out, &NoObserver)
            .expect_err(key)
            .to_string();
        assert!(e.contains(key), "{key}: {e}");
    }
    assert!(!out.join("eval.json").exists(), "nothing written");
    let e = evaluate_run(
        &run,
        &EvalConfig {
            planner: Some(crate::planner::PlannerConfig {
                rollouts: crate::planner::MAX_ROLLOUTS,
                ..run.manifest.config.planner.clone()
            }),
            memory_limit_mb: 64,
            ..eval_cfg()
        },
        &NoObserver,
    )
    .expect_err("over the memory limit")
    .to_string();
    assert!(e.contains("MiB") && e.contains("planner.rollouts"), "{e}");
    let three = EvalConfig {
        episodes: 3,
        ..eval_cfg()
    };
    evaluate_into(&run, &three, &out, &NoObserver).expect("three");
    let logs = |d: &std::path::Path| std::fs::read_dir(d.join("episodes")).expect("logs").count();
    assert_eq!(logs(&out), 3);
    let one = EvalConfig {
        episodes: 1,
        max_steps: Some(7),
        ..eval_cfg()
    };
    let s = evaluate_into(&run, &one, &out, &NoObserver).expect("one");
    assert_eq!(logs(&out), 1, "the old logs went");
    assert!(!out.join("episodes.partial").exists());
    let text = std::fs::read_to_string(out.join("eval.json")).expect("summary");
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(v["settings"]["episodes"], 1);
    assert_eq!(v["settings"]["max_steps"], 7);
    assert_eq!(v["settings"]["planner"]["rollouts"], 8);
    assert_eq!(v["settings"]["arms"]["k_q"], 3, "l-mbop's preset, recorded");
    assert_eq!(s.settings.seed, 1000);
}

/// A training that diverges stops with an error naming the stage; no file of NaN weights is
/// left for later loads to trip over.
#[test]
fn a_diverged_stage_is_an_error_not_a_file() {
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let mut inp = input(&ds, Algo::Bc);
    // Adam's first step moves each weight by about the rate: 3e38 overflows f32 at once.
    inp.config.bc.learning_rate = 3e38;
    inp.config.bc.max_epochs = 3;
    let e = train_run(&inp, root.path(), &mut |_| {})
        .expect_err("diverges")
        .to_string();
    assert!(e.contains("stage bc") && e.contains("diverged"), "{e}");
    assert!(!component_path(root.path(), "bc").exists());
}

/// SPEC.md's normalisation: a DeepMind Control run trained on a dataset that carries its own
/// reference returns (R_max: its expert's return) is scored by them and reports the task's
/// (R_max 1000) beside; a gymnasium run keeps D4RL's constants and reports the dataset's beside.
#[test]
fn scores_use_the_dataset_reference_on_dmc_and_d4rl_constants_on_gymnasium() {
    let root = tempfile::tempdir().expect("tmp");
    let own = crate::task::ReferenceScores {
        min: 0.0,
        max: 400.0,
        source: "the dataset's expert".into(),
    };
    for task_name in ["quadruped-walk", "hopper"] {
        let mut task = crate::task::make(task_name).expect("task");
        let spec = task.spec().clone();
        let mut pol = UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), 0);
        let mut ds =
            crate::eval::record_episodes(&mut task, &mut pol, &[0, 1, 2], 20).expect("episodes");
        ds.meta.reference_scores = Some(own.clone());
        let mut inp = input(&ds, Algo::Bc);
        inp.task = task_name.into();
        let dir = root.path().join(task_name);
        train_run(&inp, &dir, &mut |_| {}).expect("trains");
        let run = LoadedRun::load(&dir).expect("loads");
        assert_eq!(run.manifest.dataset_reference.as_ref(), Some(&own));
        let s = evaluate_run(&run, &eval_cfg(), &NoObserver).expect("evaluates");
        let (primary, other) = if task_name == "hopper" {
            (&spec.reference_scores, &own)
        } else {
            (&own, &spec.reference_scores)
        };
        assert_eq!(s.score_reference, primary.source, "{task_name}");
        for e in &s.episodes {
            let want = primary.normalize(e.episode_return);
            assert!((e.normalized_score - want).abs() < 1e-9, "{task_name}");
        }
        let o = s
            .other_normalization
            .as_ref()
            .expect("the other normalisation");
        assert_eq!(o.source, other.source, "{task_name}");
        let want = other.normalize(s.mean_return);
        assert!((o.mean_normalized_score - want).abs() < 1e-9, "{task_name}");
    }
}

/// A run whose run.json was written before manifests recorded the dataset's reference returns
/// resumes as the same run; one that recorded other reference returns is another run.
#[test]
fn a_run_made_before_dataset_references_were_recorded_resumes() {
    let mut ds = hopper_random(3, 20);
    ds.meta.reference_scores = Some(crate::task::ReferenceScores {
        min: 0.0,
        max: 100.0,
        source: "the dataset's".into(),
    });
    let root = tempfile::tempdir().expect("tmp");
    let inp = input(&ds, Algo::Bc);
    train_run(&inp, root.path(), &mut |_| {}).expect("trains");
    let p = RunManifest::path(root.path());
    let mut old: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    let recorded = old["dataset_reference"].take();
    assert_eq!(recorded["source"], "the dataset's");
    old.as_object_mut()
        .expect("object")
        .remove("dataset_reference");
    std::fs::write(&p, old.to_string()).expect("write");
    train_run(&inp, root.path(), &mut |_| {}).expect("the same run");
    let run = LoadedRun::load(root.path()).expect("loads");
    assert_eq!(
        run.manifest.dataset_reference, ds.meta.reference_scores,
        "recorded on resume"
    );
    let mut other = ds.clone();
    other.meta.reference_scores.as_mut().expect("some").max = 200.0;
    let e = train_run(&input(&other, Algo::Bc), root.path(), &mut |_| {})
        .expect_err("another run")
        .to_string();
    assert!(
        e.contains("another run") && e.contains("dataset_reference"),
        "{e}"
    );
}

/// The -E planners' extrinsic arms act unmixed with the previous plan by default; the
/// planners without one keep the key absent (their configs, and the cache keys hashed from
/// them, as before), and a config can still ask for the paper's mix.
#[test]
fn the_extrinsic_arm_is_unmixed_in_the_e_presets_only() {
    for algo in [Algo::MbopE, Algo::LMbopE] {
        assert_eq!(
            TrainConfig::preset(algo).planner.extrinsic_beta,
            Some(0.0),
            "{algo}"
        );
        let paper = TrainConfig::from_toml(algo, "[planner]\nextrinsic_beta = 0.5\n", "x.toml")
            .expect("config");
        assert_eq!(paper.planner.extrinsic_beta, Some(0.5), "{algo}");
    }
    for algo in [Algo::Bc, Algo::Mbop, Algo::Mopp, Algo::LMbop] {
        assert_eq!(
            TrainConfig::preset(algo).planner.extrinsic_beta,
            None,
            "{algo}"
        );
    }
}

#[test]
fn a_stage_that_ends_at_its_budget_is_flagged_in_events_and_run_json() {
    let ds = hopper_random(6, 40);
    let root = tempfile::tempdir().expect("tmp");
    let dir = root.path().join("run");
    let mut inp = input(&ds, Algo::LMbopE);
    // The latent model stops by patience 0 long before 50 epochs unless it keeps improving;
    // every other stage has 2 epochs (20 FQE steps) against a patience of 4: their budget.
    inp.config.latent.max_epochs = 50;
    inp.config.latent.patience = 0;
    let mut seen = Vec::new();
    let m = train_run(&inp, &dir, &mut |e| {
        if let train::TrainEvent::Stopped { stage, stop } = e {
            seen.push((stage.to_string(), stop.at_budget()));
        }
    })
    .expect("trains");
    let names: Vec<&str> = seen.iter().map(|(s, _)| s.as_str()).collect();
    assert_eq!(names, ["latent", "bc", "q_b", "q_c_0"], "{seen:?}");
    for (stage, at_budget) in &seen[1..] {
        assert!(*at_budget, "{stage} ran its whole budget");
    }
    let stored = RunManifest::read(&dir).expect("run.json");
    assert_eq!(stored.stages, m.stages);
    let latent = &stored.stages["latent"];
    assert_eq!(latent.budget, 50);
    assert!(latent.heads[0].epochs <= 50);
    assert_eq!(
        !latent.at_budget(),
        latent.heads[0].epochs < 50,
        "{latent:?}"
    );
    assert!(stored.stages["bc"].describe().contains("budget of 2"));
    // A resumed run finds every stage finished and records the same stops; one whose
    // run.json lost them has them read back from its curves.
    let again = train_run(&inp, &dir, &mut |_| {}).expect("resumes");
    assert_eq!(again.stages, stored.stages);
    let bare = RunManifest {
        stages: Default::default(),
        ..stored.clone()
    };
    assert_eq!(
        train::stage_stops(&dir, &bare).expect("from curves"),
        stored.stages
    );
}

/// `sweep`: every (run, setting) is evaluated into RUN/sweep/<setting>/, setting by setting;
/// a second sweep keeps what is finished, and a changed episode count evaluates again.
#[test]
fn a_sweep_evaluates_each_setting_once_and_resumes() {
    use crate::eval::sweep::{SweepEval, SweepEvent, SweepSetting, run_sweep};
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let run = root.path().join("r");
    train_run(&input(&ds, Algo::LMbop), &run, &mut |_| {}).expect("trains");
    let settings = vec![
        SweepSetting::default_setting(),
        SweepSetting::parse("kappa=1,k_q=1").expect("setting"),
    ];
    let eval = SweepEval {
        episodes: 1,
        threads: 1,
        seed: 1000,
        max_steps: Some(5),
        memory_limit_mb: crate::planner::DEFAULT_MEMORY_LIMIT_MB,
    };
    let sweep = |eval: &SweepEval| {
        let mut log = Vec::new();
        let t = run_sweep(
            std::slice::from_ref(&run),
            &settings,
            eval,
            &NoObserver,
            &mut |e| {
                if let SweepEvent::Row { setting, kept, .. } = e {
                    log.push((setting.to_string(), kept));
                }
            },
        )
        .expect("sweeps");
        (t, log)
    };
    let (table, log) = sweep(&eval);
    assert_eq!(
        log,
        [
            ("default".to_string(), false),
            ("kappa_1_kq_1".to_string(), false)
        ]
    );
    let stored: crate::eval::trained::EvalSummary = serde_json::from_str(
        &std::fs::read_to_string(run.join("sweep/kappa_1_kq_1/eval.json")).expect("eval.json"),
    )
    .expect("summary");
    let s = stored.settings;
    assert_eq!(s.planner.as_ref().map(|p| p.kappa), Some(1.0));
    assert_eq!(s.arms.as_ref().map(|a| a.k_q), Some(1));
    assert_eq!(table.settings["kappa_1_kq_1"][&table.runs[0]].episodes, 1);
    let (again, log) = sweep(&eval);
    assert!(log.iter().all(|(_, kept)| *kept), "{log:?}");
    assert_eq!(again, table);
    let (_, log) = sweep(&SweepEval {
        episodes: 2,
        ..eval.clone()
    });
    assert!(log.iter().all(|(_, kept)| !*kept), "{log:?}");
    // Out of range before anything runs; a BC run plans nothing.
    let e = run_sweep(
        std::slice::from_ref(&run),
        &[SweepSetting::parse("beta=2").expect("parses")],
        &eval,
        &NoObserver,
        &mut |_| {},
    )
    .expect_err("beta 2")
    .to_string();
    assert!(e.contains("beta_2") && e.contains("planner.beta"), "{e}");
    let bc = root.path().join("bc");
    train_run(&input(&ds, Algo::Bc), &bc, &mut |_| {}).expect("trains");
    let e = run_sweep(&[bc], &settings, &eval, &NoObserver, &mut |_| {})
        .expect_err("bc")
        .to_string();
    assert!(e.contains("plans nothing"), "{e}");
}

/// `swap-component`: each copy carries the other run's file of the component and loads; runs
/// of other algorithms, latent runs of two latent models, and a component a run lacks, are
/// refused.
#[test]
fn a_component_swap_gives_each_run_the_others_file() {
    use super::component_swap::swap_component;
    let ds = hopper_random(4, 30);
    let root = tempfile::tempdir().expect("tmp");
    let (a, b) = (root.path().join("a"), root.path().join("b"));
    let mut inp = input(&ds, Algo::Mbop);
    train_run(&inp, &a, &mut |_| {}).expect("a");
    inp.config.seed = 1;
    train_run(&inp, &b, &mut |_| {}).expect("b");
    let out = root.path().join("swap");
    let paths = swap_component(&a, &b, "bc", &out).expect("swaps");
    let bytes = |p: std::path::PathBuf| std::fs::read(p).expect("read");
    assert_eq!(
        bytes(component_path(&paths.a_with_b, "bc")),
        bytes(component_path(&b, "bc"))
    );
    assert_eq!(
        bytes(component_path(&paths.b_with_a, "dynamics")),
        bytes(component_path(&b, "dynamics"))
    );
    assert_ne!(
        bytes(component_path(&a, "bc")),
        bytes(component_path(&b, "bc"))
    );
    LoadedRun::load(&paths.a_with_b).expect("the swapped run loads");
    assert!(!crate::atomic_file::temp_sibling(&paths.a_with_b).exists());
    // Latent runs of two latent models: their BCs read other coordinates.
    let (la, lb) = (root.path().join("la"), root.path().join("lb"));
    let mut inp = input(&ds, Algo::LMbop);
    train_run(&inp, &la, &mut |_| {}).expect("la");
    inp.config.seed = 1;
    train_run(&inp, &lb, &mut |_| {}).expect("lb");
    let e = swap_component(&la, &lb, "bc", &root.path().join("l"))
        .expect_err("two latent models")
        .to_string();
    assert!(
        e.contains("latent.safetensors") && e.contains("one latent model"),
        "{e}"
    );
    let e = swap_component(&a, &la, "bc", &root.path().join("x"))
        .expect_err("other algorithm")
        .to_string();
    assert!(e.contains("one algorithm and task"), "{e}");
    let e = swap_component(&a, &b, "nothing", &root.path().join("y"))
        .expect_err("no such component")
        .to_string();
    assert!(
        e.contains("nothing.safetensors") && e.contains("missing"),
        "{e}"
    );
}
