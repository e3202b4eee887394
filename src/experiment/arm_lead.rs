//! Where each arm leads: the measured form of the paper's "planning follows the extrinsic
//! policy in the red states" (Fig. 4). At each planning step where two or more arms had
//! rollouts, the arm with the highest mean rollout return leads. Per cell: the fraction of
//! those steps each arm led, the mean of the task's state features over the steps it led (for
//! hopper: torso height, angle and forward velocity), and how often the executed action was
//! closer to the leading arm's mean first action than to every other arm's.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::planner::StepReport;

/// The state features a task's table reports, each with its index in the observation
/// (gymnasium v5's: `qpos[1:]` then `qvel`); none for the tasks without such a reading.
pub fn state_features(task: &str) -> Vec<(&'static str, usize)> {
    match task {
        "hopper" | "hopper-jump" => vec![
            ("torso height", 0),
            ("torso angle", 1),
            ("forward velocity", 5),
        ],
        "walker2d" | "halfcheetah" => vec![
            ("torso height", 0),
            ("torso angle", 1),
            ("forward velocity", 8),
        ],
        _ => Vec::new(),
    }
}

/// One contested planning step: which arm led, the state's features and whether the executed
/// action followed the leader (None when the arms' first actions are not known).
#[derive(Debug, Clone, PartialEq)]
pub struct LeadStep {
    /// The leading arm (0 is the BC arm).
    pub leader: usize,
    /// The state's features, in [`state_features`]' order.
    pub features: Vec<f64>,
    /// The executed action was closer to the leader's mean first action than to every other
    /// arm's.
    pub followed_leader: Option<bool>,
}

impl LeadStep {
    /// The step of a report for observation `obs` and executed `action`; None where fewer than
    /// two arms had rollouts (nothing was contested).
    pub fn of(
        report: &StepReport,
        obs: &[f64],
        action: &[f64],
        features: &[(&str, usize)],
    ) -> Option<Self> {
        let returns: Vec<(usize, f64)> = report
            .arm_mean_returns
            .iter()
            .enumerate()
            .filter_map(|(k, m)| m.map(|m| (k, m)))
            .collect();
        if returns.len() < 2 {
            return None;
        }
        let leader = returns
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| *k)?;
        let distance = |k: usize| -> Option<f64> {
            let first = report.arm_first_actions.get(k)?.as_ref()?;
            (first.len() == action.len()).then(|| {
                first
                    .iter()
                    .zip(action)
                    .map(|(p, a)| (*p as f64 - a).powi(2))
                    .sum::<f64>()
            })
        };
        let followed_leader = distance(leader).and_then(|d| {
            returns
                .iter()
                .filter(|(k, _)| *k != leader)
                .map(|(k, _)| distance(*k).map(|o| d < o))
                .collect::<Option<Vec<bool>>>()
                .map(|closer| closer.iter().all(|&c| c))
        });
        Some(Self {
            leader,
            features: features
                .iter()
                .map(|(_, i)| obs.get(*i).copied().unwrap_or(f64::NAN))
                .collect(),
            followed_leader,
        })
    }
}

/// One arm's lead.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmLeadRow {
    /// `bc` or `extrinsic_<k>`.
    pub arm: String,
    /// Fraction of the contested steps this arm led.
    pub led_fraction: f64,
    /// Mean of each state feature over the steps this arm led (absent when it led none).
    pub features_where_led: BTreeMap<String, f64>,
}

/// A cell's lead table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmLead {
    /// Planning steps where two or more arms had rollouts.
    pub contested_steps: usize,
    /// Each arm's lead.
    pub arms: Vec<ArmLeadRow>,
    /// Fraction of the contested steps whose executed action was closer to the leader's mean
    /// first action than to every other arm's (None when no step could tell).
    pub followed_leader: Option<f64>,
}

