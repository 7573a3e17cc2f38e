//! `urcem record`: every urcem topic into an MCAP file (zstd chunks, indexed), with Foxglove well-known channels
//! for a 3D view, and optionally a live Foxglove WebSocket server.
//!
//! Channels:
//! - `/urcem/joint_state`, `/urcem/mocap`, `/urcem/segment`, `/urcem/task`, `/urcem/status/{servo,planner,mocap,task}`
//!   (the task status when it changes, and once a second),
//!   and `/urcem/truth` (urcem-sim's `WorldTruth`, 500 Hz, when the simulator publishes it): the frames as they are (message encoding `urcem-frame-v1`, schema `urcem.<Frame>` in encoding
//!   `urcem-layout-v1`, see [`crate::ops::codec`]). `urcem replay` and `urcem report` read these.
//! - `/tf` (`foxglove.FrameTransforms`): `world → link` per URDF link, from the world model's FK of `JointState.q`.
//! - `/robot/geometry`, `/scene`, `/mocap/bodies`, `/plan/tcp_path` (`foxglove.SceneUpdate`): the robot's collision
//!   capsules, the scene file's obstacles/goals/pushables (`--scene`), the mocap bodies, the current plan's TCP path.
//! - `/plot/servo`, `/plot/planner`, `/plot/mocap`, `/plot/tracking` (JSON): numbers for Foxglove's plot panel.
//!
//! The recorder never slows a publisher: each topic's subscriber has a 64-frame buffer and iceoryx2's safe overflow
//! drops the oldest frame when it falls behind; drops are counted from the frames' sequence numbers. The 3D channels
//! are derived at `--viz-rate` (default 30 Hz); raw frames are always recorded at full rate. The file is finalised on
//! SIGINT/SIGTERM (or `--duration`); a chunk is closed and written every `--chunk-seconds` (0.5 s), so after SIGKILL
//! the file is readable up to its last complete chunk.

mod sink;
mod viz;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use foxglove::messages::{FrameTransforms, SceneUpdate};
use serde_json::json;
use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, Subscriber, SubscriberStats};
use shm_types::{
    JointState, MocapFrame, MocapStatus, OperatorCommand, PlannerStatus, ServoStatus, TaskCommand,
    TaskStatus, VelocitySegment, WorldTruth, cost_term,
};
use sim_backend::world::{Robot, Scene};

use crate::ops::codec::{self, Recorded};
use crate::ops::metrics;
use shm_types::sd_notify::Notifier;
use shm_types::signals::StopFlag;
use sink::{ChanId, Sink};

/// Arguments of `urcem record`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output file. Default: `urcem-<UTC date>-<time>.mcap` in the current directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// iceoryx2 domain of the stack to record.
    #[arg(long, default_value = Domain::DEFAULT)]
    pub domain: String,
    /// Serve a live Foxglove WebSocket view on ADDR:PORT (default 127.0.0.1:8765 when given without a value).
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8765", value_name = "ADDR:PORT")]
    pub foxglove: Option<String>,
    /// Scene file: its robot, obstacles, goals and pushable objects go into the 3D view.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Robot URDF when no scene is given (default: assets/ur5e.urdf, found as described in `urcem record --help`).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Rate of the derived 3D channels (/tf, /robot/geometry, /mocap/bodies, /plan/tcp_path), Hz.
    #[arg(long, default_value_t = 30.0)]
    pub viz_rate: f64,
    /// Do not write the derived 3D channels (raw frames and plots only).
    #[arg(long)]
    pub no_viz: bool,
    /// Close and write a chunk at least this often, s (bounds what a SIGKILL can lose).
    #[arg(long, default_value_t = 0.5)]
    pub chunk_seconds: f64,
    /// Also write the final statistics (messages per channel, drops) as JSON to this file.
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
}

