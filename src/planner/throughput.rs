//! The planning step's speed: the latent (L-MBOP-E) and observation-space (MBOP-E) planners at
//! hopper's sizes with random weights (speed does not depend on them), over rollout counts,
//! horizons, head counts and threads, with the FLOPs counted by the networks, the fraction of
//! the machine's practical GEMM peak, and the process's memory (`lmbope bench plan`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use serde::Serialize;

use super::arms::{GaussianArm, SacArm};
use super::{ArmPolicy, DynamicsModel, PlanSizes, Planner, PlannerConfig};
use crate::dataset::ColumnStats;
use crate::model::inference::{LatentModel, ObservationModel};
use crate::nn::{DenseMlp, ShapeError};
use crate::task::TerminationRule;

/// What to time.
#[derive(Debug, Clone)]
pub struct PlanBench {
    /// Rollout counts N.
    pub rollouts: Vec<usize>,
    /// Horizons H.
    pub horizons: Vec<usize>,
    /// Thread counts.
    pub threads: Vec<usize>,
    /// Dynamics heads K of both models.
    pub heads: Vec<usize>,
    /// Planning steps timed per cell (after one warm-up step).
    pub steps: usize,
}

/// One timed cell.
#[derive(Debug, Clone, Serialize)]
pub struct PlanFigure {
    /// The planner.
    pub model: String,
    /// Dynamics heads.
    pub heads: usize,
    /// The model's state size.
    pub state_dim: usize,
    /// N.
    pub rollouts: usize,
    /// H.
    pub horizon: usize,
    /// BC proposal candidates.
    pub k_q: usize,
    /// Threads.
    pub threads: usize,
    /// Milliseconds per planning step.
    pub ms_per_step: f64,
    /// Planning steps per second.
    pub hz: f64,
    /// Network MFLOP per step.
    pub mflop_per_step: f64,
    /// GFLOP/s achieved.
    pub gflop_per_sec: f64,
    /// GFLOP/s over the practical GEMM peak at the same threads.
    pub fraction_of_gemm_peak: f64,
    /// The planner's buffer estimate ([`PlannerConfig::buffer_bytes`]), MiB.
    pub estimated_buffer_mb: f64,
    /// The process's resident memory when the cell started, MiB (None without /proc).
    pub rss_before_mb: Option<f64>,
    /// The process's peak resident memory during the cell, MiB: the peak is reset at the
    /// cell's start through /proc/self/clear_refs (None where Linux does not offer it).
    pub peak_rss_mb: Option<f64>,
}

/// The practical GEMM peak at a thread count.
#[derive(Debug, Clone, Serialize)]
pub struct GemmPeak {
    /// Threads.
    pub threads: usize,
    /// GFLOP/s of a 256x256 layer on 256 rows per thread, the best of five rounds.
    pub gemm_gflop_per_sec: f64,
}

/// Errors of the planning benchmark.
#[derive(Debug, thiserror::Error)]
pub enum PlanBenchError {
    /// A thread pool could not be built.
    #[error("thread pool: {0}")]
    Pool(String),
    /// A network or the planner refused its inputs' sizes.
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

/// Hopper's sizes, the latent size of the presets, and K_Q of the -E presets' measurement.
const OBS: usize = 11;
const ACT: usize = 3;
const LATENT: usize = 9;
const K_Q: usize = 10;
const HIDDEN: usize = 256;

/// A `/proc/self/status` field in MiB (`VmRSS`, `VmHWM`).
pub fn proc_status_mb(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resets the process's peak resident memory to its current value (Linux >= 4.0).
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, PlanBenchError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| PlanBenchError::Pool(e.to_string()))
}

/// The practical peak: a 256x256 layer on 256 rows per thread (inputs, weights and outputs
/// stay in cache), the best of five rounds. The machine's clock is not visible from inside its
/// VM, so no theoretical peak is claimed.
pub fn gemm_peak(threads: usize) -> Result<GemmPeak, PlanBenchError> {
    let pool = pool(threads)?;
    let layer = DenseMlp::random(&[HIDDEN, HIDDEN], 99);
    let rows = 256 * threads;
    let x = crate::nn::Rows::repeated(&[0.5f32; HIDDEN], rows);
    let reps = 400 / threads.max(1);
    let mut best = 0.0f64;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(pool.install(|| layer.forward_par(&x, true)))?;
        }
        let flop = 2.0 * (rows * HIDDEN * HIDDEN * reps) as f64;
        best = best.max(flop / t.elapsed().as_secs_f64() / 1e9);
    }
    Ok(GemmPeak {
        threads,
        gemm_gflop_per_sec: best,
    })
}

