//! The task sequencer: which goal (or push pad) is current, and when it counts as reached. The one home of the goal
//! pose error ([`pose_errors`]); the tolerances are the scene's (default [`DEFAULT_POS_TOLERANCE`],
//! [`DEFAULT_ROT_TOLERANCE`]).

use glam::{DQuat, DVec3};
use sim_backend::world::{Goal, Scene, TaskKind};

pub use sim_backend::world::{DEFAULT_POS_TOLERANCE, DEFAULT_ROT_TOLERANCE};

/// Where the task stands.
#[derive(Debug, Clone)]
pub struct Sequencer {
    kind: TaskKind,
    goals: Vec<Goal>,
    pads: Vec<[f64; 2]>,
    pad_tolerance: f64,
    object: usize,
    index: usize,
    reached: usize,
    /// Whether the last check found the current target within tolerance (reaching counts on entering it).
    within: bool,
}

/// Leaving a goal (to reach it again) takes this many position tolerances...
const LEAVE: f64 = 2.0;
/// ...or this many orientation tolerances.
const LEAVE_ROT: f64 = 1.5;

/// A change the planner must apply to its cost model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// TCP pose goal (m, unit quaternion).
    Pose(DVec3, DQuat),
    /// Push pad (x, y), m.
    Pad([f64; 2]),
}

/// Position error (m) and orientation error (rad) of a TCP pose to a goal: the distance, and the angle of the
/// rotation between the (normalised) orientations, 2·acos|q̂·ĝ| (the sign of a quaternion does not matter).
pub fn pose_errors(p: DVec3, q: DQuat, goal_p: DVec3, goal_q: DQuat) -> (f64, f64) {
    let dot = q.normalize().dot(goal_q.normalize()).abs().min(1.0);
    ((p - goal_p).length(), 2.0 * dot.acos())
}

/// Where a goal sequence stands: what a restarted planner needs to resume it ([`Sequencer::progress`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Progress {
    /// Index of the current goal or pad (the number of goals passed when advancing).
    pub index: usize,
    /// Goals or pads reached so far (counting returns when holding).
    pub reached: usize,
    /// Whether the state was within the current target's tolerance at the last check.
    pub within: bool,
}

impl Sequencer {
    /// The scene's own task.
    pub fn from_scene(scene: &Scene) -> Self {
        let (pads, pad_tolerance, object) = match &scene.task.push {
            Some(p) => (p.pads.clone(), p.pad_tolerance, p.object),
            None => (Vec::new(), 0.03, 0),
        };
        Self {
            kind: scene.task.kind,
            goals: scene.task.goals.clone(),
            pads,
            pad_tolerance,
            object,
            index: 0,
            reached: 0,
            within: false,
        }
    }

    /// Replaces the goal list (a TaskCommand of kind Reach).
    pub fn set_goals(&mut self, goals: Vec<Goal>) {
        self.kind = TaskKind::Reach;
        self.goals = goals;
        self.index = 0;
        self.within = false;
    }

    /// Replaces the pads (a TaskCommand of kind Push).
    pub fn set_pads(&mut self, pads: Vec<[f64; 2]>) {
        self.kind = TaskKind::Push;
        self.pads = pads;
        self.index = 0;
        self.within = false;
    }

    /// The current target, if the task has one.
    pub fn target(&self) -> Option<Target> {
        match self.kind {
            TaskKind::Push => self
                .pads
                .get(self.index.min(self.pads.len().saturating_sub(1)))
                .map(|p| Target::Pad(*p)),
            _ => self
                .goals
                .get(self.index.min(self.goals.len().saturating_sub(1)))
                .map(|g| Target::Pose(g.position, g.orientation)),
        }
    }

    /// The tolerances (position m, orientation rad) of the current pose goal, or of the last when every goal was
    /// reached; none for a push task or without goals.
    pub fn tolerances(&self) -> Option<(f64, f64)> {
        if self.kind == TaskKind::Push {
            return None;
        }
        self.goals
            .get(self.index.min(self.goals.len().saturating_sub(1)))
            .map(|g| (g.pos_tolerance, g.rot_tolerance))
    }

    /// Index of the current goal or pad.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Where the sequence stands.
    pub fn progress(&self) -> Progress {
        Progress {
            index: self.index,
            reached: self.reached,
            within: self.within,
        }
    }

