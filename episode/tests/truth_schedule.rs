//! The truth by conservative advancement (the episode's default) changes nothing an episode reports about contact
//! and clearance: the episode's collisions, protective stops, minimum mesh, self and pushable clearances, the parts
//! at them, its goals and failure equal those of the truth evaluated exactly at every controller cycle, on every
//! shipped scene (`config/scenes/*.toml` but the offline task, which is one open-loop plan).
//!
//! The suite runs every scene at seed 1, push (the arm touches a body: negative distances) and moving_obstacle
//! (scripted motion) at seeds 2 and 3; every scene at seeds 1–5 (70 episodes, about 4 minutes on two loaded cores) is the ignored test
//! (`cargo nextest run -p episode --run-ignored ignored-only -E 'test(every_seed)'`).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use episode::{Episode, EpisodeConfig, RunSummary, TruthSchedule};
use sim_backend::world::{Scene, TaskKind};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// What the truth decides in a summary (everything but wall-clock figures).
fn verdict(s: &RunSummary) -> String {
    format!(
        "collisions {} stops {} {:?} | mesh {:?} at {:?} {:?} | self {:?} at {:?} | pushable {:?} | goals {:?} | \
         failure {:?} | frames {} | {:?} s",
        s.collisions,
        s.protective_stops,
        s.protective_stop_causes,
        s.min_clearance_m,
        s.min_clearance_part,
        s.min_clearance_body,
        s.min_self_clearance_m,
        s.min_self_clearance_parts,
        s.min_pushable_clearance_m,
        s.goals,
        s.failure,
        s.truth_frames,
        s.duration_s,
    )
}

fn scenes() -> Vec<PathBuf> {
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(repo().join("config/scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    scenes.sort();
    scenes.retain(|p| Scene::load(p).unwrap().task.kind != TaskKind::Offline);
    assert!(scenes.len() >= 6, "only {} scenes", scenes.len());
    scenes
}

#[test]
fn conservative_advancement_gives_every_cycle_truths_collisions_and_minimum_clearances_on_every_scene()
 {
    let mut jobs: Vec<(PathBuf, u64)> = scenes().into_iter().map(|p| (p, 1)).collect();
    let push = repo().join("config/scenes/push.toml");
    let moving = repo().join("config/scenes/moving_obstacle.toml");
    assert!(jobs.iter().any(|j| j.0 == push) && jobs.iter().any(|j| j.0 == moving));
    jobs.extend([
        (push.clone(), 2),
        (push, 3),
        (moving.clone(), 2),
        (moving, 3),
    ]);
    compare(&jobs);
}

#[test]
#[ignore = "70 episodes, about 4 minutes on two loaded cores: run it explicitly"]
fn conservative_advancement_gives_every_cycle_truths_verdicts_on_every_scene_and_every_seed() {
    let jobs: Vec<(PathBuf, u64)> = scenes()
        .iter()
        .flat_map(|p| (1..=5).map(move |seed| (p.clone(), seed)))
        .collect();
    compare(&jobs);
}

/// Runs every (scene, seed) of `jobs` with both schedules and asserts their verdicts are equal.
fn compare(jobs: &[(PathBuf, u64)]) {
    // Two workers, one rollout thread each (an episode is the same for any thread count).
    let next = Mutex::new(0usize);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let i = {
                        let mut n = next.lock().unwrap();
                        *n += 1;
                        *n - 1
                    };
                    let Some((path, seed)) = jobs.get(i) else {
                        break;
                    };
                    let run = |truth| {
                        let mut cfg =
                            EpisodeConfig::demo(path, *seed, &repo().join("config")).unwrap();
                        cfg.threads = 1;
                        cfg.truth = truth;
                        let mut ep = Episode::new(cfg).unwrap();
                        let s = ep.run();
                        (verdict(&s.run), ep.truth_counts().exact_fraction())
                    };
                    let (every, _) = run(TruthSchedule::EveryCycle);
                    let (fast, exact) = run(TruthSchedule::Conservative);
                    results.lock().unwrap().push((
                        path.file_stem().unwrap().to_string_lossy().to_string(),
                        *seed,
                        every,
                        fast,
                        exact,
                    ));
                }
            });
        }
    });
    let results = results.into_inner().unwrap();
    assert_eq!(results.len(), jobs.len());
    for (scene, seed, every, fast, exact) in &results {
        eprintln!("{scene} seed {seed}: {:.0}% exact; {every}", 100.0 * exact);
        assert_eq!(fast, every, "{scene} seed {seed}");
    }
}
