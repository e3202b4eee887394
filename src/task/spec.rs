//! The plain description of a task: what a planner or a dataset reader needs to know about it
//! without a simulator.

use serde::{Deserialize, Serialize};

/// Every task name [`super::make`] knows.
pub const TASK_NAMES: &[&str] = &[
    "hopper",
    "halfcheetah",
    "walker2d",
    "hopper-jump",
    "humanoid-walk",
    "humanoid-run",
    "quadruped-walk",
    "quadruped-run",
];

/// Where a task's semantics come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskFamily {
    /// gymnasium 1.x MuJoCo v5 environments.
    Gymnasium,
    /// DeepMind Control suite.
    DmControl,
}

/// The returns that map to normalised scores 0 and 100.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceScores {
    /// Return of score 0.
    pub min: f64,
    /// Return of score 100.
    pub max: f64,
    /// Where the two numbers come from.
    pub source: String,
}

impl ReferenceScores {
    /// `100 (R - min) / (max - min)`.
    pub fn normalize(&self, episode_return: f64) -> f64 {
        100.0 * (episode_return - self.min) / (self.max - self.min)
    }
}

/// The task's termination rule as a pure function of an observation, so that a planner can
/// apply it to predicted (decoded) states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TerminationRule {
    /// The task never terminates early.
    Never,
    /// Hopper-v5's health rule on `obs = [qpos[1:], clip(qvel, -10, 10)]`: `z = obs[0] > 0.7`,
    /// `|angle = obs[1]| < 0.2`, every entry of `obs[1:]` inside (-100, 100). The simulator applies
    /// the state-range test to unclipped velocities, which an observation cannot show.
    Hopper,
    /// Walker2d-v5's health rule: `0.8 < z = obs[0] < 2`, `-1 < angle = obs[1] < 1`.
    Walker2d,
}

impl TerminationRule {
    /// True where the observation is of a terminated (unhealthy) state.
    pub fn is_terminal(&self, obs: &[f64]) -> bool {
        match self {
            Self::Never => false,
            Self::Hopper => {
                let (z, angle) = (obs[0], obs[1]);
                let state_ok = obs[1..].iter().all(|&s| -100.0 < s && s < 100.0);
                !(state_ok && z > 0.7 && -0.2 < angle && angle < 0.2)
            }
            Self::Walker2d => {
                let (z, angle) = (obs[0], obs[1]);
                !(0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0)
            }
        }
    }
}

/// A reward computed from the next observation instead of the task's own reward, for
/// zero-shot adaptation (SPEC.md, "Zero-shot adaptation").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum RewardOverride {
    /// Hopper-Jump: `0.5 r + 0.5 * 10 * z`, z = torso height of the next state (`obs[0]`).
    HopperJump,
}

impl RewardOverride {
    /// Parses a name as used on the command line (`hopper-jump`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "hopper-jump" => Some(Self::HopperJump),
            _ => None,
        }
    }

    /// The new reward from the task's reward and the observation after the step.
    pub fn apply(&self, reward: f64, next_obs: &[f64]) -> f64 {
        match self {
            Self::HopperJump => 0.5 * reward + 0.5 * 10.0 * next_obs[0],
        }
    }

    /// [`Self::apply`] to each of the rows: `rewards[i]` with next observation
    /// `next_obs[i * obs_dim..(i + 1) * obs_dim]`.
    pub fn relabel(&self, rewards: &[f32], next_obs: &[f32], obs_dim: usize) -> Vec<f64> {
        rewards
            .iter()
            .zip(next_obs.chunks(obs_dim.max(1)))
            .map(|(&r, row)| {
                let row: Vec<f64> = row.iter().map(|&v| v as f64).collect();
                self.apply(r as f64, &row)
            })
            .collect()
    }
}

/// Everything about a task that is not simulation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    /// The name [`super::make`] takes.
    pub name: String,
    /// Whose semantics it follows.
    pub family: TaskFamily,
    /// The reference implementation it matches (`Hopper-v5`, `dm_control quadruped-run`).
    pub reference: String,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Lower action bound per component.
    pub action_low: Vec<f64>,
    /// Upper action bound per component.
    pub action_high: Vec<f64>,
    /// MuJoCo position and velocity sizes (for `set_state`).
    pub nq: usize,
    /// MuJoCo velocity size.
    pub nv: usize,
    /// The time limit in control steps (truncation, not termination).
    pub max_episode_steps: usize,
    /// Seconds of simulated time per control step.
    pub control_dt_secs: f64,
    /// Physics steps per control step.
    pub substeps: usize,
    /// Termination rule on observations.
    pub termination: TerminationRule,
    /// A reward that replaces the simulator's (hopper-jump), if any.
    pub reward_override: Option<RewardOverride>,
    /// Reference returns for normalised scores.
    pub reference_scores: ReferenceScores,
}

