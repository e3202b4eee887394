//! Model quality on held-out episodes, the paper's "reduced model uncertainty" made
//! measurable: the H-step compounding error of predicted (decoded) states against the real
//! trajectory, the reward error, and the ensemble disagreement, for any [`DynamicsModel`]
//! (latent or observation-space) on the same transitions.

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::planner::DynamicsModel;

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

/// The largest pairwise Euclidean distance between the `k` rows of `d` values of each of `n`
/// groups laid out as `n * k` consecutive rows.
fn largest_pairwise(rows: &[f32], n: usize, k: usize, d: usize) -> Vec<f64> {
    (0..n)
        .map(|r| {
            let group = &rows[r * k * d..(r + 1) * k * d];
            let mut worst = 0.0f64;
            for i in 0..k {
                for j in i + 1..k {
                    let dist = group[i * d..(i + 1) * d]
                        .iter()
                        .zip(&group[j * d..(j + 1) * d])
                        .map(|(a, b)| ((a - b) as f64).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    worst = worst.max(dist);
                }
            }
            worst
        })
        .collect()
}

/// Each head's next state for each of `n` rows: `n * K` rows, row `r`'s prediction by head `h`
/// at `r * K + h`. It relies on the ensembles' rule that row `i` of a step follows head
/// `i mod K` ([`DynamicsModel::step`]), so repeating each row K times asks every head.
fn every_head_next(
    model: &dyn DynamicsModel,
    z: &[f32],
    actions: &[f32],
    n: usize,
) -> Result<Vec<f32>, crate::nn::ShapeError> {
    let k = model.heads().max(1);
    let (zd, ad) = (model.state_dim(), model.act_dim());
    crate::nn::ShapeError::check("model states", z, n, zd)?;
    crate::nn::ShapeError::check("actions", actions, n, ad)?;
    let rep = |x: &[f32], d: usize| -> Vec<f32> {
        x.chunks(d.max(1))
            .flat_map(|row| std::iter::repeat_n(row, k).flatten().copied())
            .collect()
    };
    Ok(model
        .step(&rep(z, zd), &rep(actions, ad), n * k)?
        .next_states)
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
    let start_obs: Vec<f32> = starts
        .iter()
        .flat_map(|&(i, t)| ds.episode(i).observations[t * d..(t + 1) * d].to_vec())
        .collect();
    let mut z = model.encode_rows(&start_obs, n)?;
    let (mut mse, mut mae, mut dis) = (vec![0.0; horizon], vec![0.0; horizon], vec![0.0; horizon]);
    let (mut dis_state, mut dis_obs) = (vec![0.0; horizon], vec![0.0; horizon]);
    let k = model.heads().max(1);
    for h in 0..horizon {
        let actions: Vec<f32> = starts
            .iter()
            .flat_map(|&(i, t)| ds.episode(i).actions[(t + h) * a..(t + h + 1) * a].to_vec())
            .collect();
        let out = model.step(&z, &actions, n)?;
        let pred = model.decode(&out.next_states, n)?;
        if k > 1 {
            let every = every_head_next(model, &z, &actions, n)?;
            let decoded = model.decode(&every, n * k)?;
            dis_state[h] = largest_pairwise(&every, n, k, model.state_dim())
                .iter()
                .sum();
            dis_obs[h] = largest_pairwise(&decoded, n, k, d).iter().sum();
        }
        for (k, &(i, t)) in starts.iter().enumerate() {
            let e = ds.episode(i);
            let real = &e.observations[(t + h + 1) * d..(t + h + 2) * d];
            mse[h] += pred[k * d..(k + 1) * d]
                .iter()
                .zip(real)
                .map(|(p, r)| ((p - r) as f64).powi(2))
                .sum::<f64>()
                / d as f64;
            mae[h] += (out.rewards[k] - e.rewards[t + h]).abs() as f64;
            dis[h] += out.disagreement.get(k).copied().unwrap_or(0.0) as f64;
        }
        z = out.next_states;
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
    use crate::planner::ModelStep;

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
        fn encode(&self, obs: &[f32]) -> Result<Vec<f32>, crate::nn::ShapeError> {
            Ok(obs.iter().map(|v| v / self.scale).collect())
        }
        fn decode(&self, s: &[f32], _n: usize) -> Result<Vec<f32>, crate::nn::ShapeError> {
            Ok(s.iter().map(|v| v * self.scale).collect())
        }
        fn step(
            &self,
            s: &[f32],
            _a: &[f32],
            n: usize,
        ) -> Result<ModelStep, crate::nn::ShapeError> {
            let next = s
                .chunks(2)
                .enumerate()
                .flat_map(|(i, r)| {
                    let add = if i % self.heads == 0 {
                        self.add
                    } else {
                        self.add + self.gap
                    };
                    [r[0] + add, r[1] - add]
                })
                .collect();
            Ok(ModelStep {
                next_states: next,
                rewards: vec![1.0; n],
                disagreement: vec![0.0; n],
            })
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
