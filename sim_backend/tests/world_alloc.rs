//! `WorldModel::rollout` allocates nothing: a counting global allocator over a thousand block rollouts per scene.

use std::path::Path;

use sim_backend::world::{QBlock, RolloutBlock, Scene, WorldModel};
use test_support::alloc::{Counting, count_on_this_thread};

#[global_allocator]
static GLOBAL: Counting = Counting::new();

#[test]
fn rollout_does_not_allocate() {
    for name in ["push", "collision_avoidance"] {
        let sc = Scene::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../config/scenes/{name}.toml")),
        )
        .unwrap();
        let wm = WorldModel::new(&sc);
        let mut q = QBlock::new(8, 6);
        q.fill(&sc.start_q);
        let mut out = RolloutBlock::new(&wm, 8);
        wm.rollout(&q, &mut out);
        let before = GLOBAL.allocs();
        count_on_this_thread(true);
        for i in 0..1000 {
            q.q_mut(i % 8, i % 6)[i % 8] += 1e-4;
            wm.rollout(&q, &mut out);
        }
        count_on_this_thread(false);
        let after = GLOBAL.allocs();
        assert_eq!(after - before, 0, "{name}: rollout allocated");
        // the counter does count on this thread
        count_on_this_thread(true);
        let b = std::hint::black_box(Box::new(1u64));
        count_on_this_thread(false);
        drop(b);
        assert_eq!(GLOBAL.allocs(), after + 1);
        assert!(out.dist(7, 0)[0].is_finite());
    }
}
