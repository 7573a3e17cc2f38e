//! Episodes end to end in one process: determinism from the seed (for any thread count), mocap loss judged by the
//! simulated world, the planner-off path, and bad configurations.

use std::path::{Path, PathBuf};

use episode::{Episode, EpisodeConfig};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn config(scene: &str, seed: u64) -> EpisodeConfig {
    EpisodeConfig::demo(
        &repo().join(format!("config/scenes/{scene}.toml")),
        seed,
        &repo().join("config"),
    )
    .unwrap()
}

#[test]
fn the_same_seed_gives_a_bit_identical_summary_for_any_thread_count() {
    let run = |threads: usize| {
        let mut cfg = config("collision_avoidance", 3);
        cfg.duration_s = 4.0;
        cfg.threads = threads;
        let s = Episode::new(cfg).unwrap().run();
        serde_json::to_string(&s.deterministic()).unwrap()
    };
    let a = run(2);
    assert!(
        a.contains("\"reached\":true"),
        "the first goal is reached within 4 s: {a}"
    );
    assert_eq!(a, run(2), "same seed, same summary");
    assert_eq!(a, run(1), "and the same with one rollout thread");
    let mut other = config("collision_avoidance", 4);
    other.duration_s = 4.0;
    let b = serde_json::to_string(&Episode::new(other).unwrap().run().deterministic()).unwrap();
    assert_ne!(a, b, "another seed, another episode");
}

#[test]
fn a_mocap_outage_next_to_the_sphere_is_evaded_and_the_goal_is_reached_again_once_mocap_returns() {
    // The sphere sits at the goal from 7 to 10 s, the arm backed off beside it; mocap is out from 8.5 to 9.5 s, then
    // the sphere leaves (10-12 s). The lost sphere's set (grown at 1.6 m/s) reaches the arm at once, so the arm is
    // planned out of it for the whole outage (shorter than mocap_loss_evade_ms, 2 s: no stop), and plans again
    // once mocap returns.
    let mut cfg = config("moving_obstacle", 1);
    cfg.mocap_outage_s = Some((8.5, 9.5));
    let mut ep = Episode::new(cfg).unwrap();
    let (mut evading, mut holding) = (0, 0);
    while !ep.done() {
        let step = ep.step();
        if step.t_s > 8.5 + 0.3 && step.t_s < 9.5 {
            evading += usize::from(ep.node().evading_lost_mocap());
            holding += usize::from(ep.node().holding_for_mocap());
        }
    }
    let s = ep.summary();
    assert!(evading > 50, "evaded during the outage ({evading} periods)");
    assert_eq!(holding, 0, "no stop within the evasion limit");
    assert_eq!(s.run.mocap_stops, 1, "one loss: {s:?}");
    assert_eq!(s.run.mocap_lost_bodies, vec!["obstacle".to_string()]);
    assert_eq!(s.run.collisions, 0);
    assert!(s.run.min_clearance_m > 0.0, "{}", s.run.min_clearance_m);
    assert_eq!(
        s.run.protective_stops, 0,
        "{:?}",
        s.run.protective_stop_causes
    );
    assert!(
        s.run.success,
        "reached, and reached again after the sphere left: {s:?}"
    );
}

#[test]
fn without_the_planner_and_without_segments_the_arm_stays_at_rest() {
    let mut cfg = config("collision_avoidance", 1);
    cfg.planner = false;
    let mut ep = Episode::new(cfg).unwrap();
    let q0 = ep.true_q();
    for _ in 0..125 {
        let s = ep.step_with(None);
        assert!(s.planner.is_none());
    }
    let q1 = ep.true_q();
    assert!(
        q0.iter().zip(&q1).all(|(a, b)| (a - b).abs() < 1e-9),
        "{q0:?} -> {q1:?}"
    );
    assert!(
        (ep.time_s() - 1.0).abs() < 0.01,
        "125 servo periods: {} s",
        ep.time_s()
    );
}

