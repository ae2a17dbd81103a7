//! The command lines of the roles a launcher starts as children (`bpa learner`, `bpa advisor`,
//! `bpa human`, `bpa actor`), and of a role started by hand. One definition per flag: the same
//! structs parse a child's command line (`bpa`'s `cli`) and write it ([`command_line`], for
//! `children`), so a flag cannot be spelt two ways.

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};
use clap::{ArgAction, Args};
use serde::Serialize;

use bpa_protocol::plan::Plan;
use bpa_protocol::session::SessionArgs;

/// Zenoh settings; flags override the experiment file's `[zenoh]` table.
#[derive(Args, Clone, Default, Serialize)]
pub struct ZenohFlags {
    /// peer (default), client or router.
    #[arg(long)]
    pub mode: Option<String>,
    /// Endpoint to listen on (repeatable), e.g. tls/0.0.0.0:7447 (tcp/… with --insecure).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. tls/10.0.0.5:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// A zenoh json5 config file.
    #[arg(long = "zenoh-config")]
    pub config_file: Option<PathBuf>,
    /// The experiment's security folder (from `bpa keys init DIR`, or the RESULTS/EXP/security/
    /// that `bpa run` makes): mutual TLS, a password and access rules per role; endpoints are
    /// then tls/HOST:PORT. Copy the folder to join from another host.
    #[arg(long, value_name = "DIR")]
    pub secure: Option<PathBuf>,
    /// No authentication, TLS or access rules: any zenoh session that reaches the endpoints may
    /// join (by default `bpa run` makes a security folder for each experiment). Needed to
    /// listen beyond loopback without --secure.
    #[arg(long, conflicts_with = "secure")]
    pub insecure: bool,
}

impl ZenohFlags {
    /// The flags that give a child `session` (the launcher's [`SessionArgs::for_children`]).
    pub fn of(session: &SessionArgs) -> Self {
        ZenohFlags {
            mode: session.mode.clone(),
            listen: session.listen.clone(),
            connect: session.connect.clone(),
            config_file: session.config_file.clone(),
            secure: session.secure.clone(),
            insecure: session.insecure,
        }
    }

    /// These flags laid over `base` (the experiment's `[zenoh]` table).
    pub fn over(&self, base: &SessionArgs) -> SessionArgs {
        let mut s = base.clone();
        if self.mode.is_some() {
            s.mode.clone_from(&self.mode);
        }
        if !self.listen.is_empty() {
            s.listen.clone_from(&self.listen);
        }
        if !self.connect.is_empty() {
            s.connect.clone_from(&self.connect);
        }
        if self.config_file.is_some() {
            s.config_file.clone_from(&self.config_file);
        }
        if self.secure.is_some() {
            s.secure.clone_from(&self.secure);
            s.insecure = false;
        }
        if self.insecure {
            s.insecure = true;
            s.secure = None;
        }
        s
    }
}

/// What every role started by hand takes: the experiment, a report file, zenoh settings.
#[derive(Args, Serialize)]
pub struct RoleArgs {
    /// Experiment file (TOML) or plan.json.
    pub plan: PathBuf,
    /// Write a JSON report (rejected messages, peak memory) here at exit.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Zenoh settings over the experiment's `[zenoh]` table.
    #[command(flatten)]
    #[serde(flatten)]
    pub zenoh: ZenohFlags,
}

impl RoleArgs {
    /// This process's zenoh session: the flags over the experiment's `[zenoh]` table, joined
    /// as identity `who` when the experiment is secure.
    pub fn open_session(&self, plan: &Plan, who: &str) -> Result<zenoh::Session> {
        Ok(self
            .zenoh
            .over(&plan.config.zenoh)
            .as_identity(who)
            .open()?)
    }
}

/// What the learner and the advisor, the two services that keep checkpoints, both take.
#[derive(Args, Serialize, Default)]
pub struct ServiceFlags {
    /// Take the runs up at the episodes this resume.json names (written by `bpa run` / `bpa
    /// resume` before a restart), from the checkpoints (the advisor's under --out, with its
    /// saved cluster model instead of a new fit).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Keep every checkpoint (the launcher that started this process prunes them, keeping
    /// boundaries the learner and the advisor share).
    #[arg(long)]
    pub no_prune: bool,
    /// Keep running when the launcher goes away (for a process started by hand).
    #[arg(long)]
    pub standalone: bool,
}

