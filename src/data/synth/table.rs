//! Tables: top (0), legs (1), shelf (2).

use super::{Builder, ConvexSolid};
use crate::geometry::SeededRng;
use glam::Vec3;

const TOP: u16 = 0;
const LEGS: u16 = 1;
const SHELF: u16 = 2;

pub(super) fn build(b: &mut Builder, rng: &mut SeededRng) {
    let height = rng.range(0.55, 0.8);
    let t = rng.range(0.025, 0.07);
    let round = rng.chance(0.35);
    let (half_w, half_d) = if round {
        let r = rng.range(0.3, 0.6);
        (
            r,
            r * if rng.chance(0.3) {
                rng.range(0.6, 0.9)
            } else {
                1.0
            },
        )
    } else {
        let w = rng.range(0.4, 0.85);
        (w, w * rng.range(0.45, 1.0))
    };
    if round {
        b.style(if half_d < half_w {
            "oval top"
        } else {
            "round top"
        });
        b.add(
            TOP,
            ConvexSolid::frustum(
                Vec3::new(0.0, height - t, 0.0),
                Vec3::new(0.0, height, 0.0),
                half_w,
                half_w,
                32,
                half_d / half_w,
            ),
        );
    } else {
        b.style("rectangular top");
        b.add(
            TOP,
            ConvexSolid::aabb(
                Vec3::new(-half_w, height - t, -half_d),
                Vec3::new(half_w, height, half_d),
            ),
        );
    }
    let under = height - t + 0.005;
    let style = *rng.pick(&["four", "four", "pedestal", "trestle"]);
    b.style(format!("{style} legs"));
    match style {
        "pedestal" => {
            let r = rng.range(0.03, 0.08);
            b.add(
                LEGS,
                ConvexSolid::frustum(
                    Vec3::new(0.0, 0.03, 0.0),
                    Vec3::new(0.0, under, 0.0),
                    r * rng.range(1.0, 1.6),
                    r,
                    16,
                    1.0,
                ),
            );
            let reach = half_w.min(half_d) * rng.range(0.5, 0.85);
            if rng.chance(0.5) {
                b.add(
                    LEGS,
                    ConvexSolid::frustum(
                        Vec3::ZERO,
                        Vec3::new(0.0, 0.04, 0.0),
                        reach,
                        reach * 0.85,
                        24,
                        1.0,
                    ),
                );
            } else {
                let w = rng.range(0.02, 0.04);
                b.add(
                    LEGS,
                    ConvexSolid::beam(
                        Vec3::new(-reach, 0.02, 0.0),
                        Vec3::new(reach, 0.02, 0.0),
                        w,
                        0.02,
                    ),
                );
                b.add(
                    LEGS,
                    ConvexSolid::beam(
                        Vec3::new(0.0, 0.02, -reach),
                        Vec3::new(0.0, 0.02, reach),
                        w,
                        0.02,
                    ),
                );
            }
        }
        "trestle" => {
            let x = half_w * rng.range(0.6, 0.85);
            let panel_t = rng.range(0.02, 0.05);
            let panel_d = half_d * rng.range(0.15, 0.5);
            b.add_pair(
                LEGS,
                ConvexSolid::aabb(
                    Vec3::new(x - panel_t, 0.04, -panel_d),
                    Vec3::new(x + panel_t, under, panel_d),
                ),
            );
            let foot_d = half_d * rng.range(0.6, 0.95);
            b.add_pair(
                LEGS,
                ConvexSolid::aabb(
                    Vec3::new(x - panel_t * 1.5, 0.0, -foot_d),
                    Vec3::new(x + panel_t * 1.5, 0.05, foot_d),
                ),
            );
            let y = rng.range(0.12, height * 0.5);
            b.add(
                LEGS,
                ConvexSolid::beam(Vec3::new(-x, y, 0.0), Vec3::new(x, y, 0.0), 0.02, 0.02),
            );
            if rng.chance(0.4) {
                shelf(b, rng, x - panel_t, panel_d);
            }
        }
        _ => {
            let leg = rng.range(0.02, 0.045);
            let (x, z) = if round {
                let a = std::f32::consts::FRAC_PI_4;
                (half_w * a.cos() * 0.8, half_d * a.sin() * 0.8)
            } else {
                (
                    half_w - leg - rng.range(0.0, 0.08),
                    half_d - leg - rng.range(0.0, 0.08),
                )
            };
            let cylinder = rng.chance(0.4);
            let taper = rng.range(0.55, 1.0);
            for zs in [-1.0f32, 1.0] {
                let (foot, top) = (Vec3::new(x, 0.0, zs * z), Vec3::new(x, under, zs * z));
                let solid = if cylinder {
                    ConvexSolid::frustum(foot, top, leg * taper, leg, 12, 1.0)
                } else {
                    ConvexSolid::tapered(
                        foot,
                        glam::Mat3::IDENTITY,
                        [leg * taper; 2],
                        [leg; 2],
                        Vec3::ZERO,
                        top - foot,
                    )
                };
                b.add_pair(LEGS, solid);
            }
            if rng.chance(0.35) {
                shelf(b, rng, x + leg * 0.5, z + leg * 0.5);
            }
        }
    }
}

fn shelf(b: &mut Builder, rng: &mut SeededRng, half_w: f32, half_d: f32) {
    b.style("shelf");
    let y = rng.range(0.1, 0.28);
    let t = rng.range(0.015, 0.035);
    b.add(
        SHELF,
        ConvexSolid::aabb(
            Vec3::new(-half_w, y, -half_d),
            Vec3::new(half_w, y + t, half_d),
        ),
    );
}
