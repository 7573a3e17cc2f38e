//! `urcem bench compare`: the optimizers side by side. Lock-step episodes (`urcem episode`, in this process) for
//! every scene × parameter-grid cell × method × seed, run in parallel over episodes (`--jobs`, each episode on one
//! rollout thread, deterministic from its seed, so a row does not depend on `--jobs`). Prints one table row per
//! scene × grid cell × method (success rate, time to each goal and in total as median and IQR, min true clearance,
//! collisions, protective stops, planner tick p50/p99 over all the cell's ticks) and writes `compare.json` (every
//! row: the `urcem episode --json` summary plus `scene`, `method`, `overrides`) and `compare.png` (the planner's
//! best cost over simulated time, median over seeds, per scene and method) into `--out`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use episode::EpisodeSummary;
use planner::Method;
use plotters::prelude::*;

use crate::report::{Area, legend, plotting, png};
use serde::Serialize;

use super::planner::{method_color, thesis_gpu_ms};
use super::stats::percentile;

/// The thesis' four scenarios (collision avoidance, offline wall, moving obstacle, push) and `reaction`.
const DEFAULT_SCENES: &str = "collision_avoidance,offline_wall,moving_obstacle,push,reaction";

/// The thesis' collision_avoidance goal times (s, each from the previous goal), as the thesis reports them.
const THESIS_COLLISION_AVOIDANCE_S: [f64; 5] = [5.0, 7.0, 16.0, 23.0, 17.0];

/// Planner parameters a grid may vary.
const GRID_KEYS: [&str; 3] = ["batch", "steps", "iterations"];

/// Arguments of `urcem bench compare`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenes (scenario names or .toml files), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = DEFAULT_SCENES)]
    scenes: Vec<String>,
    /// Optimizers, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "cem,icem,mppi")]
    methods: Vec<Method>,
    /// Seeds per cell: FIRST_SEED .. FIRST_SEED + N − 1.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    first_seed: u64,
    /// A planner parameter to vary, KEY=V1,V2,... (keys: batch, steps, iterations); repeat for a product grid.
    #[arg(long, value_name = "KEY=V1,V2")]
    grid: Vec<String>,
    /// Episodes run at the same time (default: the CPUs).
    #[arg(long)]
    jobs: Option<usize>,
    /// Simulated seconds per episode at most (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Print every row as one JSON object on stdout (the table goes to stderr).
    #[arg(long)]
    json: bool,
    /// Output directory for compare.json and compare.png (default: out/bench-compare).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// One episode of the sweep: what `urcem episode --json` prints for it, and the cell it belongs to.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The scene as given on the command line.
    pub scene: String,
    /// The optimizer.
    pub method: String,
    /// The grid cell's parameter overrides (empty without `--grid`).
    pub overrides: BTreeMap<String, usize>,
    /// The episode's summary.
    #[serde(flatten)]
    pub summary: EpisodeSummary,
}

/// One episode to run.
#[derive(Debug, Clone)]
struct Job {
    scene: String,
    method: Method,
    overrides: BTreeMap<String, usize>,
    seed: u64,
}

/// What the table and the plot need beside the row.
struct Done {
    row: Row,
    tick_ms: Vec<f64>,
    cost: Vec<(f64, f64)>,
    offline: bool,
}

/// The product of the `--grid` axes: one map of overrides per cell (one empty cell without a grid).
fn grid_cells(specs: &[String]) -> anyhow::Result<Vec<BTreeMap<String, usize>>> {
    let mut cells = vec![BTreeMap::new()];
    for spec in specs {
        let (key, values) = spec
            .split_once('=')
            .with_context(|| format!("--grid `{spec}`: expected KEY=V1,V2,..."))?;
        let key = key.trim();
        anyhow::ensure!(
            GRID_KEYS.contains(&key),
            "--grid `{spec}`: unknown key `{key}` (allowed: {})",
            GRID_KEYS.join(", ")
        );
        anyhow::ensure!(
            cells.iter().all(|c| !c.contains_key(key)),
            "--grid: `{key}` given twice"
        );
        let values: Vec<usize> = values
            .split(',')
            .map(|v| {
                v.trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&n| n > 0)
                    .with_context(|| format!("--grid `{spec}`: `{v}` is not a positive integer"))
            })
            .collect::<anyhow::Result<_>>()?;
        cells = cells
            .iter()
            .flat_map(|c| {
                values.iter().map(move |&v| {
                    let mut c = c.clone();
                    c.insert(key.to_string(), v);
                    c
                })
            })
            .collect();
    }
    Ok(cells)
}

