//! Gaussian Thompson sampling over the planner's arms (the BC policy and each extrinsic
//! policy), with the batched Welford update of the paper's Eq. (2).

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Running statistics of one arm's rollout returns: count, mean and M2 (sum of squared
/// deviations), updated in batches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ArmStats {
    /// Returns seen.
    pub count: u64,
    /// Their mean.
    pub mean: f64,
    /// Sum of squared deviations from the mean.
    pub m2: f64,
}

impl ArmStats {
    /// Eq. (2): merges a batch of returns (Chan et al.'s parallel form of Welford's update,
    /// which is exact for any batch size).
    pub fn update(&mut self, batch: &[f64]) {
        let n_b = batch.len() as u64;
        if n_b == 0 {
            return;
        }
        let nb = n_b as f64;
        let mean_b = batch.iter().sum::<f64>() / nb;
        let m2_b: f64 = batch.iter().map(|r| (r - mean_b).powi(2)).sum();
        let n_a = self.count as f64;
        let n = n_a + nb;
        let delta = mean_b - self.mean;
        self.mean += delta * nb / n;
        self.m2 += m2_b + delta * delta * n_a * nb / n;
        self.count += n_b;
    }

    /// Sample standard deviation, defined from two returns on.
    pub fn std(&self) -> Option<f64> {
        (self.count >= 2).then(|| (self.m2 / (self.count - 1) as f64).max(0.0).sqrt())
    }
}

/// The statistics of every arm for one episode (reset at each episode start).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bandit {
    /// One entry per arm; arm 0 is the BC policy.
    pub arms: Vec<ArmStats>,
    /// Standard deviation of the prior an arm with fewer than two returns is drawn from:
    /// `x ~ N(0, prior_std^2)`. Wide enough that such an arm wins about half of the draws
    /// against any informed arm, so every arm is explored at the first steps.
    pub prior_std: f64,
}

impl Bandit {
    /// `arms` arms with no data.
    pub fn new(arms: usize, prior_std: f64) -> Self {
        Self {
            arms: vec![ArmStats::default(); arms],
            prior_std,
        }
    }

    /// One Thompson draw: the arm whose sampled return is largest (ties to the lower index,
    /// so to the BC arm).
    pub fn choose<R: Rng>(&self, rng: &mut R) -> usize {
        let mut best = (0, f64::NEG_INFINITY);
        for (k, a) in self.arms.iter().enumerate() {
            let z: f64 = StandardNormal.sample(rng);
            let x = match a.std() {
                Some(s) if a.mean.is_finite() => a.mean + s * z,
                _ => self.prior_std * z,
            };
            if x > best.1 {
                best = (k, x);
            }
        }
        best.0
    }

    /// How many of a step's `n` rollouts a floor of `floor` rollouts an arm reserves:
    /// `min(floor, (n - 1) / arms)` for every arm, so that one rollout at least is drawn (the
    /// plan is made from the drawn ones).
    pub fn reserved(&self, n: usize, floor: usize) -> usize {
        let arms = self.arms.len().max(1);
        floor.min(n.saturating_sub(1) / arms) * arms
    }

    /// The arm of each of a step's `n` rollouts: the first `reserved` ([`Self::reserved`]) go
    /// to every arm in turn, then one Thompson draw ([`Self::choose`]) for each of the rest.
    /// `reserved = 0` is the paper's sampling, draw for draw. The caller keeps `reserved`, to
    /// tell the probes from the drawn rollouts later in the step.
    pub fn assign<R: Rng>(&self, n: usize, reserved: usize, rng: &mut R) -> Vec<usize> {
        let arms = self.arms.len().max(1);
        (0..n)
            .map(|i| {
                if i < reserved {
                    i % arms
                } else {
                    self.choose(rng)
                }
            })
            .collect()
    }

    /// `P(x_0 >= x_k)` for the BC arm against arm `k`, from their Gaussians; `None` until both
    /// have a variance.
    pub fn p_first_ge(&self, k: usize) -> Option<f64> {
        let (a, b) = (&self.arms[0], &self.arms[k]);
        let (sa, sb) = (a.std()?, b.std()?);
        let s = (sa * sa + sb * sb).sqrt();
        if s == 0.0 {
            return Some(if a.mean >= b.mean { 1.0 } else { 0.0 });
        }
        Some(normal_cdf((a.mean - b.mean) / s))
    }
}

