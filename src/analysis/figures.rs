//! The figures' data, decimated while the samples go by, so drawing a recording of any length
//! takes the same memory:
//!
//! * time plots keep, per bin of `TIME_BINS` across the run, the first, lowest, highest and
//!   last point (M4 aggregation): at two bins per pixel column the drawn line is the one all
//!   points would draw, extremes included;
//! * paths (Figures 15, 20, 21) keep every `stride`-th sample, the stride doubling whenever
//!   `PATH_POINTS` would be exceeded, plus the last sample; their axes come from the exact
//!   bounds of every sample;
//! * Figure 21's robot is drawn at the six samples `k (N − 1) / 5`, captured as they pass.

use super::series::{Extent, Sample};
use crate::math::Bounded;

/// Bins across a time plot: two per pixel column of the 1000-pixel-wide figures.
pub(crate) const TIME_BINS: u64 = 2000;
/// The most path points kept before the stride doubles.
pub(crate) const PATH_POINTS: usize = 8192;

/// One bin's first, lowest, highest and last point, as (sample, value).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Bin {
    first: (u64, f64),
    min: (u64, f64),
    max: (u64, f64),
    last: (u64, f64),
}

/// A time series reduced to at most four points per bin (M4).
#[derive(Debug, Clone, PartialEq)]
pub struct TimeSeries {
    samples: u64,
    bins: Vec<Option<Bin>>,
}

impl TimeSeries {
    /// A series over `samples` samples.
    pub fn new(samples: u64) -> TimeSeries {
        TimeSeries {
            samples: samples.max(1),
            bins: vec![None; TIME_BINS.min(samples.max(1)) as usize],
        }
    }

    /// Adds sample `n`'s value (samples may be skipped, not revisited).
    pub fn add(&mut self, n: u64, v: f64) {
        let count = self.bins.len() as u64;
        let k = ((u128::from(n) * u128::from(count) / u128::from(self.samples)) as u64).min(count - 1);
        let point = (n, v);
        match &mut self.bins[k as usize] {
            Some(b) => {
                // NaN never wins a comparison: a NaN extreme gives way to the first number.
                if v < b.min.1 || b.min.1.is_nan() {
                    b.min = point;
                }
                if v > b.max.1 || b.max.1.is_nan() {
                    b.max = point;
                }
                b.last = point;
            }
            empty => {
                *empty = Some(Bin {
                    first: point,
                    min: point,
                    max: point,
                    last: point,
                })
            }
        }
    }

    /// The kept points in sample order, each once, with `x` of their sample index.
    pub fn points(&self, x: impl Fn(u64) -> f64) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for b in self.bins.iter().flatten() {
            let mut four = [b.first, b.min, b.max, b.last];
            four.sort_by_key(|p| p.0);
            for (i, p) in four.iter().enumerate() {
                if i == 0 || p.0 != four[i - 1].0 {
                    out.push((x(p.0), p.1));
                }
            }
        }
        out
    }

    /// Whether no sample was added.
    pub fn is_empty(&self) -> bool {
        self.bins.iter().all(Option::is_none)
    }
}

/// Every `stride`-th sample of a path, and its last, within `PATH_POINTS`.
#[derive(Debug, Clone, PartialEq)]
pub struct Thinned {
    stride: u64,
    kept: Vec<Sample>,
    last: Option<Sample>,
}

impl Default for Thinned {
    fn default() -> Self {
        Thinned {
            stride: 1,
            kept: Vec::new(),
            last: None,
        }
    }
}

impl Thinned {
    /// Offers a sample (in order).
    pub fn add(&mut self, s: &Sample) {
        self.last = Some(*s);
        if s.n % self.stride != 0 {
            return;
        }
        if self.kept.len() == PATH_POINTS {
            self.stride *= 2;
            let stride = self.stride;
            self.kept.retain(|k| k.n % stride == 0);
            if s.n % stride != 0 {
                return;
            }
        }
        self.kept.push(*s);
    }