/// The `urcem episode` arguments of one cell: exactly what `urcem episode SCENE --seed K --method M [--batch N]
/// [--steps S] [--iterations I] [--duration D] --threads 1` runs.
fn episode_args(job: &Job, duration: Option<f64>) -> crate::episode::Args {
    crate::episode::Args {
        scene: job.scene.clone(),
        seed: job.seed,
        duration,
        json: false,
        threads: 1,
        batch: job.overrides.get("batch").copied(),
        steps: job.overrides.get("steps").copied(),
        iterations: job.overrides.get("iterations").copied(),
        method: Some(job.method),
        mocap_outage: None,
    }
}

fn run_job(job: &Job, duration: Option<f64>) -> anyhow::Result<Done> {
    let cfg = crate::episode::config(&episode_args(job, duration))?;
    let offline = cfg.scene.task.kind == sim_backend::world::TaskKind::Offline;
    let o = crate::episode::run_config(cfg)
        .with_context(|| format!("{} {} seed {}", job.scene, job.method, job.seed))?;
    Ok(Done {
        row: Row {
            scene: job.scene.clone(),
            method: job.method.name().into(),
            overrides: job.overrides.clone(),
            summary: o.summary,
        },
        tick_ms: o.tick_ms,
        cost: o.cost,
        offline,
    })
}

/// (median, first quartile, third quartile).
type MedianIqr = (f64, f64, f64);

/// A curve of the plot: its label, its method, its points.
type Curve = (String, Method, Vec<(f64, f64)>);

/// Median and interquartile range of `v` (the benches' percentile definition); None when empty.
fn median_iqr(v: &mut [f64]) -> Option<MedianIqr> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some((percentile(v, 0.5), percentile(v, 0.25), percentile(v, 0.75)))
}

fn fmt_miqr(m: Option<MedianIqr>) -> String {
    m.map_or("–".into(), |(m, a, b)| format!("{m:.2} [{a:.2}–{b:.2}]"))
}