/// What a recording run did, per channel.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordStats {
    /// The file written.
    pub file: PathBuf,
    /// Messages written per MCAP topic.
    pub written: BTreeMap<String, u64>,
    /// Frames lost per raw topic (sequence gaps: overflowed in the recorder's buffer, or never sent).
    pub dropped: BTreeMap<String, u64>,
    /// Frames rejected per raw topic (failed validation or wrong layout).
    pub rejected: BTreeMap<String, u64>,
    /// Publisher restarts seen per raw topic (sequence number went back).
    pub restarts: BTreeMap<String, u64>,
    /// Recording time, s.
    pub seconds: f64,
    /// CPU time of the recorder (user + system), s.
    pub cpu_seconds: f64,
    /// Why it stopped: `signal` or `duration`.
    pub stopped_by: String,
}

/// Unix-epoch ns minus CLOCK_MONOTONIC ns, to turn frame stamps into MCAP log times.
fn realtime_offset_ns() -> i128 {
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i128)
        .unwrap_or(0);
    real - monotonic_ns() as i128
}

fn cpu_seconds() -> f64 {
    let mut ru = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: `ru` is a valid, writable rusage; RUSAGE_SELF is always supported.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, ru.as_mut_ptr()) };
    if rc != 0 {
        return 0.0;
    }
    // SAFETY: getrusage succeeded and filled the struct (and it was zeroed before).
    let ru = unsafe { ru.assume_init() };
    let t = |tv: libc::timeval| tv.tv_sec as f64 + tv.tv_usec as f64 * 1e-6;
    t(ru.ru_utime) + t(ru.ru_stime)
}

/// `urcem-YYYYMMDD-HHMMSS.mcap` (UTC).
fn default_file_name() -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // civil_from_days (H. Hinnant)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    PathBuf::from(format!(
        "urcem-{y:04}{m:02}{d:02}-{:02}{:02}{:02}.mcap",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    ))
}

/// A raw topic: its subscriber and channel.
struct Topic<F: Recorded> {
    sub: Subscriber<F>,
    chan: ChanId,
}

impl<F: Recorded> Topic<F> {
    fn open(node: &shm_types::ipc::Node, sink: &mut Sink) -> anyhow::Result<Self> {
        let sub = node
            .subscriber_with_buffer::<F>(shm_types::ipc::MAX_BUFFER)
            .with_context(|| format!("subscribing to {}", F::SERVICE))?;
        Ok(Self {
            sub,
            chan: sink.add_frame_channel::<F>()?,
        })
    }
}

/// Rate limiter for derived channels.
#[derive(Debug)]
struct Every {
    period_ns: u64,
    next: u64,
}

impl Every {
    fn new(rate_hz: f64) -> Self {
        let period_ns = if rate_hz > 0.0 {
            (1e9 / rate_hz) as u64
        } else {
            u64::MAX
        };
        Self { period_ns, next: 0 }
    }
    fn due(&mut self, t: u64) -> bool {
        if t >= self.next {
            self.next = t.saturating_add(self.period_ns);
            true
        } else {
            false
        }
    }
}

/// The derived channels and what they need.
struct Viz {
    robot: Option<Robot>,
    scene: Option<Scene>,
    tf: ChanId,
    robot_geometry: ChanId,
    scene_chan: ChanId,
    bodies: ChanId,
    plan: ChanId,
    js_every: Every,
    mocap_every: Every,
    plan_every: Every,
    scene_every: Every,
}

struct Plots {
    servo: ChanId,
    planner: ChanId,
    mocap: ChanId,
    tracking: ChanId,
}

fn number_schema(title: &str, fields: &[&str]) -> serde_json::Value {
    let props: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|f| (f.to_string(), json!({"type": "number"})))
        .collect();
    json!({"title": title, "type": "object", "properties": props})
}

struct Recorder {
    sink: Sink,
    offset_ns: i128,
    js: Topic<JointState>,
    mocap: Topic<MocapFrame>,
    seg: Topic<VelocitySegment>,
    task: Topic<TaskCommand>,
    task_status: Topic<TaskStatus>,
    /// What the last recorded task status said (current id and state, newest ended id), and when: the planner
    /// publishes it every tick, the recording keeps the changes and one a second.
    last_task_status: Option<((u64, u32, u64, u32), u64)>,
    operator: Topic<OperatorCommand>,
    servo: Topic<ServoStatus>,
    planner: Topic<PlannerStatus>,
    mocap_status: Topic<MocapStatus>,
    truth: Topic<WorldTruth>,
    viz: Option<Viz>,
    plots: Plots,
    last_seg: Option<VelocitySegment>,
}

