//! `deploy/slurm/bpa.sbatch` on a real Slurm cluster brought up on this machine
//! (`bpa_tests::slurm_cluster`): an advised CartPole grid with 2 learner shards and 2 advisor
//! shards across two nodes gives every run the episodes of a one-host run; a job cancelled
//! mid-run (`scancel`) and submitted again with `--resume` does too; a job whose nodes cannot
//! reach each other is refused at once, naming the node.

use bpa_tests as common;

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

use common::slurm_cluster::SlurmCluster;
use common::*;

const NAME: &str = "slurm-grid";
const RUNS: [&str; 4] = [
    "cartpole-baseline-none-s0",
    "cartpole-baseline-none-s1",
    "cartpole-persistent-realistic-s0",
    "cartpole-persistent-realistic-s1",
];
/// A job's longest wait here (the grid takes seconds).
const JOB_LIMIT: Duration = Duration::from_secs(240);

fn body() -> &'static str {
    "preset = \"paper\"\nepisodes = 120\nwarmup_episodes = 2\nseeds = [0, 1]\n\
     [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
     [advice]\ndeadline_ms = 5000\n\
     [checkpoint]\nevery_episodes = 10\n"
}

fn sbatch_script() -> PathBuf {
    repo_root().join("deploy/slurm/bpa.sbatch")
}

