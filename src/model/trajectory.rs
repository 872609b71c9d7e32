//! The task-space trajectory X_E(t) (chapter §4: "find the generalized trajectory q(t) for a
//! given task space trajectory X_E(t)"): the §7 line, a horizontal circle, waypoints joined by
//! tangent arcs, or a sampled path through a natural cubic spline (ARCHITECTURE.md,
//! "Trajectories").
//!
//! Each kind gives position, velocity and acceleration at any time, analytically; after its
//! end it holds still. Built once from a validated scenario ([`crate::scenario::Task`]); the
//! simulation evaluates it twice per arm step, so the evaluation allocates nothing and a
//! sampled path finds its interval by bisection.

use crate::math::Bounded;
use std::sync::Arc;

use nalgebra::Vector3;

use crate::math::{acos, sin_cos, sqrt};

/// Where the tool should be, how fast it should move and how it should accelerate, at one
/// instant (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// X_E(t).
    pub position_m: [f64; 3],
    /// Ẋ_E(t).
    pub velocity_mps: [f64; 3],
    /// Ẍ_E(t).
    pub acceleration_mps2: [f64; 3],
}

/// A compiled trajectory: cheap to clone (a sampled path shares its spline).
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    /// P1 → P2 at uniform speed, then holding at P2: the chapter's §7 task.
    Line(Line),
    /// A horizontal circle at constant angular rate.
    Circle(Circle),
    /// Straight segments at constant speed, corners rounded by tangent arcs.
    Waypoints(Waypoints),
    /// A sampled path, interpolated by a natural cubic spline.
    Samples(Samples),
}

/// The §7 line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// P1.
    pub start_m: [f64; 3],
    /// P2.
    pub goal_m: [f64; 3],
    /// Time from P1 to P2; 0 holds at P2 from the start.
    pub move_duration_s: f64,
}

/// A horizontal circle: centre + r (cos a, sin a, 0) with a = a0 + ω t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Its centre; the circle lies at this height.
    pub center_m: [f64; 3],
    /// r.
    pub radius_m: f64,
    /// ω = 2π / period: positive counter-clockwise seen from above.
    pub rate_rad_per_s: f64,
    /// a0.
    pub start_angle_rad: f64,
    /// turns × |period|.
    pub end_s: f64,
}

/// Waypoints joined by straight segments and tangent corner arcs, at one speed.
#[derive(Debug, Clone, PartialEq)]
pub struct Waypoints {
    /// The tool's speed along the path.
    pub speed_mps: f64,
    pieces: Arc<[Piece]>,
    /// Arc length to the end of each piece.
    ends_m: Arc<[f64]>,
    end_m: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Piece {
    /// from + s d, s in [0, length].
    Segment {
        from_m: Vector3<f64>,
        direction: Vector3<f64>,
    },
    /// centre + r (−n cos β + d sin β), β = s / r in [0, angle]: tangent to d at its start,
    /// turning towards n.
    Arc {
        center_m: Vector3<f64>,
        radius_m: f64,
        /// The incoming direction.
        tangent: Vector3<f64>,
        /// Unit, perpendicular to `tangent`, towards the corner's inside.
        inward: Vector3<f64>,
    },
}

/// A sampled path: per interval k, p(τ) = a + b τ + c τ² + d τ³ with τ = t − t_k, for each
/// axis; the first sample is at t = 0 (the file's times are shifted so).
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    times_s: Arc<[f64]>,
    /// Per interval: [a, b, c, d] per axis.
    coefficients: Arc<[[[f64; 4]; 3]]>,
    points_m: Arc<[[f64; 3]]>,
}