/// `bpa learner`.
#[derive(Args, Serialize)]
pub struct LearnerArgs {
    /// The experiment, report and zenoh settings.
    #[command(flatten)]
    #[serde(flatten)]
    pub role: RoleArgs,
    /// Checkpoint each run here (RUN/learner-eEPISODE.ckpt, at the boundaries of the
    /// checkpoint table) and write RUN.bpk policies at exit.
    #[arg(long)]
    pub checkpoints: Option<PathBuf>,
    /// Resume, pruning, and whether to outlive the launcher.
    #[command(flatten)]
    #[serde(flatten)]
    pub service: ServiceFlags,
    /// Threads that train runs [default: one per core, at most one per run]. A run's numbers
    /// do not depend on it.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub workers: Option<u32>,
    /// Serve shard I of N of the runs: those whose index is I modulo N (N: the experiment's
    /// `[shards] learner`; needed when it is above 1).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
}

/// `bpa advisor`.
#[derive(Args, Serialize)]
pub struct AdvisorArgs {
    /// The experiment, report and zenoh settings.
    #[command(flatten)]
    #[serde(flatten)]
    pub role: RoleArgs,
    /// The results folder: the fitted clusters (elbow and clusters, JSON and PNG) go here, and
    /// run checkpoints under its checkpoints/.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Resume, pruning, and whether to outlive the launcher.
    #[command(flatten)]
    #[serde(flatten)]
    pub service: ServiceFlags,
    /// Serve shard I of M of the runs: those whose index is I modulo M (M: the experiment's
    /// `[shards] advisor`; needed when it is above 1). Shard 0 also serves the cluster model.
    #[arg(long, value_name = "I/M")]
    pub shard: Option<String>,
}

/// `bpa human`.
#[derive(Args, Serialize)]
pub struct HumanArgs {
    /// The experiment, report and zenoh settings.
    #[command(flatten)]
    #[serde(flatten)]
    pub role: RoleArgs,
    /// Address of the page (loopback unless --allow-remote).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// The page's token (default: $BPA_HUMAN_TOKEN, else a fresh random one), printed in its
    /// URL.
    #[arg(long)]
    pub token: Option<String>,
    /// Serve the page on an address other than loopback (prints a warning).
    #[arg(long)]
    pub allow_remote: bool,
    /// Keep running when the launcher goes away (for a node started by hand).
    #[arg(long)]
    pub standalone: bool,
}

/// `bpa actor`.
#[derive(Args, Serialize)]
pub struct ActorArgs {
    /// The experiment, report and zenoh settings.
    #[command(flatten)]
    #[serde(flatten)]
    pub role: RoleArgs,
    /// This process's index among the actor processes (a fixed share of the runs, with --of).
    /// Without --index/--of the actor joins the pool: it claims runs from the launcher, and a
    /// run it held goes to another actor when it dies.
    #[arg(long, requires = "of")]
    pub index: Option<usize>,
    /// How many actor processes share the experiment's runs (with --index).
    #[arg(long, requires = "index")]
    pub of: Option<u32>,
    /// A pool actor: the most runs it plays at once.
    #[arg(long, default_value_t = ActorArgs::DEFAULT_MAX_RUNS, conflicts_with = "index")]
    pub max_runs: u32,
    /// A pool actor: its id, one key chunk, unique in the experiment (the launcher names the
    /// actors it starts `actor-0`, `actor-1`, …); default `actor-p<pid>-<random>`.
    #[arg(long, conflicts_with = "index")]
    pub id: Option<String>,
}

impl ActorArgs {
    /// `--max-runs` when not given: every run the pool offers.
    pub const DEFAULT_MAX_RUNS: u32 = 1_000_000;
}

