//! The report's section on the paper's future work (section 6), for an experiment whose grid has
//! reuse-first agents or a `clusters` / `ppr_decay` axis: `questions.png` (interactions per run
//! against mean reward, one point per configuration with its seeds' spread), `accuracy.png`
//! (PPR accuracy against k), and a paragraph written from the same numbers.

use std::fmt::Write;
use std::path::Path;

use anyhow::Result;

use bpa_protocol::plan::{AgentKind, Plan};

use crate::episodes::mean_std;
use crate::plot_points::{AccuracyLine, Point, plot_accuracy, plot_questions};
use crate::report::Summary;

/// Whether the experiment asks the future-work questions.
pub fn applies(plan: &Plan) -> bool {
    let g = &plan.config.grid;
    g.agents.contains(&AgentKind::ReuseFirst) || !g.clusters.is_empty() || !g.ppr_decay.is_empty()
}

/// One configuration's numbers: mean and spread over its seeds.
struct Config {
    agent: AgentKind,
    /// Clusters as fitted (the elbow's knee in place of 0).
    k: u32,
    elbow: bool,
    decay: f64,
    questions: (f64, f64),
    reward: (f64, f64),
    accuracy: Option<(f64, f64)>,
    seeds: usize,
}

impl Config {
    fn label(&self) -> String {
        let k = if self.elbow {
            format!("elbow k={}", self.k)
        } else {
            format!("k={}", self.k)
        };
        format!("{} {k} d={}", self.agent.name(), self.decay)
    }
}

