//! Checkpoint files: what the learner and the advisor need to take a run up again after a process
//! died, one file per run and episode boundary, under `checkpoints/<run>/`.
//!
//! A file is a 31-byte header, then the payload (postcard, owned by the process that wrote it):
//!
//! ```text
//! magic "BPA-CKPT" (8) | format u16 LE | kind u8 | episode u64 LE | payload length u64 LE | CRC-32 of the payload u32 LE
//! ```
//!
//! It is written to a temporary file beside it, fsynced, renamed into place and the folder
//! fsynced, so a file under its final name is always whole. A file that is short, foreign, of
//! another format or whose checksum fails is refused with an error that names it; a reader then
//! falls back to the one before it ([`newest_valid`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Version of the header and of the payloads' layout; a file of another format is refused.
pub const CHECKPOINT_FORMAT: u16 = 1;
const MAGIC: &[u8; 8] = b"BPA-CKPT";
const HEADER_LEN: usize = 8 + 2 + 1 + 8 + 8 + 4;

/// Who wrote a checkpoint, and so what its payload is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointKind {
    /// One run's trainer: networks, optimiser, replay, generator, counters.
    Learner,
    /// One run's advisor: PPR table, generator, step counter.
    Advisor,
    /// The advisor's k-means model (one file for the experiment, episode 0).
    Clusters,
}

impl CheckpointKind {
    fn byte(self) -> u8 {
        match self {
            CheckpointKind::Learner => 1,
            CheckpointKind::Advisor => 2,
            CheckpointKind::Clusters => 3,
        }
    }

    /// The file name's prefix.
    pub fn name(self) -> &'static str {
        match self {
            CheckpointKind::Learner => "learner",
            CheckpointKind::Advisor => "advisor",
            CheckpointKind::Clusters => "clusters",
        }
    }
}

/// Why a checkpoint file was refused; always shown with the file's path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("checkpoint {}: {problem}", path.display())]
pub struct CheckpointError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong with it.
    pub problem: String,
}

fn refuse(path: &Path, problem: impl Into<String>) -> CheckpointError {
    CheckpointError {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

/// `<kind>-e<episode, 8 digits>.ckpt`: episodes sort by name.
pub fn file_name(kind: CheckpointKind, episode: u64) -> String {
    format!("{}-e{episode:08}.ckpt", kind.name())
}

/// The folder of one run's checkpoints under the experiment's `checkpoints/`.
pub fn run_folder(root: &Path, run: &str) -> PathBuf {
    root.join(run)
}

/// Writes a checkpoint atomically (temporary file, fsync, rename, fsync of the folder); returns
/// the bytes written.
pub fn write(
    path: &Path,
    kind: CheckpointKind,
    episode: u64,
    payload: &[u8],
) -> Result<u64, CheckpointError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| refuse(path, format!("creating its folder: {e}")))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{}.tmp", name.unwrap_or_default()));
    let mut header = Vec::with_capacity(HEADER_LEN);
    header.extend_from_slice(MAGIC);
    header.extend_from_slice(&CHECKPOINT_FORMAT.to_le_bytes());
    header.push(kind.byte());
    header.extend_from_slice(&episode.to_le_bytes());
    header.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    header.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    let written = (|| -> std::io::Result<()> {
        let mut f = File::create(&tmp)?;
        f.write_all(&header)?;
        f.write_all(payload)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        File::open(dir)?.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(refuse(path, format!("writing it: {e}")));
    }
    Ok((HEADER_LEN + payload.len()) as u64)
}

/// Reads and checks a checkpoint of `kind`; returns its episode and payload.
pub fn read(path: &Path, kind: CheckpointKind) -> Result<(u64, Vec<u8>), CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| refuse(path, format!("reading it: {e}")))?;
    if bytes.len() < HEADER_LEN {
        return Err(refuse(
            path,
            format!(
                "truncated: {} bytes, shorter than the {HEADER_LEN}-byte header",
                bytes.len()
            ),
        ));
    }
    if &bytes[..8] != MAGIC {
        return Err(refuse(path, "not a BPA checkpoint (bad magic)"));
    }
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[i..i + 8]);
        u64::from_le_bytes(b)
    };
    let format = u16::from_le_bytes([bytes[8], bytes[9]]);
    if format != CHECKPOINT_FORMAT {
        return Err(refuse(
            path,
            format!("format {format}, this build reads format {CHECKPOINT_FORMAT}"),
        ));
    }
    if bytes[10] != kind.byte() {
        return Err(refuse(
            path,
            format!(
                "kind {} where a {} checkpoint was expected",
                bytes[10],
                kind.name()
            ),
        ));
    }
    let episode = u64_at(11);
    let len = u64_at(19);
    let crc = u32::from_le_bytes([bytes[27], bytes[28], bytes[29], bytes[30]]);
    let payload = &bytes[HEADER_LEN..];
    if payload.len() as u64 != len {
        return Err(refuse(
            path,
            format!(
                "truncated: the header promises {len} payload bytes, the file holds {}",
                payload.len()
            ),
        ));
    }
    if crc32fast::hash(payload) != crc {
        return Err(refuse(path, "checksum mismatch: the file is corrupt"));
    }
    Ok((episode, payload.to_vec()))
}