    /// Resumes the sequence at `p` (an index past the end means every target was reached).
    pub fn restore(&mut self, p: Progress) {
        self.index = p.index.min(self.len());
        self.reached = p.reached;
        self.within = p.within;
    }

    /// Goals or pads in the task.
    pub fn len(&self) -> usize {
        if self.kind == TaskKind::Push {
            self.pads.len()
        } else {
            self.goals.len()
        }
    }

    /// Whether the task has no target at all.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Goals or pads reached so far.
    pub fn reached(&self) -> usize {
        self.reached
    }

    /// Whether every goal or pad has been reached.
    pub fn done(&self) -> bool {
        self.index >= self.len()
    }

    /// The pushable object the push task moves.
    pub fn object(&self) -> usize {
        self.object
    }

    /// Errors to the current target: (position m, orientation rad); for push (object-to-pad distance, 0).
    pub fn errors(&self, tcp_p: DVec3, tcp_q: DQuat, object: Option<DVec3>) -> (f64, f64) {
        match self.target() {
            Some(Target::Pose(gp, gq)) => pose_errors(tcp_p, tcp_q, gp, gq),
            Some(Target::Pad(pad)) => match object {
                Some(o) => ((DVec3::new(o.x - pad[0], o.y - pad[1], 0.0)).length(), 0.0),
                None => (f64::INFINITY, 0.0),
            },
            None => (0.0, 0.0),
        }
    }

