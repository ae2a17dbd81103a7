//! An actor's replica of one persistent run's PPR table, fed by the advisor's `PprUpdate`s, and
//! the advisor's cluster model to place states with. While the advisor answers, its reply's
//! reuse entry is what counts; the replica is what a persistent agent falls back on when no reply
//! comes (the advisor is slow, gone, or being replaced), so kept advice outlives the advisor.

use std::collections::BTreeMap;

use bpa_protocol::messages::{ClusterModel, PprReuse, PprUpdate, f32s_of};

/// Probabilities travel as f32: below this an entry is gone (as 0.8 - 16 × 0.05 is in the
/// advisor's f64 table).
const F32_ROUNDING: f64 = 1e-6;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry {
    action: u8,
    /// Reuse probability when it arrived.
    probability: f64,
    /// This replica's step count when it arrived.
    at: u64,
}

/// An actor's copy of one persistent run's PPR table, with the advisor's cluster model.
#[derive(Debug, Clone)]
pub struct PprReplica {
    decay: f64,
    /// `k × features.len()`, row by row; empty until the model arrives.
    centroids: Vec<f32>,
    /// Values of the advisor's view the clusters use.
    features: Vec<usize>,
    /// Values in the advisor's view of a state.
    dim: usize,
    entries: BTreeMap<u32, Entry>,
    /// Steps of the run's streams in this process, the clock decay runs on.
    steps: u64,
}

impl PprReplica {
    /// An empty replica for views of `dim` values, decaying by `decay` a step.
    pub fn new(dim: usize, decay: f64) -> Self {
        PprReplica {
            decay,
            centroids: Vec::new(),
            features: Vec::new(),
            dim,
            entries: BTreeMap::new(),
            steps: 0,
        }
    }

    /// Takes the advisor's cluster model; refuses one for another view or a ragged one.
    pub fn set_model(&mut self, model: &ClusterModel) -> Result<(), ReplicaError> {
        let values = f32s_of(&model.centroids).ok_or(ReplicaError::CentroidsBlob)?;
        if model.obs_dim as usize != self.dim {
            return Err(ReplicaError::ObsDim {
                got: model.obs_dim,
                want: self.dim,
            });
        }
        let features: Vec<usize> = model.features.iter().map(|&f| f as usize).collect();
        if features.is_empty() || features.iter().any(|&f| f >= self.dim) {
            return Err(ReplicaError::Features {
                features,
                dim: self.dim,
            });
        }
        if values.is_empty() || values.len() % features.len() != 0 {
            return Err(ReplicaError::Ragged {
                values: values.len(),
                features: features.len(),
            });
        }
        self.centroids = values;
        self.features = features;
        Ok(())
    }

    /// Whether the cluster model has arrived.
    pub fn has_model(&self) -> bool {
        !self.centroids.is_empty()
    }

    /// Applies the advisor's changes (entries stored since the last update).
    pub fn apply(&mut self, update: &PprUpdate) {
        for e in &update.entries {
            self.entries.insert(
                e.cluster,
                Entry {
                    action: e.action,
                    probability: f64::from(e.probability),
                    at: self.steps,
                },
            );
        }
    }

    /// Keeps `action` for `cluster` with `probability`, as of now: what the advisor stored when
    /// it gave this process's stream that advice (a reuse-first run learns its own entries from
    /// its replies, in order, so that a sync run is reproducible).
    pub fn remember(&mut self, cluster: u32, action: u8, probability: f64) {
        self.entries.insert(
            cluster,
            Entry {
                action,
                probability,
                at: self.steps,
            },
        );
    }

    /// One step of the run went by.
    pub fn tick(&mut self) {
        self.steps += 1;
    }

