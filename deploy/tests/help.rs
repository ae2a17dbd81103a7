//! `bpa --help` names every subcommand, and each says what it does. (This package's own test:
//! it is also what makes `cargo test --workspace` build the `bpa` binary that the black-box
//! tests of `bpa-tests` run.)

use std::process::Command;

fn help(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_bpa"))
        .args(args)
        .arg("--help")
        .output()
        .expect("running bpa");
    assert!(out.status.success(), "bpa {args:?} --help: {}", out.status);
    String::from_utf8(out.stdout).expect("help is text")
}

#[test]
fn every_subcommand_is_listed_and_explained() {
    let top = help(&[]);
    for sub in [
        "run", "resume", "learner", "actor", "advisor", "human", "report", "bench", "elbow",
        "eval", "render", "keys",
    ] {
        let line = top
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{sub} ")))
            .unwrap_or_else(|| panic!("`{sub}` missing from bpa --help:\n{top}"));
        assert!(
            line.split_whitespace().count() > 3,
            "`{sub}` has no description: {line}"
        );
    }
    let run = help(&["run"]);
    for flag in [
        "--out",
        "--overwrite",
        "--actor-processes",
        "--secure",
        "--dashboard",
    ] {
        assert!(run.contains(flag), "bpa run --help lacks {flag}:\n{run}");
    }
}
