//! A file that could not be made, read or written, named with what was being done to it: the
//! one I/O error of the protocol crate's files (security folder, credentials, `resume.json`).

use std::path::{Path, PathBuf};

/// What was being done (`reading`, `creating`, …), to which path, and why it failed. Reads as
/// "`doing` `path`: `source`".
#[derive(Debug, thiserror::Error)]
#[error("{doing} {}: {source}", path.display())]
pub struct FileError {
    /// What was being done to the file, as a present participle.
    pub doing: &'static str,
    /// The file or folder.
    pub path: PathBuf,
    /// The operating system's reason.
    #[source]
    pub source: std::io::Error,
}

impl FileError {
    /// A function that names `path` and `doing` on an I/O error, for `map_err`.
    pub fn at(doing: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> FileError {
        let path = path.to_path_buf();
        move |source| FileError {
            doing,
            path,
            source,
        }
    }
}
