//! Inference-side dynamics models for the planner, on [`DenseMlp`] (GEMM) weights exported
//! from trained burn modules: the latent model ([`latent`]) and MBOP's observation-space
//! ensemble ([`observation`]). This module holds the ensemble step and the standardisation
//! they share.

pub mod latent;
pub mod observation;

pub use latent::{LatentModel, l2_normalize_rows};
pub use observation::ObservationModel;

use crate::dataset::ColumnStats;
use crate::model::ModelStep;
use crate::nn::{DenseMlp, Rows, ShapeError};

/// The rows standardised column by column; a [`ShapeError`] unless the statistics have one
/// column per column of the rows.
fn standardize(what: &str, stats: &ColumnStats, x: &Rows) -> Result<Rows, ShapeError> {
    stats_fit(what, stats, x.cols())?;
    let mut out = x.clone();
    for row in out.iter_mut() {
        for ((v, m), s) in row.iter_mut().zip(&stats.mean).zip(&stats.std) {
            *v = ((*v as f64 - m) / s) as f32;
        }
    }
    Ok(out)
}

/// A [`ShapeError`] naming `what` unless the statistics have a mean and a std for each of
/// `cols` columns.
fn stats_fit(what: &str, stats: &ColumnStats, cols: usize) -> Result<(), ShapeError> {
    for v in [&stats.mean, &stats.std] {
        if v.len() != cols {
            return Err(ShapeError {
                what: format!("{what} (statistics of {} columns)", v.len()),
                got: v.len(),
                rows: 1,
                cols,
            });
        }
    }
    Ok(())
}

/// A standardised reward back in the dataset's units.
fn reward_of(stats: &ColumnStats, standardized: f32) -> f32 {
    (standardized as f64 * stats.std[0] + stats.mean[0]) as f32
}

/// Standardised rows back in the statistics' units; a [`ShapeError`] unless the statistics
/// have one column per column of the rows.
fn unstandardize(what: &str, stats: &ColumnStats, x: &mut Rows) -> Result<(), ShapeError> {
    stats_fit(what, stats, x.cols())?;
    for row in x.iter_mut() {
        for ((v, m), s) in row.iter_mut().zip(&stats.mean).zip(&stats.std) {
            *v = (*v as f64 * s + m) as f32;
        }
    }
    Ok(())
}

/// Rows `i` with `i % k == head`, gathered, stepped by `nets[head]`, and scattered back.
pub(crate) fn per_head(
    nets: &[DenseMlp],
    input: &Rows,
    parallel: bool,
) -> Result<Rows, ShapeError> {
    let (n, k) = (input.rows(), nets.len().max(1));
    let out_dim = nets.first().map_or(0, DenseMlp::output);
    let mut out = Rows::zeros(n, out_dim);
    for (h, net) in nets.iter().enumerate() {
        let rows: Vec<usize> = (h..n).step_by(k).collect();
        if rows.is_empty() {
            continue;
        }
        let y = net.forward_par(&input.gather(&rows)?, parallel)?;
        out.scatter(&rows, &y)?;
    }
    Ok(out)
}

/// What an ensemble step computed for `n` rows.
struct EnsembleOut {
    /// Each row's output from its own head (`i % K`), n x out.
    own: Rows,
    /// Each row's (standardised) reward: its own head's, or the mean over the heads.
    rewards: Vec<f32>,
    /// Largest pairwise disagreement of the heads (zeros when not asked for).
    disagreement: Vec<f32>,
}

/// What an ensemble step computes beside each row's own head.
#[derive(Debug, Clone, Copy)]
struct EnsembleSwitches {
    /// Rewards are the mean over the heads.
    mean_reward: bool,
    /// Compute the heads' disagreement.
    with_disagreement: bool,
    /// Split large batches over the current rayon pool.
    parallel: bool,
}

/// One ensemble step: row `i` follows head `i % K` for its output; its reward (column
/// `reward_col`) is that head's or, with `mean_reward` (MBOP's choice), the mean over all
/// heads. Every head runs on every row only when the mean or the disagreement is asked for.
fn ensemble_step(
    nets: &[DenseMlp],
    input: &Rows,
    reward_col: usize,
    sw: EnsembleSwitches,
) -> Result<EnsembleOut, ShapeError> {
    let EnsembleSwitches {
        mean_reward,
        with_disagreement,
        parallel,
    } = sw;
    let (n, k) = (input.rows(), nets.len());
    let out_dim = nets.first().map_or(0, DenseMlp::output);
    if reward_col >= out_dim {
        return Err(ShapeError {
            what: "ensemble output: reward column".into(),
            got: out_dim,
            rows: 1,
            cols: reward_col + 1,
        });
    }
    if k < 2 || !(mean_reward || with_disagreement) {
        let own = per_head(nets, input, parallel)?;
        let rewards = own.iter().map(|r| r[reward_col]).collect();
        return Ok(EnsembleOut {
            own,
            rewards,
            disagreement: vec![0.0; n],
        });
    }
    let preds: Vec<Rows> = nets
        .iter()
        .map(|net| net.forward_par(input, parallel))
        .collect::<Result<_, _>>()?;
    let own = Rows::from_fn("ensemble head output", n, out_dim, |i| {
        preds[i % k].row(i).map_or_else(Vec::new, <[f32]>::to_vec)
    })?;
    let rewards = own
        .iter()
        .enumerate()
        .map(|(i, row)| {
            if mean_reward {
                preds
                    .iter()
                    .filter_map(|p| p.row(i))
                    .map(|r| r[reward_col])
                    .sum::<f32>()
                    / k as f32
            } else {
                row[reward_col]
            }
        })
        .collect();
    let disagreement = if with_disagreement {
        disagreement(&preds, n)
    } else {
        vec![0.0; n]
    };
    Ok(EnsembleOut {
        own,
        rewards,
        disagreement,
    })
}

