//! The Robotiq Hand-E the controller carries on its flange, and the parts it picks (its socket is
//! [`super::gripper`]).
//!
//! [`GripperSim`] is the gripper's register model and finger motion, stepped by the controller every cycle on
//! simulated time (so `--speed` scales it as it scales the arm), plus the grasp simulation of the scene's
//! `[[parts]]`. [`GripperSim::handle_line`] is the socket protocol as a pure function
//! (`drivers::robotiq::protocol`), which the socket runs per connection under the controller lock.
//!
//! The model (Robotiq's Hand-E: 50 mm stroke, 20–150 mm/s, 20–185 N):
//! - `POS` 0 is open (50 mm between the pads), 255 closed (0 mm), linear in between; `SPE` 0..255 maps linearly
//!   to 20..150 mm/s of the pads' distance; `FOR` is kept and echoed (no force model).
//! - `ACT 1` (a rising edge) starts the activation: `STA 1` for [`ACTIVATION_S`], then `STA 3` with the fingers
//!   open; `ACT 0` resets (`STA 0`, motion stops, faults cleared). A motion requested while activating waits for
//!   it (`FLT 5` meanwhile); one requested while reset is refused with `FLT 7`.
//! - `GTO 1` (with `POS`) moves the fingers to the request: `PRE` echoes it at once, `OBJ 0` while they move,
//!   then `OBJ 3` at the position, or `OBJ 2` when closing fingers meet a part (they stop at its width).
//! - `ATR 1` (auto-release) moves the fingers at the slowest speed to `ARD`'s side (1 open, 0 closed): `FLT 11`
//!   meanwhile, `FLT 15` when done; a reset clears it.
//! - A part is taken when the fingers close on it with the TCP within its grasp tolerance of its grasp point and
//!   its width across the fingers smaller than their opening; the pads centre it between them along their closing
//!   axis (it moves to the TCP's y = 0). It then moves rigidly with the TCP until the fingers
//!   open; released, it drops straight down onto the highest box obstacle top under its centre (a simplification:
//!   no physics, no tipping, no collision of parts with anything).

use drivers::robotiq::protocol::{self, ACK, NOT_UNDERSTOOD, Obj, Request, Var, fault, status};
use glam::{DMat3, DVec3};
use tracing::info;

use super::model::Pose;
use crate::world::Iso;
use crate::world::{Part, Scene, Shape};

/// The Hand-E's stroke: the pads' distance fully open, m.
pub const STROKE_M: f64 = 0.050;
/// Slowest finger speed (`SPE 0`), m/s of the pads' distance.
pub const SPEED_MIN: f64 = 0.020;
/// Fastest finger speed (`SPE 255`), m/s.
pub const SPEED_MAX: f64 = 0.150;
/// How long an activation takes (simulated s).
pub const ACTIVATION_S: f64 = 0.5;

/// The pads' distance at position register `pos` (0 open .. 255 closed), m.
pub fn opening_of(pos: u8) -> f64 {
    STROKE_M * (1.0 - pos as f64 / 255.0)
}

/// The position register of the pads' distance `opening` (m).
pub fn pos_of(opening: f64) -> u8 {
    (255.0 * (1.0 - opening / STROKE_M))
        .round()
        .clamp(0.0, 255.0) as u8
}

/// The fingers' speed at `SPE spe`, m/s.
pub fn speed_of(spe: u8) -> f64 {
    SPEED_MIN + (SPEED_MAX - SPEED_MIN) * spe as f64 / 255.0
}

/// A part as it is now.
#[derive(Debug, Clone, PartialEq)]
pub struct PartState {
    /// The scene's part.
    pub part: Part,
    /// Its pose now (base frame).
    pub pose: Iso,
}

impl PartState {
    /// Its extent along the unit direction `d` (base frame), m: the width of the box seen along `d`.
    pub fn extent_along(&self, d: DVec3) -> f64 {
        let h = self.part.half_extents;
        let r = self.pose.rot;
        2.0 * (h.x * r.col(0).dot(d).abs()
            + h.y * r.col(1).dot(d).abs()
            + h.z * r.col(2).dot(d).abs())
    }

    /// Its grasp point (base frame).
    pub fn grasp_point(&self) -> DVec3 {
        self.pose.point(self.part.grasp_offset)
    }
}

