//! The one place transcendental functions come from.
//!
//! `std`'s `sin`, `cos`, ... call the platform's libm, whose last-bit results differ between
//! operating systems and CPUs. A recording made on one machine must replay bit for bit on
//! another (ARCHITECTURE.md, "Determinism"), so everything that is recorded or replayed goes through the pure-Rust
//! `libm` crate instead. `sqrt` is exempt: IEEE 754 requires it to be correctly rounded, so every
//! conforming platform gives the same bits.

use std::f64::consts::PI;

#[inline]
/// sin, by libm.
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

#[inline]
/// cos, by libm.
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// Both at once; libm computes them together for the price of about one.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

#[inline]
/// arccos, by libm.
pub(crate) fn acos(x: f64) -> f64 {
    libm::acos(x)
}

#[inline]
/// atan2(y, x), by libm.
pub(crate) fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

#[inline]
/// tanh, by libm.
pub fn tanh(x: f64) -> f64 {
    libm::tanh(x)
}

#[inline]
/// eˣ, by libm.
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

#[inline]
/// √x: IEEE 754 requires it correctly rounded, so the hardware instruction is exact everywhere.
pub fn sqrt(x: f64) -> f64 {
    x.sqrt()
}

#[inline]
/// √(x² + y²) without overflow, by libm.
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
}

/// Base-10 logarithm, by libm (axis ticks and log-scaled figures: their pixels are outputs too).
#[inline]
pub(crate) fn log10(x: f64) -> f64 {
    libm::log10(x)
}

/// The larger of two numbers, the same bits on every CPU. `f64::max` is IEEE's maxNum, which
/// leaves the sign of two equal zeros to the hardware: `f64::min(-0.0, 0.0)` is +0 on x86-64 and
/// −0 on aarch64 (measured, ARCHITECTURE.md "Determinism"), and a recorded zero's sign is a bit
/// of the file. Here +0 is larger than −0 (IEEE 754-2019's maximumNumber), and a NaN loses to a
/// number, as in `f64::max`.
#[inline]
pub fn max(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else if b > a {
        b
    } else if a == b {
        // Equal: the same bits, or +0 and −0, where the sign bits' AND is +0's.
        f64::from_bits(a.to_bits() & b.to_bits())
    } else if a.is_nan() {
        b
    } else {
        a
    }
}

/// The smaller of two numbers, the same bits on every CPU: −0 is smaller than +0, a NaN loses
/// to a number (see [`max`]).
#[inline]
pub fn min(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else if b < a {
        b
    } else if a == b {
        // Equal: the same bits, or +0 and −0, where the sign bits' OR is −0's.
        f64::from_bits(a.to_bits() | b.to_bits())
    } else if a.is_nan() {
        b
    } else {
        a
    }
}

/// [`max`] and [`min`] in method position, where most bounds are written (`x.at_least(0.0)`);
/// `f64::max`/`min` themselves are refused by `clippy.toml`.
pub trait Bounded {
    /// The larger of `self` and `floor`, by [`max`].
    fn at_least(self, floor: f64) -> f64;
    /// The smaller of `self` and `ceiling`, by [`min`].
    fn at_most(self, ceiling: f64) -> f64;
}

impl Bounded for f64 {
    #[inline]
    fn at_least(self, floor: f64) -> f64 {
        max(self, floor)
    }
    #[inline]
    fn at_most(self, ceiling: f64) -> f64 {
        min(self, ceiling)
    }
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_angle_rad(angle_rad: f64) -> f64 {
    let mut a = libm::remainder(angle_rad, 2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// The angle `angle_rad` + 2πk nearest `near_rad`: the same direction, on `near_rad`'s turn.
#[inline]
pub(crate) fn on_turn_of_rad(angle_rad: f64, near_rad: f64) -> f64 {
    near_rad + wrap_angle_rad(angle_rad - near_rad)
}

#[inline]
/// Degrees from radians.
pub(crate) fn deg_from_rad(angle_rad: f64) -> f64 {
    angle_rad * (180.0 / PI)
}

#[inline]
/// Radians from degrees.
pub(crate) fn rad_from_deg(angle_deg: f64) -> f64 {
    angle_deg * (PI / 180.0)
}

/// Distance between two doubles in units in the last place, ordered by bit pattern across
/// the sign (0 for identical values; +0 and −0 count as one place). Replay reports it for every
/// mismatch, so "1 ULP" reads as rounding and "10¹⁸" as a different value.
pub fn ulps(a: f64, b: f64) -> u64 {
    let key = |x: f64| {
        let bits = x.to_bits() as i64;
        if bits < 0 {
            i64::MIN - bits
        } else {
            bits
        }
    };
    key(a).abs_diff(key(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_stays_in_half_open_interval() {
        for k in -20..=20 {
            let a = k as f64 * 0.7;
            let w = wrap_angle_rad(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            let turns = (a - w) / (2.0 * PI);
            assert!((turns - turns.round()).abs() < 1e-12);
        }
        assert_eq!(wrap_angle_rad(PI), PI);
        assert_eq!(wrap_angle_rad(-PI), PI);
    }

    #[test]
    fn max_and_min_order_signed_zeros_and_ignore_nan() {
        let bits = |x: f64| x.to_bits();
        for (a, b) in [(-0.0, 0.0), (0.0, -0.0)] {
            assert_eq!(bits(max(a, b)), bits(0.0));
            assert_eq!(bits(min(a, b)), bits(-0.0));
        }
        assert_eq!(max(1.0, f64::NAN), 1.0);
        assert_eq!(max(f64::NAN, 1.0), 1.0);
        assert_eq!(min(f64::NAN, -1.0), -1.0);
        assert_eq!(min(-1.0, f64::NAN), -1.0);
        assert!(max(f64::NAN, f64::NAN).is_nan());
        // Everywhere else, exactly what std gives (its only freedom is the zeros' sign).
        let values = [
            f64::NEG_INFINITY,
            -3.5,
            -1e-300,
            -0.0,
            0.0,
            5e-324,
            2.0,
            7.25,
            f64::INFINITY,
        ];
        for &a in &values {
            for &b in &values {
                if a != 0.0 || b != 0.0 {
                    #[allow(clippy::disallowed_methods)] // the reference this is checked against
                    let (std_max, std_min) = (a.max(b), a.min(b));
                    assert_eq!(bits(max(a, b)), bits(std_max), "max({a}, {b})");
                    assert_eq!(bits(min(a, b)), bits(std_min), "min({a}, {b})");
                }
            }
        }
    }

    #[test]
    fn ulps_counts_representable_doubles_between() {
        assert_eq!(ulps(1.0, 1.0), 0);
        assert_eq!(ulps(1.0, f64::from_bits(1.0f64.to_bits() + 1)), 1);
        assert_eq!(ulps(1.0, f64::from_bits(1.0f64.to_bits() + 3)), 3);
        // Across zero: −0 and +0 share a place, the smallest subnormals are one either side.
        assert_eq!(ulps(0.0, -0.0), 0);
        assert_eq!(ulps(f64::from_bits(1), -f64::from_bits(1)), 2);
        assert_eq!(ulps(2.0, 1.0), ulps(1.0, 2.0));
    }
}
