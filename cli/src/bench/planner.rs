//! `urcem bench planner`: MPC-style ticks of the planner node on a scene, warm-started, the state advancing along
//! the published segment by one servo period per tick; prints median, p99 and max tick time with the configuration.
//! `--method` picks the optimizer (cem, icem, mppi; default the scene's). `--sweep` reproduces the thesis'
//! performance study (batch 500–5000, steps 8–53, iterations 1–46) for each method (or the one given) as a table and
//! a PNG, with the thesis' own GPU tick times beside the batch points it reports.

use super::stats::Summary;
use anyhow::Context;
use planner::bernstein::DOF;
use planner::{Method, NodeConfig, NodeTick, Overrides, PlannerNode, SegmentKind};
use plotters::prelude::*;

use crate::report::{Area, legend, plotting, png};
use shm_types::{JointState, ServoState};
use sim_backend::world::Scene;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `urcem bench planner`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene file or name in config/scenes/ (default: collision_avoidance).
    #[arg(long, default_value = "collision_avoidance")]
    scene: PathBuf,
    /// Optimizer: cem, icem or mppi (default: the scene's `[planner] method`; with --sweep: all three).
    #[arg(long)]
    method: Option<Method>,
    /// Samples per iteration (default: the scene's).
    #[arg(long)]
    batch: Option<usize>,
    /// Grid steps over the horizon (default: the scene's).
    #[arg(long)]
    steps: Option<usize>,
    /// Iterations per tick (default: the scene's).
    #[arg(long)]
    iterations: Option<usize>,
    /// Step length in seconds (default: the scene's).
    #[arg(long)]
    dt: Option<f64>,
    /// Rayon threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Ticks to time (the sweep times at most 30 per point).
    #[arg(long, default_value_t = 500)]
    ticks: usize,
    /// Time between ticks: the state advances along the plan by this much (s); the servo period.
    #[arg(long, default_value_t = 0.008)]
    period: f64,
    /// Run the thesis' performance study instead (a table and a PNG in --out).
    #[arg(long)]
    sweep: bool,
    /// Output directory of the sweep (default: out/bench-planner).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The thesis' GPU tick times (ms) of its CEM at these batch sizes (its performance study, steps 8, 1 iteration).
const THESIS_GPU_MS: [(usize, f64); 4] = [(500, 16.7), (1000, 31.4), (2000, 52.0), (5000, 131.0)];

/// The thesis' GPU tick time for a point of the batch sweep, if it reports one.
pub(super) fn thesis_gpu_ms(batch: usize, steps: usize, iterations: usize) -> Option<f64> {
    if steps != 8 || iterations != 1 {
        return None;
    }
    THESIS_GPU_MS
        .iter()
        .find(|(b, _)| *b == batch)
        .map(|(_, ms)| *ms)
}

/// Tick times of one configuration (ms).
#[derive(Debug, Clone, serde::Serialize)]
struct Timing {
    #[serde(serialize_with = "method_name")]
    method: Method,
    batch: usize,
    steps: usize,
    iterations: usize,
    threads: usize,
    ticks: usize,
    median_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    mean_ms: f64,
    first_ms: f64,
    tenth_ms: f64,
    final_cost: f64,
    /// The thesis' GPU time for this configuration (its CEM), where it reports one.
    thesis_gpu_ms: Option<f64>,
}

fn method_name<S: serde::Serializer>(m: &Method, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(m.name())
}

