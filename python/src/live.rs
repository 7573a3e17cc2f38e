//! `urcem.live`: the running stack from Python, over the same iceoryx2 topics and frames as `urcem task`, `urcem ack`
//! and `urcem stop` (`planner::client`, the CLI's own code): no second protocol, no sockets of our own.
//!
//! Why not PyPI's `iceoryx2` bindings: they open iceoryx2's `ipc` and `local` service types only, and urcem's ports
//! are its file-backed service type under a private root (`shm_types::iox_service`, ARCHITECTURE.md "IPC root"),
//! which those bindings cannot open; re-declaring every frame in Python would also be a second copy of the layouts.
//! The iceoryx2 crate here is the one the processes link, so the version and the frame layouts (and their layout
//! hash check) are the stack's by construction.
//!
//! The ports are single-threaded (`unsendable`: a `Controller` stays on the thread that made it). Waits release the
//! GIL between polls and answer Ctrl-C (`KeyboardInterrupt`).

use std::time::Duration;

use planner::client::{self, Client, ClientError, MotionLimits};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shm_types::ipc::Subscriber;
use shm_types::{JointState, OperatorKind, TaskCommand, TaskKind, TaskState, WorldTruth};

use crate::args::{fraction_byte, timeout_s, wait_s};
use crate::{UrcemError, err};
use drivers::robotiq::RobotiqClient;

/// The Hand-E's stroke (m): the opening reported next to the position register.
const HANDE_STROKE_M: f64 = 0.050;

/// A wait's sleep: releases the GIL, then checks for signals; a signal's exception is kept for the caller.
struct PyIdle<'py> {
    py: Python<'py>,
    raised: Option<PyErr>,
}

impl PyIdle<'_> {
    fn idle(&mut self, d: Duration) -> Result<(), ClientError> {
        self.py.detach(|| std::thread::sleep(d));
        match self.py.check_signals() {
            Ok(()) => Ok(()),
            Err(e) => {
                self.raised = Some(e);
                Err(ClientError::Interrupted)
            }
        }
    }

    /// Runs `f` with this idle, turning its error into the signal's exception or a `UrcemError`.
    fn run<T>(
        py: Python<'_>,
        f: impl FnOnce(&mut dyn FnMut(Duration) -> Result<(), ClientError>) -> Result<T, ClientError>,
    ) -> PyResult<T> {
        let mut me = PyIdle { py, raised: None };
        let r = f(&mut |d| me.idle(d));
        r.map_err(|e| me.raised.take().unwrap_or_else(|| err(e)))
    }
}

fn json<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (v.to_string(),))
}

/// The running stack of one iceoryx2 domain (`urcem up`, the demo, or the systemd units).
#[pyclass(unsendable, module = "urcem._urcem", name = "_Controller")]
#[derive(Debug)]
pub struct Controller {
    client: Client,
    /// urcem-sim's truth, subscribed at the first `truth()`.
    truth: Option<Subscriber<WorldTruth>>,
    /// The gripper socket (the Robotiq URCap's on the robot, urcem-sim's Hand-E), connected at the first `grip()`.
    gripper_addr: Option<std::net::SocketAddr>,
    gripper: Option<RobotiqClient>,
}