impl TaskSpec {
    /// The normalised score of an episode return.
    pub fn normalized_score(&self, episode_return: f64) -> f64 {
        self.reference_scores.normalize(episode_return)
    }

    /// The reference returns scores are normalised with, given the training dataset's own
    /// (`dataset`, from its Minari metadata), by SPEC.md: a DeepMind Control task uses the
    /// dataset's (R_max its expert's return; the paper's "100 = the expert policy") when it
    /// has them, 1000 otherwise; a gymnasium task always uses D4RL's constants.
    pub fn score_reference<'a>(
        &'a self,
        dataset: Option<&'a ReferenceScores>,
    ) -> &'a ReferenceScores {
        match (self.family, dataset) {
            (TaskFamily::DmControl, Some(d)) => d,
            _ => &self.reference_scores,
        }
    }
}

/// The spec of task `name`, building its model once to read the sizes.
pub fn spec(name: &str) -> Result<TaskSpec, super::TaskError> {
    use super::Task;
    Ok(super::make(name)?.spec().clone())
}

/// D4RL's reference returns (SPEC.md, "Tasks and scores").
pub(crate) fn d4rl_scores(task: &str) -> ReferenceScores {
    let (min, max) = match task {
        "halfcheetah" => (-280.178953, 12135.0),
        "walker2d" => (1.629008, 4592.3),
        _ => (-20.272305, 3234.3),
    };
    ReferenceScores {
        min,
        max,
        source: format!("D4RL {task} (random / expert)"),
    }
}

/// DeepMind Control reference returns: R_min = mean return of the uniform random policy over
/// 100 episodes, measured with `lmbope task random-return --task NAME --episodes 100` (seeds
/// 0..99); R_max = 1000, the suite's largest possible return (no dataset expert is known here).
pub(crate) fn dmc_scores(task: &str) -> ReferenceScores {
    let min = match task {
        "humanoid-walk" => DMC_RANDOM_RETURNS[0],
        "humanoid-run" => DMC_RANDOM_RETURNS[1],
        "quadruped-walk" => DMC_RANDOM_RETURNS[2],
        _ => DMC_RANDOM_RETURNS[3],
    };
    ReferenceScores {
        min,
        max: 1000.0,
        source: format!("{task}: uniform-random mean over 100 episodes / 1000 (maximum return)"),
    }
}

/// Measured uniform-random mean returns of humanoid-walk, humanoid-run, quadruped-walk,
/// quadruped-run (see [`dmc_scores`]); a test re-measures them on fewer episodes.
pub(crate) const DMC_RANDOM_RETURNS: [f64; 4] = [
    1.0099558970608253,
    0.8219882901349588,
    99.80967023393927,
    100.78466201404196,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hopper_rule_matches_the_health_ranges() {
        let mut obs = vec![1.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(!TerminationRule::Hopper.is_terminal(&obs));
        obs[0] = 0.69;
        assert!(TerminationRule::Hopper.is_terminal(&obs));
        obs[0] = 1.25;
        obs[1] = 0.21;
        assert!(TerminationRule::Hopper.is_terminal(&obs));
        obs[1] = 0.0;
        obs[4] = 100.0;
        assert!(TerminationRule::Hopper.is_terminal(&obs));
    }

    #[test]
    fn walker_rule_has_an_upper_height() {
        let mut obs = vec![1.2; 17];
        obs[1] = 0.0;
        assert!(!TerminationRule::Walker2d.is_terminal(&obs));
        obs[0] = 2.0;
        assert!(TerminationRule::Walker2d.is_terminal(&obs));
    }

    #[test]
    fn hopper_jump_mixes_reward_and_height() {
        let r = RewardOverride::HopperJump.apply(2.0, &[1.5, 0.0]);
        assert!((r - (1.0 + 7.5)).abs() < 1e-12);
        assert_eq!(
            RewardOverride::from_name("hopper-jump"),
            Some(RewardOverride::HopperJump)
        );
        assert_eq!(RewardOverride::from_name("nope"), None);
    }

    #[test]
    fn d4rl_normalisation() {
        let s = d4rl_scores("hopper");
        assert!((s.normalize(3234.3) - 100.0).abs() < 1e-9);
        assert!(s.normalize(-20.272305).abs() < 1e-9);
    }
}