/// Episodes of the `kind` checkpoints in `dir`, ascending (by name; contents unchecked).
pub fn episodes_in(dir: &Path, kind: CheckpointKind) -> Vec<u64> {
    let prefix = format!("{}-e", kind.name());
    let mut found: Vec<u64> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix(&prefix)?
                .strip_suffix(".ckpt")?
                .parse()
                .ok()
        })
        .collect();
    found.sort_unstable();
    found
}

/// Deletes all but the newest `keep` checkpoints of `kind` in `dir` (at least one is kept).
pub fn prune(dir: &Path, kind: CheckpointKind, keep: usize) -> Result<(), CheckpointError> {
    let found = episodes_in(dir, kind);
    for &e in &found[..found.len().saturating_sub(keep.max(1))] {
        let path = dir.join(file_name(kind, e));
        std::fs::remove_file(&path).map_err(|err| refuse(&path, format!("pruning it: {err}")))?;
    }
    Ok(())
}

/// The newest checkpoint of `kind` in `dir` at an episode `accept`s that reads back whole; each
/// newer one that is refused is returned too, with why, so the caller can say so.
pub fn newest_valid(
    dir: &Path,
    kind: CheckpointKind,
    accept: impl Fn(u64) -> bool,
) -> (Option<(u64, Vec<u8>)>, Vec<CheckpointError>) {
    let mut refused = Vec::new();
    for e in episodes_in(dir, kind)
        .into_iter()
        .rev()
        .filter(|&e| accept(e))
    {
        let path = dir.join(file_name(kind, e));
        match read(&path, kind) {
            Ok((episode, _)) if episode != e => refused.push(refuse(
                &path,
                format!("its header says episode {episode}, its name {e}"),
            )),
            Ok(found) => return (Some(found), refused),
            Err(err) => refused.push(err),
        }
    }
    (None, refused)
}

/// Why a `resume.json` could not be read or written; the message names the file.
#[derive(Debug, thiserror::Error)]
pub enum ResumeFileError {
    /// The file could not be read or written.
    #[error(transparent)]
    File(#[from] crate::file_error::FileError),
    /// The file is not resume points.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde_json found.
        source: serde_json::Error,
    },
}

/// Where each run is taken up again (episodes in, warm-up included; a run not named starts
/// afresh). The launcher writes it as `resume.json` before it restarts the processes and hands
/// it to the learner and the advisor (`--resume`); actors learn theirs from the weights.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ResumePoints {
    /// Each run's episode to take up at, by run name (absent: from the start).
    pub runs: BTreeMap<String, u64>,
    /// The lease each run of the actor pool is held under from now on (runs not named: 0).
    #[serde(default)]
    pub leases: BTreeMap<String, u32>,
}

impl ResumePoints {
    /// The episode `run` resumes at (0: afresh).
    pub fn episode_of(&self, run: &str) -> u64 {
        self.runs.get(run).copied().unwrap_or(0)
    }

    /// The lease `run` resumes under (0: none yet).
    pub fn lease_of(&self, run: &str) -> u32 {
        self.leases.get(run).copied().unwrap_or(0)
    }

