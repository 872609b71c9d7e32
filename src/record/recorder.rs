//! The recorder: a simulation [`Observer`] that turns each controller step into the `mm.v1`
//! wire messages (through [`crate::format::convert`]) and Foxglove's visuals
//! ([`super::foxglove`]), encodes them on the simulation thread into one buffer per batch,
//! and hands the batches to the writer thread. Write order is log_time order, so a linear
//! reader sees the run as it happened.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::Arc;

use foxglove::messages as fg;
use foxglove::Encode;
use prost::Message;

use super::foxglove::{self as viz, Geometry};
use super::live::{PaceReport, Pacer};
use super::writer::{Batch, Channels, Outgoing, BATCH};
use crate::control::{NetworkInput, NetworkOutput, PlatformControlInput, PlatformControlOutput};
use crate::format::convert;
use crate::scenario::{LoadedScenario, Scenario};
use crate::sim::{JointStep, Observer, PlantSample, RunSummary, Snapshot};
use crate::wire;

#[derive(Default)]
struct Blocks {
    precomp_in: wire::PrecompensatorInput,
    precomp_out: wire::PrecompensatorOutput,
    pid_in: wire::PidInput,
    pid_out: wire::PidOutput,
    reference: wire::Reference,
    plant: wire::PlantState,
}

/// A simulation observer that writes everything it sees.
pub struct Recorder<'w> {
    geometry: Geometry,
    platform_params: crate::model::PlatformParams,
    ch: Channels,
    /// Per channel id, the last sequence number written.
    sequence: Vec<u32>,
    batch: Batch,
    sink: Option<Sink<'w>>,
    failed: Arc<AtomicBool>,
    blocks: Blocks,
    scenario: Scenario,
    epoch_nanos: u64,
    arm_period_nanos: u64,
    steps_per_message: u32,
    next_chunk_nanos: u64,
    tool_path: std::collections::VecDeque<fg::Pose>,
    platform_path: std::collections::VecDeque<fg::Pose>,
    saturated: [bool; 3],
    messages: u64,
    stop: Option<Arc<AtomicBool>>,
    /// With a live view: hand each coordinator tick's messages over at once (not a batch of
    /// 1024 later), and, when paced, wait for the tick's due time.
    live: Option<LiveSide>,
}

/// What a live view adds to the recorder.
pub(super) struct LiveSide {
    pub(super) pacer: Option<Pacer>,
    pub(super) coordinator_period_nanos: u64,
}

/// Where the recorder's batches go.
pub(super) enum Sink<'w> {
    /// To the writer thread.
    Thread(SyncSender<Batch>),
    /// Straight to the writer, on this thread.
    Inline(Box<dyn FnMut(Batch) + 'w>),
}

impl<'w> Recorder<'w> {
    pub(super) fn new(
        loaded: &LoadedScenario,
        ch: Channels,
        sink: Sink<'w>,
        failed: Arc<AtomicBool>,
        stop: Option<Arc<AtomicBool>>,
        live: Option<LiveSide>,
    ) -> Self {
        let s = &loaded.scenario;
        let epoch = s.timing.epoch_nanos;
        let steps_per_message = s.recording.arm_steps_per_message;
        let mut recorder = Recorder {
            geometry: Geometry {
                link_lengths_m: s.arm.link_lengths_m,
                platform: (
                    s.platform.wheel_radius_m,
                    s.platform.half_track_m,
                    s.platform.control_point_offset_m,
                ),
                path: loaded.trajectory().drawn_m(),
            },
            platform_params: s.platform.clone(),
            ch,
            sequence: Vec::new(),
            batch: Batch {
                items: Vec::with_capacity(BATCH),
                bytes: Vec::with_capacity(1 << 20),
            },
            sink: Some(sink),
            failed,
            blocks: Blocks::default(),
            epoch_nanos: epoch,
            arm_period_nanos: s.timing.arm_period_nanos,
            steps_per_message,
            next_chunk_nanos: s.recording.chunk_period_nanos,
            tool_path: Default::default(),
            platform_path: Default::default(),
            saturated: [false; 3],
            messages: 0,
            stop,
            live,
            scenario: s.clone(),
        };
        let header = crate::format::convert::run_header_to_wire(s, steps_per_message);
        let run = recorder.ch.run;
        recorder.write_mm(run, 0, header);
        recorder.log(
            0,
            fg::log::Level::Info,
            format!("{}: run of {} s starts", s.name, s.timing.duration_s),
        );
        recorder
    }

