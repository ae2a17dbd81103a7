//! k-means SSE for k = 1..9 on the CartPole fixture states agrees with scikit-learn's within 1 %.

use std::path::PathBuf;

use bpa_advisor::kmeans::elbow;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures")
        .join(name)
}

#[test]
fn elbow_matches_scikit_learn_within_one_percent() {
    let text = std::fs::read_to_string(fixture("cartpole_states_5k.csv")).expect("fixture states");
    let states: Vec<f64> = text
        .lines()
        .skip(1)
        .flat_map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>().expect("a number"))
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(states.len(), 5000 * 4);
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("cartpole_states_5k.sklearn_elbow.json")).unwrap(),
    )
    .unwrap();
    let expected: Vec<f64> = reference["sse"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (curve, _) = elbow(&states, 4, 9, 0).unwrap();
    for (k, (ours, theirs)) in curve.sse.iter().zip(&expected).enumerate() {
        let rel = (ours - theirs).abs() / theirs;
        eprintln!(
            "k = {}: ours {ours:.2}, scikit-learn {theirs:.2}, {:.3} %",
            k + 1,
            100.0 * rel
        );
        assert!(rel <= 0.01, "k = {}: {ours} vs {theirs}", k + 1);
    }
    assert_eq!(curve.knee, 3);
}