/// A corner that cannot be rounded as asked: a reason with the numbers, for the scenario's
/// error.
#[derive(Debug, Clone, PartialEq)]
pub struct CornerError {
    /// The waypoint (0-based) whose corner fails.
    pub waypoint: usize,
    /// What is wrong.
    pub message: String,
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn held(position_m: [f64; 3]) -> Motion {
    Motion {
        position_m,
        ..Motion::default()
    }
}

impl Line {
    /// Exactly the arithmetic of every recording before trajectory kinds existed, so the §7
    /// line's files keep their bytes: P1 + (P2 − P1) clamp(t / T).
    #[inline]
    fn position_m(&self, t_s: f64) -> [f64; 3] {
        let s = if self.move_duration_s > 0.0 {
            (t_s / self.move_duration_s).clamp(0.0, 1.0)
        } else {
            1.0
        };
        std::array::from_fn(|i| self.start_m[i] + (self.goal_m[i] - self.start_m[i]) * s)
    }

    fn motion(&self, t_s: f64) -> Motion {
        let moving = self.move_duration_s > 0.0 && (0.0..self.move_duration_s).contains(&t_s);
        Motion {
            position_m: self.position_m(t_s),
            velocity_mps: std::array::from_fn(|i| {
                if moving {
                    (self.goal_m[i] - self.start_m[i]) / self.move_duration_s
                } else {
                    0.0
                }
            }),
            acceleration_mps2: [0.0; 3],
        }
    }
}

impl Circle {
    /// From the scenario's keys: one turn takes |period| (counter-clockwise for a positive one).
    pub fn new(center_m: [f64; 3], radius_m: f64, period_s: f64, turns: f64, start_angle_rad: f64) -> Self {
        Circle {
            center_m,
            radius_m,
            rate_rad_per_s: 2.0 * std::f64::consts::PI / period_s,
            start_angle_rad,
            end_s: turns * period_s.abs(),
        }
    }

    #[inline]
    fn angle_rad(&self, t_s: f64) -> f64 {
        self.start_angle_rad + self.rate_rad_per_s * t_s.clamp(0.0, self.end_s)
    }

    #[inline]
    fn position_m(&self, t_s: f64) -> [f64; 3] {
        let (s, c) = sin_cos(self.angle_rad(t_s));
        let [x, y, z] = self.center_m;
        [x + self.radius_m * c, y + self.radius_m * s, z]
    }

