//! Early stopping on a validation loss, shared by the supervised fits and the latent model: the
//! net of the epoch with the lowest validation loss is kept, and training stops after
//! `patience` epochs in a row without a lower one.

/// The best epoch's net so far and how many epochs have passed without a better one.
#[derive(Debug)]
pub struct EarlyStopping<N> {
    patience: usize,
    best: Option<(f64, N)>,
    since_best: usize,
}

impl<N> EarlyStopping<N> {
    /// Stops after `patience` epochs without a lower loss (0: after the first that is not lower).
    pub fn new(patience: usize) -> Self {
        Self {
            patience,
            best: None,
            since_best: 0,
        }
    }

    /// Records one epoch: its validation loss and its net, kept if the loss is the lowest so
    /// far (strictly lower: a tie keeps the earlier epoch). A NaN loss is never lower, and any
    /// real loss is lower than a kept NaN (a first epoch that diverged is not kept for good).
    /// Returns true when training should stop.
    pub fn observe(&mut self, loss: f64, net: N) -> bool {
        let lower = |b: f64| loss < b || (b.is_nan() && !loss.is_nan());
        if self.best.as_ref().is_none_or(|(b, _)| lower(*b)) {
            self.best = Some((loss, net));
            self.since_best = 0;
            false
        } else {
            self.since_best += 1;
            self.since_best >= self.patience
        }
    }

    /// The kept net: that of the lowest loss, or None when no epoch was observed.
    pub fn into_best(self) -> Option<N> {
        self.best.map(|(_, n)| n)
    }
}

/// How a model stage's training was to end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopRule {
    /// [`EarlyStopping`] with this patience, at most `max_epochs` epochs.
    Patience {
        /// Epochs without a lower validation loss that stop training.
        patience: usize,
        /// The budget.
        max_epochs: usize,
    },
    /// A fixed number of steps from a documented rule (FQE's contraction bound), capped.
    Steps {
        /// Steps the rule asks for, before the cap.
        by_rule: usize,
        /// The cap (the budget).
        max_steps: usize,
    },
}

/// Why one head's training ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Its patience ran out: the validation loss had stopped falling.
    Patience,
    /// Its stopping rule's step count was reached.
    Rule,
    /// The budget ended it first: it may not have converged.
    Budget,
}

/// How one head (of a stage's K) ended.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadStop {
    /// Epochs (or steps, for a step rule) it ran.
    pub epochs: usize,
    /// The epoch whose net was kept (the lowest validation loss; the last step for a step
    /// rule).
    pub best_epoch: usize,
    /// Why it ended.
    pub reason: StopReason,
}

/// How a model stage's training ended, head by head.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageStop {
    /// The budget in epochs (or steps).
    pub budget: usize,
    /// The stage counts TD steps, not epochs (a step rule).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub in_steps: bool,
    /// Each head in training order (one for a single net).
    pub heads: Vec<HeadStop>,
}

impl StageStop {
    /// True when any head ended at its budget.
    pub fn at_budget(&self) -> bool {
        self.heads.iter().any(|h| h.reason == StopReason::Budget)
    }

    /// One line for logs: `40 epochs, best 39, ended at its budget` (per head when K > 1).
    pub fn describe(&self) -> String {
        let one = |h: &HeadStop| {
            let why = match h.reason {
                StopReason::Patience => "stopped by patience".to_string(),
                StopReason::Rule => "ended by its rule".to_string(),
                StopReason::Budget => format!("ended at its budget of {}", self.budget),
            };
            if self.in_steps {
                format!("{} steps, {why}", h.epochs)
            } else {
                format!("{} epochs, best {}, {why}", h.epochs, h.best_epoch)
            }
        };
        match self.heads.as_slice() {
            [h] => one(h),
            hs => hs
                .iter()
                .enumerate()
                .map(|(k, h)| format!("head {k}: {}", one(h)))
                .collect::<Vec<_>>()
                .join("; "),
        }
    }

    /// The stop of a stage from its validation losses: `curve` holds `(epoch, validation)` of
    /// each epoch, the heads one after the other (each starting again at epoch 0). The rule
    /// replays [`EarlyStopping`]: a head that ran its whole budget without `patience` epochs
    /// past its best ended at the budget. A step rule ends by its rule unless the cap cut it.
    pub fn of(rule: StopRule, curve: &[(usize, f64)]) -> Self {
        match rule {
            StopRule::Steps { by_rule, max_steps } => {
                let steps = by_rule.min(max_steps).max(1);
                StageStop {
                    budget: max_steps,
                    in_steps: true,
                    heads: vec![HeadStop {
                        epochs: steps,
                        best_epoch: steps - 1,
                        reason: if by_rule > max_steps {
                            StopReason::Budget
                        } else {
                            StopReason::Rule
                        },
                    }],
                }
            }
            StopRule::Patience {
                patience,
                max_epochs,
            } => {
                let mut heads = Vec::new();
                let mut start = 0;
                for end in 1..=curve.len() {
                    if end == curve.len() || curve[end].0 == 0 {
                        heads.push(head_stop(&curve[start..end], patience, max_epochs));
                        start = end;
                    }
                }
                StageStop {
                    budget: max_epochs,
                    in_steps: false,
                    heads,
                }
            }
        }
    }
}