#[test]
fn bad_configurations_are_refused_with_a_reason() {
    let mut cfg = config("collision_avoidance", 1);
    cfg.duration_s = f64::NAN;
    let e = Episode::new(cfg).unwrap_err().to_string();
    assert!(e.contains("duration"), "{e}");
    let mut cfg = config("collision_avoidance", 1);
    cfg.threads = 0;
    assert!(
        Episode::new(cfg)
            .unwrap_err()
            .to_string()
            .contains("threads")
    );
    let e = Episode::new(config("offline_wall", 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("offline"), "{e}");
    let e = EpisodeConfig::demo(
        Path::new("/nonexistent/scene.toml"),
        1,
        &repo().join("config"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/scene.toml"), "{e}");
}

#[test]
fn a_bad_servo_config_is_a_config_error_with_its_file_key_and_allowed_range() {
    let dir = std::env::temp_dir().join(format!("urcem-episode-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = std::fs::read_to_string(repo().join("config/servo-sim.toml")).unwrap();
    let scene = repo().join("config/scenes/collision_avoidance.toml");
    let servo = dir.join("servo-sim.toml");
    for (bad, kind, key, allowed) in [
        (
            good.replace("rate_hz = 125.0", "rate_hz = 5000.0"),
            shm_types::ConfigErrorKind::Value,
            "servo.rate_hz",
            "1 to 1000 Hz",
        ),
        (
            good.replace("rate_hz = 125.0", "rate_hzz = 125.0"),
            shm_types::ConfigErrorKind::UnknownKey,
            "servo.rate_hzz",
            "`rate_hz`",
        ),
    ] {
        assert_ne!(bad, good, "the test must change the file");
        std::fs::write(&servo, bad).unwrap();
        match EpisodeConfig::demo(&scene, 1, &dir) {
            Err(episode::EpisodeError::ConfigFile(e)) => {
                assert_eq!(e.kind, kind, "{e}");
                assert_eq!(e.file.as_deref(), Some(servo.as_path()), "{e}");
                assert_eq!(e.key.as_deref(), Some(key), "{e}");
                assert!(e.allowed.as_deref().unwrap().contains(allowed), "{e:?}");
            }
            other => panic!("expected a config error, got {other:?}"),
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `scene` for `duration_s` with mocap killed at `kill_s` (no frame captured after it reaches the planner); returns the summary and the planner's segment kinds seen (evaded, stopped).
fn killed_mocap(
    scene: &str,
    kill_s: f64,
    duration_s: f64,
) -> (episode::EpisodeSummary, bool, bool) {
    let mut cfg = config(scene, 1);
    cfg.duration_s = duration_s;
    cfg.mocap_outage_s = Some((kill_s, 1e9));
    let mut ep = Episode::new(cfg).unwrap();
    let (mut evaded, mut stopped) = (false, false);
    while !ep.done() {
        ep.step();
        evaded |= ep.node().evading_lost_mocap();
        stopped |=
            ep.node().holding_for_mocap() && ep.planner_status().is_some_and(|s| s.mocap_stops > 0);
    }
    (ep.summary(), evaded, stopped)
}

#[test]
fn killed_mocap_while_the_intruder_will_move_evades_it_and_nothing_collides_by_the_truth() {
    // moving_obstacle: the arm heads for its goal; the intruder waits until 5 s, then moves into the goal position.
    // Mocap dies early (before it moves): stopping where the arm was let the intruder hit the stopped gripper.
    for kill in [0.3, 0.6, 0.9] {
        let (s, evaded, stopped) = killed_mocap("moving_obstacle", kill, 14.0);
        let r = &s.run;
        assert_eq!(
            r.collisions, 0,
            "killed at {kill} s: collisions by the truth: {s:?}"
        );
        assert_eq!(
            r.protective_stops, 0,
            "killed at {kill} s: {:?}",
            r.protective_stop_causes
        );
        assert!(
            r.min_clearance_m > 0.0,
            "killed at {kill} s: mesh clearance {} m",
            r.min_clearance_m
        );
        assert_eq!(r.mocap_stops, 1, "killed at {kill} s: one loss: {s:?}");
        assert_eq!(r.mocap_lost_bodies, vec!["obstacle".to_string()]);
        assert!(
            evaded,
            "killed at {kill} s: the lost intruder's set reached the arm, which evaded it first"
        );
        assert!(stopped, "killed at {kill} s: then it came to rest and held");
        let rest = r.rest_after_mocap_loss_s.expect("at rest after the loss");
        assert!(
            rest < 3.0,
            "killed at {kill} s: at rest {rest} s after the loss"
        );
        assert!(!r.success, "the goal is not reached blind");
    }
}

#[test]
fn killed_mocap_as_the_reaction_sphere_appears_evades_it_and_nothing_collides_by_the_truth() {
    // reaction: the sphere appears 3.2 cm from the gripper at 3.0 s; mocap dies then (the planner never sees it
    // appear: its last sample has the sphere where it waited), and it appears again at 7.5 s next to where the
    // gripper held its goal.
    for kill in [3.0, 3.05] {
        let (s, _, stopped) = killed_mocap("reaction", kill, 9.5);
        let r = &s.run;
        assert_eq!(
            r.collisions, 0,
            "killed at {kill} s: collisions by the truth: {s:?}"
        );
        assert_eq!(
            r.protective_stops, 0,
            "killed at {kill} s: {:?}",
            r.protective_stop_causes
        );
        assert!(
            r.min_clearance_m > 0.0,
            "killed at {kill} s: mesh clearance {} m",
            r.min_clearance_m
        );
        assert_eq!(r.mocap_stops, 1, "killed at {kill} s: {s:?}");
        assert!(stopped, "killed at {kill} s: at rest and held in the end");
    }
}
