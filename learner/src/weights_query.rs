//! The answer to an actor's weights query: the run's latest encoded weights, or none yet.

use std::collections::BTreeMap;
use std::sync::Mutex;

use zenoh::Wait;
use zenoh::query::Query;

use bpa_protocol::Keys;
use bpa_protocol::rejects::{Reason, Rejects};

/// Answers a weights query with the run's latest weights (`latest`, by the run's position in the
/// plan). Until its worker has encoded the run's first weights there is nothing to send: the
/// query is dropped unanswered, so the actor's `get` ends with no reply and it asks again. (An
/// empty reply reached the actor as a message shorter than the envelope, counted as rejected.)
pub(crate) fn answer(
    query: &Query,
    keys: &Keys,
    index_of: &BTreeMap<&str, usize>,
    latest: &[Mutex<Vec<u8>>],
    rejects: &mut Rejects,
) {
    let key = query.key_expr().as_str().to_string();
    let Some(&i) = keys.run_of(&key).and_then(|r| index_of.get(r)) else {
        rejects.reject("weights-query", &key, Reason::UnknownRun, &"no such run");
        return;
    };
    let message = match latest[i].lock() {
        Ok(m) if !m.is_empty() => m.clone(),
        _ => return,
    };
    if let Err(e) = query.reply(query.key_expr().clone(), message).wait() {
        tracing::warn!("replying to a weights query on {key}: {e}");
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use zenoh::handlers::{FifoChannel, FifoChannelHandler};

    use bpa_protocol::keys::Channel;
    use bpa_protocol::session::loopback_pair;

    use super::*;

    /// What an actor's `get` on `key` receives while the learner answers one query from
    /// `latest`: the payload of every reply.
    fn ask(
        actor: &zenoh::Session,
        queryable: &zenoh::query::Queryable<FifoChannelHandler<Query>>,
        keys: &Keys,
        key: &str,
        latest: &[Mutex<Vec<u8>>],
    ) -> Vec<Vec<u8>> {
        let replies = actor
            .get(key)
            .timeout(Duration::from_secs(10))
            .wait()
            .unwrap();
        let query = queryable
            .recv_timeout(Duration::from_secs(10))
            .unwrap()
            .expect("the query reaches the learner");
        let index_of = BTreeMap::from([("cartpole-s0", 0)]);
        let mut rejects = Rejects::default();
        answer(&query, keys, &index_of, latest, &mut rejects);
        drop(query);
        assert_eq!(rejects.total(), 0);
        let mut got = Vec::new();
        while let Ok(reply) = replies.recv() {
            got.push(reply.result().unwrap().payload().to_bytes().to_vec());
        }
        got
    }

    #[test]
    fn a_query_before_the_first_weights_gets_no_reply_and_one_after_gets_them() {
        let (learner, actor) = loopback_pair().unwrap();
        let keys = Keys::new("weights-query").unwrap();
        let key = keys.run_channel("cartpole-s0", Channel::Weights);
        let latest = [Mutex::new(Vec::new())];
        let queryable = learner
            .declare_queryable(&key)
            .with(FifoChannel::new(4))
            .wait()
            .unwrap();
        // A token declared after the queryable reaches the actor after it, over the same link.
        let token = format!("{key}/ready");
        let _token = learner.liveliness().declare_token(&token).wait().unwrap();
        let ready = std::time::Instant::now() + Duration::from_secs(10);
        loop {
            let seen = actor.liveliness().get(&token).wait().unwrap();
            if seen.recv().is_ok() {
                break;
            }
            assert!(std::time::Instant::now() < ready, "the sessions never met");
            std::thread::sleep(Duration::from_millis(20));
        }

        let started = std::time::Instant::now();
        assert_eq!(
            ask(&actor, &queryable, &keys, &key, &latest),
            Vec::<Vec<u8>>::new()
        );
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "the unanswered query ends when it is dropped, not at its timeout"
        );
        *latest[0].lock().unwrap() = b"BP-weights".to_vec();
        assert_eq!(
            ask(&actor, &queryable, &keys, &key, &latest),
            vec![b"BP-weights".to_vec()]
        );
    }
}