    fn motion(&self, t_s: f64) -> Motion {
        let position_m = self.position_m(t_s);
        if !(0.0..self.end_s).contains(&t_s) {
            return held(position_m);
        }
        let (s, c) = sin_cos(self.angle_rad(t_s));
        let (r, w) = (self.radius_m, self.rate_rad_per_s);
        Motion {
            position_m,
            velocity_mps: [-r * w * s, r * w * c, 0.0],
            acceleration_mps2: [-r * w * w * c, -r * w * w * s, 0.0],
        }
    }
}

impl Waypoints {
    /// Segments between consecutive points, each inner corner rounded by an arc of
    /// `corner_radius_m` tangent to both segments (0: a sharp corner, where the velocity
    /// turns at once). Refuses equal consecutive points, a reversal that cannot be rounded,
    /// and a corner whose arc needs more than half of either segment.
    pub fn new(points_m: &[[f64; 3]], speed_mps: f64, corner_radius_m: f64) -> Result<Self, CornerError> {
        let p: Vec<Vector3<f64>> = points_m.iter().map(|&x| v3(x)).collect();
        let mut directions = Vec::with_capacity(p.len().saturating_sub(1));
        let mut lengths = Vec::with_capacity(p.len().saturating_sub(1));
        for k in 1..p.len() {
            let d = p[k] - p[k - 1];
            let length = d.norm();
            if length <= 0.0 {
                return Err(CornerError {
                    waypoint: k,
                    message: format!("equals waypoint {} (two equal consecutive points)", k - 1),
                });
            }
            directions.push(d / length);
            lengths.push(length);
        }
        // How much of each end of each segment its corner arcs take.
        let mut trimmed = vec![[0.0f64; 2]; lengths.len()];
        let mut corners = Vec::new();
        for k in 1..p.len().saturating_sub(1) {
            let (d1, d2) = (directions[k - 1], directions[k]);
            let cos_turn = d1.dot(&d2).clamp(-1.0, 1.0);
            if corner_radius_m <= 0.0 || cos_turn >= 1.0 - 1e-12 {
                corners.push(None);
                continue;
            }
            let shorter = lengths[k - 1].at_most(lengths[k]);
            if corner_radius_m > shorter / 2.0 {
                return Err(CornerError {
                    waypoint: k,
                    message: format!(
                        "corner_radius_m {corner_radius_m} m is more than half the shorter of its segments ({shorter:.4} m / 2)"
                    ),
                });
            }
            let turn_rad = acos(cos_turn);
            let (s_half, c_half) = sin_cos(turn_rad / 2.0);
            if c_half < 1e-9 {
                return Err(CornerError {
                    waypoint: k,
                    message:
                        "the path reverses there; a reversal cannot be rounded (add a waypoint beside it)"
                            .into(),
                });
            }
            let tangent_m = corner_radius_m * s_half / c_half;
            for (segment, length) in [(k - 1, lengths[k - 1]), (k, lengths[k])] {
                if tangent_m > length / 2.0 {
                    return Err(CornerError {
                        waypoint: k,
                        message: format!(
                            "a turn of {:.1}° rounded at {corner_radius_m} m needs {tangent_m:.4} m of each segment, more than half of segment {segment} ({length:.4} m)",
                            turn_rad.to_degrees()
                        ),
                    });
                }
            }
            trimmed[k - 1][1] = tangent_m;
            trimmed[k][0] = tangent_m;
            let inward = (d2 - d1 * cos_turn).normalize();
            let arc_from = p[k] - d1 * tangent_m;
            corners.push(Some((
                Piece::Arc {
                    center_m: arc_from + inward * corner_radius_m,
                    radius_m: corner_radius_m,
                    tangent: d1,
                    inward,
                },
                corner_radius_m * turn_rad,
            )));
        }
        let mut pieces = Vec::new();
        let mut ends_m = Vec::new();
        let mut travelled_m = 0.0;
        for k in 0..lengths.len() {
            let [head, tail] = trimmed[k];
            pieces.push(Piece::Segment {
                from_m: p[k] + directions[k] * head,
                direction: directions[k],
            });
            travelled_m += lengths[k] - head - tail;
            ends_m.push(travelled_m);
            if let Some(Some((arc, length))) = corners.get(k) {
                pieces.push(*arc);
                travelled_m += length;
                ends_m.push(travelled_m);
            }
        }
        Ok(Waypoints {
            speed_mps,
            pieces: pieces.into(),
            ends_m: ends_m.into(),
            end_m: *points_m.last().expect("at least two points"),
        })
    }

    /// The path's length.
    pub fn length_m(&self) -> f64 {
        *self.ends_m.last().unwrap_or(&0.0)
    }

    fn end_s(&self) -> f64 {
        self.length_m() / self.speed_mps
    }

    /// The piece holding arc length `s` (the earlier one at a boundary), and where it starts.
    #[inline]
    fn piece_at(&self, s_m: f64) -> (usize, f64) {
        let k = self
            .ends_m
            .partition_point(|&end| end < s_m)
            .min(self.pieces.len() - 1);
        (k, if k == 0 { 0.0 } else { self.ends_m[k - 1] })
    }

    /// Position, unit tangent and curvature vector at arc length `s` within the path.
    #[inline]
    fn at(&self, s_m: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let (k, start_m) = self.piece_at(s_m);
        let along_m = s_m - start_m;
        match self.pieces[k] {
            Piece::Segment { from_m, direction } => {
                (from_m + direction * along_m, direction, Vector3::zeros())
            }
            Piece::Arc {
                center_m,
                radius_m,
                tangent,
                inward,
            } => {
                let (s, c) = sin_cos(along_m / radius_m);
                (
                    center_m + (tangent * s - inward * c) * radius_m,
                    inward * s + tangent * c,
                    (inward * c - tangent * s) / radius_m,
                )
            }
        }
    }

