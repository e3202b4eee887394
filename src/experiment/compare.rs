//! Comparing experiments: the reports of several output folders (versions of an experiment,
//! or experiments over other extrinsic qualities) aligned group by group, (dataset, variant,
//! swept value), as one table.

use super::Group;
use super::report::Report;

/// A group's place in a comparison: (dataset, variant, swept value).
pub type GroupKey = (String, String, Option<String>);

/// The key of a group.
pub fn group_key(g: &Group) -> GroupKey {
    (g.dataset.clone(), g.variant.clone(), g.sweep_value.clone())
}

/// Reports aligned by group.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Every group of any report, in the order first seen (a group's index is its x in the
    /// recording's `summary/score`).
    pub keys: Vec<GroupKey>,
    /// The groups no other report has, as the table lists them.
    pub lonely: Vec<String>,
    /// The table: a row per group, a column per report (mean ± spread over seeds, episodes).
    pub markdown: String,
}

/// Errors of comparisons.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompareError {
    /// No group has finished cells in two of the reports.
    #[error(
        "cannot align {0}: no (dataset, variant, swept value) has finished cells in two of \
         them; compare versions of one experiment, or experiments over the same datasets and \
         variants"
    )]
    NothingShared(String),
}

/// Aligns `reports` (each with its label) group by group; refused when no group is in two of
/// them.
pub fn compare_reports(reports: &[(&str, &Report)]) -> Result<Comparison, CompareError> {
    let mut keys: Vec<GroupKey> = Vec::new();
    for (_, rep) in reports {
        for g in &rep.groups {
            if !keys.contains(&group_key(g)) {
                keys.push(group_key(g));
            }
        }
    }
    let holders = |k: &GroupKey| {
        reports
            .iter()
            .filter(|(_, r)| r.groups.iter().any(|g| &group_key(g) == k))
            .count()
    };
    if !keys.iter().any(|k| holders(k) > 1) {
        let labels: Vec<&str> = reports.iter().map(|(l, _)| *l).collect();
        return Err(CompareError::NothingShared(labels.join(", ")));
    }
    let mut md = format!(
        "# Comparison\n\nNormalised score, mean ± spread over seeds (episodes); group index \
         in brackets (the x of `summary/score`).\n\n| group | {} |\n|---{}|\n",
        reports
            .iter()
            .map(|(l, _)| *l)
            .collect::<Vec<_>>()
            .join(" | "),
        "|---".repeat(reports.len())
    );
    let mut lonely = Vec::new();
    for (i, k) in keys.iter().enumerate() {
        let value = k.2.as_ref().map_or(String::new(), |v| format!(" = {v}"));
        md.push_str(&format!("| [{i}] {} / {}{value} |", k.0, k.1));
        for (_, rep) in reports {
            match rep.groups.iter().find(|g| &group_key(g) == k) {
                Some(g) => md.push_str(&format!(
                    " {:.1} ± {:.1} ({}) |",
                    g.score_mean, g.score_spread, g.episodes
                )),
                None => md.push_str(" - |"),
            }
        }
        md.push('\n');
        if holders(k) < 2 {
            lonely.push(format!("[{i}] {} / {}{value}", k.0, k.1));
        }
    }
    if !lonely.is_empty() {
        md.push_str(&format!(
            "\nNo counterpart in another folder: {}.\n",
            lonely.join("; ")
        ));
    }
    Ok(Comparison {
        keys,
        lonely,
        markdown: md,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(dataset: &str, variant: &str, score: f64) -> Group {
        Group {
            dataset: dataset.into(),
            variant: variant.into(),
            sweep_value: None,
            seeds: vec![0, 1],
            score_mean: score,
            score_spread: 1.0,
            converged_p_t: None,
            ess_fraction: None,
            episodes: 4,
            train_secs: 0.0,
            eval_secs: 0.0,
            stage_secs: Default::default(),
            other_score_mean: None,
        }
    }

    fn report(groups: Vec<Group>) -> Report {
        Report {
            groups,
            ..Default::default()
        }
    }

    #[test]
    fn reports_align_by_group_and_name_the_lonely_ones() {
        let a = report(vec![group("d", "mbop", 10.0), group("d", "bc", 5.0)]);
        let b = report(vec![group("d", "mbop", 12.0), group("e", "mbop", 1.0)]);
        let c = compare_reports(&[("a", &a), ("b", &b)]).expect("aligned");
        assert_eq!(c.keys.len(), 3);
        assert!(
            c.markdown
                .contains("| [0] d / mbop | 10.0 ± 1.0 (4) | 12.0 ± 1.0 (4) |"),
            "{}",
            c.markdown
        );
        assert!(c.markdown.contains("| [1] d / bc | 5.0 ± 1.0 (4) | - |"));
        assert_eq!(c.lonely, vec!["[1] d / bc", "[2] e / mbop"]);
        let e = compare_reports(&[("a", &a), ("x", &report(vec![group("z", "bc", 1.0)]))])
            .expect_err("nothing shared")
            .to_string();
        assert!(e.contains("cannot align a, x"), "{e}");
    }
}
