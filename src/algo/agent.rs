//! A trained run loaded for acting: its dynamics model and arms as the planner's inference
//! types, and the policies that act in a task (the planner with its per-episode state, or the
//! BC mean for `bc`).

use std::path::{Path, PathBuf};

use super::checkpoint::{
    Component, RunError, RunManifest, component_path, ensemble_from, latent_from,
};
use super::{Algo, ArmConfig};
use crate::nn::DenseMlp;
use crate::nn::{Rows, ShapeError};
use crate::planner::arms::{DeterministicArm, GaussianArm, SacArm};
use crate::planner::{ArmPolicy, DynamicsModel, Planner, PlannerConfig, PlannerState, StepReport};
use crate::policy::{ExtrinsicPolicy, Policy};
use crate::task::{RewardOverride, TerminationRule};

/// A run directory, loaded.
pub struct LoadedRun {
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// What it is.
    pub manifest: RunManifest,
    /// The dynamics model (None for `bc`).
    pub model: Option<Box<dyn DynamicsModel>>,
    /// The arms, BC first (empty for `bc`).
    pub arms: Vec<Box<dyn ArmPolicy>>,
    /// The BC network: (mu, log sigma) of the action.
    pub bc: DenseMlp,
    /// The extrinsic policies.
    pub extrinsic: Vec<ExtrinsicPolicy>,
    /// The arm settings the arms were built with (the run's, or those given at loading).
    pub arm_config: ArmConfig,
}

impl LoadedRun {
    /// Loads `dir`, checking every file against its manifest.
    pub fn load(dir: &Path) -> Result<Self, RunError> {
        Self::load_with_arms(dir, None)
    }

    /// [`Self::load`] with other arm settings (K_Q, sigma_M, value samples) than the run's:
    /// they act at planning time only, so sweeps need no retraining.
    pub fn load_with_arms(dir: &Path, arms_cfg: Option<&ArmConfig>) -> Result<Self, RunError> {
        Self::load_inner(dir, arms_cfg, false)
    }

    /// [`Self::load`] with the dynamics model computing ensemble disagreement at every step
    /// (planning computes it only when MOPP prunes by it: it runs every head on every row).
    pub fn load_measuring_disagreement(dir: &Path) -> Result<Self, RunError> {
        Self::load_inner(dir, None, true)
    }

    fn load_inner(
        dir: &Path,
        arms_cfg: Option<&ArmConfig>,
        always_disagreement: bool,
    ) -> Result<Self, RunError> {
        if let Some(a) = arms_cfg {
            let mut c = crate::validation::Checker::new();
            c.section("arms", a);
            c.finish().map_err(|e| RunError::Named(e.to_string()))?;
        }
        let m = RunManifest::read(dir)?;
        let read = |name: &str| Component::read(dir, name, &m);
        let file = |name: &str| component_path(dir, name);
        let cfg = &m.config;
        let arm_cfg = arms_cfg.unwrap_or(&cfg.arms);
        let bc_component = read("bc")?;
        // Head 0 is the BC policy itself (what `bc` acts with); the planners' arm proposes
        // from every head.
        let bc_heads = (0..cfg.bc_head_count())
            .map(|h| bc_component.net(&file("bc"), &super::checkpoint::bc_head_prefix(h)))
            .collect::<Result<Vec<_>, _>>()?;
        let bc = bc_heads[0].clone();
        let mut extrinsic = Vec::new();
        for k in 0..m.extrinsic.len() {
            let p = dir.join(format!("extrinsic_{k}.safetensors"));
            extrinsic.push(ExtrinsicPolicy::load(&p)?);
        }
        let spec_bounds = (vec![-1.0f32; m.act_dim], vec![1.0f32; m.act_dim]);
        let (low, high) = match crate::task::spec(&m.task) {
            Ok(s) => (
                s.action_low.iter().map(|&v| v as f32).collect(),
                s.action_high.iter().map(|&v| v as f32).collect(),
            ),
            Err(_) => spec_bounds,
        };
        let disagreement = always_disagreement || cfg.planner.prunes();
        let model: Option<Box<dyn DynamicsModel>> = if m.algo.latent() {
            let mut l = latent_from(&read("latent")?, &file("latent"))?;
            l.with_disagreement = disagreement && l.heads.len() > 1;
            l.mean_reward_over_heads = cfg.planner.mean_reward_over_heads;
            Some(Box::new(l))
        } else if m.algo.observation_model() {
            let mut o = ensemble_from(&read("dynamics")?, &file("dynamics"))?;
            o.with_disagreement = disagreement && o.heads.len() > 1;
            o.mean_reward_over_heads = cfg.planner.mean_reward_over_heads;
            Some(Box::new(o))
        } else {
            None
        };
        let mut arms: Vec<Box<dyn ArmPolicy>> = Vec::new();
        if m.algo != Algo::Bc {
            let critic_name = m.algo.bc_critic_stage(cfg);
            let critic = read(critic_name)?.net(&file(critic_name), "q")?;
            arms.push(Box::new(GaussianArm {
                policies: bc_heads,
                critic: Some(critic),
                k_q: arm_cfg.k_q,
                sigma_m: arm_cfg.sigma_m as f32,
                value_samples: arm_cfg.value_samples,
                uses_prev_action: m.algo.bc_reads_previous_action(cfg),
                reads_observations: !m.algo.latent(),
                low: low.clone(),
                high: high.clone(),
                parallel: false,
            }));
            for (k, actor) in extrinsic.iter().enumerate() {
                let name = format!("q_c_{k}");
                let q = read(&name)?.net(&file(&name), "q")?;
                match actor {
                    ExtrinsicPolicy::Sac(a) => {
                        let arm =
                            SacArm::from_actor(a, Some(q), arm_cfg.value_samples).map_err(|d| {
                                RunError::Mismatch {
                                    file: dir
                                        .join(format!("extrinsic_{k}.safetensors"))
                                        .display()
                                        .to_string(),
                                    detail: d.to_string(),
                                }
                            })?;
                        arms.push(Box::new(arm));
                    }
                    ExtrinsicPolicy::Mlp(p) => arms.push(Box::new(DeterministicArm {
                        policy: p.clone(),
                        critic: Some(q),
                    })),
                }
            }
        }
        let arm_config = arm_cfg.clone();
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest: m,
            model,
            arms,
            bc,
            extrinsic,
            arm_config,
        })
    }

    /// The run's critics by stage name: the BC arm's (`value` for MBOP and MOPP, else `q_b`),
    /// then `q_c_<k>` for extrinsic policy k; none for `bc`. They read what
    /// [`Self::critic_inputs`] makes of observations, then the action.
    pub fn critics(&self) -> Result<Vec<RunCritic>, RunError> {
        let m = &self.manifest;
        if m.algo == Algo::Bc {
            return Ok(Vec::new());
        }
        let read = |name: &str| -> Result<DenseMlp, RunError> {
            Component::read(&self.dir, name, m)?.net(&component_path(&self.dir, name), "q")
        };
        let first = m.algo.bc_critic_stage(&m.config);
        let mut out = vec![RunCritic {
            name: first.to_string(),
            net: read(first)?,
            extrinsic: None,
        }];
        for k in 0..m.extrinsic.len() {
            let name = format!("q_c_{k}");
            out.push(RunCritic {
                net: read(&name)?,
                name,
                extrinsic: Some(k),
            });
        }
        Ok(out)
    }

    /// What the critics read for observations: latent states for latent variants, the
    /// observations themselves otherwise (their standardisation is folded into the weights).
    pub fn critic_inputs(&self, obs: &Rows) -> Result<Rows, ShapeError> {
        obs.expect_cols("observations", self.manifest.obs_dim)?;
        match (&self.model, self.manifest.algo.latent()) {
            (Some(model), true) => model.encode_rows(obs),
            _ => Ok(obs.clone()),
        }
    }

    /// The planner over this run's model and arms (None for `bc`).
    pub fn planner(
        &self,
        cfg: &PlannerConfig,
        termination: TerminationRule,
        reward_override: Option<RewardOverride>,
    ) -> Option<Planner<'_>> {
        let model = self.model.as_deref()?;
        Some(Planner {
            cfg: cfg.clone(),
            model,
            arms: self.arms.iter().map(|a| a.as_ref()).collect(),
            termination,
            reward_override,
        })
    }
}

