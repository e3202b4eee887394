//! Principal component analysis of visited states (Fig. 4a/4b: latent and observation space),
//! by the SVD of the centred data matrix (nalgebra).

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// The leading principal axes of a set of rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pca {
    /// Column means.
    pub mean: Vec<f64>,
    /// Unit axes, strongest first (each of the data's width).
    pub components: Vec<Vec<f64>>,
    /// Variance along each axis.
    pub explained_variance: Vec<f64>,
}

impl Pca {
    /// The `k` leading axes of `n = rows.len() / d` rows of width `d` (fewer when the data has
    /// fewer rows or columns).
    pub fn fit(rows: &[f32], d: usize, k: usize) -> Self {
        let n = rows.len() / d.max(1);
        let mut mean = vec![0.0; d];
        for r in rows.chunks(d) {
            for (m, &v) in mean.iter_mut().zip(r) {
                *m += v as f64 / n.max(1) as f64;
            }
        }
        if n == 0 {
            return Self {
                mean,
                components: Vec::new(),
                explained_variance: Vec::new(),
            };
        }
        let x = DMatrix::from_fn(n, d, |i, j| rows[i * d + j] as f64 - mean[j]);
        let svd = x.svd(false, true);
        let v_t = svd.v_t.unwrap_or_else(|| DMatrix::zeros(0, d));
        // nalgebra does not sort singular values: order the axes by them.
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        order.truncate(k.min(v_t.nrows()));
        Self {
            components: order
                .iter()
                .map(|&i| v_t.row(i).iter().copied().collect())
                .collect(),
            explained_variance: order
                .iter()
                .map(|&i| svd.singular_values[i].powi(2) / (n.max(2) - 1) as f64)
                .collect(),
            mean,
        }
    }

    /// Coordinates of rows on the axes (n x axes, row-major).
    pub fn project(&self, rows: &[f32], d: usize) -> Vec<f32> {
        rows.chunks(d.max(1))
            .flat_map(|r| {
                self.components.iter().map(move |c| {
                    c.iter()
                        .zip(r)
                        .zip(&self.mean)
                        .map(|((w, &v), m)| w * (v as f64 - m))
                        .sum::<f64>() as f32
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_axis_follows_the_largest_spread() {
        // Points along (1, 1) with a little spread along (1, -1).
        let rows: Vec<f32> = (0..200)
            .flat_map(|i| {
                let t = i as f32 / 20.0 - 5.0;
                let e = if i % 2 == 0 { 0.1 } else { -0.1 };
                [t + e + 3.0, t - e - 1.0]
            })
            .collect();
        let p = Pca::fit(&rows, 2, 2);
        let c = &p.components[0];
        assert!(
            (c[0].abs() - c[1].abs()).abs() < 1e-3 && c[0] * c[1] > 0.0,
            "{c:?}"
        );
        assert!(p.explained_variance[0] > 100.0 * p.explained_variance[1]);
        let xy = p.project(&rows, 2);
        assert_eq!(xy.len(), 400);
        let mean0: f32 = xy.iter().step_by(2).sum::<f32>() / 200.0;
        assert!(mean0.abs() < 1e-3, "centred");
    }
}
