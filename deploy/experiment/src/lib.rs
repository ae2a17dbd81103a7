//! Experiment files: TOML, merged over a preset, deserialised strictly, validated.
//! A bad file is an error that names the file and the field.

#![warn(missing_docs)]

use std::path::{Path, PathBuf};

use serde::Deserialize;

use bpa_protocol::plan::{ExperimentConfig, Plan};

/// The presets, compiled in so that `bpa run` works from any folder. They are also the files
/// `deploy/experiments/presets/*.toml`, where every value is commented with its source.
pub const PRESETS: &[(&str, &str)] = &[
    (
        "paper",
        include_str!("../../experiments/presets/paper.toml"),
    ),
    (
        "tuned",
        include_str!("../../experiments/presets/tuned.toml"),
    ),
];

/// An experiment file that cannot be read, parsed or checked; the message names the file and,
/// where there is one, the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file as a whole.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// One field of the file.
    #[error("{file}: field `{field}`: {message}")]
    Field {
        /// The file.
        file: PathBuf,
        /// The field (`dqn.batch_size`).
        field: String,
        /// What is wrong with its value.
        message: String,
    },
}

fn file_error(file: &Path, message: impl Into<String>) -> ConfigError {
    ConfigError::File {
        file: file.to_path_buf(),
        message: message.into(),
    }
}

fn field_error(file: &Path, field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Field {
        file: file.to_path_buf(),
        field: field.to_string(),
        message: message.into(),
    }
}

/// Lays `over` on top of `under`; a table that names a different `schedule` replaces the
/// one below instead of merging (its fields differ per schedule).
fn merge(under: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (under.get_mut(&key), value) {
            (Some(toml::Value::Table(u)), toml::Value::Table(o))
                if u.get("schedule").is_none()
                    || u.get("schedule") == o.get("schedule")
                    || o.get("schedule").is_none() =>
            {
                merge(u, o)
            }
            (_, v) => {
                under.insert(key, v);
            }
        }
    }
}

/// Parses an experiment file's text; `file` names it in errors.
pub fn parse_experiment(file: &Path, text: &str) -> Result<ExperimentConfig, ConfigError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| file_error(file, e.to_string()))?;
    let preset_name = match table.get("preset") {
        Some(toml::Value::String(s)) => s.clone(),
        Some(_) => return Err(field_error(file, "preset", "must be a string")),
        None => {
            return Err(field_error(
                file,
                "preset",
                "missing: name a preset (`paper` or `tuned`)",
            ));
        }
    };
    let Some((_, preset_text)) = PRESETS.iter().find(|(n, _)| *n == preset_name) else {
        let known: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
        return Err(field_error(
            file,
            "preset",
            format!("unknown preset `{preset_name}`; known: {known:?}"),
        ));
    };
    let mut merged: toml::Table = preset_text.parse().map_err(|e: toml::de::Error| {
        file_error(file, format!("preset `{preset_name}` does not parse: {e}"))
    })?;
    merge(&mut merged, table);
    let config: ExperimentConfig = serde_path_to_error::deserialize(toml::Value::Table(merged))
        .map_err(|e| {
            let path = e.path().to_string();
            let message = e.into_inner().to_string();
            // serde reports a missing or unknown field one level up; name it from the message.
            let field = if path == "." {
                missing_or_unknown(&message).unwrap_or_default()
            } else {
                path
            };
            if field.is_empty() {
                file_error(file, message)
            } else {
                field_error(file, &field, message)
            }
        })?;
    check_config(file, &config)?;
    Ok(config)
}

/// Every check of a config, an experiment file's or a `plan.json`'s: its own validation, then
/// what needs the other crates (the advisors must exist, the layout must load, the convolutions
/// must fit the image).
fn check_config(file: &Path, config: &ExperimentConfig) -> Result<(), ConfigError> {
    config
        .validate()
        .map_err(|e| field_error(file, &e.field, e.message))?;
    for advisor in &config.grid.advisors {
        if advisor != bpa_protocol::plan::NO_ADVISOR
            && advisor != bpa_protocol::human_config::HUMAN_ADVISOR
            && bpa_advisor::profile::Profile::named(advisor).is_none()
        {
            let known: Vec<&str> = bpa_advisor::profile::NAMED
                .iter()
                .map(|(n, _)| *n)
                .chain([bpa_protocol::human_config::HUMAN_ADVISOR])
                .collect();
            return Err(field_error(
                file,
                "grid.advisors",
                format!("unknown advisor `{advisor}`; known: {known:?}"),
            ));
        }
    }
    // What needs the other crates: the layout must load, the convolutions must fit the image.
    bpa_envs::env::check(&config.env).map_err(|e| match e {
        bpa_envs::env::EnvError::Layout(e) => field_error(file, "env.layout", e.to_string()),
        e => field_error(file, "env", e.to_string()),
    })?;
    bpa_qnet::NetShape::of_config(config)
        .conv_output()
        .map_err(|e| field_error(file, "dqn.conv_layers", e.to_string()))?;
    Ok(())
}