    #[inline]
    fn position_m(&self, t_s: f64) -> [f64; 3] {
        if t_s >= self.end_s() {
            return self.end_m;
        }
        self.at(self.speed_mps * t_s.at_least(0.0)).0.into()
    }

    fn motion(&self, t_s: f64) -> Motion {
        if !(0.0..self.end_s()).contains(&t_s) {
            return held(self.position_m(t_s));
        }
        let v = self.speed_mps;
        let (p, tangent, curvature) = self.at(v * t_s);
        Motion {
            position_m: p.into(),
            velocity_mps: (tangent * v).into(),
            acceleration_mps2: (curvature * (v * v)).into(),
        }
    }

    /// Whether [t0, t1] lies within one straight segment (X_E affine there).
    fn straight_over(&self, t0_s: f64, t1_s: f64) -> bool {
        let end_s = self.end_s();
        if t0_s >= end_s {
            return true;
        }
        if t1_s > end_s || t0_s < 0.0 {
            return false;
        }
        let (k0, _) = self.piece_at(self.speed_mps * t0_s);
        let (k1, _) = self.piece_at(self.speed_mps * t1_s);
        let at_boundary = self.ends_m[k0] <= self.speed_mps * t0_s;
        k0 == k1 && !at_boundary && matches!(self.pieces[k0], Piece::Segment { .. })
    }
}

impl Samples {
    /// A natural cubic spline through `points_m` at `times_s` (strictly increasing, at least
    /// two; the caller checks). Times are shifted so that the first is 0.
    pub fn new(times_s: &[f64], points_m: &[[f64; 3]]) -> Self {
        let t0 = times_s[0];
        let t: Vec<f64> = times_s.iter().map(|x| x - t0).collect();
        let n = t.len();
        let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        let mut coefficients = vec![[[0.0; 4]; 3]; n - 1];
        for axis in 0..3 {
            let y: Vec<f64> = points_m.iter().map(|p| p[axis]).collect();
            let m = natural_second_derivatives(&h, &y);
            for k in 0..n - 1 {
                let hk = h[k];
                let slope = (y[k + 1] - y[k]) / hk;
                coefficients[k][axis] = [
                    y[k],
                    slope - hk * (2.0 * m[k] + m[k + 1]) / 6.0,
                    m[k] / 2.0,
                    (m[k + 1] - m[k]) / (6.0 * hk),
                ];
            }
        }
        Samples {
            times_s: t.into(),
            coefficients: coefficients.into(),
            points_m: points_m.into(),
        }
    }

    fn end_s(&self) -> f64 {
        *self.times_s.last().expect("at least two samples")
    }

    /// The rows it interpolates: times (from 0) and points.
    pub fn rows(&self) -> (&[f64], &[[f64; 3]]) {
        (&self.times_s, &self.points_m)
    }

    /// The interval holding t (clamped to the path) and τ within it.
    #[inline]
    fn interval(&self, t_s: f64) -> (usize, f64) {
        let t = t_s.clamp(0.0, self.end_s());
        let k = self
            .times_s
            .partition_point(|&x| x <= t)
            .clamp(1, self.times_s.len() - 1)
            - 1;
        (k, t - self.times_s[k])
    }

    #[inline]
    fn position_m(&self, t_s: f64) -> [f64; 3] {
        if t_s >= self.end_s() {
            return *self.points_m.last().expect("at least two samples");
        }
        let (k, tau) = self.interval(t_s);
        self.coefficients[k].map(|[a, b, c, d]| a + tau * (b + tau * (c + tau * d)))
    }

