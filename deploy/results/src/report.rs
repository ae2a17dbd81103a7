//! `summary.json` and `report.md`, written from the CSV files of the results folder.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use bpa_protocol::env_facts::PaperComparison;
use bpa_protocol::human_config::HUMAN_ADVISOR;
use bpa_protocol::plan::{NO_ADVISOR, Plan};

use crate::episodes::{ConfigurationSummary, RunSummary, summarise, summarise_run};
use crate::plot::{Panel, Series, plot_rewards};

/// What one child process said about itself at exit.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
pub struct ProcessReport {
    /// `launcher`, `learner`, `advisor`, `human`, or the actor's name.
    pub role: String,
    /// Rejected messages by `channel/reason`.
    pub rejected: BTreeMap<String, u64>,
    /// Peak resident memory, MB.
    pub peak_rss_mb: f64,
    /// Why it stopped.
    pub stop_reason: String,
    /// Transitions the process sent (actors) or put into replay (learner).
    #[serde(default)]
    pub transitions: u64,
    /// Learner: seconds from the first transition batch to the last.
    #[serde(default)]
    pub active_seconds: f64,
    /// Actors: advised steps that went without advice because no reply came in time.
    #[serde(default)]
    pub advice_missed: u64,
    /// Actors: rounds played (each steps every running stream once), and the seconds they
    /// spent waiting for the advisor's replies.
    #[serde(default)]
    pub rounds: u64,
    /// Seconds those rounds waited for replies.
    #[serde(default)]
    pub advice_wait_seconds: f64,
    /// Actors: transitions sent, per run.
    #[serde(default)]
    pub produced: BTreeMap<String, u64>,
    /// Learner: transitions taken into each run's replay, and its updates.
    #[serde(default)]
    pub consumed: BTreeMap<String, u64>,
    /// Learner: gradient updates per run.
    #[serde(default)]
    pub updates: BTreeMap<String, u64>,
    /// Learner and advisor: run checkpoints written; the learner's bytes and writer seconds.
    #[serde(default)]
    pub checkpoints: u64,
    /// Learner: bytes of run checkpoints written.
    #[serde(default)]
    pub checkpoint_bytes: u64,
    /// Learner: seconds its writer spent on them.
    #[serde(default)]
    pub checkpoint_seconds: f64,
    /// Learner: the episode each run was taken up at after a restart (runs not named: 0).
    #[serde(default)]
    pub resumed_at: BTreeMap<String, u64>,
    /// Advisor: states it was asked about, per run (a reuse-first run asks less).
    #[serde(default)]
    pub asked: BTreeMap<String, u64>,
}

/// One run's transitions from the actors into the learner.
#[derive(Debug, Clone, Serialize)]
pub struct RunTransport {
    /// The run's name.
    pub run: String,
    /// Transitions the actors sent.
    pub produced: u64,
    /// Transitions the learner took in.
    pub consumed: u64,
    /// Gradient updates.
    pub updates: u64,
    /// Gradient updates per transition taken in (the replay ratio's numerator; × batch size
    /// gives samples per insert).
    pub updates_per_transition: f64,
}

/// Produced (every actor's report) against consumed (the learner's), per run.
fn transport(plan: &Plan, processes: &[ProcessReport]) -> Vec<RunTransport> {
    let sum =
        |f: &dyn Fn(&ProcessReport) -> Option<u64>| -> u64 { processes.iter().filter_map(f).sum() };
    plan.runs
        .iter()
        .map(|r| {
            let produced = sum(&|p| p.produced.get(&r.name).copied());
            let consumed = sum(&|p| p.consumed.get(&r.name).copied());
            let updates = sum(&|p| p.updates.get(&r.name).copied());
            RunTransport {
                run: r.name.clone(),
                produced,
                consumed,
                updates,
                updates_per_transition: if consumed == 0 {
                    0.0
                } else {
                    updates as f64 / consumed as f64
                },
            }
        })
        .collect()
}

/// `summary.json`: everything `report.md` says, as numbers.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// The experiment's name.
    pub experiment: String,
    /// Its preset.
    pub preset: String,
    /// `sync` or `async`.
    pub schedule: String,
    /// The environment.
    pub env: String,
    /// Recorded episodes per run.
    pub episodes: u64,
    /// The average-100 that counts as solved.
    pub solved_at: f64,
    /// Seconds the experiment took (NaN when `bpa report` rewrote it).
    pub wall_seconds: f64,
    /// Every run has all it will get.
    pub complete: bool,
    /// Per configuration.
    pub configurations: Vec<ConfigurationSummary>,
    /// Per run.
    pub runs: Vec<RunSummary>,
    /// Each process's own report.
    pub processes: Vec<ProcessReport>,
    /// The authors' logs per configuration (CartPole experiments, when the logs are found).
    pub authors_reference: Vec<crate::reference::ReferenceConfiguration>,
    /// Each human run's person, measured as an advisor from its `advice.csv`.
    pub human_advisors: Vec<crate::advice_log::HumanMeasure>,
    /// Per run: transitions the actors produced and the learner consumed (empty when the
    /// processes' reports are not at hand, as for `bpa report`).
    pub transport: Vec<RunTransport>,
    /// Each time the processes were restarted from their checkpoints (a process died, or
    /// `bpa resume`), from `restarts.json`.
    pub restarts: Vec<crate::restarts::Restart>,
    /// Run checkpoints the learner and the advisor wrote (this launcher's processes).
    pub checkpoints: u64,
}

