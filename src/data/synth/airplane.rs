//! Airplanes: fuselage (0), wings (1), horizontal tail (2), fin (3), engines (4). The nose
//! points to +z.

use super::{Builder, ConvexSolid, Style};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};

pub(super) const STYLES: &[Style] = &[
    Style {
        name: "classic",
        about: "a cylinder fuselage; straight, swept or delta wings; low or T tail; none to four engines",
        weight: 3,
        build: classic,
        crossover: None,
    },
    Style {
        name: "airliner",
        about: "a long rounded fuselage, low swept wings with engines on pylons, a low tail",
        weight: 1,
        build: airliner,
        crossover: None,
    },
    Style {
        name: "fighter",
        about: "a short fuselage, a cranked delta wing, twin canted fins, intakes beside the body",
        weight: 1,
        build: fighter,
        crossover: None,
    },
    Style {
        name: "glider",
        about: "a slender pod and boom, very long straight wings, a T-tail, no engine",
        weight: 1,
        build: glider,
        crossover: None,
    },
    Style {
        name: "prop",
        about: "a small high-wing airplane with a propeller at the nose and wing struts",
        weight: 1,
        build: prop,
        crossover: None,
    },
];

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
    /// A surface without rise (fins, tailplanes): `chord` at the root, `chord * taper` at the
    /// tip, `thickness` at root and tip.
    fn flat(
        root: Vec3,
        chord: f32,
        taper: f32,
        thickness: [f32; 2],
        span: f32,
        sweep: f32,
    ) -> Self {
        Surface {
            root,
            root_chord: chord,
            tip_chord: chord * taper,
            root_t: thickness[0],
            tip_t: thickness[1],
            span,
            sweep,
            rise: 0.0,
        }
    }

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

fn classic(b: &mut Builder, rng: &mut SeededRng) {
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
    let fin = Surface::flat(
        fin_root,
        fin_chord,
        rng.range(0.4, 0.8),
        [0.018, 0.01],
        fin_h,
        rng.range(0.03, 0.12),
    );
    b.add(FIN, fin.solid(upright()));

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

/// The fin's frame: span along +y, chord along z, thickness along x.
fn upright() -> Mat3 {
    Mat3::from_cols(Vec3::Z, Vec3::Y, -Vec3::X)
}

/// A fuselage along z from `back` to `front` with radius `r`: a cylinder, a rounded nose
/// (half an ellipsoid's worth of length `nose`) and a tail cone rising to the top.
fn body(b: &mut Builder, back: f32, front: f32, r: f32, nose: f32, tail: f32, squash: f32) {
    b.add(
        FUSELAGE,
        ConvexSolid::frustum(
            Vec3::new(0.0, 0.0, back),
            Vec3::new(0.0, 0.0, front),
            r,
            r,
            16,
            squash,
        ),
    );
    b.add(
        FUSELAGE,
        ConvexSolid::ellipsoid(
            Vec3::new(0.0, 0.0, front),
            Vec3::new(r * squash, nose, r),
            Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2),
            8,
            16,
        ),
    );
    b.add(
        FUSELAGE,
        ConvexSolid::frustum(
            Vec3::new(0.0, 0.0, back),
            Vec3::new(0.0, r * 0.6, back - tail),
            r,
            r * 0.25,
            16,
            squash,
        ),
    );
}