    fn sequence(&mut self, channel: u16) -> u32 {
        let i = usize::from(channel);
        if self.sequence.len() <= i {
            self.sequence.resize(i + 1, 0);
        }
        self.sequence[i] += 1;
        self.sequence[i]
    }

    fn send(&mut self, item: Outgoing) {
        self.batch.items.push(item);
        if self.batch.items.len() >= BATCH {
            self.send_batch();
        }
    }

    fn send_batch(&mut self) {
        let next = Batch {
            items: Vec::with_capacity(BATCH),
            bytes: Vec::with_capacity(self.batch.bytes.capacity()),
        };
        let batch = std::mem::replace(&mut self.batch, next);
        match &mut self.sink {
            // A closed channel means the writer failed; `should_stop` ends the run.
            Some(Sink::Thread(tx)) => {
                let _ = tx.send(batch);
            }
            Some(Sink::Inline(write)) => write(batch),
            None => {}
        }
    }

    /// Queues the message whose encoding ends the batch's bytes, from `start` on.
    fn queue(&mut self, channel: u16, time_nanos: u64, start: usize) {
        let sequence = self.sequence(channel);
        let log_time = self.epoch_nanos + time_nanos;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time,
            publish_time: log_time,
        };
        self.messages += 1;
        let end = self.batch.bytes.len();
        self.send(Outgoing::Message {
            header,
            bytes: start..end,
        });
    }

    fn write_mm<M: Message>(&mut self, channel: u16, time_nanos: u64, message: M) {
        let start = self.batch.bytes.len();
        message
            .encode(&mut self.batch.bytes)
            .expect("a Vec grows as needed");
        self.queue(channel, time_nanos, start);
    }

    /// Foxglove's types implement both prost's `Message` and foxglove's `Encode`; this takes
    /// `Encode`, the one that matches the schema they publish.
    fn write_foxglove<T: Encode>(&mut self, channel: u16, time_nanos: u64, message: T) {
        let start = self.batch.bytes.len();
        let _ = Encode::encode(&message, &mut self.batch.bytes);
        self.queue(channel, time_nanos, start);
    }

    fn timestamp(&self, time_nanos: u64) -> Option<fg::Timestamp> {
        let t = self.epoch_nanos + time_nanos;
        Some(fg::Timestamp::new(
            (t / 1_000_000_000) as u32,
            (t % 1_000_000_000) as u32,
        ))
    }

    fn log(&mut self, time_nanos: u64, level: fg::log::Level, message: String) {
        let log = fg::Log {
            timestamp: self.timestamp(time_nanos),
            level: level as i32,
            message,
            name: "mm".into(),
            file: String::new(),
            line: 0,
        };
        let channel = self.ch.log;
        self.write_foxglove(channel, time_nanos, log);
    }

    fn time_of_step(&self, step: u64) -> u64 {
        step * self.arm_period_nanos
    }

    /// Encodes a full block and empties it in place: `clear` keeps the vectors' capacity,
    /// so with one step per message the blocks are not reallocated and freed at 1 kHz
    /// (that churn cost the simulation thread more than the encoding; ARCHITECTURE.md,
    /// "Recording cost").
    fn write_block<M: Message>(&mut self, channel: u16, time_nanos: u64, pick: fn(&mut Blocks) -> &mut M) {
        let start = self.batch.bytes.len();
        let block = pick(&mut self.blocks);
        block
            .encode(&mut self.batch.bytes)
            .expect("a Vec grows as needed");
        block.clear();
        self.queue(channel, time_nanos, start);
    }

    /// The log time of a block: its last step's.
    fn block_time(&self, first_step: u64, steps: u32) -> Option<u64> {
        (steps > 0).then(|| self.time_of_step(first_step + steps as u64 - 1))
    }

    /// Writes the arm-rate blocks of joint steps (logged at the block's last step).
    fn flush_joint_blocks(&mut self) {
        let b = &self.blocks.precomp_in;
        let Some(t) = self.block_time(b.first_step, b.steps) else {
            return;
        };
        self.write_block(self.ch.precomp_in, t, |b| &mut b.precomp_in);
        self.write_block(self.ch.precomp_out, t, |b| &mut b.precomp_out);
        self.write_block(self.ch.pid_in, t, |b| &mut b.pid_in);
        self.write_block(self.ch.pid_out, t, |b| &mut b.pid_out);
    }

    /// Writes the plant block and, when it has entries, the reference block beside it.
    fn flush_plant_block(&mut self) {
        let p = &self.blocks.plant;
        let Some(t) = self.block_time(p.first_step, p.steps) else {
            return;
        };
        self.write_block(self.ch.plant, t, |b| &mut b.plant);
        if self.blocks.reference.steps > 0 {
            self.write_block(self.ch.reference, t, |b| &mut b.reference);
        }
    }

    /// Closes the current chunk: everything up to here survives a crash.
    fn close_chunk(&mut self) {
        self.send(Outgoing::CloseChunk);
        self.send_batch();
    }

    /// The visuals of one plant sample: frames, the tool and joint plots, the target, and
    /// the paths' next poses.
    fn visuals(&mut self, s: &PlantSample) {
        let t = s.time_nanos;
        let ts = self.timestamp(t);
        let transforms = viz::frame_transforms(&self.geometry, s, ts);
        self.write_foxglove(self.ch.tf, t, transforms);
        let d = s.desired_tool_world_m;
        let m = s.tool_world_m;
        let e = m - d;
        let tool = wire::ToolTracking {
            desired_x_m: d[0],
            desired_y_m: d[1],
            desired_z_m: d[2],
            x_m: m[0],
            y_m: m[1],
            z_m: m[2],
            error_x_m: e[0],
            error_y_m: e[1],
            error_z_m: e[2],
            error_m: e.norm(),
        };
        self.write_mm(self.ch.viz_tool, t, tool);
        let q = s.arm.q_rad;
        let p = &s.platform;
        let joints = wire::JointAngles {
            theta1_rad: q[0],
            theta2_rad: q[1],
            theta3_rad: q[2],
            phi_rad: p.heading_rad,
        };
        self.write_mm(self.ch.viz_joints, t, joints);
        self.write_foxglove(self.ch.scene, t, viz::target(d.into(), ts));
        let r = self.scenario.recording;
        if t % r.path_sample_period_nanos == 0 {
            let (bx, by) = self.platform_params.control_point_m(p);
            for (path, pose) in [
                (
                    &mut self.tool_path,
                    viz::pose([m[0], m[1], m[2]], viz::identity()),
                ),
                (
                    &mut self.platform_path,
                    viz::pose([bx, by, 0.0], viz::yaw(p.heading_rad)),
                ),
            ] {
                if path.len() >= r.path_max_poses as usize {
                    path.pop_front();
                }
                path.push_back(pose);
            }
        }
    }

    /// The robot model, the desired line, and the paths so far.
    fn scene(&mut self, t: u64) {
        let ts = self.timestamp(t);
        self.write_foxglove(self.ch.scene, t, viz::scene(&self.geometry, ts));
        for (ch, poses) in [
            (self.ch.tool_path, self.tool_path.iter().cloned().collect()),
            (
                self.ch.platform_path,
                self.platform_path.iter().cloned().collect(),
            ),
        ] {
            self.write_foxglove(ch, t, viz::path(poses, ts));
        }
    }

    /// Writes what is still buffered, the run's last log line and the summary section;
    /// returns the messages written and, when paced, how close to its pace the run kept.
    pub(super) fn finish(mut self, summary: &RunSummary) -> (u64, Option<PaceReport>) {
        self.flush_joint_blocks();
        self.flush_plant_block();
        let t = summary.arm_steps * self.arm_period_nanos;
        self.scene(t);
        let e = &summary.after_settle;
        let how = if summary.stopped_early {
            "stopped early"
        } else {
            "finished"
        };
        self.log(
            t,
            fg::log::Level::Info,
            format!(
                "run {how} after {:.3} s: tool error after {:.1} s RMS {:.4} mm, max {:.4} mm",
                summary.duration_s,
                summary.settle_s,
                e.rms_m() * 1e3,
                e.max_m * 1e3
            ),
        );
        self.send_batch();
        // Dropping the sender ends the writer thread's loop; it then writes the summary.
        self.sink = None;
        let pace = self
            .live
            .as_ref()
            .and_then(|l| l.pacer.as_ref())
            .map(Pacer::report);
        (self.messages, pace)
    }
}

