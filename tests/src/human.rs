//! A `bpa run` of an experiment with human runs, in the background, its human page on a free
//! port behind a known token.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use crate::browser::{free_port, get_json, wait_for_port};

/// The token the human tests give the page and the dashboard.
pub const TOKEN: &str = "test-token-0123456789";

/// A `bpa run` of a human experiment with its page and dashboard on free ports.
pub struct Launched {
    child: Child,
    /// The human page's port.
    pub port: u16,
    /// The dashboard's port.
    pub dashboard: u16,
    /// The experiment's results folder.
    pub results: PathBuf,
    stderr: PathBuf,
}

impl Launched {
    /// Starts `bpa run FILE`; returns once the human page listens.
    pub fn start(file: &Path, out: &Path, extra: &[&str]) -> Launched {
        let l = Self::spawn(file, out, extra);
        wait_for_port(l.port, Duration::from_secs(120));
        l
    }

    /// Starts `bpa run FILE --dashboard`; returns once the dashboard listens.
    pub fn with_dashboard(file: &Path, out: &Path) -> Launched {
        let port = free_port();
        let addr = format!("127.0.0.1:{port}");
        let mut l = Self::spawn(file, out, &["--dashboard", &addr]);
        l.dashboard = port;
        wait_for_port(port, Duration::from_secs(60));
        l
    }

    fn spawn(file: &Path, out: &Path, extra: &[&str]) -> Launched {
        let port = free_port();
        let stderr = out.join("bpa-run.stderr");
        let child = crate::bpa()
            .arg("run")
            .arg(file)
            .arg("--out")
            .arg(out)
            .args(["--no-progress", "--token", TOKEN])
            .arg("--human-http")
            .arg(format!("127.0.0.1:{port}"))
            .args(extra)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr).expect("stderr file"))
            .spawn()
            .expect("starting bpa run");
        let name = std::fs::read_to_string(file)
            .ok()
            .and_then(|t| {
                t.lines().find_map(|l| {
                    l.strip_prefix("name = \"")
                        .map(|r| r.trim_end_matches('"').to_string())
                })
            })
            .expect("the experiment's name");
        Launched {
            child,
            port,
            dashboard: 0,
            results: out.join(name),
            stderr,
        }
    }

    /// The dashboard's URL.
    pub fn dashboard_url(&self) -> String {
        format!("http://127.0.0.1:{}/?token={TOKEN}", self.dashboard)
    }

    /// The page's URL for `run`.
    pub fn page_url(&self, run: &str) -> String {
        format!("http://127.0.0.1:{}/?token={TOKEN}&run={run}", self.port)
    }

    /// Opens the page of `run` and waits until the run shows as running with a step on show.
    pub async fn open_page(&self, browser: &crate::browser::Browser, run: &str) {
        browser
            .client
            .goto(&self.page_url(run))
            .await
            .expect("opening the page");
        browser
            .wait_until(
                "return window.bpa.status !== null && window.bpa.status.status === 'running' \
                 && window.bpa.frame !== null",
                Duration::from_secs(60),
            )
            .await;
    }

    /// The human node's view of one run (`/api/runs`).
    pub fn run_status(&self, run: &str) -> serde_json::Value {
        let all = get_json(self.port, &format!("/api/runs?token={TOKEN}"));
        all["runs"]
            .as_array()
            .and_then(|r| r.iter().find(|x| x["run"] == run).cloned())
            .unwrap_or_else(|| panic!("no run {run} in {all}"))
    }

    /// Steps of `run` the node has answered.
    pub fn answered(&self, run: &str) -> u64 {
        self.run_status(run)["answered"].as_u64().expect("answered")
    }

    /// Waits for `bpa run` to end, and asserts it succeeded.
    pub fn finish(mut self, within: Duration) -> PathBuf {
        let until = Instant::now() + within;
        loop {
            if let Some(status) = self.child.try_wait().expect("waiting for bpa run") {
                let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                assert!(status.success(), "bpa run failed ({status}):\n{err}");
                return self.results.clone();
            }
            if Instant::now() > until {
                let _ = self.child.kill();
                let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                panic!("bpa run did not finish within {within:?}:\n{err}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The rows of a CSV file after its header, split at commas.
pub fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

/// What `episodes.csv` rows add up to: steps, interactions and reuses.
pub struct EpisodeTotals {
    /// Environment steps.
    pub steps: u64,
    /// Interactions.
    pub interactions: u64,
    /// Reuses.
    pub reuses: u64,
}

/// Sums the rows of `episodes.csv`.
pub fn episode_totals(rows: &[Vec<String>]) -> EpisodeTotals {
    let sum = |i: usize| -> u64 { rows.iter().map(|r| r[i].parse::<u64>().unwrap()).sum() };
    EpisodeTotals {
        steps: sum(2),
        interactions: sum(3),
        reuses: sum(4),
    }
}