impl Recorder {
    /// Log time (Unix ns) of a frame stamped `stamp_ns` (CLOCK_MONOTONIC); the receive time when the stamp is
    /// implausible (unset, or more than 10 s away from now).
    fn log_time(&self, stamp_ns: u64, now_mono: u64) -> u64 {
        let plausible =
            stamp_ns != 0 && (stamp_ns as i128 - now_mono as i128).abs() < 10_000_000_000;
        let t = if plausible { stamp_ns } else { now_mono };
        (t as i128 + self.offset_ns).max(0) as u64
    }

    fn write_raw<F: Recorded>(
        sink: &mut Sink,
        chan: ChanId,
        log_time: u64,
        f: &F,
    ) -> anyhow::Result<()> {
        sink.write(chan, log_time, f.header().stamp_ns, codec::to_bytes(f))
    }

    /// Takes every pending frame of every topic; returns how many.
    fn drain(&mut self) -> anyhow::Result<usize> {
        let now = monotonic_ns();
        let mut n = 0;
        while let Some(f) = self.js.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.js.chan, lt, &f)?;
            self.on_joint_state(&f, lt)?;
        }
        while let Some(f) = self.mocap.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.mocap.chan, lt, &f)?;
            if let Some(v) = &mut self.viz
                && v.mocap_every.due(f.header.stamp_ns)
            {
                self.sink
                    .write_foxglove(v.bodies, lt, &viz::mocap_bodies(&f, lt))?;
            }
        }
        while let Some(f) = self.seg.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.seg.chan, lt, &f)?;
            if let Some(v) = &mut self.viz
                && let Some(robot) = &v.robot
                && v.plan_every.due(f.header.stamp_ns)
            {
                let path = viz::plan_tcp_path(robot, &f);
                self.sink
                    .write_foxglove(v.plan, lt, &viz::plan_line(&path, lt))?;
            }
            self.last_seg = Some(f);
        }
        while let Some(f) = self.task.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.task.chan, lt, &f)?;
        }
        while let Some(f) = self
            .task_status
            .sub
            .next_frame()
            .map_err(anyhow::Error::from)?
        {
            let key = (
                f.current.id,
                f.current.state,
                f.recent().first().map_or(0, |o| o.id),
                f.n_recent,
            );
            let stamp = f.header.stamp_ns;
            if self
                .last_task_status
                .is_some_and(|(k, t)| k == key && stamp.saturating_sub(t) < 1_000_000_000)
            {
                continue;
            }
            self.last_task_status = Some((key, stamp));
            n += 1;
            let lt = self.log_time(stamp, now);
            Self::write_raw(&mut self.sink, self.task_status.chan, lt, &f)?;
        }
        while let Some(f) = self
            .operator
            .sub
            .next_frame()
            .map_err(anyhow::Error::from)?
        {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.operator.chan, lt, &f)?;
        }
        while let Some(f) = self.servo.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.servo.chan, lt, &f)?;
            let v = json!({
                "period_err_us": f.period_err_ns as f64 * 1e-3,
                "period_err_max_us": f.period_err_max_ns as f64 * 1e-3,
                "tick_work_us": f.tick_work_ns as f64 * 1e-3,
                "command_latency_us": f.command_latency_ns as f64 * 1e-3,
                "overruns": f.overruns,
                "missed_ticks": f.missed_ticks,
                "watchdog_trips": f.watchdog_trips,
                "state": f.state,
                "segments_stale": f.segments_stale,
                "segments_invalid": f.segments_invalid,
                "off_plan": f.off_plan,
                "clamps": f.clamps,
            });
            self.sink.write_json(self.plots.servo, lt, &v)?;
        }
        while let Some(f) = self.planner.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.planner.chan, lt, &f)?;
            let mut m = serde_json::Map::new();
            m.insert("best_cost".into(), json!(f.best_cost));
            for (name, v) in cost_term::NAMES.iter().zip(f.cost_terms.iter()) {
                m.insert(format!("cost_{name}"), json!(v));
            }
            m.insert("min_clearance_m".into(), json!(f.min_clearance_m));
            m.insert("pos_err_m".into(), json!(f.pos_err_m));
            m.insert("rot_err_rad".into(), json!(f.rot_err_rad));
            m.insert("tick_ms".into(), json!(f.tick_ns as f64 * 1e-6));
            m.insert("goal_index".into(), json!(f.goal_index));
            m.insert("goals_reached".into(), json!(f.goals_reached));
            m.insert("invalid_obstacles".into(), json!(f.invalid_obstacles));
            self.sink
                .write_json(self.plots.planner, lt, &serde_json::Value::Object(m))?;
        }
        while let Some(f) = self
            .mocap_status
            .sub
            .next_frame()
            .map_err(anyhow::Error::from)?
        {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.mocap_status.chan, lt, &f)?;
            let v = json!({
                "latency_us": f.latency_ns as f64 * 1e-3,
                "since_last_packet_ms": f.since_last_packet_ns as f64 * 1e-6,
                "invalid_bodies": f.invalid_bodies,
                "bodies": f.bodies,
                "gaps": f.gaps,
                "drops": f.drops,
                "parse_errors": f.parse_errors,
            });
            self.sink.write_json(self.plots.mocap, lt, &v)?;
        }
        // The simulated world's truth (urcem-sim --domain): every frame, for `urcem report`'s verdict.
        while let Some(f) = self.truth.sub.next_frame().map_err(anyhow::Error::from)? {
            n += 1;
            let lt = self.log_time(f.header.stamp_ns, now);
            Self::write_raw(&mut self.sink, self.truth.chan, lt, &f)?;
        }
        Ok(n)
    }

    fn on_joint_state(&mut self, js: &JointState, lt: u64) -> anyhow::Result<()> {
        if let Some(seg) = &self.last_seg
            && let Some(err) = metrics::tracking_error(seg, &js.q, js.header.stamp_ns)
        {
            let v = json!({"tracking_err_rad": err, "safety_mode": js.safety_mode, "servo_state": js.servo_state});
            self.sink.write_json(self.plots.tracking, lt, &v)?;
        }
        let Some(v) = &mut self.viz else {
            return Ok(());
        };
        let Some(robot) = &v.robot else {
            return Ok(());
        };
        if v.js_every.due(js.header.stamp_ns) {
            self.sink.write_foxglove::<FrameTransforms>(
                v.tf,
                lt,
                &viz::frame_transforms(robot, &js.q, lt),
            )?;
            self.sink.write_foxglove::<SceneUpdate>(
                v.robot_geometry,
                lt,
                &viz::robot_geometry(robot, &js.q, lt),
            )?;
        }
        Ok(())
    }

    /// The scene's static entities, now and every 2 s (so a viewer that seeks finds them).
    fn scene_tick(&mut self, now_mono: u64) -> anyhow::Result<()> {
        let lt = self.log_time(now_mono, now_mono);
        if let Some(v) = &mut self.viz
            && let Some(scene) = &v.scene
            && v.scene_every.due(now_mono)
        {
            self.sink
                .write_foxglove(v.scene_chan, lt, &viz::scene_entities(scene, lt))?;
        }
        Ok(())
    }

    fn stats(&self) -> Vec<(String, SubscriberStats)> {
        vec![
            (codec::topic::<JointState>(), self.js.sub.stats()),
            (codec::topic::<MocapFrame>(), self.mocap.sub.stats()),
            (codec::topic::<VelocitySegment>(), self.seg.sub.stats()),
            (codec::topic::<TaskCommand>(), self.task.sub.stats()),
            (codec::topic::<TaskStatus>(), self.task_status.sub.stats()),
            (codec::topic::<OperatorCommand>(), self.operator.sub.stats()),
            (codec::topic::<ServoStatus>(), self.servo.sub.stats()),
            (codec::topic::<PlannerStatus>(), self.planner.sub.stats()),
            (codec::topic::<MocapStatus>(), self.mocap_status.sub.stats()),
            (codec::topic::<WorldTruth>(), self.truth.sub.stats()),
        ]
    }

    fn clear_wakeups(&mut self) {
        let _ = self.mocap.sub.clear_wakeups();
        let _ = self.seg.sub.clear_wakeups();
        let _ = self.task.sub.clear_wakeups();
        let _ = self.task_status.sub.clear_wakeups();
        let _ = self.operator.sub.clear_wakeups();
        let _ = self.servo.sub.clear_wakeups();
        let _ = self.planner.sub.clear_wakeups();
        let _ = self.mocap_status.sub.clear_wakeups();
        let _ = self.truth.sub.clear_wakeups();
    }
}

