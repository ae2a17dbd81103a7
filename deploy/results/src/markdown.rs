//! `report.md`: the experiment in a paragraph, its figures per configuration and per run, the
//! person measured as an advisor, the authors' logs beside ours, the paper's navigation figures,
//! the processes, transitions, restarts and the departures from the paper.

use std::fmt::Write as _;

use bpa_protocol::env_facts::PaperComparison;
use bpa_protocol::plan::Plan;

use crate::eval::EVAL_EPISODES;
use crate::report::Summary;
use crate::seed_stats;

fn fmt_solved(first: &[Option<usize>]) -> String {
    first
        .iter()
        .map(|f| f.map_or("never".to_string(), |e| e.to_string()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `report.md`, section by section.
pub(crate) fn markdown(plan: &Plan, s: &Summary) -> String {
    let mut md = String::new();
    overview(&mut md, plan, s);
    configurations(&mut md, plan, s);
    runs(&mut md, s);
    if !s.human_advisors.is_empty() {
        crate::advice_log::markdown_section(&mut md, &s.human_advisors);
    }
    if !s.authors_reference.is_empty() {
        authors_section(&mut md, plan, s);
    }
    if plan.config.env.kind.paper_comparison() == Some(PaperComparison::NavigationTable) {
        paper_navigation_section(&mut md, plan, s);
    }
    processes(&mut md, s);
    transport(&mut md, s);
    restarts(&mut md, plan, s);
    missed_advice(&mut md, plan, s);
    let _ = writeln!(md, "\n## Departures from the paper and the authors' code\n");
    let _ = writeln!(md, "{}", DEPARTURES);
    md
}

/// The title, the experiment in one paragraph, the plots.
fn overview(md: &mut String, plan: &Plan, s: &Summary) {
    let c = &plan.config;
    let _ = writeln!(md, "# {}\n", s.experiment);
    let _ = writeln!(
        md,
        "Preset `{}`, schedule `{}`, {} recorded episodes per run (after {} warm-up), seeds {:?}, \
         {}. Wall time {:.1} s{}.\n",
        c.preset,
        s.schedule,
        c.episodes,
        c.warmup_episodes,
        c.seeds,
        c.env.describe(),
        s.wall_seconds,
        if s.complete {
            ""
        } else {
            " — **incomplete: some runs did not finish**"
        }
    );
    let _ = writeln!(md, "![average-100 reward per episode](rewards.png)\n");
    if plan
        .runs
        .iter()
        .any(|r| r.agent != bpa_protocol::plan::AgentKind::Baseline)
    {
        let _ = writeln!(
            md,
            "Generalisation (the advisor's k-means on the states its oracle visited): ![elbow](elbow.png) ![clusters](clusters.png)\n"
        );
    }
    if c.stop_when_solved {
        let _ = writeln!(
            md,
            "Runs stop once their average-100 reaches {}; in the plot a stopped run holds its last value.\n",
            c.solved_at
        );
    }
}

/// *Per configuration*: each configuration's figures over its seeds.
fn configurations(md: &mut String, plan: &Plan, s: &Summary) {
    let c = &plan.config;
    let _ = writeln!(md, "## Per configuration\n");
    let _ = writeln!(
        md,
        "| configuration | seeds | mean reward | final avg-100 (mean ± std) | first episode with avg-100 ≥ {} | interactions per run | share of decisions | reuses per run | PPR accuracy |",
        c.solved_at
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    for k in &s.configurations {
        let accuracy = match (k.ppr_accuracy_mean, k.ppr_accuracy_std) {
            (Some(m), Some(sd)) => format!("{:.1} ± {:.1} %", 100.0 * m, 100.0 * sd),
            _ => "–".to_string(),
        };
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} | {:.1} ± {:.1} | {} | {:.0} | {:.2} % | {:.0} | {accuracy} |",
            k.configuration,
            k.seeds.len(),
            k.mean_reward,
            k.final_average_100_mean,
            k.final_average_100_std,
            fmt_solved(&k.episodes_to_solve),
            k.interactions_mean,
            100.0 * k.interaction_share,
            k.reuses_mean
        );
    }
    let _ = writeln!(
        md,
        "\nPPR accuracy: the share of a run's reused actions that the oracle would have taken in \
         the same state (`runs/<run>/reuses.csv`, judged when the report is written)."
    );
}

/// *Per run*.
fn runs(md: &mut String, s: &Summary) {
    let _ = writeln!(md, "\n## Per run\n");
    let _ = writeln!(
        md,
        "| run | episodes | mean reward | final avg-100 | first solved | steps |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for r in &s.runs {
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} | {:.1} | {} | {} |",
            r.run,
            r.episodes,
            r.mean_reward,
            r.final_average_100,
            fmt_solved(&[r.first_solved_episode]),
            r.steps
        );
    }
}

