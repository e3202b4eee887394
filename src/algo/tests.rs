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
    // Another config in the same directory is refused before training.
    let ds2 = hopper_random(3, 20);
    let e = train_run(&input(&ds2, Algo::Bc), &root.path().join("bc"), &mut |_| {})
        .expect_err("refused")
        .to_string();
    assert!(e.contains("another run"), "{e}");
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
    let e = validate(&inp).expect_err("dims");
    assert!(e.contains("walker.safetensors") && e.contains("17"), "{e}");
    inp.extrinsic.clear();
    assert!(validate(&inp).expect_err("needs one").contains("extrinsic"));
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
    third.cache = Some(cache);
    let mut n = 0;
    train_run(&third, &root.path().join("c"), &mut |e| {
        if let train::TrainEvent::Cached { .. } = e {
            n += 1;
        }
    })
    .expect("trains");
    assert_eq!(n, 0);
}