fn overrides_label(o: &BTreeMap<String, usize>) -> String {
    if o.is_empty() {
        "scene".into()
    } else {
        o.iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// One table row: a scene × grid cell × method.
#[derive(Debug, Clone, Serialize)]
struct Cell {
    scene: String,
    method: String,
    overrides: BTreeMap<String, usize>,
    batch: usize,
    steps: usize,
    iterations: usize,
    episodes: usize,
    successes: usize,
    /// Per goal: (median, q1, q3) of the time from the previous goal over the episodes that reached it, and how
    /// many did.
    goal_s: Vec<(Option<MedianIqr>, usize)>,
    /// Time from the start of the motion to the last goal, over the episodes that reached every goal.
    total_s: Option<MedianIqr>,
    min_clearance_m: f64,
    median_min_clearance_m: f64,
    collisions: u32,
    protective_stops: u32,
    tick_p50_ms: f64,
    tick_p99_ms: f64,
    thesis_gpu_ms: Option<f64>,
    wall_s: f64,
}

fn summarise(done: &[Done], scenes: &BTreeMap<String, sim_backend::world::Scene>) -> Vec<Cell> {
    let mut keys: Vec<(String, BTreeMap<String, usize>, String)> = Vec::new();
    for d in done {
        let k = (
            d.row.scene.clone(),
            d.row.overrides.clone(),
            d.row.method.clone(),
        );
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.into_iter()
        .map(|(scene, overrides, method)| {
            let v: Vec<&Done> = done
                .iter()
                .filter(|d| {
                    d.row.scene == scene && d.row.overrides == overrides && d.row.method == method
                })
                .collect();
            let n_goals = v
                .iter()
                .map(|d| d.row.summary.run.goals.len())
                .max()
                .unwrap_or(0);
            let goal_s = (0..n_goals)
                .map(|k| {
                    let mut t: Vec<f64> = v
                        .iter()
                        .filter_map(|d| d.row.summary.run.goals.get(k).and_then(|g| g.time_s))
                        .collect();
                    let n = t.len();
                    (median_iqr(&mut t), n)
                })
                .collect();
            let mut total: Vec<f64> = v
                .iter()
                .filter(|d| d.row.summary.run.goals.iter().all(|g| g.reached))
                .filter_map(|d| d.row.summary.run.goals.last().and_then(|g| g.at_s))
                .collect();
            let mut clear: Vec<f64> = v
                .iter()
                .map(|d| d.row.summary.run.min_clearance_m)
                .collect();
            let mut ticks: Vec<f64> = v.iter().flat_map(|d| d.tick_ms.iter().copied()).collect();
            let tick = super::stats::Summary::of(&mut ticks);
            let p = scenes.get(&scene).map(|s| &s.planner);
            let eff = |k: &str, scene_value: Option<usize>| {
                overrides.get(k).copied().or(scene_value).unwrap_or(0)
            };
            let batch = eff("batch", p.map(|p| p.batch));
            let steps = eff("steps", p.map(|p| p.steps));
            let iterations = eff("iterations", p.map(|p| p.iterations));
            let offline = v.iter().any(|d| d.offline);
            clear.sort_by(f64::total_cmp);
            Cell {
                episodes: v.len(),
                successes: v.iter().filter(|d| d.row.summary.run.success).count(),
                goal_s,
                total_s: median_iqr(&mut total),
                min_clearance_m: clear.first().copied().unwrap_or(f64::NAN),
                median_min_clearance_m: percentile(&clear, 0.5),
                collisions: v.iter().map(|d| d.row.summary.run.collisions).sum(),
                protective_stops: v.iter().map(|d| d.row.summary.run.protective_stops).sum(),
                tick_p50_ms: tick.p50,
                tick_p99_ms: tick.p99,
                // The thesis timed its CEM's MPC tick on collision_avoidance's parameters.
                thesis_gpu_ms: (!offline && method == "cem" && scene == "collision_avoidance")
                    .then(|| thesis_gpu_ms(batch, steps, iterations))
                    .flatten(),
                wall_s: v.iter().map(|d| d.row.summary.wall_s).sum(),
                scene,
                method,
                overrides,
                batch,
                steps,
                iterations,
            }
        })
        .collect()
}

/// The result table (per cell, then each goal's times), as printed.
fn table(cells: &[Cell]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<20} {:<6} {:<18} {:>6} {:>22} {:>10} {:>10} {:>5} {:>6} {:>9} {:>9} {:>7}",
        "scene",
        "method",
        "batch×steps×iter",
        "ok",
        "total s (med [IQR])",
        "min clr m",
        "med clr m",
        "coll",
        "pstop",
        "tick p50",
        "tick p99",
        "thesis"
    );
    for c in cells {
        let _ = writeln!(
            s,
            "{:<20} {:<6} {:<18} {:>6} {:>22} {:>10.4} {:>10.4} {:>5} {:>6} {:>6.2} ms {:>6.2} ms {:>7}",
            c.scene,
            c.method,
            format!("{}×{}×{}", c.batch, c.steps, c.iterations),
            format!("{}/{}", c.successes, c.episodes),
            fmt_miqr(c.total_s),
            c.min_clearance_m,
            c.median_min_clearance_m,
            c.collisions,
            c.protective_stops,
            c.tick_p50_ms,
            c.tick_p99_ms,
            c.thesis_gpu_ms.map_or("".into(), |v| format!("{v} ms")),
        );
    }
    let _ = writeln!(
        s,
        "time to each goal (s from the previous goal: median [IQR], episodes that reached it):"
    );
    let mut thesis_shown = false;
    for c in cells {
        let goals: Vec<String> = c
            .goal_s
            .iter()
            .enumerate()
            .map(|(k, (m, n))| format!("{}: {} ({n})", k + 1, fmt_miqr(*m)))
            .collect();
        let _ = writeln!(
            s,
            "  {:<20} {:<6} {:<18} {}",
            c.scene,
            c.method,
            overrides_label(&c.overrides),
            goals.join("  ")
        );
        if c.scene == "collision_avoidance" && !thesis_shown {
            thesis_shown = true;
            let _ = writeln!(
                s,
                "  {:<20} {:<6} {:<18} {}",
                "collision_avoidance",
                "thesis",
                "(MuJoCo, GPU)",
                THESIS_COLLISION_AVOIDANCE_S
                    .iter()
                    .enumerate()
                    .map(|(k, t)| format!("{}: {t}", k + 1))
                    .collect::<Vec<_>>()
                    .join("  ")
            );
        }
    }
    s
}

/// The median over seeds of the best cost at times `0, dt, 2dt, ...` (each seed's last tick at or before the time),
/// while at least half the seeds are still running.
fn median_curve(traces: &[&[(f64, f64)]], dt: f64) -> Vec<(f64, f64)> {
    let end = traces
        .iter()
        .filter_map(|t| t.last().map(|p| p.0))
        .fold(0.0, f64::max);
    let mut out = Vec::new();
    let mut idx = vec![0usize; traces.len()];
    let mut k = 1;
    loop {
        let t = k as f64 * dt;
        if t > end {
            break;
        }
        let mut v: Vec<f64> = Vec::new();
        for (tr, i) in traces.iter().zip(idx.iter_mut()) {
            if tr.last().is_none_or(|l| l.0 < t) {
                continue;
            }
            while *i + 1 < tr.len() && tr[*i + 1].0 <= t {
                *i += 1;
            }
            if tr[*i].0 <= t {
                v.push(tr[*i].1);
            }
        }
        if v.len() * 2 < traces.len() {
            break;
        }
        v.sort_by(f64::total_cmp);
        out.push((t, percentile(&v, 0.5)));
        k += 1;
    }
    out
}

fn draw(path: &Path, done: &[Done], scenes: &[String]) -> anyhow::Result<()> {
    let n = scenes.len().max(1);
    let cols = n.min(3);
    let rows = n.div_ceil(cols);
    png(
        path,
        (550 * cols as u32, 420 * rows as u32),
        |root: &Area<'_>| {
            let panels = root.split_evenly((rows, cols));
            for (area, scene) in panels.iter().zip(scenes) {
                let mine: Vec<&Done> = done.iter().filter(|d| &d.row.scene == scene).collect();
                let offline = mine.iter().any(|d| d.offline);
                let mut cells: Vec<(String, BTreeMap<String, usize>)> = Vec::new();
                for d in &mine {
                    let k = (d.row.method.clone(), d.row.overrides.clone());
                    if !cells.contains(&k) {
                        cells.push(k);
                    }
                }
                let dt = if offline { 1.0 } else { 0.1 };
                let curves: Vec<Curve> = cells
                    .iter()
                    .map(|(m, o)| {
                        let traces: Vec<&[(f64, f64)]> = mine
                            .iter()
                            .filter(|d| &d.row.method == m && &d.row.overrides == o)
                            .map(|d| d.cost.as_slice())
                            .collect();
                        let label = if o.is_empty() {
                            m.clone()
                        } else {
                            format!("{m} {}", overrides_label(o))
                        };
                        (
                            label,
                            m.parse().unwrap_or_default(),
                            median_curve(&traces, dt),
                        )
                    })
                    .collect();
                let pts = curves.iter().flat_map(|c| c.2.iter());
                let (mut ymin, mut ymax, mut xmax) = (f64::INFINITY, 0.0_f64, 1.0_f64);
                for &(x, y) in pts {
                    if y > 0.0 && y.is_finite() {
                        ymin = ymin.min(y);
                        ymax = ymax.max(y);
                    }
                    xmax = xmax.max(x);
                }
                if !ymin.is_finite() {
                    (ymin, ymax) = (1e-3, 1.0);
                }
                // Whole decades, so the log axis always has labelled ticks.
                let (ylo, yhi) = (
                    10f64.powf(ymin.log10().floor()),
                    10f64.powf(ymax.log10().ceil()).max(ymin * 10.0),
                );
                let mut chart = ChartBuilder::on(area)
                    .caption(
                        format!(
                            "{scene}: best cost (median of seeds) vs {}",
                            if offline { "iteration" } else { "time" }
                        ),
                        ("sans-serif", 17),
                    )
                    .margin(10)
                    .x_label_area_size(35)
                    .y_label_area_size(60)
                    .build_cartesian_2d(0.0..xmax, (ylo..yhi).log_scale())
                    .map_err(plotting)?;
                chart
                    .configure_mesh()
                    .x_desc(if offline {
                        "iteration of the offline plan"
                    } else {
                        "simulated s"
                    })
                    .y_desc("best cost")
                    .draw()
                    .map_err(plotting)?;
                let mut shade: BTreeMap<String, usize> = BTreeMap::new();
                for (label, m, curve) in &curves {
                    let k = shade.entry(m.name().into()).or_default();
                    let base = method_color(*m);
                    let c = base.mix(1.0 - 0.25 * (*k % 3) as f64);
                    *k += 1;
                    let style = ShapeStyle::from(c).stroke_width(2);
                    chart
                        .draw_series(LineSeries::new(
                            curve.iter().map(|&(x, y)| {
                                (x, if y.is_nan() { yhi } else { y.clamp(ylo, yhi) })
                            }),
                            style,
                        ))
                        .map_err(plotting)?
                        .label(label.clone())
                        .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], style));
                }
                legend(&mut chart, SeriesLabelPosition::UpperRight)?;
            }
            Ok(())
        },
    )
}

