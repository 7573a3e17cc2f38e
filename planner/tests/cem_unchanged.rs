//! The thesis' CEM (`method = "cem"`, the default) plans exactly what it planned before the optimizers were put
//! behind one interface: plans of fixed seeds, scenes and state sequences are hashed bit for bit and compared with
//! hashes recorded from the CEM before that refactor (commit c033289). The arithmetic is IEEE without fast-math on
//! every SIMD path (see `sim_backend::world::lanes`), so the hashes do not depend on the CPU's vector width; a
//! different libm could in principle round a transcendental of the world model differently, which would show here
//! first (the pure-arithmetic test would still pass).

#![allow(clippy::needless_range_loop)]
use planner::Sampler;
use planner::bernstein::{self, DOF, Limits, NFREE, Window};
use planner::cem::Cem;
use planner::{Overrides, PlanState, Planner};
use sim_backend::world::{Iso, Scene};
use std::path::PathBuf;

mod common;
use common::{Quadratic, config, start};

/// FNV-1a over 64-bit words.
struct Fnv(u64);
impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn f(&mut self, x: f64) {
        for b in x.to_bits().to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn all(&mut self, xs: &[f64]) {
        for &x in xs {
            self.f(x);
        }
    }
}

fn scene(name: &str) -> Scene {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../config/scenes")
        .join(format!("{name}.toml"));
    Scene::load(&p).unwrap_or_else(|e| panic!("{e}"))
}

/// CEM core with the trivial cost: warm-started ticks with and without candidates and keep_best, a reset, and an
/// offline plan of several iterations.
fn quadratic_hash(threads: usize) -> u64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut h = Fnv::new();
        let target = [1.4f32, -1.7, 1.6, -1.1, -1.5, 0.1];
        let lim = Limits::thesis();
        for keep_best in [false, true] {
            let mut cfg = config(300, 2);
            cfg.keep_best = keep_best;
            let mut cem = Cem::new(cfg, 8, Quadratic { target }).unwrap();
            let mut s = start();
            for tick in 0..8u64 {
                let w = Window::new(&s, &lim, 0.4).unwrap();
                if tick == 3 {
                    let mut c = [0.0; NFREE];
                    for j in 0..DOF {
                        c[j * 6..(j + 1) * 6].fill(target[j] as f64);
                    }
                    cem.set_candidates(&[c, w.braking()]);
                } else if tick == 5 {
                    cem.set_candidates(&[]);
                }
                if tick == 6 {
                    cem.reset();
                }
                let r = cem.plan(&w, (tick > 0).then_some(0.008), tick);
                h.all(&r.best);
                h.all(&[r.cost, r.min_clearance, r.best_sample as f64]);
                h.f(f64::from(u8::from(r.best_kept)));
                h.all(&r.cost_per_iteration);
                s.q[0] += 0.002;
                s.qd[2] = 0.05 * tick as f64;
            }
        }
        let mut cem = Cem::new(config(500, 6), 30, Quadratic { target }).unwrap();
        let w = Window::new(&start(), &lim, 1.5).unwrap();
        let r = cem.plan(&w, None, 0);
        h.all(&r.best);
        h.all(&r.cost_per_iteration);
        h.0
    })
}

fn hash_plan(h: &mut Fnv, p: &planner::Plan) {
    for row in p.q.iter().chain(&p.qd) {
        h.all(row);
    }
    for c in &p.coefficients {
        h.all(c);
    }
    h.all(&[p.cost, p.min_clearance, p.dt]);
    h.all(&p.terms);
    h.all(&p.cost_per_iteration);
    h.all(&[
        p.candidates as f64,
        p.best_candidate.map_or(-1.0, |c| c as f64),
    ]);
    h.f(f64::from(u8::from(p.kept)));
}

/// `ticks` closed-loop MPC ticks of a scene's planner, each state the plan 8 ms in (what the servo executes).
fn scene_hash(
    name: &str,
    ticks: usize,
    prepare: &(dyn Fn(&mut Planner, &PlanState) + Sync),
) -> u64 {
    let s = scene(name);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        let mut p = Planner::new(&s, &Overrides::default()).unwrap();
        let mut state = PlanState::default();
        state.q.copy_from_slice(&s.start_q);
        prepare(&mut p, &state);
        let mut h = Fnv::new();
        for _ in 0..ticks {
            let plan = p.tick(&state).unwrap();
            hash_plan(&mut h, plan);
            let horizon = plan.dt * (plan.q.len() - 1) as f64;
            for j in 0..DOF {
                let (q, qd, qdd) = bernstein::eval(&plan.coefficients[j], horizon, 0.008);
                state.q[j] = q;
                state.qd[j] = qd;
                state.qdd[j] = qdd;
            }
            state.t_ns += 8_000_000;
        }
        h.0
    })
}

#[test]
fn cem_plans_with_a_trivial_cost_are_bit_identical_to_the_recorded_ones() {
    let h = quadratic_hash(1);
    assert_eq!(h, quadratic_hash(3), "thread count changed the plans");
    assert_eq!(h, 0x7c68_7829_8087_f29b, "recorded {h:#018x}");
}

#[test]
fn cem_plans_on_the_shipped_scenes_are_bit_identical_to_the_recorded_ones() {
    // Re-recorded when branch geom was merged: its collision model (capsules fitted to UR's official meshes, the
    // Hand-E's geometry and TCP, `[collision] safety_distance`) changes every shipped scene's cost by design. The
    // trivial-cost hash above, which no geometry enters, still pins the optimizer refactor to the thesis' CEM.
    // Re-recorded again for the self pairs held at their start distance (WorldModel::hold_self_pairs): every
    // shipped start pose has a self pair inside self_safety_distance. And again for the scenes' wrist_1–wrist_3
    // exclusion (their meshes never come within self_safety_distance: sim_backend/tests/self_exclusions.rs), the
    // offline plan's initial mean (the joint-space line to the goal's inverse kinematics) and offline_wall's dt.
    // offline_wall's again for the precise goals' end refinement (`[planner] precise`, issue 23): its one plan ends
    // within the refinement's radius of the goal, and the refined end onto the goal's inverse kinematics costs
    // less. The other three are unchanged: collision_avoidance and push start far from their goals, and the
    // reaction case escapes from inside the padding, where the precise goals stay out.
    let none = |_: &mut Planner, _: &PlanState| {};
    let ca = scene_hash("collision_avoidance", 12, &none);
    let push = scene_hash("push", 6, &none);
    // Reaction: the sphere inside the padding, so escape candidates and keep_best are in play.
    let reaction = scene_hash("reaction", 12, &|p: &mut Planner, st: &PlanState| {
        let idx = p.world().obstacle_by_name("intruder").unwrap();
        let tcp = p.world().robot().fk(&st.q).tcp_position;
        let pose = Iso::from_pos_quat(
            tcp + glam::DVec3::new(0.1, 0.0, 0.07),
            glam::DQuat::IDENTITY,
        );
        p.world_mut().set_obstacle_pose(idx, &pose);
    });
    let offline = scene_hash("offline_wall", 1, &none);
    let got = [ca, push, reaction, offline];
    assert_eq!(
        got,
        [
            0x9291_0ae4_08b6_1cd7,
            0x51e5_f734_0222_19af,
            0x93fc_dde8_8f20_0ed4,
            0x07ad_4a3d_2859_d642
        ],
        "recorded {got:#018x?}"
    );
}
