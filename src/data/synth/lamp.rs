//! Lamps: base (0), stem (1), shade (2).

use super::{Builder, ConvexSolid, Style};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};
use std::f32::consts::{FRAC_PI_2, PI, TAU};

pub(super) const STYLES: &[Style] = &[
    Style {
        name: "classic",
        about: "a disc, square or dome base, a straight or bent stem, a cone, drum, bell or globe shade",
        weight: 3,
        build: classic,
        crossover: None,
    },
    Style {
        name: "arc",
        about: "a floor lamp: a heavy base, a tube arcing forward over, a shade hanging from its end",
        weight: 1,
        build: arc,
        crossover: None,
    },
    Style {
        name: "desk",
        about: "a desk lamp: a base, two arm segments with joints, a tilted cone shade",
        weight: 1,
        build: desk,
        crossover: None,
    },
    Style {
        name: "tripod",
        about: "three splayed legs joined under a drum shade",
        weight: 1,
        build: tripod,
        crossover: None,
    },
    Style {
        name: "pendant",
        about: "hanging: a ceiling canopy, a cord, a dome, cone or globe shade",
        weight: 1,
        build: pendant,
        crossover: None,
    },
];

const BASE: u16 = 0;
const STEM: u16 = 1;
const SHADE: u16 = 2;

/// Number of wedges a hollow shade ring is made of (even, so the ring is mirror-symmetric).
const WEDGES: u32 = 24;

/// A hollow ring between heights `y0` and `y1` with outer radii `r0`, `r1` and wall `wall`,
/// made of convex wedges.
fn ring(b: &mut Builder, y0: f32, y1: f32, r0: f32, r1: f32, wall: f32) {
    for k in 0..WEDGES {
        let (a0, a1) = (
            std::f32::consts::TAU * k as f32 / WEDGES as f32,
            std::f32::consts::TAU * (k + 1) as f32 / WEDGES as f32,
        );
        let at = |a: f32, r: f32, y: f32| Vec3::new(a.cos() * r, y, a.sin() * r);
        let v = vec![
            at(a0, r0 - wall, y0),
            at(a1, r0 - wall, y0),
            at(a1, r0, y0),
            at(a0, r0, y0),
            at(a0, r1 - wall, y1),
            at(a1, r1 - wall, y1),
            at(a1, r1, y1),
            at(a0, r1, y1),
        ];
        b.add(SHADE, ConvexSolid::hexahedron(v));
    }
}

