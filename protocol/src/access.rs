//! Who may do what: the access rules of a secure experiment, written once, here, and turned into
//! zenoh's `access_control` config for every process and for a router (`security`).
//!
//! Each process filters what reaches it by the *sender's* identity, the common name of the
//! certificate it presented (mutual TLS gives it on both ends of every link):
//!
//! | identity | puts | answers (queryable and reply) | liveliness token |
//! |---|---|---|---|
//! | launcher | `control` | `leases` | `alive/launcher` |
//! | learner | `<run>/weights`, `<run>/train-metrics` | `<run>/weights` | `alive/learner/<shard>` |
//! | advisor | `<run>/ppr`, `<run>/advice-log`, `<run>/advisor-metrics` | `<run>/advice`, `advice-round/<shard>`, `clusters` | `alive/advisor/<shard>` |
//! | actor | `<run>/transitions`, `<run>/stats` | — | `alive/actor/<id>` |
//! | human | — | `<run>/human` | `alive/human` |
//! | router | everything: it forwards the others' traffic | | |
//!
//! Reading is open to every identity: subscribing, querying and watching tokens anywhere under
//! `bpa/`. What a process sends is never filtered on the way out (each receiver judges it), and
//! anything else, or anyone else, is denied.

use serde_json::{Value, json};

use crate::keys::{Channel, Keys, Role};

/// The identity every actor process holds (actors have no [`Role`]: each pool actor's token
/// carries its own id).
pub const ACTOR: &str = "actor";
/// The identity of an experiment's zenoh router: the launcher in `--mode router`, or `zenohd`.
pub const ROUTER: &str = "router";

/// Every identity of an experiment: one certificate and one user each.
pub const IDENTITIES: [&str; 6] = [
    Role::Launcher.name(),
    Role::Learner.name(),
    Role::Advisor.name(),
    ACTOR,
    Role::Human.name(),
    ROUTER,
];

/// What one identity may send, as key expressions valid for every experiment.
struct Grant {
    who: &'static str,
    puts: Vec<String>,
    answers: Vec<String>,
    tokens: Vec<String>,
}

/// The table of the module's doc, built from the key builder (the one place of every key).
fn grants() -> Vec<Grant> {
    let k = Keys::any_experiment();
    let run = |c: Channel| k.run_channel("*", c);
    vec![
        Grant {
            who: Role::Launcher.name(),
            puts: vec![k.control()],
            answers: vec![k.leases()],
            tokens: vec![k.alive(Role::Launcher)],
        },
        Grant {
            who: Role::Learner.name(),
            puts: vec![run(Channel::Weights), run(Channel::TrainMetrics)],
            answers: vec![run(Channel::Weights)],
            tokens: vec![k.alive_shards(Role::Learner)],
        },
        Grant {
            who: Role::Advisor.name(),
            puts: vec![
                run(Channel::Ppr),
                run(Channel::AdviceLog),
                run(Channel::AdvisorMetrics),
            ],
            answers: vec![run(Channel::Advice), k.advice_rounds(), k.clusters()],
            tokens: vec![k.alive_shards(Role::Advisor)],
        },
        Grant {
            who: ACTOR,
            puts: vec![run(Channel::Transitions), run(Channel::Stats)],
            answers: Vec::new(),
            tokens: vec![k.alive_actors()],
        },
        Grant {
            who: Role::Human.name(),
            puts: Vec::new(),
            answers: vec![run(Channel::Human)],
            tokens: vec![k.alive(Role::Human)],
        },
    ]
}

