//! `mm-export --to ros2`: a run as a rosbag2 directory that ROS 2's tools read (`ros2 bag`,
//! rosbags, PlotJuggler, RViz through a player): MCAP storage with the `ros2` profile, CDR
//! messages, `ros2msg` schemas, and the `metadata.yaml` rosbag2 keeps beside the file
//! (ARCHITECTURE.md, "ROS 2 export"). Standard message types carry what they fit: the joints
//! and wheels as `sensor_msgs/msg/JointState`, the frames as `tf2_msgs/msg/TFMessage`, the
//! tool's measured and desired pose and the platform's pose as `geometry_msgs/msg/PoseStamped`.
//! Every message is stamped with its own run time (the recording's epoch plus the step's
//! time), one per plant sample, so a block of the recording becomes as many messages.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write as _};
use std::path::Path;

use prost::Message as _;

use super::cdr::Cdr;
use super::{ExportReport, TableReport};
use crate::error::{Error, Result};
use crate::format::names;
use crate::read::window::{self, Span};
use crate::read::Walk;

/// The ROS 2 topics a bag holds, with their types and the recording's topic each comes from.
pub const TOPICS: [(&str, &str, &str); 5] = [
    (JOINT_STATES, JOINT_STATE, names::PLANT),
    (TF, TF_MESSAGE, names::TF),
    (TOOL_POSE, POSE_STAMPED, names::PLANT),
    (TOOL_DESIRED_POSE, POSE_STAMPED, names::REFERENCE),
    (PLATFORM_POSE, POSE_STAMPED, names::PLANT),
];

const JOINT_STATES: &str = "/joint_states";
const TF: &str = "/tf";
const TOOL_POSE: &str = "/tool/pose";
const TOOL_DESIRED_POSE: &str = "/tool/desired_pose";
const PLATFORM_POSE: &str = "/platform/pose";

const JOINT_STATE: &str = "sensor_msgs/msg/JointState";
const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";

/// The joints of `/joint_states`: the arm's three, then the platform's wheels.
pub const JOINT_NAMES: [&str; 5] = ["joint_1", "joint_2", "joint_3", "wheel_right", "wheel_left"];

/// The frame the recording's world poses are in (its `/tf` root).
const WORLD: &str = "world";

const SEPARATOR: &str = "================================================================================\n";

