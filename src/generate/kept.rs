//! The kept part of a generation: what a repository can hold of a `data generate` run, so that
//! nothing expensive lives only on one machine. [`keep`] copies it out of a run folder, while
//! the run goes on or after it ended; [`restore`] puts it into a new folder, where `data
//! generate` carries the run on.
//!
//! Layout of a kept folder (the run folder's own names, less everything large):
//! - `generate.toml`: the settings;
//! - `sac/config.json`, `sac/eval.jsonl`: the SAC run's settings and learning curve (each
//!   record's `actor` names `actors/step_NNNNNNNN.safetensors`, relative to `sac/`);
//! - `sac/actors/`: the evaluated actors that can still be picked, which are those whose
//!   evaluation reached the best so far: a quality's actor is the first evaluation past a mark
//!   below the best, and every evaluation before it returned less, so it set a new best;
//! - `sac/checkpoint/`: the latest checkpoint without its replay buffer (a *portable*
//!   checkpoint: networks, Adam states, counters, generator states), a few MB;
//! - once the run has finished: `summary.json` and `policies/` (the four chosen actors).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::GenerateError;
use crate::sac::{EvalRecord, read_evals, write_evals};

/// What [`keep`] copied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeptProgress {
    /// Step of the portable checkpoint kept.
    pub step: usize,
    /// Evaluations on the kept learning curve (those up to that step).
    pub evaluations: usize,
    /// Steps of the kept actors (the evaluations that reached the best so far).
    pub actor_steps: Vec<usize>,
    /// Whether the generation had finished (summary and policies kept too).
    pub finished: bool,
    /// Bytes in the kept folder.
    pub bytes: u64,
}

fn other(e: impl std::fmt::Display) -> GenerateError {
    GenerateError::Other(e.to_string())
}

fn at(path: &Path, e: impl std::fmt::Display) -> GenerateError {
    GenerateError::Other(format!("{}: {e}", path.display()))
}

/// The step of the checkpoint in `ckpt` (a SAC run's `checkpoint/` folder), if there is one.
fn checkpoint_step(ckpt: &Path) -> Result<Option<usize>, GenerateError> {
    let run = ckpt.parent().unwrap_or(ckpt);
    Ok(crate::sac::checkpoint_info(run)?.map(|i| i.step))
}

/// The evaluations that reached the best return so far: the only ones the generator can
/// pick for a quality (see the module's docs).
pub fn record_setters(evals: &[EvalRecord]) -> Vec<&EvalRecord> {
    let mut best = f64::NEG_INFINITY;
    evals
        .iter()
        .filter(|e| {
            let setter = e.mean_return >= best;
            best = best.max(e.mean_return);
            setter
        })
        .collect()
}

/// Copies the checkpoint in `from` without its replay buffer into `to` (replaced whole);
/// `None` when `from` was replaced while it was read (nothing is changed then).
fn copy_portable(from: &Path, to: &Path) -> Result<Option<()>, GenerateError> {
    let state = |p: &Path| std::fs::read_to_string(p.join("state.json")).map_err(|e| at(p, e));
    let before = state(from)?;
    let tmp = crate::atomic_file::temp_sibling(to);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| at(&tmp, e))?;
    let copied = (|| -> std::io::Result<()> {
        for entry in std::fs::read_dir(from)? {
            let entry = entry?;
            if entry.file_name() != "replay.bin" && entry.file_type()?.is_file() {
                std::fs::copy(entry.path(), tmp.join(entry.file_name()))?;
            }
        }
        Ok(())
    })();
    // The generator replaces its checkpoint folder whole (a rename); a copy that straddled
    // one has files of two checkpoints, or lost some: it is thrown away and made again.
    let after = state(from).ok();
    if copied.is_err() || after.as_deref() != Some(before.as_str()) || state(&tmp)? != before {
        let _ = std::fs::remove_dir_all(&tmp);
        return Ok(None);
    }
    let old = to.with_file_name("checkpoint.old");
    let _ = std::fs::remove_dir_all(&old);
    if to.exists() {
        std::fs::rename(to, &old).map_err(|e| at(to, e))?;
    }
    std::fs::rename(&tmp, to).map_err(|e| at(to, e))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(Some(()))
}

fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| match e.file_type() {
                    Ok(t) if t.is_dir() => folder_bytes(&e.path()),
                    _ => e.metadata().map_or(0, |m| m.len()),
                })
                .sum()
        })
        .unwrap_or(0)
}