impl Observer for Recorder<'_> {
    fn coordinator(&mut self, time_nanos: u64, input: &NetworkInput, output: &NetworkOutput) {
        let step = time_nanos / self.arm_period_nanos;
        let (i, o) = (self.ch.network_in, self.ch.network_out);
        self.write_mm(i, time_nanos, convert::network_input_to_wire(step, input));
        self.write_mm(o, time_nanos, convert::network_output_to_wire(step, output));
        if output.final_error_m > self.scenario.network.tolerance_m
            && output.iterations >= self.scenario.network.max_iterations
        {
            self.log(
                time_nanos,
                fg::log::Level::Warning,
                format!(
                    "network stopped at its budget of {} iterations {:.3e} m from the target",
                    output.iterations, output.final_error_m
                ),
            );
        }
    }

    fn platform_control(
        &mut self,
        time_nanos: u64,
        input: &PlatformControlInput,
        output: &PlatformControlOutput,
    ) {
        let step = time_nanos / self.arm_period_nanos;
        let (i, o) = (self.ch.platform_in, self.ch.platform_out);
        self.write_mm(i, time_nanos, convert::platform_input_to_wire(step, input));
        self.write_mm(o, time_nanos, convert::platform_output_to_wire(step, output));
    }

    fn joint(&mut self, time_nanos: u64, s: &JointStep) {
        let step = time_nanos / self.arm_period_nanos;
        let b = &mut self.blocks;
        if s.joint == 0 {
            if b.precomp_in.steps == 0 {
                // One allocation per vector per block, not a chain of regrowths.
                let n = 3 * self.steps_per_message as usize;
                for v in [
                    &mut b.precomp_in.desired_rad,
                    &mut b.precomp_in.measured_rad,
                    &mut b.precomp_out.error_rad,
                    &mut b.precomp_out.delta_error_rad,
                    &mut b.precomp_out.correction_rad,
                    &mut b.precomp_out.corrected_rad,
                    &mut b.pid_in.error_rad,
                    &mut b.pid_in.error_rate_rad_per_s,
                    &mut b.pid_out.torque_nm,
                    &mut b.pid_out.unsaturated_torque_nm,
                ] {
                    v.reserve_exact(n);
                }
                b.pid_out.saturated.reserve_exact(n);
                b.precomp_in.first_step = step;
                b.precomp_out.first_step = step;
                b.pid_in.first_step = step;
                b.pid_out.first_step = step;
                b.pid_in.dt_s = s.pid_input.dt_s;
            }
            for m in [
                &mut b.precomp_in.steps,
                &mut b.precomp_out.steps,
                &mut b.pid_in.steps,
                &mut b.pid_out.steps,
            ] {
                *m += 1;
            }
        }
        convert::push_precompensator(
            &mut b.precomp_in,
            &mut b.precomp_out,
            &s.precompensator_input,
            &s.precompensator_output,
        );
        convert::push_pid(&mut b.pid_in, &mut b.pid_out, &s.pid_input, &s.pid_output);
        if s.pid_output.saturated != self.saturated[s.joint] {
            self.saturated[s.joint] = s.pid_output.saturated;
            let what = if s.pid_output.saturated {
                "saturates"
            } else {
                "leaves saturation"
            };
            self.log(
                time_nanos,
                fg::log::Level::Warning,
                format!("joint {} torque {what}", s.joint + 1),
            );
        }
        if s.joint == 2 && self.blocks.precomp_in.steps >= self.steps_per_message {
            self.flush_joint_blocks();
        }
    }

    fn plant(&mut self, s: &PlantSample) {
        let index = s.time_nanos / self.arm_period_nanos;
        let p = &mut self.blocks.plant;
        if p.steps == 0 {
            p.first_step = index;
            let n = self.steps_per_message as usize;
            for v in [
                &mut p.q_rad,
                &mut p.qd_rad_per_s,
                &mut p.qdd_rad_per_s2,
                &mut p.applied_torque_nm,
                &mut p.friction_torque_nm,
                &mut p.tool_m,
            ] {
                v.reserve_exact(3 * n);
            }
            for v in [
                &mut p.x_o_m,
                &mut p.y_o_m,
                &mut p.heading_rad,
                &mut p.wheel_right_rad,
                &mut p.wheel_left_rad,
                &mut p.wheel_right_rad_per_s,
                &mut p.wheel_left_rad_per_s,
            ] {
                v.reserve_exact(n);
            }
        }
        p.steps += 1;
        convert::push_plant(p, s);
        // The desired tool position belongs to the samples after a step (from sample 1),
        // in blocks alongside the plant's.
        if index > 0 {
            let r = &mut self.blocks.reference;
            if r.steps == 0 {
                r.first_step = index;
                r.desired_tool_m
                    .reserve_exact(3 * self.steps_per_message as usize);
            }
            r.steps += 1;
            convert::push_reference(r, s);
        }
        // The initial state alone, then blocks that end with each joint block.
        if index == 0 || p.steps >= self.steps_per_message {
            self.flush_plant_block();
        }
        let r = self.scenario.recording;
        if s.time_nanos % r.visual_period_nanos == 0 {
            self.visuals(s);
        }
        if s.time_nanos % r.scene_period_nanos == 0 {
            self.scene(s.time_nanos);
        }
        if s.time_nanos >= self.next_chunk_nanos {
            self.next_chunk_nanos += r.chunk_period_nanos;
            self.close_chunk();
        }
        if let Some(period) = self.live.as_ref().map(|l| l.coordinator_period_nanos) {
            if s.time_nanos % period == 0 {
                self.send_batch();
                if let Some(pacer) = self.live.as_mut().and_then(|l| l.pacer.as_mut()) {
                    pacer.wait_until(s.time_nanos);
                }
            }
        }
    }

    fn lost_track(&mut self, lost: &crate::sim::LostTrack) {
        self.log(
            lost.time_nanos,
            fg::log::Level::Error,
            format!(
                "not tracking: tool error {:.3} mm at step {} (t = {:.3} s) exceeds metrics.max_error_after_settle_m = {:.3} mm",
                lost.error_m * 1e3,
                lost.step,
                lost.time_nanos as f64 * 1e-9,
                lost.limit_m * 1e3
            ),
        );
    }

    fn wants_snapshot(&self, tick: u64) -> bool {
        (tick * self.arm_period_nanos) % self.scenario.recording.snapshot_period_nanos == 0
    }

    fn snapshot(&mut self, s: &Snapshot) {
        let t = s.tick * self.arm_period_nanos;
        let ch = self.ch.snapshot;
        self.write_mm(ch, t, convert::snapshot_to_wire(s));
    }

    fn should_stop(&self) -> bool {
        self.failed.load(Ordering::Relaxed) || self.stop.as_ref().is_some_and(|f| f.load(Ordering::Relaxed))
    }
}
