//! Lamps: base (0), stem (1), shade (2).

use super::{Builder, ConvexSolid};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};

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

pub(super) fn build(b: &mut Builder, rng: &mut SeededRng) {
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
