//! Episode logs in MCAP: one file per episode, JSON messages with JSON-schema channels (so
//! that Foxglove and other MCAP tools show them), and a reader that loads them back.
//!
//! Topics: `/episode/step` (one message per step: observation, action, reward, flags, and
//! optionally the MuJoCo state and what the planner computed) and `/episode/summary` (one
//! message at the end). Message times are simulated time since the episode's start. A file is
//! written under a temporary name and renamed when the episode is finished, so a killed run
//! leaves no half-written log.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::DatasetError;
use super::hdf5_io::{temp_sibling, write_err};

/// One step of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    /// Step index within the episode (0-based).
    pub step: usize,
    /// Observation before the action.
    pub obs: Vec<f64>,
    /// Action applied.
    pub action: Vec<f64>,
    /// Reward received.
    pub reward: f64,
    /// The step terminated the episode.
    pub terminated: bool,
    /// The step truncated the episode.
    pub truncated: bool,
    /// MuJoCo qpos before the step, if logged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qpos: Option<Vec<f64>>,
    /// MuJoCo qvel before the step, if logged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qvel: Option<Vec<f64>>,
    /// Whatever the planner reported for this step, if anything.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner: Option<Value>,
}

/// The end-of-episode message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Task name.
    pub task: String,
    /// The episode's seed.
    pub seed: u64,
    /// Steps taken.
    pub steps: usize,
    /// Sum of rewards.
    pub episode_return: f64,
    /// Normalised score, when the task has reference scores.
    pub normalized_score: Option<f64>,
    /// The observation after the last step.
    pub final_obs: Vec<f64>,
}

/// A whole episode log read back.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeLog {
    /// The steps in order.
    pub steps: Vec<StepLog>,
    /// The summary, present in every finished log.
    pub summary: Option<EpisodeSummary>,
}

const STEP_SCHEMA: &str = r#"{
  "title": "lmbope.StepLog", "type": "object",
  "properties": {
    "step": {"type": "integer"},
    "obs": {"type": "array", "items": {"type": "number"}},
    "action": {"type": "array", "items": {"type": "number"}},
    "reward": {"type": "number"},
    "terminated": {"type": "boolean"},
    "truncated": {"type": "boolean"},
    "qpos": {"type": "array", "items": {"type": "number"}},
    "qvel": {"type": "array", "items": {"type": "number"}},
    "planner": {"type": "object"}
  },
  "required": ["step", "obs", "action", "reward", "terminated", "truncated"]
}"#;

const SUMMARY_SCHEMA: &str = r#"{
  "title": "lmbope.EpisodeSummary", "type": "object",
  "properties": {
    "task": {"type": "string"}, "seed": {"type": "integer"}, "steps": {"type": "integer"},
    "episode_return": {"type": "number"}, "normalized_score": {"type": ["number", "null"]},
    "final_obs": {"type": "array", "items": {"type": "number"}}
  },
  "required": ["task", "seed", "steps", "episode_return", "final_obs"]
}"#;

/// What an MCAP writer error means: the I/O error inside it (mcap's own message for it,
/// "I/O error from writing, or reading a compression stream", hides the cause).
fn mcap_detail(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) if io.kind() == std::io::ErrorKind::StorageFull => {
            format!("the disk is full ({io})")
        }
        mcap::McapError::Io(io) => io.to_string(),
        other => other.to_string(),
    }
}

/// Streams one episode into an MCAP file; the temporary file goes when the writer is dropped
/// unfinished (a failed write, an error of the episode).
pub struct EpisodeLogWriter {
    /// None once finished.
    writer: Option<mcap::Writer<BufWriter<File>>>,
    tmp: PathBuf,
    out: PathBuf,
    step_channel: u16,
    summary_channel: u16,
    dt_nanos: u64,
    sequence: u32,
}