    /// Clusters with an entry.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no cluster has an entry.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    fn cluster_of(&self, obs: &[f32]) -> Option<u32> {
        if !self.has_model() || obs.len() != self.dim {
            return None;
        }
        let mut best = (0u32, f32::INFINITY);
        for (i, c) in self.centroids.chunks_exact(self.features.len()).enumerate() {
            let d: f32 = c
                .iter()
                .zip(&self.features)
                .map(|(a, &f)| (a - obs[f]) * (a - obs[f]))
                .sum();
            if d < best.1 {
                best = (i as u32, d);
            }
        }
        Some(best.0)
    }

    /// The kept advice for the cluster of `obs` and its probability now, if any is left.
    pub fn reuse_for(&self, obs: &[f32]) -> Option<PprReuse> {
        let entry = self.entries.get(&self.cluster_of(obs)?)?;
        let age = self.steps.saturating_sub(entry.at) as f64;
        let p = entry.probability - self.decay * age;
        (p > F32_ROUNDING).then_some(PprReuse {
            action: entry.action,
            probability: p as f32,
        })
    }
}

/// What a reuse-first stream takes instead of asking: the entry `replica` keeps for `obs`, when
/// its probability now is at least `min`.
pub fn first_reuse(replica: &PprReplica, obs: &[f32], min: f64) -> Option<PprReuse> {
    replica
        .reuse_for(obs)
        .filter(|r| f64::from(r.probability) >= min)
}

/// Applies a PPR update that arrived on the key of run `key_run` to that run's replica. An update
/// that names another run is refused (nothing changes), as is one for a run without a replica.
pub fn apply_to_run(
    replicas: &mut std::collections::BTreeMap<u32, PprReplica>,
    key_run: u32,
    update: &PprUpdate,
) -> Result<(), ReplicaError> {
    if update.run != key_run {
        return Err(ReplicaError::OtherRun {
            said: update.run,
            key: key_run,
        });
    }
    let replica = replicas
        .get_mut(&key_run)
        .ok_or(ReplicaError::NoReplica(key_run))?;
    replica.apply(update);
    Ok(())
}