/// The benchmark's networks, each counting its multiply-adds into one counter.
struct BenchNets {
    counter: Arc<AtomicU64>,
}

impl BenchNets {
    fn net(&self, dims: &[usize], seed: u64) -> DenseMlp {
        let mut m = DenseMlp::random(dims, seed);
        m.counter = Some(self.counter.clone());
        m
    }

    fn stats(d: usize) -> ColumnStats {
        ColumnStats {
            mean: vec![0.0; d],
            std: vec![1.0; d],
        }
    }

    /// K heads with each rollout's reward the mean over them (the planner's default), so the
    /// cost of an ensemble is measured as the planners pay it.
    fn latent_model(&self, k: usize) -> LatentModel {
        let h = HIDDEN;
        LatentModel {
            obs_stats: Self::stats(OBS),
            reward_stats: Self::stats(1),
            encoder: self.net(&[OBS, h, h, LATENT], 1),
            decoder: self.net(&[LATENT, h, h, OBS], 2),
            heads: (0..k)
                .map(|i| self.net(&[LATENT + ACT, h, h, LATENT + 1], 3 + 10 * i as u64))
                .collect(),
            residual: false,
            with_disagreement: false,
            mean_reward_over_heads: k > 1,
            parallel: true,
        }
    }

    fn obs_model(&self, k: usize) -> ObservationModel {
        let h = HIDDEN;
        ObservationModel {
            obs_stats: Self::stats(OBS),
            delta_stats: Self::stats(OBS),
            reward_stats: Self::stats(1),
            heads: (0..k)
                .map(|i| self.net(&[OBS + ACT, h, h, OBS + 1], 4 + 10 * i as u64))
                .collect(),
            with_disagreement: false,
            mean_reward_over_heads: k > 1,
            parallel: true,
        }
    }

    fn bc(&self, input: usize, uses_prev: bool, reads_obs: bool, seed: u64) -> GaussianArm {
        let h = HIDDEN;
        GaussianArm {
            policies: vec![self.net(
                &[input + if uses_prev { ACT } else { 0 }, h, h, 2 * ACT],
                seed,
            )],
            critic: Some(self.net(&[input + ACT, h, h, 1], seed + 100)),
            k_q: K_Q,
            sigma_m: 1.0,
            value_samples: K_Q,
            uses_prev_action: uses_prev,
            reads_observations: reads_obs,
            low: vec![-1.0; ACT],
            high: vec![1.0; ACT],
            parallel: true,
        }
    }

    fn sac_arm(&self, critic_in: usize, seed: u64) -> SacArm {
        let h = HIDDEN;
        let mut arm = SacArm {
            trunk: self.net(&[OBS, h, h], seed),
            heads: self.net(&[h, 2 * ACT], seed + 1),
            log_std_range: (-20.0, 2.0),
            critic: Some(self.net(&[critic_in + ACT, h, h, 1], seed + 2)),
            value_samples: K_Q,
            parallel: true,
        };
        arm.trunk.layers.truncate(2);
        arm
    }
}

/// Times every cell of `bench`, telling `on_figure` each one with the GEMM peak at its
/// threads as it ends. Returns the peaks and the figures.
pub fn measure_planning(
    bench: &PlanBench,
    on_figure: &mut dyn FnMut(&PlanFigure, f64),
) -> Result<(Vec<GemmPeak>, Vec<PlanFigure>), PlanBenchError> {
    let nets = BenchNets {
        counter: Arc::new(AtomicU64::new(0)),
    };
    let (bc_latent, bc_obs) = (
        nets.bc(LATENT, false, false, 10),
        nets.bc(OBS, true, true, 20),
    );
    let (ext_latent, ext_obs) = (nets.sac_arm(LATENT, 30), nets.sac_arm(OBS, 40));
    let peaks: Vec<GemmPeak> = bench
        .threads
        .iter()
        .map(|&t| gemm_peak(t))
        .collect::<Result<_, _>>()?;
    /// A timed planner: its name, model and arms.
    type Timed<'a> = (String, Box<dyn DynamicsModel>, [&'a dyn ArmPolicy; 2]);
    let models: Vec<Timed<'_>> = bench
        .heads
        .iter()
        .flat_map(|&k| {
            [
                (
                    format!("latent (L-MBOP-E) K={k}"),
                    Box::new(nets.latent_model(k)) as Box<dyn DynamicsModel>,
                    [&bc_latent as &dyn ArmPolicy, &ext_latent],
                ),
                (
                    format!("observation (MBOP-E) K={k}"),
                    Box::new(nets.obs_model(k)),
                    [&bc_obs, &ext_obs],
                ),
            ]
        })
        .collect();
    let mut figures = Vec::new();
    for (name, model, arms) in &models {
        for &n in &bench.rollouts {
            for &hz in &bench.horizons {
                for peak in &peaks {
                    let cfg = PlannerConfig {
                        rollouts: n,
                        horizon: hz,
                        ..Default::default()
                    };
                    let cell = Cell {
                        name,
                        model: model.as_ref(),
                        arms,
                        cfg,
                        threads: peak.threads,
                    };
                    let fig = cell.time(&nets.counter, bench.steps, peak.gemm_gflop_per_sec)?;
                    on_figure(&fig, peak.gemm_gflop_per_sec);
                    figures.push(fig);
                }
            }
        }
    }
    Ok((peaks, figures))
}

