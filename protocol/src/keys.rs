//! Every key expression of BPA is built here, and only here.
//!
//! | key | who puts / declares | what |
//! |---|---|---|
//! | `bpa/<exp>/<run>/transitions` | actor | [`TransitionBatch`](crate::messages::TransitionBatch) |
//! | `bpa/<exp>/<run>/weights` | learner (put, and a queryable for the latest) | [`PolicyWeights`](crate::messages::PolicyWeights) |
//! | `bpa/<exp>/<run>/stats` | actor | [`EpisodeStats`](crate::messages::EpisodeStats) |
//! | `bpa/<exp>/<run>/advice` | advisor service (queryable) | [`AdviceQuery`](crate::messages::AdviceQuery) → [`AdviceReply`](crate::messages::AdviceReply) |
//! | `bpa/<exp>/<run>/ppr` | advisor service | [`PprUpdate`](crate::messages::PprUpdate) |
//! | `bpa/<exp>/<run>/human` | human node (queryable) | [`HumanQuery`](crate::messages::HumanQuery) → [`HumanAnswer`](crate::messages::HumanAnswer) |
//! | `bpa/<exp>/<run>/advice-log` | advisor service (human runs) | [`AdviceRecord`](crate::messages::AdviceRecord) |
//! | `bpa/<exp>/<run>/train-metrics` | learner (`[results] tensorboard`) | [`TrainMetrics`](crate::messages::TrainMetrics) |
//! | `bpa/<exp>/<run>/advisor-metrics` | advisor service (`[results] tensorboard`) | [`AdvisorMetrics`](crate::messages::AdvisorMetrics) |
//! | `bpa/<exp>/control` | launcher | [`Control`](crate::messages::Control) |
//! | `bpa/<exp>/advice-round/<shard>` | advisor shard (queryable) | [`AdviceRound`](crate::messages::AdviceRound) → [`AdviceRoundReply`](crate::messages::AdviceRoundReply) |
//! | `bpa/<exp>/clusters` | advisor shard 0 (queryable) | [`ClusterModel`](crate::messages::ClusterModel) |
//! | `bpa/<exp>/leases` | launcher (queryable) | [`LeaseRequest`](crate::messages::LeaseRequest) → [`LeaseGrant`](crate::messages::LeaseGrant) |
//! | `bpa/<exp>/alive/<role>` | launcher, human node (liveliness token) | presence |
//! | `bpa/<exp>/alive/<role>/<shard>` | learner and advisor shards (liveliness token) | presence |
//! | `bpa/<exp>/alive/actor/<id>` | actor of the pool (liveliness token) | its leases |

/// The per-run channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Transition batches, actor → learner.
    Transitions,
    /// Policy weights, learner → actors.
    Weights,
    /// Episode stats, actor → launcher.
    Stats,
    /// A run's advice queries (human runs), actor → advisor.
    Advice,
    /// PPR table updates, advisor → actors.
    Ppr,
    /// The advisor asks the human node about a step of a human run.
    Human,
    /// The advisor records what the person advised, for `advice.csv`.
    AdviceLog,
    /// The learner's training scalars for TensorBoard, learner → launcher.
    TrainMetrics,
    /// The advisor's scalars of a run for TensorBoard, advisor → launcher.
    AdvisorMetrics,
}

impl Channel {
    /// Every channel.
    pub const ALL: [Channel; 9] = [
        Channel::Transitions,
        Channel::Weights,
        Channel::Stats,
        Channel::Advice,
        Channel::Ppr,
        Channel::Human,
        Channel::AdviceLog,
        Channel::TrainMetrics,
        Channel::AdvisorMetrics,
    ];

    /// The channel's key chunk.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Transitions => "transitions",
            Channel::Weights => "weights",
            Channel::Stats => "stats",
            Channel::Advice => "advice",
            Channel::Ppr => "ppr",
            Channel::Human => "human",
            Channel::AdviceLog => "advice-log",
            Channel::TrainMetrics => "train-metrics",
            Channel::AdvisorMetrics => "advisor-metrics",
        }
    }
}