/// A type's `ros2msg` definition as rosbag2 stores it: the type's own fields, then each type
/// it uses, under `MSG: package/Name`.
fn definition(ros_type: &str) -> String {
    const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
    const HEADER: (&str, &str) = (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    );
    const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
    const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
    const QUATERNION: (&str, &str) = (
        "geometry_msgs/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    );
    const POSE: (&str, &str) = (
        "geometry_msgs/Pose",
        "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    );
    const TRANSFORM: (&str, &str) = (
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    );
    const TRANSFORM_STAMPED: (&str, &str) = (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    );
    let (own, uses): (&str, Vec<(&str, &str)>) = match ros_type {
        JOINT_STATE => (
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
            vec![HEADER, TIME],
        ),
        TF_MESSAGE => (
            "geometry_msgs/TransformStamped[] transforms\n",
            vec![TRANSFORM_STAMPED, HEADER, TIME, TRANSFORM, VECTOR3, QUATERNION],
        ),
        _ => (
            "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
            vec![HEADER, TIME, POSE, POINT, QUATERNION],
        ),
    };
    let mut text = own.to_string();
    for (name, fields) in uses {
        text.push_str(SEPARATOR);
        text.push_str(&format!("MSG: {name}\n{fields}"));
    }
    text
}

/// `geometry_msgs/PoseStamped` in the world frame.
fn pose(c: &mut Cdr, stamp_nanos: u64, position: [f64; 3], orientation_xyzw: [f64; 4]) {
    c.header(stamp_nanos, WORLD);
    for v in position.into_iter().chain(orientation_xyzw) {
        c.f64(v);
    }
}

/// A rotation by `yaw` about z, as a quaternion (x, y, z, w).
fn yaw_quaternion(yaw_rad: f64) -> [f64; 4] {
    let (s, c) = crate::math::sin_cos(yaw_rad / 2.0);
    [0.0, 0.0, s, c]
}

const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// zstd level of a bag's chunks.
const BAG_ZSTD_LEVEL: i32 = -5;

/// The bag being written: one MCAP channel per selected topic.
struct Bag {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    path: std::path::PathBuf,
    /// Topic → (channel id, type, messages written).
    channels: BTreeMap<&'static str, (u16, &'static str, u64)>,
    sequence: u32,
    first_nanos: Option<u64>,
    last_nanos: u64,
    buf: Vec<u8>,
}

impl Bag {
    fn create(path: &Path, topics: &[&'static str]) -> Result<Bag> {
        let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let mcap_error =
            |e: mcap::McapError| Error::invalid(path, "--out", format!("cannot write the bag: {e}"));
        // The recordings' pinned settings (single-threaded zstd, so the bytes do not depend on
        // the machine), with rosbag2's profile, the recordings' own fast zstd level (at
        // zstd's default level 3, compression was 44 % of the export: 143 ms against 60 ms
        // whole-process at -5, for a file 13 % smaller) and chunks of 1 MiB for readers that
        // seek.
        let mut writer = crate::format::pinned_write_options(BAG_ZSTD_LEVEL)
            .profile("ros2")
            .chunk_size(Some(1 << 20))
            .create(BufWriter::new(file))
            .map_err(mcap_error)?;
        let mut channels = BTreeMap::new();
        let mut schemas = BTreeMap::new();
        for (topic, ros_type, _) in TOPICS {
            if !topics.contains(&topic) {
                continue;
            }
            let schema = match schemas.get(ros_type) {
                Some(&id) => id,
                None => {
                    let id = writer
                        .add_schema(ros_type, "ros2msg", definition(ros_type).as_bytes())
                        .map_err(mcap_error)?;
                    schemas.insert(ros_type, id);
                    id
                }
            };
            let metadata = BTreeMap::from([("offered_qos_profiles".to_string(), String::new())]);
            let id = writer
                .add_channel(schema, topic, "cdr", &metadata)
                .map_err(mcap_error)?;
            channels.insert(topic, (id, ros_type, 0));
        }
        Ok(Bag {
            writer,
            path: path.to_path_buf(),
            channels,
            sequence: 0,
            first_nanos: None,
            last_nanos: 0,
            buf: Vec::new(),
        })
    }

    /// Writes one message on `topic` (if selected), built by `build`, at `stamp_nanos`.
    fn write(&mut self, topic: &str, stamp_nanos: u64, build: impl FnOnce(&mut Cdr)) -> Result<()> {
        let Some((id, _, count)) = self.channels.get_mut(topic) else {
            return Ok(());
        };
        let mut cdr = Cdr::new(std::mem::take(&mut self.buf));
        build(&mut cdr);
        let data = cdr.into_bytes();
        self.sequence = self.sequence.wrapping_add(1);
        *count += 1;
        let header = mcap::records::MessageHeader {
            channel_id: *id,
            sequence: self.sequence,
            log_time: stamp_nanos,
            publish_time: stamp_nanos,
        };
        let written = self.writer.write_to_known_channel(&header, &data);
        self.buf = data;
        written.map_err(|e| Error::invalid(&self.path, "--out", format!("cannot write the bag: {e}")))?;
        self.first_nanos = Some(self.first_nanos.map_or(stamp_nanos, |f| f.min(stamp_nanos)));
        self.last_nanos = self.last_nanos.max(stamp_nanos);
        Ok(())
    }

    fn finish(mut self) -> Result<BagSummary> {
        self.writer
            .finish()
            .map_err(|e| Error::invalid(&self.path, "--out", format!("cannot write the bag: {e}")))?;
        let mut out = self.writer.into_inner();
        out.flush().map_err(|e| Error::io(&self.path, e))?;
        Ok(BagSummary {
            channels: self.channels,
            first_nanos: self.first_nanos.unwrap_or(0),
            last_nanos: self.last_nanos,
        })
    }
}

struct BagSummary {
    channels: BTreeMap<&'static str, (u16, &'static str, u64)>,
    first_nanos: u64,
    last_nanos: u64,
}

/// A string as a YAML double-quoted scalar (JSON's escapes are YAML's).
fn yaml_string(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// rosbag2's `metadata.yaml` (version 8, what Humble and later read) for one MCAP file.
fn metadata_yaml(file_name: &str, bag: &BagSummary, custom: &[(String, String)]) -> String {
    let count: u64 = bag.channels.values().map(|c| c.2).sum();
    let duration = bag.last_nanos - bag.first_nanos;
    let mut y = String::from("rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n");
    y += &format!("  duration:\n    nanoseconds: {duration}\n");
    y += &format!(
        "  starting_time:\n    nanoseconds_since_epoch: {}\n",
        bag.first_nanos
    );
    y += &format!("  message_count: {count}\n  topics_with_message_count:\n");
    for (topic, (_, ros_type, n)) in &bag.channels {
        y += &format!(
            "    - topic_metadata:\n        name: {topic}\n        type: {ros_type}\n        \
             serialization_format: cdr\n        offered_qos_profiles: \"\"\n        \
             type_description_hash: \"\"\n      message_count: {n}\n"
        );
    }
    y += "  compression_format: \"\"\n  compression_mode: \"\"\n";
    y += &format!("  relative_file_paths:\n    - {file_name}\n");
    y += &format!(
        "  files:\n    - path: {file_name}\n      starting_time:\n        nanoseconds_since_epoch: {}\n      \
         duration:\n        nanoseconds: {duration}\n      message_count: {count}\n",
        bag.first_nanos
    );
    y += "  custom_data:\n";
    for (k, v) in custom {
        y += &format!("    {}: {}\n", yaml_string(k), yaml_string(v));
    }
    y += "  ros_distro: \"\"\n";
    y
}

/// The recording's messages turned into the bag's, as the walk meets them.
struct Converter {
    bag: Bag,
    epoch: u64,
    period: u64,
    span: Span,
    /// The recording's channels this converts, by id.
    sources: BTreeMap<u16, &'static str>,
    stopped: Option<String>,
}

impl Converter {
    fn record(&mut self, record: mcap::records::Record<'_>) -> Result<Walk> {
        match record {
            mcap::records::Record::Channel(c) => {
                if let Some(source) = [names::PLANT, names::REFERENCE, names::TF]
                    .into_iter()
                    .find(|t| *t == c.topic)
                {
                    self.sources.insert(c.id, source);
                }
            }
            mcap::records::Record::Message { header, data } => {
                let Some(&topic) = self.sources.get(&header.channel_id) else {
                    return Ok(Walk::Continue(()));
                };
                let converted = match topic {
                    names::PLANT => self.plant(&data),
                    names::REFERENCE => self.reference(&data),
                    names::TF => self.tf(&data, header.log_time),
                    _ => Ok(Ok(())),
                };
                if let Err(why) = converted? {
                    self.stopped = Some(format!("{topic}: {why}"));
                    return Ok(Walk::Break(()));
                }
            }
            _ => {}
        }
        Ok(Walk::Continue(()))
    }

    /// The run time of plant sample `n`, if it lies in the window.
    fn stamp(&self, n: u64) -> Option<u64> {
        let t = n * self.period;
        self.span.contains(t).then_some(self.epoch + t)
    }

    fn plant(&mut self, data: &[u8]) -> Result<std::result::Result<(), String>> {
        let b = match crate::wire::PlantState::decode(data) {
            Ok(b) => b,
            Err(e) => return Ok(Err(format!("does not decode: {e}"))),
        };
        let steps = b.steps as usize;
        let fits = |v: &[f64], w: usize| v.len() == steps * w;
        if !(fits(&b.q_rad, 3)
            && fits(&b.qd_rad_per_s, 3)
            && fits(&b.applied_torque_nm, 3)
            && fits(&b.tool_m, 3)
            && fits(&b.x_o_m, 1)
            && fits(&b.y_o_m, 1)
            && fits(&b.heading_rad, 1)
            && fits(&b.wheel_right_rad, 1)
            && fits(&b.wheel_left_rad, 1)
            && fits(&b.wheel_right_rad_per_s, 1)
            && fits(&b.wheel_left_rad_per_s, 1))
        {
            return Ok(Err(format!(
                "a block of {steps} steps with fields of other lengths"
            )));
        }
        for k in 0..steps {
            let Some(stamp) = self.stamp(b.first_step + k as u64) else {
                continue;
            };
            let arm = 3 * k..3 * k + 3;
            self.bag.write(JOINT_STATES, stamp, |c| {
                c.header(stamp, "");
                c.len(JOINT_NAMES.len());
                for name in JOINT_NAMES {
                    c.string(name);
                }
                let joints = |arm: &[f64], right: f64, left: f64| [arm[0], arm[1], arm[2], right, left];
                c.f64s(&joints(
                    &b.q_rad[arm.clone()],
                    b.wheel_right_rad[k],
                    b.wheel_left_rad[k],
                ));
                c.f64s(&joints(
                    &b.qd_rad_per_s[arm.clone()],
                    b.wheel_right_rad_per_s[k],
                    b.wheel_left_rad_per_s[k],
                ));
                // The platform is kinematic (chapter §3.2): no wheel torque is modelled.
                c.f64s(&joints(&b.applied_torque_nm[arm.clone()], f64::NAN, f64::NAN));
            })?;
            let tool = [b.tool_m[3 * k], b.tool_m[3 * k + 1], b.tool_m[3 * k + 2]];
            self.bag
                .write(TOOL_POSE, stamp, |c| pose(c, stamp, tool, IDENTITY))?;
            let platform = [b.x_o_m[k], b.y_o_m[k], 0.0];
            let heading = yaw_quaternion(b.heading_rad[k]);
            self.bag
                .write(PLATFORM_POSE, stamp, |c| pose(c, stamp, platform, heading))?;
        }
        Ok(Ok(()))
    }

    fn reference(&mut self, data: &[u8]) -> Result<std::result::Result<(), String>> {
        let b = match crate::wire::Reference::decode(data) {
            Ok(b) => b,
            Err(e) => return Ok(Err(format!("does not decode: {e}"))),
        };
        if b.desired_tool_m.len() != 3 * b.steps as usize {
            return Ok(Err(format!(
                "a block of {} steps with {} coordinates",
                b.steps,
                b.desired_tool_m.len()
            )));
        }
        for (k, p) in b.desired_tool_m.chunks_exact(3).enumerate() {
            if let Some(stamp) = self.stamp(b.first_step + k as u64) {
                self.bag.write(TOOL_DESIRED_POSE, stamp, |c| {
                    pose(c, stamp, [p[0], p[1], p[2]], IDENTITY)
                })?;
            }
        }
        Ok(Ok(()))
    }

    fn tf(&mut self, data: &[u8], log_time: u64) -> Result<std::result::Result<(), String>> {
        let m = match foxglove::messages::FrameTransforms::decode(data) {
            Ok(m) => m,
            Err(e) => return Ok(Err(format!("does not decode: {e}"))),
        };
        if !self.span.contains(log_time.saturating_sub(self.epoch)) {
            return Ok(Ok(()));
        }
        self.bag.write(TF, log_time, |c| {
            c.len(m.transforms.len());
            for t in &m.transforms {
                let stamp = t.timestamp.map_or(log_time, |ts| {
                    u64::from(ts.sec()) * 1_000_000_000 + u64::from(ts.nsec())
                });
                c.header(stamp, &t.parent_frame_id);
                c.string(&t.child_frame_id);
                let p = t.translation.unwrap_or_default();
                let q = t.rotation.unwrap_or_default();
                for v in [p.x, p.y, p.z, q.x, q.y, q.z, q.w] {
                    c.f64(v);
                }
            }
        })?;
        Ok(Ok(()))
    }
}

/// The ROS 2 topics `asked` names (all of them when `None`), or a clear refusal.
fn selected(asked: Option<&[String]>, path: &Path) -> Result<Vec<&'static str>> {
    let all: Vec<&'static str> = TOPICS.iter().map(|t| t.0).collect();
    let Some(asked) = asked else { return Ok(all) };
    let mut chosen = Vec::new();
    for topic in asked {
        match all.iter().find(|t| **t == topic.as_str()) {
            Some(t) => chosen.push(*t),
            None => {
                return Err(Error::invalid(
                    path,
                    "--topics",
                    format!("a ROS 2 bag has no topic {topic}; it has {}", all.join(", ")),
                ))
            }
        }
    }
    Ok(chosen)
}

/// Writes the bag into `staging` (the output directory being made); the caller commits it.
pub(super) fn export_bag(
    path: &Path,
    options: &super::ExportOptions,
    scenario: &crate::scenario::Scenario,
    staging: &Path,
    custom: Vec<(String, String)>,
) -> Result<ExportReport> {
    let topics = selected(options.topics.as_deref(), path)?;
    let timing = &scenario.timing;
    let mut source = crate::read::open(path)?;
    let plan = window::Plan::new(
        &mut source,
        path,
        crate::read::ends_with_magic(path),
        scenario,
        &options.window,
        None,
    )?;
    let name = options
        .out_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "bag".into());
    let file_name = format!("{name}_0.mcap");
    let mut converter = Converter {
        bag: Bag::create(&staging.join(&file_name), &topics)?,
        epoch: timing.epoch_nanos,
        period: timing.arm_period_nanos,
        span: plan.span,
        sources: BTreeMap::new(),
        stopped: None,
    };
    let walk = window::records_in_span(
        &mut source,
        path,
        plan.summary.as_ref(),
        plan.log_times,
        plan.span.whole,
        &mut |record| converter.record(record),
    )?;
    let (integrity, partial) = super::verdict(converter.stopped.take(), walk.integrity);
    let mut custom = custom;
    if let Some(why) = &partial {
        custom.push(("mm.partial".to_string(), why.clone()));
    }
    let bag = converter.bag.finish()?;
    super::table::write_file(
        &staging.join("metadata.yaml"),
        &metadata_yaml(&file_name, &bag, &custom),
    )?;
    let tables = bag
        .channels
        .iter()
        .map(|(topic, (_, ros_type, n))| TableReport {
            topic: topic.to_string(),
            schema: ros_type.to_string(),
            file: file_name.clone(),
            rows: *n,
            columns: Vec::new(),
        })
        .collect();
    Ok(ExportReport {
        source: path.to_path_buf(),
        out_dir: options.out_dir.clone(),
        format: options.format,
        window: options.window,
        tables,
        chunks_read: walk.chunks_read,
        indexed: walk.indexed,
        chunks_in_file: plan.summary.as_ref().map(|s| s.chunks.len()),
        partial,
        exit_code: integrity.exit_code(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_definition_lists_each_type_it_uses_once_after_its_own_fields() {
        let text = definition(TF_MESSAGE);
        assert!(text.starts_with("geometry_msgs/TransformStamped[] transforms\n"));
        for used in ["TransformStamped", "Transform\n", "Vector3", "Quaternion"] {
            assert_eq!(
                text.matches(&format!("MSG: geometry_msgs/{used}")).count(),
                1,
                "{used}"
            );
        }
        assert_eq!(text.matches("MSG: std_msgs/Header\n").count(), 1);
    }

    #[test]
    fn yaw_quaternion_turns_x_into_the_heading() {
        let [_, _, z, w] = yaw_quaternion(0.7);
        // The rotated x axis of (0, 0, z, w): (1 − 2z², 2zw).
        let (x, y) = (1.0 - 2.0 * z * z, 2.0 * z * w);
        let (sin, cos) = crate::math::sin_cos(0.7);
        assert!((x - cos).abs() < 1e-15 && (y - sin).abs() < 1e-15);
    }
}