/// `sbatch` of the script on `nodes` with `flags` after the experiment; `wait`: until the job
/// ends (`--wait`, its exit code is the job's).
fn submit(
    cluster: &SlurmCluster,
    nodes: &str,
    file: &Path,
    out: &Path,
    flags: &[&str],
    wait: bool,
) -> Child {
    let mut cmd = cluster.command("sbatch");
    cmd.arg("--parsable")
        .arg(format!("--nodelist={nodes}"))
        .arg(format!("--nodes={}", nodes.split(',').count()))
        .arg(format!("--output={}/job-%j.out", out.display()))
        .args(wait.then_some("--wait"))
        .arg(sbatch_script())
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(flags)
        .env("BPA", bpa_path())
        .current_dir(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd.spawn().expect("starting sbatch")
}

/// Waits for `sbatch` (bounded), returning its output.
fn finish(mut child: Child) -> Output {
    let until = Instant::now() + JOB_LIMIT;
    while child.try_wait().expect("sbatch").is_none() {
        assert!(Instant::now() < until, "the job outlasted {JOB_LIMIT:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
    child.wait_with_output().expect("sbatch's output")
}

fn job_id(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .next()
        .unwrap_or_default()
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_string()
}

fn job_output(out: &Path, id: &str) -> String {
    std::fs::read_to_string(out.join(format!("job-{id}.out"))).unwrap_or_default()
}

fn rows(dir: &Path, run: &str) -> usize {
    std::fs::read_to_string(dir.join("runs").join(run).join("episodes.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

fn assert_same_episodes(one: &Path, job: &Path) {
    for run in RUNS {
        assert_eq!(
            episodes_without_wall(one, run),
            episodes_without_wall(job, run),
            "{run}: the Slurm job and the one-host run differ"
        );
    }
}

#[test]
fn a_sharded_grid_on_two_slurm_nodes_equals_one_host_even_cancelled_and_resumed() {
    let cluster = SlurmCluster::start(Path::new(&format!("/tmp/bpa-slurm-{}", std::process::id())));
    let root = scratch("slurm");
    let file = write_experiment(&root, NAME, body());

    // The same grid on one host.
    let one = root.join("one");
    run_ok(&file, &one, &["--no-progress"]);
    let one = one.join(NAME);

    // 1. Across n1 and n2, learner and advisor in two shards each.
    let out = root.join("job");
    std::fs::create_dir_all(&out).expect("the job's folder");
    let shards = ["--learner-shards", "2", "--advisor-shards", "2"];
    let done = finish(submit(&cluster, "n1,n2", &file, &out, &shards, true));
    let id = job_id(&done);
    let said = job_output(&out, &id);
    assert!(done.status.success(), "job {id} failed:\n{said}");
    for (role, node) in [
        ("learner-0", "n2"),
        ("learner-1", "n1"),
        ("advisor-0", "n2"),
        ("advisor-1", "n1"),
        ("actor-0", "n1"),
        ("actor-1", "n2"),
    ] {
        assert!(
            said.contains(&format!("{role}: an srun step on {node}")),
            "{role} on {node}:\n{said}"
        );
        assert!(
            out.join(NAME).join(format!("logs/{role}.json")).exists(),
            "{role}'s report"
        );
    }
    assert_same_episodes(&one, &out.join(NAME));
    assert_eq!(summary(&out.join(NAME))["complete"], true);

    // 2. Cancelled mid-run: SIGTERM, a clean stop with the checkpoints kept and a report; then
    // the same submission with --resume goes on from them.
    let out = root.join("cancelled");
    std::fs::create_dir_all(&out).expect("the job's folder");
    let submitted = finish(submit(&cluster, "n1,n2", &file, &out, &shards, false));
    assert!(submitted.status.success(), "{submitted:?}");
    let id = job_id(&submitted);
    let dir = out.join(NAME);
    let until = Instant::now() + JOB_LIMIT;
    while rows(&dir, RUNS[2]) < 35 {
        assert!(
            Instant::now() < until,
            "job {id} did not get going:\n{}",
            job_output(&out, &id)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let cancelled = cluster
        .command("scancel")
        .arg(&id)
        .output()
        .expect("scancel");
    assert!(cancelled.status.success(), "{cancelled:?}");
    while cluster.job_state(&id) != "CANCELLED" {
        assert!(
            Instant::now() < until,
            "job {id} did not stop: {}",
            cluster.job_state(&id)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let said = job_output(&out, &id);
    assert!(said.contains("interrupted (Ctrl-C or SIGTERM)"), "{said}");
    assert!(
        !said.contains("restart 1 of"),
        "a cancel is not a crash to restart:\n{said}"
    );
    assert_eq!(
        summary(&dir)["complete"],
        false,
        "the report of what finished"
    );
    assert!(rows(&dir, RUNS[2]) < 120, "cancelled before the end");
    let resumed = finish(submit(
        &cluster,
        "n1,n2",
        &file,
        &out,
        &[&shards[..], &["--resume"]].concat(),
        true,
    ));
    let id = job_id(&resumed);
    let said = job_output(&out, &id);
    assert!(resumed.status.success(), "job {id} failed:\n{said}");
    assert!(said.contains("resuming slurm-grid"), "{said}");
    assert_same_episodes(&one, &dir);

    // 3. n3 cannot reach n1 (the loopback address n1 is known by means nothing there): the job
    // names it within seconds instead of waiting on a learner that never appears.
    let out = root.join("unreachable");
    std::fs::create_dir_all(&out).expect("the job's folder");
    let started = Instant::now();
    let refused = finish(submit(&cluster, "n1,n3", &file, &out, &[], true));
    let said = job_output(&out, &job_id(&refused));
    assert!(!refused.status.success(), "{said}");
    assert!(
        said.contains("these nodes of job")
            && said.contains("n3")
            && said.contains("cannot reach it"),
        "{said}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "refused at once, not after a wait"
    );
    assert!(!out.join(NAME).join("runs").exists() || rows(&out.join(NAME), RUNS[0]) == 0);
}

#[test]
fn slurm_outside_a_job_is_refused_saying_where_to_run_it() {
    let out = scratch("slurm-outside");
    let output = bpa()
        .arg("run")
        .arg(experiment("cartpole-baseline-smoke.toml"))
        .arg("--out")
        .arg(&out)
        .arg("--slurm")
        .env_remove("SLURM_JOB_ID")
        .output()
        .expect("starting bpa");
    let err = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{err}");
    assert!(err.contains("--slurm") && err.contains("sbatch"), "{err}");
    assert!(
        !out.join("cartpole-baseline-smoke").exists(),
        "nothing written"
    );
}