/// One head's stop from its `(epoch, validation)` losses.
fn head_stop(losses: &[(usize, f64)], patience: usize, max_epochs: usize) -> HeadStop {
    let mut stop = EarlyStopping::new(patience);
    let mut stopped = false;
    for (epoch, l) in losses {
        stopped = stop.observe(*l, *epoch);
    }
    let epochs = losses.len();
    HeadStop {
        epochs,
        best_epoch: stop.into_best().unwrap_or(0),
        reason: if stopped || epochs < max_epochs {
            StopReason::Patience
        } else {
            StopReason::Budget
        },
    }
}

#[cfg(test)]
mod tests {
    use super::EarlyStopping;

    /// Feeds losses until a stop; returns the kept epoch and how many epochs ran.
    fn run(patience: usize, losses: &[f64]) -> (Option<usize>, usize) {
        let mut stop = EarlyStopping::new(patience);
        let mut ran = 0;
        for (epoch, &l) in losses.iter().enumerate() {
            ran += 1;
            if stop.observe(l, epoch) {
                break;
            }
        }
        (stop.into_best(), ran)
    }

    #[test]
    fn keeps_the_lowest_epoch_and_stops_after_patience() {
        // Best at epoch 1; epochs 2 and 3 are not lower, so patience 2 stops after epoch 3.
        assert_eq!(run(2, &[3.0, 1.0, 2.0, 1.5, 0.5]), (Some(1), 4));
        // A later, lower loss inside the patience resets the count.
        assert_eq!(run(2, &[3.0, 1.0, 2.0, 0.5, 0.7, 0.6, 0.1]), (Some(3), 6));
        // Patience 0 stops at the first epoch that is not lower.
        assert_eq!(run(0, &[2.0, 1.0, 1.0, 0.1]), (Some(1), 3));
    }

    #[test]
    fn a_tie_keeps_the_earlier_epoch_and_nan_never_wins() {
        assert_eq!(run(5, &[1.0, 1.0, 1.0]), (Some(0), 3));
        assert_eq!(run(5, &[1.0, f64::NAN, 0.5]), (Some(2), 3));
        // A first NaN is kept only until a real loss comes.
        assert_eq!(run(1, &[f64::NAN, 0.5, 0.7]), (Some(1), 3));
        assert_eq!(run(1, &[f64::NAN, f64::NAN]), (Some(0), 2));
        assert_eq!(run(3, &[]), (None, 0));
    }

    #[test]
    fn a_stage_that_runs_out_of_budget_is_flagged_and_one_that_converged_is_not() {
        use super::{StageStop, StopReason, StopRule};
        let rule = StopRule::Patience {
            patience: 2,
            max_epochs: 4,
        };
        let curve = |v: &[f64]| v.iter().copied().enumerate().collect::<Vec<_>>();
        // Still falling at the last allowed epoch.
        let s = StageStop::of(rule, &curve(&[4.0, 3.0, 2.0, 1.0]));
        assert!(s.at_budget());
        assert_eq!((s.heads[0].epochs, s.heads[0].best_epoch), (4, 3));
        assert!(s.describe().contains("budget of 4"), "{}", s.describe());
        // Patience ran out before the budget.
        let s = StageStop::of(rule, &curve(&[2.0, 1.0, 1.5, 1.2]));
        assert_eq!(s.heads[0].reason, StopReason::Patience);
        assert!(!s.at_budget());
        // Patience ran out exactly at the last allowed epoch: not the budget's doing.
        let s = StageStop::of(rule, &curve(&[3.0, 1.0, 2.0, 2.0]));
        assert_eq!(s.heads[0].reason, StopReason::Patience);
        // Two heads, one after the other; the second still improving at its budget.
        let mut c = curve(&[2.0, 1.0, 1.5]);
        c.extend(curve(&[3.0, 2.5, 2.0, 1.9]));
        let s = StageStop::of(rule, &c);
        assert_eq!(s.heads.len(), 2);
        assert_eq!(s.heads[0].reason, StopReason::Patience);
        assert_eq!(s.heads[1].reason, StopReason::Budget);
        assert!(s.describe().starts_with("head 0: 3 epochs"));
        // A step rule is cut by its cap, or not.
        let cut = StageStop::of(
            StopRule::Steps {
                by_rule: 30_000,
                max_steps: 20_000,
            },
            &[],
        );
        assert!(cut.at_budget());
        let whole = StageStop::of(
            StopRule::Steps {
                by_rule: 15_000,
                max_steps: 20_000,
            },
            &[],
        );
        assert_eq!(whole.heads[0].reason, StopReason::Rule);
        assert_eq!(whole.heads[0].epochs, 15_000);
        assert_eq!(whole.describe(), "15000 steps, ended by its rule");
    }
}