/// *Processes*: each one's peak memory, rejected messages and why it stopped.
fn processes(md: &mut String, s: &Summary) {
    let _ = writeln!(md, "\n## Processes\n");
    let _ = writeln!(
        md,
        "| process | peak memory | rejected messages | stopped because |"
    );
    let _ = writeln!(md, "|---|---|---|---|");
    for p in &s.processes {
        let rejected = if p.rejected.is_empty() {
            "none".to_string()
        } else {
            p.rejected
                .iter()
                .map(|(k, v)| format!("{k}: {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(
            md,
            "| {} | {:.0} MB | {} | {} |",
            p.role, p.peak_rss_mb, rejected, p.stop_reason
        );
    }
}

/// *Transitions*: produced against consumed, per run (when the processes reported them).
fn transport(md: &mut String, s: &Summary) {
    if !s.transport.is_empty() {
        let _ = writeln!(md, "\n## Transitions\n");
        let _ = writeln!(
            md,
            "Produced by the actors, consumed into the learner's replay (async actors hold back \
             while more than a few batches are not yet in, and finish only once all are).\n"
        );
        let _ = writeln!(
            md,
            "| run | produced | consumed | updates | updates per transition |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|");
        for t in &s.transport {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {:.3} |",
                t.run, t.produced, t.consumed, t.updates, t.updates_per_transition
            );
        }
    }
}

/// *Restarts*, when there were any.
fn restarts(md: &mut String, plan: &Plan, s: &Summary) {
    if !s.restarts.is_empty() {
        let _ = writeln!(md, "\n## Restarts\n");
        let _ = writeln!(
            md,
            "Each time, every process was started again and every run rolled back to its last \
             checkpoint (`[checkpoint] every_episodes` = {}); the episodes after it were played \
             again and their first rows replaced.\n",
            plan.config.checkpoint.every_episodes
        );
        let _ = writeln!(
            md,
            "| after | what died | status | runs from a checkpoint | recorded episodes replayed |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|");
        for r in &s.restarts {
            let _ = writeln!(
                md,
                "| {:.1} s | {} | {} | {} | {} |",
                r.after_seconds,
                r.process,
                r.status,
                r.resumed_at.len(),
                r.episodes_replayed
            );
        }
    }
}

/// A line for the advised steps that got no reply in time, when there were any.
fn missed_advice(md: &mut String, plan: &Plan, s: &Summary) {
    let missed: u64 = s.processes.iter().map(|p| p.advice_missed).sum();
    if missed > 0 {
        let _ = writeln!(
            md,
            "\n**{missed} advised steps got no reply within `advice.deadline_ms` = {} ms** and went \
             without advice (the machine was busy, or the advisor slow or away). Advised sync runs \
             repeat exactly only when every query is answered in time.",
            plan.config.advice.deadline_ms
        );
    }
}

/// The paper's Webots interaction table (section 5.2), realistic advisor: mean interactions per
/// run and their share of the agent's decisions ("steps" in the paper; the authors' robot
/// decides only near obstacles), so decisions per episode = interactions / share / 500.
const PAPER_NAVIGATION_INTERACTIONS: [(&str, f64, f64); 2] = [
    ("non-persistent", 9077.0, 0.4764),
    ("persistent", 8241.0, 0.4718),
];
/// Episodes of the paper's robot runs (5.2).
const PAPER_NAVIGATION_EPISODES: f64 = 500.0;

/// Our navigation runs beside the paper's table (the authors published no robot logs).
fn paper_navigation_section(md: &mut String, plan: &Plan, s: &Summary) {
    let _ = writeln!(md, "\n## Beside the paper's robot table\n");
    let decide = match plan.config.env.decide {
        bpa_protocol::plan::DecideRule::NearObstacle => format!(
            "Our robot decides as theirs did: only when a distance sensor reads nearer than {} m \
             (`env.decide = \"near-obstacle\"`); it drives straight otherwise.",
            plan.config.env.obstacle_distance_m.unwrap_or(0.0)
        ),
        bpa_protocol::plan::DecideRule::EveryStep => "Our robot decides at every step \
             (`env.decide = \"every-step\"`, ours): decisions and steps are the same."
            .to_string(),
    };
    let _ = writeln!(
        md,
        "The paper's Webots robot against our rapier2d flat. The paper gives interactions and \
         their share of the agent's decisions, which its table calls steps (its code counts only \
         the decisions taken near obstacles); decisions per episode follow from them, and it \
         gives no episode lengths. {decide} Greedy: each run's final policy played without \
         exploration or advice from `bpa eval`'s starts, under the experiment's protocol.\n"
    );
    let _ = writeln!(
        md,
        "| agent (realistic advisor) | who | decisions per episode | steps per episode | interactions per run | share of decisions | mean reward | greedy: goal reached, per seed (of {EVAL_EPISODES}) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    for (agent, count, share) in PAPER_NAVIGATION_INTERACTIONS {
        let name = format!("{}-{agent}-realistic", s.env);
        if let Some(c) = s.configurations.iter().find(|c| c.configuration == name) {
            let runs: Vec<_> = s
                .runs
                .iter()
                .filter(|r| {
                    r.run
                        .strip_prefix(name.as_str())
                        .is_some_and(|t| t.starts_with("-s"))
                })
                .collect();
            let episodes = runs.iter().map(|r| r.episodes).sum::<usize>().max(1) as f64;
            let steps = runs.iter().map(|r| r.steps).sum::<u64>() as f64 / episodes;
            let decisions = runs.iter().map(|r| r.decisions).sum::<u64>() as f64 / episodes;
            let greedy: Vec<String> = runs
                .iter()
                .map(|r| r.greedy_successes.map_or("–".into(), |n| n.to_string()))
                .collect();
            let _ = writeln!(
                md,
                "| {agent} | ours | {decisions:.1} | {steps:.1} | {:.0} | {:.2} % | {:.1} | {} |",
                c.interactions_mean,
                100.0 * c.interaction_share,
                c.mean_reward,
                greedy.join(", ")
            );
        }
        let _ = writeln!(
            md,
            "| {agent} | paper | {:.1} | – | {count:.0} | {:.2} % | | |",
            count / share / PAPER_NAVIGATION_EPISODES,
            100.0 * share
        );
    }
}

/// Our configurations beside the authors' logs, on the authors' terms (average-100 ≥ 195).
fn authors_section(md: &mut String, plan: &Plan, s: &Summary) {
    use crate::reference::AUTHORS_SOLVED_AT;
    let _ = writeln!(md, "\n## Beside the authors' logs\n");
    let _ = writeln!(
        md,
        "The authors' published CartPole logs (CartPole-v0, 200 steps), summarised as ours. \
         \"first ≥ {AUTHORS_SOLVED_AT}\": the first episode whose full 100-episode average reaches it.\n"
    );
    let _ = writeln!(
        md,
        "| configuration | who | runs | interaction share | mean reward | final avg-100 | first ≥ {AUTHORS_SOLVED_AT} | collapsed | never learnt |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    let mut gaps = Vec::new();
    for r in &s.authors_reference {
        let name = format!("{}-{}-{}", s.env, r.agent, r.advisor);
        let ours = s.configurations.iter().find(|c| c.configuration == name);
        if let Some(c) = ours {
            let runs: Vec<&crate::episodes::RunSummary> = plan
                .runs
                .iter()
                .zip(&s.runs)
                .filter(|(spec, _)| spec.configuration(&s.env) == name)
                .map(|(_, run)| run)
                .collect();
            let firsts: Vec<Option<usize>> = runs
                .iter()
                .map(|run| crate::episodes::first_solved(&run.average_100, AUTHORS_SOLVED_AT))
                .collect();
            let means: Vec<f64> = runs.iter().map(|run| run.mean_reward).collect();
            let collapsed = runs
                .iter()
                .filter(|run| seed_stats::collapsed(&run.average_100))
                .count();
            let never = means
                .iter()
                .filter(|&&m| seed_stats::never_learnt(m))
                .count();
            gaps.push((name.clone(), c.mean_reward, means, r));
            let _ = writeln!(
                md,
                "| {name} | ours | {} | {:.2} % | {:.1} | {:.1} | {} | {collapsed} | {never} |",
                runs.len(),
                100.0 * c.interaction_share,
                c.mean_reward,
                c.final_average_100_mean,
                fmt_solved(&firsts)
            );
        }
        let runs = if r.distinct_runs < r.runs {
            format!("{} logs, {} run", r.runs, r.distinct_runs)
        } else {
            r.runs.to_string()
        };
        let _ = writeln!(
            md,
            "| {name} | authors | {runs} | {:.2} % | {:.1} | {:.1} | {} | {} | {} |",
            100.0 * r.interaction_share,
            r.mean_reward,
            r.final_average_100,
            fmt_solved(&r.first_solved_episode),
            r.collapsed_runs,
            r.never_learnt_runs
        );
    }
    let _ = writeln!(
        md,
        "\nCollapsed: the final average-100 more than {} below the run's best. Never learnt: a \
         mean reward under {}. The difference of means carries a 95 % bootstrap interval over our \
         seeds (the authors' mean taken as given): where it holds 0, the gap is within what our \
         seeds alone would give.\n",
        seed_stats::COLLAPSE_DROP,
        seed_stats::NEVER_LEARNT_BELOW
    );
    for (name, ours, means, r) in &gaps {
        let theirs = r.mean_reward;
        let gap = ours - theirs;
        let interval = match seed_stats::mean_interval(means) {
            Some((lo, hi)) => {
                let (lo, hi) = (lo - theirs, hi - theirs);
                let verdict = if lo <= 0.0 && 0.0 <= hi {
                    "within seed noise"
                } else if hi < 0.0 {
                    "below, beyond seed noise"
                } else {
                    "above, beyond seed noise"
                };
                format!(
                    "95 % interval [{lo:+.1}, {hi:+.1}] over our {} seeds: {verdict}",
                    means.len()
                )
            }
            None => "one seed of ours: no interval".to_string(),
        };
        let one_run = if r.distinct_runs == 1 && r.runs > 1 {
            format!(
                "; the authors' figure is one run logged {} times ({} of {} episodes equal), one sample",
                r.runs, r.most_equal_episodes, r.episodes
            )
        } else {
            String::new()
        };
        let _ = writeln!(
            md,
            "- {name}: mean reward {ours:.1} against {theirs:.1}, difference {gap:+.1}, {interval}{one_run}."
        );
    }
    let _ = writeln!(md, "\n{KNOWN_CAUSES}");
}

/// Causes of a gap to the authors' logs that we know of; the figures come from the run itself.
const KNOWN_CAUSES: &str = "\
Known causes of a gap: our scripted oracle in place of their teacher network (`advice.oracle` \
loads a checkpoint instead; deploy/experiments/README.md records a run with a trained teacher, \
`cartpole-teacher.toml`), and seed-to-seed spread (the intervals above). Under the `paper` preset \
the optimiser (TensorFlow 2.10's Nadam), the training call (Keras's `fit`: one sample of 128, \
every target computed first, four shuffled slices of 32, MSE over both outputs) and the \
initialiser (glorot-uniform kernels, zero biases) are theirs, each tested against TensorFlow; the \
initial weights come from our seeded generator, so they follow the same distribution, not the \
same numbers.";

const DEPARTURES: &str = "\
- Optimiser, training call and initialiser: the `paper` preset trains with TensorFlow 2.10's \
Nadam and Keras's `fit` as the authors' `trainNetwork` calls it, both reproduced step for step \
(`learner/src/nadam.rs`, `learner/src/dqn.rs`, tested against TensorFlow), and starts from \
glorot-uniform kernels and zero biases as Keras's `Dense` does, drawn from our own seeded \
generator. `navigation-paper.toml` plays the authors' robot protocol (decisions near obstacles \
only, 300-step episodes, their fit of the episode's steps); its robot decides at the start of \
each episode, where theirs drove straight first, and a decision's transition runs to the next \
decision, and its CNN has ReLU, valid convolutions and a linear output where theirs is linear \
with `same` padding and a softmax (docs/METHOD.md §4). `navigation-every-step.toml` and \
`navigation-rooms.toml` keep Keras 2.15's Nadam, our independent minibatches and a decision at \
every step, with which their layouts were calibrated.
- The `tuned` preset is ours, not the paper's: Double DQN, Huber loss, linear exploration, \
training every few steps; see `deploy/experiments/presets/tuned.toml`.
- Episodes are reported as the environment's reward (steps balanced); the learner stores the \
authors' shaped reward (-1 on a fall, +2 at the limit) under the `paper` preset.";
