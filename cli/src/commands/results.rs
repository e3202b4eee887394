//! `lmbope results`: writes the results page (`docs/results.md`: Table I beside the paper, the
//! claims judged) from the kept experiments and the paper's numbers that a manifest names.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

/// Arguments of `lmbope results`.
#[derive(Args)]
pub struct ResultsArgs {
    /// The manifest naming each task's kept experiment and the paper's table.
    #[arg(long, default_value = "experiments/results.toml")]
    manifest: PathBuf,
    /// Where the page is written.
    #[arg(long, default_value = "docs/results.md")]
    out: PathBuf,
    /// Write nothing; fail when OUT differs from the page the kept results make now.
    #[arg(long)]
    check: bool,
}

/// Runs `lmbope results`.
pub fn run(a: ResultsArgs) -> Result<()> {
    let page = lmbope::experiment::results_page::results_page(&a.manifest)?;
    if a.check {
        let now = std::fs::read_to_string(&a.out)
            .with_context(|| format!("reading {}", a.out.display()))?;
        if let Some((i, (old, new))) = now
            .lines()
            .chain(std::iter::repeat(""))
            .zip(page.lines().chain(std::iter::repeat("")))
            .take(now.lines().count().max(page.lines().count()))
            .enumerate()
            .find(|(_, (a, b))| a != b)
        {
            bail!(
                "{} differs from what the kept results make now, first at line {}:\n  file: \
                 {old}\n  now:  {new}\nrun `lmbope results` to write it",
                a.out.display(),
                i + 1
            );
        }
        println!("{} is what the kept results make", a.out.display());
        return Ok(());
    }
    lmbope::algo::checkpoint::write_atomic(&a.out, page.as_bytes())?;
    println!("wrote {}", a.out.display());
    Ok(())
}
