//! Every process of an experiment as a client of a zenoh router: a router that is not one of
//! the experiment's processes (opened here from the `zenohd.json5` that `bpa keys init` writes,
//! as a stock `zenohd` would serve it), with the keys and, `--insecure`, without; and the
//! launcher itself as the router, with the default security. Each gives the episodes of a direct
//! run, advice queries included.

use bpa_tests as common;

use bpa_protocol::session::{SessionArgs, free_loopback_port};
use common::*;
use zenoh::Wait;

const RUNS: [&str; 2] = [
    "cartpole-baseline-none-s0",
    "cartpole-persistent-realistic-s0",
];

#[test]
fn an_experiment_through_a_router_gives_the_direct_runs_episodes() {
    let dir = scratch("router");
    let file = write_experiment(
        &dir,
        "router",
        "preset = \"paper\"\nepisodes = 40\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
         [advice]\nclusters = 3\nfit_states = 2000\ndeadline_ms = 20000\n",
    );
    let (direct, via_router, as_router, insecure) = (
        dir.join("direct"),
        dir.join("via"),
        dir.join("as"),
        dir.join("insecure"),
    );
    run_ok(&file, &direct, &["--no-progress"]);

    // A router that is none of the experiment's processes: the config `bpa keys init` writes
    // for zenohd (the router's certificate, every role's password, the access rules).
    let keys = dir.join("keys");
    let made = bpa().args(["keys", "init"]).arg(&keys).output().unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let endpoint = secure_endpoint();
    let mut config =
        zenoh::Config::from_file(keys.join(bpa_protocol::security::ROUTER_CONFIG)).unwrap();
    config
        .insert_json5("listen/endpoints", &format!("[\"{endpoint}\"]"))
        .unwrap();
    let router = zenoh::open(config).wait().expect("opening the router");
    let client = ["--no-progress", "--mode", "client", "--connect", &endpoint];
    let keys = keys.display().to_string();
    run_ok(
        &file,
        &via_router,
        &[&client[..], &["--secure", &keys]].concat(),
    );
    drop(router);

    // The same without authentication, through a router that asks for none.
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let open_router = SessionArgs {
        mode: Some("router".into()),
        listen: vec![endpoint.clone()],
        ..Default::default()
    }
    .open()
    .expect("opening the router");
    let client = ["--no-progress", "--mode", "client", "--connect", &endpoint];
    run_ok(&file, &insecure, &[&client[..], &["--insecure"]].concat());
    drop(open_router);

    // The launcher as the router (fresh keys of its own), its children its clients.
    run_ok(&file, &as_router, &["--no-progress", "--mode", "router"]);

    for run in RUNS {
        let want = episodes_without_wall(&direct.join("router"), run);
        assert_eq!(want.lines().count(), 41, "{run}: a header and 40 episodes");
        assert_eq!(
            want,
            episodes_without_wall(&via_router.join("router"), run),
            "{run}: through a router differs from the direct run"
        );
        assert_eq!(
            want,
            episodes_without_wall(&as_router.join("router"), run),
            "{run}: with the launcher as the router differs from the direct run"
        );
        assert_eq!(
            want,
            episodes_without_wall(&insecure.join("router"), run),
            "{run}: through a router without authentication differs from the direct run"
        );
    }
    let advised = summary(&via_router.join("router"));
    let interactions: u64 = advised["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["interactions"].as_u64().unwrap_or(0))
        .sum();
    assert!(
        interactions > 0,
        "advice reached the agent through the router"
    );
}
