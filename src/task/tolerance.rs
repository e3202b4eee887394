//! dm_control's `rewards.tolerance` (dm_control/utils/rewards.py), for the sigmoids the
//! humanoid and quadruped tasks use.

/// The shape of the fall-off outside the bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sigmoid {
    /// `exp(-0.5 (x s)^2)`, `s = sqrt(-2 ln v)`.
    Gaussian,
    /// `1 - x s` inside `|x s| < 1`, else 0, `s = 1 - v`.
    Linear,
    /// `1 - (x s)^2` inside `|x s| < 1`, else 0, `s = sqrt(1 - v)`.
    Quadratic,
}

/// dm_control's default `value_at_margin`.
pub const DEFAULT_VALUE_AT_MARGIN: f64 = 0.1;

fn sigmoid(x: f64, value_at_1: f64, kind: Sigmoid) -> f64 {
    match kind {
        Sigmoid::Gaussian => {
            let scale = (-2.0 * value_at_1.ln()).sqrt();
            (-0.5 * (x * scale).powi(2)).exp()
        }
        Sigmoid::Linear => {
            let scaled = x * (1.0 - value_at_1);
            if scaled.abs() < 1.0 {
                1.0 - scaled
            } else {
                0.0
            }
        }
        Sigmoid::Quadratic => {
            let scaled = x * (1.0 - value_at_1).sqrt();
            if scaled.abs() < 1.0 {
                1.0 - scaled * scaled
            } else {
                0.0
            }
        }
    }
}

/// 1 inside `[lower, upper]`, falling off with `kind` to `value_at_margin` at distance `margin`.
pub fn tolerance(
    x: f64,
    (lower, upper): (f64, f64),
    margin: f64,
    kind: Sigmoid,
    value_at_margin: f64,
) -> f64 {
    let in_bounds = lower <= x && x <= upper;
    if in_bounds {
        return 1.0;
    }
    if margin == 0.0 {
        return 0.0;
    }
    let d = if x < lower { lower - x } else { x - upper } / margin;
    sigmoid(d, value_at_margin, kind)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_bounds_is_one_and_margin_gives_value_at_margin() {
        assert_eq!(tolerance(0.5, (0.0, 1.0), 1.0, Sigmoid::Gaussian, 0.1), 1.0);
        for kind in [Sigmoid::Gaussian, Sigmoid::Linear, Sigmoid::Quadratic] {
            let v = tolerance(3.0, (0.0, 1.0), 2.0, kind, 0.25);
            assert!((v - 0.25).abs() < 1e-12, "{kind:?}: {v}");
        }
        assert_eq!(tolerance(5.0, (0.0, 1.0), 0.0, Sigmoid::Linear, 0.0), 0.0);
        assert_eq!(tolerance(9.0, (0.0, 1.0), 2.0, Sigmoid::Linear, 0.0), 0.0);
    }
}
