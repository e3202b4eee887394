//! What produced a cell's result: the code (git commit and whether the tree was dirty when
//! the binary was built, library version), the invocation (command line, host, CPU), the times
//! and the seed. The library cannot know which commit its caller was built from, so the caller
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
    /// The CPU and the widest vector instructions it offers (e.g. "Intel(R) Xeon(R) Processor;
    /// avx512f"), because trained stages differ in floating point between machines whose GEMM
    /// kernels differ (AVX-512 against AVX2), and so do their scores. None in results written
    /// before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<String>,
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

/// This machine's CPU model (from `/proc/cpuinfo`, else "unknown") and the widest x86 vector
/// extension it offers: "avx512f", "avx2" or "baseline" (other architectures: their name).
pub fn cpu_description() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .filter(|m| !m.is_empty())
        .unwrap_or_else(|| "unknown".into());
    format!("{model}; {}", vector_extension())
}

#[cfg(target_arch = "x86_64")]
fn vector_extension() -> &'static str {
    if std::arch::is_x86_feature_detected!("avx512f") {
        "avx512f"
    } else if std::arch::is_x86_feature_detected!("avx2") {
        "avx2"
    } else {
        "baseline"
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn vector_extension() -> &'static str {
    std::env::consts::ARCH
}

impl Provenance {
    /// A cell's provenance: `inv` and this machine, from `started` to now.
    pub fn of(inv: &Invocation, started: String, seed: u64) -> Self {
        Self {
            git_commit: inv.git_commit.clone(),
            git_dirty: inv.git_dirty,
            command_line: inv.command_line.clone(),
            host: host_name(),
            cpu: Some(cpu_description()),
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
            ("cpu", self.cpu.clone().unwrap_or_else(|| "unknown".into())),
            ("started", self.started.clone()),
            ("finished", self.finished.clone()),
            ("library_version", self.library_version.clone()),
            ("seed", self.seed.to_string()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::{Invocation, Provenance};

    #[test]
    fn records_the_cpu_and_reads_results_written_without_it() {
        let p = Provenance::of(&Invocation::default(), super::now_utc(), 3);
        let cpu = p.cpu.clone().expect("a new provenance names the CPU");
        assert!(cpu.contains("; "), "model and vector extension: {cpu}");
        let json = serde_json::to_value(&p).expect("a provenance serialises");
        assert_eq!(json["cpu"], cpu.as_str());
        assert!(p.fields().iter().any(|(k, v)| *k == "cpu" && *v == cpu));
        // A result kept before the field existed still reads, and writes back without it.
        let mut old = json.clone();
        old.as_object_mut().expect("an object").remove("cpu");
        let back: Provenance =
            serde_json::from_value(old.clone()).expect("an old provenance reads");
        assert_eq!(back.cpu, None);
        assert_eq!(serde_json::to_value(&back).expect("serialises"), old);
    }
}
