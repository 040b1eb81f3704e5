//! Progress bars and log lines handed to Python: `vop_io::Progress` onto a tqdm-like factory and
//! `tracing` events onto a `logging.Logger`, both per call.

use pyo3::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Progress of a call from Python. Skipped files and notes go to the call's `logging` logger
/// (warning, info; `quiet=False` prints them too), stages to its `progress` factory (tqdm's
/// signature: `progress(total=, desc=)` returning an object with `update(n)` and `close()`), and
/// `cancel` (set by Ctrl-C on the calling thread) stops the call at the next check.
pub(crate) struct PyProgress {
    quiet: bool,
    logger: Py<PyAny>,
    factory: Option<Py<PyAny>>,
    bar: Mutex<Option<Py<PyAny>>>,
    cancel: AtomicBool,
}

impl PyProgress {
    /// Bars from `factory` (none: notes only), messages to `logger`.
    pub(crate) fn new(quiet: bool, logger: Py<PyAny>, factory: Option<Py<PyAny>>) -> Self {
        PyProgress {
            quiet,
            logger,
            factory,
            bar: Mutex::new(None),
            cancel: AtomicBool::new(false),
        }
    }

    /// Asks the running call to stop at its next check (Ctrl-C).
    pub(crate) fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    fn log(&self, level: &str, message: &str) {
        Python::attach(|py| {
            // A logger that raises must not take the call down: the message is also on stderr
            // unless quiet.
            let _ = self.logger.call_method1(py, level, (message,));
        });
    }

    pub(crate) fn close_bar(&self, py: Python<'_>) {
        if let Some(bar) = lock(&self.bar).take() {
            let _ = bar.call_method0(py, "close");
        }
    }
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl vop_io::Progress for PyProgress {
    fn begin(&self, stage: &'static str, len: usize) {
        let Some(factory) = &self.factory else {
            return;
        };
        Python::attach(|py| {
            self.close_bar(py);
            let kwargs = pyo3::types::PyDict::new(py);
            let _ = kwargs.set_item("total", len);
            let _ = kwargs.set_item("desc", stage);
            if let Ok(bar) = factory.call(py, (), Some(&kwargs)) {
                *lock(&self.bar) = Some(bar);
            }
        });
    }
    fn advance(&self, n: usize) {
        if self.factory.is_none() {
            return;
        }
        Python::attach(|py| {
            if let Some(bar) = lock(&self.bar).as_ref() {
                let _ = bar.call_method1(py, "update", (n,));
            }
        });
    }
    fn end(&self) {
        if self.factory.is_some() {
            Python::attach(|py| self.close_bar(py));
        }
    }
    fn note(&self, message: &str) {
        if !self.quiet {
            eprintln!("vop: {message}");
        }
        self.log("info", message);
    }
    fn skipped(&self, file: &vop_io::Skipped) {
        if !self.quiet {
            eprintln!("vop: skipped {}", file.line());
        }
        self.log("warning", &format!("skipped {}", file.line()));
    }
    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// A `tracing` writer that hands each formatted event to the call's logger at its level.
#[derive(Clone)]
pub(crate) struct ToLogger {
    logger: Arc<Py<PyAny>>,
}

impl ToLogger {
    pub(crate) fn new(logger: Py<PyAny>) -> Self {
        ToLogger {
            logger: Arc::new(logger),
        }
    }
}

/// One event's text, sent on drop.
pub(crate) struct EventLine {
    logger: Arc<Py<PyAny>>,
    level: &'static str,
    text: Vec<u8>,
}

impl std::io::Write for EventLine {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.text.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for EventLine {
    fn drop(&mut self) {
        let line = String::from_utf8_lossy(&self.text).trim_end().to_string();
        if line.is_empty() {
            return;
        }
        Python::attach(|py| {
            let _ = self.logger.call_method1(py, self.level, (line,));
        });
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for ToLogger {
    type Writer = EventLine;
    fn make_writer(&'a self) -> EventLine {
        EventLine {
            logger: self.logger.clone(),
            level: "info",
            text: Vec::new(),
        }
    }
    fn make_writer_for(&'a self, meta: &tracing::Metadata<'_>) -> EventLine {
        let level = match *meta.level() {
            tracing::Level::ERROR => "error",
            tracing::Level::WARN => "warning",
            tracing::Level::INFO => "info",
            _ => "debug",
        };
        EventLine {
            logger: self.logger.clone(),
            level,
            text: Vec::new(),
        }
    }
}

/// The `tracing` level matching the logger's effective `logging` level.
pub(crate) fn level_of(py: Python<'_>, logger: &Py<PyAny>) -> tracing::level_filters::LevelFilter {
    use tracing::level_filters::LevelFilter;
    let level: i64 = logger
        .call_method0(py, "getEffectiveLevel")
        .and_then(|l| l.extract(py))
        .unwrap_or(30);
    match level {
        l if l <= 5 => LevelFilter::TRACE,
        l if l <= 10 => LevelFilter::DEBUG,
        l if l <= 20 => LevelFilter::INFO,
        l if l <= 30 => LevelFilter::WARN,
        _ => LevelFilter::ERROR,
    }
}
