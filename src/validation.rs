//! Valid ranges of settings, checked in one pass over a resolved configuration before any
//! long work: a value outside its range is refused naming the key (`planner.kappa`), the
//! value and the range, and never reaches `run.json`.
//!
//! Each config struct implements [`Validate`]; its docs state each key's range, and its
//! [`Validate::check`] is where that range is enforced.

/// One setting outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: expected {expected}")]
pub struct InvalidSetting {
    /// The dotted key (`planner.kappa`, `--episodes`).
    pub key: String,
    /// The value as given.
    pub value: String,
    /// The valid range, in words.
    pub expected: String,
}

/// Every setting of a configuration that is outside its range.
#[derive(Debug, Clone, PartialEq)]
pub struct InvalidSettings(pub Vec<InvalidSetting>);

impl std::fmt::Display for InvalidSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0.len();
        write!(
            f,
            "{n} setting{} outside {} valid range:",
            if n == 1 { "" } else { "s" },
            if n == 1 { "its" } else { "their" }
        )?;
        for e in &self.0 {
            write!(f, "\n  {e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for InvalidSettings {}

/// The range of a real-valued setting; every range also requires a finite value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Real {
    /// `>= lo`.
    AtLeast(f64),
    /// `> lo`.
    Above(f64),
    /// `[lo, hi]`.
    Closed(f64, f64),
    /// `(lo, hi]`.
    OpenClosed(f64, f64),
    /// `[lo, hi)`.
    ClosedOpen(f64, f64),
    /// `(lo, hi)`.
    Open(f64, f64),
}

impl Real {
    fn holds(self, v: f64) -> bool {
        v.is_finite()
            && match self {
                Self::AtLeast(lo) => v >= lo,
                Self::Above(lo) => v > lo,
                Self::Closed(lo, hi) => (lo..=hi).contains(&v),
                Self::OpenClosed(lo, hi) => v > lo && v <= hi,
                Self::ClosedOpen(lo, hi) => v >= lo && v < hi,
                Self::Open(lo, hi) => v > lo && v < hi,
            }
    }

    fn describe(self) -> String {
        match self {
            Self::AtLeast(lo) => format!("a finite number >= {lo}"),
            Self::Above(lo) => format!("a finite number > {lo}"),
            Self::Closed(lo, hi) => format!("a number in [{lo}, {hi}]"),
            Self::OpenClosed(lo, hi) => format!("a number in ({lo}, {hi}]"),
            Self::ClosedOpen(lo, hi) => format!("a number in [{lo}, {hi})"),
            Self::Open(lo, hi) => format!("a number in ({lo}, {hi})"),
        }
    }
}

/// Collects the settings outside their ranges under a key prefix.
#[derive(Debug, Default)]
pub struct Checker {
    prefix: Vec<String>,
    found: Vec<InvalidSetting>,
}

impl Checker {
    /// An empty checker.
    pub fn new() -> Self {
        Self::default()
    }

    fn key(&self, name: &str) -> String {
        let mut k = self.prefix.join(".");
        if !k.is_empty() {
            k.push('.');
        }
        k.push_str(name);
        k
    }

    fn refuse(&mut self, name: &str, value: String, expected: String) {
        let key = self.key(name);
        self.found.push(InvalidSetting {
            key,
            value,
            expected,
        });
    }

    /// Checks the settings of `section` under the key prefix `name`.
    pub fn section(&mut self, name: &str, section: &dyn Validate) {
        self.prefix.push(name.to_string());
        section.check(self);
        self.prefix.pop();
    }

    /// A count of at least `min`.
    pub fn count(&mut self, name: &str, v: usize, min: usize) {
        if v < min {
            self.refuse(name, v.to_string(), format!("an integer >= {min}"));
        }
    }

    /// A count of at most `max` (with [`Self::count`] for the lower end).
    pub fn count_at_most(&mut self, name: &str, v: usize, max: usize, why: &str) {
        if v > max {
            self.refuse(name, v.to_string(), format!("an integer <= {max} ({why})"));
        }
    }

    /// A real number in `range`.
    pub fn real(&mut self, name: &str, v: f64, range: Real) {
        if !range.holds(v) {
            self.refuse(name, v.to_string(), range.describe());
        }
    }

    /// Layer sizes, each at least 1.
    pub fn layers(&mut self, name: &str, v: &[usize]) {
        if v.contains(&0) {
            self.refuse(
                name,
                format!("{v:?}"),
                "layer sizes >= 1 each (an empty list: no hidden layer)".into(),
            );
        }
    }

    /// The settings every gradient-trained model shares: `learning_rate` > 0, `batch_size` >= 1
    /// and `validation_fraction` in (0, 1).
    pub fn optimiser(&mut self, learning_rate: f64, batch_size: usize, validation_fraction: f64) {
        self.real("learning_rate", learning_rate, Real::Above(0.0));
        self.count("batch_size", batch_size, 1);
        self.real(
            "validation_fraction",
            validation_fraction,
            Real::Open(0.0, 1.0),
        );
    }

    /// A setting that is invalid for a reason other than its range.
    pub fn other(&mut self, name: &str, value: String, expected: &str) {
        self.refuse(name, value, expected.to_string());
    }

    /// Ok when nothing was refused, else every refusal.
    pub fn finish(self) -> Result<(), InvalidSettings> {
        if self.found.is_empty() {
            Ok(())
        } else {
            Err(InvalidSettings(self.found))
        }
    }
}

/// A configuration whose settings have documented ranges.
pub trait Validate {
    /// Reports each setting outside its range to `c` (keys relative to this section).
    fn check(&self, c: &mut Checker);

    /// Every setting outside its range, or Ok.
    fn validate(&self) -> Result<(), InvalidSettings> {
        let mut c = Checker::new();
        self.check(&mut c);
        c.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Inner {
        rate: f64,
    }
    impl Validate for Inner {
        fn check(&self, c: &mut Checker) {
            c.real("rate", self.rate, Real::Above(0.0));
        }
    }
    struct Outer {
        n: usize,
        inner: Inner,
    }
    impl Validate for Outer {
        fn check(&self, c: &mut Checker) {
            c.count("n", self.n, 1);
            c.section("inner", &self.inner);
        }
    }

    #[test]
    fn every_refusal_names_its_dotted_key_value_and_range() {
        let ok = Outer {
            n: 1,
            inner: Inner { rate: 0.1 },
        };
        assert!(ok.validate().is_ok());
        let bad = Outer {
            n: 0,
            inner: Inner { rate: f64::NAN },
        };
        let e = bad.validate().expect_err("two refusals");
        assert_eq!(e.0.len(), 2);
        assert_eq!(e.0[0].key, "n");
        assert_eq!(e.0[1].key, "inner.rate");
        let text = e.to_string();
        assert!(
            text.contains("inner.rate = NaN: expected a finite number > 0"),
            "{text}"
        );
        assert!(text.contains("n = 0: expected an integer >= 1"), "{text}");
    }

    #[test]
    fn ranges_hold_at_their_ends_as_documented() {
        let table = [
            (Real::AtLeast(0.0), 0.0, true),
            (Real::AtLeast(0.0), -1e-9, false),
            (Real::AtLeast(0.0), f64::INFINITY, false),
            (Real::Above(0.0), 0.0, false),
            (Real::Closed(0.0, 1.0), 1.0, true),
            (Real::Closed(0.0, 1.0), 1.5, false),
            (Real::OpenClosed(0.0, 1.0), 0.0, false),
            (Real::OpenClosed(0.0, 1.0), 1.0, true),
            (Real::ClosedOpen(0.0, 1.0), 1.0, false),
            (Real::ClosedOpen(0.0, 1.0), 0.0, true),
            (Real::Open(0.0, 1.0), 0.5, true),
            (Real::Open(0.0, 1.0), 1.0, false),
        ];
        for (range, v, holds) in table {
            assert_eq!(range.holds(v), holds, "{range:?} {v}");
        }
    }
}
