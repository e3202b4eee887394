//! `lmbope results`: writes the results page (`docs/results.md`: Table I beside the paper, the
//! claims judged) and the README's block of claim counts from the kept experiments and the
//! paper's numbers that a manifest names.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use clap::Args;
use lmbope::experiment::figure_claims::figures_markdown;
use lmbope::experiment::results_page::{
    README_BLOCK, README_FIGURES_BLOCK, results_page, table1, with_block, with_readme_block,
};

use crate::output::write_or_check;

/// Arguments of `lmbope results`.
#[derive(Args)]
pub struct ResultsArgs {
    /// The manifest naming each task's kept experiment and the paper's table.
    #[arg(long, default_value = "experiments/results.toml")]
    manifest: PathBuf,
    /// Where the page is written.
    #[arg(long, default_value = "docs/results.md")]
    out: PathBuf,
    /// The README whose block between `<!-- results:claims -->` and `<!-- results:end -->`
    /// gets the claims' counts (and, when the manifest names figure claims, the block between
    /// `<!-- results:figures -->` and `<!-- results:figures-end -->` the figures' table);
    /// `none` leaves every README alone.
    #[arg(long, default_value = "README.md")]
    readme: PathBuf,
    /// Write nothing; fail when a file differs from what the kept results make now.
    #[arg(long)]
    check: bool,
}

/// Runs `lmbope results`.
pub fn run(a: ResultsArgs) -> Result<()> {
    let t = table1(&a.manifest)?;
    let readme = if a.readme.as_os_str() == "none" {
        None
    } else {
        let text = std::fs::read_to_string(&a.readme)
            .with_context(|| format!("reading {}", a.readme.display()))?;
        let updated = with_readme_block(&text, &t.claims_counts_markdown()).ok_or_else(|| {
            anyhow!(
                "{}: no block between '{}' and '{}' for the claims' counts (give --readme none \
                 to leave it out)",
                a.readme.display(),
                README_BLOCK.0,
                README_BLOCK.1
            )
        })?;
        let updated = if t.figures.is_empty() {
            updated
        } else {
            with_block(
                &updated,
                README_FIGURES_BLOCK,
                &figures_markdown(&t.figures),
            )
            .ok_or_else(|| {
                anyhow!(
                    "{}: no block between '{}' and '{}' for the figures' table (give \
                         --readme none to leave it out)",
                    a.readme.display(),
                    README_FIGURES_BLOCK.0,
                    README_FIGURES_BLOCK.1
                )
            })?
        };
        Some(updated)
    };
    write_or_check(
        &a.out,
        &results_page(&t, &a.manifest),
        a.check,
        "lmbope results",
    )?;
    if let Some(text) = readme {
        write_or_check(&a.readme, &text, a.check, "lmbope results")?;
    }
    Ok(())
}
