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
}
