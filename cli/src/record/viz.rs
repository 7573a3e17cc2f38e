//! Foxglove well-known messages for the 3D view, built from urcem frames and the robot model.
//!
//! Frames: a fixed frame `world` (the robot base frame, in which scenes give every pose) and one frame per URDF link.
//! Colours: obstacles red, goals green, pushable objects orange, untyped bodies grey; an invalid (stale) mocap body
//! is drawn faded.

use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, Duration as FgDuration, FrameTransform,
    FrameTransforms, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, Timestamp, Vector3, line_primitive,
};
use glam::{DQuat, DVec3};
use shm_types::{BodyRole, BodyShape, MocapFrame, VelocitySegment};
use sim_backend::world::{Robot, Scene, Shape};

/// The fixed frame every pose is expressed in.
pub const WORLD: &str = "world";

/// A Foxglove timestamp from Unix-epoch nanoseconds.
pub fn timestamp(unix_ns: u64) -> Timestamp {
    let sec = (unix_ns / 1_000_000_000).min(u32::MAX as u64) as u32;
    Timestamp::new(sec, (unix_ns % 1_000_000_000) as u32)
}

fn v3(v: DVec3) -> Vector3 {
    Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quat(q: DQuat) -> Quaternion {
    Quaternion {
        x: q.x,
        y: q.y,
        z: q.z,
        w: q.w,
    }
}

fn pose(p: DVec3, q: DQuat) -> Pose {
    Pose {
        position: Some(v3(p)),
        orientation: Some(quat(q)),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn role_color(role: Option<BodyRole>, valid: bool) -> Color {
    let a = if valid { 0.8 } else { 0.25 };
    match role {
        Some(BodyRole::Obstacle) => color(0.9, 0.2, 0.2, a),
        Some(BodyRole::Goal) => color(0.2, 0.8, 0.3, a),
        Some(BodyRole::Pushable) => color(1.0, 0.6, 0.1, a),
        _ => color(0.6, 0.6, 0.6, a),
    }
}

/// A quaternion (w, x, y, z) as glam's, normalised; identity when degenerate.
pub fn quat_wxyz(q: [f64; 4]) -> DQuat {
    let g = DQuat::from_xyzw(q[1], q[2], q[3], q[0]);
    if g.length_squared() > 1e-12 && g.is_finite() {
        g.normalize()
    } else {
        DQuat::IDENTITY
    }
}

/// One transform `world → link` per URDF link for joint positions `q` (rad).
pub fn frame_transforms(robot: &Robot, q: &[f64], unix_ns: u64) -> FrameTransforms {
    let kin = robot.fk(q);
    let ts = timestamp(unix_ns);
    let transforms = robot
        .link_names()
        .iter()
        .zip(kin.links.iter())
        .map(|(name, iso)| FrameTransform {
            timestamp: Some(ts),
            parent_frame_id: WORLD.into(),
            child_frame_id: name.clone(),
            translation: Some(v3(iso.pos)),
            rotation: Some(quat(iso.quat())),
        })
        .collect();
    FrameTransforms { transforms }
}

fn entity(id: String, unix_ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(unix_ns)),
        frame_id: WORLD.into(),
        id,
        // 0 = until replaced (entities with the same id replace each other)
        lifetime: Some(FgDuration::new(0, 0)),
        ..Default::default()
    }
}

fn capsule_into(e: &mut SceneEntity, a: DVec3, b: DVec3, radius: f64, c: Color) {
    let d = b - a;
    let len = d.length();
    let rot = if len > 1e-9 {
        DQuat::from_rotation_arc(DVec3::Z, d / len)
    } else {
        DQuat::IDENTITY
    };
    if len > 1e-9 {
        e.cylinders.push(CylinderPrimitive {
            pose: Some(pose((a + b) * 0.5, rot)),
            size: Some(v3(DVec3::new(2.0 * radius, 2.0 * radius, len))),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(c),
        });
    }
    for p in [a, b] {
        e.spheres.push(SpherePrimitive {
            pose: Some(pose(p, DQuat::IDENTITY)),
            size: Some(v3(DVec3::splat(2.0 * radius))),
            color: Some(c),
        });
    }
}

/// The robot's collision capsules for joint positions `q` (rad), as one entity `robot`.
pub fn robot_geometry(robot: &Robot, q: &[f64], unix_ns: u64) -> SceneUpdate {
    let kin = robot.fk(q);
    let mut e = entity("robot".into(), unix_ns);
    let c = color(0.3, 0.5, 0.9, 0.6);
    for cap in &kin.capsules {
        capsule_into(&mut e, cap.a, cap.b, cap.radius, c);
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    }
}

fn shape_into(e: &mut SceneEntity, shape: BodyShape, size: [f64; 3], p: DVec3, q: DQuat, c: Color) {
    match shape {
        BodyShape::Sphere => e.spheres.push(SpherePrimitive {
            pose: Some(pose(p, q)),
            size: Some(v3(DVec3::splat(2.0 * size[0]))),
            color: Some(c),
        }),
        BodyShape::Box => e.cubes.push(CubePrimitive {
            pose: Some(pose(p, q)),
            size: Some(v3(DVec3::from(size) * 2.0)),
            color: Some(c),
        }),
        BodyShape::Capsule => {
            let axis = q * DVec3::Z * size[1];
            capsule_into(e, p - axis, p + axis, size[0], c);
        }
        BodyShape::None => e.spheres.push(SpherePrimitive {
            pose: Some(pose(p, q)),
            size: Some(v3(DVec3::splat(0.03))),
            color: Some(c),
        }),
    }
}

/// Every mocap body of `frame` as an entity `mocap/<name or id>`.
pub fn mocap_bodies(frame: &MocapFrame, unix_ns: u64) -> SceneUpdate {
    let entities = frame
        .bodies()
        .iter()
        .map(|b| {
            let name = if b.name_str().is_empty() {
                format!("id{}", b.id)
            } else {
                b.name_str().to_string()
            };
            let mut e = entity(format!("mocap/{name}"), unix_ns);
            let c = role_color(BodyRole::from_u32(b.role), b.is_valid());
            let shape = BodyShape::from_u32(b.shape).unwrap_or(BodyShape::None);
            shape_into(
                &mut e,
                shape,
                b.size,
                DVec3::from(b.pos),
                quat_wxyz(b.quat),
                c,
            );
            e
        })
        .collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// The scene file's obstacles, goals and pushable objects, as entities `scene/...`.
pub fn scene_entities(scene: &Scene, unix_ns: u64) -> SceneUpdate {
    let mut entities = Vec::new();
    for (i, o) in scene.obstacles.iter().enumerate() {
        let mut e = entity(format!("scene/obstacle/{i}/{}", o.name), unix_ns);
        let c = role_color(Some(BodyRole::Obstacle), true);
        let (p, q) = (o.pose.pos, o.pose.quat());
        match o.shape {
            Shape::Sphere { radius } => {
                shape_into(&mut e, BodyShape::Sphere, [radius, 0.0, 0.0], p, q, c)
            }
            Shape::Box { half_extents } => {
                shape_into(&mut e, BodyShape::Box, half_extents.into(), p, q, c)
            }
            Shape::Capsule {
                half_length,
                radius,
            } => shape_into(
                &mut e,
                BodyShape::Capsule,
                [radius, half_length, 0.0],
                p,
                q,
                c,
            ),
            // A plane: a thin 4 m square at its pose.
            Shape::Plane => shape_into(&mut e, BodyShape::Box, [2.0, 2.0, 0.001], p, q, c),
        }
        entities.push(e);
    }
    for (i, g) in scene.task.goals.iter().enumerate() {
        let mut e = entity(format!("scene/goal/{i}"), unix_ns);
        let c = role_color(Some(BodyRole::Goal), true);
        shape_into(
            &mut e,
            BodyShape::Sphere,
            [g.pos_tolerance.max(0.01), 0.0, 0.0],
            g.position,
            g.orientation,
            c,
        );
        // the goal's z axis, 5 cm
        let tip = g.position + g.orientation * DVec3::Z * 0.05;
        capsule_into(&mut e, g.position, tip, 0.003, c);
        entities.push(e);
    }
    if let Some(push) = &scene.task.push {
        for (i, pad) in push.pads.iter().enumerate() {
            let mut e = entity(format!("scene/pad/{i}"), unix_ns);
            let c = role_color(Some(BodyRole::Goal), true);
            let z = scene
                .pushables
                .get(push.object)
                .map(|p| p.position.z - p.radius)
                .unwrap_or(0.0);
            shape_into(
                &mut e,
                BodyShape::Box,
                [
                    push.pad_tolerance.max(0.01),
                    push.pad_tolerance.max(0.01),
                    0.001,
                ],
                DVec3::new(pad[0], pad[1], z),
                DQuat::IDENTITY,
                c,
            );
            entities.push(e);
        }
    }
    for (i, p) in scene.pushables.iter().enumerate() {
        let mut e = entity(format!("scene/pushable/{i}/{}", p.name), unix_ns);
        let c = role_color(Some(BodyRole::Pushable), true);
        shape_into(
            &mut e,
            BodyShape::Sphere,
            [p.radius, 0.0, 0.0],
            p.position,
            DQuat::IDENTITY,
            c,
        );
        entities.push(e);
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// TCP positions (m) along a segment's planned joint positions.
pub fn plan_tcp_path(robot: &Robot, seg: &VelocitySegment) -> Vec<DVec3> {
    let n = (seg.n as usize).min(seg.q.len());
    seg.q[..n]
        .iter()
        .map(|q| robot.fk(q).tcp_position)
        .collect()
}

/// The plan's TCP path as a line strip, entity `plan`.
pub fn plan_line(path: &[DVec3], unix_ns: u64) -> SceneUpdate {
    let mut e = entity("plan".into(), unix_ns);
    e.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(pose(DVec3::ZERO, DQuat::IDENTITY)),
        thickness: 4.0,
        scale_invariant: true,
        points: path
            .iter()
            .map(|p| Point3 {
                x: p.x,
                y: p.y,
                z: p.z,
            })
            .collect(),
        color: Some(color(1.0, 0.9, 0.1, 1.0)),
        colors: Vec::new(),
        indices: Vec::new(),
    });
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    }
}
