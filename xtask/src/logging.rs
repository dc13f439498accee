//! Logs: `tracing` events to stderr (human-readable, colour only on a terminal) and, while a run
//! folder is open, as JSON lines to its `logs/run.jsonl` (appended across resumes).

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;

use anyhow::Context;
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// The current run's log file, if any.
static RUN_LOG: Mutex<Option<File>> = Mutex::new(None);

/// Installs the subscriber: stderr at `RUST_LOG` (default `info`), the run log at `debug`.
pub(crate) fn init() {
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")));
    let file = tracing_subscriber::fmt::layer()
        .json()
        .with_writer(RunLogWriter)
        .with_filter(EnvFilter::new("debug"));
    let _ = tracing_subscriber::registry().with(stderr).with(file).try_init();
}

/// Sends the JSON log to `path` (appending), or nowhere with `None`.
pub(crate) fn set_run_log(path: Option<&Path>) -> anyhow::Result<()> {
    let file = match path {
        Some(path) => Some(
            File::options()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| format!("opening the log {}", path.display()))?,
        ),
        None => None,
    };
    *RUN_LOG.lock().unwrap_or_else(|e| e.into_inner()) = file;
    Ok(())
}

/// `MakeWriter` for the run log.
struct RunLogWriter;

impl<'a> MakeWriter<'a> for RunLogWriter {
    type Writer = RunLogWriter;

    fn make_writer(&'a self) -> Self::Writer {
        RunLogWriter
    }
}

impl Write for RunLogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match RUN_LOG.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
            Some(file) => file.write(buf),
            None => Ok(buf.len()),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match RUN_LOG.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
            Some(file) => file.flush(),
            None => Ok(()),
        }
    }
}
