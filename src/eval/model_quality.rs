//! Model quality on held-out episodes, the paper's "reduced model uncertainty" made
//! measurable: the H-step compounding error of predicted (decoded) states against the real
//! trajectory, the reward error, and the ensemble disagreement, for any [`DynamicsModel`]
//! (latent or observation-space) on the same transitions.

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::model::DynamicsModel;
use crate::nn::Rows;

/// Errors per step of the open-loop prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompoundingError {
    /// Segments evaluated (start states).
    pub segments: usize,
    /// Mean squared error of decoded predicted observations after h = 1..H steps,
    /// averaged over observation dimensions (raw, unstandardised units).
    pub state_mse: Vec<f64>,
    /// Mean absolute reward error at h = 1..H.
    pub reward_mae: Vec<f64>,
    /// Mean ensemble disagreement of the predictions at h = 1..H (0 with one head): the
    /// planner's measure (MOPP's pruning), the largest pairwise Euclidean distance of the
    /// heads' raw outputs, reward included (a latent model's z' and standardised reward; an
    /// observation model's standardised change of state and reward).
    pub disagreement: Vec<f64>,
    /// Mean largest pairwise Euclidean distance of the heads' next model states at h = 1..H,
    /// in the model's own space (a latent model's unit hypersphere; an observation model's raw
    /// observations). Each head steps from the same state, the one the rollout holds.
    #[serde(default)]
    pub disagreement_state: Vec<f64>,
    /// The same in observation space: the heads' next states decoded, in the observations'
    /// raw units, so that a latent and an observation model compare on one scale.
    #[serde(default)]
    pub disagreement_obs: Vec<f64>,
}

/// The largest pairwise Euclidean distance between the `k` consecutive rows of each group
/// (`rows.rows() / k` groups).
fn largest_pairwise(rows: &Rows, k: usize) -> Vec<f64> {
    let k = k.max(1);
    (0..rows.rows() / k)
        .map(|g| {
            let group: Vec<&[f32]> = (g * k..(g + 1) * k).filter_map(|r| rows.row(r)).collect();
            let mut worst = 0.0f64;
            for (i, a) in group.iter().enumerate() {
                for b in &group[i + 1..] {
                    let dist = a
                        .iter()
                        .zip(*b)
                        .map(|(x, y)| ((x - y) as f64).powi(2))
                        .sum::<f64>();
                    worst = worst.max(dist.sqrt());
                }
            }
            worst
        })
        .collect()
}

/// Each head's next state for each row: `n * K` rows, row `r`'s prediction by head `h` at
/// `r * K + h`. It relies on the ensembles' rule that row `i` of a step follows head `i mod K`
/// ([`DynamicsModel::step`]), so repeating each row K times asks every head.
fn every_head_next(
    model: &dyn DynamicsModel,
    z: &Rows,
    actions: &Rows,
) -> Result<Rows, crate::nn::ShapeError> {
    let k = model.heads().max(1);
    let rep: Vec<usize> = (0..z.rows() * k).map(|r| r / k).collect();
    Ok(model
        .step(&z.gather(&rep)?, &actions.gather(&rep)?)?
        .into_next_states())
}