/// The knee the advisor chose, from `elbow.json` (k = 0 in the plan).
fn knee(out: &Path) -> Option<u32> {
    let text = std::fs::read_to_string(out.join("elbow.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v["knee"].as_u64().map(|k| k as u32)
}

fn configs(plan: &Plan, out: &Path, s: &Summary) -> Vec<Config> {
    let env = plan.config.env.kind.name();
    let advice = &plan.config.advice;
    let mut list: Vec<Config> = Vec::new();
    for c in &s.configurations {
        let members: Vec<(&bpa_protocol::plan::RunSpec, &crate::episodes::RunSummary)> = plan
            .runs
            .iter()
            .zip(&s.runs)
            .filter(|(spec, _)| spec.configuration(env) == c.configuration)
            .collect();
        let Some((spec, _)) = members.first() else {
            continue;
        };
        if spec.agent == AgentKind::Baseline {
            continue;
        }
        let k = spec.clusters_of(advice);
        let of = |f: &dyn Fn(&crate::episodes::RunSummary) -> f64| {
            mean_std(&members.iter().map(|(_, r)| f(r)).collect::<Vec<_>>())
        };
        list.push(Config {
            agent: spec.agent,
            k: if k == 0 { knee(out).unwrap_or(0) } else { k },
            elbow: k == 0,
            decay: spec.ppr_decay_of(advice),
            questions: of(&|r| r.interactions as f64),
            reward: of(&|r| r.mean_reward),
            accuracy: c.ppr_accuracy_mean.zip(c.ppr_accuracy_std),
            seeds: members.len(),
        });
    }
    list
}

/// Draws the figures into `out` and appends the section to `md`.
pub fn write(plan: &Plan, out: &Path, s: &Summary, md: &mut String) -> Result<()> {
    let list = configs(plan, out, s);
    if list.is_empty() {
        return Ok(());
    }
    let points: Vec<Point> = list
        .iter()
        .map(|c| Point {
            label: c.label(),
            group: c.agent.name().to_string(),
            x: c.questions,
            y: c.reward,
        })
        .collect();
    plot_questions(&out.join("questions.png"), &points)?;
    let mut lines: Vec<AccuracyLine> = Vec::new();
    for c in list.iter().filter(|c| c.accuracy.is_some() && c.k > 0) {
        let name = format!("{} d={}", c.agent.name(), c.decay);
        let (m, sd) = c.accuracy.unwrap_or_default();
        match lines.iter_mut().find(|(n, _)| *n == name) {
            Some((_, pts)) => pts.push((f64::from(c.k), m, sd)),
            None => lines.push((name, vec![(f64::from(c.k), m, sd)])),
        }
    }
    for (_, pts) in &mut lines {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    plot_accuracy(&out.join("accuracy.png"), &lines)?;
    let _ = writeln!(
        md,
        "\n## The paper's future work: reuse before asking, and k\n"
    );
    let _ = writeln!(
        md,
        "![interactions per run against mean reward](questions.png)\n\n\
         ![PPR accuracy against k](accuracy.png)\n"
    );
    let _ = writeln!(md, "{}", paragraph(&list));
    Ok(())
}

fn pm((m, sd): (f64, f64), digits: usize) -> String {
    format!("{m:.digits$} ± {sd:.digits$}")
}

/// What the numbers say: the best reuse-first configuration against the persistent one of the
/// same k and decay, how k and the decay move it, and the PPR accuracy per k.
fn paragraph(list: &[Config]) -> String {
    let mut text = String::new();
    let twin = |c: &Config| {
        list.iter().find(|p| {
            p.agent == AgentKind::Persistent
                && p.k == c.k
                && p.elbow == c.elbow
                && p.decay == c.decay
        })
    };
    let best = list
        .iter()
        .filter(|c| c.agent == AgentKind::ReuseFirst && twin(c).is_some())
        .max_by(|a, b| a.reward.0.total_cmp(&b.reward.0));
    if let Some((r, p)) = best.and_then(|r| Some((r, twin(r)?))) {
        let saved = 100.0 * (1.0 - r.questions.0 / p.questions.0.max(1.0));
        let gap = r.reward.0 - p.reward.0;
        let spread = r.reward.1.max(p.reward.1);
        let verdict = if gap.abs() <= spread {
            format!(
                "the gap ({gap:+.1}) lies within the seeds' spread, so at {} seeds reuse-first \
                 kept the persistent agent's reward as far as they can tell",
                r.seeds
            )
        } else if gap > 0.0 {
            format!("reuse-first did better, by {gap:.1}, beyond the seeds' spread")
        } else {
            format!(
                "no: reuse-first lost {:.1} of reward, beyond the seeds' spread",
                -gap
            )
        };
        let _ = write!(
            text,
            "**Reuse before asking.** The best reuse-first configuration, {}, asked {} questions \
             per run against the persistent agent's {} at the same k and decay ({saved:.0} % \
             fewer), for a mean reward of {} against {}: {verdict}.",
            r.label(),
            pm(r.questions, 0),
            pm(p.questions, 0),
            pm(r.reward, 1),
            pm(p.reward, 1),
        );
    }
    for decay in distinct(list.iter().map(|c| c.decay)) {
        let mut by_k: Vec<&Config> = list
            .iter()
            .filter(|c| c.agent == AgentKind::ReuseFirst && c.decay == decay)
            .collect();
        by_k.sort_by_key(|c| c.k);
        if by_k.len() < 2 {
            continue;
        }
        let parts: Vec<String> = by_k
            .iter()
            .map(|c| {
                let acc = c.accuracy.map_or("no reuses".to_string(), |a| {
                    format!("accuracy {:.0} %", 100.0 * a.0)
                });
                format!(
                    "k = {}{}: reward {}, {acc}",
                    c.k,
                    if c.elbow { " (elbow)" } else { "" },
                    pm(c.reward, 1)
                )
            })
            .collect();
        let _ = write!(
            text,
            "\n\n**How many clusters** (reuse-first, decay {decay}): {}.",
            parts.join("; ")
        );
    }
    if text.is_empty() {
        text.push_str("No reuse-first configuration has a persistent one to compare with.");
    }
    text
}

fn distinct(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for v in values {
        if !out.contains(&v) {
            out.push(v);
        }
    }
    out
}