fn missing_or_unknown(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let end = start + message[start..].find('`')?;
    Some(message[start..end].to_string())
}

/// Reads and parses an experiment file, or a `plan.json` written by `bpa run`.
pub fn load_plan(path: &Path) -> Result<Plan, ConfigError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| file_error(path, format!("cannot read: {e}")))?;
    if path.extension().is_some_and(|e| e == "json") {
        let mut de = serde_json::Deserializer::from_str(&text);
        let plan = Plan::deserialize(&mut de).map_err(|e| file_error(path, e.to_string()))?;
        check_config(path, &plan.config)?;
        if plan.runs != plan.config.expand_runs() {
            return Err(field_error(
                path,
                "runs",
                "the run list is not the one the config expands to (edit the experiment file, not plan.json)",
            ));
        }
        return Ok(plan);
    }
    let config = parse_experiment(path, &text)?;
    Plan::new(config).map_err(|e| field_error(path, &e.field, e.message))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ExperimentConfig, String> {
        parse_experiment(Path::new("x.toml"), text).map_err(|e| e.to_string())
    }

    #[test]
    fn memory_a_config_cannot_have_is_refused_at_load_naming_the_field() {
        let err = parse(
            "name = \"t\"\npreset = \"paper\"\n[dqn]\nreplay_capacity = 100000000000\nbatch_size = 1000000\nlearning_starts = 1000000\n",
        )
        .unwrap_err();
        assert!(err.contains("dqn.replay_capacity"), "{err}");
        let err = parse(
            "name = \"t\"\npreset = \"paper\"\n[dqn]\nbatch_size = 1000000\nlearning_starts = 1000000\nreplay_capacity = 2000000\n",
        )
        .unwrap_err();
        assert!(err.contains("dqn.batch_size"), "{err}");
        let err = parse("name = \"t\"\npreset = \"paper\"\n[dqn]\nlearning_starts = 60000\n")
            .unwrap_err();
        assert!(err.contains("dqn.learning_starts"), "{err}");
        // 15 navigation runs of 10 000 images are 3.7 GB: allowed; 50 seeds × 10⁶ are not.
        let nav = "name = \"t\"\npreset = \"paper\"\n[env]\nkind = \"navigation\"\n[dqn]\nconv_layers = [[4, 8], [8, 4], [16, 2]]\nhidden = [256]\nstored_reward = \"env\"\n";
        assert!(parse(&format!("{nav}replay_capacity = 10000\n")).is_ok());
        let err = parse(&format!(
            "seeds = [{}]\n{nav}replay_capacity = 1000000\n",
            (0..50)
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ))
        .unwrap_err();
        assert!(
            err.contains("dqn.replay_capacity") && err.contains("GiB"),
            "{err}"
        );
    }

    #[test]
    fn the_training_rule_and_optimiser_are_checked_naming_the_field_and_the_choices() {
        let paper = "name = \"t\"\npreset = \"paper\"\n[dqn]\n";
        let err = parse(&format!("{paper}optimizer = \"sgd\"\n")).unwrap_err();
        assert!(
            err.contains("dqn.optimizer")
                && ["adam", "nadam", "nadam-legacy"]
                    .iter()
                    .all(|k| err.contains(k)),
            "{err}"
        );
        let err = parse(&format!("{paper}update = \"fit\"\n")).unwrap_err();
        assert!(
            err.contains("dqn.update")
                && err.contains("independent-minibatches")
                && err.contains("keras-fit"),
            "{err}"
        );
        let err = parse(&format!("{paper}fit_sample = 60000\n")).unwrap_err();
        assert!(
            err.contains("dqn.fit_sample") && err.contains("replay_capacity"),
            "{err}"
        );
        let err = parse(&format!("{paper}fit_sample = 256\n")).unwrap_err();
        assert!(err.contains("dqn.learning_starts"), "{err}");
        let err = parse(&format!("{paper}updates_per_train = 4\n")).unwrap_err();
        assert!(err.contains("dqn.updates_per_train"), "{err}");
        let plan = parse(paper).unwrap();
        assert_eq!(
            (plan.dqn.update, plan.dqn.fit_sample, plan.dqn.optimizer),
            (
                bpa_protocol::plan::UpdateRule::KerasFit,
                bpa_protocol::plan::FitSample::Transitions(128),
                bpa_protocol::plan::OptimizerKind::NadamLegacy
            ),
            "the paper preset trains as the authors' code"
        );
    }

    #[test]
    fn the_robot_protocol_is_checked_naming_the_field() {
        let cart = "name = \"t\"\npreset = \"paper\"\n[env]\n";
        let err = parse(&format!(
            "{cart}decide = \"near-obstacle\"\nobstacle_distance_m = 0.6\n"
        ))
        .unwrap_err();
        assert!(
            err.contains("env.decide") && err.contains("cartpole"),
            "{err}"
        );
        let err = parse(&format!("{cart}decide = \"sometimes\"\n")).unwrap_err();
        assert!(
            err.contains("decide") && err.contains("every-step") && err.contains("near-obstacle"),
            "{err}"
        );
        let err = parse(&format!("{cart}obstacle_distance_m = 0.6\n")).unwrap_err();
        assert!(err.contains("env.obstacle_distance_m"), "{err}");
        let paper = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/navigation-paper.toml"),
        )
        .unwrap();
        let config = parse(&paper).unwrap();
        assert_eq!(
            (
                config.env.decide,
                config.env.max_steps,
                config.dqn.fit_sample
            ),
            (
                bpa_protocol::plan::DecideRule::NearObstacle,
                300,
                bpa_protocol::plan::FitSample::EpisodeSteps
            )
        );
        for (from, to, field) in [
            (
                "obstacle_distance_m = 0.8",
                "obstacle_distance_m = 7.0",
                "env.obstacle_distance_m",
            ),
            ("obstacle_distance_m = 0.8", "", "env.obstacle_distance_m"),
            (
                "fit_sample = \"episode-steps\"",
                "fit_sample = \"episode\"",
                "episode-steps",
            ),
            ("[epsilon]", "[epsilon]\nsteps = 5", "epsilon"),
        ] {
            assert!(paper.contains(from), "{from}");
            let err = parse(&paper.replacen(from, to, 1)).unwrap_err();
            assert!(err.contains(field), "{from} -> {to}: {err}");
        }
        let every_step = paper.replacen(
            "fit_sample = \"episode-steps\"",
            "fit_sample = \"episode-steps\"\ntrain_every_steps = 4",
            1,
        );
        let err = parse(&every_step).unwrap_err();
        assert!(
            err.contains("dqn.fit_sample") && err.contains("train_every_steps"),
            "{err}"
        );
    }

    #[test]
    fn a_plan_json_gets_every_check_an_experiment_file_gets() {
        let dir = std::env::temp_dir().join(format!("bpa-plan-check-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = Plan::new(parse("name = \"t\"\npreset = \"paper\"\n").unwrap()).unwrap();
        let write = |plan: &Plan| {
            let path = dir.join("plan.json");
            std::fs::write(&path, serde_json::to_string(plan).unwrap()).unwrap();
            load_plan(&path).map_err(|e| e.to_string())
        };
        assert!(write(&good).is_ok());
        let mut bad = good.clone();
        bad.config.env.kind = bpa_protocol::plan::EnvKind::Navigation;
        bad.config.dqn.stored_reward = bpa_protocol::plan::StoredReward::Env;
        bad.config.env.layout = "no-such-layout".into();
        assert!(write(&bad).unwrap_err().contains("env.layout"));
        let mut bad = good.clone();
        bad.config.grid.agents = vec![bpa_protocol::plan::AgentKind::Persistent];
        bad.config.grid.advisors = vec!["clairvoyant".into()];
        bad.runs = bad.config.expand_runs();
        assert!(write(&bad).unwrap_err().contains("grid.advisors"));
        let mut bad = good.clone();
        bad.config.dqn.conv_layers = vec![[4, 8]];
        assert!(write(&bad).unwrap_err().contains("dqn.conv_layers"));
        let mut bad = good.clone();
        bad.runs[0].seed = 99;
        assert!(write(&bad).unwrap_err().contains("runs"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn cluster_and_decay_axes_multiply_the_advised_runs_and_name_them() {
        let grid = "name = \"t\"\npreset = \"paper\"\nseeds = [0, 1]\n[grid]\n\
                    agents = [\"baseline\", \"non-persistent\", \"persistent\", \"reuse-first\"]\n\
                    advisors = [\"realistic\"]\n";
        let plain = Plan::new(parse(grid).unwrap()).unwrap();
        assert_eq!(plain.runs.len(), 8, "omitted: what the file meant before");
        assert!(plain.runs.iter().all(|r| r.ppr_decay.is_none()));
        assert_eq!(plain.runs[4].name, "cartpole-persistent-realistic-s0");
        let axis = Plan::new(parse(&format!("{grid}ppr_decay = [0.05, 0.01]\n")).unwrap()).unwrap();
        let names: Vec<&str> = axis.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names.len(),
            2 + 2 + 2 * 2 * 2,
            "baseline and non-persistent keep nothing"
        );
        assert!(names.contains(&"cartpole-persistent-realistic-d0.01-s1"));
        assert!(names.contains(&"cartpole-reuse-first-realistic-d0.05-s0"));
        assert!(names.contains(&"cartpole-non-persistent-realistic-s0"));
        for r in &axis.runs {
            bpa_protocol::keys::check_chunk(&r.name).unwrap();
        }
        let d = axis
            .runs
            .iter()
            .find(|r| r.name.ends_with("d0.01-s1"))
            .unwrap();
        assert_eq!(d.ppr_decay_of(&axis.config.advice), 0.01);
        let k = Plan::new(
            parse(&format!(
                "{grid}clusters = [0, 8]\n[advice]\nfit_states = 2000\n"
            ))
            .unwrap(),
        )
        .unwrap();
        assert_eq!(k.runs.len(), 2 + 3 * 2 * 2, "every advised agent, by k");
        let names: Vec<&str> = k.runs.iter().map(|r| r.name.as_str()).collect();
        assert!(names.contains(&"cartpole-reuse-first-realistic-kelbow-s0"));
        assert!(names.contains(&"cartpole-non-persistent-realistic-k8-s1"));
        assert!(names.contains(&"cartpole-baseline-none-s0"));
        let err = parse(&format!("{grid}clusters = [6000]\n")).unwrap_err();
        assert!(err.contains("grid.clusters"), "{err}");
        let err = parse(&format!("{grid}ppr_decay = [1.5]\n")).unwrap_err();
        assert!(err.contains("grid.ppr_decay"), "{err}");
        let err = parse(&format!("{grid}[advice]\nppr_stores = \"oracle\"\n")).unwrap_err();
        assert!(err.contains("advice.ppr_stores"), "{err}");
    }

    #[test]
    fn presets_fill_in_every_value() {
        let c = parse("name = \"t\"\npreset = \"paper\"\n").unwrap();
        assert_eq!(c.dqn.hidden, vec![24, 24]);
        assert_eq!(c.episodes, 500);
        let c = parse(
            "name = \"t\"\npreset = \"tuned\"\n[dqn]\nbatch_size = 64\nlearning_starts = 64\n",
        )
        .unwrap();
        assert_eq!(c.dqn.batch_size, 64);
        assert_eq!(c.env.max_steps, 500);
        assert_eq!(
            c.actors.weights_every,
            bpa_protocol::plan::WeightsEvery::Batch
        );
        let c = parse("name = \"t\"\npreset = \"paper\"\n").unwrap();
        assert_eq!(
            c.actors.weights_every,
            bpa_protocol::plan::WeightsEvery::Episode
        );
    }

    #[test]
    fn errors_name_the_file_and_the_field() {
        let e = parse("name = \"t\"\npreset = \"paper\"\n[dqn]\nlerning_rate = 0.1\n").unwrap_err();
        assert!(
            e.contains("x.toml") && e.contains("dqn") && e.contains("lerning_rate"),
            "{e}"
        );
        let e = parse("name = \"t\"\npreset = \"paper\"\n[dqn]\ngamma = 1.5\n").unwrap_err();
        assert!(e.contains("field `dqn.gamma`"), "{e}");
        let e = parse("name = \"t\"\npreset = \"paper\"\nepisodes = \"many\"\n").unwrap_err();
        assert!(e.contains("episodes"), "{e}");
        let e = parse("name = \"t\"\n").unwrap_err();
        assert!(e.contains("field `preset`"), "{e}");
        let e = parse("name = \"a/b\"\npreset = \"paper\"\n").unwrap_err();
        assert!(e.contains("field `name`"), "{e}");
        let e = parse("name = \"t\"\npreset = \"paper\"\n[actors]\nper_run = 2\n").unwrap_err();
        assert!(
            e.contains("field `actors.per_run`") && e.contains("async"),
            "{e}"
        );
        let e = parse("name = \"t\"\npreset = \"paper\"\n[actors]\nweights_every = \"step\"\n")
            .unwrap_err();
        assert!(e.contains("weights_every"), "{e}");
    }

    #[test]
    fn the_sb3_options_name_their_field_and_the_known_values() {
        let e =
            parse("name = \"t\"\npreset = \"tuned\"\nstep_budget = 5000\nwarmup_episodes = 2\n")
                .unwrap_err();
        assert!(
            e.contains("field `step_budget`") && e.contains("warmup_episodes = 0"),
            "{e}"
        );
        let e = parse("name = \"t\"\npreset = \"tuned\"\n[dqn]\ninit = \"he\"\n").unwrap_err();
        assert!(
            e.contains("init") && e.contains("glorot-uniform") && e.contains("torch-default"),
            "{e}"
        );
        let e =
            parse("name = \"t\"\npreset = \"tuned\"\n[dqn]\ngrad_clip = \"global\"\n").unwrap_err();
        assert!(
            e.contains("grad_clip") && e.contains("per-tensor") && e.contains("global-norm"),
            "{e}"
        );
        let e = parse(
            "name = \"t\"\npreset = \"tuned\"\n[epsilon]\nschedule = \"linear\"\n\
             random_before_learning_starts = 1\n",
        )
        .unwrap_err();
        // serde names the tagged table, not the key inside it.
        assert!(
            e.contains("field `epsilon`") && e.contains("expected a boolean"),
            "{e}"
        );
        // The shipped SB3 file loads with all of them.
        let c = parse(
            &std::fs::read_to_string(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/cartpole-sb3-zoo.toml"),
            )
            .unwrap(),
        )
        .unwrap();
        assert_eq!(c.step_budget, 50_000);
        assert_eq!(c.dqn.init, bpa_protocol::dqn_config::Init::TorchDefault);
    }

    #[test]
    fn navigation_errors_name_the_field() {
        // A navigation file: `env` lines, then the `[dqn]` table and what follows it.
        let nav = |env: &str, rest: &str| {
            format!(
                "name = \"t\"\npreset = \"paper\"\n[env]\nkind = \"navigation\"\n{env}\
                 [dqn]\nstored_reward = \"env\"\n{rest}"
            )
        };
        let e = parse(&nav("layout = \"attic\"\n", "")).unwrap_err();
        assert!(
            e.contains("field `env.layout`") && e.contains("rooms"),
            "{e}"
        );
        let e = parse(&nav("", "conv_layers = [[4, 80]]\n")).unwrap_err();
        assert!(e.contains("field `dqn.conv_layers`"), "{e}");
        let e =
            parse("name = \"t\"\npreset = \"paper\"\n[dqn]\nconv_layers = [[4, 8]]\n").unwrap_err();
        assert!(
            e.contains("field `dqn.conv_layers`") && e.contains("image"),
            "{e}"
        );
        let e = parse(&nav("", "[advice]\ncluster_features = [7]\n")).unwrap_err();
        assert!(
            e.contains("field `advice.cluster_features`") && e.contains("left_sensor"),
            "{e}"
        );
        assert!(parse(&nav("observation = \"sensors\"\n", "")).is_ok());
        // The preset's CartPole reward rewrite has no meaning in navigation.
        let e =
            parse("name = \"t\"\npreset = \"paper\"\n[env]\nkind = \"navigation\"\n").unwrap_err();
        assert!(
            e.contains("field `dqn.stored_reward`") && e.contains("\"env\""),
            "{e}"
        );
    }

    #[test]
    fn a_table_with_another_schedule_replaces_the_preset_one() {
        let c = parse("name = \"t\"\npreset = \"paper\"\n[epsilon]\nschedule = \"linear\"\nstart = 1.0\nend = 0.1\nsteps = 10\n").unwrap();
        assert!(matches!(
            c.epsilon,
            bpa_protocol::plan::EpsilonConfig::Linear { steps: 10, .. }
        ));
    }

    #[test]
    fn shipped_experiment_files_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                load_plan(&path).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 2);
    }
}
