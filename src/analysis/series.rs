//! The time series behind the figures and the CSV, one [`Sample`] per plant sample, from either
//! source: a [`Recording`] in memory, or the file streamed message by message. Both sources
//! hand the same samples to the same consumers (the CSV writer, the figures' decimation), so
//! the streamed outputs equal the in-memory ones by construction once the samples do, and
//! `tests/analyze.rs` checks that they do.

use std::collections::VecDeque;
use std::path::Path;

use prost::Message;

use super::Recording;
use crate::error::{Error, Result};
use crate::format::{block, convert, names};
use crate::model::{PlatformParams, PlatformState};
use crate::wire;

/// One plant sample with what the other channels say about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// The plant sample's index: 0 is the initial state, n the state after step n − 1.
    pub n: u64,
    /// Its time, n × the arm period.
    pub time_s: f64,
    /// The tool in the world.
    pub tool_m: [f64; 3],
    /// The desired tool position for this sample (none for sample 0, or past the reference's end).
    pub desired_tool_m: Option<[f64; 3]>,
    /// Joint angles (zeros when the plant message lacks them).
    pub q_rad: [f64; 3],
    /// The platform's O and heading, when recorded.
    pub platform: Option<[f64; 3]>,
    /// Point B, the platform's control point, when the platform is recorded.
    pub b_m: Option<[f64; 2]>,
    /// Applied torque (zeros when the plant message lacks it).
    pub applied_torque_nm: [f64; 3],
}

/// A source's size, known before its samples are handed over: consumers that bin by time need
/// the count, and the streamed source needs to know how many desired entries to wait for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Extent {
    /// The first plant sample's index: 0 for the whole run, later for a window's.
    pub first_sample: u64,
    /// Plant samples (the initial state included).
    pub samples: u64,
    /// Desired tool positions (for samples 1, 2, …).
    pub desired_entries: u64,
}

/// B of a recorded platform pose [x_O, y_O, φ] (eq. 10–11).
pub(crate) fn b_of(params: &PlatformParams, p: [f64; 3]) -> [f64; 2] {
    let state = PlatformState {
        x_o_m: p[0],
        y_o_m: p[1],
        heading_rad: p[2],
        ..Default::default()
    };
    let (x, y) = params.control_point_m(&state);
    [x, y]
}

impl Recording {
    /// How many samples [`Recording::for_each_sample`] hands over.
    pub(crate) fn extent(&self) -> Extent {
        Extent {
            first_sample: 0,
            samples: self.tool_m.len() as u64,
            desired_entries: self.desired_tool_m.len() as u64,
        }
    }

    /// Hands every plant sample over in order.
    pub(crate) fn for_each_sample(&self, each: &mut dyn FnMut(&Sample) -> Result<()>) -> Result<()> {
        let params = &self.loaded.scenario.platform;
        for (n, tool) in self.tool_m.iter().enumerate() {
            let platform = self.platform.get(n).copied();
            each(&Sample {
                n: n as u64,
                time_s: self.time_s(n),
                tool_m: *tool,
                desired_tool_m: n.checked_sub(1).and_then(|k| self.desired_tool_m.get(k)).copied(),
                q_rad: self.q_rad.get(n).copied().unwrap_or_default(),
                platform,
                b_m: platform.map(|p| b_of(params, p)),
                applied_torque_nm: self.applied_torque_nm.get(n).copied().unwrap_or_default(),
            })?;
        }
        Ok(())
    }
}

/// Plant samples waiting for their desired entry, and desired entries waiting for their
/// sample, joined by the sample index their blocks give them (`first_step` + k). Channels
/// are written step by step, so each queue holds at most about one message block: memory
/// does not grow with the file. Samples outside the extent (a window's) are passed over.
pub(crate) struct Joiner<'a> {
    params: &'a PlatformParams,
    arm_period_s: f64,
    extent: Extent,
    plant: VecDeque<Sample>,
    desired: VecDeque<[f64; 3]>,
}

impl<'a> Joiner<'a> {
    /// Ready for the samples of `extent`, which the pass before (the metrics') measured.
    pub(crate) fn new(loaded: &'a crate::scenario::LoadedScenario, extent: Extent) -> Self {
        Joiner {
            params: &loaded.scenario.platform,
            arm_period_s: loaded.scenario.timing.arm_period_nanos as f64 * 1e-9,
            extent,
            plant: VecDeque::new(),
            desired: VecDeque::new(),
        }
    }

    fn in_extent(&self, n: u64) -> bool {
        let first = self.extent.first_sample;
        n >= first && n - first < self.extent.samples
    }

    /// Takes in one message and hands over every sample that now has all it will get.
    pub(crate) fn message(
        &mut self,
        path: &Path,
        topic: &str,
        data: &[u8],
        each: &mut dyn FnMut(&Sample) -> Result<()>,
    ) -> Result<()> {
        let bad = |e: prost::DecodeError| Error::invalid(path, topic, format!("undecodable message: {e}"));
        match topic {
            names::PLANT => self.plant(&wire::PlantState::decode(data).map_err(bad)?),
            names::REFERENCE => {
                let m = wire::Reference::decode(data).map_err(bad)?;
                // Entry k is plant sample first_step + k.
                for (n, d) in (m.first_step..).zip(convert::reference_desired_m(&m)) {
                    if self.in_extent(n) {
                        self.desired.push_back(d);
                    }
                }
            }
            _ => return Ok(()),
        }
        self.drain(each)
    }

    /// Hands over what is left. Only a file that changed between the passes leaves samples
    /// waiting: they go as they are rather than be lost.
    pub(crate) fn finish(mut self, each: &mut dyn FnMut(&Sample) -> Result<()>) -> Result<()> {
        self.extent.desired_entries = 0;
        self.drain(each)
    }

    fn plant(&mut self, m: &wire::PlantState) {
        let mut poses = convert::plant_platform_poses(m);
        for (k, tool) in convert::plant_tools_m(m).enumerate() {
            let n = m.first_step + k as u64;
            let platform = poses.next();
            if !self.in_extent(n) {
                continue;
            }
            self.plant.push_back(Sample {
                n,
                time_s: n as f64 * self.arm_period_s,
                tool_m: tool,
                desired_tool_m: None,
                q_rad: block::joints_at(&m.q_rad, k).unwrap_or_default(),
                platform,
                b_m: platform.map(|p| b_of(self.params, p)),
                applied_torque_nm: block::joints_at(&m.applied_torque_nm, k).unwrap_or_default(),
            });
        }
    }

    /// Hands over every sample that has all it will get.
    fn drain(&mut self, each: &mut dyn FnMut(&Sample) -> Result<()>) -> Result<()> {
        // The desired entries taken in are those of samples `from`, `from` + 1, … (sample 0,
        // the initial state, has none).
        let from = self.extent.first_sample.max(1);
        while let Some(front) = self.plant.front() {
            let wants = front.n >= from && front.n - from < self.extent.desired_entries;
            let mut sample = *front;
            if wants {
                let Some(d) = self.desired.pop_front() else { break };
                sample.desired_tool_m = Some(d);
            }
            self.plant.pop_front();
            each(&sample)?;
        }
        Ok(())
    }
}