/// Runs `ticks` warm-started ticks of the planner node (what urcem-planner runs per JointState: goal sequencing,
/// the state at effect, one CEM tick, the segment); the next state is the servo's sample of the segment one `period`
/// later, as if the arm followed it perfectly.
fn run_ticks(
    scene: &Scene,
    ov: &Overrides,
    threads: usize,
    ticks: usize,
    period: f64,
) -> anyhow::Result<Timing> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot build the thread pool")?;
    pool.install(|| {
        let cfg = NodeConfig {
            overrides: *ov,
            advance_goals: NodeConfig::advances_goals(scene),
            ..NodeConfig::default()
        };
        let mut node = PlannerNode::new(scene, &cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(
            scene.start_q.len() == DOF,
            "scene start_q must have {DOF} values"
        );
        let mut js = JointState::default();
        js.q.copy_from_slice(&scene.start_q);
        js.header.stamp_ns = 1_000_000_000;
        js.servo_state = ServoState::Ready as u32;
        let period_ns = (period * 1e9).round() as u64;
        let mut times = Vec::with_capacity(ticks);
        let mut final_cost = f64::NAN;
        let mut out = Box::new(NodeTick {
            segment: Default::default(),
            status: Default::default(),
            kind: SegmentKind::Plan,
        });
        for k in 0..ticks {
            // Tracked obstacles seen where the scene puts them (a planner without mocap would hold the arm).
            let frame = planner::node::mocap::scene_frame(scene, k as u64, js.header.stamp_ns);
            let t = Instant::now();
            node.tick_into(&js, &[frame], None, &mut out)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            final_cost = out.segment.cost;
            // The servo follows the segment: the next state is its sample one period later.
            js.header.seq = k as u64 + 1;
            js.header.stamp_ns += period_ns;
            let seg = &out.segment;
            let s = rt_loop::segment::sample(seg, true, js.header.stamp_ns);
            js.q = s.q;
            js.qd = s.qd;
            js.qd_cmd = s.qd;
            js.qdd_cmd = s.qdd;
            js.segment_seq = seg.header.seq;
            js.servo_state = ServoState::Following as u32;
        }
        let planner = node.planner();
        let first_ms = times.first().copied().unwrap_or(f64::NAN);
        let tenth_ms = times.get(9).copied().unwrap_or(f64::NAN);
        let s = Summary::of(&mut times);
        let cfg = *planner.config();
        Ok(Timing {
            method: planner.method(),
            batch: cfg.batch,
            steps: planner.steps(),
            iterations: cfg.iterations,
            threads,
            ticks,
            median_ms: s.p50,
            p99_ms: s.p99,
            max_ms: s.max,
            mean_ms: s.mean,
            first_ms,
            tenth_ms,
            final_cost,
            thesis_gpu_ms: thesis_gpu_ms(cfg.batch, planner.steps(), cfg.iterations),
        })
    })
}

fn row(t: &Timing) -> String {
    let thesis = t
        .thesis_gpu_ms
        .map_or_else(|| format!("{:>8}", "-"), |ms| format!("{ms:>8.1}"));
    format!(
        "{:>6} {:>6} {:>6} {:>5} {:>4} {:>6} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {thesis}",
        t.method.name(),
        t.batch,
        t.steps,
        t.iterations,
        t.threads,
        t.ticks,
        t.median_ms,
        t.p99_ms,
        t.max_ms,
        t.first_ms,
        t.tenth_ms,
    )
}

const HEADER: &str = "method  batch  steps  iter  thr  ticks    median       p99       max     first     tenth  thesis GPU  (ms)";

/// Runs `urcem bench planner`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    anyhow::ensure!(
        (1..=64).contains(&args.threads),
        "--threads {} out of range 1..=64",
        args.threads
    );
    anyhow::ensure!(args.ticks >= 1, "--ticks must be at least 1");
    anyhow::ensure!(
        args.period.is_finite() && args.period > 0.0 && args.period < 1.0,
        "--period {} s out of range (0, 1)",
        args.period
    );
    let path = crate::plan::resolve_scene(&args.scene);
    let scene = Scene::load(&path).map_err(|e| anyhow::anyhow!("{e}"))?;
    if args.sweep {
        return sweep(&args, &scene);
    }
    let ov = Overrides {
        method: args.method,
        batch: args.batch,
        steps: args.steps,
        iterations: args.iterations,
        dt: args.dt,
        ..Default::default()
    };
    let t = run_ticks(&scene, &ov, args.threads, args.ticks, args.period)?;
    eprintln!(
        "planner ticks on {} (period {} s, warm-started):",
        scene.name, args.period
    );
    eprintln!("{HEADER}");
    eprintln!("{}", row(&t));
    if args.json {
        let mut j = serde_json::to_value(&t)?;
        j["scene"] = serde_json::json!(scene.name);
        println!("{j}");
    } else {
        println!(
            "{}: median {:.3} ms, p99 {:.3} ms, max {:.3} ms (first tick {:.3} ms, tenth {:.3} ms)",
            t.method, t.median_ms, t.p99_ms, t.max_ms, t.first_ms, t.tenth_ms
        );
    }
    Ok(0)
}

/// One point of the study: (batch, steps, iterations).
type Point = (usize, usize, usize);