fn airliner(b: &mut Builder, rng: &mut SeededRng) {
    let r = rng.range(0.05, 0.075);
    let front = rng.range(0.3, 0.42);
    let back = -rng.range(0.25, 0.35);
    let tail = rng.range(0.2, 0.28);
    body(b, back, front, r, rng.range(0.06, 0.1), tail, 1.0);
    let root_chord = rng.range(0.14, 0.22);
    let span = rng.range(0.42, 0.6);
    let sweep = rng.range(0.15, 0.3);
    let wing_z = rng.range(-0.05, 0.05);
    let wing = Surface {
        root: Vec3::new(r * 0.5, -r * 0.5, wing_z),
        root_chord,
        tip_chord: root_chord * rng.range(0.25, 0.4),
        root_t: rng.range(0.02, 0.03),
        tip_t: 0.01,
        span: span - r * 0.5,
        sweep,
        rise: rng.range(0.02, 0.06),
    };
    b.add_pair(WINGS, wing.solid(spanwise()));
    let engines = *rng.pick(&[2u32, 2, 4]);
    b.style(format!("{engines} engines"));
    let er = r * rng.range(0.4, 0.55);
    let el = rng.range(0.12, 0.18);
    let stations: &[f32] = if engines == 4 { &[0.3, 0.6] } else { &[0.35] };
    for &station in stations {
        let s = span * station;
        let frac = (s - r * 0.5) / (span - r * 0.5);
        let z = wing_z + root_chord * 0.5 - frac * (sweep + (root_chord - wing.tip_chord) * 0.5);
        let y = -r * 0.5 + wing.rise * frac - wing.root_t * 0.5;
        b.add_pair(
            ENGINES,
            ConvexSolid::frustum(
                Vec3::new(s, y - er * 1.3, z - el * 0.3),
                Vec3::new(s, y - er * 1.3, z + el * 0.7),
                er * 0.8,
                er,
                12,
                1.0,
            ),
        );
        b.add_pair(
            ENGINES,
            ConvexSolid::aabb(
                Vec3::new(s - 0.006, y - er * 1.3, z - el * 0.1),
                Vec3::new(s + 0.006, y + 0.004, z + el * 0.4),
            ),
        );
    }
    let tail_end = back - tail;
    let chord = rng.range(0.08, 0.12);
    let stab = Surface {
        root: Vec3::new(r * 0.2, r * 0.35, tail_end + chord * 0.8),
        root_chord: chord,
        tip_chord: chord * 0.5,
        root_t: 0.014,
        tip_t: 0.008,
        span: rng.range(0.14, 0.22),
        sweep: rng.range(0.05, 0.1),
        rise: rng.range(0.0, 0.03),
    };
    b.add_pair(TAIL, stab.solid(spanwise()));
    let fin_chord = rng.range(0.12, 0.18);
    let fin = Surface::flat(
        Vec3::new(0.0, r * 0.5, tail_end + fin_chord * 0.6),
        fin_chord,
        0.55,
        [0.016, 0.01],
        rng.range(0.14, 0.2),
        rng.range(0.06, 0.12),
    );
    b.add(FIN, fin.solid(upright()));
}

fn fighter(b: &mut Builder, rng: &mut SeededRng) {
    let r = rng.range(0.045, 0.06);
    let front = rng.range(0.2, 0.3);
    let back = -rng.range(0.3, 0.4);
    body(
        b,
        back,
        front,
        r,
        rng.range(0.15, 0.25),
        0.05,
        rng.range(1.0, 1.3),
    );
    let root_chord = rng.range(0.4, 0.55);
    let span = rng.range(0.25, 0.35);
    let tip_chord = root_chord * rng.range(0.08, 0.2);
    let wing = Surface {
        root: Vec3::new(r * 0.6, -r * 0.2, back + root_chord * 0.5),
        root_chord,
        tip_chord,
        root_t: rng.range(0.015, 0.025),
        tip_t: 0.006,
        span: span - r * 0.6,
        sweep: (root_chord - tip_chord) * 0.5,
        rise: rng.range(-0.02, 0.01),
    };
    b.add_pair(WINGS, wing.solid(spanwise()));
    // Twin fins, canted outwards, as a mirror pair.
    let cant = rng.range(0.15, 0.4);
    let fin_chord = rng.range(0.12, 0.18);
    let fin = Surface::flat(
        Vec3::ZERO,
        fin_chord,
        0.45,
        [0.012, 0.007],
        rng.range(0.1, 0.16),
        rng.range(0.05, 0.1),
    );
    let fin_root = Vec3::new(r * 0.6, r * 0.6, back + fin_chord * 0.55);
    b.add_pair(
        FIN,
        fin.solid(Mat3::from_rotation_z(-cant) * upright())
            .translated(fin_root),
    );
    if rng.chance(0.6) {
        b.style("tailplanes");
        let chord = rng.range(0.08, 0.12);
        let stab = Surface::flat(
            Vec3::new(r * 0.6, -r * 0.2, back + chord * 0.3),
            chord,
            0.4,
            [0.01, 0.006],
            rng.range(0.08, 0.12),
            rng.range(0.04, 0.08),
        );
        b.add_pair(TAIL, stab.solid(spanwise()));
    }
    // Intakes: boxes along the body's sides, from the wing root forward.
    let er = r * rng.range(0.45, 0.6);
    b.add_pair(
        ENGINES,
        ConvexSolid::aabb(
            Vec3::new(r * 0.5, -r * 0.6, back + 0.05),
            Vec3::new(r * 0.5 + 2.0 * er, -r * 0.6 + 2.0 * er, front * 0.5),
        ),
    );
}

