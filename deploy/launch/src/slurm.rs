//! Running an experiment across a Slurm job's allocation (`bpa run --slurm`, inside `sbatch`
//! or `salloc`): Slurm says which nodes the job has (`SLURM_JOB_NODELIST` expanded by
//! `scontrol show hostnames`) and how each is reached (`scontrol show node`: its `NodeAddr`,
//! used where the node's name does not resolve); the launcher stays on the node it was started
//! on (the batch step's, the first), and every role it starts is an `srun` step on a node of
//! its own: learner and advisor shards spread over the nodes, the actors of the pool on every
//! node. Nothing is scheduled here: Slurm places the steps where they are told to go.

use std::net::ToSocketAddrs;
use std::process::Command;

use anyhow::{Context, Result, bail};

/// One node of the allocation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    /// Slurm's name for it (`-w NAME`).
    pub name: String,
    /// How the other nodes reach it: its name when that resolves, else Slurm's `NodeAddr`.
    pub addr: String,
}

/// The job's nodes, the launcher's first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Allocation {
    /// The job (`SLURM_JOB_ID`).
    pub job: String,
    /// Every node of the job; `nodes[0]` is the launcher's.
    pub nodes: Vec<Node>,
}

/// Runs a Slurm command, naming it in the error.
fn slurm_command(program: &str, args: &[&str]) -> Result<String> {
    let output = Command::new(program)
        .args(args)
        .output()
        .with_context(|| format!("--slurm: running `{program}` (is Slurm's client on PATH?)"))?;
    if !output.status.success() {
        bail!(
            "--slurm: `{program} {}` failed ({}): {}",
            args.join(" "),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&output.stdout).into_owned())
}

/// `NodeAddr=` of `scontrol show node` output.
fn node_addr(show: &str) -> Option<String> {
    show.split_whitespace()
        .find_map(|w| w.strip_prefix("NodeAddr="))
        .map(str::to_string)
}

/// Whether `name` resolves to an address here.
fn resolves(name: &str) -> bool {
    (name, 0u16)
        .to_socket_addrs()
        .is_ok_and(|mut a| a.next().is_some())
}

