//! Airplanes: fuselage (0), wings (1), horizontal tail (2), fin (3), engines (4). The nose
//! points to +z.

use super::{Builder, ConvexSolid};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};

const FUSELAGE: u16 = 0;
const WINGS: u16 = 1;
const TAIL: u16 = 2;
const FIN: u16 = 3;
const ENGINES: u16 = 4;

/// Local frame of a horizontal lifting surface: chord along world z, span along world x,
/// thickness along world y.
fn spanwise() -> Mat3 {
    Mat3::from_cols(Vec3::Z, Vec3::X, Vec3::Y)
}

/// A tapered lifting surface from a root at `root` (chord centre) to a tip `span` away, with
/// the tip's chord centre moved back by `sweep` and up by `rise`.
struct Surface {
    root: Vec3,
    root_chord: f32,
    tip_chord: f32,
    root_t: f32,
    tip_t: f32,
    span: f32,
    sweep: f32,
    rise: f32,
}

impl Surface {
    fn solid(&self, frame: Mat3) -> ConvexSolid {
        ConvexSolid::tapered(
            self.root,
            frame,
            [self.root_chord * 0.5, self.root_t * 0.5],
            [self.tip_chord * 0.5, self.tip_t * 0.5],
            Vec3::ZERO,
            Vec3::new(-self.sweep, self.span, self.rise),
        )
    }
}

pub(super) fn build(b: &mut Builder, rng: &mut SeededRng) {
    let length = 1.0;
    let r = rng.range(0.045, 0.09);
    let body_front = length * rng.range(0.22, 0.32);
    let body_back = -length * rng.range(0.2, 0.3);
    b.add(
        FUSELAGE,
        ConvexSolid::frustum(
            Vec3::new(0.0, 0.0, body_back),
            Vec3::new(0.0, 0.0, body_front),
            r,
            r,
            16,
            1.0,
        ),
    );
    let nose = length * rng.range(0.08, 0.18);
    b.add(
        FUSELAGE,
        ConvexSolid::frustum(
            Vec3::new(0.0, 0.0, body_front),
            Vec3::new(0.0, -r * 0.2, body_front + nose),
            r,
            r * rng.range(0.1, 0.35),
            16,
            1.0,
        ),
    );
    let tail_len = length * rng.range(0.18, 0.28);
    let tail_end = body_back - tail_len;
    let tail_r = r * rng.range(0.2, 0.4);
    b.add(
        FUSELAGE,
        ConvexSolid::frustum(
            Vec3::new(0.0, 0.0, body_back),
            Vec3::new(0.0, r - tail_r, tail_end),
            r,
            tail_r,
            16,
            1.0,
        ),
    );

    let style = *rng.pick(&["straight", "swept", "swept", "delta"]);
    b.style(format!("{style} wings"));
    let root_chord = length
        * match style {
            "delta" => rng.range(0.35, 0.5),
            _ => rng.range(0.12, 0.25),
        };
    let (span, taper, sweep) = match style {
        "straight" => (
            rng.range(0.35, 0.6),
            rng.range(0.5, 1.0),
            rng.range(-0.02, 0.05),
        ),
        "swept" => (
            rng.range(0.35, 0.55),
            rng.range(0.25, 0.5),
            rng.range(0.15, 0.35),
        ),
        _ => (rng.range(0.22, 0.35), rng.range(0.04, 0.15), 0.0),
    };
    let tip_chord = root_chord * taper;
    // Delta wings: leading edge swept so the trailing edge is straight.
    let sweep = if style == "delta" {
        (root_chord - tip_chord) * 0.5 * rng.range(0.9, 1.1)
    } else {
        sweep
    };
    let wing_y = r * rng.range(-0.6, 0.6);
    let wing_z = length * rng.range(-0.08, 0.06)
        + if style == "delta" {
            -root_chord * 0.25
        } else {
            0.0
        };
    let root_t = rng.range(0.02, 0.035);
    let wing = Surface {
        root: Vec3::new(r * 0.5, wing_y, wing_z),
        root_chord,
        tip_chord,
        root_t,
        tip_t: root_t * rng.range(0.4, 0.8),
        span: span - r * 0.5,
        sweep,
        rise: rng.range(0.0, 0.06),
    };
    b.add_pair(WINGS, wing.solid(spanwise()));

    let fin_h = rng.range(0.12, 0.22);
    let fin_chord = rng.range(0.1, 0.2);
    let fin_root = Vec3::new(0.0, r * 0.5, tail_end + fin_chord * 0.55);
    let t_tail = style != "delta" && rng.chance(0.25);
    if style != "delta" {
        b.style(if t_tail { "T-tail" } else { "low tail" });
        let chord = rng.range(0.07, 0.14);
        let tail_y = if t_tail {
            fin_root.y + fin_h * 0.95
        } else {
            r * 0.3
        };
        let tail_z = if t_tail {
            fin_root.z - fin_chord * 0.3
        } else {
            tail_end + chord * 0.7
        };
        let tail = Surface {
            root: Vec3::new(if t_tail { 0.0 } else { tail_r * 0.5 }, tail_y, tail_z),
            root_chord: chord,
            tip_chord: chord * rng.range(0.4, 0.8),
            root_t: 0.015,
            tip_t: 0.01,
            span: rng.range(0.12, 0.22),
            sweep: rng.range(0.0, 0.08),
            rise: rng.range(0.0, 0.02),
        };
        b.add_pair(TAIL, tail.solid(spanwise()));
    }
    // The fin: span along +y, chord along z, thickness along x.
    let fin = Surface {
        root: fin_root,
        root_chord: fin_chord,
        tip_chord: fin_chord * rng.range(0.4, 0.8),
        root_t: 0.018,
        tip_t: 0.01,
        span: fin_h,
        sweep: rng.range(0.03, 0.12),
        rise: 0.0,
    };
    b.add(FIN, fin.solid(Mat3::from_cols(Vec3::Z, Vec3::Y, -Vec3::X)));

    let engines = if style == "delta" {
        *rng.pick(&[0u32, 0, 2])
    } else {
        *rng.pick(&[0u32, 2, 2, 4])
    };
    if engines > 0 {
        b.style(format!("{engines} engines"));
        let er = r * rng.range(0.35, 0.6);
        let el = rng.range(0.12, 0.22);
        let rear = style != "delta" && engines == 2 && rng.chance(0.3);
        let stations: &[f32] = if engines == 4 { &[0.35, 0.65] } else { &[0.4] };
        for &station in stations {
            let (x, y, z) = if rear {
                (r + er * 0.8, r * 0.4, body_back + el * 0.2)
            } else {
                let s = span * station;
                let frac = (s - r * 0.5) / (span - r * 0.5);
                let le = wing_z + root_chord * 0.5
                    - frac * (wing.sweep + (root_chord - tip_chord) * 0.5);
                (s, wing_y + wing.rise * frac - root_t * 0.5 - er * 0.7, le)
            };
            b.add_pair(
                ENGINES,
                ConvexSolid::frustum(
                    Vec3::new(x, y, z - el * 0.6),
                    Vec3::new(x, y, z + el * 0.4),
                    er * 0.8,
                    er,
                    12,
                    1.0,
                ),
            );
        }
    }
}