/// One planner at one setting.
struct Cell<'a> {
    name: &'a str,
    model: &'a dyn DynamicsModel,
    arms: &'a [&'a dyn ArmPolicy; 2],
    cfg: PlannerConfig,
    threads: usize,
}

impl Cell<'_> {
    /// Times `steps` planning steps after a warm-up one.
    fn time(
        &self,
        counter: &AtomicU64,
        steps: usize,
        peak_gflops: f64,
    ) -> Result<PlanFigure, PlanBenchError> {
        let pool = pool(self.threads)?;
        let planner = Planner {
            cfg: self.cfg.clone(),
            model: self.model,
            arms: self.arms.to_vec(),
            termination: TerminationRule::Hopper,
            reward_override: None,
        };
        let mut state = planner.start_episode(0);
        let o = vec![0.1f32; OBS];
        let rss_before_mb = proc_status_mb("VmRSS:");
        let can_reset = reset_peak_rss();
        pool.install(|| planner.plan(&o, &mut state))?;
        counter.store(0, Ordering::Relaxed);
        let t = Instant::now();
        for _ in 0..steps {
            std::hint::black_box(pool.install(|| planner.plan(&o, &mut state)))?;
        }
        let secs = t.elapsed().as_secs_f64() / steps.max(1) as f64;
        let peak_rss_mb = can_reset.then(|| proc_status_mb("VmHWM:")).flatten();
        let sizes = PlanSizes {
            state_dim: self.model.state_dim(),
            obs_dim: OBS,
            act_dim: ACT,
            widest_layer: HIDDEN,
            rows_per_rollout: K_Q,
        };
        let estimated_buffer_mb =
            planner.cfg.buffer_bytes(&sizes) as f64 * self.threads as f64 / (1 << 20) as f64;
        let flop = 2.0 * counter.load(Ordering::Relaxed) as f64 / steps.max(1) as f64;
        let gflops = flop / secs / 1e9;
        Ok(PlanFigure {
            model: self.name.to_string(),
            heads: self.model.heads(),
            state_dim: self.model.state_dim(),
            rollouts: self.cfg.rollouts,
            horizon: self.cfg.horizon,
            k_q: K_Q,
            threads: self.threads,
            ms_per_step: secs * 1e3,
            hz: 1.0 / secs,
            mflop_per_step: flop / 1e6,
            gflop_per_sec: gflops,
            fraction_of_gemm_peak: gflops / peak_gflops,
            estimated_buffer_mb,
            rss_before_mb,
            peak_rss_mb,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny benchmark runs every cell and counts the networks' work.
    #[test]
    fn every_cell_is_timed_and_its_work_counted() {
        let bench = PlanBench {
            rollouts: vec![4],
            horizons: vec![2, 3],
            threads: vec![1],
            heads: vec![1, 2],
            steps: 1,
        };
        let mut seen = 0;
        let (peaks, figures) = measure_planning(&bench, &mut |_, _| seen += 1).expect("times");
        assert_eq!((peaks.len(), figures.len(), seen), (1, 8, 8));
        assert!(
            figures
                .iter()
                .all(|f| f.mflop_per_step > 0.0 && f.ms_per_step > 0.0)
        );
        // More heads cost more in the same model at the same setting.
        let cost = |name: &str, h: usize| {
            figures
                .iter()
                .find(|f| f.model == name && f.horizon == h)
                .map(|f| f.mflop_per_step)
                .expect("cell")
        };
        assert!(
            cost("observation (MBOP-E) K=2", 3) > cost("observation (MBOP-E) K=1", 3),
            "{figures:?}"
        );
    }
}