fn parse_addr(s: &str) -> anyhow::Result<(String, u16)> {
    let (host, port) = s
        .rsplit_once(':')
        .with_context(|| format!("--foxglove {s}: expected ADDR:PORT, e.g. 127.0.0.1:8765"))?;
    let port: u16 = port
        .parse()
        .with_context(|| format!("--foxglove {s}: port `{port}` is not a number 0..=65535"))?;
    Ok((host.trim_matches(['[', ']']).to_string(), port))
}

/// Records until a signal or `--duration`; returns the statistics. Used by `urcem demo` too.
pub fn record(args: &Args) -> anyhow::Result<RecordStats> {
    if !(args.chunk_seconds > 0.0 && args.chunk_seconds <= 60.0) {
        anyhow::bail!(
            "--chunk-seconds {}: allowed range is (0, 60] s",
            args.chunk_seconds
        );
    }
    if let Some(d) = args.duration
        && !(d > 0.0 && d.is_finite())
    {
        anyhow::bail!("--duration {d}: must be a positive number of seconds");
    }
    if !(args.viz_rate.is_finite() && args.viz_rate >= 0.0 && args.viz_rate <= 1000.0) {
        anyhow::bail!(
            "--viz-rate {}: allowed range is [0, 1000] Hz",
            args.viz_rate
        );
    }
    let stop = StopFlag::install()?;
    let notifier = Notifier::from_env().context("connecting to NOTIFY_SOCKET")?;
    let out = args.out.clone().unwrap_or_else(default_file_name);

    let scene = match &args.scene {
        Some(p) => Some(Scene::load(p).map_err(|e| anyhow::anyhow!("{e}"))?),
        None => None,
    };
    let robot = if args.no_viz {
        None
    } else {
        match crate::ops::kin::load_robot(scene.as_ref(), args.urdf.as_deref()) {
            Ok(r) => Some(r),
            Err(e) if args.urdf.is_none() => {
                tracing::warn!("no robot model, the 3D view has no arm: {e:#}");
                None
            }
            Err(e) => return Err(e),
        }
    };

    let (live_ctx, server) = match &args.foxglove {
        Some(addr) => {
            let (host, port) = parse_addr(addr)?;
            let ctx = foxglove::Context::new();
            let server = foxglove::WebSocketServer::new()
                .name("urcem")
                .bind(host.clone(), port)
                .context(&ctx)
                .start_blocking()
                .map_err(|e| {
                    anyhow::anyhow!("cannot start the Foxglove server on {host}:{port}: {e}")
                })?;
            eprintln!(
                "live view: Foxglove WebSocket on ws://{host}:{}",
                server.port()
            );
            (Some(ctx), Some(server))
        }
        None => (None, None),
    };

    let domain = Domain::new(&args.domain)?;
    let node = domain.node("urcem-recorder")?;
    let mut sink = Sink::create(&out, live_ctx.clone())?;
    let offset_ns = realtime_offset_ns();
    let start_mono = monotonic_ns();
    sink.metadata(
        "urcem.recording",
        BTreeMap::from([
            ("domain".into(), args.domain.clone()),
            ("recorder_version".into(), env!("CARGO_PKG_VERSION").into()),
            ("start_monotonic_ns".into(), start_mono.to_string()),
            ("realtime_minus_monotonic_ns".into(), offset_ns.to_string()),
            (
                "scene".into(),
                args.scene
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
            ),
            ("message_encoding".into(), codec::MESSAGE_ENCODING.into()),
        ]),
    )?;

    let js = Topic::open(&node, &mut sink)?;
    let mocap = Topic::open(&node, &mut sink)?;
    let seg = Topic::open(&node, &mut sink)?;
    let task = Topic::open(&node, &mut sink)?;
    let task_status = Topic::open(&node, &mut sink)?;
    let operator = Topic::open(&node, &mut sink)?;
    let servo = Topic::open(&node, &mut sink)?;
    let planner = Topic::open(&node, &mut sink)?;
    let mocap_status = Topic::open(&node, &mut sink)?;
    let truth = Topic::open(&node, &mut sink)?;
    let plots = Plots {
        servo: sink.add_json_channel(
            "/plot/servo",
            "urcem.plot.Servo",
            &number_schema(
                "servo loop",
                &[
                    "period_err_us",
                    "period_err_max_us",
                    "tick_work_us",
                    "command_latency_us",
                    "overruns",
                    "missed_ticks",
                    "watchdog_trips",
                    "state",
                    "segments_stale",
                    "segments_invalid",
                    "off_plan",
                    "clamps",
                ],
            ),
        )?,
        planner: {
            let mut fields: Vec<String> = cost_term::NAMES
                .iter()
                .map(|n| format!("cost_{n}"))
                .collect();
            fields.extend(
                [
                    "best_cost",
                    "min_clearance_m",
                    "pos_err_m",
                    "rot_err_rad",
                    "tick_ms",
                    "goal_index",
                    "goals_reached",
                    "invalid_obstacles",
                ]
                .map(String::from),
            );
            let refs: Vec<&str> = fields.iter().map(String::as_str).collect();
            sink.add_json_channel(
                "/plot/planner",
                "urcem.plot.Planner",
                &number_schema("planner", &refs),
            )?
        },
        mocap: sink.add_json_channel(
            "/plot/mocap",
            "urcem.plot.Mocap",
            &number_schema(
                "mocap ingest",
                &[
                    "latency_us",
                    "since_last_packet_ms",
                    "invalid_bodies",
                    "bodies",
                    "gaps",
                    "drops",
                    "parse_errors",
                ],
            ),
        )?,
        tracking: sink.add_json_channel(
            "/plot/tracking",
            "urcem.plot.Tracking",
            &number_schema(
                "tracking",
                &["tracking_err_rad", "safety_mode", "servo_state"],
            ),
        )?,
    };
    let viz = if args.no_viz {
        None
    } else {
        Some(Viz {
            tf: sink.add_foxglove_channel::<FrameTransforms>("/tf")?,
            robot_geometry: sink.add_foxglove_channel::<SceneUpdate>("/robot/geometry")?,
            scene_chan: sink.add_foxglove_channel::<SceneUpdate>("/scene")?,
            bodies: sink.add_foxglove_channel::<SceneUpdate>("/mocap/bodies")?,
            plan: sink.add_foxglove_channel::<SceneUpdate>("/plan/tcp_path")?,
            robot,
            scene,
            js_every: Every::new(args.viz_rate),
            mocap_every: Every::new(args.viz_rate),
            plan_every: Every::new(args.viz_rate),
            scene_every: Every::new(0.5),
        })
    };
    let mut rec = Recorder {
        sink,
        offset_ns,
        js,
        mocap,
        seg,
        task,
        task_status,
        last_task_status: None,
        operator,
        servo,
        planner,
        mocap_status,
        truth,
        viz,
        plots,
        last_seg: None,
    };
    rec.sink.flush()?;
    notifier.ready().context("sending READY=1")?;
    eprintln!("recording domain `{}` into {}", args.domain, out.display());

    let started = Instant::now();
    let deadline = args.duration.map(|d| started + Duration::from_secs_f64(d));
    let chunk_period = Duration::from_secs_f64(args.chunk_seconds);
    let mut last_flush = Instant::now();
    let watchdog_period = notifier.watchdog_interval();
    let mut last_watchdog = Instant::now();
    if watchdog_period.is_some()
        && let Err(e) = notifier.watchdog()
    {
        tracing::warn!("sending WATCHDOG=1: {e}");
    }
    let cpu0 = cpu_seconds();
    let stopped_by = loop {
        if stop.is_set() {
            break "signal";
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            break "duration";
        }
        // JointState is the heartbeat of the stack (125 Hz); everything else is drained at the same time, and at
        // least every 4 ms when nothing publishes joint states.
        let _ = rec.js.sub.wait(Duration::from_millis(4));
        rec.clear_wakeups();
        rec.drain()?;
        rec.scene_tick(monotonic_ns())?;
        if last_flush.elapsed() >= chunk_period {
            rec.sink.flush()?;
            last_flush = Instant::now();
        }
        if let Some(p) = watchdog_period
            && last_watchdog.elapsed() >= p
        {
            if let Err(e) = notifier.watchdog() {
                tracing::warn!("sending WATCHDOG=1: {e}");
            }
            last_watchdog = Instant::now();
        }
    };
    let _ = notifier.stopping();
    // Frames that arrived while stopping.
    rec.drain()?;
    let seconds = started.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let mut stats = RecordStats {
        file: out.clone(),
        written: rec.sink.counts(),
        seconds,
        cpu_seconds: cpu,
        stopped_by: stopped_by.into(),
        ..Default::default()
    };
    for (topic, s) in rec.stats() {
        stats.dropped.insert(topic.clone(), s.gaps);
        stats.rejected.insert(topic.clone(), s.rejected.total());
        stats.restarts.insert(topic, s.restarts);
    }
    // One line for the logs (a demo's recorder.log): the recorder's own overhead and whether it kept up.
    tracing::info!(
        seconds = format_args!("{seconds:.1}"),
        cpu_percent_of_one_core = format_args!("{:.1}", 100.0 * cpu / seconds.max(1e-9)),
        written = stats.written.values().sum::<u64>(),
        dropped = stats.dropped.values().sum::<u64>(),
        rejected = stats.rejected.values().sum::<u64>(),
        stopped_by,
        "recorder stopped"
    );
    let mut meta = BTreeMap::new();
    meta.insert("seconds".into(), format!("{seconds:.3}"));
    meta.insert("cpu_seconds".into(), format!("{cpu:.3}"));
    meta.insert("stopped_by".into(), stopped_by.into());
    for (t, n) in &stats.written {
        meta.insert(format!("written{t}"), n.to_string());
    }
    for (t, n) in &stats.dropped {
        meta.insert(format!("dropped{t}"), n.to_string());
    }
    for (t, n) in &stats.rejected {
        meta.insert(format!("rejected{t}"), n.to_string());
    }
    rec.sink.metadata("urcem.recorder_stats", meta)?;
    rec.sink.finish()?;
    if let Some(s) = server {
        let _ = s.stop();
    }
    Ok(stats)
}

/// Prints the statistics as a table.
pub fn print_stats(stats: &RecordStats) {
    println!(
        "recorded {} in {:.1} s (stopped by {}), recorder CPU {:.1} % of one core",
        stats.file.display(),
        stats.seconds,
        stats.stopped_by,
        100.0 * stats.cpu_seconds / stats.seconds.max(1e-9)
    );
    println!(
        "{:<26} {:>10} {:>9} {:>9}",
        "channel", "written", "dropped", "rejected"
    );
    for (topic, n) in &stats.written {
        let d = stats
            .dropped
            .get(topic)
            .map(u64::to_string)
            .unwrap_or_else(|| "-".into());
        let r = stats
            .rejected
            .get(topic)
            .map(u64::to_string)
            .unwrap_or_else(|| "-".into());
        println!("{topic:<26} {n:>10} {d:>9} {r:>9}");
    }
}

/// `urcem record`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let stats = record(&args)?;
    print_stats(&stats);
    if let Some(p) = &args.stats_json {
        std::fs::write(p, serde_json::to_string_pretty(&stats)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(0)
}
