//! Target paths on the plane, sampled once per tick at a fixed arc length per step.

use serde::{Deserialize, Serialize};
use uvs_core::Vec2;

/// A target path (the `[target]` config section's `path`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PathSpec {
    /// The paper's ring: a circle of circumference `length_mm` starting at `start`, heading
    /// `heading_deg`, turning counter-clockwise (or clockwise).
    Ring {
        /// First point, mm.
        start: [f64; 2],
        /// Circumference, mm.
        length_mm: f64,
        /// Arc length per tick, mm.
        step_mm: f64,
        /// Initial direction of travel, degrees from +x.
        heading_deg: f64,
        /// Turn clockwise instead of counter-clockwise.
        #[serde(default)]
        clockwise: bool,
    },
    /// A straight line from `start` along `heading_deg`.
    Line {
        /// First point, mm.
        start: [f64; 2],
        /// Arc length per tick, mm.
        step_mm: f64,
        /// Direction of travel, degrees from +x.
        heading_deg: f64,
    },
    /// A figure-eight (lemniscate of Gerono) centred at `centre`, `width_mm` wide and half as
    /// tall, starting at its centre.
    FigureEight {
        /// Centre (and first point), mm.
        centre: [f64; 2],
        /// Total width, mm.
        width_mm: f64,
        /// Arc length per tick, mm.
        step_mm: f64,
    },
}

/// A sampled target path: position at each tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetPath {
    spec: PathSpec,
    /// Cumulative arc length of the figure-eight's parameter table.
    table: Vec<f64>,
}

const TABLE: usize = 4096;

fn gerono(t: f64, a: f64) -> Vec2 {
    Vec2::new(a * t.sin(), a * t.sin() * t.cos())
}

impl TargetPath {
    /// Prepares a path.
    pub fn new(spec: PathSpec) -> Self {
        let table = match spec {
            PathSpec::FigureEight { width_mm, .. } => {
                let a = 0.5 * width_mm;
                let mut acc = 0.0;
                let mut table = Vec::with_capacity(TABLE + 1);
                table.push(0.0);
                for i in 1..=TABLE {
                    let t0 = std::f64::consts::TAU * (i - 1) as f64 / TABLE as f64;
                    let t1 = std::f64::consts::TAU * i as f64 / TABLE as f64;
                    acc += (gerono(t1, a) - gerono(t0, a)).norm();
                    table.push(acc);
                }
                table
            }
            _ => Vec::new(),
        };
        Self { spec, table }
    }

    /// The spec.
    pub fn spec(&self) -> &PathSpec {
        &self.spec
    }

    /// The target's position at tick `k`, mm.
    pub fn position(&self, k: u64) -> Vec2 {
        match self.spec {
            PathSpec::Ring {
                start,
                length_mm,
                step_mm,
                heading_deg,
                clockwise,
            } => {
                let radius = length_mm / std::f64::consts::TAU;
                let sign = if clockwise { -1.0 } else { 1.0 };
                let h = heading_deg.to_radians();
                let dir = Vec2::new(h.cos(), h.sin());
                let normal = Vec2::new(-dir.y, dir.x) * sign;
                let centre = Vec2::from(start) + normal * radius;
                let angle = sign * (k as f64 * step_mm) / radius;
                let from_centre = -normal * radius;
                let (s, c) = angle.sin_cos();
                centre
                    + Vec2::new(
                        c * from_centre.x - s * from_centre.y,
                        s * from_centre.x + c * from_centre.y,
                    )
            }
            PathSpec::Line {
                start,
                step_mm,
                heading_deg,
            } => {
                let h = heading_deg.to_radians();
                Vec2::from(start) + Vec2::new(h.cos(), h.sin()) * (k as f64 * step_mm)
            }
            PathSpec::FigureEight {
                centre,
                width_mm,
                step_mm,
            } => {
                let total = *self.table.last().unwrap_or(&1.0);
                let s = (k as f64 * step_mm).rem_euclid(total.max(f64::MIN_POSITIVE));
                let i = self.table.partition_point(|&c| c <= s).clamp(1, TABLE);
                let (c0, c1) = (self.table[i - 1], self.table[i]);
                let frac = if c1 > c0 { (s - c0) / (c1 - c0) } else { 0.0 };
                let t = std::f64::consts::TAU * ((i - 1) as f64 + frac) / TABLE as f64;
                Vec2::from(centre) + gerono(t, 0.5 * width_mm)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_ring_starts_where_it_should_and_closes() {
        let path = TargetPath::new(PathSpec::Ring {
            start: [0.0, 480.0],
            length_mm: 1500.0,
            step_mm: 15.0,
            heading_deg: 0.0,
            clockwise: false,
        });
        assert!((path.position(0) - Vec2::new(0.0, 480.0)).norm() < 1e-9);
        assert!(
            (path.position(100) - path.position(0)).norm() < 1e-9,
            "closes after 100 steps"
        );
        for k in 0..100 {
            let chord = (path.position(k + 1) - path.position(k)).norm();
            assert!((chord - 15.0).abs() < 0.01, "chord {chord}");
        }
        // Counter-clockwise from heading +x: the first step goes right and slightly up.
        let d = path.position(1) - path.position(0);
        assert!(d.x > 14.9 && d.y > 0.0);
    }

    #[test]
    fn line_and_figure_eight_step_at_constant_speed() {
        let line = TargetPath::new(PathSpec::Line {
            start: [10.0, 20.0],
            step_mm: 5.0,
            heading_deg: 90.0,
        });
        assert!((line.position(4) - Vec2::new(10.0, 40.0)).norm() < 1e-9);
        let eight = TargetPath::new(PathSpec::FigureEight {
            centre: [0.0, 500.0],
            width_mm: 600.0,
            step_mm: 12.0,
        });
        assert!((eight.position(0) - Vec2::new(0.0, 500.0)).norm() < 1e-9);
        for k in 0..200 {
            let chord = (eight.position(k + 1) - eight.position(k)).norm();
            assert!(chord > 11.5 && chord <= 12.001, "chord {chord} at {k}");
            assert!(eight.position(k).x.abs() <= 300.0 + 1e-9);
        }
    }
}
