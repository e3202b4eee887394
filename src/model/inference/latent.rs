//! The latent model for planning: `z = normalize(e(standardize(s)))`, `s = d(z)`,
//! `(z', r) = f_m(z, a)` with z' projected back onto the hypersphere (with `residual`,
//! `z' = normalize(z + delta)` where `(delta, r) = f_m(z, a)`).

use super::{EnsembleSwitches, ensemble_step, standardize, unstandardize};
use crate::dataset::ColumnStats;
use crate::model::{DynamicsModel, ModelStep};
use crate::nn::{DenseMlp, Rows, ShapeError};

/// Projects each row onto the unit hypersphere.
pub fn l2_normalize_rows(x: &mut Rows) {
    for row in x.iter_mut() {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-8);
        row.iter_mut().for_each(|v| *v /= norm);
    }
}

/// The latent model: encoder, decoder and K latent dynamics heads with a reward output.
#[derive(Debug, Clone)]
pub struct LatentModel {
    /// Observation statistics the encoder's input and the decoder's output use.
    pub obs_stats: ColumnStats,
    /// Reward statistics of the reward output.
    pub reward_stats: ColumnStats,
    /// e: obs -> latent.
    pub encoder: DenseMlp,
    /// d: latent -> standardised obs.
    pub decoder: DenseMlp,
    /// f_m heads: (latent, action) -> (latent', standardised reward).
    pub heads: Vec<DenseMlp>,
    /// The heads' latent output is a change of the state (`z' = normalize(z + delta)`), not
    /// the next state itself.
    pub residual: bool,
    /// Compute ensemble disagreement in `step` (for pruning).
    pub with_disagreement: bool,
    /// Each row's reward is the mean over the heads (else its own head's).
    pub mean_reward_over_heads: bool,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl DynamicsModel for LatentModel {
    fn state_dim(&self) -> usize {
        self.encoder.output()
    }
    fn act_dim(&self) -> usize {
        self.heads
            .first()
            .map_or(0, |h| h.input().saturating_sub(self.state_dim()))
    }
    fn obs_dim(&self) -> usize {
        self.encoder.input()
    }
    fn heads(&self) -> usize {
        self.heads.len()
    }
    /// The latent states, on the hypersphere.
    fn encode_rows(&self, obs: &Rows) -> Result<Rows, ShapeError> {
        let x = standardize("observations to encode", &self.obs_stats, obs)?;
        let mut z = self.encoder.forward_par(&x, self.parallel)?;
        l2_normalize_rows(&mut z);
        Ok(z)
    }
    fn decode(&self, states: &Rows) -> Result<Rows, ShapeError> {
        let mut s = self.decoder.forward_par(states, self.parallel)?;
        unstandardize("decoded states", &self.obs_stats, &mut s)?;
        Ok(s)
    }
    fn step(&self, states: &Rows, actions: &Rows) -> Result<ModelStep, ShapeError> {
        let zd = self.state_dim();
        states.expect_cols("model states", zd)?;
        let out = ensemble_step(
            &self.heads,
            &Rows::beside(states, actions)?,
            zd,
            EnsembleSwitches {
                mean_reward: self.mean_reward_over_heads,
                with_disagreement: self.with_disagreement,
                parallel: self.parallel,
            },
        )?;
        let mut next = Rows::from_fn("latent next states", states.rows(), zd, |i| {
            match (out.own.row(i), states.row(i)) {
                (Some(row), Some(z)) if self.residual => {
                    row[..zd].iter().zip(z).map(|(d, z)| z + d).collect()
                }
                (Some(row), _) => row[..zd].to_vec(),
                _ => Vec::new(),
            }
        })?;
        l2_normalize_rows(&mut next);
        out.into_step(next, &self.reward_stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latent_states_lie_on_the_unit_hypersphere() {
        let stats = |d: usize| ColumnStats {
            mean: vec![0.0; d],
            std: vec![1.0; d],
        };
        let m = LatentModel {
            obs_stats: stats(4),
            reward_stats: stats(1),
            encoder: DenseMlp::random(&[4, 16, 3], 1),
            decoder: DenseMlp::random(&[3, 16, 4], 2),
            heads: vec![
                DenseMlp::random(&[5, 16, 4], 3),
                DenseMlp::random(&[5, 16, 4], 4),
            ],
            residual: false,
            with_disagreement: true,
            mean_reward_over_heads: false,
            parallel: false,
        };
        let z = m.encode(&[0.3, -1.0, 2.0, 0.1]).expect("encode");
        assert!((z.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        let zs = Rows::repeated(&z, 3);
        let acts = Rows::of_cols("a", vec![0.1, 0.2, 0.3, -0.1, 0.0, 0.5], 2).expect("a");
        let out = m.step(&zs, &acts).expect("step");
        for row in out.next_states().iter() {
            assert!((row.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        }
        assert!(
            out.disagreement().iter().all(|d| *d > 0.0),
            "two different heads disagree"
        );
        let short = Rows::of_cols("a", vec![0.1; 3], 1).expect("a");
        assert!(m.step(&zs, &short).is_err(), "actions too narrow");
        assert!(m.encode(&[0.3, -1.0]).is_err(), "observation too short");
        let mut x = Rows::of_cols("x", vec![3.0, 4.0, 0.0, 0.0], 2).expect("x");
        l2_normalize_rows(&mut x);
        assert_eq!(x.as_slice(), &[0.6, 0.8, 0.0, 0.0]);
    }
}