/// A horizontal top face a released part can land on (an axis-aligned box obstacle of the scene).
#[derive(Debug, Clone, PartialEq)]
struct Support {
    /// The box's pose, inverted (base → box frame).
    inv: Iso,
    /// Height of its top face (base frame), m.
    top: f64,
    half: DVec3,
}

/// What the truth reports about the gripper each cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperTruth {
    /// The pads' true distance, m.
    pub opening_m: f64,
    /// `STA`.
    pub sta: u8,
    /// `POS` as the socket reports it.
    pub pos: u8,
    /// `OBJ`.
    pub obj: u8,
    /// The part held (index into `parts`).
    pub held: Option<usize>,
    /// Every part: name and pose.
    pub parts: Vec<(String, Iso)>,
}

/// The simulated gripper and the scene's parts.
#[derive(Debug, Clone)]
pub struct GripperSim {
    act: u8,
    gto: u8,
    atr: u8,
    ard: u8,
    force: u8,
    speed: u8,
    req: u8,
    mode: u8,
    sta: u8,
    pre: u8,
    obj: Obj,
    flt: u8,
    opening: f64,
    target: f64,
    moving: bool,
    pending: bool,
    activation_left: f64,
    held: Option<(usize, Iso)>,
    parts: Vec<PartState>,
    supports: Vec<Support>,
}

impl Default for GripperSim {
    fn default() -> Self {
        Self::new(Vec::new(), Vec::new())
    }
}

fn iso_of(p: &Pose) -> Iso {
    Iso::from_pos_quat(p.pos, p.rot)
}

impl GripperSim {
    fn new(parts: Vec<PartState>, supports: Vec<Support>) -> Self {
        Self {
            act: 0,
            gto: 0,
            atr: 0,
            ard: 0,
            force: 0,
            speed: 0,
            req: 0,
            mode: 0,
            sta: status::RESET,
            pre: 0,
            obj: Obj::AtPosition,
            flt: fault::NONE,
            opening: STROKE_M,
            target: STROKE_M,
            moving: false,
            pending: false,
            activation_left: 0.0,
            held: None,
            parts,
            supports,
        }
    }

    /// A reset (not activated) gripper, fully open, with the parts of `scene` where the scene puts them; released
    /// parts land on the scene's axis-aligned box obstacles.
    pub fn for_scene(scene: &Scene) -> Self {
        let parts = scene
            .parts
            .iter()
            .map(|p| PartState {
                part: p.clone(),
                pose: p.pose,
            })
            .collect();
        let supports = scene
            .obstacles
            .iter()
            .filter(|o| o.motion.is_none() && o.mocap_body.is_none())
            .filter_map(|o| match o.shape {
                // only boxes whose z axis is the base's: their top is a horizontal face
                Shape::Box { half_extents } if o.pose.rot.col(2).z > 1.0 - 1e-9 => Some(Support {
                    inv: o.pose.inverse(),
                    top: o.pose.pos.z + half_extents.z,
                    half: half_extents,
                }),
                _ => None,
            })
            .collect();
        Self::new(parts, supports)
    }

    /// The parts as they are now.
    pub fn parts(&self) -> &[PartState] {
        &self.parts
    }

    /// The part held, if any (index into [`GripperSim::parts`]).
    pub fn held(&self) -> Option<usize> {
        self.held.map(|(i, _)| i)
    }

    /// The pads' true distance, m.
    pub fn opening_m(&self) -> f64 {
        self.opening
    }

    /// The value `GET v` reports.
    pub fn get(&self, v: Var) -> u8 {
        match v {
            Var::Act => self.act,
            Var::Gto => self.gto,
            Var::Atr => self.atr,
            Var::Ard => self.ard,
            Var::For => self.force,
            Var::Spe => self.speed,
            Var::Pos => pos_of(self.opening),
            Var::Mod => self.mode,
            Var::Sta => self.sta,
            Var::Pre => self.pre,
            Var::Obj => self.obj as u8,
            Var::Flt => self.flt,
        }
    }

    /// The truth of this cycle.
    pub fn truth(&self) -> GripperTruth {
        GripperTruth {
            opening_m: self.opening,
            sta: self.sta,
            pos: pos_of(self.opening),
            obj: self.obj as u8,
            held: self.held(),
            parts: self
                .parts
                .iter()
                .map(|p| (p.part.name.clone(), p.pose))
                .collect(),
        }
    }

