//! `urcem bench precision`: how precisely and how fast the shipped scenes' goals are reached. Per scene (every
//! `config/scenes/*.toml` with pose goals: push's pads are not poses), per seed (default 1–10), per variant: one
//! episode (`urcem episode`'s stack; offline_wall as `urcem episode` runs it, one open-loop plan) with every goal's
//! tolerances set by the variant:
//!
//! - `precise`: `--pos-tol` / `--rot-tol` (default 1 mm / 0.02 rad), the planner's precise goals on;
//! - `old`: 1 cm / 0.3 rad (the thesis' tolerances), precise goals off (the thesis' CEM alone);
//! - `cem-tight`: the tight tolerances with precise goals off (what sampling alone does with them);
//! - `old-precise`: the old tolerances, precise goals on;
//! - `scene`: the scene file's own tolerances, precise goals on.
//!
//! Prints per goal: reached (of the seeds), time to goal (s since the start of the motion or the previous goal),
//! and the truth's pose error (the controller's true joint positions through the kinematics, never the planner's
//! report) when it was reached, or the smallest one of its phase when it was not; per scene the total time to its
//! last goal. median, p99, max over the seeds.

use std::path::PathBuf;

use episode::stats::Summary;
use episode::{Episode, EpisodeConfig};
use planner::node::task::pose_errors;
use sim_backend::world::TaskKind;

/// Arguments of `urcem bench precision`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenes (scenario names or .toml files; default every shipped scene with pose goals).
    #[arg(long, value_delimiter = ',')]
    scenes: Vec<String>,
    /// Seeds, comma-separated (planner, arm and mocap noise).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4,5,6,7,8,9,10")]
    seeds: Vec<u64>,
    /// Variants, comma-separated: precise, old, cem-tight, old-precise, scene.
    #[arg(long, value_delimiter = ',', default_value = "precise,old")]
    variants: Vec<String>,
    /// Position tolerance of the tight variants, m.
    #[arg(long, default_value_t = 0.001)]
    pos_tol: f64,
    /// Orientation tolerance of the tight variants, rad.
    #[arg(long, default_value_t = 0.02)]
    rot_tol: f64,
    /// Rollout threads (the result is the same for any number).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The thesis' tolerances (the `old` variants).
const OLD_TOL: (f64, f64) = (0.01, 0.3);

/// One goal of one episode.
#[derive(Debug, Clone, serde::Serialize)]
struct GoalRow {
    reached: bool,
    time_s: Option<f64>,
    /// Truth pose error when reached (else the smallest position error of its phase, with its orientation error).
    pos_err_m: f64,
    rot_err_rad: f64,
}

/// One episode.
#[derive(Debug, Clone, serde::Serialize)]
struct Run {
    variant: String,
    scene: String,
    seed: u64,
    success: bool,
    failure: Option<String>,
    /// Seconds from the start of the motion to the last goal reached (null when not every goal was).
    total_s: Option<f64>,
    min_clearance_m: f64,
    goals: Vec<GoalRow>,
}

/// Position (m) and orientation (rad) tolerances of every goal; `None`: the scene's own.
type Tolerances = Option<(f64, f64)>;

/// A variant's tolerances and whether precise goals are on.
fn variant(name: &str, tight: (f64, f64)) -> anyhow::Result<(Tolerances, bool)> {
    Ok(match name {
        "precise" => (Some(tight), true),
        "old" => (Some(OLD_TOL), false),
        "cem-tight" => (Some(tight), false),
        "old-precise" => (Some(OLD_TOL), true),
        "scene" => (None, true),
        _ => anyhow::bail!(
            "--variants: `{name}` is not one of precise, old, cem-tight, old-precise, scene"
        ),
    })
}

