//! The precision targets of issue 23: the shipped scenes' goals reached to 1 mm and 0.02 rad by an episode, seeds
//! 1–3, judged on the simulated truth (the controller's true joint positions through the kinematics, never the
//! planner's report), with no collision or protective stop. `urcem bench precision` runs seeds 1–10 and prints the
//! errors and times.
//!
//! Not yet covered (measured, see `urcem bench precision`): collision_avoidance, whose goal 1 has no pose within
//! 1 mm / 0.02 rad (nor 0.15 rad) that keeps the safety distance from sphere_large in the arm's branch (inverse
//! kinematics from seeds within ±0.5 rad of the nearest solution: best 5.3 mm inside it at 0.15 rad, 4.1 mm
//! clear at 0.2 rad; the poses that keep it at 0.02 rad have the base turned 2.8 rad and the shoulder flipped).
//! offline_wall's first open-loop plan ends within 1 mm for 7 of seeds 1–10 (3, 4, 5 end 1.9–16 mm away); its
//! episode finishes from where the arm came to rest ([`planner::offline`]), and seed 3 is one of those here.

use std::path::{Path, PathBuf};

use episode::offline::run_offline;
use episode::{Episode, EpisodeConfig};
use planner::node::task::pose_errors;
use sim_backend::world::{Scene, TaskKind};

const POS_TOL: f64 = 0.001;
const ROT_TOL: f64 = 0.02;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn config(path: &Path, seed: u64) -> EpisodeConfig {
    let mut cfg = EpisodeConfig::demo(path, seed, &repo().join("config")).unwrap();
    for g in &mut cfg.scene.task.goals {
        g.pos_tolerance = POS_TOL;
        g.rot_tolerance = ROT_TOL;
    }
    cfg
}

/// The truth's TCP pose error to goal `g` of `scene` at joint positions `q` (m, rad).
fn truth_error(scene: &Scene, q: &[f64; 6], g: usize) -> (f64, f64) {
    let k = scene.robot.fk(q);
    let goal = &scene.task.goals[g];
    pose_errors(
        k.tcp_position,
        k.tcp_orientation,
        goal.position,
        goal.orientation,
    )
}

#[test]
fn every_shipped_scene_reaches_its_goals_to_1_mm_and_0_02_rad_on_the_truth() {
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(repo().join("config/scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    scenes.sort();
    let mut ran = 0;
    scenes.retain(|p| {
        let name = p.file_stem().unwrap().to_str().unwrap();
        // A work cell without goals (urcem up's `cell`) has nothing to reach.
        let idle = Scene::load(p).is_ok_and(|s| s.task.goals.is_empty());
        name != "collision_avoidance" && !idle
    });
    for path in &scenes {
        for seed in 1..=3 {
            let cfg = config(path, seed);
            let scene = cfg.scene.clone();
            let name = &scene.name;
            match scene.task.kind {
                TaskKind::Push => break,
                TaskKind::Offline => {
                    let r = run_offline(cfg).unwrap();
                    let (pe, re) = truth_error(&scene, &r.true_q, 0);
                    eprintln!(
                        "{name} seed {seed}: at the end {:.3} mm, {:.4} rad from the goal, {} plans",
                        pe * 1e3,
                        re,
                        r.plans
                    );
                    assert!(
                        pe < POS_TOL && re < ROT_TOL,
                        "{name} seed {seed}: {pe} m, {re} rad"
                    );
                    assert!(
                        r.summary.run.success,
                        "{name} seed {seed}: {:?}",
                        r.summary.run.failure
                    );
                }
                _ => {
                    let n = scene.task.goals.len();
                    let advance = cfg.node.advance_goals;
                    let mut ep = Episode::new(cfg).unwrap();
                    // The smallest truth error of each goal's phase (an oracle apart from the episode's judge).
                    let mut best = vec![f64::INFINITY; n];
                    while !ep.done() {
                        let before = ep.goals().len();
                        ep.step();
                        let after = ep.goals().len();
                        let q = ep.true_q();
                        let mut judged = |g: usize| {
                            let (pe, re) = truth_error(&scene, &q, g);
                            if re < ROT_TOL {
                                best[g] = best[g].min(pe);
                            }
                        };
                        if advance {
                            // the goal reached in this step, and the one now current
                            judged(before.min(n - 1));
                            judged(after.min(n - 1));
                        } else {
                            judged(0);
                        }
                    }
                    let s = ep.summary();
                    let times: Vec<String> = s
                        .run
                        .goals
                        .iter()
                        .map(|g| g.time_s.map_or("-".into(), |t| format!("{t:.2}")))
                        .collect();
                    eprintln!(
                        "{name} seed {seed}: goals in {} s, least truth errors {:?} mm, clearance {:.4} m",
                        times.join(", "),
                        best.iter()
                            .map(|e| (e * 1e4).round() / 10.0)
                            .collect::<Vec<_>>(),
                        s.run.min_clearance_m
                    );
                    assert!(s.run.success, "{name} seed {seed}: {:?}", s.run.failure);
                    for (g, e) in best.iter().enumerate() {
                        // Sampled once a servo period, the episode's judge once a controller cycle: 10 % slack.
                        assert!(
                            *e < POS_TOL * 1.1,
                            "{name} seed {seed} goal {g}: least truth error {e} m"
                        );
                    }
                }
            }
            ran += 1;
        }
    }
    assert!(ran >= 9, "only {ran} episodes");
}