    /// The kept samples in order, ending with the last one offered.
    pub fn samples(&self) -> Vec<Sample> {
        let mut out = self.kept.clone();
        if let Some(last) = self.last {
            if out.last().map(|k| k.n) != Some(last.n) {
                out.push(last);
            }
        }
        out
    }
}

/// The smallest and largest finite value seen, per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds<const D: usize> {
    /// Lowest per axis (+∞ before any value).
    pub lo: [f64; D],
    /// Highest per axis (−∞ before any value).
    pub hi: [f64; D],
}

impl<const D: usize> Default for Bounds<D> {
    fn default() -> Self {
        Bounds {
            lo: [f64::INFINITY; D],
            hi: [f64::NEG_INFINITY; D],
        }
    }
}

impl<const D: usize> Bounds<D> {
    /// Widens the bounds to take in `p`'s finite coordinates.
    pub fn add(&mut self, p: [f64; D]) {
        for ((lo, hi), v) in self.lo.iter_mut().zip(&mut self.hi).zip(p) {
            if v.is_finite() {
                *lo = lo.at_most(v);
                *hi = hi.at_least(v);
            }
        }
    }

    /// Axis `i`'s lowest and highest, if any value was finite.
    pub fn axis(&self, i: usize) -> Option<(f64, f64)> {
        (self.lo[i] <= self.hi[i]).then_some((self.lo[i], self.hi[i]))
    }
}

/// Everything Figures 12–21 draw, built sample by sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Figures {
    /// The arm period, for sample times.
    pub arm_period_s: f64,
    /// The arm's link lengths, for Figure 21's robot.
    pub link_lengths_m: [f64; 3],
    /// The first sample's index (a window's first; sample n is kept as n − this).
    pub first_sample: u64,
    /// Plant samples the source holds.
    pub samples: u64,
    /// Whether the source has desired positions (Figures 12–14 need them).
    pub have_tracking: bool,
    /// Desired tool x, y, z over time.
    pub desired_m: [TimeSeries; 3],
    /// Measured tool x, y, z over time.
    pub measured_m: [TimeSeries; 3],
    /// Measured − desired, in mm, over time.
    pub error_mm: [TimeSeries; 3],
    /// θ1, θ2, θ3 over time.
    pub q_rad: [TimeSeries; 3],
    /// φ over time.
    pub heading_rad: TimeSeries,
    /// The paths' samples.
    pub path: Thinned,
    /// Bounds of every tool position.
    pub tool_bounds: Bounds<3>,
    /// Bounds of every desired position.
    pub desired_bounds: Bounds<3>,
    /// Bounds of every B.
    pub b_bounds: Bounds<2>,
    /// The samples Figure 21 draws the robot at.
    pub robot: Vec<Sample>,
    /// Their indexes, k (N − 1) / 5 for k = 0 … 5.
    robot_at: [u64; 6],
}

impl Figures {
    /// Ready for `extent.samples` samples of a run with these parameters.
    pub fn new(extent: Extent, arm_period_s: f64, link_lengths_m: [f64; 3]) -> Figures {
        let series = || std::array::from_fn(|_| TimeSeries::new(extent.samples));
        Figures {
            arm_period_s,
            link_lengths_m,
            first_sample: extent.first_sample,
            samples: extent.samples,
            have_tracking: extent.samples > 0 && extent.desired_entries > 0,
            desired_m: series(),
            measured_m: series(),
            error_mm: series(),
            q_rad: series(),
            heading_rad: TimeSeries::new(extent.samples),
            path: Thinned::default(),
            tool_bounds: Bounds::default(),
            desired_bounds: Bounds::default(),
            b_bounds: Bounds::default(),
            robot: Vec::new(),
            robot_at: std::array::from_fn(|k| k as u64 * extent.samples.saturating_sub(1) / 5),
        }
    }