/// What every identity may do anywhere under `bpa/`: read.
const READS: [&str; 4] = [
    "declare_subscriber",
    "query",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

/// Every kind of message zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

fn rule(id: &str, messages: &[&str], flow: &str, keys: &[String]) -> Value {
    json!({
        "id": id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    })
}

/// zenoh's `access_control` section for a process of a secure experiment: default deny, the
/// grants above on what arrives, by the sender's certificate.
pub fn access_control() -> Value {
    let everything = vec![Keys::everything()];
    let mut rules = vec![
        rule("read", &READS, "ingress", &everything),
        rule("send", &ALL_MESSAGES, "egress", &everything),
        rule("forward", &ALL_MESSAGES, "ingress", &everything),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for who in IDENTITIES {
        subjects.push(json!({ "id": who, "cert_common_names": [who] }));
    }
    for g in grants() {
        let mut ids = vec!["read".to_string(), "send".to_string()];
        for (kind, messages, keys) in [
            ("puts", &["put"][..], &g.puts),
            ("answers", &["declare_queryable", "reply"][..], &g.answers),
            ("tokens", &["liveliness_token"][..], &g.tokens),
        ] {
            if !keys.is_empty() {
                let id = format!("{}-{kind}", g.who);
                rules.push(rule(&id, messages, "ingress", keys));
                ids.push(id);
            }
        }
        policies.push(json!({ "rules": ids, "subjects": [g.who] }));
    }
    policies.push(json!({ "rules": ["read", "send", "forward"], "subjects": [ROUTER] }));
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The allowed (message, key) pairs of `who` on ingress.
    fn allowed(who: &str) -> Vec<(String, String)> {
        let acl = access_control();
        let mut out = Vec::new();
        for policy in acl["policies"].as_array().unwrap() {
            if !policy["subjects"]
                .as_array()
                .unwrap()
                .iter()
                .any(|s| s == who)
            {
                continue;
            }
            for id in policy["rules"].as_array().unwrap() {
                let rule = acl["rules"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|r| &r["id"] == id)
                    .expect("a policy names a rule that exists");
                if rule["flows"][0] != "ingress" {
                    continue;
                }
                for m in rule["messages"].as_array().unwrap() {
                    for k in rule["key_exprs"].as_array().unwrap() {
                        out.push((m.as_str().unwrap().into(), k.as_str().unwrap().into()));
                    }
                }
            }
        }
        out
    }

    fn may(who: &str, message: &str, key: &str) -> bool {
        allowed(who).iter().any(|(m, k)| m == message && k == key)
    }

    #[test]
    fn each_role_sends_exactly_its_own_traffic() {
        assert!(may("learner", "put", "bpa/*/*/weights"));
        assert!(may("learner", "reply", "bpa/*/*/weights"));
        assert!(!may("actor", "put", "bpa/*/*/weights"));
        assert!(!may("actor", "reply", "bpa/*/*/advice"));
        assert!(!may("actor", "declare_queryable", "bpa/*/advice-round/*"));
        assert!(may("advisor", "declare_queryable", "bpa/*/advice-round/*"));
        assert!(may("advisor", "liveliness_token", "bpa/*/alive/advisor/*"));
        assert!(may("advisor", "put", "bpa/*/*/ppr"));
        assert!(!may("human", "put", "bpa/*/*/ppr"));
        assert!(may("launcher", "put", "bpa/*/control"));
        assert!(!may("advisor", "put", "bpa/*/control"));
        assert!(may("actor", "liveliness_token", "bpa/*/alive/actor/*"));
        assert!(!may("actor", "liveliness_token", "bpa/*/alive/learner/*"));
        assert!(may("learner", "liveliness_token", "bpa/*/alive/learner/*"));
        for who in IDENTITIES {
            assert!(may(who, "declare_subscriber", "bpa/**"), "{who} reads");
        }
        assert!(may("router", "put", "bpa/**"), "the router forwards");
        assert!(!may("learner", "put", "bpa/**"));
    }

    #[test]
    fn every_identity_is_a_subject_and_every_rule_id_is_unique() {
        let acl = access_control();
        let mut ids: Vec<&str> = acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["id"].as_str().unwrap())
            .collect();
        let n = ids.len();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), n);
        let subjects = acl["subjects"].as_array().unwrap();
        assert_eq!(subjects.len(), IDENTITIES.len());
        // zenoh parses it.
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &acl.to_string())
            .expect("zenoh takes the generated rules");
    }
}
