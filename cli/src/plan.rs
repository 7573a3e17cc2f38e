//! `urcem plan SCENE`: one offline CEM plan for a scene (thesis offline_wall: 2000 × 50 × 30), with a progress line,
//! the cost per iteration, a PNG plot, the trajectory as CSV and an optional JSON summary on stdout.
//!
//! Exit code 0 only when the plan is collision-free (checked densely, every 10 ms, not only on the step grid) and
//! ends within the goal's tolerances; 1 otherwise; 2 for errors (bad scene, bad arguments, unwritable output).

use anyhow::Context;
use planner::bernstein::{self, DOF};
use planner::{Overrides, Plan, PlanState, Planner};
use plotters::prelude::*;
use sim_backend::world::{LANES, QBlock, RolloutBlock, Scene, TaskKind};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `urcem plan`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene file (TOML), e.g. config/scenes/offline_wall.toml, or a scene name in config/scenes/.
    scene: PathBuf,
    /// Samples per CEM iteration (default: the scene's).
    #[arg(long)]
    batch: Option<usize>,
    /// Grid steps over the horizon (default: the scene's).
    #[arg(long)]
    steps: Option<usize>,
    /// CEM iterations (default: the scene's).
    #[arg(long)]
    iterations: Option<usize>,
    /// Step length in seconds (default: the scene's).
    #[arg(long)]
    dt: Option<f64>,
    /// RNG seed (default: the scene's).
    #[arg(long)]
    seed: Option<u64>,
    /// Output directory (default: out/plan-SCENE).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object with the result on stdout.
    #[arg(long)]
    json: bool,
}

/// Resolves a scene argument: a path, or a bare name looked up in config/scenes/.
pub fn resolve_scene(arg: &Path) -> PathBuf {
    if arg.exists() || arg.extension().is_some() || arg.components().count() > 1 {
        return arg.to_path_buf();
    }
    PathBuf::from("config/scenes").join(format!("{}.toml", arg.display()))
}

/// Dense check of a plan: the TCP error along the grid, clearance every `check_dt`.
struct Evaluation {
    /// (t, position error m, orientation error rad, tcp xyz) per grid point.
    grid: Vec<(f64, f64, f64, [f64; 3])>,
    /// (t, min clearance m) at the dense check points.
    clearance: Vec<(f64, f64)>,
    min_clearance: f64,
    final_pos_err: f64,
    final_rot_err: f64,
    /// Push task: final object distance to the pad in the plane (m).
    final_object_err: Option<f64>,
}

fn evaluate(planner: &Planner, scene: &Scene, plan: &Plan) -> Evaluation {
    let horizon = plan.dt * (plan.q.len() - 1) as f64;
    let robot = planner.world().robot();
    let goal = scene.task.goals.first().copied();
    let mut grid = Vec::with_capacity(plan.q.len());
    for (k, q) in plan.q.iter().enumerate() {
        let kin = robot.fk(q);
        let (pe, re) = match goal {
            Some(g) => planner::node::task::pose_errors(
                kin.tcp_position,
                kin.tcp_orientation,
                g.position,
                g.orientation,
            ),
            None => (f64::NAN, f64::NAN),
        };
        grid.push((k as f64 * plan.dt, pe, re, kin.tcp_position.to_array()));
    }
    // Dense clearance through the world model's rollout, lane 0 (the others copy it).
    let check_dt = 0.01;
    let n = ((horizon / check_dt).ceil() as usize).max(1);
    let world = planner.world();
    let mut qb = QBlock::new(n, DOF);
    let mut out = RolloutBlock::new(world, n);
    for s in 0..n {
        let t = ((s + 1) as f64 * check_dt).min(horizon);
        for j in 0..DOF {
            let (q, _, _) = bernstein::eval(&plan.coefficients[j], horizon, t);
            *qb.q_mut(s, j) = [q as f32; LANES];
        }
    }
    world.rollout(&qb, &mut out);
    let pairs: Vec<usize> = world
        .pairs()
        .iter()
        .enumerate()
        .filter(|(_, p)| !p.excluded)
        .map(|(i, _)| i)
        .collect();
    let mut clearance = Vec::with_capacity(n);
    let mut min_clearance = f64::INFINITY;
    for s in 0..n {
        let m = pairs
            .iter()
            .map(|&p| out.dist(s, p)[0] as f64)
            .fold(f64::INFINITY, f64::min);
        min_clearance = min_clearance.min(m);
        clearance.push((((s + 1) as f64 * check_dt).min(horizon), m));
    }
    let final_object_err = match (&scene.task.kind, &scene.task.push) {
        (TaskKind::Push, Some(push)) => push.pads.first().map(|pad| {
            let [x, y, _] = out.pushable_pos(n - 1, push.object);
            ((x[0] as f64 - pad[0]).powi(2) + (y[0] as f64 - pad[1]).powi(2)).sqrt()
        }),
        _ => None,
    };
    let last = grid
        .last()
        .copied()
        .unwrap_or((0.0, f64::NAN, f64::NAN, [0.0; 3]));
    Evaluation {
        grid,
        clearance,
        min_clearance,
        final_pos_err: last.1,
        final_rot_err: last.2,
        final_object_err,
    }
}

