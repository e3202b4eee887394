//! MPPI's trajectory average: `T'_h = sum_n w_n A[n,h]`, `w_n ∝ exp(kappa (R_n - max R))`.
//!
//! The paper applies kappa to returns in the reward's units, so one kappa means a different
//! temperature on every task and at every state (hopper's returns spread by a few units
//! across rollouts: kappa = 0.1 gave uniform weights). [`ReturnScale::Spread`] divides the
//! returns by their standard deviation across the step's rollouts first (as TD-MPC2 keeps its
//! planner's values on a scale free of the reward's units): for roughly normal returns the
//! effective sample size is then about `N exp(-kappa^2)`, on any task.

use serde::{Deserialize, Serialize};

/// The scale MPPI's kappa is applied on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ReturnScale {
    /// Returns in reward units, as the paper writes it.
    Raw,
    /// Returns divided by their standard deviation across the step's finite returns.
    Spread,
}

impl std::str::FromStr for ReturnScale {
    type Err = String;

    /// `spread` or `raw`, as the config files spell them.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "spread" => Ok(Self::Spread),
            "raw" => Ok(Self::Raw),
            other => Err(format!("'{other}': expected spread or raw")),
        }
    }
}

/// `returns` on `scale`: unchanged for [`ReturnScale::Raw`]; for [`ReturnScale::Spread`],
/// finite returns divided by the standard deviation of the finite ones (all equal: zeros, so
/// the weights are uniform), non-finite ones kept as they are.
pub fn scaled_returns(returns: &[f64], scale: ReturnScale) -> Vec<f64> {
    match scale {
        ReturnScale::Raw => returns.to_vec(),
        ReturnScale::Spread => {
            let finite: Vec<f64> = returns.iter().copied().filter(|r| r.is_finite()).collect();
            let n = finite.len().max(1) as f64;
            let mean = finite.iter().sum::<f64>() / n;
            let std = (finite.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
            returns
                .iter()
                .map(|&r| match r.is_finite() {
                    true if std > 0.0 && std.is_finite() => (r - mean) / std,
                    true => 0.0,
                    false => r,
                })
                .collect()
        }
    }
}

/// Normalised MPPI weights of `returns`. Never NaN: non-finite returns get weight 0 (a `+inf`
/// return takes all the weight, shared among all such), and when no return is finite the
/// weights are uniform.
pub fn mppi_weights(returns: &[f64], kappa: f64) -> Vec<f64> {
    let n = returns.len();
    if n == 0 {
        return Vec::new();
    }
    let pos_inf: Vec<bool> = returns.iter().map(|r| *r == f64::INFINITY).collect();
    if pos_inf.iter().any(|&p| p) {
        let k = pos_inf.iter().filter(|&&p| p).count() as f64;
        return pos_inf
            .iter()
            .map(|&p| if p { 1.0 / k } else { 0.0 })
            .collect();
    }
    let max = returns
        .iter()
        .copied()
        .filter(|r| r.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return vec![1.0 / n as f64; n];
    }
    let mut w: Vec<f64> = returns
        .iter()
        .map(|&r| {
            if r.is_finite() {
                (kappa * (r - max)).exp()
            } else {
                0.0
            }
        })
        .map(|x| if x.is_finite() { x } else { 0.0 })
        .collect();
    let sum: f64 = w.iter().sum();
    if sum.is_nan() || sum <= 0.0 || !sum.is_finite() {
        // kappa * (r - max) is 0 at the maximum, so this needs kappa = NaN or inf * 0.
        let best = returns.iter().position(|&r| r == max).unwrap_or(0);
        w.iter_mut()
            .enumerate()
            .for_each(|(i, x)| *x = if i == best { 1.0 } else { 0.0 });
        return w;
    }
    w.iter_mut().for_each(|x| *x /= sum);
    w
}

/// Effective sample size `1 / sum w^2` of normalised weights.
pub fn effective_sample_size(w: &[f64]) -> f64 {
    let s: f64 = w.iter().map(|x| x * x).sum();
    if s > 0.0 { 1.0 / s } else { 0.0 }
}

/// `sum_n w_n A[n, :]` over action sequences stored as N x (H * act_dim), row-major.
pub fn weighted_plan(w: &[f64], actions: &[f32], row_len: usize) -> Vec<f32> {
    let mut out = vec![0.0f64; row_len];
    for (n, &wn) in w.iter().enumerate() {
        if wn == 0.0 {
            continue;
        }
        for (o, &a) in out.iter_mut().zip(&actions[n * row_len..(n + 1) * row_len]) {
            *o += wn * a as f64;
        }
    }
    out.into_iter().map(|x| x as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(w: &[f64]) {
        assert!(w.iter().all(|x| x.is_finite() && *x >= 0.0), "{w:?}");
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{w:?}");
    }

    /// The command line's spelling is the config files' (serde's), and nothing else passes.
    #[test]
    fn return_scales_parse_as_the_config_spells_them() {
        for s in [ReturnScale::Raw, ReturnScale::Spread] {
            let word = serde_json::to_value(s).expect("json");
            let word = word.as_str().expect("a string");
            assert_eq!(word.parse::<ReturnScale>(), Ok(s));
        }
        let e = "log".parse::<ReturnScale>().expect_err("unknown");
        assert!(e.contains("spread or raw"), "{e}");
    }

    #[test]
    fn weights_never_nan() {
        for returns in [
            vec![1e30, -1e30, 0.0],
            vec![-1e30, -1e30],
            vec![1e30, 1e30],
            vec![5.0, 5.0, 5.0],
            vec![f64::NAN, 1.0],
            vec![f64::NAN, f64::NAN],
            vec![f64::NEG_INFINITY, 2.0],
            vec![f64::INFINITY, 2.0, f64::INFINITY],
        ] {
            for kappa in [0.0, 1.0, 1e6, f64::INFINITY] {
                let w = mppi_weights(&returns, kappa);
                ok(&w);
            }
        }
        let w = mppi_weights(&[5.0, 5.0, 5.0, 5.0], 3.0);
        assert!(w.iter().all(|x| (x - 0.25).abs() < 1e-12));
        assert!((effective_sample_size(&w) - 4.0).abs() < 1e-9);
        let w = mppi_weights(&[1e30, -1e30, 0.0], 1.0);
        assert_eq!(w, vec![1.0, 0.0, 0.0]);
    }

    #[test]
    fn spread_scaling_makes_kappa_free_of_the_reward_units() {
        let base = [3.0, 1.0, -2.0, 0.5, 4.0, -1.0];
        for units in [1e-3, 1.0, 1e4] {
            let r: Vec<f64> = base.iter().map(|x| 100.0 + x * units).collect();
            let w = mppi_weights(&scaled_returns(&r, ReturnScale::Spread), 1.5);
            let w0 = mppi_weights(&scaled_returns(&base, ReturnScale::Spread), 1.5);
            for (a, b) in w.iter().zip(&w0) {
                assert!((a - b).abs() < 1e-9, "{units}: {a} vs {b}");
            }
            ok(&w);
        }
        // Raw returns at small units give near-uniform weights (the defect this fixes).
        let small: Vec<f64> = base.iter().map(|x| x * 0.5).collect();
        let raw = effective_sample_size(&mppi_weights(&small, 0.1));
        let spread = effective_sample_size(&mppi_weights(
            &scaled_returns(&small, ReturnScale::Spread),
            2.0,
        ));
        assert!(raw > 5.9 && spread < 3.0, "raw {raw}, spread {spread}");
        let scaled = scaled_returns(&[2.0, 2.0, f64::NEG_INFINITY], ReturnScale::Spread);
        assert_eq!(scaled, vec![0.0, 0.0, f64::NEG_INFINITY]);
        assert_eq!(
            scaled_returns(&[1.0, f64::NAN], ReturnScale::Raw)[0],
            1.0,
            "raw stays raw"
        );
    }

    #[test]
    fn plan_is_the_weighted_average() {
        let w = [0.25, 0.75];
        let a = [1.0f32, 2.0, 3.0, 4.0];
        assert_eq!(weighted_plan(&w, &a, 2), vec![2.5, 3.5]);
    }
}
