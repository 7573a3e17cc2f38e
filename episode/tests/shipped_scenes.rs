//! Every shipped scenario keeps the safety distance on the real meshes: an episode of each (`config/scenes/*.toml`
//! but the offline task, which is one open-loop plan) never brings the truth's mesh clearance (UR's official
//! collision hulls plus the tool's shapes, vs the scene's obstacles) below `[collision] safety_distance` minus the
//! servo's tracking error, and never protective-stops.

use std::path::{Path, PathBuf};

use episode::{Episode, EpisodeConfig};
use sim_backend::world::{Scene, TaskKind};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The lever arm bounding how far a joint error moves any point of the arm and tool: the UR5e's reach (0.85 m)
/// plus the Hand-E's length, rounded up, m.
const LEVER_M: f64 = 1.05;

#[test]
fn every_shipped_scenario_keeps_the_safety_distance_on_the_meshes_without_a_protective_stop() {
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(repo().join("config/scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    scenes.sort();
    let mut ran = 0;
    for path in &scenes {
        let scene = Scene::load(path).unwrap();
        if scene.task.kind == TaskKind::Offline {
            continue;
        }
        let safety = scene.collision.safety_distance;
        let cfg = EpisodeConfig::demo(path, 1, &repo().join("config")).unwrap();
        let s = Episode::new(cfg).unwrap().run();
        // Tracking tolerance: every joint's worst tracking error, each moving a point by at most LEVER_M.
        let tolerance = 6.0 * s.run.max_tracking_err_rad * LEVER_M;
        eprintln!(
            "{}: mesh clearance {:.4} m, self {:.4} m, safety {safety} m, tolerance {tolerance:.5} m, stops {}",
            scene.name, s.run.min_clearance_m, s.run.min_self_clearance_m, s.run.protective_stops
        );
        assert_eq!(
            s.run.protective_stops, 0,
            "{}: protective stops {:?}",
            scene.name, s.run.protective_stop_causes
        );
        assert_eq!(s.run.collisions, 0, "{}", scene.name);
        assert!(
            s.run.min_clearance_m >= safety - tolerance,
            "{}: mesh clearance {} m below the safety distance {safety} m minus the tracking tolerance {tolerance} m",
            scene.name,
            s.run.min_clearance_m
        );
        ran += 1;
    }
    assert!(ran >= 4, "only {ran} scenarios");
}
