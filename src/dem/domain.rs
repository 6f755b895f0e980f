//! The simulation box: size per axis and, per axis, periodic wrap or two flat walls.

use nalgebra::Vector3;

/// Box `[0, length_x] x [0, length_y] x [0, length_z]` (m).
#[derive(Clone, Debug, PartialEq)]
pub struct Domain {
    pub length: Vector3<f64>,
    pub periodic: [bool; 3],
}

impl Domain {
    pub fn new(length: Vector3<f64>, periodic: [bool; 3]) -> Self {
        Self { length, periodic }
    }

    pub fn volume(&self) -> f64 {
        self.length.x * self.length.y * self.length.z
    }

    /// Minimum-image separation of two wrapped positions (|d| < L on periodic axes).
    /// The two branches mirror each other, so `min_image(-d) == -min_image(d)` bitwise,
    /// which keeps pair forces exactly antisymmetric.
    #[inline(always)]
    pub fn min_image(&self, d: Vector3<f64>) -> Vector3<f64> {
        per_axis(d, self.length, self.periodic, min_image_axis)
    }

    /// [`Self::min_image`] with the periodic axes known at compile time (`P* ==
    /// self.periodic[*]`), for the hot loops: no test of the flags per call.
    #[inline(always)]
    pub fn min_image_fixed<const PX: bool, const PY: bool, const PZ: bool>(&self, d: Vector3<f64>) -> Vector3<f64> {
        debug_assert_eq!([PX, PY, PZ], self.periodic);
        per_axis(d, self.length, [PX, PY, PZ], min_image_axis)
    }

    /// Map a position back into the box on periodic axes.
    #[inline(always)]
    pub fn wrap(&self, x: Vector3<f64>) -> Vector3<f64> {
        per_axis(x, self.length, self.periodic, wrap_axis)
    }

    /// [`Self::wrap`] with the periodic axes known at compile time.
    #[inline(always)]
    pub fn wrap_fixed<const PX: bool, const PY: bool, const PZ: bool>(&self, x: Vector3<f64>) -> Vector3<f64> {
        debug_assert_eq!([PX, PY, PZ], self.periodic);
        per_axis(x, self.length, [PX, PY, PZ], wrap_axis)
    }
}

/// `f` applied to each coordinate with its box length and periodic flag.
#[inline(always)]
fn per_axis(
    v: Vector3<f64>,
    length: Vector3<f64>,
    periodic: [bool; 3],
    f: impl Fn(f64, f64, bool) -> f64,
) -> Vector3<f64> {
    Vector3::new(f(v.x, length.x, periodic[0]), f(v.y, length.y, periodic[1]), f(v.z, length.z, periodic[2]))
}

#[inline(always)]
fn min_image_axis(d: f64, l: f64, periodic: bool) -> f64 {
    if !periodic {
        d
    } else if d > 0.5 * l {
        d - l
    } else if d < -0.5 * l {
        d + l
    } else {
        d
    }
}

#[inline(always)]
fn wrap_axis(x: f64, l: f64, periodic: bool) -> f64 {
    if !periodic || (x >= 0.0 && x < l) {
        return x;
    }
    // one box length covers every step (a particle never moves a box per step);
    // the general formula handles the rest, and the last guard catches x == l
    // produced by rounding a tiny negative x up
    let w = if x < 0.0 && x >= -l {
        x + l
    } else if x >= l && x < 2.0 * l {
        x - l
    } else {
        x - l * (x / l).floor()
    };
    if w >= l {
        w - l
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_image_is_antisymmetric_and_short() {
        let d = Domain::new(Vector3::new(1.0, 2.0, 3.0), [true, true, false]);
        let a = Vector3::new(0.9, -1.7, 2.5); // |d| < L on the periodic axes
        let m = d.min_image(a);
        // 0.9 - 1 = -0.1 ; -1.7 + 2 = 0.3 ; z not periodic stays 2.5
        assert!((m.x + 0.1).abs() < 1e-15 && (m.y - 0.3).abs() < 1e-15 && m.z == 2.5);
        assert_eq!(d.min_image(-a), -m);
    }

    #[test]
    fn wrap_stays_inside() {
        let d = Domain::new(Vector3::new(1.0, 1.0, 1.0), [true; 3]);
        for x in [-1e-17, -0.5, 1.0, 2.25, -3.0] {
            let w = d.wrap(Vector3::new(x, 0.5, 0.5));
            assert!(w.x >= 0.0 && w.x < 1.0, "{x} -> {}", w.x);
        }
    }
}