    /// Takes in the next sample.
    pub fn add(&mut self, s: &Sample) {
        // Counted from the extent's first sample (a window's), so the bins and Figure 21's
        // six robots spread over what is drawn.
        let s = &Sample {
            n: s.n - self.first_sample,
            ..*s
        };
        let n = s.n;
        for i in 0..3 {
            self.measured_m[i].add(n, s.tool_m[i]);
            self.q_rad[i].add(n, s.q_rad[i]);
            if let Some(d) = s.desired_tool_m {
                self.desired_m[i].add(n, d[i]);
                self.error_mm[i].add(n, (s.tool_m[i] - d[i]) * 1e3);
            }
        }
        if let Some(p) = s.platform {
            self.heading_rad.add(n, p[2]);
        }
        self.tool_bounds.add(s.tool_m);
        if let Some(d) = s.desired_tool_m {
            self.desired_bounds.add(d);
        }
        if let Some(b) = s.b_m {
            self.b_bounds.add(b);
        }
        self.path.add(s);
        if self.robot_at.contains(&n) && s.platform.is_some() {
            self.robot.push(*s);
        }
    }

    /// Time of sample `n`.
    pub fn time_s(&self, n: u64) -> f64 {
        (self.first_sample + n) as f64 * self.arm_period_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: u64) -> Sample {
        Sample {
            n,
            time_s: n as f64,
            tool_m: [n as f64; 3],
            desired_tool_m: None,
            q_rad: [0.0; 3],
            platform: None,
            b_m: None,
            applied_torque_nm: [0.0; 3],
        }
    }

    #[test]
    fn m4_keeps_every_point_of_a_short_series_and_the_extremes_of_a_long_one() {
        let mut short = TimeSeries::new(100);
        for n in 0..100 {
            short.add(n, crate::math::sin(n as f64));
        }
        let all: Vec<(f64, f64)> = (0..100).map(|n| (n as f64, crate::math::sin(n as f64))).collect();
        assert_eq!(short.points(|n| n as f64), all);

        // 1 000 000 samples into 2000 bins of 500: four points a bin, and within each bin's
        // range the points are its first, last, lowest and highest.
        let total = 1_000_000u64;
        let v = |n: u64| ((n * 7919) % 1000) as f64 - (n % 3) as f64 * 0.25;
        let mut long = TimeSeries::new(total);
        for n in 0..total {
            long.add(n, v(n));
        }
        let points = long.points(|n| n as f64);
        assert!(points.len() <= 4 * TIME_BINS as usize, "{}", points.len());
        for bin in 0..TIME_BINS {
            let (a, b) = (bin * total / TIME_BINS, (bin + 1) * total / TIME_BINS);
            let kept: Vec<(f64, f64)> = points
                .iter()
                .copied()
                .filter(|p| p.0 >= a as f64 && p.0 < b as f64)
                .collect();
            let lo = (a..b).map(v).fold(f64::INFINITY, crate::math::min);
            let hi = (a..b).map(v).fold(f64::NEG_INFINITY, crate::math::max);
            assert_eq!(kept.first().unwrap(), &(a as f64, v(a)));
            assert_eq!(kept.last().unwrap(), &((b - 1) as f64, v(b - 1)));
            assert!(kept.iter().any(|p| p.1 == lo) && kept.iter().any(|p| p.1 == hi));
            assert!(kept.windows(2).all(|w| w[0].0 < w[1].0));
        }
    }

    #[test]
    fn thinning_keeps_a_regular_stride_within_the_cap_and_the_last_sample() {
        let mut t = Thinned::default();
        let total = 3 * PATH_POINTS as u64 + 6;
        for n in 0..total {
            t.add(&sample(n));
        }
        let kept = t.samples();
        // 3 × cap samples need a stride of 4 (2 would keep 1.5 × cap).
        let expected: Vec<u64> = (0..total).step_by(4).chain([total - 1]).collect();
        assert_eq!(kept.iter().map(|s| s.n).collect::<Vec<_>>(), expected);
        assert!(kept.len() <= PATH_POINTS + 1);
    }

    #[test]
    fn bounds_skip_non_finite_values() {
        let mut b = Bounds::<2>::default();
        assert_eq!(b.axis(0), None);
        b.add([1.0, f64::NAN]);
        b.add([-2.0, 3.0]);
        b.add([f64::INFINITY, 4.0]);
        assert_eq!(b.axis(0), Some((-2.0, 1.0)));
        assert_eq!(b.axis(1), Some((3.0, 4.0)));
    }
}
