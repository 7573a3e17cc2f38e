//! Helpers of the operations e2e tests (`ops_*.rs`): the `urcem` binary, the repo venv's Python, unique iceoryx2
//! domains, a synthetic publisher of every urcem topic at the real rates, and an independent MCAP reader (the Python
//! `mcap` package).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{
    BODY_VALID, BodyRole, BodyShape, Frame, JointState, MocapFrame, MocapStatus, PlannerStatus,
    ServoStatus, TaskCommand, VelocitySegment,
};

/// The repository root.
pub use test_support::repo as repo_root;

/// The `urcem` binary of the same target directory and profile as this test; built if missing.
pub fn urcem_bin() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    // <target>/<profile>/deps/<test>-<hash>
    let profile_dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    let bin = profile_dir.join("urcem");
    static BUILD: std::sync::Once = std::sync::Once::new();
    BUILD.call_once(|| {
        if bin.is_file() {
            return;
        }
        let profile = profile_dir
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let profile = if profile == "debug" {
            "dev".to_string()
        } else {
            profile
        };
        let target = profile_dir.parent().unwrap();
        let status = Command::new(env!("CARGO"))
            .args(["build", "-p", "urcem", "--profile", &profile])
            .env("CARGO_TARGET_DIR", target)
            .current_dir(repo_root())
            .status()
            .expect("running cargo build -p urcem");
        assert!(
            status.success(),
            "cargo build -p urcem --profile {profile} failed"
        );
    });
    assert!(bin.is_file(), "urcem binary not found at {}", bin.display());
    bin
}

/// A workspace binary of the same target directory and profile as this test (`package`'s `bin`, with `features`);
/// built if missing, like [`urcem_bin`].
pub fn workspace_bin(package: &str, bin: &str, features: &[&str]) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    let path = profile_dir.join(bin);
    if !path.is_file() {
        let profile = profile_dir.file_name().unwrap().to_string_lossy();
        let profile = if profile == "debug" { "dev" } else { &profile };
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "-p", package, "--bin", bin, "--profile", profile])
            .env("CARGO_TARGET_DIR", profile_dir.parent().unwrap())
            .current_dir(repo_root());
        if !features.is_empty() {
            cmd.args(["--features", &features.join(",")]);
        }
        let status = cmd.status().expect("running cargo build");
        assert!(
            status.success(),
            "cargo build -p {package} --bin {bin} --profile {profile} failed"
        );
    }
    assert!(path.is_file(), "{bin} not found at {}", path.display());
    path
}

/// A loopback address of this test process's own (127.79.x.y), so servers of parallel tests never share ports.
pub fn loopback_for_test(k: u8) -> std::net::Ipv4Addr {
    let pid = std::process::id();
    std::net::Ipv4Addr::new(
        127,
        79u8.wrapping_add(k),
        ((pid >> 8) & 0xff) as u8,
        ((pid & 0xff) as u8).max(1),
    )
}

