//! Before any role starts in a Slurm job, every other node of the job must reach the
//! launcher's endpoint: each tries it from an `srun` step of its own (`bpa reach`), all at
//! once, and a node that cannot is named at once rather than after the roles' own waits.

use std::net::{TcpStream, ToSocketAddrs};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use bpa_protocol::session::SessionArgs;

use crate::slurm::Allocation;

/// How long one node tries to connect.
pub const REACH_TIMEOUT: Duration = Duration::from_secs(3);
/// How long the check waits for every node's step (Slurm starts a step in well under a second;
/// a node that does not run one at all is named too).
const CHECK_TIMEOUT: Duration = Duration::from_secs(30);

/// `HOST:PORT` of a zenoh endpoint (`tls/HOST:PORT#…`).
fn host_port(endpoint: &str) -> &str {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    addr.split(['#', '?']).next().unwrap_or(addr)
}

/// `bpa reach HOST:PORT`: connects once, within `timeout`.
pub fn reach(addr: &str, timeout: Duration) -> Result<()> {
    let targets: Vec<_> = addr
        .to_socket_addrs()
        .with_context(|| format!("{addr} does not resolve"))?
        .collect();
    let mut last = None;
    for target in targets {
        match TcpStream::connect_timeout(&target, timeout) {
            Ok(_) => return Ok(()),
            Err(e) => last = Some(e),
        }
    }
    match last {
        Some(e) => bail!("{addr}: {e}"),
        None => bail!("{addr} resolves to no address"),
    }
}

/// Every node but the launcher's reaches the host of the launcher's first listen endpoint (at
/// a probe port opened for the check: a bare connection to zenoh's own port would make it warn
/// of a broken handshake), or the error names each node that does not, and why.
pub fn check(allocation: &Allocation, session: &SessionArgs) -> Result<()> {
    let Some(endpoint) = session.listen.first() else {
        return Ok(());
    };
    let host = host_port(endpoint)
        .rsplit_once(':')
        .map_or(host_port(endpoint), |(h, _)| h);
    let probe =
        std::net::TcpListener::bind((host.trim_start_matches('[').trim_end_matches(']'), 0))
            .with_context(|| format!("--slurm: opening a probe port on {host}"))?;
    let target = probe.local_addr()?.to_string();
    let exe = std::env::current_exe().context("locating the bpa binary")?;
    let here = &allocation.nodes[0];
    let mut steps = Vec::new();
    for node in allocation.nodes.iter().skip(1) {
        let child = Command::new("srun")
            .args(allocation.srun_args(node, "reach"))
            .arg(&exe)
            .args(["reach", &target])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("--slurm: starting an srun step on {}", node.name))?;
        steps.push((node, child));
    }
    let until = Instant::now() + CHECK_TIMEOUT;
    let mut failed = Vec::new();
    for (node, mut child) in steps {
        let status = loop {
            match child.try_wait()? {
                Some(status) => break Some(status),
                None if Instant::now() > until => {
                    let _ = child.kill();
                    let _ = child.wait();
                    break None;
                }
                None => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        let mut said = String::new();
        if let Some(mut err) = child.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut err, &mut said);
        }
        let said = said.lines().last().unwrap_or("").trim().to_string();
        match status {
            Some(s) if s.success() => {}
            Some(s) => failed.push(format!("{} ({s}): {said}", node.name)),
            None => failed.push(format!(
                "{} (no answer within {CHECK_TIMEOUT:?})",
                node.name
            )),
        }
    }
    if !failed.is_empty() {
        drop(probe);
        bail!(
            "--slurm: the launcher on {} listens at {target}, and these nodes of job {} cannot reach it: {}. Make {} reachable from them (its NodeAddr, or a name that resolves there), or allocate nodes that can reach each other",
            here.name,
            allocation.job,
            failed.join("; "),
            here.name
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_port_nobody_listens_on_is_not_reached_and_says_why() {
        assert_eq!(host_port("tls/10.0.0.1:7447#iface=eth0"), "10.0.0.1:7447");
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let open = listener.local_addr().unwrap().to_string();
        reach(&open, REACH_TIMEOUT).unwrap();
        drop(listener);
        let err = reach(&open, REACH_TIMEOUT).unwrap_err().to_string();
        assert!(err.contains(&open), "{err}");
    }
}