fn classic(b: &mut Builder, rng: &mut SeededRng) {
    let base_r = rng.range(0.1, 0.2);
    let base_h = rng.range(0.02, 0.06);
    let base = *rng.pick(&["disc", "square", "dome"]);
    b.style(format!("{base} base"));
    match base {
        "disc" => b.add(
            BASE,
            ConvexSolid::frustum(
                Vec3::ZERO,
                Vec3::new(0.0, base_h, 0.0),
                base_r,
                base_r * rng.range(0.7, 1.0),
                24,
                1.0,
            ),
        ),
        "square" => b.add(
            BASE,
            ConvexSolid::aabb(
                Vec3::new(-base_r, 0.0, -base_r),
                Vec3::new(base_r, base_h, base_r),
            ),
        ),
        _ => b.add(
            BASE,
            ConvexSolid::ellipsoid(
                Vec3::ZERO,
                Vec3::new(base_r, base_h * 2.0, base_r),
                Mat3::IDENTITY,
                8,
                20,
            ),
        ),
    }
    let stem_r = rng.range(0.008, 0.022);
    let stem_h = rng.range(0.3, 0.75);
    let bent = rng.chance(0.3);
    let top = if bent {
        b.style("bent stem");
        let knee = Vec3::new(0.0, stem_h * rng.range(0.5, 0.8), 0.0);
        let top = knee
            + Vec3::new(
                0.0,
                stem_h * rng.range(0.2, 0.4),
                stem_h * rng.range(0.15, 0.35),
            );
        b.add(
            STEM,
            ConvexSolid::frustum(
                Vec3::new(0.0, base_h * 0.5, 0.0),
                knee + Vec3::new(0.0, stem_r, 0.0),
                stem_r,
                stem_r,
                10,
                1.0,
            ),
        );
        b.add(
            STEM,
            ConvexSolid::frustum(knee, top, stem_r, stem_r, 10, 1.0),
        );
        b.add(
            STEM,
            ConvexSolid::ellipsoid(knee, Vec3::splat(stem_r * 1.6), Mat3::IDENTITY, 6, 10),
        );
        top
    } else {
        let top = Vec3::new(0.0, stem_h, 0.0);
        b.add(
            STEM,
            ConvexSolid::frustum(
                Vec3::new(0.0, base_h * 0.5, 0.0),
                top,
                stem_r,
                stem_r,
                10,
                1.0,
            ),
        );
        top
    };
    let shade = *rng.pick(&["cone", "drum", "bell", "globe"]);
    b.style(format!("{shade} shade"));
    let height = rng.range(0.12, 0.3);
    let wall = rng.range(0.008, 0.016);
    let (y0, y1) = (top.y - height * 0.55, top.y + height * 0.45);
    let c = Vec3::new(0.0, 0.0, top.z);
    // The upper ring's lower edge (height, outer radius), to attach the spokes to its wall.
    let mut upper_ring: Option<(f32, f32, f32)> = None;
    match shade {
        "globe" => {
            let r = height * 0.5;
            b.add(
                SHADE,
                ConvexSolid::ellipsoid(
                    top + Vec3::new(0.0, r * 0.6, 0.0),
                    Vec3::new(r * rng.range(0.9, 1.3), r, r * rng.range(0.9, 1.3)),
                    Mat3::IDENTITY,
                    10,
                    20,
                ),
            );
        }
        style => {
            let (r0, r1) = match style {
                "cone" => {
                    let r0 = rng.range(0.15, 0.3);
                    (r0, r0 * rng.range(0.3, 0.65))
                }
                "drum" => {
                    let r = rng.range(0.1, 0.22);
                    (r, r * rng.range(0.9, 1.0))
                }
                _ => (rng.range(0.15, 0.26), rng.range(0.05, 0.1)),
            };
            let mut sub = Builder::default();
            if style == "bell" {
                // Two stacked rings, flaring out at the bottom.
                let ym = y0 + (y1 - y0) * 0.35;
                let rm = r1 + (r0 - r1) * 0.8;
                ring(&mut sub, y0, ym, r0, rm, wall);
                ring(&mut sub, ym, y1, rm, r1, wall);
                upper_ring = Some((ym, rm, r1));
            } else {
                ring(&mut sub, y0, y1, r0, r1, wall);
                upper_ring = Some((y0, r0, r1));
            }
            for s in sub.solids {
                b.add(SHADE, s.solid.translated(c));
            }
        }
    }
    if let Some((ya, ra, r1)) = upper_ring {
        // A hub on the stem and four spokes into the shade's wall near its top hold the shade.
        let spoke = 0.006;
        let hub_y = y1 - 2.0 * spoke;
        let wall_r = ra + (r1 - ra) * (hub_y - ya) / (y1 - ya) - wall * 0.5;
        let hub = Vec3::new(0.0, hub_y, top.z);
        b.add(
            SHADE,
            ConvexSolid::frustum(
                top - Vec3::new(0.0, 0.02, 0.0),
                hub + Vec3::new(0.0, spoke, 0.0),
                stem_r * 1.8,
                stem_r * 1.8,
                10,
                1.0,
            ),
        );
        for (dx, dz) in [(1.0f32, 0.0f32), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            b.add(
                SHADE,
                ConvexSolid::beam(hub, hub + Vec3::new(dx, 0.0, dz) * wall_r, spoke, spoke),
            );
        }
    }
}

/// A hollow ring shade (see [`ring`]) moved to `at`.
fn ring_at(b: &mut Builder, at: Vec3, height: f32, r0: f32, r1: f32, wall: f32) {
    let mut sub = Builder::default();
    ring(&mut sub, 0.0, height, r0, r1, wall);
    for s in sub.solids {
        b.add(SHADE, s.solid.translated(at));
    }
}

fn disc(b: &mut Builder, r: f32, h: f32) {
    b.add(
        BASE,
        ConvexSolid::frustum(Vec3::ZERO, Vec3::new(0.0, h, 0.0), r, r * 0.85, 24, 1.0),
    );
}

