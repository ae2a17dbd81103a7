//! A real Slurm cluster on this machine for `tests/slurm.rs`, without systemd: its own munged
//! (a socket of its own), a slurmctld, and slurmd nodes (Debian's build runs several slurmd on
//! one host: `-N NAME`, a port each, `%n` in their paths). `n1` and `n2` are on loopback; `n3`
//! runs in a network namespace of its own (a veth pair to this host), so that it reaches the
//! controller but not the loopback address the other nodes are known by. Everything it started
//! is stopped by pid when it is dropped (its folder removed unless the test failed); a daemon
//! that does not come up fails the test.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The namespace of node `n3`, and its veth pair (this host's end, the namespace's).
const NETNS: &str = "bpa-slurm-n3";
const VETH_HOST: &str = "bpa-slurm-h";
const VETH_NODE: &str = "bpa-slurm-n";
/// This host's end of the pair (the controller's address) and `n3`'s.
const HOST_ADDR: &str = "10.213.0.1";
const N3_ADDR: &str = "10.213.0.2";

/// The running cluster.
pub struct SlurmCluster {
    /// Its folder: config, state, spools and logs.
    pub dir: PathBuf,
    /// `slurm.conf` (give it to every command as `SLURM_CONF`).
    pub conf: PathBuf,
    daemons: Vec<(String, Child)>,
    munged_pid: Option<i32>,
}

