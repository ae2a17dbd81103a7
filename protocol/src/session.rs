//! Opening a zenoh session.
//!
//! The embedded default needs nothing installed: peer mode, listening on 127.0.0.1 (a free
//! port), multicast scouting off; processes find each other through the `connect` endpoint the
//! launcher hands them, then gossip. On several machines, give `mode`, `listen` and `connect`
//! (a zenoh router, or another peer's listener), or a whole zenoh config file.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The environment variable zenoh reads its runtime's threads from, once, at its first use.
pub const ZENOH_RUNTIME_ENV: &str = "ZENOH_RUNTIME";

/// Our processes' zenoh runtime: one worker thread that receives, sends, accepts and runs
/// timers, where zenoh's default has five pools of six threads. A process of ours holds one
/// session whose messages go in request-reply turns (an advice round, then its reply), so each
/// hand-over between zenoh's threads is a wake-up on the critical path. Measured on
/// `cartpole-paper.toml` (2 cores): 61 s with zenoh's default, 57 s with one receiving thread,
/// 48 s with this; ARCHITECTURE gives the figures.
pub const ZENOH_RUNTIME: &str = "(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), \
                                  app: (handover: tx), tx: (worker_threads: 1))";

/// Gives zenoh [`ZENOH_RUNTIME`] unless the environment already names a runtime (a user's
/// `ZENOH_RUNTIME=...` wins). Children started by the launcher inherit the variable.
///
/// # Safety
/// It sets an environment variable: call it first thing in `main`, before any thread starts.
pub unsafe fn default_zenoh_runtime() {
    if std::env::var_os(ZENOH_RUNTIME_ENV).is_none() {
        // SAFETY: the caller promises no other thread exists yet.
        unsafe { std::env::set_var(ZENOH_RUNTIME_ENV, ZENOH_RUNTIME) };
    }
}

