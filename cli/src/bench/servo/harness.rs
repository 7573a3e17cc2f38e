//! The servo bench's harness: the 125 Hz loop on its own thread against urcem-sim (or a robot), test_support's
//! planner stand-in publishing segments, CPU load threads beside it, and the recorder of every tick.

use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use rt_loop::config::ServoConfig;
use shm_types::ipc::Domain;
use test_support::segments::SegmentSource;
use test_support::sim::{Sim, find_sim};

/// `n` threads that spin for CPU load until dropped.
#[derive(Debug)]
pub struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Load {
    /// Starts `n` busy threads at the default scheduler.
    pub fn start(n: usize) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let threads = (0..n)
            .map(|i| {
                let s = stop.clone();
                std::thread::Builder::new()
                    .name(format!("load-{i}"))
                    .spawn(move || {
                        rt_loop::rt::set_normal();
                        let mut x = 1u64;
                        while !s.load(Ordering::Relaxed) {
                            for _ in 0..10_000 {
                                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                            }
                            std::hint::black_box(x);
                        }
                    })
                    .expect("spawning a load thread")
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

// The `p`-quantile of sorted samples: urcem's one definition.
use shm_types::stats::nearest_rank as quantile;

/// Settings of one servo bench run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Measured duration, s (after the arm starts following).
    pub seconds: f64,
    /// An existing robot or sim to use instead of starting urcem-sim.
    pub robot: Option<String>,
    /// SCHED_FIFO priority of the loop thread (0: default scheduler).
    pub fifo: i32,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// Busy threads running beside the loop.
    pub load_threads: usize,
    /// The urcem-sim binary (default: [`find_sim`]).
    pub sim_bin: Option<PathBuf>,
    /// Loopback address for the started sim.
    pub ip: IpAddr,
    /// iceoryx2 domain.
    pub domain: String,
    /// One segment per this many JointStates (125 Hz / every).
    pub segment_every: u64,
}

/// What a bench run measured. Period error = wake-up time − deadline.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    /// Ticks measured.
    pub ticks: u64,
    /// Period error percentiles and maximum, µs.
    pub period_err_us: [f64; 4],
    /// Ticks that woke a period or more late.
    pub overruns: u64,
    /// Whole periods skipped.
    pub missed_ticks: u64,
    /// Tick work (wake to command written), p50/p99/max, µs.
    pub work_us: [f64; 3],
    /// Segment publication to command on the wire, p50/p99/max, µs.
    pub latency_us: [f64; 3],
    /// Segments accepted while measuring.
    pub segments: u64,
    /// SCHED_FIFO priority actually in effect.
    pub fifo_applied: i32,
    /// Busy threads beside the loop.
    pub load_threads: usize,
    /// State transitions while measuring (0 = followed throughout).
    pub transitions: u64,
}

struct Recorder {
    recording: Arc<AtomicBool>,
    following: Arc<AtomicBool>,
    err: Vec<i64>,
    work: Vec<u64>,
    latency: Vec<u64>,
    overruns: u64,
    missed: u64,
    transitions: u64,
}

impl rt_loop::runner::Observer for Recorder {
    fn on_tick(&mut self, rec: &rt_loop::runner::TickRecord, out: &rt_loop::tick::TickOutput) {
        if out.status.state == shm_types::ServoState::Following as u32 {
            self.following.store(true, Ordering::Relaxed);
        }
        if !self.recording.load(Ordering::Relaxed) || self.err.len() == self.err.capacity() {
            return;
        }
        self.err.push(rec.wake_ns as i64 - rec.deadline_ns as i64);
        self.work.push(rec.written_ns - rec.wake_ns);
        if let Some(l) = rec.latency_ns
            && self.latency.len() < self.latency.capacity()
        {
            self.latency.push(l);
        }
        self.overruns += (rec.missed > 0) as u64;
        self.missed += rec.missed;
        self.transitions += out.transition.is_some() as u64;
    }
}

/// The servo config of the bench (test_support's, shared with the servo's tests against urcem-sim), for a robot at
/// `host`.
fn sim_config(host: &str, domain: &str, fifo: i32, cpu: Option<usize>) -> ServoConfig {
    ServoConfig::from_toml(
        &test_support::sim::servo_config_toml(host, domain, fifo, cpu),
        Path::new("<bench>"),
    )
    .expect("the bench's own config is valid")
}

/// Runs the servo loop against urcem-sim (or `robot`) with a segment source and CPU load; measures.
pub fn run_bench(o: &BenchOptions) -> anyhow::Result<Report> {
    let _sim = match &o.robot {
        Some(_) => None,
        None => {
            let bin = o
                .sim_bin
                .clone()
                .or_else(find_sim)
                .context(
                    "urcem-sim not found: build it (cargo build -p sim_backend --bin urcem-sim) or set URCEM_SIM",
                )?;
            Some(Sim::start(&bin, o.ip, &[])?)
        }
    };
    let host = o.robot.clone().unwrap_or_else(|| o.ip.to_string());
    let cfg = sim_config(&host, &o.domain, o.fifo, o.cpu);
    let endpoints = rt_loop::io::Endpoints::from_config(&cfg)?;
    let source = SegmentSource::start(&o.domain, o.segment_every)?;
    let stop = Arc::new(AtomicBool::new(false));
    let recording = Arc::new(AtomicBool::new(false));
    let following = Arc::new(AtomicBool::new(false));
    let cap = (o.seconds * cfg.servo.rate_hz) as usize + 16;
    let (s, r, f) = (stop.clone(), recording.clone(), following.clone());
    let domain = o.domain.clone();
    let loop_thread = std::thread::Builder::new()
        .name("servo-loop".into())
        .spawn(
            move || -> anyhow::Result<(Recorder, rt_loop::rt::Applied)> {
                let applied = rt_loop::rt::apply(&cfg.realtime);
                let node = Domain::new(&domain).and_then(|d| d.node("urcem-servo"))?;
                let mut ports = rt_loop::runner::Ports::open(&node)?;
                let mut rec = Recorder {
                    recording: r,
                    following: f,
                    err: Vec::with_capacity(cap),
                    work: Vec::with_capacity(cap),
                    latency: Vec::with_capacity(cap),
                    overruns: 0,
                    missed: 0,
                    transitions: 0,
                };
                rt_loop::runner::run(&cfg, endpoints, &mut ports, &s, &mut rec)?;
                Ok((rec, applied))
            },
        )
        .context("starting the servo loop's thread")?;
    // Wait for the arm to follow, then load the machine and measure.
    let t0 = Instant::now();
    while !following.load(Ordering::Relaxed) {
        if t0.elapsed() > Duration::from_secs(20) || loop_thread.is_finished() {
            stop.store(true, Ordering::Relaxed);
            let _ = loop_thread.join();
            bail!("the servo never started following (robot not reachable or not ready?)");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let load = Load::start(o.load_threads);
    std::thread::sleep(Duration::from_millis(200));
    let published0 = source.published.load(Ordering::Relaxed);
    recording.store(true, Ordering::Relaxed);
    std::thread::sleep(Duration::from_secs_f64(o.seconds));
    recording.store(false, Ordering::Relaxed);
    let published = source.published.load(Ordering::Relaxed) - published0;
    drop(load);
    stop.store(true, Ordering::Relaxed);
    let (rec, applied) = loop_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the servo loop panicked"))??;
    drop(source);
    let mut err = rec.err.clone();
    err.sort_unstable();
    let mut work = rec.work.clone();
    work.sort_unstable();
    let mut lat = rec.latency.clone();
    lat.sort_unstable();
    let us = |v: Option<i64>| v.map(|x| x as f64 / 1e3).unwrap_or(f64::NAN);
    let usu = |v: Option<u64>| v.map(|x| x as f64 / 1e3).unwrap_or(f64::NAN);
    let _ = published;
    Ok(Report {
        ticks: err.len() as u64,
        period_err_us: [
            us(quantile(&err, 0.5)),
            us(quantile(&err, 0.99)),
            us(quantile(&err, 0.999)),
            us(err.last().copied()),
        ],
        overruns: rec.overruns,
        missed_ticks: rec.missed,
        work_us: [
            usu(quantile(&work, 0.5)),
            usu(quantile(&work, 0.99)),
            usu(work.last().copied()),
        ],
        latency_us: [
            usu(quantile(&lat, 0.5)),
            usu(quantile(&lat, 0.99)),
            usu(lat.last().copied()),
        ],
        segments: lat.len() as u64,
        fifo_applied: applied.fifo_priority,
        load_threads: o.load_threads,
        transitions: rec.transitions,
    })
}