    /// Checks the current target against the measured state. Reaching counts when the state enters the tolerance;
    /// with `advance`, the next target becomes current and is returned. Without it (holding a goal) leaving and
    /// re-entering the tolerance counts again.
    pub fn update(
        &mut self,
        tcp_p: DVec3,
        tcp_q: DQuat,
        object: Option<DVec3>,
        advance: bool,
    ) -> Option<Target> {
        if self.done() {
            return None;
        }
        let (pe, re) = self.errors(tcp_p, tcp_q, object);
        // Entering counts within the tolerance; leaving needs twice the position tolerance (or 1.5 times the
        // orientation tolerance), so noise at the edge of the tolerance is not counted as reaching it again.
        let (reached, left) = match self.kind {
            TaskKind::Push => (pe < self.pad_tolerance, pe > LEAVE * self.pad_tolerance),
            _ => {
                let g = &self.goals[self.index];
                (
                    pe < g.pos_tolerance && re < g.rot_tolerance,
                    pe > LEAVE * g.pos_tolerance || re > LEAVE_ROT * g.rot_tolerance,
                )
            }
        };
        let entered = reached && !self.within;
        if entered {
            self.within = true;
        } else if left {
            self.within = false;
        }
        if !entered {
            return None;
        }
        self.reached += 1;
        if !advance {
            return None;
        }
        self.index += 1;
        self.within = false;
        if self.done() { None } else { self.target() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goal(x: f64) -> Goal {
        Goal {
            position: DVec3::new(x, 0.0, 0.0),
            orientation: DQuat::IDENTITY,
            pos_tolerance: DEFAULT_POS_TOLERANCE,
            rot_tolerance: DEFAULT_ROT_TOLERANCE,
        }
    }

    fn seq(goals: Vec<Goal>) -> Sequencer {
        Sequencer {
            kind: TaskKind::Reach,
            goals,
            pads: vec![],
            pad_tolerance: 0.03,
            object: 0,
            index: 0,
            reached: 0,
            within: false,
        }
    }

    #[test]
    fn advances_only_within_both_tolerances() {
        let mut s = seq(vec![goal(0.0), goal(1.0)]);
        let rot_off = DQuat::from_rotation_z(0.4);
        assert_eq!(
            s.update(DVec3::ZERO, rot_off, None, true),
            None,
            "orientation off by 0.4 rad"
        );
        assert_eq!(
            s.update(DVec3::new(0.02, 0.0, 0.0), DQuat::IDENTITY, None, true),
            None,
            "2 cm off"
        );
        let next = s.update(
            DVec3::new(0.005, 0.0, 0.0),
            DQuat::from_rotation_z(0.2),
            None,
            true,
        );
        assert_eq!(
            next,
            Some(Target::Pose(DVec3::new(1.0, 0.0, 0.0), DQuat::IDENTITY))
        );
        assert_eq!((s.index(), s.reached()), (1, 1));
        assert_eq!(
            s.update(DVec3::new(1.0, 0.0, 0.0), DQuat::IDENTITY, None, true),
            None
        );
        assert!(s.done());
        assert_eq!(
            s.target(),
            Some(Target::Pose(DVec3::new(1.0, 0.0, 0.0), DQuat::IDENTITY)),
            "holds the last"
        );
    }

    #[test]
    fn holding_counts_each_return_into_tolerance() {
        let mut s = seq(vec![goal(0.0)]);
        let at = DVec3::ZERO;
        let away = DVec3::new(0.2, 0.0, 0.0);
        s.update(at, DQuat::IDENTITY, None, false);
        s.update(at, DQuat::IDENTITY, None, false);
        assert_eq!(s.reached(), 1, "staying at the goal counts once");
        // Jitter across the edge of the tolerance is not leaving.
        for k in 0..10 {
            let x = if k % 2 == 0 { 0.011 } else { 0.009 };
            s.update(DVec3::new(x, 0.0, 0.0), DQuat::IDENTITY, None, false);
        }
        assert_eq!(s.reached(), 1, "noise at the edge of the tolerance");
        s.update(away, DQuat::IDENTITY, None, false);
        s.update(at, DQuat::IDENTITY, None, false);
        assert_eq!(s.reached(), 2, "back at the goal after backing off");
        assert!(!s.done());
    }

    #[test]
    fn progress_restores_where_the_sequence_stood() {
        let mut s = seq(vec![goal(0.0), goal(1.0), goal(2.0)]);
        s.update(DVec3::ZERO, DQuat::IDENTITY, None, true);
        let p = s.progress();
        assert_eq!(
            p,
            Progress {
                index: 1,
                reached: 1,
                within: false
            }
        );
        let mut t = seq(vec![goal(0.0), goal(1.0), goal(2.0)]);
        t.restore(p);
        assert_eq!(
            t.target(),
            s.target(),
            "the restored sequence aims at goal 1"
        );
        assert_eq!(
            t.update(DVec3::ZERO, DQuat::IDENTITY, None, true),
            None,
            "goal 0 is not reached again"
        );
        assert_eq!(t.reached(), 1);
        t.restore(Progress {
            index: 7,
            reached: 3,
            within: true,
        });
        assert!(t.done(), "an index past the end is the end");
    }

    #[test]
    fn a_pose_error_normalises_the_quaternions() {
        // A goal orientation given with norm 2 is the same orientation.
        let (_, r) = pose_errors(
            DVec3::ZERO,
            DQuat::IDENTITY,
            DVec3::ZERO,
            DQuat::from_xyzw(0.0, 0.0, 0.0, 2.0),
        );
        assert!(r < 1e-9, "{r}");
        let (_, r) = pose_errors(
            DVec3::ZERO,
            DQuat::from_rotation_z(0.2) * 3.0,
            DVec3::ZERO,
            DQuat::IDENTITY,
        );
        assert!((r - 0.2).abs() < 1e-9, "{r}");
    }

    #[test]
    fn quaternion_sign_does_not_matter() {
        let (_, r) = pose_errors(DVec3::ZERO, DQuat::IDENTITY, DVec3::ZERO, -DQuat::IDENTITY);
        assert!(r < 1e-9);
    }

    #[test]
    fn push_pad_reached_in_the_plane() {
        let mut s = Sequencer {
            kind: TaskKind::Push,
            goals: vec![],
            pads: vec![[0.0, -0.586], [0.3, -0.586]],
            pad_tolerance: 0.03,
            object: 0,
            index: 0,
            reached: 0,
            within: false,
        };
        assert_eq!(
            s.update(DVec3::ZERO, DQuat::IDENTITY, None, true),
            None,
            "no object position: not reached"
        );
        let next = s.update(
            DVec3::ZERO,
            DQuat::IDENTITY,
            Some(DVec3::new(0.01, -0.58, -0.066)),
            true,
        );
        assert_eq!(next, Some(Target::Pad([0.3, -0.586])));
    }
}