impl EnsembleOut {
    /// The step of `next_states`, with the rewards back in the dataset's units.
    fn into_step(
        self,
        next_states: Rows,
        reward_stats: &ColumnStats,
    ) -> Result<ModelStep, ShapeError> {
        stats_fit("rewards", reward_stats, 1)?;
        let rewards = self
            .rewards
            .iter()
            .map(|&r| reward_of(reward_stats, r))
            .collect();
        ModelStep::new(next_states, rewards, self.disagreement)
    }
}

/// The heads' largest pairwise disagreement for each of `n` rows: `max_{i,j} |p_i - p_j|`
/// (Euclidean, over the output dims), MOPP's uncertainty; 0 with one head.
fn disagreement(preds: &[Rows], n: usize) -> Vec<f32> {
    (0..n)
        .map(|r| {
            let rows: Vec<&[f32]> = preds.iter().filter_map(|p| p.row(r)).collect();
            let mut worst = 0.0f32;
            for (i, a) in rows.iter().enumerate() {
                for b in &rows[i + 1..] {
                    let dist = a.iter().zip(*b).map(|(x, y)| (x - y).powi(2)).sum::<f32>();
                    worst = worst.max(dist.sqrt());
                }
            }
            worst
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(x: &[f32], cols: usize) -> Rows {
        Rows::of_cols("test rows", x.to_vec(), cols).expect("rows")
    }

    #[test]
    fn disagreement_is_the_largest_pairwise_distance() {
        // Three heads, one row of 2 outputs: (0, 0), (3, 4), (1, 0): max distance 5.
        let preds = vec![
            rows(&[0.0, 0.0], 2),
            rows(&[3.0, 4.0], 2),
            rows(&[1.0, 0.0], 2),
        ];
        assert_eq!(disagreement(&preds, 1), vec![5.0]);
        assert_eq!(disagreement(&preds[..1], 1), vec![0.0]);
    }

    #[test]
    fn helpers_refuse_rows_of_the_wrong_width() {
        let nets = vec![DenseMlp::random(&[3, 4, 2], 0)];
        assert!(per_head(&nets, &Rows::zeros(3, 2), false).is_err());
        let stats = ColumnStats {
            mean: vec![0.0; 2],
            std: vec![1.0; 2],
        };
        assert!(standardize("x", &stats, &Rows::zeros(2, 3)).is_err());
        assert!(unstandardize("x", &stats, &mut Rows::zeros(2, 3)).is_err());
    }

    #[test]
    fn mean_reward_averages_the_heads_and_keeps_each_rows_own_state() {
        let nets: Vec<DenseMlp> = (0..3).map(|s| DenseMlp::random(&[2, 8, 3], s)).collect();
        let x = rows(
            &(0..10).map(|i| i as f32 / 7.0 - 0.5).collect::<Vec<_>>(),
            2,
        );
        let switches = |mean_reward, with_disagreement| EnsembleSwitches {
            mean_reward,
            with_disagreement,
            parallel: false,
        };
        let own = ensemble_step(&nets, &x, 2, switches(false, false)).expect("own");
        let mean = ensemble_step(&nets, &x, 2, switches(true, true)).expect("mean");
        for (a, b) in own.own.as_slice().iter().zip(mean.own.as_slice()) {
            assert!(
                (a - b).abs() < 1e-5,
                "states follow head i mod K either way"
            );
        }
        for i in 0..5 {
            let one = x.gather(&[i]).expect("row");
            let want: f32 = nets
                .iter()
                .map(|n| n.forward(&one).expect("f").as_slice()[2])
                .sum::<f32>()
                / 3.0;
            assert!((mean.rewards[i] - want).abs() < 1e-5);
            assert_eq!(own.rewards[i], own.own.as_slice()[i * 3 + 2]);
        }
        assert_ne!(own.rewards, mean.rewards);
        assert!(mean.disagreement.iter().all(|d| *d > 0.0));
        assert!(ensemble_step(&nets, &x, 3, switches(false, false)).is_err());
    }
}