/// Waits until a TCP port accepts connections (a server child has started), at most `timeout`.
pub fn wait_for_port(addr: std::net::SocketAddr, timeout: Duration, child: &mut ChildGuard) {
    let t0 = Instant::now();
    while std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
        if let Some(s) = child.child().try_wait().unwrap() {
            panic!("server exited ({s}) before listening on {addr}");
        }
        assert!(
            t0.elapsed() < timeout,
            "nothing listens on {addr} after {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub use test_support::venv_python as python;

/// A domain name unique to this test and process (iceoryx2 resources of parallel tests never meet).
pub fn unique_domain(tag: &str) -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    format!("ops{tag}{}x{n}", std::process::id())
}

/// A fresh temporary directory.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("urcem-{}-{}", unique_domain(tag), monotonic_ns()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Rates (Hz) of the synthetic publisher.
#[derive(Debug, Clone, Copy)]
pub struct Rates {
    /// JointState (servo tick).
    pub joint_state: f64,
    /// ServoStatus.
    pub servo: f64,
    /// VelocitySegment (planner ticks).
    pub segment: f64,
    /// PlannerStatus.
    pub planner: f64,
    /// MocapFrame.
    pub mocap: f64,
    /// MocapStatus.
    pub mocap_status: f64,
    /// Bodies per MocapFrame.
    pub bodies: u32,
}

impl Rates {
    /// The real rates of a running stack: the servo's 125 Hz JointState and status, the planner's segments and status
    /// at its 50 Hz tick, mocap at the mocap system's 120 Hz.
    pub const REAL: Rates = Rates {
        joint_state: 125.0,
        servo: 125.0,
        segment: 50.0,
        planner: 50.0,
        mocap: 120.0,
        mocap_status: 120.0,
        bodies: 4,
    };
}

/// Frames published per topic by [`Publisher`].
#[derive(Debug, Default)]
pub struct Published {
    pub joint_state: AtomicU64,
    pub servo: AtomicU64,
    pub segment: AtomicU64,
    pub planner: AtomicU64,
    pub mocap: AtomicU64,
    pub mocap_status: AtomicU64,
    pub task: AtomicU64,
}

impl Published {
    /// (MCAP topic, count) for every raw topic.
    pub fn by_topic(&self) -> Vec<(&'static str, u64)> {
        vec![
            (
                "/urcem/joint_state",
                self.joint_state.load(Ordering::SeqCst),
            ),
            ("/urcem/status/servo", self.servo.load(Ordering::SeqCst)),
            ("/urcem/segment", self.segment.load(Ordering::SeqCst)),
            ("/urcem/status/planner", self.planner.load(Ordering::SeqCst)),
            ("/urcem/mocap", self.mocap.load(Ordering::SeqCst)),
            (
                "/urcem/status/mocap",
                self.mocap_status.load(Ordering::SeqCst),
            ),
            ("/urcem/task", self.task.load(Ordering::SeqCst)),
        ]
    }
}

/// A thread publishing every urcem topic of a domain at given rates, with plausible content.
pub struct Publisher {
    stop: Arc<AtomicBool>,
    pub published: Arc<Published>,
    thread: Option<JoinHandle<()>>,
}

/// A joint state for tick `k`: a slow sine on every joint.
pub fn joint_state(k: u64) -> JointState {
    let mut js = JointState::zeroed();
    let t = k as f64 * 0.008;
    let base = [1.5, -1.8, 1.75, -1.25, -1.6, 0.0];
    for (j, b) in base.iter().enumerate() {
        js.q[j] = b + 0.1 * (t + j as f64).sin();
        js.qd[j] = 0.1 * (t + j as f64).cos();
    }
    js.robot_mode = 7;
    js.safety_mode = if (200..210).contains(&k) { 3 } else { 1 };
    js.runtime_state = 2;
    js.servo_state = 2;
    js.header.stamp_ns = monotonic_ns();
    js
}

/// A mocap frame with `n` bodies (obstacle spheres).
pub fn mocap_frame(k: u64, n: u32) -> MocapFrame {
    let mut m = MocapFrame::zeroed();
    m.frame_number = k;
    m.n_bodies = n;
    for (i, b) in m.bodies.iter_mut().take(n as usize).enumerate() {
        b.id = i as i32 + 1;
        b.role = BodyRole::Obstacle as u32;
        b.shape = BodyShape::Sphere as u32;
        b.flags = if i == 3 && k.is_multiple_of(10) {
            0
        } else {
            BODY_VALID
        };
        b.set_name(&format!("ball{i}"));
        b.pos = [
            -0.15 + 0.1 * i as f64,
            -0.486,
            0.339 + 0.001 * (k % 100) as f64,
        ];
        b.quat = [1.0, 0.0, 0.0, 0.0];
        b.size = [0.05, 0.0, 0.0];
    }
    m.header.stamp_ns = monotonic_ns();
    m
}

/// A segment planned from `js`: 8 steps of 50 ms holding its position.
pub fn segment(js: &JointState, cost: f64) -> VelocitySegment {
    let mut s = VelocitySegment::zeroed();
    s.n = 8;
    s.dt_ns = 50_000_000;
    s.t0_ns = js.header.stamp_ns;
    s.planned_from = js.header.seq;
    s.planned_from_stamp_ns = js.header.stamp_ns;
    s.cost = cost;
    for k in 0..8 {
        s.q[k] = js.q;
    }
    s.header.stamp_ns = monotonic_ns();
    s
}

impl Publisher {
    /// Starts publishing into `domain` at `rates` (one TaskCommand at start).
    pub fn start(domain: &str, rates: Rates) -> Publisher {
        let stop = Arc::new(AtomicBool::new(false));
        let published = Arc::new(Published::default());
        let (s, p, d) = (stop.clone(), published.clone(), domain.to_string());
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let domain = Domain::new(&d).unwrap();
            let node = domain.node("synthetic").unwrap();
            let mut pjs = node.publisher::<JointState>().unwrap();
            let mut psv = node.publisher::<ServoStatus>().unwrap();
            let mut pseg = node.publisher::<VelocitySegment>().unwrap();
            let mut ppl = node.publisher::<PlannerStatus>().unwrap();
            let mut pmo = node.publisher::<MocapFrame>().unwrap();
            let mut pms = node.publisher::<MocapStatus>().unwrap();
            let mut ptask = node.publisher::<TaskCommand>().unwrap();
            tx.send(()).unwrap();
            let mut task = TaskCommand::zeroed();
            task.kind = 1;
            task.n_targets = 1;
            task.targets[0] = [0.0, -0.686, 0.339, 0.0, 0.0, 1.0, 0.0];
            task.header.stamp_ns = monotonic_ns();
            ptask.publish(&task).unwrap();
            p.task.fetch_add(1, Ordering::SeqCst);
            let start = Instant::now();
            let period = |hz: f64| Duration::from_secs_f64(1.0 / hz);
            let mut next = [Duration::ZERO; 6];
            let periods = [
                period(rates.joint_state),
                period(rates.servo),
                period(rates.segment),
                period(rates.planner),
                period(rates.mocap),
                period(rates.mocap_status),
            ];
            let mut last_js = joint_state(0);
            let mut k = [0u64; 6];
            while !s.load(Ordering::SeqCst) {
                let now = start.elapsed();
                for i in 0..6 {
                    if now < next[i] {
                        continue;
                    }
                    next[i] += periods[i];
                    let n = k[i];
                    k[i] += 1;
                    match i {
                        0 => {
                            let mut js = joint_state(n);
                            js.header.seq = pjs.next_seq();
                            pjs.publish(&js).unwrap();
                            last_js = js;
                            p.joint_state.fetch_add(1, Ordering::SeqCst);
                        }
                        1 => {
                            let mut st = ServoStatus::zeroed();
                            st.state = 2;
                            st.prev_state = 1;
                            st.ticks = n;
                            st.period_err_ns = 20_000 + (n % 50) as i64 * 1000;
                            st.overruns = n / 100;
                            st.header.stamp_ns = monotonic_ns();
                            psv.publish(&st).unwrap();
                            p.servo.fetch_add(1, Ordering::SeqCst);
                        }
                        2 => {
                            pseg.publish(&segment(&last_js, 10.0 / (1.0 + n as f64)))
                                .unwrap();
                            p.segment.fetch_add(1, Ordering::SeqCst);
                        }
                        3 => {
                            let mut st = PlannerStatus::zeroed();
                            st.ticks = n;
                            st.tick_ns = 4_000_000 + (n % 10) * 100_000;
                            st.best_cost = 10.0 / (1.0 + n as f64);
                            st.min_clearance_m = 0.05 - 0.0001 * n as f64;
                            st.goal_index = (n / 40) as u32;
                            st.goals_reached = (n / 40) as u32;
                            st.header.stamp_ns = monotonic_ns();
                            ppl.publish(&st).unwrap();
                            p.planner.fetch_add(1, Ordering::SeqCst);
                        }
                        4 => {
                            pmo.publish(&mocap_frame(n, rates.bodies)).unwrap();
                            p.mocap.fetch_add(1, Ordering::SeqCst);
                        }
                        _ => {
                            let mut st = MocapStatus::zeroed();
                            st.frames = n;
                            st.bodies = rates.bodies;
                            st.invalid_bodies = u32::from(n % 10 == 0);
                            st.latency_ns = 300_000 + (n % 7) * 10_000;
                            st.header.stamp_ns = monotonic_ns();
                            pms.publish(&st).unwrap();
                            p.mocap_status.fetch_add(1, Ordering::SeqCst);
                        }
                    }
                }
                std::thread::sleep(Duration::from_micros(500));
            }
        });
        rx.recv_timeout(Duration::from_secs(10))
            .expect("synthetic publisher did not start");
        Publisher {
            stop,
            published,
            thread: Some(thread),
        }
    }

    /// Waits until `n` joint states (the 125 Hz heartbeat; every other topic in proportion) were published, at
    /// most `timeout`: a run of a given length in frames, however loaded the machine is.
    pub fn wait_joint_states(&self, n: u64, timeout: Duration) {
        test_support::wait_until(&format!("{n} joint states published"), timeout, || {
            self.published.joint_state.load(Ordering::SeqCst) >= n
        });
    }

    /// Stops publishing and waits for the thread.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().expect("synthetic publisher panicked");
        }
    }
}

