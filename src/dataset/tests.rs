//! Unit tests of the dataset type, on small synthetic data.

use super::*;

/// A dataset of `lens.len()` episodes with 2-dim observations and 1-dim actions; observation
/// rows count up so that slices can be checked.
pub(crate) fn synthetic(lens: &[usize]) -> Dataset {
    let mut ds = Dataset::new(
        2,
        1,
        DatasetMeta {
            sources: vec!["synthetic".into()],
            ..Default::default()
        },
    );
    let mut k = 0.0f32;
    for (i, &n) in lens.iter().enumerate() {
        let mut ep = EpisodeData::default();
        for _ in 0..=n {
            ep.observations.extend([k, -k]);
            k += 1.0;
        }
        ep.actions = (0..n).map(|t| t as f32).collect();
        ep.rewards = vec![1.0; n];
        ep.terminations = vec![false; n];
        ep.truncations = vec![false; n];
        if i % 2 == 0 {
            ep.terminations[n - 1] = true;
        } else {
            ep.truncations[n - 1] = true;
        }
        ds.push_episode(ep, "synthetic").expect("valid episode");
    }
    ds
}

#[test]
fn episodes_are_sliced_with_their_last_observation() {
    let ds = synthetic(&[3, 2]);
    assert_eq!((ds.num_episodes(), ds.num_transitions()), (2, 5));
    let e1 = ds.episode(1);
    assert_eq!(e1.observations, &[4.0, -4.0, 5.0, -5.0, 6.0, -6.0]);
    assert_eq!(e1.actions, &[0.0, 1.0]);
    assert!(ds.episode(0).terminated() && !e1.terminated());
}

#[test]
fn transitions_carry_next_obs_and_next_action_within_episodes() {
    let t = synthetic(&[3, 2]).transitions();
    assert_eq!(t.len(), 5);
    assert_eq!(
        &t.next_obs[4..6],
        &[3.0, -3.0],
        "the real last observation, not the next episode's first"
    );
    assert_eq!(t.has_next_action, vec![true, true, false, true, false]);
    assert_eq!(t.next_actions, vec![1.0, 2.0, 0.0, 1.0, 0.0]);
    assert_eq!(t.terminated, vec![false, false, true, false, false]);
    assert_eq!(t.truncated, vec![false, false, false, false, true]);
    assert_eq!(t.episode, vec![0, 0, 0, 1, 1]);
}

#[test]
fn subsample_takes_whole_episodes_first_and_cuts_the_last() {
    let ds = synthetic(&[10, 10, 10, 10]);
    let s = ds.subsample(25, 3);
    assert_eq!(s.num_transitions(), 25);
    assert_eq!(s.num_episodes(), 3);
    let last = s.episode(2);
    assert_eq!(last.len(), 5);
    assert!(last.truncations[4] && !last.terminations[4]);
    assert_eq!(s, ds.subsample(25, 3), "deterministic for a seed");
    assert_ne!(s, ds.subsample(25, 4));
    assert_eq!(ds.subsample(1000, 0), ds);
}

#[test]
fn split_is_by_episode_and_disjoint() {
    let ds = synthetic(&[3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    let (train, val) = ds.split(0.2, 1);
    assert_eq!(train.num_episodes() + val.num_episodes(), 10);
    assert_eq!(val.num_episodes(), 2);
    assert_eq!(
        train.num_transitions() + val.num_transitions(),
        ds.num_transitions()
    );
    let firsts = |d: &Dataset| d.episodes().map(|e| e.observations[0]).collect::<Vec<_>>();
    assert!(firsts(&val).iter().all(|x| !firsts(&train).contains(x)));
}

#[test]
fn held_out_episodes_keeps_both_sides_non_empty() {
    let count = |e, f, seed| {
        super::held_out_episodes(e, f, seed)
            .iter()
            .filter(|&&h| h)
            .count()
    };
    assert_eq!(count(10, 0.2, 1), 2);
    assert_eq!(count(5, 0.0, 1), 1, "at least one held out");
    assert_eq!(count(5, 1.0, 1), 4, "at least one left to train on");
    assert_eq!(count(1, 0.5, 1), 0, "a single episode is not split");
    assert!(super::held_out_episodes(0, 0.5, 1).is_empty());
    assert_ne!(
        super::held_out_episodes(20, 0.3, 1),
        super::held_out_episodes(20, 0.3, 2),
        "the seed picks the episodes"
    );
    assert_eq!(
        super::held_out_episodes(20, 0.3, 7),
        super::held_out_episodes(20, 0.3, 7)
    );
}

#[test]
fn push_rejects_bad_shapes_and_early_termination() {
    let mut ds = Dataset::new(2, 1, DatasetMeta::default());
    let ep = EpisodeData {
        observations: vec![0.0; 4],
        actions: vec![0.0; 2],
        rewards: vec![0.0; 2],
        terminations: vec![false; 2],
        truncations: vec![false; 2],
        ..Default::default()
    };
    let err = ds
        .push_episode(ep.clone(), "ep")
        .expect_err("2 obs rows for 2 steps");
    assert!(
        err.to_string().contains("expected (N+1) x obs_dim = 6"),
        "{err}"
    );
    let mut early = ep;
    early.observations = vec![0.0; 6];
    early.terminations = vec![true, false];
    assert!(
        ds.push_episode(early, "ep")
            .expect_err("early")
            .to_string()
            .contains("before its last step")
    );
}

#[test]
fn extend_joins_datasets_of_equal_dims() {
    let mut a = synthetic(&[3]);
    a.meta.quality = Some("medium".into());
    let mut b = synthetic(&[4]);
    b.meta.quality = Some("expert".into());
    a.extend(&b).expect("same dims");
    assert_eq!(a.num_episodes(), 2);
    assert_eq!(a.meta.quality.as_deref(), Some("medium+expert"));
    let c = Dataset::new(3, 1, DatasetMeta::default());
    assert!(a.extend(&c).is_err());
}

#[test]
fn task_ids_map_to_tasks() {
    assert_eq!(task_of_id("Hopper-v5").as_deref(), Some("hopper"));
    assert_eq!(
        task_of_id("mujoco/halfcheetah/medium-v0").as_deref(),
        Some("halfcheetah")
    );
    assert_eq!(task_of_id("Walker2d-v4").as_deref(), Some("walker2d"));
    assert_eq!(task_of_id("CartPole-v1"), None);
}
