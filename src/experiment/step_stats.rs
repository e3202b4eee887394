//! The planner's signals per step, over a cell's episodes: count, sum and sum of squares at
//! each step of p_t, the MPPI effective sample size and each arm's mean rollout return. Cells
//! of one group (seeds) merge exactly, so reports and comparisons draw the per-step mean and
//! spread over episodes and seeds beside the per-episode lines of the recordings.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::planner::StepReport;

/// Moments of one signal at each step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Values seen at each step.
    pub n: Vec<u32>,
    /// Their sum.
    pub sum: Vec<f64>,
    /// The sum of their squares.
    pub sum_sq: Vec<f64>,
}

impl Moments {
    fn grow(&mut self, len: usize) {
        if self.n.len() < len {
            self.n.resize(len, 0);
            self.sum.resize(len, 0.0);
            self.sum_sq.resize(len, 0.0);
        }
    }

    /// Adds `v` at `step`.
    pub fn add(&mut self, step: usize, v: f64) {
        self.grow(step + 1);
        self.n[step] += 1;
        self.sum[step] += v;
        self.sum_sq[step] += v * v;
    }

    /// Adds another's values, step by step.
    pub fn merge(&mut self, o: &Self) {
        self.grow(o.n.len());
        for i in 0..o.n.len() {
            self.n[i] += o.n[i];
            self.sum[i] += o.sum[i];
            self.sum_sq[i] += o.sum_sq[i];
        }
    }

    /// (step, mean, population std) where a step has values.
    pub fn mean_std(&self) -> Vec<(usize, f64, f64)> {
        (0..self.n.len())
            .filter(|&i| self.n[i] > 0)
            .map(|i| {
                let n = self.n[i] as f64;
                let m = self.sum[i] / n;
                (i, m, (self.sum_sq[i] / n - m * m).max(0.0).sqrt())
            })
            .collect()
    }
}

/// Per-step moments of every planner signal: `p_t`, `ess`, `arm_return/bc`,
/// `arm_return/extrinsic_<k>`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// Moments by signal name.
    pub signals: BTreeMap<String, Moments>,
}

/// What one planning step contributes: its index, p_t, ESS and each arm's mean return.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSignals {
    /// Step index in the episode.
    pub step: usize,
    /// p_t.
    pub p_t: f64,
    /// The effective sample size.
    pub ess: f64,
    /// Each arm's mean rollout return (None where no rollout followed it).
    pub arm_returns: Vec<Option<f64>>,
}

impl StepSignals {
    /// The signals of a report at `step`.
    pub fn of(step: usize, r: &StepReport) -> Self {
        Self {
            step,
            p_t: r.p_bc,
            ess: r.effective_sample_size,
            arm_returns: r.arm_mean_returns.clone(),
        }
    }
}

/// The name of arm `k` in signal names (0 is the BC arm).
pub fn arm_signal(k: usize) -> String {
    if k == 0 {
        "arm_return/bc".into()
    } else {
        format!("arm_return/extrinsic_{}", k - 1)
    }
}

impl StepStats {
    /// Adds one planning step's report at `step`.
    pub fn add(&mut self, step: usize, r: &StepReport) {
        self.add_signals(&StepSignals::of(step, r));
    }

    /// Adds one planning step's signals.
    pub fn add_signals(&mut self, s: &StepSignals) {
        let step = s.step;
        let mut put = |name: String, v: f64| {
            if v.is_finite() {
                self.signals.entry(name).or_default().add(step, v);
            }
        };
        put("p_t".into(), s.p_t);
        put("ess".into(), s.ess);
        for (k, m) in s.arm_returns.iter().enumerate() {
            if let Some(m) = m {
                put(arm_signal(k), *m);
            }
        }
    }

    /// Adds another's moments, signal by signal.
    pub fn merge(&mut self, o: &Self) {
        for (k, m) in &o.signals {
            self.signals.entry(k.clone()).or_default().merge(m);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_merge_to_the_moments_of_all_values() {
        let (mut a, mut b, mut all) = (Moments::default(), Moments::default(), Moments::default());
        for (s, v) in [(0, 1.0), (1, 2.0), (0, 3.0)] {
            a.add(s, v);
            all.add(s, v);
        }
        for (s, v) in [(0, 5.0), (2, 4.0)] {
            b.add(s, v);
            all.add(s, v);
        }
        a.merge(&b);
        assert_eq!(a, all);
        let ms = a.mean_std();
        assert_eq!(ms[0].0, 0);
        assert!((ms[0].1 - 3.0).abs() < 1e-12);
        let sd = ((1.0f64 + 9.0 + 25.0) / 3.0 - 9.0).sqrt();
        assert!((ms[0].2 - sd).abs() < 1e-12);
        assert_eq!(ms.iter().map(|m| m.0).collect::<Vec<_>>(), [0, 1, 2]);
    }
}
