//! `lmbope config-reference`: writes the configuration reference (`docs/guide/configuration.md`)
//! generated from the documented config structs.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::output::write_or_check;

/// Arguments of `lmbope config-reference`.
#[derive(Args)]
pub struct ConfigReferenceArgs {
    /// Where the reference is written.
    #[arg(long, default_value = "docs/guide/configuration.md")]
    out: PathBuf,
    /// Write nothing; fail when OUT differs from what the code makes now.
    #[arg(long)]
    check: bool,
}

/// Runs `lmbope config-reference`.
pub fn run(a: ConfigReferenceArgs) -> Result<()> {
    let page = lmbope::algo::reference::train_config_reference();
    write_or_check(&a.out, &page, a.check, "lmbope config-reference")
}