    fn motion(&self, t_s: f64) -> Motion {
        if !(0.0..self.end_s()).contains(&t_s) {
            return held(self.position_m(t_s));
        }
        let (k, tau) = self.interval(t_s);
        let c = &self.coefficients[k];
        Motion {
            position_m: self.position_m(t_s),
            velocity_mps: c.map(|[_, b, c, d]| b + tau * (2.0 * c + 3.0 * d * tau)),
            acceleration_mps2: c.map(|[_, _, c, d]| 2.0 * c + 6.0 * d * tau),
        }
    }
}

/// M_i = s''(t_i) of the natural cubic spline (M_0 = M_n = 0), by the tridiagonal (Thomas)
/// solve of h_{i−1} M_{i−1} + 2 (h_{i−1} + h_i) M_i + h_i M_{i+1} = 6 (Δ_i − Δ_{i−1}).
fn natural_second_derivatives(h: &[f64], y: &[f64]) -> Vec<f64> {
    let n = y.len();
    let mut m = vec![0.0; n];
    if n < 3 {
        return m;
    }
    let inner = n - 2;
    let mut diag = vec![0.0; inner];
    let mut rhs = vec![0.0; inner];
    for i in 0..inner {
        let (h0, h1) = (h[i], h[i + 1]);
        diag[i] = 2.0 * (h0 + h1);
        rhs[i] = 6.0 * ((y[i + 2] - y[i + 1]) / h1 - (y[i + 1] - y[i]) / h0);
    }
    for i in 1..inner {
        let w = h[i] / diag[i - 1];
        diag[i] -= w * h[i];
        rhs[i] -= w * rhs[i - 1];
    }
    m[inner] = rhs[inner - 1] / diag[inner - 1];
    for i in (0..inner - 1).rev() {
        m[i + 1] = (rhs[i] - h[i + 1] * m[i + 2]) / diag[i];
    }
    m
}

/// Most points the scene's line strip of the desired path holds (a 1 m circle drawn with them
/// is within 0.1 mm of the true one).
pub const MAX_DRAWN_POINTS: usize = 256;

impl Trajectory {
    /// X_E(t): the hot path (the network's target, every sample's desired point).
    #[inline]
    pub fn position_m(&self, t_s: f64) -> [f64; 3] {
        match self {
            Trajectory::Line(l) => l.position_m(t_s),
            Trajectory::Circle(c) => c.position_m(t_s),
            Trajectory::Waypoints(w) => w.position_m(t_s),
            Trajectory::Samples(s) => s.position_m(t_s),
        }
    }

    /// Position, velocity and acceleration at t.
    pub fn motion(&self, t_s: f64) -> Motion {
        match self {
            Trajectory::Line(l) => l.motion(t_s),
            Trajectory::Circle(c) => c.motion(t_s),
            Trajectory::Waypoints(w) => w.motion(t_s),
            Trajectory::Samples(s) => s.motion(t_s),
        }
    }

    /// When the motion ends: X_E holds still from then on.
    pub fn end_s(&self) -> f64 {
        match self {
            Trajectory::Line(l) => l.move_duration_s,
            Trajectory::Circle(c) => c.end_s,
            Trajectory::Waypoints(w) => w.end_s(),
            Trajectory::Samples(s) => s.end_s(),
        }
    }

    /// X_E(t) is affine in t over [t0, t1]: a straight stretch at its one speed, or holding
    /// still (the simulation's ramps then need no progress correction, `Simulation::ramp_s`).
    pub fn is_affine_over(&self, t0_s: f64, t1_s: f64) -> bool {
        match self {
            // The line's test as it always was, so that its files keep their bytes.
            Trajectory::Line(l) => (t1_s <= l.move_duration_s) || (t0_s >= l.move_duration_s),
            Trajectory::Waypoints(w) => w.straight_over(t0_s, t1_s),
            _ => t0_s >= self.end_s(),
        }
    }

