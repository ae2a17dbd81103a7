//! `cargo bench -p bpa-tests --bench human_latency [-- STEPS]`: how long a person's key takes to reach the actor. Real processes' parts
//! on real zenoh sessions over loopback: the advisor service and the human node each on a
//! session of their own, headless Chromium pressing the page's key through WebDriver, and this
//! process asking as an actor would. The page stamps each key event with the browser's clock;
//! the actor stamps the reply's arrival; both are this machine's clock. In `turns` mode at the
//! fastest pace, so that pacing adds nothing. The baseline, in the same run: the round trip of a
//! simulated advisor's answer on the same sessions.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, anyhow, bail};
use zenoh::Wait;

use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{AdviceQuery, AdviceReply, Control, StepView, f32_blob};
use bpa_protocol::plan::Plan;
use bpa_protocol::session::{SessionArgs, free_loopback_port};
use bpa_protocol::{Keys, decode, encode};

use bpa_tests::browser::{Browser, free_port};

const EXPERIMENT: &str = "name = \"bench-human\"\npreset = \"paper\"\nepisodes = 1\n\
    warmup_episodes = 0\nseeds = [0]\n\
    [grid]\nagents = [\"persistent\"]\nadvisors = [\"human\", \"realistic\"]\n\
    [human]\nmode = \"turns\"\nsteps_per_second = 200\ndeadline_ms = 10000\n\
    [advice]\nfit_states = 2000\n";

fn epoch_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1000.0)
}

/// (p50, p99) of `values`, ms.
fn percentiles(mut values: Vec<f64>) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

/// Asks the advisor about `step` of `run` until an answer that is not "held" comes back;
/// returns when it arrived (ms since the epoch).
fn ask(session: &zenoh::Session, key: &str, run: u32, step: u32, human: bool) -> Result<f64> {
    loop {
        let query = AdviceQuery {
            run,
            actor: 0,
            envs: vec![0],
            obs_dim: 4,
            states: f32_blob(&[0.0, 0.0, 0.02 * (step % 5) as f32, 0.0]),
            steps: vec![u64::from(step)],
            episodes: vec![0],
            shown: human.then(|| StepView {
                episode: 0,
                step,
                reward: f64::from(step),
                epsilon: 1.0,
                greedy: 0,
                touching: false,
                frame: Vec::new().into(),
            }),
            lease: 0,
        };
        let replies = session
            .get(key)
            .payload(encode(&query)?)
            .timeout(Duration::from_secs(3))
            .wait()
            .map_err(|e| anyhow!("asking on {key}: {e}"))?;
        let reply = replies.recv().map_err(|_| anyhow!("no reply on {key}"))?;
        let arrived = epoch_ms();
        let sample = reply
            .result()
            .map_err(|e| anyhow!("an error reply on {key}: {e:?}"))?;
        let r: AdviceReply = decode(&sample.payload().to_bytes())?;
        if !r.held {
            return Ok(arrived);
        }
    }
}