/// Copies the kept part of the generation in `out` to `kept` (see the module's docs). Safe
/// to call while the generation runs and as often as wanted: each call brings `kept` up to
/// the latest checkpoint. Refused when `kept` holds another run (other settings) or one that
/// is further on than `out`.
pub fn keep(out: &Path, kept: &Path) -> Result<KeptProgress, GenerateError> {
    let sac = out.join("sac");
    let settings = out.join("generate.toml");
    let settings_text = std::fs::read_to_string(&settings).map_err(|e| {
        at(
            &settings,
            format!("{e} (expected the folder of a `data generate` run)"),
        )
    })?;
    let kept_settings = kept.join("generate.toml");
    if kept_settings.exists() {
        let kept_text =
            std::fs::read_to_string(&kept_settings).map_err(|e| at(&kept_settings, e))?;
        // Compared as settings, not as text: a kept file laid out by hand is the same run.
        let parse = |text: &str, path: &Path| {
            toml::from_str::<super::GenerateFile>(text).map_err(|e| at(path, e))
        };
        if parse(&kept_text, &kept_settings)? != parse(&settings_text, &settings)? {
            return Err(at(
                &kept_settings,
                format!(
                    "holds another generation's settings than {}; keep into another folder",
                    settings.display()
                ),
            ));
        }
    }
    let ckpt = sac.join("checkpoint");
    let step = checkpoint_step(&ckpt)?.ok_or_else(|| {
        at(
            &ckpt,
            "no checkpoint yet: the run keeps its first one after `checkpoint_every` steps",
        )
    })?;
    if let Some(kept_step) = checkpoint_step(&kept.join("sac/checkpoint"))?
        && kept_step > step
    {
        return Err(at(
            kept,
            format!(
                "its checkpoint is at step {kept_step}, further than {}'s {step}: it is another run's, or this run's from another machine",
                out.display()
            ),
        ));
    }
    let kept_sac = kept.join("sac");
    std::fs::create_dir_all(kept_sac.join("actors")).map_err(|e| at(&kept_sac, e))?;
    crate::atomic_file::write(&kept_settings, settings_text.as_bytes())
        .map_err(|e| at(&kept_settings, e))?;
    crate::atomic_file::copy(&sac.join("config.json"), &kept_sac.join("config.json"))
        .map_err(|e| at(&sac.join("config.json"), e))?;
    let mut tries = 0;
    while copy_portable(&ckpt, &kept_sac.join("checkpoint"))?.is_none() {
        tries += 1;
        if tries == 5 {
            return Err(at(&ckpt, "replaced during every one of 5 copies"));
        }
    }
    // The checkpoint kept may be a later one than the step read above.
    let step = checkpoint_step(&kept_sac.join("checkpoint"))?.unwrap_or(step);
    let mut evals = read_evals(&sac.join("eval.jsonl"))?;
    evals.retain(|e| e.step <= step);
    let mut actor_steps = Vec::new();
    for e in record_setters(&evals) {
        let name = format!("step_{:08}.safetensors", e.step);
        let to = kept_sac.join("actors").join(&name);
        if !to.exists() {
            let from = sac.join("actors").join(&name);
            crate::atomic_file::copy(&from, &to).map_err(|x| at(&from, x))?;
        }
        actor_steps.push(e.step);
    }
    for e in &mut evals {
        e.actor = format!("actors/step_{:08}.safetensors", e.step);
    }
    write_evals(&kept_sac.join("eval.jsonl"), &evals)?;
    let summary = out.join("summary.json");
    let finished = summary.exists();
    if finished {
        std::fs::create_dir_all(kept.join("policies")).map_err(|e| at(kept, e))?;
        for q in ["low", "medium", "medium-expert", "expert"] {
            let name = format!("sac-{q}.safetensors");
            let from = out.join("policies").join(&name);
            crate::atomic_file::copy(&from, &kept.join("policies").join(&name))
                .map_err(|e| at(&from, e))?;
        }
        crate::atomic_file::copy(&summary, &kept.join("summary.json"))
            .map_err(|e| at(&summary, e))?;
    }
    Ok(KeptProgress {
        step,
        evaluations: evals.len(),
        actor_steps,
        finished,
        bytes: folder_bytes(kept),
    })
}

/// Whether `kept` holds an unfinished run's kept part (a portable checkpoint, no summary).
pub fn is_unfinished(kept: &Path) -> bool {
    kept.join("sac/checkpoint/state.json").exists() && !kept.join("summary.json").exists()
}

