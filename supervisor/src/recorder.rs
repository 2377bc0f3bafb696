//! The live recorder: every sample of `panto/<robot>/**` into a [`RecordingWriter`].
//!
//! Zenoh's receive thread only copies each sample into a bounded queue of the recorder's own
//! (never waiting: a full queue drops and counts), and a writer thread drains it into the
//! file, so a slow disk never pushes back on the plant. [`Recorder::stop`] drains what is
//! queued and writes the MCAP summary, so a recorder stopped by SIGINT leaves a complete file.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use panto_bus::{Bus, BusError, RawSample, RawSubscriber};
use panto_protocol::keys;
use panto_runtime::logging::RateLimit;

use panto_recording::recording::{RecordSummary, RecordingError, RecordingWriter};

use crate::view::scene::RecordedScene;

/// Samples the queue holds: two seconds of every stream at 10 kHz.
pub const QUEUE_DEPTH: usize = 100_000;

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("the recorder's writer thread panicked")]
    Writer,
}

/// A recording in progress.
pub struct Recorder {
    subscriber: Option<RawSubscriber>,
    writer: Option<JoinHandle<Result<RecordSummary, RecordingError>>>,
    received: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    stopping: Arc<AtomicBool>,
    /// A Sensors sample of the robot has come in.
    sensors_seen: Arc<AtomicBool>,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Recorder {
    /// Starts recording `robot` into `path` (created or truncated).
    pub fn start(bus: &Bus, robot: &str, path: &Path) -> Result<Recorder, RecorderError> {
        let writer = RecordingWriter::create(path)?.with_truth_channel(RecordedScene::boxed);
        let (tx, rx) = sync_channel::<(RawSample, u64)>(QUEUE_DEPTH);
        let received = Arc::new(AtomicU64::new(0));
        let dropped = Arc::new(AtomicU64::new(0));
        let stopping = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&stopping);
        let writer = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || write_all(writer, rx, &stop))
            .map_err(|source| RecordingError::Io {
                path: path.display().to_string(),
                source,
            })?;
        let (r, d) = (Arc::clone(&received), Arc::clone(&dropped));
        let sensors_seen = Arc::new(AtomicBool::new(false));
        let (seen, sensors_key) = (Arc::clone(&sensors_seen), keys::sensors(robot));
        let subscriber = bus.subscribe_raw(&keys::all(robot), move |sample| {
            r.fetch_add(1, Ordering::Relaxed);
            if sample.key == sensors_key {
                seen.store(true, Ordering::Relaxed);
            }
            match tx.try_send((sample, now_ns())) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    d.fetch_add(1, Ordering::Relaxed);
                }
            }
        })?;
        Ok(Recorder {
            subscriber: Some(subscriber),
            writer: Some(writer),
            received,
            dropped,
            stopping,
            sensors_seen,
        })
    }

    /// Samples received so far.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// True once a Sensors sample of the robot has been received (and queued for the file).
    pub fn has_sensors(&self) -> bool {
        self.sensors_seen.load(Ordering::Relaxed)
    }

    /// Stops receiving, writes what is queued and the file's summary.
    pub fn stop(mut self) -> Result<RecordSummary, RecorderError> {
        // No sample is queued after the subscriber is undeclared; the writer then empties the
        // queue and ends.
        drop(self.subscriber.take());
        self.stopping.store(true, Ordering::SeqCst);
        let writer = self.writer.take().ok_or(RecorderError::Writer)?;
        let mut summary = writer.join().map_err(|_| RecorderError::Writer)??;
        summary.dropped = self.dropped.load(Ordering::Relaxed);
        Ok(summary)
    }
}

fn write_all(
    mut writer: RecordingWriter<std::io::BufWriter<std::fs::File>>,
    rx: Receiver<(RawSample, u64)>,
    stopping: &AtomicBool,
) -> Result<RecordSummary, RecordingError> {
    let mut warn = RateLimit::new();
    let mut write = |writer: &mut RecordingWriter<_>, (sample, at): (RawSample, u64)| {
        let before = writer.summary().malformed;
        writer.write(&sample.key, &sample.payload, at)?;
        let malformed = writer.summary().malformed;
        if malformed > before {
            if let Some(suppressed) = warn.allow() {
                tracing::warn!(key = %sample.key, malformed, suppressed, "not recorded: a sample that does not decode");
            }
        }
        Ok::<(), RecordingError>(())
    };
    while !stopping.load(Ordering::SeqCst) {
        if let Ok(sample) = rx.recv_timeout(Duration::from_millis(20)) {
            write(&mut writer, sample)?;
        }
    }
    while let Ok(sample) = rx.try_recv() {
        write(&mut writer, sample)?;
    }
    writer.finish()
}
