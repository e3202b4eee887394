//! Component swaps: which trained part of a run makes its score? Two runs of one algorithm and
//! task (two training seeds, say) are copied, each given the other's file of one component
//! (`bc`, `q_b`, `latent`, ...); evaluating both tells whether the score follows the
//! component. A component carries its own input standardisation, so it moves as it is, and
//! loading refuses one whose metadata is of another algorithm, task or size. In latent runs
//! every component reads its own run's latent states, so they swap only between runs that
//! share the latent model.

use std::path::{Path, PathBuf};

use super::checkpoint::{RunError, RunManifest, component_path};

/// The two swapped runs a swap makes under its output folder.
#[derive(Debug, Clone, PartialEq)]
pub struct SwappedRuns {
    /// Run A with B's component: `OUT/a-with-b-COMPONENT`.
    pub a_with_b: PathBuf,
    /// Run B with A's component: `OUT/b-with-a-COMPONENT`.
    pub b_with_a: PathBuf,
}

/// The folders a swap of `component` makes under `out`.
pub fn swapped_paths(out: &Path, component: &str) -> SwappedRuns {
    SwappedRuns {
        a_with_b: out.join(format!("a-with-b-{component}")),
        b_with_a: out.join(format!("b-with-a-{component}")),
    }
}

fn io(p: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Io {
        file: p.display().to_string(),
        detail: e.to_string(),
    }
}

/// Copies a run's files (not its evaluations or sweeps) from `from` into `to`.
fn copy_run(from: &Path, to: &Path) -> Result<(), RunError> {
    std::fs::create_dir_all(to).map_err(|e| io(to, e))?;
    for entry in std::fs::read_dir(from).map_err(|e| io(from, e))? {
        let entry = entry.map_err(|e| io(from, e))?;
        let name = entry.file_name();
        if name == "eval" || name == "sweep" || name.to_string_lossy().starts_with('.') {
            continue;
        }
        let (src, dst) = (entry.path(), to.join(&name));
        if entry.file_type().map_err(|e| io(&src, e))?.is_dir() {
            copy_run(&src, &dst)?;
        } else {
            std::fs::copy(&src, &dst).map_err(|e| io(&src, e))?;
        }
    }
    Ok(())
}

/// Makes the two swapped runs of `component` under `out` (each whole or not at all: built
/// under a temporary name, then renamed). A swapped run already there is kept, so a killed
/// swap resumes. The runs must be of one algorithm and task and both hold the component.
pub fn swap_component(
    a: &Path,
    b: &Path,
    component: &str,
    out: &Path,
) -> Result<SwappedRuns, RunError> {
    let (ma, mb) = (RunManifest::read(a)?, RunManifest::read(b)?);
    if (ma.algo, &ma.task) != (mb.algo, &mb.task) {
        return Err(RunError::Mismatch {
            file: RunManifest::path(b).display().to_string(),
            detail: format!(
                "a {} run of {}, {} a {} run of {}: a component swaps between runs of one \
                 algorithm and task",
                mb.algo,
                mb.task,
                a.display(),
                ma.algo,
                ma.task
            ),
        });
    }
    for run in [a, b] {
        let p = component_path(run, component);
        if !p.exists() {
            return Err(RunError::Mismatch {
                file: p.display().to_string(),
                detail: format!("missing: {} has no component '{component}'", run.display()),
            });
        }
    }
    // In a latent run every other component reads the latent states of its own run's encoder:
    // another run's BC or critic would read coordinates it was not trained on (shapes agree,
    // so nothing else would stop it).
    if ma.algo.latent() {
        let (la, lb) = (component_path(a, "latent"), component_path(b, "latent"));
        let same = std::fs::read(&la)
            .ok()
            .zip(std::fs::read(&lb).ok())
            .is_some_and(|(x, y)| x == y);
        if !same {
            return Err(RunError::Mismatch {
                file: lb.display().to_string(),
                detail: format!(
                    "differs from {}: in a {} run every component reads its own latent model's \
                     states, so '{component}' swaps only between runs of one latent model",
                    la.display(),
                    ma.algo
                ),
            });
        }
    }
    let paths = swapped_paths(out, component);
    for (base, donor, dir) in [(a, b, &paths.a_with_b), (b, a, &paths.b_with_a)] {
        if RunManifest::path(dir).exists() {
            continue;
        }
        let tmp = crate::atomic_file::temp_sibling(dir);
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
        }
        copy_run(base, &tmp)?;
        let donated = component_path(donor, component);
        std::fs::copy(&donated, component_path(&tmp, component)).map_err(|e| io(&donated, e))?;
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| io(dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| io(dir, e))?;
    }
    Ok(paths)
}
