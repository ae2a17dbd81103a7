//! The launcher's side of the actor pool: which actor holds which run under which lease. A run
//! is free until an actor of the pool claims it (`LeaseRequest`); the lease ends when that
//! actor's liveliness token goes, and the run then rolls back to its checkpoint and is free again
//! under the next lease. Runs of the actor processes the launcher starts itself (a fixed
//! `--index/--of` assignment) are never offered.

use anyhow::Result;
use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::sample::{Sample, SampleKind};

use bpa_protocol::inbox::TOKEN_GRACE;
use bpa_protocol::messages::{LeaseGrant, LeaseRequest, LeasedRun};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, encode};

/// The launcher's lease desk on zenoh: the queryable actors ask, the pool's tokens it watches.
pub struct Pool {
    /// Which actor holds each run, and under which lease.
    pub book: LeaseBook,
    keys: Keys,
    requests: zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>,
    tokens: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    /// Pool actors whose token went, and when (they count as gone after `TOKEN_GRACE`).
    lost: std::collections::BTreeMap<String, std::time::Instant>,
}

impl Pool {
    /// Declares the `leases` queryable and the watch on the pool's tokens; `fixed[i]`: run i is
    /// never offered.
    pub fn declare(session: &zenoh::Session, keys: &Keys, fixed: &[bool]) -> Result<Self> {
        let requests = session
            .declare_queryable(keys.leases())
            .with(FifoChannel::new(64))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the lease queryable: {e}"))?;
        let tokens = session
            .liveliness()
            .declare_subscriber(keys.alive_actors())
            .history(true)
            .with(FifoChannel::new(256))
            .wait()
            .map_err(|e| anyhow::anyhow!("watching the actor pool: {e}"))?;
        Ok(Pool {
            book: LeaseBook::new(fixed),
            keys: keys.clone(),
            requests,
            tokens,
            lost: Default::default(),
        })
    }

