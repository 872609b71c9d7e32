//! Foxglove's message types for viewing a run: frame transforms, the robot and the desired
//! line as a scene, the target, and the recent paths. Pure builders: the recorder decides
//! when to write them ([`super::recorder`]), these decide what they hold.

use foxglove::messages as fg;

use crate::math::sin_cos;
use crate::sim::PlantSample;

/// What the visuals need of the scenario, copied out so drawing borrows nothing.
#[derive(Debug, Clone)]
pub(super) struct Geometry {
    pub(super) link_lengths_m: [f64; 3],
    /// Wheel radius, half track, control point offset.
    pub(super) platform: (f64, f64, f64),
    /// The whole desired path as a polyline (the line's two ends for the §7 task).
    pub(super) path: Vec<[f64; 3]>,
}

/// The frames world → base_link → arm_base → link1..3 → tool at one plant sample.
pub(super) fn frame_transforms(
    g: &Geometry,
    s: &PlantSample,
    ts: Option<fg::Timestamp>,
) -> fg::FrameTransforms {
    let [l1, l2, l3] = g.link_lengths_m;
    let q = s.arm.q_rad;
    let p = &s.platform;
    let tf = |parent: &str, child: &str, xyz: [f64; 3], rotation: fg::Quaternion, ts| fg::FrameTransform {
        timestamp: ts,
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(fg::Vector3 {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
        }),
        rotation: Some(rotation),
    };
    fg::FrameTransforms {
        transforms: vec![
            tf(
                "world",
                "base_link",
                [p.x_o_m, p.y_o_m, 0.0],
                yaw(p.heading_rad),
                ts,
            ),
            tf("base_link", "arm_base", [g.platform.2, 0.0, 0.0], identity(), ts),
            tf("arm_base", "link1", [0.0, 0.0, 0.0], yaw(q[0]), ts),
            tf("link1", "link2", [0.0, 0.0, l1], pitch(q[1]), ts),
            tf("link2", "link3", [l2, 0.0, 0.0], pitch(q[2]), ts),
            tf("link3", "tool", [l3, 0.0, 0.0], identity(), ts),
        ],
    }
}

/// The target: a sphere at the desired tool position. The tool tracks it to well under a
/// millimetre, so a sphere the size of the tool would hide inside the last link: it is a
/// 12 cm translucent halo, in a colour nothing else in the scene has.
pub(super) fn target(desired_m: [f64; 3], ts: Option<fg::Timestamp>) -> fg::SceneUpdate {
    let d = desired_m;
    fg::SceneUpdate {
        deletions: vec![],
        entities: vec![fg::SceneEntity {
            timestamp: ts,
            frame_id: "world".into(),
            id: "target".into(),
            frame_locked: false,
            spheres: vec![fg::SpherePrimitive {
                pose: Some(pose([d[0], d[1], d[2]], identity())),
                size: Some(fg::Vector3 {
                    x: 0.12,
                    y: 0.12,
                    z: 0.12,
                }),
                color: Some(color(1.0, 0.85, 0.1, 0.45)),
            }],
            ..Default::default()
        }],
    }
}

