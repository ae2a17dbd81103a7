//! The advisor's per-query work, without networking: for each state of an advice query, the
//! oracle's action, the advisor's answer (the simulated profile's, or a person's through the
//! human node), the state's cluster and, for persistent runs, the run's shared PPR entry. One
//! table per run, shared by every actor of the run.
//!
//! A query is answered in two halves: [`AdvisorCore::judge`] (clusters and oracle actions;
//! changes nothing) and [`AdvisorCore::settle`] (with what was advised: the run's steps, its
//! PPR lookups and stores). A simulated run does both at once ([`AdvisorCore::answer`]); a
//! human run settles when its person answers, and not at all while they are away.

use std::collections::BTreeMap;

use bpa_protocol::messages::{
    Advice, AdviceQuery, AdviceReply, AdvisorMetrics, ClusterModel, PprEntry, PprReuse, PprUpdate,
    f32_blob, f32s_of,
};
use bpa_protocol::rng::{Rng, SeedStream, derive_seed};

use crate::kmeans::Clusters;
use crate::oracle::{Oracle, OracleError};
use crate::ppr::{Entry, PprTable};
use crate::profile::Profile;

/// Which action a persistent run stores when advice is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    /// The advice the agent got (the paper's text; our default).
    Given,
    /// The oracle's action even when the advice was wrong (the authors' code).
    Oracle,
}

/// What the advisor knows of one state of a query before anyone advises on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Judged {
    /// The environment's index within the asking actor.
    pub env: u32,
    /// The state's cluster.
    pub cluster: usize,
    /// The oracle's action.
    pub oracle: usize,
}

/// One advised run.
pub struct RunAdvisor {
    /// The simulated advisor; `None`: a person advises the run.
    profile: Option<Profile>,
    /// `Some` for persistent runs.
    ppr: Option<PprTable>,
    stored: Stored,
    rng: Rng,
    /// The run's step counter: one per state it asked about.
    steps: u64,
    /// `[grid] clusters`: the k of the model this run's states are placed with (`None`: the
    /// experiment's own, `advice.clusters`).
    k: Option<u32>,
}

impl RunAdvisor {
    /// `profile`: `None` for a human-advised run.
    pub fn new(
        profile: Option<Profile>,
        ppr: Option<PprTable>,
        stored: Stored,
        run_seed: u64,
    ) -> Self {
        RunAdvisor {
            profile,
            ppr,
            stored,
            rng: Rng::new(derive_seed(run_seed, SeedStream::Advisor, 0)),
            steps: 0,
            k: None,
        }
    }

    /// Places this run's states with the model of `k` clusters (`[grid] clusters`).
    pub fn on_clusters(mut self, k: Option<u32>) -> Self {
        self.k = k;
        self
    }

    /// The run's PPR table (persistent runs).
    pub fn ppr(&self) -> Option<&PprTable> {
        self.ppr.as_ref()
    }

    /// What TensorBoard shows of the run (`advice/…`): the states answered, and its PPR
    /// table's entries, all of them and those still above 0 at the run's step.
    pub fn metrics(&self, run: u32) -> AdvisorMetrics {
        let (entries, live) = self.ppr.as_ref().map_or((0, 0), |t| {
            let now = self.steps.saturating_sub(1);
            let live = t
                .entries()
                .iter()
                .filter(|(_, e)| t.probability(e, now) > 0.0)
                .count();
            (t.len(), live)
        });
        AdvisorMetrics {
            run,
            answers: self.steps,
            ppr_entries: u32::try_from(entries).unwrap_or(u32::MAX),
            ppr_live: u32::try_from(live).unwrap_or(u32::MAX),
        }
    }

    /// What a checkpoint keeps: the generator, the step counter and the PPR entries.
    pub fn state(&self) -> RunAdvisorState {
        RunAdvisorState {
            rng: self.rng.clone(),
            steps: self.steps,
            ppr: self.ppr.as_ref().map(PprTable::entries),
        }
    }

    /// The state a new run starts from (its seed's generator, no steps, an empty table).
    pub fn fresh_state(&self, run_seed: u64) -> RunAdvisorState {
        RunAdvisorState {
            rng: Rng::new(derive_seed(run_seed, SeedStream::Advisor, 0)),
            steps: 0,
            ppr: self.ppr.as_ref().map(|_| Vec::new()),
        }
    }

