//! Writes run checkpoints on a thread of its own, so training never waits for the disk: the
//! learner hands over a payload taken at an episode boundary; the thread writes it atomically
//! (`bpa_protocol::checkpoint::write`), prunes the run's older ones, and keeps the first error,
//! which the learner then stops on.

use std::path::PathBuf;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use anyhow::Result;

use bpa_protocol::checkpoint::{self, CheckpointKind};

/// What the writer did.
#[derive(Debug, Default, Clone, Copy)]
pub struct Written {
    /// Files written.
    pub files: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Seconds spent writing them.
    pub seconds: f64,
}

struct Job {
    run: String,
    episode: u64,
    /// `None`: delete the run's checkpoints after `episode` (a roll-back left them behind).
    payload: Option<Vec<u8>>,
}

/// A way for another thread to queue checkpoints with a [`Saver`] (the writer stops once the
/// saver has finished and every handle is gone).
#[derive(Clone)]
pub struct SaverHandle {
    jobs: mpsc::Sender<Job>,
    error: Arc<Mutex<Option<String>>>,
}

impl SaverHandle {
    /// Queues run `run`'s checkpoint at `episode`.
    pub fn save(&self, run: &str, episode: u64, payload: Vec<u8>) {
        // A send fails only once the thread stopped on an error, which `failed` reports.
        let _ = self.jobs.send(Job {
            run: run.to_string(),
            episode,
            payload: Some(payload),
        });
    }

    /// Deletes run `run`'s checkpoints after `episode`, once what is queued is written: the
    /// run was rolled back, and they belong to episodes that are played again.
    pub fn forget_after(&self, run: &str, episode: u64) {
        let _ = self.jobs.send(Job {
            run: run.to_string(),
            episode,
            payload: None,
        });
    }

    /// The first write that failed, as an error.
    pub fn failed(&self) -> Result<()> {
        first_error(&self.error)
    }
}

/// The writer's first error, as an error.
fn first_error(error: &Mutex<Option<String>>) -> Result<()> {
    match error.lock().ok().and_then(|e| e.clone()) {
        Some(e) => anyhow::bail!("{e}"),
        None => Ok(()),
    }
}

/// The checkpoint writer thread.
pub struct Saver {
    jobs: Option<mpsc::Sender<Job>>,
    thread: Option<JoinHandle<Written>>,
    error: Arc<Mutex<Option<String>>>,
}

impl Saver {
    /// Writes under `root/<run>/`, keeping the newest `keep` of each run (`None`: prunes
    /// nothing; the launcher prunes, keeping boundaries the advisor shares).
    pub fn start(root: PathBuf, keep: Option<usize>) -> Self {
        let (tx, rx) = mpsc::channel::<Job>();
        let error = Arc::new(Mutex::new(None));
        let first_error = error.clone();
        let thread = std::thread::spawn(move || {
            let mut written = Written::default();
            for job in rx {
                let dir = checkpoint::run_folder(&root, &job.run);
                let Some(payload) = job.payload else {
                    for e in checkpoint::episodes_in(&dir, CheckpointKind::Learner) {
                        if e > job.episode {
                            let path = dir.join(checkpoint::file_name(CheckpointKind::Learner, e));
                            if let Err(err) = std::fs::remove_file(&path) {
                                tracing::warn!("removing {}: {err}", path.display());
                            }
                        }
                    }
                    continue;
                };
                let path = dir.join(checkpoint::file_name(CheckpointKind::Learner, job.episode));
                let started = Instant::now();
                let result =
                    checkpoint::write(&path, CheckpointKind::Learner, job.episode, &payload)
                        .and_then(|n| {
                            if let Some(keep) = keep {
                                checkpoint::prune(&dir, CheckpointKind::Learner, keep)?;
                            }
                            Ok(n)
                        });
                written.seconds += started.elapsed().as_secs_f64();
                match result {
                    Ok(n) => {
                        written.files += 1;
                        written.bytes += n;
                    }
                    Err(e) => {
                        if let Ok(mut slot) = first_error.lock() {
                            slot.get_or_insert(e.to_string());
                        }
                        break;
                    }
                }
            }
            written
        });
        Saver {
            jobs: Some(tx),
            thread: Some(thread),
            error,
        }
    }

    /// A handle for another thread (the learner's workers).
    pub fn handle(&self) -> SaverHandle {
        let (tx, _) = mpsc::channel();
        SaverHandle {
            jobs: self.jobs.clone().unwrap_or(tx),
            error: self.error.clone(),
        }
    }

    /// The first write that failed, as an error.
    pub fn failed(&self) -> Result<()> {
        first_error(&self.error)
    }

    /// Writes what is queued, then reports.
    pub fn finish(mut self) -> Result<Written> {
        drop(self.jobs.take());
        let written = self
            .thread
            .take()
            .map(|t| t.join())
            .transpose()
            .map_err(|_| anyhow::anyhow!("the checkpoint writer panicked"))?
            .unwrap_or_default();
        self.failed()?;
        Ok(written)
    }
}
