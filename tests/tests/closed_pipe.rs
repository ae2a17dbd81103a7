//! A closed standard output or error ends `bpa`'s terminal lines quietly: no panic, and the exit
//! status of what ran is kept. Two cases users meet: `bpa … | true` (or `| head`), whose reader
//! is gone before the first line, and `bpa run FILE 2>&1 | tee LOG` with Ctrl-C in a terminal,
//! whose SIGINT takes `tee` down with the run.

use bpa_tests as common;

use std::os::unix::process::CommandExt;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// `bpa ARGS | true` through a shell: returns bpa's own exit status and its stderr (`stderr_too`:
/// stderr goes into the closed pipe as well, and only the status comes back).
fn into_closed_pipe(args: &[&str], stderr_too: bool) -> (Option<i32>, String) {
    let redirect = if stderr_too { "2>&1 " } else { "" };
    // `true` exits at once, so the pipe is closed before bpa writes its first line.
    let script = format!("\"$0\" \"$@\" {redirect}| true; exit ${{PIPESTATUS[0]}}");
    let output: Output = Command::new("bash")
        .arg("-c")
        .arg(script)
        .arg(bpa_path())
        .args(args)
        .stderr(Stdio::piped())
        .output()
        .expect("starting bash");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn a_closed_stdout_or_stderr_changes_no_exit_status_and_panics_nothing() {
    let out = scratch("closed-pipe");
    let file = experiment("cartpole-baseline-smoke.toml");
    let results = out.to_str().expect("a UTF-8 scratch path");
    let run = [
        "run",
        file.to_str().expect("a UTF-8 path"),
        "--out",
        results,
        "--no-progress",
        "--overwrite",
    ];
    for stderr_too in [false, true] {
        let (code, err) = into_closed_pipe(&run, stderr_too);
        assert_eq!(
            code,
            Some(0),
            "stderr into the pipe too: {stderr_too}\n{err}"
        );
        assert!(
            !err.contains("panicked") && !err.contains("Broken pipe"),
            "{err}"
        );
        let report = out.join("cartpole-baseline-smoke/report.md");
        assert!(report.exists(), "the report of the run is written");
        std::fs::remove_file(&report).expect("removing the report for the next case");
    }
    // Every other subcommand alike: its lines go nowhere, its status stays.
    for (args, want) in [
        (vec!["--help"], 0),
        (vec!["eval", "--episodes", "2"], 0),
        (vec!["eval", "--episodes", "0"], 1),
        (vec!["keys", "init"], 0),
    ] {
        for stderr_too in [true, false] {
            let mut args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
            if args[0] == "keys" {
                // A fresh folder each time: `keys init` refuses one that holds keys.
                args.push(out.join(format!("keys-{stderr_too}")).display().to_string());
            }
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let (code, err) = into_closed_pipe(&args, stderr_too);
            assert_eq!(code, Some(want), "bpa {args:?}: {err}");
            assert!(!err.contains("panicked"), "bpa {args:?}: {err}");
        }
    }
}

#[test]
fn ctrl_c_that_takes_tee_down_still_ends_the_run_with_130_and_its_report() {
    let out = scratch("closed-pipe-tee");
    let file = write_experiment(
        &out,
        "tee-interrupt",
        "preset = \"paper\"\nepisodes = 5000\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"persistent\"]\nadvisors = [\"realistic\"]\n",
    );
    let log = out.join("run.log");
    // `bpa run FILE 2>&1 | tee run.log`, both in one process group as a terminal's job is.
    let mut tee = Command::new("tee")
        .arg(&log)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .process_group(0)
        .spawn()
        .expect("starting tee");
    let group = tee.id();
    let pipe: std::os::fd::OwnedFd = tee.stdin.take().expect("tee's stdin").into();
    let pipe_too = pipe.try_clone().expect("a second end of the pipe");
    let mut run = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .arg("--no-progress")
        .stdout(pipe)
        .stderr(pipe_too)
        .process_group(group as i32)
        .spawn()
        .expect("starting bpa run");
    let csv = out.join("tee-interrupt/runs/cartpole-persistent-realistic-s0/episodes.csv");
    let until = Instant::now() + Duration::from_secs(120);
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 20 {
        assert!(Instant::now() < until, "no episodes");
        std::thread::sleep(Duration::from_millis(50));
    }
    // The terminal's Ctrl-C: SIGINT to every process of the job.
    let sent = Command::new("kill")
        .args(["-INT", "--", &format!("-{group}")])
        .status()
        .expect("running kill");
    assert!(sent.success());
    let tee_status = tee.wait().expect("waiting for tee");
    assert_eq!(tee_status.code(), None, "SIGINT killed tee");
    let status = run.wait().expect("waiting for bpa");
    let logged = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(
        status.code(),
        Some(130),
        "{status}; what tee saw:\n{logged}"
    );
    assert!(!logged.contains("panicked"), "{logged}");
    assert!(out.join("tee-interrupt/report.md").exists());
}