impl Controller {
    /// Sends `t`; with `wait` follows it to its end (`timeout_s` + 5 s, or a day without a timeout).
    fn send<'py>(
        &mut self,
        py: Python<'py>,
        mut t: TaskCommand,
        wait: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let client = &mut self.client;
        let o = PyIdle::run(py, |idle| {
            let first = client.submit(&mut t, idle)?;
            if !wait || first.state() == TaskState::Rejected || first.state().is_final() {
                return Ok(Some(first));
            }
            let deadline = if t.timeout_s > 0.0 {
                t.timeout_s + 5.0
            } else {
                planner::node::tasks::MAX_TIMEOUT_S
            };
            client.wait_end(t.id, Duration::from_secs_f64(deadline), idle)
        })?;
        match o {
            Some(o) => json(py, &client::outcome_json(&o)),
            None => Err(UrcemError::new_err(format!(
                "task {:#x} still running after its timeout {} s + 5 s",
                t.id, t.timeout_s
            ))),
        }
    }

    fn motion<'py>(
        &mut self,
        py: Python<'py>,
        kind: TaskKind,
        rows: &[[f64; 7]],
        limits: MotionLimits,
        wait: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let limits = limits
            .checked(
                ["tol_m", "tol_rad", "speed", "timeout"],
                [(1.0, "m"), (1.0, "rad")],
            )
            .map_err(err)?;
        let t = client::motion_task(kind, rows, &limits).map_err(err)?;
        self.send(py, t, wait)
    }

    fn operator<'py>(
        &mut self,
        py: Python<'py>,
        kind: OperatorKind,
        timeout: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let timeout = timeout_s(timeout, "timeout", 3600.0)?;
        let client = &mut self.client;
        let a = PyIdle::run(py, |idle| {
            client.operator(kind, Duration::from_secs_f64(timeout), &mut |_| {}, idle)
        })?;
        let detail = a.detail();
        let fault = shm_types::Fault::from_u32(a.last.fault).unwrap_or(shm_types::Fault::None);
        let v = serde_json::json!({
            "command": match kind { OperatorKind::Ack => "ack", OperatorKind::Stop => "stop" },
            "result": a.result.map(|r| format!("{r:?}")),
            "detail": detail.name(),
            "remedy": if detail == shm_types::Fault::None { "" } else { detail.remedy() },
            "state": shm_types::ServoState::from_u32(a.last.state).map(|s| format!("{s:?}")),
            "fault": fault.name(),
        });
        json(py, &v)
    }
}

fn rows(
    name: &str,
    targets: Vec<Vec<f64>>,
    row: fn(&[f64], &str) -> Result<[f64; 7], ClientError>,
) -> PyResult<Vec<[f64; 7]>> {
    targets
        .iter()
        .enumerate()
        .map(|(i, v)| row(v, &format!("{name}[{i}]")).map_err(err))
        .collect()
}

// The methods mirror the Python keyword arguments of `urcem.live.Controller` one to one.
#[allow(clippy::too_many_arguments)]
#[pymethods]
impl Controller {
    #[new]
    #[pyo3(signature = (domain = "urcem", gripper = None))]
    fn new(domain: &str, gripper: Option<&str>) -> PyResult<Self> {
        let gripper_addr = gripper
            .map(|g| {
                let with_port = if g.contains(':') {
                    g.to_string()
                } else {
                    format!("{g}:{}", drivers::robotiq::protocol::PORT)
                };
                std::net::ToSocketAddrs::to_socket_addrs(&with_port)
                    .ok()
                    .and_then(|mut a| a.next())
                    .ok_or_else(|| {
                        UrcemError::new_err(format!("gripper `{g}`: expected HOST or HOST:PORT"))
                    })
            })
            .transpose()?;
        Ok(Self {
            client: Client::connect(domain, "urcem-py").map_err(err)?,
            truth: None,
            gripper_addr,
            gripper: None,
        })
    }