/// Runs one episode of `cfg`, tracking the truth's pose error to each goal.
fn run_one(mut cfg: EpisodeConfig, name: &str) -> anyhow::Result<Run> {
    let scene = cfg.scene.clone();
    let n = scene.task.goals.len();
    let robot = scene.robot.clone();
    let err = |q: &[f64; 6], g: usize| {
        let k = robot.fk(q);
        let goal = &scene.task.goals[g];
        pose_errors(
            k.tcp_position,
            k.tcp_orientation,
            goal.position,
            goal.orientation,
        )
    };
    let mut best = vec![(f64::INFINITY, f64::INFINITY); n];
    let mut at_reach: Vec<Option<(f64, f64)>> = vec![None; n];
    let summary = if scene.task.kind == TaskKind::Offline {
        cfg.threads = cfg.threads.max(1);
        let r = episode::offline::run_offline(cfg)?;
        let e = err(&r.true_q, 0);
        best[0] = e;
        if r.summary.run.goals.first().is_some_and(|g| g.reached) {
            at_reach[0] = Some(e);
        }
        r.summary
    } else {
        let advance = cfg.node.advance_goals;
        let mut ep = Episode::new(cfg)?;
        while !ep.done() {
            ep.step();
            let reached = ep.goals().len();
            let current = if advance { reached.min(n - 1) } else { 0 };
            let q = ep.true_q();
            let e = err(&q, current);
            if e.0 < best[current].0 {
                best[current] = e;
            }
            // A goal just reached: the error of the step that reached it (the goal the planner moves on from).
            if advance && reached > 0 && at_reach[reached - 1].is_none() {
                at_reach[reached - 1] = Some(err(&q, reached - 1));
            }
            if !advance && reached > 0 && at_reach[0].is_none() {
                at_reach[0] = Some(e);
            }
        }
        ep.summary()
    };
    let s = &summary.run;
    let goals: Vec<GoalRow> = (0..n)
        .map(|g| {
            // Holding scenes count their one goal twice (reached, then reached again): the later one is the time.
            let res = if n == 1 {
                s.goals.last()
            } else {
                s.goals.get(g)
            };
            let (pe, re) = at_reach[g].unwrap_or(best[g]);
            GoalRow {
                reached: res.is_some_and(|r| r.reached),
                time_s: res.and_then(|r| r.time_s),
                pos_err_m: pe,
                rot_err_rad: re,
            }
        })
        .collect();
    Ok(Run {
        variant: name.to_string(),
        scene: s.scenario.clone(),
        seed: s.seed,
        success: s.success,
        failure: s.failure.clone(),
        total_s: s
            .goals
            .iter()
            .all(|g| g.reached)
            .then(|| s.goals.last().and_then(|g| g.at_s))
            .flatten(),
        min_clearance_m: s.min_clearance_m,
        goals,
    })
}

fn stats(v: &mut [f64]) -> String {
    if v.is_empty() {
        return format!("{:>26}", "-");
    }
    let s = Summary::of(v);
    format!("{:>8.3} {:>8.3} {:>8.3}", s.p50, s.p99, s.max)
}