/// How to reach the other processes. Serves the experiment file's `[zenoh]` table and the flags.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionArgs {
    /// `peer` (default), `client` or `router`.
    #[serde(default)]
    pub mode: Option<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`. Default: `tcp/127.0.0.1:0`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A zenoh config file (json5); `mode`, `listen` and `connect` are applied on top of it.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
    /// A security folder (`crate::security`: a CA, a certificate and a password per identity):
    /// this process joins with mutual TLS as its identity, authenticates with its password, and
    /// admits from each peer only that peer's own traffic (`crate::access`). Endpoints are then
    /// `tls/…`. `bpa run` makes a folder for each experiment unless told `insecure`.
    #[serde(default)]
    pub secure: Option<PathBuf>,
    /// No authentication, TLS or access rules: any session that reaches the endpoints may
    /// join. Needed to listen on an address other than loopback without `secure`.
    #[serde(default)]
    pub insecure: bool,
    /// Who this process is (its role, or `actor`): set by the process itself.
    #[serde(skip)]
    pub identity: Option<String>,
}

/// Why session settings are refused before anything is opened ([`SessionArgs::validate`],
/// [`SessionArgs::check_security`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SettingsError {
    /// A mode zenoh does not have.
    #[error("mode `{0}` must be peer, client or router")]
    Mode(String),
    /// An endpoint without a link scheme.
    #[error("endpoint `{0}` must look like tcp/HOST:PORT")]
    Endpoint(String),
    /// Both a security folder and `insecure`.
    #[error("`secure` and `insecure` together: choose one")]
    SecureAndInsecure,
    /// A secure experiment's endpoint that is not TLS.
    #[error(
        "endpoint `{0}`: a secure experiment's endpoints are tls/HOST:PORT (or pass --insecure)"
    )]
    NotTls(String),
    /// A TLS endpoint without the experiment's keys.
    #[error(
        "endpoint `{0}` needs the experiment's keys: give --secure DIR (made by `bpa keys init \
         DIR`), or use tcp/ endpoints with --insecure"
    )]
    NeedsKeys(String),
    /// Listening beyond loopback with neither keys nor `insecure`.
    #[error(
        "listening on `{0}` without --secure would let anyone who reaches it join: give --secure \
         DIR (made by `bpa keys init DIR`), or --insecure on a network you trust"
    )]
    OpenListener(String),
}

/// Why a session could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The settings are refused.
    #[error("zenoh config: {0}")]
    Settings(#[from] SettingsError),
    /// The security folder does not serve this process.
    #[error("zenoh config: {0}")]
    Security(#[from] crate::security::SecurityError),
    /// The settings do not make a valid zenoh config.
    #[error("zenoh config: {0}")]
    Config(String),
    /// zenoh could not open the session.
    #[error("opening the zenoh session: {0}")]
    Open(String),
}

impl SessionArgs {
    /// Checks the settings before anything is opened.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if let Some(mode) = &self.mode
            && !["peer", "client", "router"].contains(&mode.as_str())
        {
            return Err(SettingsError::Mode(mode.clone()));
        }
        for e in self.listen.iter().chain(&self.connect) {
            if !e.contains('/') {
                return Err(SettingsError::Endpoint(e.clone()));
            }
        }
        if self.secure.is_some() && self.insecure {
            return Err(SettingsError::SecureAndInsecure);
        }
        Ok(())
    }

    /// Whether these settings keep strangers out: with `secure`, every endpoint is TLS;
    /// without it, nothing listens beyond loopback unless `insecure` says so.
    pub fn check_security(&self) -> Result<(), SettingsError> {
        if self.secure.is_some() {
            if let Some(e) = self
                .listen
                .iter()
                .chain(&self.connect)
                .find(|e| e.split('/').next() != Some(crate::security::SCHEME))
            {
                return Err(SettingsError::NotTls(e.clone()));
            }
        } else if let Some(e) = self
            .listen
            .iter()
            .chain(&self.connect)
            .find(|e| e.split('/').next() == Some(crate::security::SCHEME))
        {
            return Err(SettingsError::NeedsKeys(e.clone()));
        } else if !self.insecure
            && let Some(e) = self.listen.iter().find(|e| !is_loopback(e))
        {
            return Err(SettingsError::OpenListener(e.clone()));
        }
        Ok(())
    }

    /// Whether this session is a client of a router (it neither listens nor serves others).
    pub fn is_client(&self) -> bool {
        self.mode.as_deref() == Some("client")
    }

    /// How the launcher's child processes reach the experiment, given the launcher's own
    /// settings (its `listen` already resolved to real endpoints):
    /// - the launcher a client of a router: the children are clients of the same router;
    /// - the launcher a router: the children are its clients;
    /// - the launcher a peer: the children are peers that connect to its listeners.
    ///
    /// A config file goes to the children as it is; a wildcard address (`0.0.0.0`) becomes
    /// loopback, since the children run on the launcher's machine.
    pub fn for_children(&self) -> SessionArgs {
        let loopback = |l: &String| l.replace("0.0.0.0", "127.0.0.1");
        let (mode, connect, listen) = match self.mode.as_deref() {
            Some("client") => (Some("client".into()), self.connect.clone(), Vec::new()),
            Some("router") => (
                Some("client".into()),
                self.listen.iter().map(loopback).collect(),
                Vec::new(),
            ),
            // Peers that other hosts reach as they reach the launcher: on its addresses, on
            // ports of their own.
            _ => (
                None,
                self.listen.iter().map(loopback).collect(),
                self.listen
                    .iter()
                    .filter(|l| !is_loopback(l))
                    .map(|l| any_port(l))
                    .collect(),
            ),
        };
        SessionArgs {
            mode,
            listen,
            connect,
            config_file: self.config_file.clone(),
            secure: self.secure.clone(),
            insecure: self.insecure,
            identity: None,
        }
    }

    /// These arguments for a process of identity `who` (`crate::access::IDENTITIES`).
    pub fn as_identity(mut self, who: &str) -> SessionArgs {
        self.identity = Some(who.to_string());
        self
    }

    /// The zenoh config these arguments describe.
    pub fn to_config(&self) -> Result<zenoh::Config, SessionError> {
        self.validate()?;
        self.check_security()?;
        let cfg_err = |e: zenoh::Error| SessionError::Config(e.to_string());
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| SessionError::Config(format!("{}: {e}", path.display())))?,
            None => {
                let mut c = zenoh::Config::default();
                c.insert_json5("scouting/multicast/enabled", "false")
                    .map_err(cfg_err)?;
                // Of two peers that learn of each other by gossip, only one connects: with
                // usrpwd, both connecting at once can leave them with no link at all
                // (eclipse-zenoh/zenoh#2577).
                c.insert_json5("scouting/gossip/autoconnect_strategy", r#""greater-zid""#)
                    .map_err(cfg_err)?;
                if !self.is_client() {
                    let scheme = if self.secure.is_some() {
                        crate::security::SCHEME
                    } else {
                        "tcp"
                    };
                    c.insert_json5(
                        "listen/endpoints",
                        &json(&[format!("{scheme}/127.0.0.1:0")]),
                    )
                    .map_err(cfg_err)?;
                }
                c
            }
        };
        let mode = self.mode.as_deref().unwrap_or("peer");
        config.insert_json5("mode", &json(&mode)).map_err(cfg_err)?;
        if !self.listen.is_empty() {
            config
                .insert_json5("listen/endpoints", &json(&self.listen))
                .map_err(cfg_err)?;
        }
        if !self.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &json(&self.connect))
                .map_err(cfg_err)?;
        }
        if let Some(dir) = &self.secure {
            let who = self.identity.as_deref().ok_or_else(|| {
                SessionError::Config("a security folder given, but no identity to join as".into())
            })?;
            crate::security::apply(&mut config, dir, who)?;
        }
        Ok(config)
    }

    /// Opens the session (blocking).
    pub fn open(&self) -> Result<zenoh::Session, SessionError> {
        use zenoh::Wait;
        let config = self.to_config()?;
        zenoh::open(config)
            .wait()
            .map_err(|e| SessionError::Open(e.to_string()))
    }
}

/// The endpoint `proto/HOST:PORT` with port 0 (any free one).
fn any_port(endpoint: &str) -> String {
    match endpoint.rsplit_once(':') {
        Some((head, _)) => format!("{head}:0"),
        None => endpoint.to_string(),
    }
}

/// Whether an endpoint (`proto/HOST:PORT[#…]`) is on loopback.
pub fn is_loopback(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let addr = addr.split(['#', '?']).next().unwrap_or(addr);
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// A free TCP port on 127.0.0.1, for a launcher that wants its peers to connect to it.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}

/// Two sessions that meet over loopback TCP (multicast scouting off, as always): the first listens on a free port
/// of 127.0.0.1, the second connects to it. For tests that put two processes' ends in one.
pub fn loopback_pair() -> Result<(zenoh::Session, zenoh::Session), SessionError> {
    let port = free_loopback_port().map_err(|e| SessionError::Open(e.to_string()))?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let listener = SessionArgs {
        listen: vec![endpoint.clone()],
        ..Default::default()
    }
    .open()?;
    let connected = SessionArgs {
        connect: vec![endpoint],
        ..Default::default()
    }
    .open()?;
    Ok((listener, connected))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn launcher(mode: Option<&str>) -> SessionArgs {
        SessionArgs {
            mode: mode.map(str::to_string),
            listen: vec!["tcp/0.0.0.0:7447".into()],
            connect: vec!["tcp/10.0.0.9:7447".into()],
            config_file: None,
            secure: Some("security".into()),
            insecure: false,
            identity: Some("launcher".into()),
        }
    }

    #[test]
    fn children_join_as_the_launcher_does_with_its_keys_but_their_own_identity() {
        let peer = launcher(None).for_children();
        assert_eq!(peer.mode, None);
        assert_eq!(
            peer.connect,
            ["tcp/127.0.0.1:7447"],
            "the launcher's listener"
        );
        let client = launcher(Some("client")).for_children();
        assert_eq!(client.mode.as_deref(), Some("client"));
        assert_eq!(client.connect, ["tcp/10.0.0.9:7447"], "the same router");
        let of_router = launcher(Some("router")).for_children();
        assert_eq!(of_router.mode.as_deref(), Some("client"));
        assert_eq!(
            of_router.connect,
            ["tcp/127.0.0.1:7447"],
            "the launcher itself"
        );
        assert_eq!(
            peer.listen,
            ["tcp/0.0.0.0:0"],
            "reachable as the launcher is"
        );
        for child in [client, of_router] {
            assert!(child.listen.is_empty());
            assert_eq!(child.secure, launcher(None).secure);
            assert_eq!(child.identity, None, "each child names its own identity");
        }
        assert_eq!(peer.secure, launcher(None).secure);
    }

    #[test]
    fn a_security_folder_without_an_identity_is_a_config_error() {
        let mut args = launcher(None);
        args.listen = vec!["tls/0.0.0.0:7447".into()];
        args.connect = vec![];
        args.identity = None;
        let Err(SessionError::Config(e)) = args.to_config() else {
            panic!("no error")
        };
        assert!(e.contains("identity"), "{e}");
    }

    #[test]
    fn strangers_are_kept_out_unless_told_insecure() {
        let open = |listen: &str, secure: bool, insecure: bool| SessionArgs {
            listen: vec![listen.into()],
            secure: secure.then(|| "keys".into()),
            insecure,
            ..Default::default()
        };
        assert!(
            open("tcp/127.0.0.1:7447", false, false)
                .check_security()
                .is_ok()
        );
        assert!(
            open("tcp/[::1]:7447", false, false)
                .check_security()
                .is_ok()
        );
        let e = open("tcp/0.0.0.0:7447", false, false)
            .check_security()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--secure") && e.contains("--insecure"), "{e}");
        assert!(
            open("tcp/10.0.0.1:7447", false, true)
                .check_security()
                .is_ok()
        );
        assert!(
            open("tls/10.0.0.1:7447", true, false)
                .check_security()
                .is_ok()
        );
        let e = open("tcp/10.0.0.1:7447", true, false)
            .check_security()
            .unwrap_err()
            .to_string();
        assert!(e.contains("tls/"), "{e}");
        assert!(open("tls/10.0.0.1:7447", true, true).validate().is_err());
        let e = open("tls/10.0.0.1:7447", false, true)
            .check_security()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--secure"), "{e}");
    }
}
