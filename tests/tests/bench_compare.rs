//! `urcem bench compare` against `urcem episode`: every row of a (tiny) sweep is what `urcem episode --json` prints
//! for the same cell, and the rows file is well-formed JSON with the episode's keys plus the cell's.
//!
//! Needs the workspace binaries built in the test's profile (`scripts/test` builds them first).

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

/// target/<profile>/ of this test executable.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(|d| d.parent()).unwrap().to_path_buf()
}

fn urcem() -> PathBuf {
    let p = bin_dir().join("urcem");
    assert!(
        p.is_file(),
        "urcem is not built in {}: run `cargo build --workspace --bins` with this profile (scripts/test does)",
        bin_dir().display()
    );
    p
}

use test_support::repo;

/// The wall-clock figures of a summary: the only keys allowed to differ between two runs of one cell.
const WALL_CLOCK: [&str; 4] = [
    "planner_tick_p50_ms",
    "planner_tick_p99_ms",
    "wall_s",
    "realtime_factor",
];

fn without_wall_clock(v: &Value) -> Value {
    let mut v = v.clone();
    let o = v.as_object_mut().expect("a row is an object");
    for k in WALL_CLOCK {
        assert!(o.remove(k).is_some(), "{k} missing in {o:?}");
    }
    v
}

fn run(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(urcem())
        .args(args)
        .current_dir(repo())
        .env("RUST_LOG", "warn")
        .output()
        .expect("running urcem");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn compare_rows_equal_the_rows_of_single_episodes() {
    let out = std::env::temp_dir().join(format!("urcem-e2e-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let out_s = out.to_str().unwrap();
    // Two scenes (an MPC episode and the open-loop offline plan), two methods, two seeds, a one-cell grid; two
    // simulated seconds each.
    let (code, stdout, stderr) = run(&[
        "bench",
        "compare",
        "--scenes",
        "collision_avoidance,offline_wall",
        "--methods",
        "cem,mppi",
        "--seeds",
        "2",
        "--grid",
        "batch=200",
        "--duration",
        "2",
        "--jobs",
        "2",
        "--json",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 0, "urcem bench compare failed: {stderr}");
    let printed: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("bench compare printed no JSON ({e}): {stdout} {stderr}"));
    let text = std::fs::read_to_string(out.join("compare.json")).expect("compare.json written");
    let rows: Value = serde_json::from_str(&text).expect("compare.json is JSON");
    let rows = rows.as_array().expect("compare.json is an array of rows");
    assert_eq!(rows.len(), 2 * 2 * 2, "{text}");
    assert_eq!(&printed["rows"], &Value::Array(rows.clone()));
    assert!(
        std::fs::metadata(out.join("compare.png")).is_ok_and(|m| m.len() > 0),
        "compare.png written"
    );
    let mut cells = Vec::new();
    for row in rows {
        let scene = row["scene"].as_str().expect("scene").to_string();
        let method = row["method"].as_str().expect("method").to_string();
        let seed = row["seed"].as_u64().expect("seed");
        assert_eq!(
            row["overrides"],
            serde_json::json!({ "batch": 200 }),
            "{row}"
        );
        cells.push((scene.clone(), method.clone(), seed));
        // The same cell through `urcem episode` (with its default two rollout threads: a row does not depend on
        // the thread count).
        let (_, ep_out, ep_err) = run(&[
            "episode",
            &scene,
            "--seed",
            &seed.to_string(),
            "--method",
            &method,
            "--batch",
            "200",
            "--duration",
            "2",
            "--json",
        ]);
        let single: Value = serde_json::from_str(ep_out.trim())
            .unwrap_or_else(|e| panic!("urcem episode printed no JSON ({e}): {ep_out} {ep_err}"));
        let mut from_compare = row.clone();
        let o = from_compare.as_object_mut().unwrap();
        for k in ["scene", "method", "overrides"] {
            o.remove(k);
        }
        // The row has exactly the episode's keys besides the cell's.
        let mut keys: Vec<&String> = o.keys().collect();
        let mut single_keys: Vec<&String> = single.as_object().unwrap().keys().collect();
        keys.sort();
        single_keys.sort();
        assert_eq!(keys, single_keys, "{scene} {method} seed {seed}");
        assert_eq!(
            without_wall_clock(&from_compare),
            without_wall_clock(&single),
            "{scene} {method} seed {seed}: the compare row differs from urcem episode's"
        );
        assert!(single["planner_ticks"].as_u64().unwrap() > 0, "{single}");
    }
    cells.sort();
    let expected: Vec<(String, String, u64)> = ["collision_avoidance", "offline_wall"]
        .iter()
        .flat_map(|s| {
            ["cem", "mppi"]
                .iter()
                .flat_map(move |m| (1..=2).map(move |k| (s.to_string(), m.to_string(), k)))
        })
        .collect();
    assert_eq!(cells, expected, "one row per scene × method × seed");
    // Different seeds are different episodes.
    let ca: Vec<&Value> = rows
        .iter()
        .filter(|r| r["scene"] == "collision_avoidance" && r["method"] == "cem")
        .collect();
    assert_ne!(
        without_wall_clock(ca[0]),
        without_wall_clock(ca[1]),
        "seeds 1 and 2 gave the same episode"
    );
    let _ = std::fs::remove_dir_all(&out);
}
