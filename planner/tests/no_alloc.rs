//! No allocation per CEM iteration after warm-up, proven with test_support's counting global allocator on every
//! thread of the planning pool (its own test process, so no other test allocates while counting).

#![allow(clippy::needless_range_loop)]
mod common;
use common::{Quadratic, config, start};
use planner::Sampler;
use planner::bernstein::{Limits, StartState, Window};
use planner::cem::Cem;
use test_support::alloc::{Counting, count_on_this_thread};

#[global_allocator]
static GLOBAL: Counting = Counting::new();

/// Counts (`true`) or stops counting the allocations of every thread of `pool`, the one calling included (the
/// tests run inside `pool.install`): the CEM's work runs on all of them. Stopping first stops the calling thread,
/// so the broadcast's own bookkeeping is not counted.
fn count_on_pool(pool: &rayon::ThreadPool, on: bool) {
    if !on {
        count_on_this_thread(false);
    }
    pool.broadcast(|_| count_on_this_thread(on));
}

/// The counting sections of the tests here must not overlap (nextest runs each test in its own process; plain
/// `cargo test` runs them on threads of one).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn no_allocation_per_iteration_after_warm_up() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let threads: usize = std::env::var("T")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut cem = Cem::new(
            config(1000, 1),
            8,
            Quadratic {
                target: [1.4, -1.7, 1.6, -1.1, -1.5, 0.1],
            },
        )
        .unwrap();
        let lim = Limits::thesis();
        let mut s = start();
        let mut tick = 0u64;
        let mut step = |cem: &mut Cem<Quadratic>, s: &mut StartState| {
            let w = Window::new(s, &lim, 0.4).unwrap();
            let r = cem.plan(&w, if tick == 0 { None } else { Some(0.008) }, tick);
            tick += 1;
            s.q[1] += 1e-4;
            r.cost
        };
        for _ in 0..20 {
            step(&mut cem, &mut s);
        }
        let before = GLOBAL.allocs();
        count_on_pool(&pool, true);
        let mut total = 0.0;
        for _ in 0..300 {
            total += step(&mut cem, &mut s);
        }
        count_on_pool(&pool, false);
        assert!(total.is_finite());
        assert_eq!(GLOBAL.allocs() - before, 0, "allocations during 300 ticks");
    });
}

#[test]
fn no_allocation_per_planner_tick_with_escape_candidates() {
    use glam::{DQuat, DVec3};
    use planner::{Overrides, PlanState, Planner};
    use sim_backend::world::{Iso, Scene};
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let path =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/reaction.toml");
    let scene = Scene::load(&path).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        let mut p = Planner::new(&scene, &Overrides::default()).unwrap();
        let mut state = PlanState::default();
        state.q.copy_from_slice(&scene.start_q);
        // The sphere right beside the gripper, inside its safety distance: every tick adds escape candidates.
        let idx = p.world().obstacle_by_name("intruder").unwrap();
        let tcp = p.world().robot().fk(&state.q).tcp_position;
        let pose = Iso::from_pos_quat(tcp + DVec3::new(0.1, 0.0, 0.07), DQuat::IDENTITY);
        p.world_mut().set_obstacle_pose(idx, &pose);
        let mut candidates = 0;
        let mut tick = |p: &mut Planner, state: &mut PlanState| {
            let plan = p.tick(state).unwrap();
            candidates += plan.candidates;
            state.t_ns += 8_000_000;
        };
        for _ in 0..20 {
            tick(&mut p, &mut state);
        }
        let before = GLOBAL.allocs();
        count_on_pool(&pool, true);
        for _ in 0..100 {
            tick(&mut p, &mut state);
        }
        count_on_pool(&pool, false);
        assert_eq!(
            GLOBAL.allocs() - before,
            0,
            "allocations during 100 planner ticks"
        );
        assert_eq!(candidates, 120 * 5, "the sphere was not inside the padding");
    });
}

#[test]
fn no_allocation_per_planner_tick_for_every_method() {
    use glam::{DQuat, DVec3};
    use planner::optim::{CovarianceUpdate, Method};
    use planner::{Overrides, PlanState, Planner};
    use sim_backend::world::{Iso, Scene};
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let path =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/reaction.toml");
    let mut scene = Scene::load(&path).unwrap();
    // MPPI's heaviest path: the full covariance update.
    scene.planner.mppi.covariance = CovarianceUpdate::Full;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for method in Method::ALL {
        pool.install(|| {
            // Three iterations: iCEM's decaying population and reused elites, every method's carried samples.
            let ov = Overrides {
                method: Some(method),
                iterations: Some(3),
                ..Default::default()
            };
            let mut p = Planner::new(&scene, &ov).unwrap();
            let mut state = PlanState::default();
            state.q.copy_from_slice(&scene.start_q);
            let idx = p.world().obstacle_by_name("intruder").unwrap();
            let tcp = p.world().robot().fk(&state.q).tcp_position;
            let pose = Iso::from_pos_quat(tcp + DVec3::new(0.1, 0.0, 0.07), DQuat::IDENTITY);
            p.world_mut().set_obstacle_pose(idx, &pose);
            let mut candidates = 0;
            let mut samples = 0;
            let mut tick = |p: &mut Planner, state: &mut PlanState, samples: &mut usize| {
                let plan = p
                    .tick_observed(state, &mut |it| *samples += it.len())
                    .unwrap();
                candidates += plan.candidates;
                state.t_ns += 8_000_000;
            };
            for _ in 0..20 {
                tick(&mut p, &mut state, &mut samples);
            }
            let before = GLOBAL.allocs();
            count_on_pool(&pool, true);
            for _ in 0..60 {
                tick(&mut p, &mut state, &mut samples);
            }
            count_on_pool(&pool, false);
            assert_eq!(
                GLOBAL.allocs() - before,
                0,
                "{method}: allocations during 60 planner ticks"
            );
            assert_eq!(
                candidates,
                80 * 5,
                "{method}: the sphere was not inside the padding"
            );
            assert!(samples > 80 * 3 * 100, "{method}: {samples} samples");
        });
    }
}
