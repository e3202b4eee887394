//! Per-column statistics of a dataset, for standardising model inputs (they travel inside
//! model checkpoints).

use serde::{Deserialize, Serialize};

use super::Dataset;

/// Mean and standard deviation of each column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColumnStats {
    /// Mean per column.
    pub mean: Vec<f64>,
    /// Standard deviation per column (population), at least `MIN_STD`.
    pub std: Vec<f64>,
}

/// Columns of (near) constant value get this standard deviation, so that standardising them
/// does not divide by zero.
pub const MIN_STD: f64 = 1e-6;

impl ColumnStats {
    /// Statistics of a row-major array of `cols` columns (Welford's update, in f64).
    pub fn of(values: &[f32], cols: usize) -> Self {
        let mut mean = vec![0.0; cols];
        let mut m2 = vec![0.0; cols];
        let rows = values.len().checked_div(cols).unwrap_or(0);
        for r in 0..rows {
            let n = (r + 1) as f64;
            for c in 0..cols {
                let x = values[r * cols + c] as f64;
                let d = x - mean[c];
                mean[c] += d / n;
                m2[c] += d * (x - mean[c]);
            }
        }
        let std = m2
            .iter()
            .map(|s| (s / rows.max(1) as f64).sqrt().max(MIN_STD))
            .collect();
        Self { mean, std }
    }

    /// `(x - mean) / std`, in place.
    pub fn standardize(&self, row: &mut [f32]) {
        for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *x = ((*x as f64 - m) / s) as f32;
        }
    }

    /// `x * std + mean`, in place.
    pub fn unstandardize(&self, row: &mut [f32]) {
        for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *x = (*x as f64 * s + m) as f32;
        }
    }
}

/// Statistics of observations, actions and rewards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetStats {
    /// Over every observation row (including each episode's last).
    pub observations: ColumnStats,
    /// Over every action.
    pub actions: ColumnStats,
    /// Over every reward (one column).
    pub rewards: ColumnStats,
}

impl DatasetStats {
    /// The statistics of `ds`.
    pub fn of(ds: &Dataset) -> Self {
        Self {
            observations: ColumnStats::of(&ds.observations, ds.obs_dim),
            actions: ColumnStats::of(&ds.actions, ds.act_dim),
            rewards: ColumnStats::of(&ds.rewards, 1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welford_matches_two_pass_statistics() {
        let v: Vec<f32> = (0..300)
            .map(|i| ((i * 37 % 101) as f32) * 0.5 - 10.0)
            .collect();
        let s = ColumnStats::of(&v, 3);
        for c in 0..3 {
            let col: Vec<f64> = v.iter().skip(c).step_by(3).map(|&x| x as f64).collect();
            let m = col.iter().sum::<f64>() / col.len() as f64;
            let sd = (col.iter().map(|x| (x - m).powi(2)).sum::<f64>() / col.len() as f64).sqrt();
            assert!((s.mean[c] - m).abs() < 1e-9 && (s.std[c] - sd).abs() < 1e-9);
        }
        let mut row = vec![1.0f32, 2.0, 3.0];
        let orig = row.clone();
        s.standardize(&mut row);
        s.unstandardize(&mut row);
        for (a, b) in row.iter().zip(&orig) {
            assert!((a - b).abs() < 1e-4);
        }
        assert_eq!(ColumnStats::of(&[2.0, 2.0], 1).std[0], MIN_STD);
    }
}