const ROOT: &str = "bpa";

/// The parameter of a clusters query that names its k.
pub const CLUSTERS_K: &str = "k";

/// A name that cannot stand as one chunk of a key expression and of a file name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` must be non-empty and use only letters, digits, `-`, `_` and `.` (not first)")]
pub struct BadChunk(pub String);

/// Checks that `chunk` can stand as one chunk of a key expression and of a file name.
pub fn check_chunk(chunk: &str) -> Result<(), BadChunk> {
    let ok = !chunk.is_empty()
        && chunk
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
        && !chunk.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(BadChunk(chunk.to_string()))
    }
}

/// The processes that announce themselves with a liveliness token (`alive/<role>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `bpa run`.
    Launcher,
    /// The learner.
    Learner,
    /// The advisor service.
    Advisor,
    /// The human advisor node (`bpa human`).
    Human,
}

impl Role {
    /// The role's key chunk and access identity.
    pub const fn name(self) -> &'static str {
        match self {
            Role::Launcher => "launcher",
            Role::Learner => "learner",
            Role::Advisor => "advisor",
            Role::Human => "human",
        }
    }
}

/// Key builder for one experiment.
#[derive(Debug, Clone)]
pub struct Keys {
    experiment: String,
}

impl Keys {
    /// The keys of `experiment`, whose name must be one key chunk.
    pub fn new(experiment: &str) -> Result<Self, BadChunk> {
        check_chunk(experiment)?;
        Ok(Keys {
            experiment: experiment.to_string(),
        })
    }

    /// The keys of every experiment (`*` in place of its name), for the access rules.
    pub fn any_experiment() -> Self {
        Keys {
            experiment: "*".to_string(),
        }
    }

    /// `bpa/**`: every key of every experiment.
    pub fn everything() -> String {
        format!("{ROOT}/**")
    }

    /// The experiment's name.
    pub fn experiment(&self) -> &str {
        &self.experiment
    }

    /// `bpa/<exp>/<run>/<channel>`
    pub fn run_channel(&self, run: &str, channel: Channel) -> String {
        format!("{ROOT}/{}/{run}/{}", self.experiment, channel.name())
    }

    /// `bpa/<exp>/*/<channel>`: the channel of every run.
    pub fn all_runs(&self, channel: Channel) -> String {
        format!("{ROOT}/{}/*/{}", self.experiment, channel.name())
    }

    /// `bpa/<exp>/advice-round/<shard>`: advisor shard `shard`'s queryable for advice rounds
    /// (every simulated advised run of an actor process that the shard serves, in one query).
    pub fn advice_round(&self, shard: u32) -> String {
        format!("{ROOT}/{}/advice-round/{shard}", self.experiment)
    }

    /// `bpa/<exp>/advice-round/*`: every advisor shard's round queryable.
    pub fn advice_rounds(&self) -> String {
        format!("{ROOT}/{}/advice-round/*", self.experiment)
    }

    /// `bpa/<exp>/control`
    pub fn control(&self) -> String {
        format!("{ROOT}/{}/control", self.experiment)
    }

    /// `bpa/<exp>/clusters`: the advisor's k-means model (a queryable).
    pub fn clusters(&self) -> String {
        format!("{ROOT}/{}/clusters", self.experiment)
    }

    /// `bpa/<exp>/clusters?k=<k>`: the selector of the model for runs of `k` clusters (0: the
    /// elbow's knee), for an experiment whose grid has a `clusters` axis.
    pub fn clusters_with(&self, k: u32) -> String {
        format!("{}?{CLUSTERS_K}={k}", self.clusters())
    }