/// Reads the results folder and writes `summary.json`, `report.md` and `rewards.png`.
pub fn write_all(
    plan: &Plan,
    out: &Path,
    wall_seconds: f64,
    processes: Vec<ProcessReport>,
) -> Result<Summary> {
    let runs = (0..plan.runs.len())
        .map(|i| summarise_run(plan, out, i))
        .collect::<Result<Vec<_>>>()?;
    let configurations = summarise(plan, &runs);
    let human_advisors = plan
        .human_runs()
        .map(|r| {
            let path = crate::episodes::run_dir(out, &r.name).join("advice.csv");
            let rows = if path.exists() {
                crate::advice_log::read_advice(&path, r.index)?
            } else {
                Vec::new()
            };
            Ok(crate::advice_log::measure(&r.name, &rows))
        })
        .collect::<Result<Vec<_>>>()?;
    let summary = Summary {
        human_advisors,
        restarts: crate::restarts::read_restarts(out),
        checkpoints: processes.iter().map(|p| p.checkpoints).sum(),
        transport: if processes.iter().any(|p| !p.consumed.is_empty()) {
            transport(plan, &processes)
        } else {
            Vec::new()
        },
        experiment: plan.config.name.clone(),
        preset: plan.config.preset.clone(),
        schedule: format!("{:?}", plan.config.schedule).to_lowercase(),
        env: plan.config.env.kind.name().to_string(),
        episodes: plan.config.episodes,
        solved_at: plan.config.solved_at,
        wall_seconds,
        complete: runs.iter().all(|r| crate::episodes::run_complete(plan, r)),
        configurations,
        runs,
        processes,
        authors_reference: match plan.config.env.kind.paper_comparison() {
            Some(PaperComparison::AuthorsLogs) => {
                crate::reference::authors_table().context("the authors' CartPole logs")?
            }
            _ => Vec::new(),
        },
    };
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(out.join("summary.json"), json).context("writing summary.json")?;
    let series_of = |c: &ConfigurationSummary| Series {
        label: format!("{} {}", c.agent, c.advisor),
        curves: plan
            .runs
            .iter()
            .zip(&summary.runs)
            .filter(|(s, _)| s.configuration(&c.env) == c.configuration)
            .map(|(_, r)| r.average_100.clone())
            .collect(),
    };
    // One panel per advisor with the baseline in each (the paper's Fig. 5.1); one panel when
    // there is no advisor.
    let advisors: Vec<&str> = {
        let mut v: Vec<&str> = Vec::new();
        for c in &summary.configurations {
            if c.advisor != NO_ADVISOR && !v.contains(&c.advisor.as_str()) {
                v.push(&c.advisor);
            }
        }
        v
    };
    let panels: Vec<Panel> = if advisors.is_empty() {
        vec![Panel {
            title: format!("{}: average-100 reward", plan.config.name),
            series: summary.configurations.iter().map(series_of).collect(),
        }]
    } else {
        advisors
            .iter()
            .map(|adv| Panel {
                title: format!("{} advisor", adv),
                series: summary
                    .configurations
                    .iter()
                    // A person's runs beside every simulated run of the experiment.
                    .filter(|c| {
                        c.advisor == *adv || c.advisor == NO_ADVISOR || *adv == HUMAN_ADVISOR
                    })
                    .map(series_of)
                    .collect(),
            })
            .collect()
    };
    plot_rewards(
        &out.join("rewards.png"),
        &panels,
        "average-100 reward",
        Some(plan.config.solved_at),
    )?;
    let mut md = crate::markdown::markdown(plan, &summary);
    if crate::future_work::applies(plan) {
        crate::future_work::write(plan, out, &summary, &mut md)?;
    }
    std::fs::write(out.join("report.md"), md).context("writing report.md")?;
    Ok(summary)
}

/// Sample of fitted states kept for `clusters.png`.
const CLUSTER_PLOT_STATES: usize = 5_000;

/// Writes what the advisor fitted: `elbow.json` (when k came from the elbow), `clusters.json`,
/// `advisor_states.csv` (a sample), and their plots `elbow.png` and `clusters.png`.
pub fn write_advisor_fit(dir: &Path, fitted: &bpa_advisor::process::Fitted) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let c = &fitted.clusters;
    std::fs::write(dir.join("clusters.json"), serde_json::to_string_pretty(c)?)?;
    let rows: Vec<&[f64]> = fitted
        .states
        .chunks(c.dim)
        .take(CLUSTER_PLOT_STATES)
        .collect();
    let mut csv = format!("{}\n", fitted.feature_names.join(","));
    for r in &rows {
        let _ = writeln!(
            csv,
            "{}",
            r.iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(",")
        );
    }
    std::fs::write(dir.join("advisor_states.csv"), csv)?;
    if let Some(curve) = &fitted.curve {
        std::fs::write(dir.join("elbow.json"), serde_json::to_string_pretty(curve)?)?;
        crate::plot::plot_elbow(
            &dir.join("elbow.png"),
            &curve.k,
            &curve.sse,
            curve.knee,
            "Elbow method: states the advisor visited",
        )?;
    }
    let labels: Vec<usize> = rows.iter().map(|r| c.assign(r)).collect();
    // The first two features (one feature: against itself).
    let second = usize::from(c.dim > 1);
    let points: Vec<(f64, f64)> = rows.iter().map(|r| (r[0], r[second])).collect();
    let centres: Vec<(f64, f64)> = c.centroids.iter().map(|v| (v[0], v[second])).collect();
    let name = |i: usize| fitted.feature_names.get(i).map_or("", String::as_str);
    crate::plot::plot_clusters(
        &dir.join("clusters.png"),
        &points,
        &labels,
        &centres,
        (name(0), name(second)),
        &format!("k-means on advisor states, k = {}", c.k()),
    )?;
    Ok(())
}
