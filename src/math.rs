//! The one place transcendental functions come from.
//!
//! `std`'s `sin`, `cos`, ... call the platform's libm, whose last-bit results differ between
//! operating systems and CPUs. A recording made on one machine must replay bit for bit on
//! another (DESIGN.md §4), so everything that is recorded or replayed goes through the pure-Rust
//! `libm` crate instead. `sqrt` is exempt: IEEE 754 requires it to be correctly rounded, so every
//! conforming platform gives the same bits.

use std::f64::consts::PI;

#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// Both at once; libm computes them together for the price of about one.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}

#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

#[inline]
pub fn tanh(x: f64) -> f64 {
    libm::tanh(x)
}

#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

#[inline]
pub fn sqrt(x: f64) -> f64 {
    x.sqrt()
}

#[inline]
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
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

#[inline]
pub fn deg_from_rad(angle_rad: f64) -> f64 {
    angle_rad * (180.0 / PI)
}

#[inline]
pub fn rad_from_deg(angle_deg: f64) -> f64 {
    angle_deg * (PI / 180.0)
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
}