/// The standard normal CDF.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::Normal;
    use rand_pcg::Pcg64Mcg;

    fn normal(mean: f64, std: f64) -> Normal<f64> {
        Normal::new(mean, std).expect("valid normal")
    }

    #[test]
    fn batched_welford_equals_the_naive_mean_and_variance() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let all: Vec<f64> = (0..1000)
            .map(|_| normal(3.0, 2.0).sample(&mut rng))
            .collect();
        let mut s = ArmStats::default();
        let mut at = 0;
        for size in [1usize, 7, 100, 2, 390, 500] {
            s.update(&all[at..at + size]);
            at += size;
        }
        assert_eq!(s.count, 1000);
        let mean = all.iter().sum::<f64>() / 1000.0;
        let var = all.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 999.0;
        assert!((s.mean - mean).abs() < 1e-12);
        assert!((s.std().expect("std").powi(2) - var).abs() < 1e-9);
        assert_eq!(
            ArmStats {
                count: 1,
                mean: 1.0,
                m2: 0.0
            }
            .std(),
            None
        );
    }

    /// Two arms whose returns are N(1, 0.1^2) and N(0, 0.1^2): the draws separate and p_t
    /// (the fraction of rollouts on arm 0) goes to 1 or 0 as the better arm is 0 or 1. The
    /// bandit samples returns, not their mean, so with overlapping returns p_t settles at
    /// P(x_0 >= x_1) instead; that case is checked too.
    fn run(better: usize, std: f64, steps: usize) -> (f64, Bandit) {
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mut b = Bandit::new(2, 1e6);
        let mut late = Vec::new();
        for t in 0..steps {
            let mut returns = [Vec::new(), Vec::new()];
            let mut bc = 0;
            for _ in 0..100 {
                let k = b.choose(&mut rng);
                let mean = if k == better { 1.0 } else { 0.0 };
                returns[k].push(normal(mean, std).sample(&mut rng));
                bc += usize::from(k == 0);
            }
            for (k, r) in returns.iter().enumerate() {
                b.arms[k].update(r);
            }
            if t >= steps / 2 {
                late.push(bc as f64 / 100.0);
            }
        }
        (late.iter().sum::<f64>() / late.len() as f64, b)
    }

    #[test]
    fn thompson_sampling_converges_to_the_better_arm() {
        let (p_t, b) = run(0, 0.1, 50);
        assert!(p_t > 0.98, "BC better: p_t = {p_t}");
        assert!(b.p_first_ge(1).expect("p") > 0.99);
        let (p_t, b) = run(1, 0.1, 50);
        assert!(p_t < 0.02, "extrinsic better: p_t = {p_t}");
        assert!(b.p_first_ge(1).expect("p") < 0.01);
        let (p_t, b) = run(0, 1.0, 50);
        let p = b.p_first_ge(1).expect("p");
        assert!((p - normal_cdf(1.0 / 2f64.sqrt())).abs() < 0.05, "{p}");
        assert!((p_t - p).abs() < 0.05, "p_t {p_t} vs P(x_b >= x_c) {p}");
    }

    /// The case the floor is for (hopper-medium-replay at K_Q 3): the BC arm's returns are
    /// narrow and 30 below the extrinsic arm's, so no draw picks it; a floor keeps `floor`
    /// rollouts on every arm, at most (N - 1) / arms, and floor 0 draws exactly as `choose` does.
    #[test]
    fn the_floor_keeps_a_starved_arm_in_the_rollouts() {
        let mut b = Bandit::new(2, 1e6);
        b.arms[0].update(&[193.0, 196.0, 199.0]);
        b.arms[1].update(&[223.0, 226.0, 229.0]);
        let on_bc = |arms: &[usize]| arms.iter().filter(|&&k| k == 0).count();
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        assert_eq!(
            on_bc(&b.assign(100, b.reserved(100, 0), &mut rng)),
            0,
            "starved without a floor"
        );
        let floored = b.assign(100, b.reserved(100, 5), &mut rng);
        assert_eq!((floored.len(), on_bc(&floored)), (100, 5));
        assert_eq!(&floored[..10], &[0, 1, 0, 1, 0, 1, 0, 1, 0, 1]);
        let mut three = Bandit::new(3, 1e6);
        three.arms[2].update(&[1.0, 2.0]);
        let capped = three.assign(7, three.reserved(7, 5), &mut rng);
        assert_eq!(
            &capped[..6],
            &[0, 1, 2, 0, 1, 2],
            "at most (N - 1) / arms = 2 each"
        );
        let reserved = (three.reserved(7, 5), b.reserved(100, 5), b.reserved(100, 0));
        assert_eq!(reserved, (6, 10, 0));
        let few = (
            b.reserved(4, 5),
            b.reserved(2, 5),
            b.reserved(1, 5),
            b.reserved(0, 5),
        );
        assert_eq!(few, (2, 0, 0, 0), "one rollout at least is left to draw");
        let (mut r1, mut r2) = (Pcg64Mcg::seed_from_u64(9), Pcg64Mcg::seed_from_u64(9));
        let drawn: Vec<usize> = (0..50).map(|_| three.choose(&mut r1)).collect();
        assert_eq!(three.assign(50, three.reserved(50, 0), &mut r2), drawn);
    }

    #[test]
    fn uninformed_arms_are_explored() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let mut b = Bandit::new(2, 1e6);
        b.arms[0].update(&[5.0, 6.0, 7.0]);
        let picks = (0..1000).filter(|_| b.choose(&mut rng) == 1).count();
        assert!((300..700).contains(&picks), "{picks}");
        assert_eq!(normal_cdf(0.0), 0.5);
    }
}
