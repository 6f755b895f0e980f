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
    pub fn min_image(&self, mut d: Vector3<f64>) -> Vector3<f64> {
        for k in 0..3 {
            if self.periodic[k] {
                let l = self.length[k];
                if d[k] > 0.5 * l {
                    d[k] -= l;
                } else if d[k] < -0.5 * l {
                    d[k] += l;
                }
            }
        }
        d
    }

    /// Map a position back into the box on periodic axes.
    #[inline(always)]
    pub fn wrap(&self, mut x: Vector3<f64>) -> Vector3<f64> {
        for k in 0..3 {
            if self.periodic[k] {
                let l = self.length[k];
                if x[k] < 0.0 || x[k] >= l {
                    x[k] -= l * (x[k] / l).floor();
                    // floor can leave x == l through rounding of tiny negatives
                    if x[k] >= l {
                        x[k] -= l;
                    }
                }
            }
        }
        x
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