/// The thesis' study: (name of the swept parameter, its points).
fn study() -> [(&'static str, Vec<Point>); 3] {
    [
        (
            "batch",
            [500, 1000, 2000, 3000, 4000, 5000]
                .iter()
                .map(|&b| (b, 8, 1))
                .collect(),
        ),
        (
            "steps",
            [8, 13, 23, 33, 43, 53]
                .iter()
                .map(|&s| (1000, s, 1))
                .collect(),
        ),
        (
            "iterations",
            [1, 6, 16, 26, 36, 46]
                .iter()
                .map(|&i| (1000, 8, i))
                .collect(),
        ),
    ]
}

fn sweep(args: &Args, scene: &Scene) -> anyhow::Result<u8> {
    let ticks = args.ticks.min(30);
    let methods: Vec<Method> = args.method.map_or(Method::ALL.to_vec(), |m| vec![m]);
    let mut groups: Vec<(&str, Vec<Timing>)> = Vec::new();
    let mut all = Vec::new();
    eprintln!(
        "planner performance study on {} ({} threads, {ticks} ticks each, period {} s; thesis GPU: its CEM):",
        scene.name, args.threads, args.period
    );
    eprintln!("{HEADER}");
    for (name, points) in study() {
        let mut v = Vec::new();
        for &m in &methods {
            for &(batch, steps, iterations) in &points {
                let ov = Overrides {
                    method: Some(m),
                    batch: Some(batch),
                    steps: Some(steps),
                    iterations: Some(iterations),
                    dt: args.dt,
                    ..Default::default()
                };
                let t = run_ticks(scene, &ov, args.threads, ticks, args.period)?;
                eprintln!("{}", row(&t));
                all.push(t.clone());
                v.push(t);
            }
        }
        groups.push((name, v));
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/bench-planner"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let png = out.join("sweep.png");
    draw_sweep(&png, &groups, &methods).with_context(|| format!("drawing {}", png.display()))?;
    eprintln!("wrote {}", png.display());
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "scene": scene.name, "sweep": all, "png": png })
        );
    }
    Ok(0)
}

pub(super) fn method_color(m: Method) -> RGBColor {
    match m {
        Method::Cem => BLUE,
        Method::Icem => RGBColor(0, 150, 0),
        Method::Mppi => RED,
    }
}

fn draw_sweep(
    path: &std::path::Path,
    groups: &[(&str, Vec<Timing>)],
    methods: &[Method],
) -> anyhow::Result<()> {
    png(path, (1500, 500), |root: &Area<'_>| {
        let panels = root.split_evenly((1, groups.len().max(1)));
        for (area, (name, v)) in panels.iter().zip(groups) {
            let x = |t: &Timing| match *name {
                "batch" => t.batch as f64,
                "steps" => t.steps as f64,
                _ => t.iterations as f64,
            };
            let xmax = v.iter().map(x).fold(1.0, f64::max) * 1.05;
            let ymax = v
                .iter()
                .map(|t| t.p99_ms.max(t.thesis_gpu_ms.unwrap_or(0.0)))
                .fold(0.1, f64::max)
                * 1.1;
            let mut chart = ChartBuilder::on(area)
                .caption(format!("tick time vs {name}"), ("sans-serif", 20))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..xmax, 0.0..ymax)
                .map_err(plotting)?;
            chart
                .configure_mesh()
                .x_desc(*name)
                .y_desc("ms")
                .draw()
                .map_err(plotting)?;
            for &m in methods {
                let c = method_color(m);
                let pts: Vec<&Timing> = v.iter().filter(|t| t.method == m).collect();
                chart
                    .draw_series(LineSeries::new(
                        pts.iter().map(|t| (x(t), t.median_ms)),
                        c.stroke_width(2),
                    ))
                    .map_err(plotting)?
                    .label(format!("{m} median"))
                    .legend(move |(a, b)| {
                        PathElement::new(vec![(a, b), (a + 20, b)], c.stroke_width(2))
                    });
                chart
                    .draw_series(DashedLineSeries::new(
                        pts.iter().map(|t| (x(t), t.p99_ms)),
                        6,
                        4,
                        c.into(),
                    ))
                    .map_err(plotting)?
                    .label(format!("{m} p99"))
                    .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 20, b)], c));
            }
            let thesis: Vec<(f64, f64)> = v
                .iter()
                .filter(|t| t.method == methods[0])
                .filter_map(|t| t.thesis_gpu_ms.map(|ms| (x(t), ms)))
                .collect();
            if !thesis.is_empty() {
                chart
                    .draw_series(
                        thesis
                            .iter()
                            .map(|&p| Cross::new(p, 6, BLACK.stroke_width(2))),
                    )
                    .map_err(plotting)?
                    .label("thesis GPU (CEM)")
                    .legend(|(a, b)| Cross::new((a + 10, b), 5, BLACK.stroke_width(2)));
            }
            legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_gpu_times_only_beside_the_batch_points_it_reports() {
        assert_eq!(thesis_gpu_ms(500, 8, 1), Some(16.7));
        assert_eq!(thesis_gpu_ms(5000, 8, 1), Some(131.0));
        assert_eq!(thesis_gpu_ms(3000, 8, 1), None);
        assert_eq!(thesis_gpu_ms(1000, 13, 1), None);
        assert_eq!(thesis_gpu_ms(1000, 8, 6), None);
    }

    #[test]
    fn the_study_covers_the_thesis_ranges() {
        let s = study();
        assert_eq!(s[0].1.first(), Some(&(500, 8, 1)));
        assert_eq!(s[0].1.last(), Some(&(5000, 8, 1)));
        assert_eq!(s[1].1.last(), Some(&(1000, 53, 1)));
        assert_eq!(s[2].1.last(), Some(&(1000, 8, 46)));
    }
}