/// Runs `urcem bench compare`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    anyhow::ensure!(
        (1..=10_000).contains(&args.seeds),
        "--seeds must be within 1..=10000, got {}",
        args.seeds
    );
    anyhow::ensure!(!args.scenes.is_empty(), "--scenes is empty");
    anyhow::ensure!(!args.methods.is_empty(), "--methods is empty");
    let cells = grid_cells(&args.grid)?;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs_n = args.jobs.unwrap_or(cpus);
    anyhow::ensure!(
        (1..=256).contains(&jobs_n),
        "--jobs must be within 1..=256, got {jobs_n}"
    );
    // Every scene loads before any episode runs: a bad name fails now, not after an hour.
    let mut scenes = BTreeMap::new();
    for s in &args.scenes {
        let path = crate::demo::scene_path(s)?;
        let scene = sim_backend::world::Scene::load(&path)
            .with_context(|| format!("loading {}", path.display()))?;
        scenes.insert(s.clone(), scene);
    }
    let mut jobs = Vec::new();
    for scene in &args.scenes {
        for cell in &cells {
            for &method in &args.methods {
                for seed in args.first_seed..args.first_seed + args.seeds {
                    jobs.push(Job {
                        scene: scene.clone(),
                        method,
                        overrides: cell.clone(),
                        seed,
                    });
                }
            }
        }
    }
    // Each episode's configuration is checked before the sweep starts (out-of-range overrides, the method).
    for j in &jobs {
        crate::episode::config(&episode_args(j, args.duration)).with_context(|| {
            format!("{} {} {}", j.scene, j.method, overrides_label(&j.overrides))
        })?;
    }
    let load_before = super::episode::load_average();
    eprintln!(
        "urcem bench compare: {} episodes ({} scenes × {} grid cells × {} methods × {} seeds from {}), {jobs_n} at a \
         time, 1 rollout thread each, {cpus} CPUs, load average {load_before}",
        jobs.len(),
        args.scenes.len(),
        cells.len(),
        args.methods.len(),
        args.seeds,
        args.first_seed
    );
    let start = Instant::now();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<Done>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let finished = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..jobs_n.min(jobs.len()) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = run_job(job, args.duration);
                    let k = finished.fetch_add(1, Ordering::Relaxed) + 1;
                    match &r {
                        Ok(d) => eprintln!(
                            "[{k}/{}] {} {} {} seed {}: {} ({:.1} s simulated, {:.1} s wall, {:.0} s elapsed)",
                            jobs.len(),
                            job.scene,
                            job.method,
                            overrides_label(&job.overrides),
                            job.seed,
                            if d.row.summary.run.success {
                                "ok".to_string()
                            } else {
                                format!(
                                    "FAILED: {}",
                                    d.row.summary.run.failure.as_deref().unwrap_or("?")
                                )
                            },
                            d.row.summary.run.duration_s,
                            d.row.summary.wall_s,
                            start.elapsed().as_secs_f64()
                        ),
                        Err(e) => eprintln!("[{k}/{}] error: {e:#}", jobs.len()),
                    }
                    if let Ok(mut v) = results.lock() {
                        v[i] = Some(r);
                    }
                }
            });
        }
    });
    let elapsed = start.elapsed().as_secs_f64();
    let results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("an episode thread panicked"))?;
    let mut done = Vec::with_capacity(results.len());
    for r in results {
        done.push(r.context("an episode did not finish")??);
    }
    let summary = summarise(&done, &scenes);
    let load_after = super::episode::load_average();
    // The result on stdout (the progress above on stderr), or on stderr beside `--json`'s object on stdout.
    let result = format!(
        "{} episodes in {elapsed:.0} s wall ({jobs_n} at a time, {cpus} CPUs; load average {load_before} before, \
         {load_after} after); planner tick times are wall clock on one rollout thread:\n{}",
        done.len(),
        table(&summary)
    );
    if args.json {
        eprint!("{result}");
    } else {
        print!("{result}");
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/bench-compare"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let rows: Vec<&Row> = done.iter().map(|d| &d.row).collect();
    let json = out.join("compare.json");
    std::fs::write(&json, serde_json::to_string_pretty(&rows)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let png = out.join("compare.png");
    draw(&png, &done, &args.scenes).with_context(|| format!("drawing {}", png.display()))?;
    let wrote = format!("wrote {} and {}", json.display(), png.display());
    if args.json {
        eprintln!("{wrote}");
    } else {
        println!("{wrote}");
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "rows": rows, "cells": summary, "jobs": jobs_n, "cpus": cpus, "elapsed_s": elapsed,
                "load_before": load_before, "load_after": load_after,
            })
        );
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_is_the_product_of_its_axes() {
        let c = grid_cells(&["batch=500,1000".into(), "iterations=1,2,4".into()]).unwrap();
        assert_eq!(c.len(), 6);
        assert_eq!(c[0].get("batch"), Some(&500));
        assert_eq!(c[0].get("iterations"), Some(&1));
        assert_eq!(c[5].get("batch"), Some(&1000));
        assert_eq!(c[5].get("iterations"), Some(&4));
        assert_eq!(grid_cells(&[]).unwrap(), vec![BTreeMap::new()]);
    }

    #[test]
    fn a_bad_grid_names_what_is_wrong() {
        let e = grid_cells(&["lambda=1".into()]).unwrap_err().to_string();
        assert!(e.contains("lambda") && e.contains("batch"), "{e}");
        let e = grid_cells(&["batch=500,x".into()]).unwrap_err().to_string();
        assert!(e.contains("`x`"), "{e}");
        let e = grid_cells(&["batch".into()]).unwrap_err().to_string();
        assert!(e.contains("KEY=V1"), "{e}");
        let e = grid_cells(&["batch=0".into()]).unwrap_err().to_string();
        assert!(e.contains("positive"), "{e}");
    }

    #[test]
    fn the_median_curve_follows_the_running_seeds() {
        let a = [(0.05, 4.0), (0.15, 2.0), (0.25, 1.0)];
        let b = [(0.05, 6.0), (0.15, 3.0)];
        let c = median_curve(&[&a, &b], 0.1);
        // At 0.1 both run (4, 6: the nearest-rank median of two, index ⌈0.5·2⌉ − 1, is the lower one); at 0.2 b
        // has ended (one of two running is still half); past a's end the curve stops.
        assert_eq!(c, vec![(0.1, 4.0), (0.2, 2.0)]);
    }
}
