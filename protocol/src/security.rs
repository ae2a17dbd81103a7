//! An experiment's security folder: what its processes need to admit only each other, and each
//! only to its own traffic. `bpa run` makes one per experiment (`RESULTS/<exp>/security/`);
//! `bpa keys init DIR` makes one to copy to several hosts (`--secure DIR`).
//!
//! | file | what |
//! |---|---|
//! | `ca.pem` | the experiment's certificate authority (its key is thrown away once it signed) |
//! | `<identity>.pem`, `<identity>-key.pem` | a certificate whose common name is the identity, and its key |
//! | `usrpwd.txt` | one `user:password` line per identity ([`crate::credentials`]) |
//! | `zenohd.json5` | a router config with the same certificates, users and rules, for a stock `zenohd` |
//!
//! A process of identity `who` ([`access::IDENTITIES`]) joins with mutual TLS, presenting
//! `who.pem`, authenticates as user `who`, and applies [`access::access_control`]. Certificates
//! name identities, not hosts: a role may run on any host, so the name of the host connected to
//! is not checked against the certificate (`verify_name_on_connect: false`); the experiment's CA
//! and the common name are what admit a peer.

use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::access::{self, IDENTITIES, ROUTER};
use crate::credentials::{self, CredentialsError};
use crate::file_error::FileError;

/// The CA's certificate.
pub const CA: &str = "ca.pem";
/// The router config for `zenohd -c`.
pub const ROUTER_CONFIG: &str = "zenohd.json5";
/// The link of a secure experiment's endpoints (`tls/HOST:PORT`).
pub const SCHEME: &str = "tls";
/// Where the router config listens, unless told otherwise.
pub const ROUTER_LISTEN: &str = "tls/0.0.0.0:7447";

/// Why a security folder could not be made, or does not serve a process. Each message names the
/// folder or the file.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    /// A file or the folder could not be made, read or written.
    #[error(transparent)]
    File(#[from] FileError),
    /// The password dictionary could not be made or read.
    #[error(transparent)]
    Credentials(#[from] CredentialsError),
    /// A file that a process of identity `who` needs is not in the folder.
    #[error(
        "security folder {}: no {} for the {who} (make the folder with `bpa keys init DIR` and \
         copy it, or that file, to this host)",
        dir.display(),
        file.display()
    )]
    Missing {
        /// The security folder.
        dir: PathBuf,
        /// The missing file.
        file: PathBuf,
        /// The identity that needs it.
        who: String,
    },
    /// rcgen could not make or sign a certificate.
    #[error("making certificates: {0}")]
    Certificates(#[from] rcgen::Error),
    /// A setting that zenoh refuses.
    #[error("zenoh config {key}: {message}")]
    Config {
        /// The config key.
        key: &'static str,
        /// zenoh's reason.
        message: String,
    },
    /// The router config could not be written as JSON.
    #[error("{ROUTER_CONFIG}: {0}")]
    RouterConfig(serde_json::Error),
}

/// `who`'s certificate in the folder.
pub fn certificate(dir: &Path, who: &str) -> PathBuf {
    dir.join(format!("{who}.pem"))
}

/// `who`'s private key in the folder.
pub fn private_key(dir: &Path, who: &str) -> PathBuf {
    dir.join(format!("{who}-key.pem"))
}

/// The folder `dir`, made when it has no CA yet (the folder `0700`, keys and passwords
/// `0600`), else kept as it is: a resumed experiment's processes, and every host it was copied
/// to, keep the first keys (each process checks its own files when it joins, [`check`]).
/// Returns the folder as an absolute path.
pub fn ensure(dir: &Path) -> Result<PathBuf, SecurityError> {
    let fresh = !dir.join(CA).exists();
    if fresh {
        credentials::ensure(dir)?;
        make_certificates(dir)?;
    }
    let dir = std::fs::canonicalize(dir).map_err(FileError::at("security folder", dir))?;
    if fresh {
        let text = serde_json::to_string_pretty(&router_config(&dir, ROUTER_LISTEN)?)
            .map_err(SecurityError::RouterConfig)?;
        write_file(&dir.join(ROUTER_CONFIG), &text, 0o600)?;
    }
    Ok(dir)
}

/// Whether the folder holds what a process of identity `who` needs: the CA, `who`'s
/// certificate and key, and `who`'s password; an error that names what is missing. A host
/// needs only the files of the roles it runs.
pub fn check(dir: &Path, who: &str) -> Result<(), SecurityError> {
    for needed in [dir.join(CA), certificate(dir, who), private_key(dir, who)] {
        if !needed.exists() {
            return Err(SecurityError::Missing {
                dir: dir.to_path_buf(),
                file: needed,
                who: who.to_string(),
            });
        }
    }
    credentials::password(&dir.join(credentials::DICTIONARY), who)?;
    Ok(())
}

