//! A data card for a finished generation: how it was made, the actors and datasets with their
//! returns and normalised scores beside D4RL v2's where D4RL has the dataset, the sha256 of
//! every file of every dataset, and the command that remakes it from the kept part.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::GenerateSummary;

/// D4RL v2's dataset scores (normalised mean episode return) per task and quality, as the
/// repository keeps them (`experiments/paper/d4rl_datasets.toml`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct D4rlDatasetScores {
    /// Where the numbers come from.
    pub source: String,
    /// Task -> quality -> normalised score.
    pub scores: BTreeMap<String, BTreeMap<String, f64>>,
}

/// Why a card could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CardError {
    /// A file could not be read.
    #[error("{file}: {detail}")]
    Read {
        /// The file.
        file: String,
        /// What failed.
        detail: String,
    },
}

fn read_err(p: &Path, e: impl std::fmt::Display) -> CardError {
    CardError::Read {
        file: p.display().to_string(),
        detail: e.to_string(),
    }
}

impl D4rlDatasetScores {
    /// Reads the scores file.
    pub fn read(path: &Path) -> Result<Self, CardError> {
        let text = std::fs::read_to_string(path).map_err(|e| read_err(path, e))?;
        toml::from_str(&text).map_err(|e| read_err(path, e))
    }
}

/// The sha256 of a file, in hex.
pub fn sha256_of(path: &Path) -> Result<String, CardError> {
    let mut f = std::fs::File::open(path).map_err(|e| read_err(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| read_err(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(format!("{:x}", h.finalize()))
}

/// Every file under `dir`, sorted, relative to it.
fn files_under(dir: &Path) -> Result<Vec<PathBuf>, CardError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| read_err(&d, e))? {
            let p = e.map_err(|e| read_err(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap_or(&p).to_path_buf());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The card of the generation in `run` (its `summary.json` and datasets under
/// `run/lmbope/`), with `kept` the folder its small part is kept in, for the remake command
/// (default `experiments/results/generated/TASK`).
pub fn data_card(
    run: &Path,
    kept: Option<&str>,
    d4rl: &D4rlDatasetScores,
) -> Result<String, CardError> {
    let sp = run.join("summary.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| read_err(&sp, e))?;
    let s: GenerateSummary = serde_json::from_str(&text).map_err(|e| read_err(&sp, e))?;
    let kept = kept.map_or_else(
        || format!("experiments/results/generated/{}", s.task),
        str::to_string,
    );
    let of_task = d4rl.scores.get(&s.task);
    let mut md = format!("# Data card: {}\n\n", s.task);
    md.push_str(&format!(
        "Made by `lmbope data generate` (D4RL's recipe): SAC for {} environment steps, \
         evaluated every {} steps; the actors below picked from its evaluations; random, medium \
         and expert datasets collected with them, medium-replay SAC's training episodes up to \
         the medium actor, medium-expert medium followed by expert. Scores are normalised with \
         {} (min {:.2}, max {:.2}).\n\n",
        s.sac_steps,
        s.learning_curve
            .windows(2)
            .next()
            .map_or(0, |w| w[1].0.saturating_sub(w[0].0)),
        s.reference_scores.source,
        s.reference_scores.min,
        s.reference_scores.max
    ));
    md.push_str("## Actors\n\n| quality | SAC step | evaluation return | normalised | measured again |\n|---|---|---|---|---|\n");
    for a in &s.actors {
        md.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:.1} |\n",
            a.quality, a.train_steps, a.eval_return, a.normalized_score, a.measured_return
        ));
    }
    md.push_str(&format!(
        "\n## Datasets\n\nD4RL v2's scores: {}.\n\n| dataset | episodes | transitions | mean \
         return | normalised | D4RL v2 | within 15% |\n|---|---|---|---|---|---|---|\n",
        d4rl.source
    ));
    let mut hashes = String::new();
    for d in &s.datasets {
        let theirs = of_task.and_then(|q| q.get(&d.quality)).copied();
        let within = match theirs {
            // Random: at the uniform policy; D4RL's are near 0 on a 0-100 scale.
            Some(t) if d.quality == "random" => {
                if (d.normalized_return_mean - t).abs() <= 5.0 {
                    "yes (random)".to_string()
                } else {
                    "no (random)".to_string()
                }
            }
            Some(t) => {
                let rel = (d.normalized_return_mean - t).abs() / t.abs().max(1e-9);
                format!(
                    "{} ({:+.0}%)",
                    if rel <= 0.15 { "yes" } else { "no" },
                    100.0 * (d.normalized_return_mean - t) / t.abs().max(1e-9)
                )
            }
            None => "-".into(),
        };
        md.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.1} | {} | {} |\n",
            d.dataset_id,
            d.episodes,
            d.transitions,
            d.return_mean,
            d.normalized_return_mean,
            theirs.map_or("-".into(), |t| format!("{t:.1}")),
            within
        ));
        let dir = run.join(&d.dataset_id);
        for f in files_under(&dir)? {
            let full = dir.join(&f);
            let bytes = std::fs::metadata(&full)
                .map_err(|e| read_err(&full, e))?
                .len();
            hashes.push_str(&format!(
                "| {}/{} | {} | `{}` |\n",
                d.dataset_id,
                f.display(),
                bytes,
                sha256_of(&full)?
            ));
        }
    }
    md.push_str("\n## Files\n\n| file | bytes | sha256 |\n|---|---|---|\n");
    md.push_str(&hashes);
    md.push_str(&format!(
        "\n## Remake\n\nFrom the kept part (`{kept}`: settings, learning curve, actors), on any \
         machine:\n\n```sh\nlmbope data generate --task {} --kept {kept} --out runs/gen/{}\n```\n\n\
         The kept actors collect random, medium and expert again and SAC is trained again only \
         as far as the medium actor (medium-replay). Everything is seeded; the remake's \
         `summary.json` lists every figure that came out otherwise (floating point differs \
         between CPUs with and without AVX-512), and the sha256 above say whether the files \
         are these.\n",
        s.task, s.task
    ));
    Ok(md)
}