    /// Answers one command line (without its newline) as the URCap does: `GET` → `<VAR> <value>\n`, `SET` →
    /// `ack` (no newline), anything else → `?\n`; an empty line gets no reply.
    pub fn handle_line(&mut self, line: &str) -> Option<String> {
        if line.trim().is_empty() {
            return None;
        }
        Some(match protocol::parse_request(line) {
            Some(Request::Get(v)) => protocol::get_reply(v, self.get(v)),
            Some(Request::Set(pairs)) => {
                self.set(&pairs);
                ACK.to_string()
            }
            None => format!("{NOT_UNDERSTOOD}\n"),
        })
    }

    /// Applies one `SET` line's pairs, in order, then starts or stops the motion they ask for.
    pub fn set(&mut self, pairs: &[(Var, u8)]) {
        let mut motion = false;
        for &(v, x) in pairs {
            match v {
                Var::Act => {
                    if x == 1 && self.act == 0 {
                        self.sta = status::ACTIVATING;
                        self.activation_left = ACTIVATION_S;
                        self.flt = fault::NONE;
                    } else if x == 0 {
                        self.sta = status::RESET;
                        self.moving = false;
                        self.pending = false;
                        self.flt = fault::NONE;
                        self.atr = 0;
                        self.obj = Obj::AtPosition;
                    }
                    self.act = x;
                }
                Var::Gto => {
                    self.gto = x;
                    motion = true;
                }
                Var::Pos => {
                    self.req = x;
                    motion = true;
                }
                Var::Atr => {
                    self.atr = x;
                    if x == 1 && self.act == 1 {
                        self.moving = false;
                        self.pending = false;
                        self.flt = fault::AUTO_RELEASE_ACTIVE;
                    }
                }
                Var::Ard => self.ard = x,
                Var::For => self.force = x,
                Var::Spe => self.speed = x,
                Var::Mod => self.mode = x,
                Var::Sta | Var::Pre | Var::Obj | Var::Flt => {}
            }
        }
        if !motion || self.atr == 1 {
            return;
        }
        if self.gto == 0 {
            if self.moving {
                self.moving = false;
                self.obj = Obj::AtPosition;
            }
            return;
        }
        match self.sta {
            status::ACTIVE => self.start_motion(),
            status::ACTIVATING => {
                self.pending = true;
                self.flt = fault::ACTION_DELAYED;
            }
            _ => self.flt = fault::ACTIVATION_BIT,
        }
    }

    fn start_motion(&mut self) {
        self.pre = self.req;
        self.target = opening_of(self.req);
        self.moving = true;
        self.obj = Obj::Moving;
    }

    /// One controller cycle of `dt` s with the TCP at `tcp` (base frame).
    pub fn step(&mut self, dt: f64, tcp: &Pose) {
        let tcp_iso = iso_of(tcp);
        if self.sta == status::ACTIVATING {
            self.activation_left -= dt;
            // the fingers open while it activates
            self.move_toward(STROKE_M, speed_of(255) * dt);
            if self.held.is_some() && self.opening > self.held_width() + 1e-9 {
                self.release();
            }
            if self.activation_left <= 0.0 {
                self.sta = status::ACTIVE;
                self.opening = STROKE_M;
                self.release();
                if self.pending {
                    self.pending = false;
                    self.flt = fault::NONE;
                    self.start_motion();
                }
            }
        } else if self.atr == 1 && self.act == 1 && self.flt == fault::AUTO_RELEASE_ACTIVE {
            let to = if self.ard == 1 { STROKE_M } else { 0.0 };
            if to > self.opening {
                self.release();
            }
            if self.move_toward(to, SPEED_MIN * dt) {
                self.flt = fault::AUTO_RELEASE_DONE;
            }
        } else if self.moving {
            let closing = self.target < self.opening;
            if !closing {
                self.release();
            }
            let before = self.opening;
            let arrived = self.move_toward(self.target, speed_of(self.speed) * dt);
            if closing {
                if let Some((i, _)) = self.held {
                    // closing further on the part held: the fingers already touch it
                    self.opening = before.max(self.part_width(i, tcp));
                    self.moving = false;
                    self.obj = Obj::ObjectClosing;
                } else if let Some((i, w)) = self.part_between(tcp, before)
                    && self.opening <= w
                {
                    self.opening = w;
                    self.moving = false;
                    self.obj = Obj::ObjectClosing;
                    // The pads push the part to the middle between them along their closing axis (the TCP's y),
                    // as a parallel gripper does: an offset across the fingers does not carry over to the place.
                    let mut rel = tcp_iso.inverse().mul(&self.parts[i].pose);
                    rel.pos.y = 0.0;
                    self.held = Some((i, rel));
                    info!(part = %self.parts[i].part.name, width_mm = w * 1e3, "gripper: part gripped");
                }
            }
            if self.moving && arrived {
                self.moving = false;
                self.obj = Obj::AtPosition;
            }
        }
        if let Some((i, rel)) = self.held {
            self.parts[i].pose = tcp_iso.mul(&rel);
        }
    }

