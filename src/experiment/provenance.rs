//! What produced a cell's result: the code (git commit and whether the tree was dirty when
//! the binary was built, library version), the invocation (command line, host), the times and
//! the seed. The library cannot know which commit its caller was built from, so the caller
//! supplies an [`Invocation`].

use serde::{Deserialize, Serialize};

/// What the caller knows of itself.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Invocation {
    /// The git commit the binary was built from ("unknown" outside a repository).
    pub git_commit: String,
    /// Whether the working tree had uncommitted changes when it was built (None: unknown).
    pub git_dirty: Option<bool>,
    /// The command line, arguments in order.
    pub command_line: Vec<String>,
}

/// The provenance of one cell's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The git commit of the code.
    pub git_commit: String,
    /// Whether the tree was dirty at build time.
    pub git_dirty: Option<bool>,
    /// The command line.
    pub command_line: Vec<String>,
    /// The machine's host name.
    pub host: String,
    /// When the cell started (RFC 3339, UTC).
    pub started: String,
    /// When it finished.
    pub finished: String,
    /// The library version.
    pub library_version: String,
    /// The cell's seed.
    pub seed: u64,
}

/// Now, as RFC 3339 in UTC with seconds.
pub fn now_utc() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

/// The host name (the kernel's, else `$HOSTNAME`, else "unknown").
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into())
}

impl Provenance {
    /// A cell's provenance: `inv` and this machine, from `started` to now.
    pub fn of(inv: &Invocation, started: String, seed: u64) -> Self {
        Self {
            git_commit: inv.git_commit.clone(),
            git_dirty: inv.git_dirty,
            command_line: inv.command_line.clone(),
            host: host_name(),
            started,
            finished: now_utc(),
            library_version: crate::algo::checkpoint::LIBRARY_VERSION.into(),
            seed,
        }
    }

    /// The fields as (name, value) text pairs, for recording properties and tables.
    pub fn fields(&self) -> Vec<(&'static str, String)> {
        vec![
            ("git_commit", self.git_commit.clone()),
            (
                "git_dirty",
                self.git_dirty.map_or("unknown".into(), |d| d.to_string()),
            ),
            ("command_line", self.command_line.join(" ")),
            ("host", self.host.clone()),
            ("started", self.started.clone()),
            ("finished", self.finished.clone()),
            ("library_version", self.library_version.clone()),
            ("seed", self.seed.to_string()),
        ]
    }
}