fn glider(b: &mut Builder, rng: &mut SeededRng) {
    let r = rng.range(0.035, 0.05);
    let front = rng.range(0.12, 0.2);
    // A pod at the front, a thin boom to the tail.
    b.add(
        FUSELAGE,
        ConvexSolid::ellipsoid(
            Vec3::new(0.0, 0.0, front * 0.3),
            Vec3::new(r, front, r * 1.1),
            Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2),
            10,
            16,
        ),
    );
    let boom = rng.range(0.4, 0.55);
    b.add(
        FUSELAGE,
        ConvexSolid::frustum(
            Vec3::new(0.0, 0.0, -front * 0.2),
            Vec3::new(0.0, r * 0.3, -boom),
            r * 0.7,
            r * 0.25,
            12,
            1.0,
        ),
    );
    let span = rng.range(0.8, 0.9);
    let chord = rng.range(0.06, 0.09);
    let dihedral = rng.chance(0.5);
    b.style(if dihedral { "dihedral" } else { "flat wings" });
    let wing = Surface {
        root: Vec3::new(r * 0.5, r * 0.6, front * 0.1),
        root_chord: chord,
        tip_chord: chord * rng.range(0.35, 0.6),
        root_t: 0.022,
        tip_t: 0.01,
        span: span - r * 0.5,
        sweep: rng.range(0.0, 0.03),
        rise: if dihedral {
            rng.range(0.05, 0.1)
        } else {
            rng.range(0.0, 0.02)
        },
    };
    b.add_pair(WINGS, wing.solid(spanwise()));
    let fin_chord = rng.range(0.06, 0.09);
    let fin_h = rng.range(0.08, 0.13);
    let fin = Surface::flat(
        Vec3::new(0.0, r * 0.3, -boom + fin_chord * 0.5),
        fin_chord,
        0.6,
        [0.01, 0.007],
        fin_h,
        rng.range(0.02, 0.05),
    );
    b.add(FIN, fin.solid(upright()));
    let stab_chord = rng.range(0.04, 0.06);
    let stab = Surface::flat(
        Vec3::new(0.0, r * 0.3 + fin_h * 0.97, -boom + fin_chord * 0.4),
        stab_chord,
        0.6,
        [0.008, 0.006],
        rng.range(0.1, 0.15),
        0.01,
    );
    b.add_pair(TAIL, stab.solid(spanwise()));
}

fn prop(b: &mut Builder, rng: &mut SeededRng) {
    let r = rng.range(0.06, 0.09);
    let front = rng.range(0.15, 0.22);
    let back = -rng.range(0.05, 0.12);
    let tail = rng.range(0.3, 0.4);
    body(b, back, front, r, rng.range(0.04, 0.07), tail, 1.0);
    let span = rng.range(0.6, 0.75);
    let chord = rng.range(0.1, 0.14);
    let wing_y = r * 0.9;
    let tapered = rng.chance(0.5);
    b.style(if tapered {
        "tapered wings"
    } else {
        "straight wings"
    });
    let wing = Surface {
        root: Vec3::new(0.0, wing_y, front * 0.3),
        root_chord: chord,
        tip_chord: chord * if tapered { rng.range(0.5, 0.75) } else { 1.0 },
        root_t: 0.02,
        tip_t: 0.015,
        span,
        sweep: 0.0,
        rise: rng.range(0.0, 0.03),
    };
    b.add_pair(WINGS, wing.solid(spanwise()));
    // Struts from the body's belly to a third of the span.
    b.add_pair(
        WINGS,
        ConvexSolid::beam(
            Vec3::new(r * 0.8, -r * 0.5, front * 0.3),
            Vec3::new(span * 0.35, wing_y, front * 0.3),
            0.008,
            0.004,
        ),
    );
    // The propeller: a spinner and two blades, vertical so the airplane stays symmetric.
    let nose = front + 0.05;
    b.add(
        ENGINES,
        ConvexSolid::ellipsoid(
            Vec3::new(0.0, 0.0, nose),
            Vec3::new(r * 0.35, r * 0.35, r * 0.6),
            Mat3::IDENTITY,
            6,
            12,
        ),
    );
    let blade = rng.range(0.12, 0.2);
    b.add(
        ENGINES,
        ConvexSolid::aabb(
            Vec3::new(-0.012, -blade, nose - 0.006),
            Vec3::new(0.012, blade, nose + 0.006),
        ),
    );
    let tail_end = back - tail;
    let chord = rng.range(0.07, 0.1);
    let stab = Surface::flat(
        Vec3::new(0.0, r * 0.5, tail_end + chord * 0.6),
        chord,
        0.7,
        [0.012, 0.008],
        rng.range(0.14, 0.2),
        0.02,
    );
    b.add_pair(TAIL, stab.solid(spanwise()));
    let fin_chord = rng.range(0.09, 0.13);
    let fin = Surface::flat(
        Vec3::new(0.0, r * 0.55, tail_end + fin_chord * 0.6),
        fin_chord,
        0.6,
        [0.014, 0.009],
        rng.range(0.1, 0.15),
        rng.range(0.04, 0.08),
    );
    b.add(FIN, fin.solid(upright()));
}
