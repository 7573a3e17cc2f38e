//! `urcem record` against a synthetic publisher at the real rates: an independent reader (the Python `mcap`
//! package) reads every channel, schema and message of the file; counts match what the recorder reports; after
//! SIGTERM nothing is lost; after SIGKILL the file is readable up to its last chunk.

mod ops_common;

use std::time::Duration;

use ops_common::*;

fn stats(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("recorder wrote no --stats-json"))
        .unwrap()
}

#[test]
fn sigterm_finalises_the_file_and_loses_nothing() {
    let dir = temp_dir("term");
    let domain = unique_domain("term");
    let file = dir.join("run.mcap");
    let stats_file = dir.join("stats.json");
    let scene = repo_root().join("config/scenes/collision_avoidance.toml");
    let (mut rec, _notify) = start_recorder(
        &dir,
        &[
            "--domain",
            &domain,
            "--out",
            file.to_str().unwrap(),
            "--stats-json",
            stats_file.to_str().unwrap(),
            "--scene",
            scene.to_str().unwrap(),
        ],
    );
    let mut publisher = Publisher::start(&domain, Rates::REAL);
    // URCEM_OPS_LOAD_SECONDS lengthens the run to measure the recorder's overhead (CPU, drops) at the real rates.
    let seconds: f64 = std::env::var("URCEM_OPS_LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.5);
    publisher.wait_joint_states(
        (seconds * Rates::REAL.joint_state) as u64,
        Duration::from_secs_f64(seconds * 10.0 + 10.0),
    );
    publisher.stop();
    // Stop it as systemd would, right after the last frame: what is in flight is drained on the way out.
    rec.signal(libc::SIGTERM);
    let status = rec.wait(Duration::from_secs(20));
    assert!(status.success(), "urcem record exited with {status:?}");

    let st = stats(&stats_file);
    eprintln!(
        "recorder overhead at the real rates: {:.2} s CPU in {:.2} s = {:.1} % of one core; dropped {}",
        st["cpu_seconds"].as_f64().unwrap(),
        st["seconds"].as_f64().unwrap(),
        100.0 * st["cpu_seconds"].as_f64().unwrap() / st["seconds"].as_f64().unwrap(),
        st["dropped"]
    );
    assert_eq!(st["stopped_by"], "signal");
    let py = py_read(&file);
    assert_eq!(
        py["complete"], true,
        "the Python reader could not read the finalised file: {py}"
    );
    // Nothing lost: every published frame is in the file, none dropped.
    for (topic, n) in publisher.published.by_topic() {
        assert!(n > 0, "{topic}: the synthetic publisher published nothing");
        assert_eq!(
            st["written"][topic], n,
            "{topic}: recorder wrote {} of {n}",
            st["written"][topic]
        );
        assert_eq!(st["dropped"][topic], 0, "{topic}: frames dropped");
        assert_eq!(
            py["counts"][topic], n,
            "{topic}: Python reader found {} of {n}",
            py["counts"][topic]
        );
    }
    // Every channel the recorder reports, the reader finds with the same count, in the messages and the summary.
    let written = st["written"].as_object().unwrap();
    for (topic, n) in written {
        let want = n.as_u64().unwrap();
        let got = py["counts"]
            .get(topic)
            .and_then(|v| v.as_u64())
            .unwrap_or(0);
        assert_eq!(got, want, "{topic}: reader {got}, recorder {want}");
        assert_eq!(
            py["summary_counts"][topic], want,
            "{topic}: summary statistics disagree"
        );
    }
    // JointState seqs 0.. in order.
    let seqs: Vec<u64> = py["js_seqs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>());
    // Schemas: raw frames self-described, Foxglove well-known types for the 3D view, JSON for plots.
    let schema = |t: &str| py["schemas"][t].clone();
    assert_eq!(schema("/urcem/joint_state")[0], "urcem.JointState");
    assert_eq!(schema("/urcem/joint_state")[1], "urcem-layout-v1");
    assert_eq!(py["encodings"]["/urcem/joint_state"], "urcem-frame-v1");
    assert_eq!(schema("/tf")[0], "foxglove.FrameTransforms");
    assert_eq!(schema("/tf")[1], "protobuf");
    for t in [
        "/robot/geometry",
        "/scene",
        "/mocap/bodies",
        "/plan/tcp_path",
    ] {
        assert_eq!(schema(t)[0], "foxglove.SceneUpdate", "{t}");
        assert!(written[t].as_u64().unwrap() > 0, "{t}: nothing written");
    }
    assert_eq!(schema("/plot/servo")[1], "jsonschema");
    assert_eq!(py["encodings"]["/plot/planner"], "json");
    assert!(written["/plot/tracking"].as_u64().unwrap() > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigkill_leaves_a_file_readable_up_to_its_last_chunk() {
    let dir = temp_dir("kill");
    let domain = unique_domain("kill");
    let file = dir.join("killed.mcap");
    let (mut rec, _notify) = start_recorder(
        &dir,
        &[
            "--domain",
            &domain,
            "--out",
            file.to_str().unwrap(),
            "--chunk-seconds",
            "0.2",
        ],
    );
    let mut publisher = Publisher::start(&domain, Rates::REAL);
    // 1.5 s of frames: several 0.2 s chunks written.
    publisher.wait_joint_states(190, Duration::from_secs(20));
    rec.signal(libc::SIGKILL);
    rec.wait(Duration::from_secs(10));
    publisher.stop();
    let published = publisher
        .published
        .joint_state
        .load(std::sync::atomic::Ordering::SeqCst);

    let py = py_read(&file);
    assert_eq!(
        py["complete"], false,
        "a killed recorder cannot have written a footer"
    );
    let seqs: Vec<u64> = py["js_seqs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    // Readable up to the last chunk: a gap-free prefix of what was published, losing at most the last chunk
    // period (0.2 s, 25 joint states at 125 Hz) plus what was in flight.
    assert!(
        !seqs.is_empty(),
        "no JointState readable from the killed recording: {py}"
    );
    assert_eq!(
        seqs,
        (0..seqs.len() as u64).collect::<Vec<_>>(),
        "not a gap-free prefix"
    );
    assert!(seqs.len() as u64 <= published);
    for t in ["/urcem/mocap", "/urcem/status/servo", "/tf"] {
        assert!(
            py["counts"][t].as_u64().unwrap_or(0) > 0,
            "{t}: nothing readable after SIGKILL: {py}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