fn arc(b: &mut Builder, rng: &mut SeededRng) {
    let base_r = rng.range(0.12, 0.2);
    let base_h = rng.range(0.04, 0.08);
    if rng.chance(0.5) {
        disc(b, base_r, base_h);
    } else {
        b.style("block base");
        b.add(
            BASE,
            ConvexSolid::cushion(
                Vec3::new(0.0, base_h * 0.5, 0.0),
                Vec3::new(base_r, base_h * 0.5, base_r * 0.7),
                Mat3::IDENTITY,
                0.3,
                0.1,
            ),
        );
    }
    let height = rng.range(1.2, 1.7);
    let reach = rng.range(0.5, 0.9);
    let r = rng.range(0.01, 0.018);
    // A quarter ellipse from the top of a straight post, forward (+z) and down a little.
    let post = height * rng.range(0.3, 0.5);
    let mut path = vec![Vec3::new(0.0, base_h * 0.5, 0.0), Vec3::new(0.0, post, 0.0)];
    for k in 1..=8 {
        let a = FRAC_PI_2 * k as f32 / 8.0;
        path.push(Vec3::new(
            0.0,
            post + (height - post) * a.sin() - reach * 0.15 * (1.0 - a.cos()),
            reach * (1.0 - a.cos()),
        ));
    }
    let end = *path.last().expect("path");
    let drop = rng.range(0.05, 0.15);
    path.push(end - Vec3::new(0.0, drop, 0.0));
    for s in ConvexSolid::tube(&path, r) {
        b.add(STEM, s);
    }
    let shade_h = rng.range(0.12, 0.22);
    let r0 = rng.range(0.15, 0.25);
    let wall = rng.range(0.008, 0.014);
    let bottom = end - Vec3::new(0.0, drop + shade_h * 0.9, 0.0);
    ring_at(b, bottom, shade_h, r0, r0 * rng.range(0.35, 0.6), wall);
    b.add(
        SHADE,
        ConvexSolid::frustum(
            bottom + Vec3::new(0.0, shade_h - wall, 0.0),
            bottom + Vec3::new(0.0, shade_h + 0.02, 0.0),
            r0 * 0.35,
            r * 2.0,
            12,
            1.0,
        ),
    );
}

fn desk(b: &mut Builder, rng: &mut SeededRng) {
    let base_r = rng.range(0.1, 0.15);
    let base_h = rng.range(0.02, 0.04);
    disc(b, base_r, base_h);
    let r = rng.range(0.01, 0.016);
    let lower = rng.range(0.3, 0.45);
    let upper = rng.range(0.3, 0.45);
    b.style(if lower + upper > 0.75 {
        "long arms"
    } else {
        "short arms"
    });
    let a1 = rng.range(-0.4, 0.2);
    let a2 = rng.range(0.6, 1.3);
    // Two arms in the y-z plane: up and back, then forward; a ball at each joint.
    let p0 = Vec3::new(0.0, base_h, 0.0);
    let p1 = p0 + Vec3::new(0.0, a1.cos(), a1.sin()) * lower;
    let p2 = p1 + Vec3::new(0.0, a2.cos(), a2.sin()) * upper;
    for (a, c) in [(p0, p1), (p1, p2)] {
        b.add(STEM, ConvexSolid::frustum(a, c, r, r, 10, 1.0));
    }
    for p in [p0, p1, p2] {
        b.add(
            STEM,
            ConvexSolid::ellipsoid(p, Vec3::splat(r * 1.8), Mat3::IDENTITY, 6, 12),
        );
    }
    // The shade: a cone opening down and forward.
    let tilt = rng.range(0.3, 0.9);
    let axis = Vec3::new(0.0, -tilt.cos(), tilt.sin());
    let length = rng.range(0.1, 0.18);
    let mouth = rng.range(0.06, 0.11);
    b.add(
        SHADE,
        ConvexSolid::frustum(p2, p2 + axis * length, r * 2.5, mouth, 16, 1.0),
    );
}