use crate::report::{Area, line_chart, png};

fn write_plot(path: &Path, costs: &[f64], ev: &Evaluation) -> anyhow::Result<()> {
    png(path, (1200, 800), |root: &Area<'_>| {
        let panels = root.split_evenly((2, 2));
        let cost: Vec<(f64, f64)> = costs
            .iter()
            .enumerate()
            .map(|(i, &c)| ((i + 1) as f64, c))
            .collect();
        line_chart(
            &panels[0],
            "best cost per iteration",
            "iteration",
            "cost",
            &cost,
            BLUE,
        )?;
        let pe: Vec<(f64, f64)> = ev.grid.iter().map(|g| (g.0, g.1)).collect();
        line_chart(&panels[1], "TCP position error", "t (s)", "m", &pe, RED)?;
        let re: Vec<(f64, f64)> = ev.grid.iter().map(|g| (g.0, g.2)).collect();
        line_chart(
            &panels[2],
            "TCP orientation error",
            "t (s)",
            "rad",
            &re,
            MAGENTA,
        )?;
        line_chart(
            &panels[3],
            "minimum clearance",
            "t (s)",
            "m",
            &ev.clearance,
            GREEN,
        )?;
        Ok(())
    })
}

fn write_csv(path: &Path, plan: &Plan, ev: &Evaluation) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    write!(f, "t")?;
    for j in 0..DOF {
        write!(f, ",q{j}")?;
    }
    for j in 0..DOF {
        write!(f, ",qd{j}")?;
    }
    writeln!(f, ",tcp_x,tcp_y,tcp_z")?;
    for (k, (q, qd)) in plan.q.iter().zip(&plan.qd).enumerate() {
        write!(f, "{:.4}", k as f64 * plan.dt)?;
        for v in q.iter().chain(qd.iter()) {
            write!(f, ",{v:.6}")?;
        }
        let p = ev.grid[k].3;
        writeln!(f, ",{:.5},{:.5},{:.5}", p[0], p[1], p[2])?;
    }
    f.flush()?;
    Ok(())
}

