//! Opening a zenoh session.
//!
//! The embedded default needs nothing installed: peer mode, listening on 127.0.0.1 (a free
//! port), multicast scouting off; processes find each other through the `connect` endpoint the
//! launcher hands them, then gossip. On several machines, give `mode`, `listen` and `connect`
//! (a zenoh router, or another peer's listener), or a whole zenoh config file.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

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
    /// An experiment's credentials (`crate::credentials`: `user:password` lines): this process
    /// authenticates as `user`, and accepts only sessions that present one of them. `bpa run`
    /// makes fresh ones for each experiment unless told `--insecure`.
    #[serde(default)]
    pub credentials: Option<PathBuf>,
    /// Who this process authenticates as: its role, set by the process itself.
    #[serde(skip)]
    pub user: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("zenoh config: {0}")]
    Config(String),
    #[error("opening the zenoh session: {0}")]
    Open(String),
}

impl SessionArgs {
    pub fn validate(&self) -> Result<(), String> {
        if let Some(mode) = &self.mode
            && !["peer", "client", "router"].contains(&mode.as_str())
        {
            return Err(format!("mode `{mode}` must be peer, client or router"));
        }
        for e in self.listen.iter().chain(&self.connect) {
            if !e.contains('/') {
                return Err(format!("endpoint `{e}` must look like tcp/HOST:PORT"));
            }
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
        let (mode, connect) = match self.mode.as_deref() {
            Some("client") => (Some("client".into()), self.connect.clone()),
            Some("router") => (
                Some("client".into()),
                self.listen.iter().map(loopback).collect(),
            ),
            _ => (None, self.listen.iter().map(loopback).collect()),
        };
        SessionArgs {
            mode,
            listen: Vec::new(),
            connect,
            config_file: self.config_file.clone(),
            credentials: self.credentials.clone(),
            user: None,
        }
    }

    /// These arguments for a process that authenticates as `user` (its role).
    pub fn as_user(mut self, user: &str) -> SessionArgs {
        self.user = Some(user.to_string());
        self
    }

    /// The zenoh config these arguments describe.
    pub fn to_config(&self) -> Result<zenoh::Config, SessionError> {
        self.validate().map_err(SessionError::Config)?;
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
                    c.insert_json5("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#)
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
        if let Some(path) = &self.credentials {
            let user = self.user.as_deref().ok_or_else(|| {
                SessionError::Config("credentials given, but no user to authenticate as".into())
            })?;
            let password =
                crate::credentials::password(path, user).map_err(SessionError::Config)?;
            for (key, value) in [
                ("user", user.to_string()),
                ("password", password),
                ("dictionary_file", path.display().to_string()),
            ] {
                config
                    .insert_json5(&format!("transport/auth/usrpwd/{key}"), &json(&value))
                    .map_err(cfg_err)?;
            }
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

fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// A free TCP port on 127.0.0.1, for a launcher that wants its peers to connect to it.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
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
            credentials: Some("security/usrpwd.txt".into()),
            user: Some("launcher".into()),
        }
    }

    #[test]
    fn children_join_as_the_launcher_does_with_its_credentials_but_their_own_user() {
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
        for child in [peer, client, of_router] {
            assert!(child.listen.is_empty());
            assert_eq!(child.credentials, launcher(None).credentials);
            assert_eq!(child.user, None, "each child names its own role");
        }
    }

    #[test]
    fn credentials_without_a_user_are_a_config_error() {
        let mut args = launcher(None);
        args.user = None;
        assert!(matches!(args.to_config(), Err(SessionError::Config(_))));
    }
}