/// Predicts `horizon` steps open-loop from every `stride`-th step of each episode (where the
/// episode has `horizon` steps left), applying the dataset's actions, and compares with what
/// happened.
pub fn compounding_error(
    model: &dyn DynamicsModel,
    ds: &Dataset,
    horizon: usize,
    stride: usize,
) -> Result<CompoundingError, crate::nn::ShapeError> {
    let (d, a) = (ds.obs_dim(), ds.act_dim());
    let mut starts: Vec<(usize, usize)> = Vec::new();
    for (i, e) in ds.episodes().enumerate() {
        let mut t = 0;
        while t + horizon <= e.len() {
            starts.push((i, t));
            t += stride.max(1);
        }
    }
    let n = starts.len();
    let start_obs = Rows::from_fn("start observations", n, d, |r| {
        let (i, t) = starts[r];
        ds.episode(i).observations[t * d..(t + 1) * d].to_vec()
    })?;
    let mut z = model.encode_rows(&start_obs)?;
    let (mut mse, mut mae, mut dis) = (vec![0.0; horizon], vec![0.0; horizon], vec![0.0; horizon]);
    let (mut dis_state, mut dis_obs) = (vec![0.0; horizon], vec![0.0; horizon]);
    let k = model.heads().max(1);
    for h in 0..horizon {
        let actions = Rows::from_fn("dataset actions", n, a, |r| {
            let (i, t) = starts[r];
            ds.episode(i).actions[(t + h) * a..(t + h + 1) * a].to_vec()
        })?;
        let out = model.step(&z, &actions)?;
        let pred = model.decode(out.next_states())?;
        pred.expect_shape("decoded states", n, d)?;
        if k > 1 {
            let every = every_head_next(model, &z, &actions)?;
            let decoded = model.decode(&every)?;
            dis_state[h] = largest_pairwise(&every, k).iter().sum();
            dis_obs[h] = largest_pairwise(&decoded, k).iter().sum();
        }
        for (r, (&(i, t), p)) in starts.iter().zip(pred.iter()).enumerate() {
            let e = ds.episode(i);
            let real = &e.observations[(t + h + 1) * d..(t + h + 2) * d];
            mse[h] += p
                .iter()
                .zip(real)
                .map(|(p, r)| ((p - r) as f64).powi(2))
                .sum::<f64>()
                / d as f64;
            mae[h] += (out.rewards()[r] - e.rewards[t + h]).abs() as f64;
            dis[h] += out.disagreement()[r] as f64;
        }
        z = out.into_next_states();
    }
    let m = n.max(1) as f64;
    Ok(CompoundingError {
        segments: n,
        state_mse: mse.into_iter().map(|x| x / m).collect(),
        reward_mae: mae.into_iter().map(|x| x / m).collect(),
        disagreement: dis.into_iter().map(|x| x / m).collect(),
        disagreement_state: dis_state.into_iter().map(|x| x / m).collect(),
        disagreement_obs: dis_obs.into_iter().map(|x| x / m).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::tests::synthetic;
    use crate::model::ModelStep;

    /// A toy model of the synthetic dataset, whose observations count up by one per step:
    /// row `i` follows head `i mod heads`, which adds `add` (head 0) or `add + gap` (the others)
    /// to the state's first value and takes it from the second; the state is the observation
    /// divided by `scale`, so a spread in observation space is `scale` times the model's own.
    /// `add = 1`, one head and scale 1 is exact; `add = 0` stands still (off by h after h
    /// steps).
    struct Toy {
        add: f32,
        gap: f32,
        heads: usize,
        scale: f32,
    }

    fn counter(add: f32) -> Toy {
        Toy {
            add,
            gap: 0.0,
            heads: 1,
            scale: 1.0,
        }
    }

    impl DynamicsModel for Toy {
        fn state_dim(&self) -> usize {
            2
        }
        fn act_dim(&self) -> usize {
            1
        }
        fn obs_dim(&self) -> usize {
            2
        }
        fn heads(&self) -> usize {
            self.heads
        }
        fn encode_rows(&self, obs: &Rows) -> Result<Rows, crate::nn::ShapeError> {
            let mut z = obs.clone();
            z.as_mut_slice().iter_mut().for_each(|v| *v /= self.scale);
            Ok(z)
        }
        fn decode(&self, s: &Rows) -> Result<Rows, crate::nn::ShapeError> {
            let mut o = s.clone();
            o.as_mut_slice().iter_mut().for_each(|v| *v *= self.scale);
            Ok(o)
        }
        fn step(&self, s: &Rows, _a: &Rows) -> Result<ModelStep, crate::nn::ShapeError> {
            let next = Rows::from_fn("toy", s.rows(), 2, |i| {
                let r = s.row(i).unwrap_or(&[0.0, 0.0]);
                let add = if i % self.heads == 0 {
                    self.add
                } else {
                    self.add + self.gap
                };
                vec![r[0] + add, r[1] - add]
            })?;
            let n = s.rows();
            ModelStep::new(next, vec![1.0; n], vec![0.0; n])
        }
    }

    #[test]
    fn exact_models_have_no_error_and_errors_compound() {
        let ds = synthetic(&[12, 9]);
        let exact = compounding_error(&counter(1.0), &ds, 4, 2).expect("shapes");
        assert!(exact.segments > 0);
        assert!(
            exact.state_mse.iter().all(|&e| e < 1e-9),
            "{:?}",
            exact.state_mse
        );
        assert!(exact.reward_mae.iter().all(|&e| e < 1e-9));
        let still = compounding_error(&counter(0.0), &ds, 4, 2).expect("shapes");
        for (h, e) in still.state_mse.iter().enumerate() {
            assert!((e - ((h + 1) as f64).powi(2)).abs() < 1e-6, "h={h}: {e}");
        }
    }

    #[test]
    fn the_heads_spread_is_measured_in_the_models_space_and_in_observations() {
        let ds = synthetic(&[12, 9]);
        let e = compounding_error(
            &Toy {
                add: 0.5,
                gap: 0.25,
                heads: 2,
                scale: 2.0,
            },
            &ds,
            3,
            2,
        )
        .expect("shapes");
        let own = 0.25 * 2f64.sqrt();
        for h in 0..3 {
            assert!((e.disagreement_state[h] - own).abs() < 1e-6, "{e:?}");
            assert!((e.disagreement_obs[h] - 2.0 * own).abs() < 1e-6, "{e:?}");
        }
        let same = compounding_error(
            &Toy {
                add: 0.5,
                gap: 0.0,
                heads: 2,
                scale: 2.0,
            },
            &ds,
            3,
            2,
        )
        .expect("shapes");
        assert!(same.disagreement_obs.iter().all(|&d| d == 0.0));
        // One head: no spread to measure.
        let one = compounding_error(&counter(1.0), &ds, 3, 2).expect("shapes");
        assert!(one.disagreement_state.iter().all(|&d| d == 0.0));
    }
}
