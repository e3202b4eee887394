//! MPPI's trajectory average: `T'_h = sum_n w_n A[n,h]`, `w_n ∝ exp(kappa (R_n - max R))`.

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
    fn plan_is_the_weighted_average() {
        let w = [0.25, 0.75];
        let a = [1.0f32, 2.0, 3.0, 4.0];
        assert_eq!(weighted_plan(&w, &a, 2), vec![2.5, 3.5]);
    }
}
