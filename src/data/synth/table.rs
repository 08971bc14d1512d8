//! Tables: top (0), legs (1), shelf (2).

use super::{Builder, ConvexSolid, Style};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};
use std::f32::consts::{FRAC_PI_2, PI, TAU};

pub(super) const STYLES: &[Style] = &[
    Style {
        name: "classic",
        about: "rectangular, round or oval top on four legs, a pedestal or trestles; a shelf or none",
        weight: 4,
        build: classic,
        crossover: None,
    },
    Style {
        name: "desk",
        about: "a desk: a top on two drawer pedestals, a modesty panel between them",
        weight: 1,
        build: desk,
        crossover: None,
    },
    Style {
        name: "glass",
        about: "a thin glass top set in a frame of rails on slender legs",
        weight: 1,
        build: glass,
        crossover: None,
    },
    Style {
        name: "side",
        about: "a small round side table on three splayed tubes with a lower disc",
        weight: 1,
        build: side,
        crossover: None,
    },
    Style {
        name: "coffee",
        about: "a low, wide coffee table with a rounded top on stubby feet or a plinth",
        weight: 1,
        build: coffee,
        crossover: None,
    },
];

const TOP: u16 = 0;
const LEGS: u16 = 1;
const SHELF: u16 = 2;

fn classic(b: &mut Builder, rng: &mut SeededRng) {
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
        slab_top(b, half_w, half_d, height, t);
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

/// A rectangular top of thickness `t` whose upper face is at `height`.
fn slab_top(b: &mut Builder, half_w: f32, half_d: f32, height: f32, t: f32) {
    b.add(
        TOP,
        ConvexSolid::aabb(
            Vec3::new(-half_w, height - t, -half_d),
            Vec3::new(half_w, height, half_d),
        ),
    );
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

fn desk(b: &mut Builder, rng: &mut SeededRng) {
    let height = rng.range(0.7, 0.78);
    let t = rng.range(0.025, 0.045);
    let half_w = rng.range(0.6, 0.85);
    let half_d = rng.range(0.3, 0.42);
    slab_top(b, half_w, half_d, height, t);
    let under = height - t + 0.005;
    let box_w = rng.range(0.18, 0.25);
    let x = half_w - box_w - 0.01;
    let drawers = rng.int(2, 4);
    // Drawer pedestals on both sides (a pair), each a carcass with drawer fronts standing out.
    let pedestal = |b: &mut Builder, part: u16| {
        b.add_pair(
            part,
            ConvexSolid::aabb(
                Vec3::new(x, 0.0, -half_d + 0.02),
                Vec3::new(x + box_w, under, half_d - 0.03),
            ),
        );
        let gap = 0.012;
        let h = (under - 0.04) / drawers as f32;
        for d in 0..drawers {
            let y0 = 0.04 + h * d as f32 + gap * 0.5;
            b.add_pair(
                SHELF,
                ConvexSolid::aabb(
                    Vec3::new(x + 0.012, y0, half_d - 0.035),
                    Vec3::new(x + box_w - 0.012, y0 + h - gap, half_d - 0.015),
                ),
            );
        }
    };
    b.style(format!("{drawers} drawers"));
    pedestal(b, LEGS);
    b.add(
        LEGS,
        ConvexSolid::aabb(
            Vec3::new(-x, under * rng.range(0.35, 0.6), -half_d + 0.02),
            Vec3::new(x, under, -half_d + 0.04),
        ),
    );
}

fn glass(b: &mut Builder, rng: &mut SeededRng) {
    let height = rng.range(0.42, 0.76);
    let round = rng.chance(0.3);
    let frame = rng.range(0.02, 0.035);
    let glass_t = rng.range(0.008, 0.015);
    let leg = rng.range(0.012, 0.022);
    if round {
        b.style("round");
        let r = rng.range(0.35, 0.55);
        b.add(
            TOP,
            ConvexSolid::frustum(
                Vec3::new(0.0, height - glass_t, 0.0),
                Vec3::new(0.0, height, 0.0),
                r,
                r,
                32,
                1.0,
            ),
        );
        // A ring of rails under the rim (the right half, mirrored), three or four legs.
        let ring_r = r * 0.92;
        let y = height - glass_t - frame * 0.5;
        let rim: Vec<Vec3> = (0..=6)
            .map(|k| {
                let a = -FRAC_PI_2 + PI * k as f32 / 6.0;
                Vec3::new(a.cos() * ring_r, y, a.sin() * ring_r)
            })
            .collect();
        for s in ConvexSolid::tube(&rim, frame * 0.5) {
            b.add_pair(TOP, s);
        }
        for a in [FRAC_PI_2 * 0.5, -FRAC_PI_2 * 0.5] {
            let p = Vec3::new(a.cos() * ring_r, 0.0, a.sin() * ring_r);
            b.add_pair(
                LEGS,
                ConvexSolid::frustum(p, p + Vec3::new(0.0, y, 0.0), leg, leg, 10, 1.0),
            );
        }
        if rng.chance(0.35) {
            b.style("shelf");
            let y = height * rng.range(0.2, 0.4);
            b.add(
                SHELF,
                ConvexSolid::frustum(
                    Vec3::new(0.0, y, 0.0),
                    Vec3::new(0.0, y + glass_t, 0.0),
                    ring_r,
                    ring_r,
                    32,
                    1.0,
                ),
            );
        }
    } else {
        b.style("rectangular");
        let half_w = rng.range(0.4, 0.8);
        let half_d = half_w * rng.range(0.45, 0.9);
        b.add(
            TOP,
            ConvexSolid::aabb(
                Vec3::new(-half_w + frame, height - glass_t, -half_d + frame),
                Vec3::new(half_w - frame, height, half_d - frame),
            ),
        );
        let y0 = height - glass_t - frame * 0.5;
        // Rails on all four sides, flush with the glass.
        b.add_pair(
            TOP,
            ConvexSolid::aabb(
                Vec3::new(half_w - frame, y0 - frame * 0.5, -half_d),
                Vec3::new(half_w, height, half_d),
            ),
        );
        for (z0, z1) in [(-half_d, -half_d + frame), (half_d - frame, half_d)] {
            b.add(
                TOP,
                ConvexSolid::aabb(
                    Vec3::new(-half_w, y0 - frame * 0.5, z0),
                    Vec3::new(half_w, height, z1),
                ),
            );
        }
        for z in [-1.0f32, 1.0] {
            let p = Vec3::new(half_w - frame * 0.5, 0.0, z * (half_d - frame * 0.5));
            b.add_pair(
                LEGS,
                ConvexSolid::aabb(p - Vec3::new(leg, 0.0, leg), p + Vec3::new(leg, y0, leg)),
            );
        }
        if rng.chance(0.35) {
            b.style("shelf");
            let y = height * rng.range(0.2, 0.4);
            let (x, z) = (half_w - frame * 0.5, half_d - frame * 0.5);
            b.add(
                SHELF,
                ConvexSolid::aabb(Vec3::new(-x, y, -z), Vec3::new(x, y + glass_t, z)),
            );
        }
    }
}

fn side(b: &mut Builder, rng: &mut SeededRng) {
    let height = rng.range(0.45, 0.65);
    let r = rng.range(0.2, 0.3);
    let t = rng.range(0.02, 0.04);
    b.add(
        TOP,
        ConvexSolid::cushion(
            Vec3::new(0.0, height - t * 0.5, 0.0),
            Vec3::new(r, t * 0.5, r),
            Mat3::IDENTITY,
            1.0,
            rng.range(0.0, 0.2),
        ),
    );
    let tube = rng.range(0.01, 0.018);
    let splay = rng.range(0.0, 0.08);
    b.style(if splay > 0.04 {
        "splayed legs"
    } else {
        "straight legs"
    });
    let inner = r * 0.6;
    // Three legs: one at the back, a mirror pair at the front.
    let leg = |a: f32| {
        let dir = Vec3::new(a.cos(), 0.0, a.sin());
        ConvexSolid::frustum(
            dir * (inner + splay),
            dir * inner + Vec3::new(0.0, height - t + 0.005, 0.0),
            tube,
            tube,
            10,
            1.0,
        )
    };
    b.add(LEGS, leg(-FRAC_PI_2));
    b.add_pair(LEGS, leg(-FRAC_PI_2 + TAU / 3.0));
    let y = height * rng.range(0.25, 0.45);
    b.add(
        SHELF,
        ConvexSolid::frustum(
            Vec3::new(0.0, y, 0.0),
            Vec3::new(0.0, y + t * 0.7, 0.0),
            inner + splay * (1.0 - y / height) + tube,
            inner + splay * (1.0 - y / height) + tube,
            24,
            1.0,
        ),
    );
}

fn coffee(b: &mut Builder, rng: &mut SeededRng) {
    let height = rng.range(0.3, 0.42);
    let half_w = rng.range(0.5, 0.8);
    let half_d = half_w * rng.range(0.4, 0.7);
    let t = rng.range(0.04, 0.1);
    b.add(
        TOP,
        ConvexSolid::cushion(
            Vec3::new(0.0, height - t * 0.5, 0.0),
            Vec3::new(half_w, t * 0.5, half_d),
            Mat3::IDENTITY,
            rng.range(0.1, 1.0),
            rng.range(0.02, 0.2),
        ),
    );
    let under = height - t + 0.005;
    if rng.chance(0.5) {
        b.style("plinth");
        let inset = rng.range(0.06, 0.15);
        b.add(
            LEGS,
            ConvexSolid::aabb(
                Vec3::new(-half_w + inset, 0.0, -half_d + inset),
                Vec3::new(half_w - inset, under, half_d - inset),
            ),
        );
    } else {
        b.style("feet");
        let r = rng.range(0.025, 0.05);
        for z in [-1.0f32, 1.0] {
            let p = Vec3::new(half_w - 2.0 * r, 0.0, z * (half_d - 2.0 * r));
            b.add_pair(
                LEGS,
                ConvexSolid::frustum(p, p + Vec3::new(0.0, under, 0.0), r * 0.7, r, 12, 1.0),
            );
        }
        if rng.chance(0.5) {
            b.style("shelf");
            let y = under * 0.3;
            b.add(
                SHELF,
                ConvexSolid::aabb(
                    Vec3::new(-half_w + 2.0 * r, y, -half_d + 2.0 * r),
                    Vec3::new(half_w - 2.0 * r, y + 0.02, half_d - 2.0 * r),
                ),
            );
        }
    }
}
