//! Recordings written on their own thread: the caller copies a frame's grids into a
//! [`FrameRecord`] and queues it (blocking only when `queue` frames are already waiting);
//! building the point clouds, protobuf encoding and zstd compression happen on the writer
//! thread, so the pipeline stage that feeds it keeps its own pace.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::thread::JoinHandle;

use crossbeam::channel::{Sender, bounded};

use crate::record::{FrameRecord, Recorder, RecordingInfo};
use crate::{McapError, Result};

enum Job {
    Open {
        key: String,
        path: PathBuf,
        info: Box<RecordingInfo>,
    },
    Frame {
        key: String,
        record: Box<FrameRecord>,
    },
}

/// Recordings (one per key, e.g. per sequence) written by one background thread.
pub struct BackgroundRecorder {
    tx: Option<Sender<Job>>,
    handle: Option<JoinHandle<Result<Vec<PathBuf>>>>,
}

impl BackgroundRecorder {
    /// Starts the writer thread with room for `queue` waiting frames.
    pub fn start(queue: usize) -> Result<BackgroundRecorder> {
        Self::start_with(queue, |_, _| Ok(()))
    }

    /// As [`BackgroundRecorder::start`], with `prepare(key, frame)` run on the writer thread
    /// before each frame is written (e.g. to find the frame's OOD candidates and metrics off
    /// the caller's thread).
    pub fn start_with(
        queue: usize,
        mut prepare: impl FnMut(&str, &mut FrameRecord) -> Result<()> + Send + 'static,
    ) -> Result<BackgroundRecorder> {
        let (tx, rx) = bounded::<Job>(queue.max(1));
        let handle = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || -> Result<Vec<PathBuf>> {
                let mut open: BTreeMap<String, Recorder> = BTreeMap::new();
                for job in rx {
                    match job {
                        Job::Open { key, path, info } => {
                            if let Some(old) = open.insert(key, Recorder::create(&path, *info)?) {
                                old.finish()?;
                            }
                        }
                        Job::Frame { key, mut record } => {
                            let r = open.get_mut(&key).ok_or_else(|| {
                                McapError::Invalid(format!("no recording opened for {key}"))
                            })?;
                            prepare(&key, &mut record)?;
                            r.write_frame(&record)?;
                        }
                    }
                }
                open.into_values().map(Recorder::finish).collect()
            })
            .map_err(|e| McapError::Invalid(format!("cannot start the MCAP writer thread: {e}")))?;
        Ok(BackgroundRecorder {
            tx: Some(tx),
            handle: Some(handle),
        })
    }

    fn send(&mut self, job: Job) -> Result<()> {
        let sent = self
            .tx
            .as_ref()
            .map(|tx| tx.send(job).is_ok())
            .unwrap_or(false);
        if sent {
            return Ok(());
        }
        // The writer stopped: its error says why.
        self.tx = None;
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(Err(e))) => Err(e),
            Some(Err(_)) => Err(McapError::Invalid("the MCAP writer thread panicked".into())),
            _ => Err(McapError::Invalid(
                "the MCAP writer thread has stopped".into(),
            )),
        }
    }

    /// Opens the recording `key` at `path` (finishing an earlier one under the same key).
    pub fn open(&mut self, key: &str, path: PathBuf, info: RecordingInfo) -> Result<()> {
        self.send(Job::Open {
            key: key.to_owned(),
            path,
            info: Box::new(info),
        })
    }

    /// Queues one frame of recording `key`.
    pub fn frame(&mut self, key: &str, record: FrameRecord) -> Result<()> {
        self.send(Job::Frame {
            key: key.to_owned(),
            record: Box::new(record),
        })
    }

    /// Waits for the queued frames, finishes every recording and returns their paths.
    pub fn finish(mut self) -> Result<Vec<PathBuf>> {
        self.tx = None;
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(McapError::Invalid("the MCAP writer thread panicked".into())),
            None => Err(McapError::Invalid(
                "the MCAP writer thread has stopped".into(),
            )),
        }
    }
}

impl Drop for BackgroundRecorder {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
