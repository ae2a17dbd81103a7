//! An experiment's zenoh passwords: one user per identity with a random password, kept in a
//! `user:password` dictionary that only its owner can read, in the experiment's security folder
//! (`crate::security`). zenoh's `usrpwd` authentication then refuses every session that does not
//! present one of them.

use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use crate::file_error::FileError;

/// The users of an experiment: one per identity, named as the identity.
pub const USERS: [&str; 6] = crate::access::IDENTITIES;

/// The dictionary's name in the folder that keeps it.
pub const DICTIONARY: &str = "usrpwd.txt";

/// Random bytes from the kernel, as lower-case hex.
pub fn random_hex(bytes: usize) -> std::io::Result<String> {
    let mut buf = vec![0u8; bytes];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut buf)?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// Why the dictionary could not be made or read. Each message names the file.
#[derive(Debug, thiserror::Error)]
pub enum CredentialsError {
    /// The folder or the file could not be made or written.
    #[error(transparent)]
    File(#[from] FileError),
    /// The kernel gave no random bytes.
    #[error("reading /dev/urandom: {0}")]
    Random(std::io::Error),
    /// The dictionary could not be read.
    #[error("credentials {}: {source}", path.display())]
    Read {
        /// The dictionary.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A line that is not `user:password` (lines counted from 1).
    #[error("credentials {} line {line}: not `user:password`", path.display())]
    Line {
        /// The dictionary.
        path: PathBuf,
        /// The line, counted from 1.
        line: usize,
    },
    /// The user's line has no password.
    #[error("credentials {}: an empty password for `{user}`", path.display())]
    EmptyPassword {
        /// The dictionary.
        path: PathBuf,
        /// The user.
        user: String,
    },
    /// No line names the user.
    #[error("credentials {}: no user `{user}` (the file has one line per identity: {})", path.display(), USERS.join(", "))]
    NoUser {
        /// The dictionary.
        path: PathBuf,
        /// The user.
        user: String,
    },
}

/// The dictionary in `dir`: created with a fresh password for every user when missing (the
/// folder `0700`, the file `0600`), else checked and kept, so that a resumed experiment's
/// processes share the first launch's credentials.
pub fn ensure(dir: &Path) -> Result<PathBuf, CredentialsError> {
    let path = dir.join(DICTIONARY);
    if path.exists() {
        for user in USERS {
            password(&path, user)?;
        }
        return Ok(path);
    }
    std::fs::create_dir_all(dir).map_err(FileError::at("creating", dir))?;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
        .map_err(FileError::at("restricting", dir))?;
    let mut text = String::new();
    for user in USERS {
        let pass = random_hex(24).map_err(CredentialsError::Random)?;
        text.push_str(&format!("{user}:{pass}\n"));
    }
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&path)
        .map_err(FileError::at("creating", &path))?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .map_err(FileError::at("writing", &path))?;
    Ok(path)
}

/// `user`'s password in the dictionary at `path`; an error that names the file when it cannot
/// be read, is malformed, or has no such user.
pub fn password(path: &Path, user: &str) -> Result<String, CredentialsError> {
    let text = std::fs::read_to_string(path).map_err(|source| CredentialsError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    for (n, line) in text.lines().enumerate() {
        let Some((u, p)) = line.split_once(':') else {
            return Err(CredentialsError::Line {
                path: path.to_path_buf(),
                line: n + 1,
            });
        };
        if u == user {
            if p.is_empty() {
                return Err(CredentialsError::EmptyPassword {
                    path: path.to_path_buf(),
                    user: user.to_string(),
                });
            }
            return Ok(p.to_string());
        }
    }
    Err(CredentialsError::NoUser {
        path: path.to_path_buf(),
        user: user.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("bpa-cred-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_fresh_dictionary_has_every_role_only_its_owner_reads_it_and_it_is_kept() {
        let dir = scratch("fresh");
        let path = ensure(&dir).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&path), 0o600);
        assert_eq!(mode(&dir), 0o700);
        let passwords: Vec<String> = USERS.iter().map(|u| password(&path, u).unwrap()).collect();
        assert!(passwords.iter().all(|p| p.len() == 48));
        let mut distinct = passwords.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), USERS.len(), "each role its own password");
        assert_eq!(ensure(&dir).unwrap(), path);
        assert_eq!(password(&path, "learner").unwrap(), passwords[1], "kept");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_missing_user_or_a_bad_line_is_an_error_that_names_the_file() {
        let dir = scratch("bad");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(DICTIONARY);
        std::fs::write(&path, "learner:abc\nnonsense\n").unwrap();
        assert_eq!(password(&path, "learner").unwrap(), "abc");
        let err = password(&path, "actor").unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains(DICTIONARY), "{err}");
        std::fs::write(&path, "learner:abc\n").unwrap();
        assert!(
            password(&path, "actor")
                .unwrap_err()
                .to_string()
                .contains("no user `actor`")
        );
        assert!(
            ensure(&dir).is_err(),
            "an incomplete dictionary is not kept silently"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
