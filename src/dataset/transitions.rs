//! The transition view of a dataset: (s, a, r, s', a', terminated, truncated) per step, flat
//! row-major arrays ready for mini-batches.

use super::Dataset;

/// Every step of a dataset as a transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Transitions {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// s, N x obs_dim.
    pub obs: Vec<f32>,
    /// a, N x act_dim.
    pub actions: Vec<f32>,
    /// r, N.
    pub rewards: Vec<f32>,
    /// s', N x obs_dim (the real next observation, also at episode ends).
    pub next_obs: Vec<f32>,
    /// a', N x act_dim: the dataset's next action (SARSA targets); zeros at episode ends.
    pub next_actions: Vec<f32>,
    /// Whether `next_actions` holds a real action (false at each episode's last step).
    pub has_next_action: Vec<bool>,
    /// The episode terminated after this step: targets do not bootstrap.
    pub terminated: Vec<bool>,
    /// The episode was truncated after this step: targets bootstrap from s'.
    pub truncated: Vec<bool>,
    /// Index of the episode each transition comes from.
    pub episode: Vec<usize>,
}

impl Transitions {
    /// The transitions of `ds`, in episode order.
    pub fn of(ds: &Dataset) -> Self {
        let (d, a) = (ds.obs_dim(), ds.act_dim());
        let n = ds.num_transitions();
        let mut t = Transitions {
            obs_dim: d,
            act_dim: a,
            obs: Vec::with_capacity(n * d),
            actions: Vec::with_capacity(n * a),
            rewards: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * d),
            next_actions: Vec::with_capacity(n * a),
            has_next_action: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            episode: Vec::with_capacity(n),
        };
        for (i, e) in ds.episodes().enumerate() {
            let len = e.len();
            t.obs.extend_from_slice(&e.observations[..len * d]);
            t.next_obs.extend_from_slice(&e.observations[d..]);
            t.actions.extend_from_slice(e.actions);
            t.next_actions.extend_from_slice(&e.actions[a..]);
            t.next_actions.extend(std::iter::repeat_n(0.0, a));
            t.has_next_action.extend((0..len).map(|k| k + 1 < len));
            t.rewards.extend_from_slice(e.rewards);
            t.terminated.extend_from_slice(e.terminations);
            t.truncated.extend_from_slice(e.truncations);
            t.episode.extend(std::iter::repeat_n(i, len));
        }
        t
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}
