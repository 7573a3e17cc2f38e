//! A planner stand-in for the tests against urcem-sim and the CLI's benches: a thread that publishes
//! `VelocitySegment`s planned from the newest `JointState`, rest to rest, of a wanted motion.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, IpcError};
use shm_types::{DOF, Frame, JointState, VelocitySegment};

use crate::HarnessError;

/// Fills `seg` with a rest-to-rest plan of the kind a planner makes: from the commanded velocity `qd0` at `t0`
/// (continuity), blending into the wanted velocity `want(t)` (rad/s, absolute time in s) over 0.2 s, or longer
/// where the step is large (so the blend's acceleration stays below 1.5 rad/s²), then braking to rest over the last
/// 0.4 s of the 0.8 s horizon. Positions start at the measured `q0`.
pub fn make_plan(seg: &mut VelocitySegment, js: &JointState, want: &dyn Fn(usize, f64) -> f64) {
    const N: usize = 17;
    const H: f64 = 0.05;
    const T: f64 = 0.8;
    const BLEND: f64 = 0.2;
    const BRAKE: f64 = 0.4;
    let t0 = js.header.stamp_ns;
    seg.planned_from = js.header.seq;
    seg.planned_from_stamp_ns = t0;
    seg.t0_ns = t0;
    seg.dt_ns = (H * 1e9) as u64;
    seg.n = N as u32;
    seg.cost = 0.0;
    let v_at = |j: usize, t: f64| {
        let target = want(j, t0 as f64 * 1e-9 + t);
        // Smoothstep's peak slope is 1.5 Δv / blend.
        let blend = BLEND.max(1.5 * (target - js.qd_cmd[j]).abs() / 1.5);
        let s = (t / blend).clamp(0.0, 1.0);
        let smooth = s * s * (3.0 - 2.0 * s);
        let v = js.qd_cmd[j] + (target - js.qd_cmd[j]) * smooth;
        let w = if t < T - BRAKE {
            1.0
        } else {
            let x = ((t - (T - BRAKE)) / BRAKE).clamp(0.0, 1.0);
            (std::f64::consts::FRAC_PI_2 * x).cos().powi(2)
        };
        v * w
    };
    let fine = 1e-3;
    for j in 0..DOF {
        let mut q = js.q[j];
        let mut t = 0.0;
        for k in 0..N {
            let tk = k as f64 * H;
            while t < tk - 1e-12 {
                q += 0.5 * (v_at(j, t) + v_at(j, t + fine)) * fine;
                t += fine;
            }
            seg.q[k][j] = q;
            seg.qd[k][j] = if k + 1 == N { 0.0 } else { v_at(j, tk) };
            seg.qdd[k][j] = if k + 1 == N {
                0.0
            } else {
                (v_at(j, tk + fine) - v_at(j, (tk - fine).max(0.0)))
                    / (tk + fine - (tk - fine).max(0.0))
            };
        }
    }
}

/// A planner stand-in: a thread that, for every `every`-th new JointState, publishes a segment planned from it.
#[derive(Debug)]
pub struct SegmentSource {
    stop: Arc<AtomicBool>,
    /// While set, nothing is published (the planner is "dead").
    pub paused: Arc<AtomicBool>,
    /// Segments published.
    pub published: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

/// The wanted motion of the stand-in planner: joint j oscillates with amplitude 0.3 rad/s at 0.25 Hz.
pub fn default_motion(j: usize, t: f64) -> f64 {
    let phase = j as f64 * 0.7;
    0.3 * (2.0 * std::f64::consts::PI * 0.25 * t + phase).sin()
}

impl SegmentSource {
    /// Starts publishing in `domain`, one plan every `every` JointStates (125 Hz / every), of [`default_motion`].
    pub fn start(domain: &str, every: u64) -> Result<Self, HarnessError> {
        Self::start_with(domain, every, default_motion)
    }

    /// Like [`Self::start`] with the wanted motion `want(joint, t)` (rad/s, t in s).
    pub fn start_with(
        domain: &str,
        every: u64,
        want: fn(usize, f64) -> f64,
    ) -> Result<Self, HarnessError> {
        let domain = Domain::new(domain)?;
        let stop = Arc::new(AtomicBool::new(false));
        let paused = Arc::new(AtomicBool::new(false));
        let published = Arc::new(AtomicU64::new(0));
        let (s, p, n) = (stop.clone(), paused.clone(), published.clone());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), IpcError>>();
        let thread = std::thread::Builder::new()
            .name("segment-source".into())
            .spawn(move || {
                let ports = domain.node("bench-planner").and_then(|node| {
                    let sub = node.subscriber::<JointState>()?;
                    let publ = node.publisher::<VelocitySegment>()?;
                    Ok((node, sub, publ))
                });
                let (_node, mut sub, mut publ) = match ports {
                    Ok(x) => {
                        let _ = ready_tx.send(Ok(()));
                        x
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let mut seg = Box::new(VelocitySegment::zeroed());
                let mut count = 0u64;
                while !s.load(Ordering::Relaxed) {
                    let _ = sub.wait(Duration::from_millis(20));
                    let Ok(Some(js)) = sub.latest() else {
                        continue;
                    };
                    count += 1;
                    if p.load(Ordering::Relaxed) || !count.is_multiple_of(every) {
                        continue;
                    }
                    make_plan(&mut seg, &js, &want);
                    seg.header.stamp_ns = monotonic_ns();
                    if publ.publish(&seg).is_ok() {
                        n.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .map_err(HarnessError::Thread)?;
        ready_rx.recv().map_err(|_| HarnessError::SourceDied)??;
        Ok(Self {
            stop,
            paused,
            published,
            thread: Some(thread),
        })
    }
}

impl Drop for SegmentSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