impl Allocation {
    /// The allocation of the job this process runs in, from Slurm's variables and `scontrol`.
    pub fn from_env() -> Result<Allocation> {
        let job = std::env::var("SLURM_JOB_ID").map_err(|_| {
            anyhow::anyhow!("--slurm: no SLURM_JOB_ID: run inside a Slurm job (sbatch deploy/slurm/bpa.sbatch, or salloc)")
        })?;
        let list = std::env::var("SLURM_JOB_NODELIST")
            .or_else(|_| std::env::var("SLURM_NODELIST"))
            .map_err(|_| anyhow::anyhow!("--slurm: job {job} has no SLURM_JOB_NODELIST"))?;
        let here = std::env::var("SLURMD_NODENAME").ok();
        let mut names: Vec<String> = slurm_command("scontrol", &["show", "hostnames", &list])?
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect();
        if names.is_empty() {
            bail!("--slurm: job {job}'s node list `{list}` names no node");
        }
        // The launcher's node first.
        if let Some(here) = here
            && let Some(i) = names.iter().position(|n| *n == here)
        {
            let first = names.remove(i);
            names.insert(0, first);
        }
        let nodes = names
            .into_iter()
            .map(|name| {
                let addr = if resolves(&name) {
                    name.clone()
                } else {
                    let show = slurm_command("scontrol", &["show", "node", &name])?;
                    node_addr(&show).ok_or_else(|| {
                        anyhow::anyhow!(
                            "--slurm: node {name}'s name does not resolve and `scontrol show node {name}` gives no NodeAddr"
                        )
                    })?
                };
                Ok(Node { name, addr })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Allocation { job, nodes })
    }

    /// The node a child of this name runs on: learner shard I on node I + 1, advisor shard J
    /// on node N + J + 1 (N learner shards), both modulo the nodes, so that the shards are
    /// spread over the nodes and leave the launcher's node to the last; pool actor K on node
    /// K; the human node and a human run's actor with the launcher (the page a person opens).
    pub fn node_of(&self, role: &str, learner_shards: u32) -> &Node {
        let n = self.nodes.len().max(1);
        let index = |rest: &str| -> Option<usize> { rest.split("-r").next()?.parse().ok() };
        let at = if role == "learner" {
            1
        } else if let Some(i) = role.strip_prefix("learner-").and_then(index) {
            1 + i
        } else if role == "advisor" {
            1 + learner_shards as usize
        } else if let Some(j) = role.strip_prefix("advisor-").and_then(index) {
            1 + learner_shards as usize + j
        } else if role.starts_with("actor-human-") {
            0
        } else {
            // A pool actor, `actor-K`; anything else stays with the launcher.
            role.strip_prefix("actor-").and_then(index).unwrap_or(0)
        };
        &self.nodes[at % n]
    }

    /// `srun` arguments that run one step on `node`, sharing the job's resources with the
    /// others (`--overlap`), named after the role for `squeue --steps`.
    pub fn srun_args(&self, node: &Node, role: &str) -> Vec<String> {
        [
            "--overlap",
            "--nodes=1",
            "--ntasks=1",
            "--quiet",
            "--kill-on-bad-exit=0",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([
            format!("--jobid={}", self.job),
            format!("--nodelist={}", node.name),
            format!("--job-name={role}"),
        ])
        .collect()
    }
}

/// A listen endpoint moved to `addr` on a port of its own (0: the system picks one, so two
/// nodes on one host never collide).
pub fn endpoint_on(endpoint: &str, addr: &str) -> String {
    let (scheme, _) = endpoint.split_once('/').unwrap_or(("tcp", endpoint));
    let host = if addr.contains(':') {
        format!("[{addr}]")
    } else {
        addr.to_string()
    };
    format!("{scheme}/{host}:0")
}

/// Pool actors for `processes` asked and `nodes` nodes: at least one per node.
pub fn pool_actors(processes: u32, nodes: usize) -> u32 {
    processes.max(nodes as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allocation(n: usize) -> Allocation {
        Allocation {
            job: "7".into(),
            nodes: (1..=n)
                .map(|i| Node {
                    name: format!("n{i}"),
                    addr: format!("10.0.0.{i}"),
                })
                .collect(),
        }
    }

    #[test]
    fn shards_are_spread_over_the_nodes_and_actors_run_on_every_node() {
        let a = allocation(3);
        let on = |role: &str| a.node_of(role, 2).name.clone();
        assert_eq!(on("learner-0"), "n2");
        assert_eq!(on("learner-1"), "n3");
        assert_eq!(on("learner-1-r2"), "n3", "a successor takes its place");
        assert_eq!(on("advisor-0"), "n1");
        assert_eq!(on("advisor-1"), "n2");
        assert_eq!(on("actor-0"), "n1");
        assert_eq!(on("actor-4-r1"), "n2");
        assert_eq!(on("human"), "n1");
        assert_eq!(on("actor-human-3"), "n1");
        assert_eq!(allocation(1).node_of("learner-1", 2).name, "n1");
        assert_eq!(pool_actors(1, 3), 3);
        assert_eq!(pool_actors(5, 3), 5);
    }

    #[test]
    fn a_step_goes_to_its_node_and_listens_on_its_address() {
        let a = allocation(2);
        let args = a.srun_args(&a.nodes[1], "learner-0");
        assert!(args.contains(&"--nodelist=n2".to_string()));
        assert!(args.contains(&"--overlap".to_string()));
        assert!(args.contains(&"--jobid=7".to_string()));
        assert_eq!(
            endpoint_on("tls/10.0.0.1:7447", "10.0.0.2"),
            "tls/10.0.0.2:0"
        );
        assert_eq!(
            endpoint_on("tcp/10.0.0.1:7447", "fe80::1"),
            "tcp/[fe80::1]:0"
        );
        assert_eq!(
            node_addr("NodeName=n1 Arch=x86_64\n   NodeAddr=127.0.0.1 NodeHostName=vm"),
            Some("127.0.0.1".into())
        );
    }
}