    /// The desired path as a polyline for drawing: the line's two ends, a waypoint path's
    /// corners and arcs, a circle or a sampled path at up to [`MAX_DRAWN_POINTS`] instants.
    pub fn drawn_m(&self) -> Vec<[f64; 3]> {
        match self {
            Trajectory::Line(l) => vec![l.start_m, l.goal_m],
            Trajectory::Samples(s) if s.points_m.len() <= MAX_DRAWN_POINTS => s.points_m.to_vec(),
            Trajectory::Waypoints(w) if w.pieces.iter().all(|p| matches!(p, Piece::Segment { .. })) => {
                let mut out: Vec<[f64; 3]> = w
                    .pieces
                    .iter()
                    .map(|p| match p {
                        Piece::Segment { from_m, .. } => (*from_m).into(),
                        Piece::Arc { .. } => unreachable!("only segments"),
                    })
                    .collect();
                out.push(w.end_m);
                out
            }
            _ => {
                let end_s = self.end_s();
                let n = MAX_DRAWN_POINTS - 1;
                (0..=n)
                    .map(|k| self.position_m(end_s * k as f64 / n as f64))
                    .collect()
            }
        }
    }

    /// The largest tool displacement over any window, against what the platform and the
    /// arm's reach allow: `Some((t0, window, distance))` of the worst window whose distance
    /// exceeds `speed_mps · window + slack_m`. The path is sampled at 1025 instants
    /// (every window between two of them is checked).
    pub(crate) fn outruns(&self, speed_mps: f64, slack_m: f64) -> Option<(f64, f64, f64)> {
        let end_s = self.end_s();
        if end_s <= 0.0 {
            return None;
        }
        let n = 1024usize;
        let step_s = end_s / n as f64;
        let points: Vec<Vector3<f64>> = (0..=n).map(|k| v3(self.position_m(step_s * k as f64))).collect();
        let mut worst: Option<(f64, f64, f64, f64)> = None;
        for i in 0..n {
            for j in i + 1..=n {
                let window_s = step_s * (j - i) as f64;
                let distance_m = (points[j] - points[i]).norm();
                let excess_m = distance_m - speed_mps * window_s - slack_m;
                if excess_m > 0.0 && worst.is_none_or(|w| excess_m > w.3) {
                    worst = Some((step_s * i as f64, window_s, distance_m, excess_m));
                }
            }
        }
        worst.map(|(t0, w, d, _)| (t0, w, d))
    }

    /// The lowest and highest point of the path.
    pub(crate) fn height_range_m(&self) -> (f64, f64) {
        let z: Vec<f64> = match self {
            Trajectory::Line(l) => vec![l.start_m[2], l.goal_m[2]],
            Trajectory::Circle(c) => vec![c.center_m[2]],
            Trajectory::Waypoints(w) => {
                let mut z: Vec<f64> = w
                    .pieces
                    .iter()
                    .map(|p| match p {
                        Piece::Segment { from_m, .. } => from_m[2],
                        Piece::Arc { .. } => f64::NAN,
                    })
                    .filter(|z| z.is_finite())
                    .collect();
                z.push(w.end_m[2]);
                // Arcs lie between their segments' heights; their own extremes are sampled.
                let end_s = self.end_s();
                z.extend((0..=1024).map(|k| self.position_m(end_s * k as f64 / 1024.0)[2]));
                z
            }
            // A cubic spline can overshoot its samples: sampled finely.
            Trajectory::Samples(s) => {
                let end_s = s.end_s();
                let n = (s.times_s.len() * 8).min(1 << 16);
                (0..=n)
                    .map(|k| self.position_m(end_s * k as f64 / n as f64)[2])
                    .collect()
            }
        };
        z.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.at_most(x), hi.at_least(x))
        })
    }
}

/// √ of a sum of squares, for a 3-vector as an array.
pub(crate) fn norm_m(v: [f64; 3]) -> f64 {
    sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
}
