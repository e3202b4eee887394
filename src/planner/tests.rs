//! The planner on a synthetic problem whose answer is known: a point on a line, `z' = z + a`,
//! reward `-|z' - 1|`; the BC arm proposes noise around 0, an extrinsic arm proposes +0.5.

use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64Mcg;

use super::*;

struct Line;

impl DynamicsModel for Line {
    fn state_dim(&self) -> usize {
        1
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        1
    }
    fn heads(&self) -> usize {
        1
    }
    fn encode(&self, obs: &[f32]) -> Vec<f32> {
        obs.to_vec()
    }
    fn decode(&self, states: &[f32], _n: usize) -> Vec<f32> {
        states.to_vec()
    }
    fn step(&self, states: &[f32], actions: &[f32], n: usize) -> ModelStep {
        let next: Vec<f32> = states
            .iter()
            .zip(actions)
            .map(|(z, a)| z + a.clamp(-1.0, 1.0))
            .collect();
        let rewards = next.iter().map(|z| -(z - 1.0).abs()).collect();
        ModelStep {
            next_states: next,
            rewards,
            disagreement: vec![0.0; n],
        }
    }
}

struct Noise(f32);

impl ArmPolicy for Noise {
    fn propose(
        &self,
        _s: &[f32],
        _o: &[f32],
        _p: &[f32],
        n: usize,
        rng: &mut Pcg64Mcg,
    ) -> Vec<f32> {
        let d = Normal::new(self.0, 0.3).expect("normal");
        (0..n).map(|_| d.sample(rng)).collect()
    }
    fn value(&self, _s: &[f32], _o: &[f32], n: usize, _rng: &mut Pcg64Mcg) -> Vec<f32> {
        vec![0.0; n]
    }
}

fn run(planner: &Planner, steps: usize, seed: u64) -> (f32, Vec<StepReport>) {
    let mut state = planner.start_episode(seed);
    let mut z = 0.0f32;
    let mut reports = Vec::new();
    for _ in 0..steps {
        let r = planner.plan(&[z], &mut state);
        z += r.action[0].clamp(-1.0, 1.0);
        reports.push(r);
    }
    (z, reports)
}

fn planner<'a>(model: &'a Line, arms: Vec<&'a dyn ArmPolicy>) -> Planner<'a> {
    Planner {
        cfg: PlannerConfig {
            rollouts: 64,
            horizon: 5,
            kappa: 5.0,
            beta: 0.2,
            ..Default::default()
        },
        model,
        arms,
        termination: TerminationRule::Never,
        reward_override: None,
    }
}

#[test]
fn the_planner_moves_towards_the_reward() {
    let (model, bc) = (Line, Noise(0.0));
    let p = planner(&model, vec![&bc]);
    let (z, reports) = run(&p, 15, 1);
    assert!((z - 1.0).abs() < 0.3, "ends near the target: {z}");
    assert!(
        reports
            .iter()
            .all(|r| r.p_bc == 1.0 && r.effective_sample_size >= 1.0)
    );
}

#[test]
fn the_bandit_follows_the_better_arm() {
    let (model, bc, ext) = (Line, Noise(-0.5), Noise(0.5));
    let p = planner(&model, vec![&bc, &ext]);
    let (z, reports) = run(&p, 8, 2);
    let last = reports.last().expect("reports");
    assert!(
        last.p_bc < 0.4,
        "the extrinsic arm moves towards the reward: p_t = {}",
        last.p_bc
    );
    assert!(last.p_bc_ge[0].expect("both arms seen") < 0.4);
    assert!(z > 0.5, "{z}");
    assert!(
        reports[0].p_bc > 0.2 && reports[0].p_bc < 0.8,
        "both arms explored first: {}",
        reports[0].p_bc
    );
}

#[test]
fn planning_is_deterministic_for_a_seed() {
    let (model, bc, ext) = (Line, Noise(0.0), Noise(0.3));
    let p = planner(&model, vec![&bc, &ext]);
    assert_eq!(run(&p, 5, 9).1, run(&p, 5, 9).1);
    assert_ne!(run(&p, 5, 9).1, run(&p, 5, 10).1);
}

#[test]
fn pruning_keeps_the_asked_fraction() {
    let (model, bc) = (Line, Noise(0.0));
    let mut p = planner(&model, vec![&bc]);
    p.cfg.prune_keep_fraction = Some(0.25);
    let (_, reports) = run(&p, 1, 0);
    assert_eq!(reports[0].kept.iter().filter(|&&k| k).count(), 16);
}
