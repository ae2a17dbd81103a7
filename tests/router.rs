//! Every process of an experiment as a client of a zenoh router: a router that is not one of
//! the experiment's processes (opened here, as `zenohd` would serve), with the experiment's
//! credentials and, `--insecure`, without; and the launcher itself as the router. Each gives the
//! episodes of a direct run, advice queries included.

mod common;

use bpa_protocol::session::{SessionArgs, free_loopback_port};
use common::*;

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

    // A router that is none of the experiment's processes, holding the experiment's
    // credentials: it accepts only sessions that present one of them.
    let credentials = bpa_protocol::credentials::ensure(&dir.join("security")).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let router = SessionArgs {
        mode: Some("router".into()),
        listen: vec![endpoint.clone()],
        credentials: Some(credentials.clone()),
        ..Default::default()
    }
    .as_user("launcher")
    .open()
    .expect("opening the router");
    let client = ["--no-progress", "--mode", "client", "--connect", &endpoint];
    let credentials = credentials.display().to_string();
    run_ok(
        &file,
        &via_router,
        &[&client[..], &["--credentials", &credentials]].concat(),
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

    // The launcher as the router (fresh credentials of its own), its children its clients.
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