    /// Moves the pads toward `to` by at most `step`; true once there.
    fn move_toward(&mut self, to: f64, step: f64) -> bool {
        let d = to - self.opening;
        if d.abs() <= step {
            self.opening = to;
            true
        } else {
            self.opening += step.copysign(d);
            false
        }
    }

    fn part_width(&self, i: usize, tcp: &Pose) -> f64 {
        self.parts[i].extent_along(tcp.rot * DVec3::Y)
    }

    fn held_width(&self) -> f64 {
        match self.held {
            Some((i, rel)) => {
                // in the TCP frame the fingers close along y
                let p = &self.parts[i];
                let r: DMat3 = rel.rot;
                let h = p.part.half_extents;
                2.0 * (h.x * r.col(0).y.abs() + h.y * r.col(1).y.abs() + h.z * r.col(2).y.abs())
            }
            None => 0.0,
        }
    }

    /// The part between the fingers (TCP within its grasp tolerance, narrower than the opening `opening`): its
    /// index and width across the fingers.
    fn part_between(&self, tcp: &Pose, opening: f64) -> Option<(usize, f64)> {
        let y = tcp.rot * DVec3::Y;
        self.parts
            .iter()
            .enumerate()
            .filter(|(_, p)| (p.grasp_point() - tcp.pos).length() <= p.part.grasp_tolerance)
            .map(|(i, p)| (i, p.extent_along(y)))
            .filter(|(_, w)| *w < opening)
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Lets the part held go: it drops onto the highest support top below its centre.
    fn release(&mut self) {
        let Some((i, _)) = self.held.take() else {
            return;
        };
        let p = &self.parts[i];
        let c = p.pose.pos;
        let half_z = 0.5 * p.extent_along(DVec3::Z);
        let floor = self
            .supports
            .iter()
            .filter(|s| {
                let l = s.inv.point(c);
                l.x.abs() <= s.half.x && l.y.abs() <= s.half.y
            })
            .map(|s| s.top)
            // A support whose top is below the part's centre is the one it rests on, also when the part was let go
            // a little inside that top (placed within a millimetre's tolerance, and held a millimetre off its
            // grasp point): it must not fall through the tray's floor onto the table.
            .filter(|top| *top <= c.z)
            .fold(f64::NEG_INFINITY, f64::max);
        let name = p.part.name.clone();
        if floor.is_finite() {
            self.parts[i].pose.pos.z = floor + half_z;
        }
        let at = self.parts[i].pose.pos;
        info!(part = %name, x = at.x, y = at.y, z = at.z, "gripper: part released");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    fn tcp_at(p: DVec3) -> Pose {
        // pointing down: the tool's z along the base's -z
        Pose {
            pos: p,
            rot: DQuat::from_rotation_x(std::f64::consts::PI),
        }
    }

    fn active() -> GripperSim {
        let mut g = GripperSim::default();
        g.set(&[(Var::Act, 1)]);
        for _ in 0..300 {
            g.step(0.002, &tcp_at(DVec3::ZERO));
        }
        assert_eq!(g.get(Var::Sta), status::ACTIVE);
        g
    }

    #[test]
    fn positions_map_to_the_hande_stroke() {
        assert_eq!(opening_of(0), STROKE_M);
        assert_eq!(opening_of(255), 0.0);
        assert_eq!(pos_of(STROKE_M), 0);
        assert_eq!(pos_of(0.0), 255);
        assert_eq!(pos_of(0.025), 128);
        assert!((speed_of(0) - 0.02).abs() < 1e-12 && (speed_of(255) - 0.15).abs() < 1e-12);
    }

    #[test]
    fn a_motion_before_activation_faults_and_one_during_it_waits() {
        let mut g = GripperSim::default();
        g.set(&[(Var::Pos, 255), (Var::Gto, 1)]);
        assert_eq!(g.get(Var::Flt), fault::ACTIVATION_BIT);
        g.set(&[(Var::Act, 1)]);
        assert_eq!(g.get(Var::Flt), fault::NONE);
        g.set(&[(Var::Pos, 255), (Var::Gto, 1)]);
        assert_eq!(g.get(Var::Flt), fault::ACTION_DELAYED);
        for _ in 0..260 {
            g.step(0.002, &tcp_at(DVec3::ZERO));
        }
        assert_eq!(g.get(Var::Sta), status::ACTIVE);
        assert_eq!(g.get(Var::Flt), fault::NONE);
        assert_eq!(g.get(Var::Pre), 255);
    }

    #[test]
    fn auto_release_opens_slowly_and_reports_done() {
        let mut g = active();
        g.set(&[(Var::Pos, 255), (Var::Spe, 255), (Var::Gto, 1)]);
        for _ in 0..500 {
            g.step(0.002, &tcp_at(DVec3::ZERO));
        }
        assert_eq!(g.get(Var::Pos), 255);
        g.set(&[(Var::Ard, 1), (Var::Atr, 1)]);
        assert_eq!(g.get(Var::Flt), fault::AUTO_RELEASE_ACTIVE);
        let mut n = 0;
        while g.get(Var::Flt) != fault::AUTO_RELEASE_DONE {
            g.step(0.002, &tcp_at(DVec3::ZERO));
            n += 1;
            assert!(n < 10_000);
        }
        // 50 mm at 20 mm/s: 2.5 s
        assert!((n as f64 * 0.002 - 2.5).abs() < 0.01, "{n}");
        assert_eq!(g.get(Var::Pos), 0);
        g.set(&[(Var::Act, 0)]);
        assert_eq!(g.get(Var::Flt), fault::NONE);
    }

    #[test]
    fn a_part_let_go_a_little_inside_the_tray_floor_lands_on_it_not_on_the_table() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config/scenes/pick_place.toml");
        let scene = Scene::load(&path).unwrap();
        let mut g = GripperSim::for_scene(&scene);
        g.set(&[(Var::Act, 1)]);
        let part = &scene.parts[0];
        let grasp = part.pose.point(part.grasp_offset);
        // Gripped 1 mm above its grasp point (the part hangs 1 mm low in the fingers) ...
        let at_grasp = tcp_at(grasp + DVec3::new(0.0, 0.0, 0.001));
        for _ in 0..300 {
            g.step(0.002, &at_grasp);
        }
        g.set(&[(Var::Pos, 255), (Var::Spe, 255), (Var::Gto, 1)]);
        for _ in 0..500 {
            g.step(0.002, &at_grasp);
        }
        assert_eq!(g.held(), Some(0));
        // ... and placed in tray B 1 mm below the place pose: its bottom 2 mm inside the floor (top z = -0.126).
        let floor_top = -0.126;
        let place = DVec3::new(0.22, -0.45, grasp.z - 0.001);
        let at_place = tcp_at(place);
        g.step(0.002, &at_place);
        let bottom = g.parts()[0].pose.pos.z - part.half_extents.z;
        assert!(
            (bottom - (floor_top - 0.002)).abs() < 1e-6,
            "bottom {bottom}"
        );
        g.set(&[(Var::Pos, 0), (Var::Gto, 1)]);
        for _ in 0..500 {
            g.step(0.002, &at_place);
        }
        assert_eq!(g.held(), None);
        let bottom = g.parts()[0].pose.pos.z - part.half_extents.z;
        assert!(
            (bottom - floor_top).abs() < 1e-9,
            "resting on the tray floor: bottom {bottom}"
        );
    }

    #[test]
    fn gto_0_stops_the_fingers_where_they_are() {
        let mut g = active();
        g.set(&[(Var::Pos, 255), (Var::Spe, 0), (Var::Gto, 1)]);
        for _ in 0..100 {
            g.step(0.002, &tcp_at(DVec3::ZERO));
        }
        g.set(&[(Var::Gto, 0)]);
        let pos = g.get(Var::Pos);
        assert!(pos > 0 && pos < 255, "{pos}");
        g.step(0.002, &tcp_at(DVec3::ZERO));
        assert_eq!(g.get(Var::Pos), pos);
        assert_eq!(g.get(Var::Obj), Obj::AtPosition as u8);
    }
}
