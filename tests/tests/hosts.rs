//! Several hosts: five network namespaces on a bridge, each with its own address, stand in for
//! machines. With `--secure` keys from `bpa keys init`:
//! - host 1 runs the launcher and the learner, host 2 the advisor, hosts 3 and 4 an actor
//!   process each; every host holds only the files of its own roles;
//! - host 5 holds an actor's keys of another experiment and is refused.
//!
//! The result equals the same experiment on one host, byte for byte apart from `wall_ms`.
//! Needs root (`ip netns`), as CI has.

use bpa_tests as common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

const RUNS: [&str; 2] = [
    "cartpole-baseline-none-s0",
    "cartpole-persistent-realistic-s0",
];
const PORT: u16 = 7447;

/// The namespaces, the bridge and the links between them; all removed on drop.
struct Network {
    bridge: String,
    hosts: Vec<String>,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("running ip");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Network {
    /// `n` hosts at 10.77.0.1 … 10.77.0.n/24.
    fn new(n: usize) -> Network {
        let tag = std::process::id() % 100_000;
        let mut net = Network {
            bridge: format!("bpab{tag}"),
            hosts: Vec::new(),
        };
        ip(&["link", "add", &net.bridge, "type", "bridge"]);
        ip(&["link", "set", &net.bridge, "up"]);
        for i in 1..=n {
            let host = format!("bpa{tag}h{i}");
            let veth = format!("bpa{tag}v{i}");
            ip(&["netns", "add", &host]);
            net.hosts.push(host.clone());
            ip(&[
                "link", "add", &veth, "type", "veth", "peer", "name", "eth0", "netns", &host,
            ]);
            ip(&["link", "set", &veth, "master", &net.bridge, "up"]);
            let addr = format!("10.77.0.{i}/24");
            ip(&["-n", &host, "addr", "add", &addr, "dev", "eth0"]);
            ip(&["-n", &host, "link", "set", "eth0", "up"]);
            ip(&["-n", &host, "link", "set", "lo", "up"]);
        }
        net
    }

    /// `bpa ARGS…` on host `i` (1-based), its stderr in `log`.
    fn bpa(&self, i: usize, args: &[&str], log: &Path) -> Child {
        Command::new("ip")
            .args(["netns", "exec", &self.hosts[i - 1]])
            .arg(common::bpa_path())
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).expect("a log file"))
            .spawn()
            .expect("starting bpa in a namespace")
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for host in &self.hosts {
            let _ = Command::new("ip").args(["netns", "del", host]).status();
        }
        let _ = Command::new("ip")
            .args(["link", "del", &self.bridge])
            .status();
    }
}

fn endpoint(i: usize) -> String {
    format!("{}/10.77.0.{i}:{PORT}", bpa_protocol::security::SCHEME)
}

/// A host's copy of the keys: the CA, the passwords and the files of `roles` alone.
fn keys_for(all: &Path, host: &Path, roles: &[&str]) -> PathBuf {
    use bpa_protocol::{credentials, security};
    std::fs::create_dir_all(host).unwrap();
    let mut files = vec![all.join(security::CA), all.join(credentials::DICTIONARY)];
    for who in roles {
        files.push(security::certificate(all, who));
        files.push(security::private_key(all, who));
    }
    for f in files {
        std::fs::copy(&f, host.join(f.file_name().unwrap())).unwrap();
    }
    host.to_path_buf()
}

fn keys_init(dir: &Path) {
    let made = bpa().args(["keys", "init"]).arg(dir).output().unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
}

