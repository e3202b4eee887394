//! `lmbope results`: writes the results page (`docs/results.md`: Table I beside the paper, the
//! claims judged) and the README's block of claim counts from the kept experiments and the
//! paper's numbers that a manifest names.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use lmbope::experiment::results_page::{README_BLOCK, results_page, table1, with_readme_block};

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
    /// gets the claims' counts; `none` leaves every README alone.
    #[arg(long, default_value = "README.md")]
    readme: PathBuf,
    /// Write nothing; fail when a file differs from what the kept results make now.
    #[arg(long)]
    check: bool,
}

/// The first line where `old` and `new` differ, as (line number, old line, new line).
fn first_difference<'a>(old: &'a str, new: &'a str) -> Option<(usize, &'a str, &'a str)> {
    let n = old.lines().count().max(new.lines().count());
    let pad = std::iter::repeat("");
    old.lines()
        .chain(pad.clone())
        .zip(new.lines().chain(pad))
        .take(n)
        .enumerate()
        .find(|(_, (a, b))| a != b)
        .map(|(i, (a, b))| (i + 1, a, b))
}

/// Writes `text` to `path`, or with `check` fails where the file holds something else.
fn write_or_check(path: &Path, text: &str, check: bool) -> Result<()> {
    if !check {
        lmbope::algo::checkpoint::write_atomic(path, text.as_bytes())?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    let now =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    if let Some((line, old, new)) = first_difference(&now, text) {
        bail!(
            "{} differs from what the kept results make now, first at line {line}:\n  file: \
             {old}\n  now:  {new}\nrun `lmbope results` to write it",
            path.display()
        );
    }
    println!("{} is what the kept results make", path.display());
    Ok(())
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
        Some(updated)
    };
    write_or_check(&a.out, &results_page(&t, &a.manifest), a.check)?;
    if let Some(text) = readme {
        write_or_check(&a.readme, &text, a.check)?;
    }
    Ok(())
}