/// The robot model (frame-locked to the TF frames, so it moves with /tf) and the desired
/// line.
pub(super) fn scene(g: &Geometry, ts: Option<fg::Timestamp>) -> fg::SceneUpdate {
    let [l1, l2, l3] = g.link_lengths_m;
    let (r, track, d) = g.platform;
    let body_length = d + 0.25;
    let entity = |frame: &str, id: &str| fg::SceneEntity {
        timestamp: ts,
        frame_id: frame.into(),
        id: id.into(),
        frame_locked: true,
        ..Default::default()
    };
    let v3 = |x, y, z| Some(fg::Vector3 { x, y, z });
    let body = fg::SceneEntity {
        cubes: vec![fg::CubePrimitive {
            pose: Some(pose([0.5 * d, 0.0, r], identity())),
            size: v3(body_length, 2.0 * track - 0.06, 0.12),
            color: Some(color(0.3, 0.45, 0.7, 0.8)),
        }],
        cylinders: [-1.0, 1.0]
            .iter()
            .map(|side| fg::CylinderPrimitive {
                // A cylinder's axis is its z; roll it onto the axle (y).
                pose: Some(pose([0.0, side * track, r], roll(std::f64::consts::FRAC_PI_2))),
                size: v3(2.0 * r, 2.0 * r, 0.04),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(color(0.15, 0.15, 0.15, 1.0)),
            })
            .collect(),
        ..entity("base_link", "platform")
    };
    let link = |frame: &str, id: &str, from: [f64; 3], size: [f64; 3], c: fg::Color| fg::SceneEntity {
        cubes: vec![fg::CubePrimitive {
            pose: Some(pose(from, identity())),
            size: v3(size[0], size[1], size[2]),
            color: Some(c),
        }],
        ..entity(frame, id)
    };
    let line = fg::SceneEntity {
        frame_id: "world".into(),
        frame_locked: false,
        lines: vec![fg::LinePrimitive {
            r#type: fg::line_primitive::Type::LineStrip as i32,
            pose: Some(pose([0.0; 3], identity())),
            thickness: 0.01,
            scale_invariant: false,
            points: g
                .path
                .iter()
                .map(|p| fg::Point3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                })
                .collect(),
            color: Some(color(0.2, 0.8, 0.3, 0.8)),
            ..Default::default()
        }],
        ..entity("world", "desired_line")
    };
    let links = [
        (
            "link1",
            [0.0, 0.0, 0.5 * l1],
            [0.08, 0.08, l1],
            color(0.8, 0.6, 0.2, 1.0),
        ),
        (
            "link2",
            [0.5 * l2, 0.0, 0.0],
            [l2, 0.05, 0.05],
            color(0.85, 0.5, 0.1, 1.0),
        ),
        (
            "link3",
            [0.5 * l3, 0.0, 0.0],
            [l3, 0.04, 0.04],
            color(0.9, 0.4, 0.1, 1.0),
        ),
    ];
    let mut entities = vec![body];
    entities.extend(
        links
            .into_iter()
            .map(|(frame, from, size, c)| link(frame, frame, from, size, c)),
    );
    entities.push(line);
    fg::SceneUpdate {
        deletions: vec![],
        entities,
    }
}

/// Poses in the world frame, for the paths.
pub(super) fn path(poses: Vec<fg::Pose>, ts: Option<fg::Timestamp>) -> fg::PosesInFrame {
    fg::PosesInFrame {
        timestamp: ts,
        frame_id: "world".into(),
        poses,
    }
}

/// Rotation about +z.
pub(super) fn yaw(angle_rad: f64) -> fg::Quaternion {
    let (s, c) = sin_cos(0.5 * angle_rad);
    fg::Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

/// Rotation about +y: positive angles turn +x towards −z, i.e. lower the arm (θ2, θ3).
pub(super) fn pitch(angle_rad: f64) -> fg::Quaternion {
    let (s, c) = sin_cos(0.5 * angle_rad);
    fg::Quaternion {
        x: 0.0,
        y: s,
        z: 0.0,
        w: c,
    }
}

/// Rotation about +x.
fn roll(angle_rad: f64) -> fg::Quaternion {
    let (s, c) = sin_cos(0.5 * angle_rad);
    fg::Quaternion {
        x: s,
        y: 0.0,
        z: 0.0,
        w: c,
    }
}

/// No rotation.
pub(super) fn identity() -> fg::Quaternion {
    fg::Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    }
}

/// A pose from a position and an orientation.
pub(super) fn pose(xyz: [f64; 3], orientation: fg::Quaternion) -> fg::Pose {
    fg::Pose {
        position: Some(fg::Vector3 {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
        }),
        orientation: Some(orientation),
    }
}

/// An RGBA colour, components in [0, 1].
fn color(r: f64, g: f64, b: f64, a: f64) -> fg::Color {
    fg::Color { r, g, b, a }
}