/// The command line that parses back into `args`: the positional arguments in order, then
/// `--flag value` for every field that differs from its default (a `true` switch as `--flag`,
/// a list as one `--flag value` per element). The flags' names and defaults come from clap's
/// own definition of `T`, the values from its serde form (flattened structs flatten in both).
pub fn command_line<T: Args + Serialize>(args: &T) -> Result<Vec<OsString>> {
    let command = T::augment_args(clap::Command::new("role"));
    let serde_json::Value::Object(values) = serde_json::to_value(args)? else {
        bail!("a command line is made of a struct's fields");
    };
    let text = |id: &str, v: &serde_json::Value| -> Result<String> {
        match v {
            serde_json::Value::String(s) => Ok(s.clone()),
            serde_json::Value::Number(n) => Ok(n.to_string()),
            other => Err(anyhow!("`{id}`: no command-line form for {other}")),
        }
    };
    let mut line: Vec<OsString> = Vec::new();
    let mut positionals: Vec<_> = command.get_positionals().collect();
    positionals.sort_by_key(|a| a.get_index());
    for arg in positionals {
        let id = arg.get_id().as_str();
        match values.get(id) {
            Some(serde_json::Value::Null) | None => {}
            Some(v) => line.push(text(id, v)?.into()),
        }
    }
    for arg in command.get_arguments().filter(|a| !a.is_positional()) {
        let id = arg.get_id().as_str();
        let Some(long) = arg.get_long() else {
            bail!("`{id}` has no long flag to write it with");
        };
        let flag = format!("--{long}");
        let defaults: Vec<String> = arg
            .get_default_values()
            .iter()
            .map(|d| d.to_string_lossy().into_owned())
            .collect();
        match values.get(id) {
            None | Some(serde_json::Value::Null) => {}
            Some(serde_json::Value::Bool(on)) => {
                if !matches!(arg.get_action(), ArgAction::SetTrue) {
                    bail!("`{id}` is a bool but not a switch");
                }
                if *on {
                    line.push(flag.into());
                }
            }
            Some(serde_json::Value::Array(items)) => {
                for item in items {
                    line.push(flag.clone().into());
                    line.push(text(id, item)?.into());
                }
            }
            Some(v) => {
                let value = text(id, v)?;
                if defaults != [value.clone()] {
                    line.push(flag.into());
                    line.push(value.into());
                }
            }
        }
    }
    Ok(line)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::FromArgMatches;

    /// `args` written as a command line and parsed back: the same fields.
    fn round_trip<T: Args + FromArgMatches + Serialize>(args: &T) -> Vec<OsString> {
        let line = command_line(args).unwrap();
        let command = T::augment_args(clap::Command::new("role").no_binary_name(true));
        let matches = command
            .try_get_matches_from(&line)
            .unwrap_or_else(|e| panic!("{line:?} does not parse: {e}"));
        let back = T::from_arg_matches(&matches).unwrap();
        assert_eq!(
            serde_json::to_value(&back).unwrap(),
            serde_json::to_value(args).unwrap(),
            "{line:?}"
        );
        line
    }

    fn role(report: bool) -> RoleArgs {
        RoleArgs {
            plan: "results/x/plan.json".into(),
            report: report.then(|| "results/x/logs/learner.json".into()),
            zenoh: ZenohFlags {
                mode: Some("client".into()),
                listen: Vec::new(),
                connect: vec!["tls/127.0.0.1:7447".into(), "tls/10.0.0.2:7447".into()],
                config_file: None,
                secure: Some("results/x/security".into()),
                insecure: false,
            },
        }
    }

    #[test]
    fn every_child_command_line_parses_back_into_its_arguments() {
        let learner = round_trip(&LearnerArgs {
            role: role(true),
            checkpoints: Some("results/x/checkpoints".into()),
            service: ServiceFlags {
                resume: Some("results/x/resume.json".into()),
                no_prune: true,
                standalone: false,
            },
            workers: Some(3),
            shard: Some("1/2".into()),
        });
        let text: Vec<_> = learner.iter().map(|a| a.to_string_lossy()).collect();
        assert_eq!(
            text[0], "results/x/plan.json",
            "the plan comes first: {text:?}"
        );
        for flag in [
            "--checkpoints",
            "--no-prune",
            "--workers",
            "--shard",
            "--report",
            "--secure",
        ] {
            assert!(text.iter().any(|a| a == flag), "{flag} missing: {text:?}");
        }
        assert!(!text.iter().any(|a| a == "--standalone"), "{text:?}");
        assert_eq!(text.iter().filter(|a| *a == "--connect").count(), 2);
        round_trip(&AdvisorArgs {
            role: role(false),
            out: Some("results/x".into()),
            service: ServiceFlags {
                resume: None,
                no_prune: false,
                standalone: true,
            },
            shard: Some("1/2".into()),
        });
        round_trip(&HumanArgs {
            role: role(true),
            http: ([0, 0, 0, 0], 9000).into(),
            token: None,
            allow_remote: true,
            standalone: false,
        });
        // A pool actor, and an actor of a fixed share: `--max-runs` conflicts with `--index`,
        // so its default is left out.
        round_trip(&ActorArgs {
            role: role(true),
            index: None,
            of: None,
            max_runs: 4,
            id: Some("actor-0".into()),
        });
        let fixed = round_trip(&ActorArgs {
            role: role(true),
            index: Some(1),
            of: Some(2),
            max_runs: ActorArgs::DEFAULT_MAX_RUNS,
            id: None,
        });
        assert!(!fixed.iter().any(|a| a == "--max-runs"), "{fixed:?}");
    }
}