    /// Reads a `resume.json`; the error names the file.
    pub fn read(path: &Path) -> Result<Self, ResumeFileError> {
        let text = std::fs::read_to_string(path)
            .map_err(crate::file_error::FileError::at("reading", path))?;
        serde_json::from_str(&text).map_err(|source| ResumeFileError::Json {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Writes a `resume.json`; the error names the file.
    pub fn write(&self, path: &Path) -> Result<(), ResumeFileError> {
        let text = serde_json::to_string_pretty(self).map_err(|source| ResumeFileError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        std::fs::write(path, text).map_err(crate::file_error::FileError::at("writing", path))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test's own empty folder under the temporary directory, removed when the test ends.
    struct Scratch(PathBuf);

    impl std::ops::Deref for Scratch {
        type Target = Path;
        fn deref(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn dir(name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("bpa-ckpt-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        Scratch(d)
    }

    #[test]
    fn a_checkpoint_reads_back_as_written_and_leaves_no_temporary_file() {
        let d = dir("roundtrip");
        let path = d.join(file_name(CheckpointKind::Learner, 40));
        let n = write(&path, CheckpointKind::Learner, 40, b"state").unwrap();
        assert_eq!(n, (HEADER_LEN + 5) as u64);
        assert_eq!(
            read(&path, CheckpointKind::Learner).unwrap(),
            (40, b"state".to_vec())
        );
        let names: Vec<_> = std::fs::read_dir(&*d).unwrap().flatten().collect();
        assert_eq!(names.len(), 1, "only the checkpoint itself");
        let err = read(&path, CheckpointKind::Advisor).unwrap_err();
        assert!(err.to_string().contains("learner-e00000040.ckpt"), "{err}");
    }

    #[test]
    fn truncated_flipped_and_foreign_files_are_refused_naming_the_file() {
        let d = dir("corrupt");
        let path = d.join(file_name(CheckpointKind::Advisor, 10));
        write(&path, CheckpointKind::Advisor, 10, &[7u8; 100]).unwrap();
        let whole = std::fs::read(&path).unwrap();
        std::fs::write(&path, &whole[..whole.len() - 1]).unwrap();
        let e = read(&path, CheckpointKind::Advisor).unwrap_err();
        assert!(e.problem.contains("truncated"), "{e}");
        assert!(e.to_string().contains("advisor-e00000010.ckpt"), "{e}");
        let mut flipped = whole.clone();
        flipped[HEADER_LEN + 50] ^= 0x01;
        std::fs::write(&path, &flipped).unwrap();
        let e = read(&path, CheckpointKind::Advisor).unwrap_err();
        assert!(e.problem.contains("checksum"), "{e}");
        std::fs::write(&path, &whole[..10]).unwrap();
        assert!(read(&path, CheckpointKind::Advisor).is_err());
        let mut other = whole.clone();
        other[8] = 9;
        std::fs::write(&path, &other).unwrap();
        let e = read(&path, CheckpointKind::Advisor).unwrap_err();
        assert!(e.problem.contains("format 9"), "{e}");
    }

    #[test]
    fn the_newest_whole_checkpoint_is_found_past_a_corrupt_one_and_old_ones_are_pruned() {
        let d = dir("fallback");
        for e in [10u64, 20, 30, 40] {
            let p = d.join(file_name(CheckpointKind::Learner, e));
            write(&p, CheckpointKind::Learner, e, &e.to_le_bytes()).unwrap();
        }
        prune(&d, CheckpointKind::Learner, 3).unwrap();
        assert_eq!(episodes_in(&d, CheckpointKind::Learner), vec![20, 30, 40]);
        let newest = d.join(file_name(CheckpointKind::Learner, 40));
        let mut bytes = std::fs::read(&newest).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0xff;
        std::fs::write(&newest, bytes).unwrap();
        let (found, refused) = newest_valid(&d, CheckpointKind::Learner, |_| true);
        assert_eq!(found.map(|f| f.0), Some(30));
        assert_eq!(refused.len(), 1);
        assert!(refused[0].to_string().contains("learner-e00000040.ckpt"));
        let (found, _) = newest_valid(&d, CheckpointKind::Learner, |e| e <= 20);
        assert_eq!(found.map(|f| f.0), Some(20));
        assert!(episodes_in(&d.join("none"), CheckpointKind::Learner).is_empty());
    }
}