/// Puts the kept part of an unfinished generation into `out`, so that `data generate` goes
/// on from its portable checkpoint (the replay buffer refills first; see `sac::train`).
/// `out` must not hold another run; when it already holds this run at or past the kept
/// step (a machine that kept its folder), it is left as it is. Returns the step SAC goes on
/// from, and whether anything was restored.
pub fn restore(kept: &Path, out: &Path) -> Result<(usize, bool), GenerateError> {
    let kept_sac = kept.join("sac");
    let step = checkpoint_step(&kept_sac.join("checkpoint"))?
        .ok_or_else(|| at(kept, "expected a kept run with sac/checkpoint/state.json"))?;
    let sac = out.join("sac");
    if let Some(local) = checkpoint_step(&sac.join("checkpoint"))? {
        if local >= step {
            return Ok((local, false));
        }
        return Err(at(
            out,
            format!(
                "holds a SAC run at step {local}, behind the kept step {step}: restore into a new folder"
            ),
        ));
    }
    if sac.join("config.json").exists() {
        return Err(at(
            out,
            "holds a SAC run without a checkpoint: restore into a new folder",
        ));
    }
    std::fs::create_dir_all(sac.join("actors")).map_err(|e| at(&sac, e))?;
    std::fs::create_dir_all(sac.join("episodes")).map_err(|e| at(&sac, e))?;
    for (from, to) in [
        (kept.join("generate.toml"), out.join("generate.toml")),
        (kept_sac.join("config.json"), sac.join("config.json")),
    ] {
        crate::atomic_file::copy(&from, &to).map_err(|e| at(&from, e))?;
    }
    let actors: Vec<PathBuf> = std::fs::read_dir(kept_sac.join("actors"))
        .map_err(|e| at(&kept_sac.join("actors"), e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    for a in actors {
        if let Some(name) = a.file_name() {
            crate::atomic_file::copy(&a, &sac.join("actors").join(name)).map_err(|e| at(&a, e))?;
        }
    }
    let mut evals = read_evals(&kept_sac.join("eval.jsonl"))?;
    for e in &mut evals {
        e.actor = sac
            .join("actors")
            .join(format!("step_{:08}.safetensors", e.step))
            .display()
            .to_string();
    }
    write_evals(&sac.join("eval.jsonl"), &evals)?;
    let tmp = crate::atomic_file::temp_sibling(&sac.join("checkpoint"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| at(&tmp, e))?;
    for entry in std::fs::read_dir(kept_sac.join("checkpoint")).map_err(|e| at(kept, e))? {
        let entry = entry.map_err(other)?;
        std::fs::copy(entry.path(), tmp.join(entry.file_name()))
            .map_err(|e| at(&entry.path(), e))?;
    }
    std::fs::rename(&tmp, sac.join("checkpoint")).map_err(|e| at(&sac, e))?;
    // The training episodes before this step stayed on the machine that made them: the
    // folder's record of them starts here (medium-replay is trained again if it needs them).
    crate::sac::mark_carried_over(&sac)?;
    Ok((step, true))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval(step: usize, r: f64) -> EvalRecord {
        EvalRecord {
            step,
            mean_return: r,
            std_return: 0.0,
            normalized_score: 0.0,
            wall_secs: 0.0,
            steps_per_sec: 0.0,
            actor: String::new(),
        }
    }

    /// Every actor the generator could pick, for any fractions, is among the kept ones.
    #[test]
    fn the_kept_actors_cover_every_possible_pick() {
        let curve: Vec<EvalRecord> = [
            23.0, 255.0, 376.0, 357.0, 655.0, 305.0, 803.0, 803.0, 671.0, 2381.0, 1961.0,
        ]
        .iter()
        .enumerate()
        .map(|(i, &r)| eval(10_000 * (i + 1), r))
        .collect();
        let kept: Vec<usize> = record_setters(&curve).iter().map(|e| e.step).collect();
        assert_eq!(
            kept,
            vec![10_000, 20_000, 30_000, 50_000, 70_000, 80_000, 100_000]
        );
        let best = 2381.0;
        for k in 0..=100 {
            let target = best * f64::from(k) / 100.0;
            let pick = curve
                .iter()
                .find(|e| e.mean_return >= target)
                .expect("pick");
            assert!(
                kept.contains(&pick.step),
                "fraction {k}%: step {}",
                pick.step
            );
        }
    }
}