    /// Answers the lease requests that came in (`done[i]`: run i has all its episodes).
    pub fn answer(&mut self, done: &[bool], rejects: &mut Rejects) {
        while let Ok(Some(query)) = self.requests.try_recv() {
            let key = query.key_expr().as_str().to_string();
            let Some(payload) = query.payload() else {
                rejects.reject(
                    "leases",
                    &key,
                    Reason::Empty,
                    &"a request without a payload",
                );
                continue;
            };
            let request = match bpa_protocol::decode::<LeaseRequest>(&payload.to_bytes()) {
                Ok(r) => r,
                Err(e) => {
                    rejects.reject("leases", &key, Reason::Decode(e.label()), &e);
                    continue;
                }
            };
            if self.keys.alive_actor(&request.actor).is_err() {
                rejects.reject(
                    "leases",
                    &key,
                    Reason::Refused,
                    &"an actor id that is not one key chunk",
                );
                continue;
            }
            let grant = self.book.claim(&request.actor, request.max_runs, done);
            if !grant.runs.is_empty() {
                tracing::info!(actor = %request.actor, runs = ?grant.runs, "leased");
            }
            match encode(&grant) {
                Ok(bytes) => {
                    if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
                        tracing::warn!("answering a lease request: {e}");
                    }
                }
                Err(e) => rejects.reject("leases", &key, Reason::Encode, &e),
            }
        }
    }

    /// Ids of pool actors whose liveliness token has been gone for [`TOKEN_GRACE`] (one that
    /// comes back before is not gone), each once.
    pub fn gone(&mut self, rejects: &mut Rejects) -> Vec<String> {
        while let Ok(Some(sample)) = self.tokens.try_recv() {
            let Some(id) = self.keys.actor_of(sample.key_expr().as_str()) else {
                rejects.reject(
                    "alive",
                    sample.key_expr().as_str(),
                    Reason::UnknownRun,
                    &"not a pool actor's token",
                );
                continue;
            };
            match sample.kind() {
                SampleKind::Delete => {
                    self.lost
                        .entry(id.to_string())
                        .or_insert_with(std::time::Instant::now);
                }
                SampleKind::Put => {
                    self.lost.remove(id);
                }
            }
        }
        let gone: Vec<String> = self
            .lost
            .iter()
            .filter(|(_, at)| at.elapsed() > TOKEN_GRACE)
            .map(|(id, _)| id.clone())
            .collect();
        for id in &gone {
            self.lost.remove(id);
        }
        gone
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Holder {
    Free,
    /// An actor process of the launcher (fixed assignment).
    Fixed,
    /// An actor of the pool, by id.
    Pool(String),
}

/// Each run's holder and current lease.
#[derive(Debug)]
pub struct LeaseBook {
    holders: Vec<Holder>,
    leases: Vec<u32>,
}

impl LeaseBook {
    /// `fixed[i]`: run i is played by an actor process the launcher started.
    pub fn new(fixed: &[bool]) -> Self {
        LeaseBook {
            holders: fixed
                .iter()
                .map(|&f| if f { Holder::Fixed } else { Holder::Free })
                .collect(),
            leases: vec![0; fixed.len()],
        }
    }

    /// The lease whose messages count for run `i`.
    pub fn lease(&self, i: usize) -> u32 {
        self.leases.get(i).copied().unwrap_or(0)
    }

    /// Grants `actor` up to `max_runs` runs that are not done (`done[i]`): first those it holds
    /// already (an actor asks only when it plays nothing, so a grant whose reply it never got is
    /// granted again), then free ones spread over the grid (neighbours in the grid are alike in
    /// cost, so that no actor gets all the slow runs).
    pub fn claim(&mut self, actor: &str, max_runs: u32, done: &[bool]) -> LeaseGrant {
        let want = max_runs.max(1) as usize;
        let open = |i: usize| !done.get(i).copied().unwrap_or(true);
        let mine = Holder::Pool(actor.to_string());
        let mut runs: Vec<usize> = (0..self.holders.len())
            .filter(|&i| self.holders[i] == mine && open(i))
            .take(want)
            .collect();
        let free: Vec<usize> = (0..self.holders.len())
            .filter(|&i| self.holders[i] == Holder::Free && open(i))
            .collect();
        let more = want.saturating_sub(runs.len()).min(free.len());
        runs.extend((0..more).map(|j| free[j * free.len() / more]));
        for &i in &runs {
            self.holders[i] = mine.clone();
        }
        LeaseGrant {
            runs: runs
                .into_iter()
                .map(|i| LeasedRun {
                    run: i as u32,
                    lease: self.leases[i],
                })
                .collect(),
            finished: done.iter().all(|&d| d),
        }
    }

    /// `actor` went away: the runs it held that are not done, each freed under a new lease
    /// (returned with it).
    pub fn release(&mut self, actor: &str, done: &[bool]) -> Vec<(usize, u32)> {
        let mut freed = Vec::new();
        for (i, holder) in self.holders.iter_mut().enumerate() {
            if *holder == Holder::Pool(actor.to_string()) {
                *holder = Holder::Free;
                if !done.get(i).copied().unwrap_or(true) {
                    self.leases[i] += 1;
                    freed.push((i, self.leases[i]));
                }
            }
        }
        freed
    }

    /// Run `i` of the pool moves on to a new lease (returned) and is free: its learner shard
    /// was restarted, and what its actor still sends under the old lease must not count.
    pub fn renew(&mut self, i: usize) -> u32 {
        if let Some(holder) = self.holders.get_mut(i)
            && *holder != Holder::Fixed
        {
            *holder = Holder::Free;
            self.leases[i] += 1;
        }
        self.lease(i)
    }

    /// Every run of the pool moves on to a new lease (a restart of every process: what pool
    /// actors still send of before it must not count); they claim again. Fixed runs keep theirs:
    /// their actors were stopped and are started afresh.
    pub fn renew_all(&mut self, fixed: &[bool]) {
        for (i, holder) in self.holders.iter_mut().enumerate() {
            if fixed.get(i).copied().unwrap_or(false) {
                continue;
            }
            *holder = Holder::Free;
            self.leases[i] += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_go_to_the_first_askers_and_come_back_under_a_new_lease_when_they_leave() {
        let mut book = LeaseBook::new(&[false, false, true]);
        let done = [false, false, false];
        let a = book.claim("a", 1, &done);
        assert_eq!(a.runs, vec![LeasedRun { run: 0, lease: 0 }]);
        assert_eq!(
            book.claim("a", 1, &done).runs,
            a.runs,
            "a grant whose reply was lost is granted again"
        );
        let b = book.claim("b", 5, &done);
        assert_eq!(
            b.runs,
            vec![LeasedRun { run: 1, lease: 0 }],
            "run 2 is fixed"
        );
        assert!(book.claim("c", 5, &done).runs.is_empty());
        assert_eq!(book.release("a", &done), vec![(0, 1)]);
        assert_eq!(book.lease(0), 1);
        let c = book.claim("c", 5, &done);
        assert_eq!(c.runs, vec![LeasedRun { run: 0, lease: 1 }]);
        assert!(!c.finished);
        assert!(
            book.release("b", &[true, true, true]).is_empty(),
            "a done run stays done"
        );
        assert!(book.claim("d", 5, &[true, true, true]).finished);
        assert_eq!(book.renew(1), 1, "a renewed run has a new lease");
        assert_eq!(
            book.claim("e", 5, &done).runs,
            vec![LeasedRun { run: 1, lease: 1 }]
        );
        assert_eq!(book.renew(2), 0, "a fixed run keeps its lease");
    }

    #[test]
    fn a_share_of_the_runs_is_spread_over_the_grid() {
        let mut book = LeaseBook::new(&[false; 15]);
        let done = [false; 15];
        let runs = |g: LeaseGrant| g.runs.iter().map(|r| r.run).collect::<Vec<_>>();
        assert_eq!(runs(book.claim("a", 4, &done)), vec![0, 3, 7, 11]);
        assert_eq!(runs(book.claim("b", 4, &done)), vec![1, 4, 8, 12]);
        assert_eq!(runs(book.claim("c", 4, &done)), vec![2, 5, 9, 13]);
        assert_eq!(runs(book.claim("d", 4, &done)), vec![6, 10, 14]);
    }
}
