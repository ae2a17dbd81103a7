//! `bpa elbow` on the fixture states: JSON output, the knee, and the two plots.

use bpa_tests as common;

use common::*;

#[test]
fn elbow_prints_json_with_the_knee_and_writes_plots() {
    let dir = scratch("elbow");
    let states = repo_root().join("tests/fixtures/cartpole_states_5k.csv");
    let output = bpa()
        .arg("elbow")
        .arg("--states")
        .arg(&states)
        .arg("--json")
        .arg("--plot")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(v["k"], serde_json::json!([1, 2, 3, 4, 5, 6, 7, 8, 9]));
    assert_eq!(v["knee"], 3);
    let sse: Vec<f64> = v["sse"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_f64().unwrap())
        .collect();
    assert!(
        sse.windows(2).all(|w| w[1] < w[0]),
        "SSE falls with k: {sse:?}"
    );
    for png in ["elbow.png", "clusters.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
}

#[test]
fn elbow_names_the_bad_line_of_a_bad_csv() {
    let dir = scratch("elbow-bad");
    let file = dir.join("bad.csv");
    std::fs::write(&file, "a,b\n1,2\n3,oops\n").unwrap();
    let output = bpa()
        .arg("elbow")
        .arg("--states")
        .arg(&file)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains("bad.csv:3") && err.contains("oops"), "{err}");
}