    /// Takes up a checkpoint's state; an error when it is of another kind of run.
    pub fn restore(&mut self, state: RunAdvisorState) -> Result<(), OtherKindOfRun> {
        match (&mut self.ppr, state.ppr) {
            (Some(table), Some(entries)) => table.restore(entries),
            (None, None) => {}
            (Some(_), None) => return Err(OtherKindOfRun { with_table: false }),
            (None, Some(_)) => return Err(OtherKindOfRun { with_table: true }),
        }
        self.rng = state.rng;
        self.steps = state.steps;
        Ok(())
    }
}

/// One advised run as a checkpoint holds it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunAdvisorState {
    /// The simulated advisor's generator.
    pub rng: Rng,
    /// The run's steps answered (the PPR clock).
    pub steps: u64,
    /// The PPR table's entries (persistent runs).
    pub ppr: Option<Vec<(usize, Entry)>>,
}

/// The advisor's work without zenoh: clusters, oracle, and each run's advisor.
pub struct AdvisorCore {
    obs_dim: usize,
    actions: usize,
    /// The values of a state k-means works on.
    features: Vec<usize>,
    clusters: Clusters,
    /// `[grid] clusters`: a model per k (0: the elbow's knee) for the runs that name one.
    grid_models: BTreeMap<u32, Clusters>,
    oracle: Oracle,
    runs: BTreeMap<u32, RunAdvisor>,
    /// Table changes of the last answered query, for [`AdvisorCore::take_ppr_update`].
    changes: Option<PprUpdate>,
}

impl AdvisorCore {
    /// A core for views of `obs_dim` values and `actions` actions, no run served yet.
    pub fn new(obs_dim: usize, actions: usize, clusters: Clusters, oracle: Oracle) -> Self {
        AdvisorCore {
            obs_dim,
            actions,
            features: (0..obs_dim).collect(),
            clusters,
            grid_models: BTreeMap::new(),
            oracle,
            runs: BTreeMap::new(),
            changes: None,
        }
    }

    /// The model of `k` clusters, for runs that name it (`RunAdvisor::on_clusters`).
    pub fn with_model(mut self, k: u32, clusters: Clusters) -> Self {
        self.grid_models.insert(k, clusters);
        self
    }

    /// The model a run's states are placed with.
    fn model_of(&self, run: &RunAdvisor) -> &Clusters {
        run.k
            .and_then(|k| self.grid_models.get(&k))
            .unwrap_or(&self.clusters)
    }

    /// Clusters on these values of a state only (indices below `obs_dim`).
    pub fn with_features(mut self, features: Vec<usize>) -> Self {
        self.features = features;
        self
    }

    /// Serves `run` with `advisor`.
    pub fn serve(&mut self, run: u32, advisor: RunAdvisor) {
        self.runs.insert(run, advisor);
    }

    /// Keeps only the runs `shard` serves (an advisor shard, [`bpa_protocol::shards`]).
    pub fn keep_shard(&mut self, shard: bpa_protocol::shards::Shard) {
        self.runs.retain(|&run, _| shard.owns(run));
    }

    /// Whether `run` is served here.
    pub fn serves(&self, run: u32) -> bool {
        self.runs.contains_key(&run)
    }

    /// The advisor of `run`.
    pub fn run(&self, run: u32) -> Option<&RunAdvisor> {
        self.runs.get(&run)
    }

    /// The advisor of `run`, to change.
    pub fn run_mut(&mut self, run: u32) -> Option<&mut RunAdvisor> {
        self.runs.get_mut(&run)
    }

    /// Every run served here, by index.
    pub fn runs(&self) -> impl Iterator<Item = (u32, &RunAdvisor)> {
        self.runs.iter().map(|(&run, advisor)| (run, advisor))
    }

    /// The fitted clusters.
    pub fn clusters(&self) -> &Clusters {
        &self.clusters
    }