fn wait_exit(child: &mut Child, what: &str, log: &Path, limit: Duration) {
    let until = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(
                status.success(),
                "{what} failed ({status}):\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
            return;
        }
        if Instant::now() > until {
            let _ = child.kill();
            panic!(
                "{what} did not finish in {limit:?}:\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn four_hosts_with_keys_give_the_one_host_result_and_a_fifth_without_them_is_refused() {
    let dir = scratch("hosts");
    let file = write_experiment(
        &dir,
        "hosts",
        "preset = \"paper\"\nepisodes = 40\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
         [actors]\nprocesses = 2\n\
         [advice]\nclusters = 3\nfit_states = 2000\ndeadline_ms = 20000\n",
    );
    let one_host = dir.join("one-host");
    run_ok(&file, &one_host, &["--no-progress"]);

    let keys = dir.join("keys");
    keys_init(&keys);
    let strange = dir.join("other-keys");
    keys_init(&strange);
    let net = Network::new(5);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let host_keys = |i: usize, roles: &[&str]| {
        keys_for(&keys, &dir.join(format!("host{i}")), roles)
            .display()
            .to_string()
    };
    let (k1, k2, k3, k4) = (
        host_keys(1, &["launcher", "learner"]),
        host_keys(2, &["advisor"]),
        host_keys(3, &["actor"]),
        host_keys(4, &["actor"]),
    );
    let k5 = keys_for(&strange, &dir.join("host5"), &["actor"])
        .display()
        .to_string();
    let file = file.display().to_string();
    let out = dir.join("four-hosts");
    let out_s = out.display().to_string();

    let log1 = logs.join("host1.log");
    let mut launcher = net.bpa(
        1,
        &[
            "run",
            &file,
            "--out",
            &out_s,
            "--secure",
            &k1,
            "--listen",
            &endpoint(1),
            "--local",
            "learner",
            "--no-progress",
        ],
        &log1,
    );
    // The stranger comes first, as actor 0 of 2: were it admitted, it would play runs.
    let log5 = logs.join("host5.log");
    let mut stranger = net.bpa(
        5,
        &[
            "actor",
            &file,
            "--index",
            "0",
            "--of",
            "2",
            "--secure",
            &k5,
            "--connect",
            &endpoint(1),
        ],
        &log5,
    );
    let log2 = logs.join("host2.log");
    let connect = endpoint(1);
    let mut advisor = net.bpa(
        2,
        &[
            "advisor",
            &file,
            "--secure",
            &k2,
            "--connect",
            &connect,
            "--listen",
            &endpoint(2),
        ],
        &log2,
    );
    let mut actors: Vec<(Child, PathBuf)> = [(3, "0", &k3), (4, "1", &k4)]
        .into_iter()
        .map(|(i, index, k)| {
            let log = logs.join(format!("host{i}.log"));
            let child = net.bpa(
                i,
                &[
                    "actor",
                    &file,
                    "--index",
                    index,
                    "--of",
                    "2",
                    "--secure",
                    k,
                    "--connect",
                    &connect,
                    "--listen",
                    &endpoint(i),
                ],
                &log,
            );
            (child, log)
        })
        .collect();

    wait_exit(
        &mut launcher,
        "the launcher",
        &log1,
        Duration::from_secs(300),
    );
    for (child, log) in &mut actors {
        wait_exit(child, "an actor", log, Duration::from_secs(60));
    }
    wait_exit(&mut advisor, "the advisor", &log2, Duration::from_secs(60));
    // The stranger never met the experiment: it gives up waiting for its learner (60 s).
    let until = Instant::now() + Duration::from_secs(90);
    let stranger_exit = loop {
        if let Some(status) = stranger.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < until, "the stranger is still waiting");
        std::thread::sleep(Duration::from_millis(100));
    };

    for run in RUNS {
        let want = episodes_without_wall(&one_host.join("hosts"), run);
        assert_eq!(want.lines().count(), 41, "{run}: a header and 40 episodes");
        assert_eq!(
            want,
            episodes_without_wall(&out.join("hosts"), run),
            "{run}: four hosts differ from one"
        );
    }
    let advised = summary(&out.join("hosts"));
    assert!(
        advised["runs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["interactions"].as_u64().unwrap_or(0) > 0),
        "advice crossed from host 2"
    );
    let log = std::fs::read_to_string(&log5).unwrap();
    assert!(
        !stranger_exit.success() && log.contains("appeared within"),
        "the stranger joined ({stranger_exit}):\n{log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