/// One critic of a run (see [`LoadedRun::critics`]).
pub struct RunCritic {
    /// Stage name: `value`, `q_b` or `q_c_<k>`.
    pub name: String,
    /// (critic input, action) -> estimate in return units.
    pub net: DenseMlp,
    /// The extrinsic policy it evaluates (None: the behaviour policy).
    pub extrinsic: Option<usize>,
}

/// The BC policy's mean action, clipped to the bounds.
pub struct BcPolicy {
    /// (mu, log sigma) of standardised-in-the-weights observations.
    pub net: DenseMlp,
    /// Lower bounds.
    pub low: Vec<f64>,
    /// Upper bounds.
    pub high: Vec<f64>,
}

impl Policy for BcPolicy {
    fn act(&mut self, obs: &[f64]) -> Result<Vec<f64>, ShapeError> {
        let o: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let out = self.net.forward(&Rows::one(o))?;
        out.expect_cols("BC output (mu, log sigma)", 2 * self.low.len())?;
        let out = out.as_slice();
        Ok((0..self.low.len())
            .map(|j| (out[j] as f64).clamp(self.low[j], self.high[j]))
            .collect())
    }
}

/// The planner acting in a task: it holds the episode's [`PlannerState`] and the last step's
/// report.
pub struct PlanningPolicy<'a> {
    /// The planner.
    pub planner: Planner<'a>,
    /// The state of the current episode.
    pub state: PlannerState,
    /// What the last step computed.
    pub last: Option<StepReport>,
    /// Lower action bounds (the executed action is clipped).
    pub low: Vec<f64>,
    /// Upper bounds.
    pub high: Vec<f64>,
}

impl<'a> PlanningPolicy<'a> {
    /// Wraps `planner` with a fresh episode state.
    pub fn new(planner: Planner<'a>, low: Vec<f64>, high: Vec<f64>) -> Self {
        let state = planner.start_episode(0);
        Self {
            planner,
            state,
            last: None,
            low,
            high,
        }
    }
}

impl Policy for PlanningPolicy<'_> {
    fn act(&mut self, obs: &[f64]) -> Result<Vec<f64>, ShapeError> {
        let o: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let r = self.planner.plan(&o, &mut self.state)?;
        ShapeError::check("planned action", &r.action, 1, self.low.len())?;
        let a = r
            .action
            .iter()
            .enumerate()
            .map(|(j, &v)| (v as f64).clamp(self.low[j], self.high[j]))
            .collect();
        self.last = Some(r);
        Ok(a)
    }

    fn reset(&mut self, seed: u64) {
        self.state = self.planner.start_episode(seed);
        self.last = None;
    }

    fn step_report(&self) -> Option<serde_json::Value> {
        let r = self.last.as_ref()?;
        Some(serde_json::json!({
            "p_t": r.p_bc,
            "p_bc_ge": r.p_bc_ge,
            "arm_mean_returns": r.arm_mean_returns,
            "effective_sample_size": r.effective_sample_size,
            "latent": r.latent,
        }))
    }
}
