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
    fn encode_rows(&self, obs: &Rows) -> Result<Rows, ShapeError> {
        obs.expect_cols("observations", 1)?;
        Ok(obs.clone())
    }
    fn decode(&self, states: &Rows) -> Result<Rows, ShapeError> {
        Ok(states.clone())
    }
    fn step(&self, states: &Rows, actions: &Rows) -> Result<ModelStep, ShapeError> {
        let next: Vec<f32> = states
            .as_slice()
            .iter()
            .zip(actions.as_slice())
            .map(|(z, a)| z + a.clamp(-1.0, 1.0))
            .collect();
        let rewards = next.iter().map(|z| -(z - 1.0).abs()).collect();
        let n = states.rows();
        ModelStep::new(Rows::new("next", next, n, 1)?, rewards, vec![0.0; n])
    }
}

struct Noise(f32);

impl ArmPolicy for Noise {
    fn reads_observations(&self) -> bool {
        false
    }
    fn propose(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        let d = Normal::new(self.0, 0.3).expect("normal");
        Rows::new(
            "noise",
            (0..rows.n()).map(|_| d.sample(rng)).collect(),
            rows.n(),
            1,
        )
    }
    fn value(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError> {
        Ok(vec![0.0; rows.n()])
    }
}

fn run(planner: &Planner, steps: usize, seed: u64) -> (f32, Vec<StepReport>) {
    let mut state = planner.start_episode(seed);
    let mut z = 0.0f32;
    let mut reports = Vec::new();
    for _ in 0..steps {
        let r = planner.plan(&[z], &mut state).expect("shapes");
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

#[test]
fn threshold_pruning_drops_uncertain_rollouts_down_to_the_floor() {
    let cfg = PlannerConfig {
        prune_threshold: Some(0.5),
        prune_min_kept: 2,
        ..PlannerConfig::default()
    };
    let dis = [0.9f32, 0.1, 0.6, 0.3, 0.5];
    assert_eq!(cfg.pruned(&dis), [false, true, false, true, true]);
    // Above the threshold everywhere: the floor keeps the two least uncertain.
    assert_eq!(
        cfg.pruned(&[3.0, 1.0, 2.0, 4.0]),
        [false, true, true, false]
    );
    // Both rules: the fraction cuts further.
    let both = PlannerConfig {
        prune_keep_fraction: Some(0.4),
        ..cfg.clone()
    };
    assert_eq!(both.pruned(&dis), [false, true, false, true, false]);
    assert_eq!(PlannerConfig::default().pruned(&dis), [true; 5]);
    // A floor above N keeps everything.
    let floor = PlannerConfig {
        prune_min_kept: 9,
        ..cfg
    };
    assert_eq!(floor.pruned(&dis), [true; 5]);
}

/// A model whose decoder is off by +10 (a bad autoencoder): decoded observations are
/// `z + 10`, the model state is the observation.
struct OffDecoder;

impl DynamicsModel for OffDecoder {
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
    fn encode_rows(&self, obs: &Rows) -> Result<Rows, ShapeError> {
        Ok(obs.clone())
    }
    fn decode(&self, states: &Rows) -> Result<Rows, ShapeError> {
        let mut o = states.clone();
        o.as_mut_slice().iter_mut().for_each(|z| *z += 10.0);
        Ok(o)
    }
    fn step(&self, states: &Rows, _a: &Rows) -> Result<ModelStep, ShapeError> {
        let n = states.rows();
        ModelStep::new(states.clone(), vec![0.0; n], vec![0.0; n])
    }
}

/// An arm that reads observations and acts with the first one it sees at each call, so the
/// executed action (h = 0) shows which observation the planner gave it.
struct EchoObservation;

impl ArmPolicy for EchoObservation {
    fn propose(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        Ok(rows.obs()?.clone())
    }
    fn value(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError> {
        rows.obs()?;
        Ok(vec![0.0; rows.n()])
    }
}

/// Regression: at h = 0 the arms read d(e(s_t)), so the autoencoder's error went straight into
/// the executed action (Eq. 1 writes pi_c(s_t)).
#[test]
fn the_first_step_acts_on_the_real_observation() {
    let (model, arm) = (OffDecoder, EchoObservation);
    let mut p = Planner {
        cfg: PlannerConfig {
            rollouts: 4,
            horizon: 3,
            beta: 0.0,
            ..Default::default()
        },
        model: &model,
        arms: vec![&arm],
        termination: TerminationRule::Never,
        reward_override: None,
    };
    let mut state = p.start_episode(0);
    let r = p.plan(&[0.25], &mut state).expect("plan");
    assert_eq!(r.action, vec![0.25], "not the decoded 10.25");
    assert_eq!(
        state.prev_plan,
        vec![0.25, 10.25, 10.25],
        "later steps decode"
    );
    // Regression: with stop_at_termination = false and no reward override the planner decoded
    // nothing, and an arm that reads observations got an empty buffer (an out-of-bounds GEMM
    // for MBOP's BC).
    p.cfg.stop_at_termination = false;
    let mut state = p.start_episode(0);
    let r = p.plan(&[0.5], &mut state).expect("observations provided");
    assert_eq!(r.action, vec![0.5]);
}

#[test]
fn a_wrong_observation_size_is_an_error_not_a_panic() {
    let (model, bc) = (Line, Noise(0.0));
    let p = planner(&model, vec![&bc]);
    let mut state = p.start_episode(0);
    let e = p
        .plan(&[0.0, 1.0], &mut state)
        .expect_err("two values for one");
    assert!(e.to_string().contains("observation"), "{e}");
}

#[test]
fn spread_scaled_kappa_concentrates_the_weights() {
    let (model, bc) = (Line, Noise(0.0));
    let mut p = planner(&model, vec![&bc]);
    p.cfg.kappa = 0.1;
    p.cfg.return_scale = ReturnScale::Raw;
    let raw = run(&p, 1, 3).1[0].effective_sample_size;
    p.cfg.kappa = 2.0;
    p.cfg.return_scale = ReturnScale::Spread;
    let spread = run(&p, 1, 3).1[0].effective_sample_size;
    assert!(
        raw > 60.0,
        "raw kappa 0.1 on returns a few units apart: ESS {raw} of 64"
    );
    assert!(spread < 16.0, "ESS {spread} of 64");
}

/// An arm that proposes one action everywhere.
struct Constant(f32);

impl ArmPolicy for Constant {
    fn reads_observations(&self) -> bool {
        false
    }
    fn propose(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        Ok(Rows::repeated(&[self.0], rows.n()))
    }
    fn value(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError> {
        Ok(vec![0.0; rows.n()])
    }
}

/// `extrinsic_beta` mixes only the extrinsic arm's rollouts with it; None keeps the paper's one
/// beta for every arm. With kappa 0 the executed action is the plain mean of the rollouts'
/// first actions: (1 - beta_k) c_k + beta_k T_prev[1] per rollout of arm k.
#[test]
fn the_extrinsic_arm_can_mix_less_with_the_previous_plan() {
    let (model, bc, ext) = (Line, Constant(0.0), Constant(1.0));
    let mut p = planner(&model, vec![&bc, &ext]);
    p.cfg.kappa = 0.0;
    p.cfg.beta = 0.5;
    let first = |p: &Planner| {
        let mut state = p.start_episode(4);
        let r = p.plan(&[0.0], &mut state).expect("plan");
        (r.action[0] as f64, 1.0 - r.p_bc)
    };
    let (paper, ext_share) = first(&p);
    assert!(ext_share > 0.2 && ext_share < 0.8, "{ext_share}");
    assert!(
        (paper - 0.5 * ext_share).abs() < 1e-5,
        "{paper} vs {ext_share}"
    );
    p.cfg.extrinsic_beta = Some(0.0);
    let (unmixed, share) = first(&p);
    assert_eq!(share, ext_share, "the same rollouts per arm");
    assert!(
        (unmixed - ext_share).abs() < 1e-5,
        "{unmixed} vs {ext_share}"
    );
    // The BC arm still mixes: at the second step its rollouts start at beta T_prev[1].
    let mut state = p.start_episode(4);
    p.plan(&[0.0], &mut state).expect("plan");
    let t1 = state.prev_plan[1] as f64;
    let r = p.plan(&[0.0], &mut state).expect("plan");
    let want = (1.0 - r.p_bc) * 1.0 + r.p_bc * 0.5 * t1;
    assert!(
        (r.action[0] as f64 - want).abs() < 1e-5,
        "{:?} vs {want}",
        r.action
    );
}

/// The bandit floor's probes: the first `bandit_min_rollouts` of every arm feed the arms'
/// statistics at every step, also once the draws have left an arm, and take no part in the
/// plan. With kappa 0 and beta 0 the executed action is the plain mean of the other rollouts'
/// first actions, here the share of the extrinsic arm (which proposes 1, the BC arm 0) among
/// them.
/// From z = 0 at H = 5 the BC arm's rollouts return -5 and the extrinsic arm's -10, so the
/// draws leave the extrinsic arm, and only the probes keep its statistics moving.
#[test]
fn the_floors_probes_feed_the_bandit_not_the_plan() {
    let (model, bc, ext) = (Line, Constant(0.0), Constant(1.0));
    let mut p = planner(&model, vec![&bc, &ext]);
    (p.cfg.kappa, p.cfg.beta, p.cfg.bandit_min_rollouts) = (0.0, 0.0, 8);
    let mut state = p.start_episode(2);
    let mut ext_count = 0;
    for step in 0..6 {
        let r = p.plan(&[0.0], &mut state).expect("plan");
        assert_eq!(&r.rollout_arms[..16], &[0, 1].repeat(8)[..], "step {step}");
        assert_eq!(r.kept.iter().filter(|&&k| k).count(), 48);
        assert!(r.kept[16..].iter().all(|&k| k));
        let drawn_ext = r.rollout_arms[16..].iter().filter(|&&k| k == 1).count();
        let want = drawn_ext as f32 / 48.0;
        assert!(
            (r.action[0] - want).abs() < 1e-5,
            "{:?} vs {want}",
            r.action
        );
        let now = state.bandit.arms[1].count;
        assert!(
            now >= ext_count + 8,
            "the extrinsic arm's statistics still move"
        );
        ext_count = now;
    }
    let last = p.plan(&[0.0], &mut state).expect("plan");
    let drawn_bc = last.rollout_arms[16..].iter().filter(|&&k| k == 0).count();
    assert_eq!(drawn_bc, 48, "the draws follow the better arm");
    assert_eq!(last.p_bc, 56.0 / 64.0, "p_t counts the probes");
    assert_eq!(last.action[0], 0.0, "and the plan is the drawn rollouts'");
}