/// Runs `urcem plan`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let path = resolve_scene(&args.scene);
    let scene = Scene::load(&path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let ov = Overrides {
        batch: args.batch,
        steps: args.steps,
        iterations: args.iterations,
        dt: args.dt,
        seed: args.seed,
        ..Default::default()
    };
    let t_setup = Instant::now();
    let mut planner = Planner::new(&scene, &ov).map_err(|e| anyhow::anyhow!("{e}"))?;
    let setup_ms = t_setup.elapsed().as_secs_f64() * 1e3;
    let mut q = [0.0; DOF];
    if scene.start_q.len() != DOF {
        anyhow::bail!(
            "scene {}: start_q has {} values, need {DOF}",
            scene.name,
            scene.start_q.len()
        );
    }
    q.copy_from_slice(&scene.start_q);
    let state = PlanState {
        q,
        ..Default::default()
    };
    let cfg = *planner.config();
    let iterations = cfg.iterations;
    eprintln!(
        "urcem plan {}: batch {} × steps {} × iterations {}, dt {} s, seed {}, {} rayon threads",
        scene.name,
        cfg.batch,
        planner.steps(),
        iterations,
        planner.dt(),
        cfg.seed,
        rayon::current_num_threads()
    );
    let t0 = Instant::now();
    let mut progress = |it: usize, cost: f64| {
        let done = it + 1;
        let width = 30;
        let filled = done * width / iterations.max(1);
        eprint!(
            "\r[{}{}] {done}/{iterations} best cost {cost:.4}   ",
            "#".repeat(filled),
            "-".repeat(width - filled)
        );
    };
    let plan = planner
        .tick_with(&state, &mut progress)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .clone();
    let elapsed_ms = t0.elapsed().as_secs_f64() * 1e3;
    eprintln!();
    let ev = evaluate(&planner, &scene, &plan);
    let collision_free = ev.min_clearance > 0.0;
    let reached = match (&scene.task.kind, ev.final_object_err) {
        (TaskKind::Push, Some(e)) => e < scene.task.push.as_ref().map_or(0.03, |p| p.pad_tolerance),
        _ => match scene.task.goals.first() {
            Some(g) => ev.final_pos_err < g.pos_tolerance && ev.final_rot_err < g.rot_tolerance,
            None => false,
        },
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/plan-{}", scene.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let csv = out.join("trajectory.csv");
    write_csv(&csv, &plan, &ev)?;
    let png = out.join("plan.png");
    write_plot(&png, &plan.cost_per_iteration, &ev)
        .with_context(|| format!("drawing {}", png.display()))?;
    for (i, c) in plan.cost_per_iteration.iter().enumerate() {
        eprintln!("  iteration {:>3}: best cost {c:.4}", i + 1);
    }
    eprintln!(
        "plan {}: {:.1} ms (setup {:.1} ms); collision-free {} (min clearance {:.4} m, dense 10 ms check); \
         final TCP error {:.4} m, {:.4} rad{}; cost {:.4} ({}); {}",
        scene.name,
        elapsed_ms,
        setup_ms,
        collision_free,
        ev.min_clearance,
        ev.final_pos_err,
        ev.final_rot_err,
        ev.final_object_err
            .map(|e| format!(", object to pad {e:.4} m"))
            .unwrap_or_default(),
        plan.cost,
        planner
            .term_names()
            .iter()
            .zip(plan.terms.iter())
            .map(|(n, v)| format!("{n} {v:.3}"))
            .collect::<Vec<_>>()
            .join(", "),
        if reached {
            "goal reached"
        } else {
            "goal NOT reached"
        }
    );
    eprintln!("wrote {} and {}", csv.display(), png.display());
    if args.json {
        let terms: serde_json::Map<String, serde_json::Value> = planner
            .term_names()
            .iter()
            .zip(plan.terms.iter())
            .map(|(n, v)| (n.to_string(), serde_json::json!(v)))
            .collect();
        let j = serde_json::json!({
            "scene": scene.name,
            "batch": cfg.batch,
            "steps": planner.steps(),
            "iterations": iterations,
            "dt_s": plan.dt,
            "seed": cfg.seed,
            "threads": rayon::current_num_threads(),
            "collision_free": collision_free,
            "reached": reached,
            "min_clearance_m": ev.min_clearance,
            "final_pos_err_m": ev.final_pos_err,
            "final_rot_err_rad": ev.final_rot_err,
            "final_object_err_m": ev.final_object_err,
            "cost": plan.cost,
            "terms": terms,
            "cost_per_iteration": plan.cost_per_iteration,
            "elapsed_ms": elapsed_ms,
            "setup_ms": setup_ms,
            "csv": csv,
            "png": png,
        });
        println!("{j}");
    }
    Ok(if collision_free && reached { 0 } else { 1 })
}