impl EpisodeLogWriter {
    /// Starts a log at `out` (written to a temporary name until [`Self::finish`]);
    /// `control_dt_secs` sets message times.
    pub fn create(out: &Path, task: &str, control_dt_secs: f64) -> Result<Self, DatasetError> {
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| write_err(out, e))?;
        }
        let tmp = temp_sibling(out);
        let file = File::create(&tmp).map_err(|e| write_err(out, e))?;
        let mcap_err = |e: mcap::McapError| write_err(out, mcap_detail(&e));
        let created = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("lmbope ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file));
        let writer = match created {
            Ok(w) => w,
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                return Err(mcap_err(e));
            }
        };
        // From here on an error drops `log`, which removes the temporary file.
        let mut log = Self {
            writer: Some(writer),
            tmp,
            out: out.to_path_buf(),
            step_channel: 0,
            summary_channel: 0,
            dt_nanos: (control_dt_secs * 1e9).round() as u64,
            sequence: 0,
        };
        let meta: BTreeMap<String, String> = [("task".to_string(), task.to_string())].into();
        let w = log.writer_mut()?;
        let s1 = w
            .add_schema("lmbope.StepLog", "jsonschema", STEP_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let s2 = w
            .add_schema(
                "lmbope.EpisodeSummary",
                "jsonschema",
                SUMMARY_SCHEMA.as_bytes(),
            )
            .map_err(mcap_err)?;
        let step_channel = w
            .add_channel(s1, "/episode/step", "json", &meta)
            .map_err(mcap_err)?;
        let summary_channel = w
            .add_channel(s2, "/episode/summary", "json", &meta)
            .map_err(mcap_err)?;
        log.step_channel = step_channel;
        log.summary_channel = summary_channel;
        Ok(log)
    }

    fn writer_mut(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, DatasetError> {
        let out = self.out.clone();
        self.writer
            .as_mut()
            .ok_or_else(|| write_err(&out, "the log is already finished"))
    }

    fn write(&mut self, channel: u16, step: usize, data: &[u8]) -> Result<(), DatasetError> {
        let t = step as u64 * self.dt_nanos;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.sequence += 1;
        let out = self.out.clone();
        self.writer_mut()?
            .write_to_known_channel(&header, data)
            .map_err(|e| write_err(&out, mcap_detail(&e)))
    }

    /// Appends one step.
    pub fn log_step(&mut self, step: &StepLog) -> Result<(), DatasetError> {
        let data = serde_json::to_vec(step).map_err(|e| write_err(&self.out, e))?;
        self.write(self.step_channel, step.step, &data)
    }

    /// Writes the summary, closes the file and moves it to its final name.
    pub fn finish(mut self, summary: &EpisodeSummary) -> Result<(), DatasetError> {
        let data = serde_json::to_vec(summary).map_err(|e| write_err(&self.out, e))?;
        self.write(self.summary_channel, summary.steps, &data)?;
        let out = self.out.clone();
        let mut w = self
            .writer
            .take()
            .ok_or_else(|| write_err(&out, "the log is already finished"))?;
        let closed = w.finish().map_err(|e| write_err(&out, mcap_detail(&e)));
        drop(w);
        closed
            .and_then(|_| std::fs::rename(&self.tmp, &out).map_err(|e| write_err(&out, e)))
            .inspect_err(|_| {
                let _ = std::fs::remove_file(&self.tmp);
            })
    }
}

impl Drop for EpisodeLogWriter {
    /// An unfinished log leaves no temporary file behind.
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            drop(w);
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Reads an episode log written by [`EpisodeLogWriter`].
pub fn read_episode_log(path: &Path) -> Result<EpisodeLog, DatasetError> {
    let bad = |detail: String| DatasetError::Metadata {
        file: path.display().to_string(),
        detail,
    };
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let mut steps = Vec::new();
    let mut summary = None;
    for msg in
        mcap::MessageStream::new(&bytes).map_err(|e| bad(format!("not an MCAP file: {e}")))?
    {
        let msg = msg.map_err(|e| bad(format!("reading MCAP: {e}")))?;
        match msg.channel.topic.as_str() {
            "/episode/step" => steps.push(
                serde_json::from_slice(&msg.data)
                    .map_err(|e| bad(format!("step message {}: {e}", msg.sequence)))?,
            ),
            "/episode/summary" => {
                summary = Some(
                    serde_json::from_slice(&msg.data)
                        .map_err(|e| bad(format!("summary message: {e}")))?,
                )
            }
            _ => {}
        }
    }
    Ok(EpisodeLog { steps, summary })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_reads_back_what_was_written() {
        let dir = std::env::temp_dir().join(format!("lmbope-mcap-{}", std::process::id()));
        let path = dir.join("ep.mcap");
        let mut w = EpisodeLogWriter::create(&path, "hopper", 0.008).expect("create");
        let steps: Vec<StepLog> = (0..3)
            .map(|t| StepLog {
                step: t,
                obs: vec![t as f64, 0.5],
                action: vec![0.1 * t as f64],
                reward: 1.0 + t as f64,
                terminated: t == 2,
                truncated: false,
                qpos: Some(vec![1.0; 2]),
                qvel: None,
                planner: (t == 1).then(|| serde_json::json!({"p_t": 0.25})),
            })
            .collect();
        for s in &steps {
            w.log_step(s).expect("step");
        }
        assert!(!path.exists(), "the log appears only when finished");
        let summary = EpisodeSummary {
            task: "hopper".into(),
            seed: 4,
            steps: 3,
            episode_return: 6.0,
            normalized_score: Some(0.8),
            final_obs: vec![3.0, 0.5],
        };
        w.finish(&summary).expect("finish");
        let log = read_episode_log(&path).expect("read");
        assert_eq!(log.steps, steps);
        assert_eq!(log.summary, Some(summary));
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_full_disk_is_named_and_an_unfinished_log_leaves_no_temporary_file() {
        let full = mcap::McapError::Io(std::io::Error::from(std::io::ErrorKind::StorageFull));
        let d = mcap_detail(&full);
        assert!(d.contains("disk is full"), "{d}");
        assert!(!d.contains("compression stream"), "{d}");
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("ep.mcap");
        let w = EpisodeLogWriter::create(&path, "hopper", 0.008).expect("create");
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 1);
        drop(w);
        assert_eq!(
            std::fs::read_dir(dir.path()).expect("dir").count(),
            0,
            "the temporary file went with the writer"
        );
    }
}
