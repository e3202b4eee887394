//! Standard output for the commands' results. The listings and reports are read through pipes
//! (`| head`, `| grep -m1`): a reader that stops early closes the pipe, every later write fails
//! with `BrokenPipe`, and `println!` would panic there. Commands write through [`stdout`] (or
//! the [`outln!`] / [`out!`] macros) instead; a write to a closed pipe comes back as an error
//! marked [`ReaderGone`], and `main` ends the process quietly when it sees one
//! ([`reader_gone`]). Only stdout's closed pipe is marked: a broken pipe elsewhere (a child
//! process, a socket) stays an error.

use std::io::{self, StdoutLock, Write};
use std::path::Path;

use anyhow::Context as _;

/// Marks a failed write to stdout whose reader has closed the pipe.
#[derive(Debug)]
pub struct ReaderGone;

impl std::fmt::Display for ReaderGone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the reader of stdout closed the pipe")
    }
}

impl std::error::Error for ReaderGone {}

/// Locked stdout whose write errors for a closed pipe carry [`ReaderGone`].
pub struct Stdout(StdoutLock<'static>);

/// The process's stdout, locked, for a command's results.
pub fn stdout() -> Stdout {
    Stdout(io::stdout().lock())
}

fn mark(e: io::Error) -> io::Error {
    if e.kind() == io::ErrorKind::BrokenPipe {
        io::Error::new(io::ErrorKind::BrokenPipe, ReaderGone)
    } else {
        e
    }
}

impl Write for Stdout {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write(buf).map_err(mark)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.0.flush().map_err(mark)
    }
}

/// Whether `e` (anywhere in its chain) is a write to stdout whose reader has gone.
pub fn reader_gone(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<io::Error>()
            .and_then(|io| io.get_ref())
            .is_some_and(|inner| inner.is::<ReaderGone>())
    })
}

/// `println!` to [`stdout`] that returns the write's error with `?` instead of panicking.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!($crate::output::stdout(), $($arg)*)?;
    }};
}

/// `print!` to [`stdout`] that returns the write's error with `?` instead of panicking.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        write!($crate::output::stdout(), $($arg)*)?;
    }};
}

pub(crate) use {out, outln};

/// A progress line above `bar`, or on stderr where the bar is not drawn (output redirected to
/// a file, a Slurm log): indicatif's own `println` prints nothing for a hidden bar.
pub fn progress_line(bar: &indicatif::ProgressBar, line: impl AsRef<str>) {
    if bar.is_hidden() {
        eprintln!("{}", line.as_ref());
    } else {
        bar.println(line);
    }
}

/// `h:mm:ss` of a duration in seconds.
pub fn clock(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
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

/// Writes `text` to `path` (whole or not at all), or with `check` fails where the file holds
/// something else, naming the first differing line and `command`, which writes it.
pub fn write_or_check(path: &Path, text: &str, check: bool, command: &str) -> anyhow::Result<()> {
    if !check {
        lmbope::algo::checkpoint::write_atomic(path, text.as_bytes())?;
        outln!("wrote {}", path.display());
        return Ok(());
    }
    let now =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    if let Some((line, old, new)) = first_difference(&now, text) {
        anyhow::bail!(
            "{} differs from what {command} writes now, first at line {line}:\n  file: {old}\n  \
             now:  {new}\nrun `{command}` to write it",
            path.display()
        );
    }
    outln!("{} is up to date ({command})", path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_marked_broken_pipe_is_the_reader_gone() {
        let marked = anyhow::Error::from(mark(io::Error::from(io::ErrorKind::BrokenPipe)))
            .context("writing the listing");
        assert!(reader_gone(&marked));
        // A broken pipe that did not come through stdout (a child process) is an error.
        let other = anyhow::Error::from(io::Error::from(io::ErrorKind::BrokenPipe));
        assert!(!reader_gone(&other));
        let not_pipe = anyhow::Error::from(mark(io::Error::from(io::ErrorKind::NotFound)));
        assert!(!reader_gone(&not_pipe));
    }
}