    /// The k-means model as actors receive it: the experiment's own, or with `k` the grid's
    /// model of `k` clusters (`None` when there is no such model).
    pub fn cluster_model(&self, k: Option<u32>) -> Option<ClusterModel> {
        let clusters = match k {
            None => &self.clusters,
            Some(k) => self.grid_models.get(&k)?,
        };
        let flat: Vec<f32> = clusters
            .centroids
            .iter()
            .flatten()
            .map(|&v| v as f32)
            .collect();
        Some(ClusterModel {
            obs_dim: self.obs_dim as u32,
            features: self.features.iter().map(|&i| i as u32).collect(),
            centroids: f32_blob(&flat),
        })
    }

    /// The PPR entries the last answered query stored (persistent runs), to publish.
    pub fn take_ppr_update(&mut self) -> Option<PprUpdate> {
        self.changes.take()
    }

    /// Actions of the environment.
    pub fn actions(&self) -> usize {
        self.actions
    }

    /// Whether a person advises `run`.
    pub fn is_human(&self, run: u32) -> bool {
        self.runs.get(&run).is_some_and(|r| r.profile.is_none())
    }

    /// Each state's cluster and oracle action; an error says why the query is refused. Changes
    /// nothing.
    pub fn judge(&self, query: &AdviceQuery) -> Result<Vec<Judged>, QueryError> {
        let d = self.obs_dim;
        if query.obs_dim as usize != d {
            return Err(QueryError::ObsDim {
                got: query.obs_dim,
                want: d,
            });
        }
        let states = f32s_of(&query.states).ok_or(QueryError::StatesBlob)?;
        if states.len() != query.envs.len() * d {
            return Err(QueryError::Count {
                values: states.len(),
                states: query.envs.len(),
                dim: d,
            });
        }
        if let Some((index, &value)) = states.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(QueryError::NonFinite { index, value });
        }
        let Some(run) = self.runs.get(&query.run) else {
            return Err(QueryError::NotServed(query.run));
        };
        let model = self.model_of(run);
        states
            .chunks_exact(d.max(1))
            .zip(&query.envs)
            .map(|(s, &env)| {
                let state: Vec<f64> = s.iter().map(|&v| f64::from(v)).collect();
                let oracle = self.oracle.action(&state)?;
                let projected: Vec<f64> = self.features.iter().map(|&f| state[f]).collect();
                Ok(Judged {
                    env,
                    cluster: model.assign(&projected),
                    oracle,
                })
            })
            .collect()
    }

    /// Answers one query of a simulated run; an error says why the query is refused (nothing
    /// changes then).
    pub fn answer(&mut self, query: &AdviceQuery) -> Result<AdviceReply, QueryError> {
        let judged = self.judge(query)?;
        let actions = self.actions;
        let run = self
            .runs
            .get_mut(&query.run)
            .ok_or(QueryError::NotServed(query.run))?;
        let profile = run.profile.ok_or(QueryError::Human(query.run))?;
        let given: Vec<Option<usize>> = judged
            .iter()
            .map(|j| profile.advise(&mut run.rng, j.oracle, actions))
            .collect();
        Ok(self.settle(query.run, &judged, &given))
    }

    /// Books what was advised on judged states (`given[i]` for `judged[i]`): counts the run's
    /// steps, looks up and stores its PPR entries, and returns the reply. An unknown run gets
    /// an empty reply.
    pub fn settle(
        &mut self,
        run_index: u32,
        judged: &[Judged],
        given: &[Option<usize>],
    ) -> AdviceReply {
        let mut advice = Vec::with_capacity(judged.len());
        let mut stored = Vec::new();
        let Some(run) = self.runs.get_mut(&run_index) else {
            return AdviceReply {
                run: run_index,
                advice,
                held: false,
            };
        };
        for (j, &given) in judged.iter().zip(given) {
            let step = run.steps;
            run.steps += 1;
            let mut reuse = None;
            if let Some(table) = &mut run.ppr {
                reuse = table.lookup(j.cluster, step).map(|(a, p)| PprReuse {
                    action: a as u8,
                    probability: p as f32,
                });
                if let Some(a) = given {
                    let action = if run.stored == Stored::Given {
                        a
                    } else {
                        j.oracle
                    };
                    table.store(j.cluster, action, step);
                    if !stored.contains(&j.cluster) {
                        stored.push(j.cluster);
                    }
                }
            }
            advice.push(Advice {
                env: j.env,
                action: given.map(|a| a as u8),
                cluster: j.cluster as u32,
                reuse,
            });
        }
        // What the table holds now for the clusters this query stored, at its last step.
        let last = run.steps.saturating_sub(1);
        self.changes = run
            .ppr
            .as_ref()
            .filter(|_| !stored.is_empty())
            .map(|table| PprUpdate {
                run: run_index,
                step: last,
                entries: stored
                    .iter()
                    .filter_map(|&c| {
                        let e = table.entry(c)?;
                        Some(PprEntry {
                            cluster: c as u32,
                            action: e.action as u8,
                            probability: table.probability(e, last) as f32,
                        })
                    })
                    .collect(),
            });
        AdviceReply {
            run: run_index,
            advice,
            held: false,
        }
    }
}

