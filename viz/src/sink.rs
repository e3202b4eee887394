//! The recordings' file sink: the RRD encoder writing on the recording stream's own thread into
//! a writer this crate owns, so that a failed write (a full disk, a lost permission) is kept and
//! reported by [`SinkHandle::finish`], never waited on. The SDK's file sink writes on a thread of
//! its own and, once that thread has stopped on an error, a flush could wait for it forever.

use std::io::Write;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use re_log_encoding::{CrateVersion, Encoder, EncodingOptions};
use rerun::log::LogMsg;
use rerun::sink::{LogSink, SinkFlushError};

/// Where a recording's bytes go: a file, or in tests a writer that fails.
pub type RecordingWriter = Box<dyn Write + Send>;

struct State {
    /// None once finished.
    encoder: Option<Encoder<RecordingWriter>>,
    /// The first failed write; later messages are dropped.
    error: Option<String>,
}

/// The sink the recording stream owns.
pub(crate) struct CheckedFileSink(Arc<Mutex<State>>);

/// The recorder's side of the sink: its first error, and the end of the stream.
pub(crate) struct SinkHandle(Arc<Mutex<State>>);

fn lock(state: &Mutex<State>) -> MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|p| p.into_inner())
}

/// A sink writing an RRD stream (compressed, with its footer at the end) into `writer`, and
/// the handle that finishes it.
pub(crate) fn checked_sink(
    writer: RecordingWriter,
) -> Result<(CheckedFileSink, SinkHandle), String> {
    let encoder = Encoder::new_eager(
        CrateVersion::LOCAL,
        EncodingOptions::PROTOBUF_COMPRESSED,
        writer,
    )
    .map_err(|e| e.to_string())?;
    let state = Arc::new(Mutex::new(State {
        encoder: Some(encoder),
        error: None,
    }));
    Ok((CheckedFileSink(state.clone()), SinkHandle(state)))
}

impl LogSink for CheckedFileSink {
    fn send(&self, msg: LogMsg) {
        let mut s = lock(&self.0);
        if s.error.is_some() {
            return;
        }
        let failed = match s.encoder.as_mut() {
            Some(e) => e.append(&msg).err(),
            None => None,
        };
        if let Some(e) = failed {
            s.error = Some(e.to_string());
        }
    }

    fn flush_blocking(&self, _timeout: Duration) -> Result<(), SinkFlushError> {
        let mut s = lock(&self.0);
        if let Some(e) = &s.error {
            return Err(SinkFlushError::failed(e.clone()));
        }
        let failed = match s.encoder.as_mut() {
            Some(e) => e.flush_blocking().err(),
            None => None,
        };
        match failed {
            Some(e) => {
                let msg = e.to_string();
                s.error = Some(msg.clone());
                Err(SinkFlushError::failed(msg))
            }
            None => Ok(()),
        }
    }
}

impl SinkHandle {
    /// The first write that failed so far.
    pub(crate) fn error(&self) -> Option<String> {
        lock(&self.0).error.clone()
    }

    /// Ends the stream: writes the footer and flushes. Err with the first failed write, from
    /// anywhere in the recording.
    pub(crate) fn finish(&self) -> Result<(), String> {
        let mut s = lock(&self.0);
        if let Some(e) = &s.error {
            return Err(e.clone());
        }
        let Some(mut encoder) = s.encoder.take() else {
            return Ok(());
        };
        let done = encoder
            .finish()
            .and_then(|()| encoder.flush_blocking())
            .map_err(|e| e.to_string());
        // The footer is written; dropping the encoder only releases the writer.
        drop(encoder.into_inner());
        if let Err(e) = &done {
            s.error = Some(e.clone());
        }
        done
    }
}