fn run(cmd: &mut Command) -> std::process::Output {
    let output = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        output.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn have(program: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {program}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Removes `n3`'s namespace and veth pair (left by an earlier run that was killed, too).
fn remove_netns() {
    let _ = Command::new("ip").args(["netns", "del", NETNS]).output();
    let _ = Command::new("ip").args(["link", "del", VETH_HOST]).output();
}

fn make_netns() {
    remove_netns();
    let ip = |args: &[&str]| run(Command::new("ip").args(args));
    let inside = |args: &[&str]| {
        run(Command::new("ip")
            .args(["netns", "exec", NETNS, "ip"])
            .args(args))
    };
    ip(&["netns", "add", NETNS]);
    ip(&[
        "link", "add", VETH_HOST, "type", "veth", "peer", "name", VETH_NODE,
    ]);
    ip(&["link", "set", VETH_NODE, "netns", NETNS]);
    ip(&["addr", "add", &format!("{HOST_ADDR}/24"), "dev", VETH_HOST]);
    ip(&["link", "set", VETH_HOST, "up"]);
    inside(&["addr", "add", &format!("{N3_ADDR}/24"), "dev", VETH_NODE]);
    inside(&["link", "set", VETH_NODE, "up"]);
    inside(&["link", "set", "lo", "up"]);
    inside(&["route", "add", "default", "via", HOST_ADDR]);
}

impl SlurmCluster {
    /// Brings the cluster up in `dir` (a short path: munge's socket lives there) and waits
    /// until every node is idle.
    pub fn start(dir: &Path) -> SlurmCluster {
        for program in [
            "munged",
            "slurmctld",
            "slurmd",
            "sbatch",
            "srun",
            "scontrol",
            "nsenter",
        ] {
            assert!(
                have(program),
                "`{program}` is missing: install Debian's slurmctld slurmd slurm-client munge (.ci/run does)"
            );
        }
        let _ = std::fs::remove_dir_all(dir);
        std::fs::create_dir_all(dir.join("state")).expect("the cluster's folder");
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .expect("this host's name")
            .trim()
            .to_string();
        // munged: its own socket, in a folder munge owns that everyone may enter.
        let munge = dir.join("munge");
        std::fs::create_dir_all(&munge).expect("munge's folder");
        run(Command::new("chown").args(["munge:munge"]).arg(&munge));
        run(Command::new("chmod").args(["755"]).arg(&munge));
        let socket = munge.join("munge.sock");
        let pid_file = munge.join("munged.pid");
        run(Command::new("runuser")
            .args(["-u", "munge", "--", "munged"])
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--pid-file={}", pid_file.display()))
            .arg(format!("--log-file={}", munge.join("munged.log").display()))
            .arg(format!(
                "--seed-file={}",
                munge.join("munged.seed").display()
            )));
        let munged_pid = std::fs::read_to_string(&pid_file)
            .ok()
            .and_then(|t| t.trim().parse().ok());
        make_netns();
        let d = dir.display();
        let (ctld, p1, p2, p3) = (free_port(), free_port(), free_port(), free_port());
        let conf = dir.join("slurm.conf");
        let text = format!(
            "ClusterName=bpatest\n\
             SlurmctldHost={host}({HOST_ADDR})\nSlurmctldPort={ctld}\n\
             SlurmUser=root\nSlurmdUser=root\n\
             AuthType=auth/munge\nAuthInfo=socket={socket}\n\
             StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool-%n\n\
             SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd-%n.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd-%n.log\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nMpiDefault=none\n\
             MailProg=/bin/true\nSlurmdParameters=config_overrides\nReturnToService=2\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
             JobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
             KillWait=30\n\
             NodeName=n1 NodeHostname={host} NodeAddr=127.0.0.1 Port={p1} CPUs=2\n\
             NodeName=n2 NodeHostname={host} NodeAddr=127.0.0.1 Port={p2} CPUs=2\n\
             NodeName=n3 NodeHostname={host} NodeAddr={N3_ADDR} Port={p3} CPUs=2\n\
             PartitionName=test Nodes=n1,n2,n3 Default=YES MaxTime=INFINITE State=UP OverSubscribe=YES\n",
            socket = socket.display(),
        );
        std::fs::write(&conf, text).expect("slurm.conf");
        let mut cluster = SlurmCluster {
            dir: dir.to_path_buf(),
            conf: conf.clone(),
            daemons: Vec::new(),
            munged_pid,
        };
        let spawn = |name: &str, cmd: &mut Command| {
            let log = std::fs::File::create(dir.join(format!("{name}.out"))).expect("a log");
            let child = cmd
                .stdin(Stdio::null())
                .stdout(log.try_clone().expect("a log"))
                .stderr(log)
                .spawn()
                .unwrap_or_else(|e| panic!("starting {name}: {e}"));
            (name.to_string(), child)
        };
        let c = conf.to_str().expect("a UTF-8 path");
        cluster.daemons.push(spawn(
            "slurmctld",
            Command::new("slurmctld").args(["-D", "-f", c]),
        ));
        for node in ["n1", "n2"] {
            cluster.daemons.push(spawn(
                &format!("slurmd-{node}"),
                Command::new("slurmd").args(["-D", "-f", c, "-N", node]),
            ));
        }
        // Only the network namespace (`ip netns exec` would mount a sysfs without cgroups).
        cluster.daemons.push(spawn(
            "slurmd-n3",
            Command::new("nsenter")
                .arg(format!("--net=/var/run/netns/{NETNS}"))
                .args(["slurmd", "-D", "-f", c, "-N", "n3"]),
        ));
        cluster.wait_idle(3);
        cluster
    }

    /// A Slurm client command of this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut cmd = Command::new(program);
        cmd.env("SLURM_CONF", &self.conf);
        cmd
    }

    fn wait_idle(&mut self, nodes: usize) {
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let out = self
                .command("sinfo")
                .args(["-h", "-N", "-o", "%N %T"])
                .output()
                .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
                .unwrap_or_default();
            if out.lines().filter(|l| l.ends_with(" idle")).count() == nodes {
                return;
            }
            for (name, child) in &mut self.daemons {
                if let Ok(Some(status)) = child.try_wait() {
                    let log = std::fs::read_to_string(self.dir.join(format!("{name}.out")))
                        .unwrap_or_default();
                    panic!("{name} exited ({status}) as the cluster came up:\n{log}");
                }
            }
            assert!(
                Instant::now() < until,
                "the Slurm nodes did not come up within 60 s: {out}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// The state of job `id` (`RUNNING`, `COMPLETED`, `CANCELLED`, …).
    pub fn job_state(&self, id: &str) -> String {
        let out = self
            .command("scontrol")
            .args(["show", "job", id, "-o"])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default();
        out.split_whitespace()
            .find_map(|w| w.strip_prefix("JobState="))
            .unwrap_or("UNKNOWN")
            .to_string()
    }
}

impl Drop for SlurmCluster {
    fn drop(&mut self) {
        for (_, child) in self.daemons.iter_mut().rev() {
            // SAFETY: kill(2) on a daemon this cluster started and still holds.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        }
        let until = Instant::now() + Duration::from_secs(10);
        for (_, child) in &mut self.daemons {
            while child.try_wait().ok().flatten().is_none() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        if let Some(pid) = self.munged_pid {
            // SAFETY: kill(2) on the munged this cluster started (its pid file).
            unsafe { libc::kill(pid, libc::SIGTERM) };
        }
        remove_netns();
        // Its logs are kept for a test that failed.
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}