/// A cluster model or a PPR update the replica refuses (nothing changes).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplicaError {
    /// Centroids whose blob is not whole f32 values.
    #[error("centroids blob is not f32s")]
    CentroidsBlob,
    /// A model of another advisor view.
    #[error("obs_dim {got} but this run's advisor view has {want}")]
    ObsDim {
        /// The model's.
        got: u32,
        /// The run's.
        want: usize,
    },
    /// Features that are not indices into the view.
    #[error("features {features:?} are not indices into {dim} values")]
    Features {
        /// The model's features.
        features: Vec<usize>,
        /// Values in the view.
        dim: usize,
    },
    /// Centroid values that are not whole centroids.
    #[error("{values} values are not whole centroids of {features}")]
    Ragged {
        /// Values received.
        values: usize,
        /// Features a centroid has.
        features: usize,
    },
    /// An update that names another run than its key.
    #[error("message says run {said} on run {key}'s key")]
    OtherRun {
        /// The run the message names.
        said: u32,
        /// The run of its key.
        key: u32,
    },
    /// An update for a run this process keeps no replica of.
    #[error("run {0} keeps no PPR replica here")]
    NoReplica(u32),
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpa_protocol::messages::{PprEntry, f32_blob};

    fn replica() -> PprReplica {
        let mut r = PprReplica::new(2, 0.05);
        r.set_model(&ClusterModel {
            obs_dim: 2,
            features: vec![0, 1],
            centroids: f32_blob(&[-1.0, 0.0, 1.0, 0.0]),
        })
        .unwrap();
        r
    }

    #[test]
    fn a_remembered_entry_is_taken_first_until_it_decays_below_the_threshold() {
        let mut r = replica();
        let (right, left) = ([0.9f32, 0.1], [-0.9f32, 0.0]);
        assert_eq!(first_reuse(&r, &right, 0.5), None, "no entry: ask");
        r.remember(1, 1, 0.8);
        // 0.8 − 0.05 × age ≥ 0.5 for ages 0 to 6 (f32 rounding aside).
        for age in 0..=5 {
            let taken = first_reuse(&r, &right, 0.5).expect("strong enough: no query");
            assert_eq!(taken.action, 1, "age {age}");
            assert_eq!(first_reuse(&r, &left, 0.5), None, "another cluster: ask");
            r.tick();
        }
        r.tick();
        r.tick();
        assert_eq!(first_reuse(&r, &right, 0.5), None, "0.4 < 0.5: ask");
        assert!(r.reuse_for(&right).is_some(), "still kept for exploration");
        r.remember(1, 0, 0.8);
        assert_eq!(
            first_reuse(&r, &right, 0.5).unwrap().action,
            0,
            "new advice"
        );
        assert_eq!(
            first_reuse(&r, &right, 0.9),
            None,
            "above the fresh 0.8: ask"
        );
    }

    #[test]
    fn kept_advice_is_found_by_cluster_and_decays_with_the_runs_steps() {
        let mut r = replica();
        assert_eq!(r.reuse_for(&[0.9, 0.1]), None, "nothing kept yet");
        r.apply(&PprUpdate {
            run: 0,
            step: 7,
            entries: vec![PprEntry {
                cluster: 1,
                action: 0,
                probability: 0.8,
            }],
        });
        let now = r.reuse_for(&[0.9, 0.1]).unwrap();
        assert_eq!(now.action, 0);
        assert!((now.probability - 0.8).abs() < 1e-6);
        assert_eq!(
            r.reuse_for(&[-0.9, 0.0]),
            None,
            "the other cluster holds nothing"
        );
        for _ in 0..4 {
            r.tick();
        }
        assert!((r.reuse_for(&[0.9, 0.1]).unwrap().probability - 0.6).abs() < 1e-6);
        for _ in 0..12 {
            r.tick();
        }
        assert_eq!(
            r.reuse_for(&[0.9, 0.1]),
            None,
            "decayed to 0 after 16 steps"
        );
    }

    #[test]
    fn a_model_of_the_wrong_shape_is_refused_and_the_old_one_kept() {
        let mut r = replica();
        let bad = ClusterModel {
            obs_dim: 3,
            features: vec![0, 1],
            centroids: f32_blob(&[0.0; 6]),
        };
        assert!(
            r.set_model(&bad)
                .unwrap_err()
                .to_string()
                .contains("obs_dim 3")
        );
        let ragged = ClusterModel {
            obs_dim: 2,
            features: vec![0, 1],
            centroids: f32_blob(&[0.0; 3]),
        };
        assert!(r.set_model(&ragged).is_err());
        let outside = ClusterModel {
            obs_dim: 2,
            features: vec![0, 2],
            centroids: f32_blob(&[0.0; 4]),
        };
        assert!(
            r.set_model(&outside)
                .unwrap_err()
                .to_string()
                .contains("features")
        );
        assert_eq!(r.cluster_of(&[0.9, 0.0]), Some(1));
    }

    #[test]
    fn an_update_naming_another_run_than_its_key_is_refused_and_changes_nothing() {
        let mut replicas = std::collections::BTreeMap::from([(0, replica()), (1, replica())]);
        let update = |run| PprUpdate {
            run,
            step: 0,
            entries: vec![PprEntry {
                cluster: 1,
                action: 1,
                probability: 0.8,
            }],
        };
        let err = apply_to_run(&mut replicas, 0, &update(1))
            .unwrap_err()
            .to_string();
        assert!(err.contains("run 1 on run 0"), "{err}");
        assert!(
            replicas.values().all(PprReplica::is_empty),
            "neither table changed"
        );
        assert!(
            apply_to_run(&mut replicas, 2, &update(2)).is_err(),
            "no replica of run 2"
        );
        apply_to_run(&mut replicas, 1, &update(1)).unwrap();
        assert_eq!((replicas[&0].len(), replicas[&1].len()), (0, 1));
    }
}