/// Why an advice query is refused (nothing changes then).
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// States of another size than the advisor's view.
    #[error("obs_dim {got} but the advisor's environment has {want}")]
    ObsDim {
        /// The query's.
        got: u32,
        /// The advisor's.
        want: usize,
    },
    /// A states blob that is not whole f32 values.
    #[error("states blob is not f32s")]
    StatesBlob,
    /// Another number of values than the states the query names.
    #[error("{values} values for {states} states of {dim}")]
    Count {
        /// Values in the blob.
        values: usize,
        /// States the query names.
        states: usize,
        /// Values a state has.
        dim: usize,
    },
    /// A value that is NaN or infinite.
    #[error("states[{index}] is {value}, not a number the oracle can judge")]
    NonFinite {
        /// Where in the blob.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A run this advisor does not serve.
    #[error("run {0} is not served here")]
    NotServed(u32),
    /// A person's run, which the simulated advisor does not answer.
    #[error("run {0} is advised by a person")]
    Human(u32),
    /// The oracle could not judge a state.
    #[error("the oracle: {0}")]
    Oracle(#[from] OracleError),
}

/// A run advisor's checkpoint of another kind of run: with a PPR table where the run keeps
/// none, or the other way round.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("saved for a run {} a PPR table", if *with_table { "with" } else { "without" })]
pub struct OtherKindOfRun {
    /// Whether the checkpoint has a table.
    pub with_table: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpa_protocol::messages::f32_blob;

    fn core() -> AdvisorCore {
        // Two clusters: pole leaning left, pole leaning right.
        let clusters = Clusters {
            dim: 4,
            centroids: vec![vec![0.0, 0.0, -0.1, 0.0], vec![0.0, 0.0, 0.1, 0.0]],
            sse: 0.0,
        };
        let mut core = AdvisorCore::new(
            4,
            2,
            clusters,
            crate::oracle::Oracle::Expert(Box::new(bpa_envs::expert::CartPoleExpert)),
        );
        let optimistic = Profile::named("optimistic").unwrap();
        core.serve(
            0,
            RunAdvisor::new(
                Some(optimistic),
                Some(PprTable::new(0.8, 0.05)),
                Stored::Given,
                1,
            ),
        );
        core.serve(
            1,
            RunAdvisor::new(
                Some(optimistic),
                Some(PprTable::new(0.8, 0.05)),
                Stored::Given,
                2,
            ),
        );
        core.serve(2, RunAdvisor::new(Some(optimistic), None, Stored::Given, 3));
        core
    }

    fn query(run: u32, actor: u32, theta: f32) -> AdviceQuery {
        AdviceQuery {
            run,
            actor,
            envs: vec![0],
            obs_dim: 4,
            states: f32_blob(&[0.0, 0.0, theta, 0.0]),
            steps: vec![0],
            episodes: vec![0],
            lease: 0,
            shown: None,
        }
    }

    #[test]
    fn a_run_of_a_cluster_axis_places_its_states_with_its_own_model() {
        // The grid's k = 3: far left, upright, far right.
        let three = Clusters {
            dim: 4,
            centroids: vec![
                vec![0.0, 0.0, -0.2, 0.0],
                vec![0.0, 0.0, 0.0, 0.0],
                vec![0.0, 0.0, 0.2, 0.0],
            ],
            sse: 0.0,
        };
        let mut core = core().with_model(3, three);
        let optimistic = Profile::named("optimistic").unwrap();
        let table = Some(PprTable::new(0.8, 0.05));
        core.serve(
            3,
            RunAdvisor::new(Some(optimistic), table, Stored::Given, 4).on_clusters(Some(3)),
        );
        let cluster =
            |core: &AdvisorCore, run| core.judge(&query(run, 0, 0.19)).unwrap()[0].cluster;
        assert_eq!(cluster(&core, 0), 1, "the experiment's two clusters");
        assert_eq!(cluster(&core, 3), 2, "the grid's three");
        let model = core.cluster_model(Some(3)).unwrap();
        assert_eq!(f32s_of(&model.centroids).unwrap().len(), 12);
        assert_eq!(
            core.cluster_model(None).map(|m| m.centroids.len()),
            Some(32)
        );
        assert!(core.cluster_model(Some(5)).is_none(), "no model of 5");
    }

    #[test]
    fn advice_given_to_one_actor_is_reused_by_another_of_the_same_run_only() {
        let mut core = core();
        let first = core.answer(&query(0, 0, 0.09)).unwrap().advice[0];
        assert_eq!(
            first.action,
            Some(1),
            "the expert pushes right when the pole leans right"
        );
        assert_eq!(first.reuse, None, "nothing stored yet");
        // Actor 1 of the same run, a nearby state in the same cluster, one step later.
        let second = core.answer(&query(0, 1, 0.12)).unwrap().advice[0];
        assert_eq!(second.cluster, first.cluster);
        let reuse = second.reuse.expect("run 0's table holds actor 0's advice");
        assert_eq!(reuse.action, 1);
        assert!(
            (reuse.probability - 0.75).abs() < 1e-6,
            "0.8 minus one step of decay"
        );
        // Another run never sees it; a non-persistent run keeps nothing.
        assert_eq!(
            core.answer(&query(1, 0, 0.12)).unwrap().advice[0].reuse,
            None
        );
        core.answer(&query(2, 0, 0.12)).unwrap();
        assert_eq!(
            core.answer(&query(2, 0, 0.12)).unwrap().advice[0].reuse,
            None
        );
        assert!(core.run(2).unwrap().ppr().is_none());
    }

    #[test]
    fn each_stored_advice_comes_out_as_a_ppr_update_of_its_run() {
        let mut core = core();
        core.answer(&query(0, 0, 0.09)).unwrap();
        let update = core.take_ppr_update().expect("run 0 is persistent");
        assert_eq!(update.run, 0);
        assert_eq!(update.step, 0);
        assert_eq!(update.entries.len(), 1);
        assert_eq!(update.entries[0].action, 1);
        assert!((update.entries[0].probability - 0.8).abs() < 1e-6);
        assert_eq!(core.take_ppr_update(), None, "taken once");
        // Two states of one query in the same cluster: one entry, as the table holds it.
        let mut q = query(0, 0, 0.1);
        q.envs = vec![0, 1];
        q.states = f32_blob(&[0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.11, 0.0]);
        core.answer(&q).unwrap();
        let update = core.take_ppr_update().unwrap();
        assert_eq!((update.step, update.entries.len()), (2, 1));
        assert!(
            (update.entries[0].probability - 0.8).abs() < 1e-6,
            "stored on step 2"
        );
        core.answer(&query(2, 0, 0.1)).unwrap();
        assert_eq!(
            core.take_ppr_update(),
            None,
            "a non-persistent run has no table"
        );
        let model = core.cluster_model(None).unwrap();
        assert_eq!(model.obs_dim, 4);
        assert_eq!(model.features, vec![0, 1, 2, 3]);
        assert_eq!(
            bpa_protocol::messages::f32s_of(&model.centroids).unwrap(),
            vec![0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.1, 0.0]
        );
    }

    #[test]
    fn malformed_queries_are_refused_and_change_nothing() {
        let mut core = core();
        let mut q = query(0, 0, 0.1);
        q.obs_dim = 3;
        assert!(core.answer(&q).is_err());
        let mut q = query(0, 0, 0.1);
        q.envs = vec![0, 1];
        assert!(core.answer(&q).is_err());
        assert!(core.answer(&query(9, 0, 0.1)).is_err());
        let err = core.answer(&query(0, 0, f32::NAN)).unwrap_err().to_string();
        assert!(err.contains("is NaN"), "{err}");
        assert!(core.run(0).unwrap().ppr().unwrap().is_empty());
    }
}