impl ArmLead {
    /// The table of `steps` over `arms` arms with the named `features`; None without a
    /// contested step.
    pub fn of(steps: &[LeadStep], arms: usize, features: &[(&str, usize)]) -> Option<Self> {
        if steps.is_empty() {
            return None;
        }
        let n = steps.len() as f64;
        let rows = (0..arms)
            .map(|k| {
                let led: Vec<&LeadStep> = steps.iter().filter(|s| s.leader == k).collect();
                let features_where_led = if led.is_empty() {
                    BTreeMap::new()
                } else {
                    features
                        .iter()
                        .enumerate()
                        .map(|(j, (name, _))| {
                            let sum: f64 = led.iter().map(|s| s.features[j]).sum();
                            (name.to_string(), sum / led.len() as f64)
                        })
                        .collect()
                };
                ArmLeadRow {
                    arm: if k == 0 {
                        "bc".to_string()
                    } else {
                        format!("extrinsic_{}", k - 1)
                    },
                    led_fraction: led.len() as f64 / n,
                    features_where_led,
                }
            })
            .collect();
        let decided: Vec<bool> = steps.iter().filter_map(|s| s.followed_leader).collect();
        Some(Self {
            contested_steps: steps.len(),
            arms: rows,
            followed_leader: (!decided.is_empty())
                .then(|| decided.iter().filter(|&&f| f).count() as f64 / decided.len() as f64),
        })
    }

    /// The table as markdown lines for a report: a row per arm.
    pub fn markdown(&self, cell: &str) -> String {
        let mut out = String::new();
        for r in &self.arms {
            let features: Vec<String> = r
                .features_where_led
                .iter()
                .map(|(k, v)| format!("{k} {v:.2}"))
                .collect();
            out.push_str(&format!(
                "| {cell} | {} | {:.2} | {} | {} |\n",
                r.arm,
                r.led_fraction,
                if features.is_empty() {
                    "-".to_string()
                } else {
                    features.join(", ")
                },
                self.followed_leader
                    .map_or("-".to_string(), |f| format!("{f:.2}")),
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(returns: [Option<f64>; 2], firsts: [Option<Vec<f32>>; 2]) -> StepReport {
        StepReport {
            action: vec![],
            p_bc: 0.5,
            p_bc_ge: vec![None],
            rollout_arms: vec![],
            rollout_returns: vec![],
            arm_mean_returns: returns.to_vec(),
            arm_first_actions: firsts.to_vec(),
            kept: vec![],
            effective_sample_size: 1.0,
            latent: vec![],
        }
    }

    /// A hand-made episode of four steps whose answer is known: the extrinsic arm leads at the
    /// two low states, BC at one high one, one step is uncontested; the action follows the
    /// leader three times of the three it can be told.
    #[test]
    fn the_lead_table_of_a_known_episode() {
        let f = state_features("hopper");
        let obs = |h: f64| vec![h, 0.1, 0.0, 0.0, 0.0, 2.0];
        let (b, e) = (Some(vec![0.0f32]), Some(vec![1.0f32]));
        let steps: Vec<LeadStep> = [
            (
                report([Some(1.0), Some(2.0)], [b.clone(), e.clone()]),
                0.8,
                0.9,
            ),
            (
                report([Some(3.0), Some(2.0)], [b.clone(), e.clone()]),
                1.4,
                0.2,
            ),
            (report([Some(1.0), None], [b.clone(), None]), 1.2, 0.0),
            (
                report([Some(0.0), Some(5.0)], [b.clone(), e.clone()]),
                1.0,
                0.6,
            ),
        ]
        .iter()
        .filter_map(|(r, h, a)| LeadStep::of(r, &obs(*h), &[*a], &f))
        .collect();
        assert_eq!(steps.len(), 3, "the uncontested step is left out");
        let t = ArmLead::of(&steps, 2, &f).expect("contested steps");
        assert_eq!(t.contested_steps, 3);
        assert_eq!(t.arms[0].arm, "bc");
        assert!((t.arms[0].led_fraction - 1.0 / 3.0).abs() < 1e-12);
        assert!((t.arms[1].led_fraction - 2.0 / 3.0).abs() < 1e-12);
        assert!((t.arms[1].features_where_led["torso height"] - 0.9).abs() < 1e-12);
        assert!((t.arms[0].features_where_led["torso height"] - 1.4).abs() < 1e-12);
        assert_eq!(t.arms[1].features_where_led["forward velocity"], 2.0);
        assert_eq!(t.followed_leader, Some(1.0));
        let md = t.markdown("c");
        assert!(md.contains("| c | extrinsic_0 | 0.67 |"), "{md}");
        assert_eq!(ArmLead::of(&[], 2, &f), None);
        // An action nearer the trailing arm is not following the leader.
        let s = LeadStep::of(
            &report([Some(1.0), Some(2.0)], [b, e]),
            &obs(1.0),
            &[0.1],
            &f,
        )
        .expect("contested");
        assert_eq!((s.leader, s.followed_leader), (1, Some(false)));
    }
}