fn write_file(path: &Path, text: &str, mode: u32) -> Result<(), SecurityError> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(mode)
        .open(path)
        .map_err(FileError::at("creating", path))?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .map_err(FileError::at("writing", path))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .map_err(FileError::at("restricting", path))?;
    Ok(())
}

/// A fresh CA, and a certificate signed by it for every identity (ECDSA P-256).
fn make_certificates(dir: &Path) -> Result<(), SecurityError> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    let ca_key = KeyPair::generate()?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.distinguished_name
        .push(DnType::CommonName, "BPA experiment CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key)?;
    write_file(&dir.join(CA), &ca_cert.pem(), 0o644)?;
    let issuer = Issuer::new(ca, ca_key);
    for who in IDENTITIES {
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::new(vec![who.to_string()])?;
        params.distinguished_name.push(DnType::CommonName, who);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let cert = params.signed_by(&key, &issuer)?;
        write_file(&private_key(dir, who), &key.serialize_pem(), 0o600)?;
        write_file(&certificate(dir, who), &cert.pem(), 0o644)?;
    }
    Ok(())
}

/// What a process of identity `who` adds to its zenoh config: user `who`, mutual TLS with
/// `who`'s certificate, the access rules. `dir` must be absolute for a config used elsewhere.
pub fn settings(dir: &Path, who: &str) -> Result<Vec<(&'static str, Value)>, SecurityError> {
    check(dir, who)?;
    let path = |p: PathBuf| Value::String(p.display().to_string());
    let dictionary = dir.join(credentials::DICTIONARY);
    let password = credentials::password(&dictionary, who)?;
    Ok(vec![
        ("transport/auth/usrpwd/user", json!(who)),
        ("transport/auth/usrpwd/password", json!(password)),
        ("transport/auth/usrpwd/dictionary_file", path(dictionary)),
        ("transport/link/tls/root_ca_certificate", path(dir.join(CA))),
        ("transport/link/tls/enable_mtls", json!(true)),
        ("transport/link/tls/verify_name_on_connect", json!(false)),
        (
            "transport/link/tls/listen_certificate",
            path(certificate(dir, who)),
        ),
        (
            "transport/link/tls/listen_private_key",
            path(private_key(dir, who)),
        ),
        (
            "transport/link/tls/connect_certificate",
            path(certificate(dir, who)),
        ),
        (
            "transport/link/tls/connect_private_key",
            path(private_key(dir, who)),
        ),
        ("access_control", access::access_control()),
    ])
}

/// Applies [`settings`] to `config`.
pub fn apply(config: &mut zenoh::Config, dir: &Path, who: &str) -> Result<(), SecurityError> {
    for (key, value) in settings(dir, who)? {
        config
            .insert_json5(key, &value.to_string())
            .map_err(|e| SecurityError::Config {
                key,
                message: e.to_string(),
            })?;
    }
    Ok(())
}

/// A whole router config (json5 is a superset of this JSON): router mode, listening on
/// `listen`, as the `router` identity, multicast scouting off.
pub fn router_config(dir: &Path, listen: &str) -> Result<Value, SecurityError> {
    let mut config = json!({
        "mode": "router",
        "listen": { "endpoints": [listen] },
        "scouting": { "multicast": { "enabled": false } },
    });
    for (key, value) in settings(dir, ROUTER)? {
        let mut at = &mut config;
        let parts: Vec<&str> = key.split('/').collect();
        for part in &parts[..parts.len() - 1] {
            at = &mut at[*part];
        }
        at[parts[parts.len() - 1]] = value;
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fresh_folder_has_every_identity_keeps_keys_private_and_is_kept() {
        let dir = std::env::temp_dir().join(format!("bpa-security-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let abs = ensure(&dir).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&abs), 0o700);
        for who in IDENTITIES {
            assert_eq!(mode(&private_key(&abs, who)), 0o600, "{who}");
            let pem = std::fs::read_to_string(certificate(&abs, who)).unwrap();
            assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        }
        let ca = std::fs::read_to_string(abs.join(CA)).unwrap();
        assert_eq!(ensure(&dir).unwrap(), abs);
        assert_eq!(std::fs::read_to_string(abs.join(CA)).unwrap(), ca, "kept");
        // The router config is a config zenoh opens.
        let text = std::fs::read_to_string(abs.join(ROUTER_CONFIG)).unwrap();
        let path = abs.join("copy.json5");
        std::fs::write(&path, text).unwrap();
        let config = zenoh::Config::from_file(&path).expect("zenoh reads the router config");
        assert_eq!(config.get_json("mode").unwrap(), "\"router\"");
        std::fs::remove_file(private_key(&abs, "advisor")).unwrap();
        let e = check(&abs, "advisor").unwrap_err().to_string();
        assert!(
            e.contains("advisor-key.pem") && e.contains("bpa keys init"),
            "{e}"
        );
        assert!(check(&abs, "learner").is_ok(), "the learner has its own");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
