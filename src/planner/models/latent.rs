//! The latent model for planning: `z = normalize(e(standardize(s)))`, `s = d(z)`,
//! `(z', r) = f_m(z, a)` with z' projected back onto the hypersphere (with `residual`,
//! `z' = normalize(z + delta)` where `(delta, r) = f_m(z, a)`).

use super::{EnsembleSwitches, concat_rows, ensemble_step, standardize, unstandardize};
use crate::dataset::ColumnStats;
use crate::nn::{DenseMlp, ShapeError};
use crate::planner::{DynamicsModel, ModelStep};

/// Projects each row of `x` (rows of `d`) onto the unit hypersphere.
pub fn l2_normalize_rows(x: &mut [f32], d: usize) {
    for row in x.chunks_mut(d.max(1)) {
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

impl LatentModel {
    /// The latent states of `n` observations (rows), on the hypersphere.
    pub fn encode_batch(&self, obs: &[f32], n: usize) -> Result<Vec<f32>, ShapeError> {
        ShapeError::check("observations to encode", obs, n, self.obs_stats.mean.len())?;
        let mut z =
            self.encoder
                .forward_par(&standardize(&self.obs_stats, obs), n, self.parallel)?;
        l2_normalize_rows(&mut z, self.state_dim());
        Ok(z)
    }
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
    fn encode(&self, obs: &[f32]) -> Result<Vec<f32>, ShapeError> {
        self.encode_batch(obs, 1)
    }
    fn encode_rows(&self, obs: &[f32], n: usize) -> Result<Vec<f32>, ShapeError> {
        self.encode_batch(obs, n)
    }
    fn decode(&self, states: &[f32], n: usize) -> Result<Vec<f32>, ShapeError> {
        let mut s = self.decoder.forward_par(states, n, self.parallel)?;
        unstandardize(&self.obs_stats, &mut s);
        Ok(s)
    }
    fn step(&self, states: &[f32], actions: &[f32], n: usize) -> Result<ModelStep, ShapeError> {
        let (zd, ad) = (self.state_dim(), self.act_dim());
        let input = concat_rows(states, zd, actions, ad, n)?;
        let out = ensemble_step(
            &self.heads,
            &input,
            zd + ad,
            n,
            zd,
            EnsembleSwitches {
                mean_reward: self.mean_reward_over_heads,
                with_disagreement: self.with_disagreement,
                parallel: self.parallel,
            },
        )?;
        let mut next = Vec::with_capacity(n * zd);
        for (row, z) in out.own.chunks(zd + 1).zip(states.chunks(zd)) {
            if self.residual {
                next.extend(row[..zd].iter().zip(z).map(|(d, z)| z + d));
            } else {
                next.extend_from_slice(&row[..zd]);
            }
        }
        l2_normalize_rows(&mut next, zd);
        Ok(out.into_step(next, &self.reward_stats))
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
        let zs: Vec<f32> = z.iter().cycle().take(3 * 3).copied().collect();
        let out = m
            .step(&zs, &[0.1, 0.2, 0.3, -0.1, 0.0, 0.5], 3)
            .expect("step");
        for row in out.next_states.chunks(3) {
            assert!((row.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        }
        assert!(
            out.disagreement.iter().all(|d| *d > 0.0),
            "two different heads disagree"
        );
        assert!(m.step(&zs, &[0.1; 5], 3).is_err(), "actions too short");
        assert!(m.encode(&[0.3, -1.0]).is_err(), "observation too short");
        let mut x = vec![3.0, 4.0, 0.0, 0.0];
        l2_normalize_rows(&mut x, 2);
        assert_eq!(x, vec![0.6, 0.8, 0.0, 0.0]);
    }
}