    /// `bpa/<exp>/alive/<role>`: the liveliness token of one process.
    pub fn alive(&self, role: Role) -> String {
        format!("{ROOT}/{}/alive/{}", self.experiment, role.name())
    }

    /// `bpa/<exp>/alive/<role>/<shard>`: the liveliness token of one shard of a sharded role
    /// (the learner, the advisor: [`crate::shards`]).
    pub fn alive_shard(&self, role: Role, shard: u32) -> String {
        format!("{}/{shard}", self.alive(role))
    }

    /// `bpa/<exp>/alive/<role>/*`: every shard's token.
    pub fn alive_shards(&self, role: Role) -> String {
        format!("{}/*", self.alive(role))
    }

    /// The shard in a token key of [`Keys::alive_shard`].
    pub fn shard_of_token(&self, role: Role, key: &str) -> Option<u32> {
        key.strip_prefix(&self.alive(role))?
            .strip_prefix('/')?
            .parse()
            .ok()
    }

    /// `bpa/<exp>/leases`: the launcher's queryable that hands runs to joining actors.
    pub fn leases(&self) -> String {
        format!("{ROOT}/{}/leases", self.experiment)
    }

    /// `bpa/<exp>/alive/actor/<id>`: the liveliness token of an actor of the pool; its leases
    /// end when it goes. An error when `id` is not one key chunk.
    pub fn alive_actor(&self, id: &str) -> Result<String, BadChunk> {
        check_chunk(id)?;
        Ok(format!("{ROOT}/{}/alive/actor/{id}", self.experiment))
    }

    /// `bpa/<exp>/alive/actor/*`: every pool actor's token.
    pub fn alive_actors(&self) -> String {
        format!("{ROOT}/{}/alive/actor/*", self.experiment)
    }

    /// The actor id of a pool actor's token key, if `key` is one.
    pub fn actor_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        key.strip_prefix(ROOT)?
            .strip_prefix('/')?
            .strip_prefix(self.experiment.as_str())?
            .strip_prefix("/alive/actor/")
            .filter(|id| !id.contains('/'))
    }

    /// The run chunk of a per-run key of this experiment, if `key` is one.
    pub fn run_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
        let rest = rest
            .strip_prefix(self.experiment.as_str())?
            .strip_prefix('/')?;
        let (run, channel) = rest.split_once('/')?;
        Channel::ALL
            .iter()
            .any(|c| c.name() == channel)
            .then_some(run)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_documented_scheme() {
        let k = Keys::new("smoke").unwrap();
        assert_eq!(
            k.run_channel("cartpole-baseline-none-s0", Channel::Weights),
            "bpa/smoke/cartpole-baseline-none-s0/weights"
        );
        assert_eq!(k.all_runs(Channel::Transitions), "bpa/smoke/*/transitions");
        assert_eq!(k.control(), "bpa/smoke/control");
        assert_eq!(k.clusters(), "bpa/smoke/clusters");
        assert_eq!(k.alive(Role::Learner), "bpa/smoke/alive/learner");
        assert_eq!(k.alive_shard(Role::Learner, 1), "bpa/smoke/alive/learner/1");
        assert_eq!(
            k.shard_of_token(Role::Learner, &k.alive_shard(Role::Learner, 3)),
            Some(3)
        );
        assert_eq!(
            k.shard_of_token(Role::Learner, &k.alive(Role::Learner)),
            None
        );
        assert_eq!(k.run_of("bpa/smoke/r1/stats"), Some("r1"));
        assert_eq!(k.run_of("bpa/other/r1/stats"), None);
        assert_eq!(k.run_of("bpa/smoke/r1/nonsense"), None);
    }

    #[test]
    fn chunks_with_key_syntax_are_refused() {
        for bad in ["", "a/b", "a*", "$x", "a b", ".hidden", "a?"] {
            assert!(check_chunk(bad).is_err(), "{bad}");
        }
        assert!(check_chunk("cartpole-paper_v1.2").is_ok());
    }
}