fn bench_human(steps: usize) -> Result<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("bpa-bench-human-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let file = dir.join("bench-human.toml");
    std::fs::write(&file, EXPERIMENT)?;
    let plan: Plan = bpa_experiment::load_plan(&file)?;
    let keys = Keys::new(&plan.config.name)?;
    let port = free_loopback_port()?;
    let actor = SessionArgs {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    }
    .open()?;
    let peer = || {
        SessionArgs {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        }
        .open()
    };
    let (advisor_session, human_session) = (peer()?, peer()?);
    let (core, _) = bpa_advisor::process::build(&plan, None)?;
    let advisor_plan = plan.clone();
    let advisor = std::thread::spawn(move || {
        bpa_advisor::process::run(
            &advisor_plan,
            &advisor_session,
            core,
            bpa_protocol::shards::Shard::default(),
            false,
            None,
            &Default::default(),
        )
    });
    let http = ([127, 0, 0, 1], free_port()).into();
    let token = bpa_human::web::new_token()?;
    let options = bpa_human::node::NodeOptions {
        http,
        token: token.clone(),
        allow_remote: false,
        follow_launcher: false,
        results: None,
    };
    let human_plan = plan.clone();
    let human =
        std::thread::spawn(move || bpa_human::node::run(&human_plan, &human_session, &options));
    for role in [Role::Advisor, Role::Human] {
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let tokens = actor
                .liveliness()
                .get(keys.alive(role))
                .timeout(Duration::from_millis(500))
                .wait();
            if tokens.is_ok_and(|t| t.recv().is_ok_and(|r| r.result().is_ok())) {
                break;
            }
            if Instant::now() > until {
                bail!("no {} appeared", role.name());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let run_of = |advisor: &str| {
        plan.runs
            .iter()
            .find(|r| r.advisor == advisor)
            .map(|r| {
                (
                    r.index,
                    keys.run_channel(&r.name, Channel::Advice),
                    r.name.clone(),
                )
            })
            .context("a run of the bench")
    };
    let (sim_run, sim_key, _) = run_of("realistic")?;
    let (human_run, human_key, human_name) = run_of("human")?;

    // The baseline: a simulated advisor's round trip on the same sessions.
    let mut simulated = Vec::with_capacity(steps);
    for step in 0..steps as u32 {
        let sent = epoch_ms();
        simulated.push(ask(&actor, &sim_key, sim_run, step, false)? - sent);
    }

    // The person: the actor asks about each step; the browser presses → once the step shows.
    let session = actor.clone();
    let asker = std::thread::spawn(move || -> Result<Vec<f64>> {
        (0..steps as u32)
            .map(|step| ask(&session, &human_key, human_run, step, true))
            .collect()
    });
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let key_times: Vec<f64> = runtime.block_on(async {
        let browser = Browser::try_start().await.map_err(anyhow::Error::msg)?;
        let url = format!("http://{http}/?token={token}&run={human_name}");
        browser.client.goto(&url).await?;
        for step in 0..steps {
            browser
                .wait_until(
                    &format!(
                        "return window.bpa.frame !== null && window.bpa.frame.step === {step}"
                    ),
                    Duration::from_secs(30),
                )
                .await;
            tokio::time::sleep(Duration::from_millis(10)).await;
            browser.key(fantoccini::key::Key::Right, true).await;
            browser.key(fantoccini::key::Key::Right, false).await;
        }
        let times = browser.eval("return window.bpa.keyTimes").await;
        browser.close().await;
        Ok::<_, anyhow::Error>(
            times
                .as_array()
                .context("the page's key times")?
                .iter()
                .filter_map(serde_json::Value::as_f64)
                .collect(),
        )
    })?;
    let arrivals = asker
        .join()
        .map_err(|_| anyhow!("the asking thread panicked"))??;
    if key_times.len() != arrivals.len() {
        bail!(
            "{} key events for {} answers",
            key_times.len(),
            arrivals.len()
        );
    }
    let latencies: Vec<f64> = arrivals
        .iter()
        .zip(&key_times)
        .map(|(a, k)| a - k)
        .collect();
    actor
        .put(
            keys.control(),
            encode(&Control::Stop {
                reason: "bench done".into(),
            })?,
        )
        .wait()
        .map_err(|e| anyhow!("stopping: {e}"))?;
    let _ = advisor.join();
    let _ = human.join();
    let _ = actor.close().wait();
    let _ = std::fs::remove_dir_all(&dir);
    let (h50, h99) = percentiles(latencies);
    let (s50, s99) = percentiles(simulated);
    let round = |v: f64| (v * 100.0).round() / 100.0;
    Ok(serde_json::json!({
        "steps": steps,
        "key_to_actor_ms_p50": round(h50),
        "key_to_actor_ms_p99": round(h99),
        "simulated_round_trip_ms_p50": round(s50),
        "simulated_round_trip_ms_p99": round(s99),
        "ratio_p99_key_vs_simulated": round(h99 / s99.max(1e-9)),
        "goal_p99_ms": 20,
    }))
}

/// Key presses to time: the first argument that is a number (cargo passes `--bench` too);
/// 200 by default.
fn main() -> Result<()> {
    let steps = std::env::args()
        .skip(1)
        .find_map(|a| a.parse::<usize>().ok())
        .unwrap_or(200);
    let report = bench_human(steps)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