fn tripod(b: &mut Builder, rng: &mut SeededRng) {
    let height = rng.range(0.9, 1.5);
    b.style(if height > 1.2 { "floor" } else { "table" });
    let spread = rng.range(0.2, 0.35);
    let r = rng.range(0.01, 0.02);
    let joint = height * rng.range(0.6, 0.8);
    let hub = Vec3::new(0.0, joint, 0.0);
    // One leg at the back, a mirror pair at the front.
    let foot = |a: f32| Vec3::new(a.cos() * spread, 0.0, a.sin() * spread);
    b.add(
        BASE,
        ConvexSolid::frustum(foot(-FRAC_PI_2), hub, r, r, 10, 1.0),
    );
    b.add_pair(
        BASE,
        ConvexSolid::frustum(foot(-FRAC_PI_2 + TAU / 3.0), hub, r, r, 10, 1.0),
    );
    let top = Vec3::new(0.0, height, 0.0);
    b.add(STEM, ConvexSolid::frustum(hub, top, r * 1.2, r, 10, 1.0));
    b.add(
        STEM,
        ConvexSolid::ellipsoid(hub, Vec3::splat(r * 2.0), Mat3::IDENTITY, 6, 12),
    );
    let shade_h = rng.range(0.2, 0.35);
    let shade_r = rng.range(0.15, 0.25);
    let wall = rng.range(0.008, 0.014);
    let bottom = top - Vec3::new(0.0, shade_h * 0.6, 0.0);
    ring_at(
        b,
        bottom,
        shade_h,
        shade_r,
        shade_r * rng.range(0.85, 1.0),
        wall,
    );
    // Spokes from the stem's top to the shade's wall.
    let y = bottom.y + shade_h * 0.9;
    for k in 0..4 {
        let a = PI * 0.5 * k as f32;
        let dir = Vec3::new(a.cos(), 0.0, a.sin());
        b.add(
            SHADE,
            ConvexSolid::beam(
                Vec3::new(0.0, y, 0.0),
                Vec3::new(0.0, y, 0.0) + dir * (shade_r - wall * 0.5),
                0.006,
                0.006,
            ),
        );
    }
}

fn pendant(b: &mut Builder, rng: &mut SeededRng) {
    let top = rng.range(1.0, 1.4);
    let canopy_r = rng.range(0.05, 0.1);
    b.add(
        BASE,
        ConvexSolid::frustum(
            Vec3::new(0.0, top - 0.03, 0.0),
            Vec3::new(0.0, top, 0.0),
            canopy_r * 0.7,
            canopy_r,
            20,
            1.0,
        ),
    );
    let cord = rng.range(0.3, 0.8);
    let r = rng.range(0.005, 0.01);
    let hang = top - 0.03 - cord;
    b.add(
        STEM,
        ConvexSolid::frustum(
            Vec3::new(0.0, hang - 0.02, 0.0),
            Vec3::new(0.0, top - 0.02, 0.0),
            r,
            r,
            8,
            1.0,
        ),
    );
    let shade = *rng.pick(&["dome", "cone", "globe"]);
    b.style(format!("{shade} shade"));
    match shade {
        "globe" => {
            let g = rng.range(0.1, 0.2);
            b.add(
                SHADE,
                ConvexSolid::ellipsoid(
                    Vec3::new(0.0, hang - g * 0.9, 0.0),
                    Vec3::new(g, g * rng.range(0.8, 1.1), g),
                    Mat3::IDENTITY,
                    10,
                    20,
                ),
            );
        }
        style => {
            let h = rng.range(0.12, 0.25);
            let (r0, r1) = if style == "dome" {
                (rng.range(0.18, 0.3), rng.range(0.04, 0.08))
            } else {
                (rng.range(0.12, 0.22), rng.range(0.02, 0.05))
            };
            let wall = rng.range(0.008, 0.014);
            let bottom = Vec3::new(0.0, hang - h, 0.0);
            if style == "dome" {
                let mid = r1 + (r0 - r1) * 0.85;
                ring_at(b, bottom, h * 0.4, r0, mid, wall);
                ring_at(
                    b,
                    bottom + Vec3::new(0.0, h * 0.4, 0.0),
                    h * 0.6,
                    mid,
                    r1,
                    wall,
                );
            } else {
                ring_at(b, bottom, h, r0, r1, wall);
            }
            b.add(
                SHADE,
                ConvexSolid::frustum(
                    bottom + Vec3::new(0.0, h - wall * 2.0, 0.0),
                    bottom + Vec3::new(0.0, h + 0.01, 0.0),
                    r1,
                    r * 2.0,
                    12,
                    1.0,
                ),
            );
        }
    }
}