    /// Moves the gripper's fingers over the Robotiq socket: `pos` 0 (open) .. 255 (closed), `close` true when it is
    /// a close (judged on gripping an object). Activates the gripper first if it is not. With `wait` follows the
    /// motion to its end: {"state": gripped | reached | closed_on_nothing | stopped_by_object | started, "pos",
    /// "obj", "opening_m" (Hand-E), "wall_s"}.
    #[pyo3(signature = (pos, close, speed, force, timeout, wait))]
    fn grip<'py>(
        &mut self,
        py: Python<'py>,
        pos: i64,
        close: bool,
        speed: f64,
        force: f64,
        timeout: f64,
        wait: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let Some(addr) = self.gripper_addr else {
            return Err(UrcemError::new_err(
                "no gripper: make the Controller with gripper=\"HOST[:PORT]\" (the robot's address; urcem up --sim: its --bind)",
            ));
        };
        let pos = u8::try_from(pos).map_err(|_| {
            UrcemError::new_err(format!("pos {pos}: allowed 0 (open) to 255 (closed)"))
        })?;
        let (speed, force) = (
            fraction_byte(speed, "speed")?,
            fraction_byte(force, "force")?,
        );
        let timeout = timeout_s(timeout, "timeout", 600.0)?;
        let deadline = Duration::from_secs_f64(timeout);
        let slot = &mut self.gripper;
        let t0 = std::time::Instant::now();
        let r = py.detach(
            || -> Result<Option<drivers::robotiq::MotionEnd>, drivers::robotiq::RobotiqError> {
                if slot.is_none() {
                    *slot = Some(RobotiqClient::connect(addr, Duration::from_secs(2))?);
                }
                let g = slot.as_mut().expect("connected above");
                g.activate(deadline)?;
                g.move_to(pos, speed, force)?;
                if !wait {
                    return Ok(None);
                }
                g.wait_motion(deadline).map(Some)
            },
        );
        let end = match r {
            Ok(e) => e,
            Err(e) => {
                // A broken connection is made again at the next call.
                self.gripper = None;
                return Err(err(e));
            }
        };
        let d = PyDict::new(py);
        match end {
            None => d.set_item("state", "started")?,
            Some(end) => {
                let verdict = drivers::robotiq::GripEnd::of(close, &end);
                d.set_item("state", verdict.name())?;
                d.set_item("ok", verdict.ok())?;
                d.set_item("pos", end.pos)?;
                d.set_item("obj", end.obj.name())?;
                d.set_item(
                    "opening_m",
                    HANDE_STROKE_M * (1.0 - f64::from(end.pos) / 255.0),
                )?;
            }
        }
        d.set_item("wall_s", t0.elapsed().as_secs_f64())?;
        Ok(d)
    }

    /// The domain.
    #[getter]
    fn domain(&self) -> String {
        self.client.domain().to_string()
    }

    /// Reach `targets` in turn: TCP poses (`joints` false; x, y, z, qw, qx, qy, qz in the base frame) or joint
    /// positions (`joints` true; 6 rad each); the outcome dict.
    #[pyo3(signature = (targets, joints, tol_m, tol_rad, speed, timeout, wait))]
    fn reach<'py>(
        &mut self,
        py: Python<'py>,
        targets: Vec<Vec<f64>>,
        joints: bool,
        tol_m: f64,
        tol_rad: f64,
        speed: f64,
        timeout: f64,
        wait: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (kind, r) = if joints {
            (TaskKind::Joints, rows("q", targets, client::joints_row)?)
        } else {
            (TaskKind::Reach, rows("pose", targets, client::pose_row)?)
        };
        let l = MotionLimits {
            pos_tolerance_m: tol_m,
            rot_tolerance_rad: tol_rad,
            speed,
            timeout_s: timeout,
        };
        self.motion(py, kind, &r, l, wait)
    }

    /// Follow a mocap body at an offset (3 or 7 numbers) in its frame; the planner's first answer.
    #[pyo3(signature = (body, offset, tol_m, tol_rad))]
    fn follow<'py>(
        &mut self,
        py: Python<'py>,
        body: &str,
        offset: Option<Vec<f64>>,
        tol_m: f64,
        tol_rad: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        MotionLimits {
            pos_tolerance_m: tol_m,
            rot_tolerance_rad: tol_rad,
            ..Default::default()
        }
        .checked(
            ["tol_m", "tol_rad", "speed", "timeout"],
            [(1.0, "m"), (1.0, "rad")],
        )
        .map_err(err)?;
        let t =
            client::follow_task(body, offset.as_deref(), tol_m, tol_rad, "offset").map_err(err)?;
        self.send(py, t, false)
    }

    /// Hold where the arm comes to rest.
    fn hold<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.send(py, client::command(TaskKind::Hold), false)
    }

    /// Cancel the current task and hold.
    fn cancel<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.send(py, client::command(TaskKind::Cancel), false)
    }

    /// The planner's task status: {"current": outcome, "recent": [outcomes]} (fresh, or `UrcemError`).
    fn status<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let client = &mut self.client;
        let s = PyIdle::run(py, |idle| client.task_status(idle))?;
        let mut v = client::status_json(&s);
        v["stamp_ns"] = serde_json::json!(s.header.stamp_ns);
        json(py, &v)
    }

    /// The next task status frame newer than the last one read, waiting up to `timeout` s; None at the deadline.
    #[pyo3(signature = (timeout = 1.0))]
    fn next_status<'py>(
        &mut self,
        py: Python<'py>,
        timeout: f64,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        let timeout = wait_s(timeout, "timeout", 3600.0)?;
        let client = &mut self.client;
        let deadline = std::time::Instant::now() + Duration::from_secs_f64(timeout);
        let s = PyIdle::run(py, |idle| {
            loop {
                if let Some(s) = client.poll_task_status()? {
                    return Ok(Some(s));
                }
                if std::time::Instant::now() >= deadline {
                    return Ok(None);
                }
                idle(Duration::from_millis(2))?;
            }
        })?;
        match s {
            Some(s) => {
                let mut v = client::status_json(&s);
                v["stamp_ns"] = serde_json::json!(s.header.stamp_ns);
                Ok(Some(json(py, &v)?))
            }
            None => Ok(None),
        }
    }

    /// The servo's newest joint state: q, qd (rad, rad/s), the servo and robot states, its stamp.
    fn joint_state<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let client = &mut self.client;
        let js: JointState = PyIdle::run(py, |idle| client.joint_state(idle))?;
        let d = PyDict::new(py);
        d.set_item("q", js.q.to_vec())?;
        d.set_item("qd", js.qd.to_vec())?;
        d.set_item("qd_cmd", js.qd_cmd.to_vec())?;
        d.set_item(
            "servo_state",
            shm_types::ServoState::from_u32(js.servo_state).map(|s| format!("{s:?}")),
        )?;
        d.set_item("robot_mode", js.robot_mode)?;
        d.set_item("safety_mode", js.safety_mode)?;
        d.set_item("stamp_ns", js.header.stamp_ns)?;
        Ok(d)
    }

    /// `urcem stop`: the servo brakes and holds until `ack`.
    #[pyo3(signature = (timeout = 20.0))]
    fn stop<'py>(&mut self, py: Python<'py>, timeout: f64) -> PyResult<Bound<'py, PyAny>> {
        self.operator(py, OperatorKind::Stop, timeout)
    }

    /// `urcem ack`: acknowledge a fault or a stop.
    #[pyo3(signature = (timeout = 20.0))]
    fn ack<'py>(&mut self, py: Python<'py>, timeout: f64) -> PyResult<Bound<'py, PyAny>> {
        self.operator(py, OperatorKind::Ack, timeout)
    }

    /// urcem-sim's truth (only where the arm is simulated): the true q, qd, the minimum mesh clearance to the
    /// scene, contact and protective stops, as the referee of every verdict.
    fn truth<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        if self.truth.is_none() {
            self.truth = Some(self.client.node().subscriber::<WorldTruth>().map_err(err)?);
        }
        let (sub, domain) = (
            self.truth.as_mut().expect("set above"),
            self.client.domain(),
        );
        let t = PyIdle::run(py, |idle| {
            client::fresh(
                sub,
                "WorldTruth",
                "urcem-sim",
                domain,
                |t| t.header.stamp_ns,
                idle,
            )
        })?;
        let d = PyDict::new(py);
        d.set_item("q", t.q.to_vec())?;
        d.set_item("qd", t.qd.to_vec())?;
        d.set_item("min_clearance_m", t.min_clearance_m)?;
        d.set_item("contact", t.contact != 0)?;
        d.set_item("protective_stops", t.protective_stops)?;
        d.set_item("safety_mode", t.safety_mode)?;
        d.set_item("stamp_ns", t.header.stamp_ns)?;
        if t.gripper_present != 0 {
            d.set_item("finger_opening_m", t.gripper_opening_m)?;
            d.set_item("held_body", t.held_body)?;
        }
        let bodies = pyo3::types::PyList::empty(py);
        for b in t.bodies() {
            let e = PyDict::new(py);
            e.set_item("name", b.name_str())?;
            e.set_item("kind", b.kind)?;
            e.set_item("position", b.pos.to_vec())?;
            bodies.append(e)?;
        }
        d.set_item("bodies", bodies)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!("Controller(domain={:?})", self.client.domain())
    }
}