/// Runs `urcem bench precision`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let tight = (args.pos_tol, args.rot_tol);
    anyhow::ensure!(
        tight.0 > 0.0 && tight.0.is_finite() && tight.1 > 0.0 && tight.1 < std::f64::consts::PI,
        "--pos-tol must be > 0 m and --rot-tol within (0, π) rad"
    );
    let variants: Vec<(String, Tolerances, bool)> = args
        .variants
        .iter()
        .map(|v| variant(v, tight).map(|(t, p)| (v.clone(), t, p)))
        .collect::<Result<_, _>>()?;
    let scenes: Vec<PathBuf> = if args.scenes.is_empty() {
        let dir = crate::demo::config_dir(None)?.join("scenes");
        let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)?
            .map(|e| e.map(|e| e.path()))
            .collect::<Result<_, _>>()?;
        v.retain(|p| p.extension().is_some_and(|x| x == "toml"));
        v.sort();
        v
    } else {
        args.scenes
            .iter()
            .map(|s| crate::demo::scene_path(s))
            .collect::<Result<_, _>>()?
    };
    let config_dir = crate::demo::config_dir(None)?;
    let mut runs = Vec::new();
    // Scenes a variant's tolerances make unreachable (the planner refuses them at load, naming the goal).
    let mut refused: Vec<(String, String, String)> = Vec::new();
    for path in &scenes {
        for (name, tol, precise) in &variants {
            for &seed in &args.seeds {
                let mut cfg = EpisodeConfig::demo(path, seed, &config_dir)?;
                if cfg.scene.task.kind == TaskKind::Push || cfg.scene.task.goals.is_empty() {
                    break;
                }
                cfg.threads = args.threads;
                cfg.node.overrides.precise = Some(*precise);
                if let Some((pt, rt)) = tol {
                    for g in &mut cfg.scene.task.goals {
                        g.pos_tolerance = *pt;
                        g.rot_tolerance = *rt;
                    }
                }
                let scene_name = cfg.scene.name.clone();
                let r = match run_one(cfg, name) {
                    Ok(r) => r,
                    Err(e) if format!("{e:#}").contains("no pose within its tolerances") => {
                        eprintln!("{name:>11} {scene_name:<20} refused: {e:#}");
                        refused.push((name.clone(), scene_name, format!("{e:#}")));
                        break;
                    }
                    Err(e) => return Err(e),
                };
                eprintln!(
                    "{name:>11} {:<20} seed {seed:>2}: {} total {} s, errors {}",
                    r.scene,
                    if r.success { "ok    " } else { "FAILED" },
                    r.total_s.map_or("-".into(), |t| format!("{t:.2}")),
                    r.goals
                        .iter()
                        .map(|g| format!(
                            "{:.2} mm/{:.1} mrad",
                            g.pos_err_m * 1e3,
                            g.rot_err_rad * 1e3
                        ))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                runs.push(r);
            }
        }
    }
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "urcem bench precision: seeds {:?}, {} rollout threads, {cpus} CPUs; tight tolerances {} m / {} rad, old {} m / {} rad; each scene's own planner parameters",
        args.seeds, args.threads, tight.0, tight.1, OLD_TOL.0, OLD_TOL.1
    );
    println!(
        "variants: precise = tight tolerances, precise goals on; old = old tolerances, precise goals off; cem-tight = tight, off; old-precise = old, on; scene = the scene's tolerances, on"
    );
    println!(
        "errors: the truth's TCP pose error when the goal was reached (else the smallest of its phase); median p99 max over the seeds"
    );
    println!(
        "{:<11} {:<20} {:>4} {:>7}  {:>26}  {:>26}  {:>26}",
        "variant",
        "scene",
        "goal",
        "reached",
        "time to goal s (p50 p99 max)",
        "pos err mm (p50 p99 max)",
        "rot err mrad (p50 p99 max)"
    );
    let mut keys: Vec<(String, String)> = Vec::new();
    for r in &runs {
        let k = (r.variant.clone(), r.scene.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    for (v, sc) in &keys {
        let rs: Vec<&Run> = runs
            .iter()
            .filter(|r| &r.variant == v && &r.scene == sc)
            .collect();
        let n_goals = rs.first().map_or(0, |r| r.goals.len());
        for g in 0..n_goals {
            let reached = rs.iter().filter(|r| r.goals[g].reached).count();
            let mut t: Vec<f64> = rs.iter().filter_map(|r| r.goals[g].time_s).collect();
            let mut pe: Vec<f64> = rs.iter().map(|r| r.goals[g].pos_err_m * 1e3).collect();
            let mut re: Vec<f64> = rs.iter().map(|r| r.goals[g].rot_err_rad * 1e3).collect();
            println!(
                "{v:<11} {sc:<20} {g:>4} {:>3}/{:<3}  {}  {}  {}",
                reached,
                rs.len(),
                stats(&mut t),
                stats(&mut pe),
                stats(&mut re)
            );
        }
        let ok = rs.iter().filter(|r| r.success).count();
        let mut total: Vec<f64> = rs.iter().filter_map(|r| r.total_s).collect();
        let mut clear: Vec<f64> = rs.iter().map(|r| r.min_clearance_m * 1e3).collect();
        println!(
            "{v:<11} {sc:<20} {:>4} {:>3}/{:<3}  {}  min clearance mm (min) {:.2}",
            "all",
            ok,
            rs.len(),
            stats(&mut total),
            clear.iter_mut().fold(f64::INFINITY, |m, x| m.min(*x))
        );
    }
    for (v, sc, why) in &refused {
        println!("{v:<11} {sc:<20} refused at load: {why}");
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "seeds": args.seeds, "threads": args.threads, "cpus": cpus,
                "tight": {"pos_m": tight.0, "rot_rad": tight.1},
                "old": {"pos_m": OLD_TOL.0, "rot_rad": OLD_TOL.1},
                "runs": runs,
                "refused": refused.iter().map(|(v, s, w)| serde_json::json!({"variant": v, "scene": s, "why": w})).collect::<Vec<_>>(),
            })
        );
    }
    Ok(0)
}