impl Drop for Publisher {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A child process killed (SIGKILL) when dropped, so a failing test leaves nothing running.
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    /// The child.
    pub fn child(&mut self) -> &mut Child {
        self.0.as_mut().unwrap()
    }
    /// Sends `sig` to the child.
    pub fn signal(&mut self, sig: i32) {
        let pid = self.child().id() as i32;
        // SAFETY: kill(2) on the pid of our own child, which has not been reaped yet.
        let rc = unsafe { libc::kill(pid, sig) };
        assert_eq!(rc, 0, "kill({pid}, {sig}) failed");
    }
    /// Waits for the exit (at most `timeout`); returns the exit status.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child().try_wait().unwrap() {
                return s;
            }
            assert!(
                t0.elapsed() < timeout,
                "child did not exit within {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take()
            && c.try_wait().ok().flatten().is_none()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A bound unix datagram socket standing in for systemd's NOTIFY_SOCKET.
pub struct FakeNotify {
    pub path: PathBuf,
    sock: std::os::unix::net::UnixDatagram,
}

impl FakeNotify {
    /// Binds a socket in `dir`.
    pub fn bind(dir: &Path) -> FakeNotify {
        let path = dir.join("notify.sock");
        let sock = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        FakeNotify { path, sock }
    }
    /// Waits up to `timeout` for a datagram containing the line `line`; returns every datagram seen until then.
    pub fn wait_for(&self, line: &str, timeout: Duration) -> Result<Vec<String>, Vec<String>> {
        let t0 = Instant::now();
        let mut seen = Vec::new();
        let mut buf = [0u8; 4096];
        while t0.elapsed() < timeout {
            if let Ok(n) = self.sock.recv(&mut buf) {
                let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
                let hit = msg.lines().any(|l| l == line);
                seen.push(msg);
                if hit {
                    return Ok(seen);
                }
            }
        }
        Err(seen)
    }
}

/// Starts `urcem record` with `args` and a fake NOTIFY_SOCKET; returns once it sent READY=1.
pub fn start_recorder(dir: &Path, args: &[&str]) -> (ChildGuard, FakeNotify) {
    let notify = FakeNotify::bind(dir);
    let child = Command::new(urcem_bin())
        .arg("record")
        .args(args)
        .env("NOTIFY_SOCKET", &notify.path)
        .env("WATCHDOG_USEC", "200000")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting urcem record");
    let mut guard = ChildGuard(Some(child));
    if let Err(seen) = notify.wait_for("READY=1", Duration::from_secs(30)) {
        let status = guard.child().try_wait().unwrap();
        panic!("urcem record sent no READY=1 within 30 s (got {seen:?}, exit {status:?})");
    }
    (guard, notify)
}

/// What the Python `mcap` package reads from a file.
pub const PY_READER: &str = r#"
import json, sys, struct
from collections import Counter
path = sys.argv[1]
out = {"complete": False, "counts": {}, "schemas": {}, "encodings": {}, "summary_counts": None,
       "js_seqs": [], "error": None}
counts = Counter()
js_seqs = []
def note(schema, channel, message):
    counts[channel.topic] += 1
    if schema is not None:
        out["schemas"][channel.topic] = [schema.name, schema.encoding, len(schema.data)]
    out["encodings"][channel.topic] = channel.message_encoding
    if channel.topic == "/urcem/joint_state":
        assert len(message.data) == 344, len(message.data)
        js_seqs.append(struct.unpack_from("<Q", message.data, 0)[0])
try:
    from mcap.reader import make_reader, SeekingReader
    with open(path, "rb") as f:
        r = SeekingReader(f, validate_crcs=True)
        summary = r.get_summary()
        for schema, channel, message in r.iter_messages(log_time_order=False):
            note(schema, channel, message)
        if summary is not None and summary.statistics is not None:
            # Every channel of the summary; the statistics leave out a channel without messages.
            stats = summary.statistics.channel_message_counts
            out["summary_counts"] = {ch.topic: stats.get(c, 0) for c, ch in summary.channels.items()}
        out["complete"] = True
except Exception as e:
    # Not finalised (recorder killed): read the stream up to the damage.
    out["error"] = f"{type(e).__name__}: {e}"
    counts.clear(); js_seqs.clear()
    from mcap.stream_reader import StreamReader
    from mcap.records import Schema, Channel, Message
    schemas, channels = {}, {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema): schemas[rec.id] = rec
                elif isinstance(rec, Channel): channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    note(schemas.get(ch.schema_id), ch, rec)
        except Exception as e2:
            out["tail_error"] = f"{type(e2).__name__}: {e2}"
out["counts"] = dict(counts)
out["js_seqs"] = js_seqs
print(json.dumps(out))
"#;

/// Reads `path` with the Python `mcap` package.
pub fn py_read(path: &Path) -> serde_json::Value {
    let out = Command::new(python())
        .args(["-c", PY_READER])
        .arg(path)
        .output()
        .expect("running the Python mcap reader");
    assert!(
        out.status.success(),
        "Python mcap reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reader output is JSON")
}
