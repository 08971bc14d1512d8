//! Chairs: seat (0), back (1), legs (2), arms (3).

use super::{Builder, ConvexSolid};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};

const SEAT: u16 = 0;
const BACK: u16 = 1;
const LEGS: u16 = 2;
const ARMS: u16 = 3;

pub(super) fn build(b: &mut Builder, rng: &mut SeededRng) {
    let half_w = rng.range(0.20, 0.31);
    let half_d = rng.range(0.19, 0.28);
    let seat_h = rng.range(0.36, 0.50);
    let seat_t = rng.range(0.025, 0.08);
    let seat_bottom = seat_h - seat_t;
    // The seat: a plain slab or a cushion that is wider at the front.
    if rng.chance(0.3) {
        b.style("cushion seat");
        let front = half_w * rng.range(1.0, 1.12);
        b.add(
            SEAT,
            ConvexSolid::tapered(
                Vec3::new(0.0, seat_bottom, 0.0),
                Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2),
                [half_w, seat_t * 0.5],
                [front, seat_t * 0.5],
                Vec3::new(0.0, -half_d, -seat_t * 0.5),
                Vec3::new(0.0, half_d, -seat_t * 0.5),
            ),
        );
    } else {
        b.add(
            SEAT,
            ConvexSolid::aabb(
                Vec3::new(-half_w, seat_bottom, -half_d),
                Vec3::new(half_w, seat_h, half_d),
            ),
        );
    }
    let legs = *rng.pick(&["four", "four", "pedestal", "sled", "stretchers"]);
    b.style(format!("{legs} legs"));
    match legs {
        "pedestal" => pedestal(b, rng, seat_bottom, half_w.min(half_d)),
        "sled" => sled(b, rng, seat_bottom, half_w, half_d),
        style => four_legs(b, rng, seat_bottom, half_w, half_d, style == "stretchers"),
    }
    back(b, rng, seat_h, half_w, half_d);
    if rng.chance(0.4) {
        b.style("arms");
        let arm_h = seat_h + rng.range(0.16, 0.26);
        let arm_w = rng.range(0.02, 0.045);
        let arm_t = rng.range(0.02, 0.04);
        let x = half_w + arm_w * rng.range(-0.5, 1.0);
        let z_back = -half_d;
        let z_front = half_d * rng.range(0.6, 1.05);
        b.add_pair(
            ARMS,
            ConvexSolid::aabb(
                Vec3::new(x - arm_w, arm_h - arm_t, z_back),
                Vec3::new(x + arm_w, arm_h, z_front),
            ),
        );
        let post = arm_w * 0.8;
        let zp = z_front - post * 1.5;
        b.add_pair(
            ARMS,
            ConvexSolid::aabb(
                Vec3::new(x - post, seat_h - 0.01, zp - post),
                Vec3::new(x + post, arm_h - arm_t + 0.005, zp + post),
            ),
        );
    }
}

fn four_legs(
    b: &mut Builder,
    rng: &mut SeededRng,
    top: f32,
    half_w: f32,
    half_d: f32,
    stretchers: bool,
) {
    let t = rng.range(0.016, 0.035);
    let inset = t + rng.range(0.0, 0.04);
    let splay = rng.range(0.0, 0.05);
    let round = rng.chance(0.4);
    let taper = rng.range(0.6, 1.0);
    for z_sign in [-1.0f32, 1.0] {
        let (x, z) = (half_w - inset, z_sign * (half_d - inset));
        let top_p = Vec3::new(x, top + 0.005, z);
        let foot = Vec3::new(x + splay, 0.0, z + z_sign * splay);
        let leg = if round {
            ConvexSolid::frustum(foot, top_p, t * taper, t, 10, 1.0)
        } else {
            // Square leg, tapering towards the floor.
            let axis = top_p - foot;
            let rot = Mat3::IDENTITY;
            ConvexSolid::tapered(foot, rot, [t * taper, t * taper], [t, t], Vec3::ZERO, axis)
        };
        b.add_pair(LEGS, leg);
    }
    if stretchers {
        let y = rng.range(0.08, 0.2);
        let h = t * 0.6;
        let x = half_w - inset + splay * (1.0 - y / top);
        let z = half_d - inset;
        b.add_pair(
            LEGS,
            ConvexSolid::beam(Vec3::new(x, y, -z), Vec3::new(x, y, z), h, h),
        );
        if rng.chance(0.5) {
            b.add(
                LEGS,
                ConvexSolid::beam(Vec3::new(-x, y, z), Vec3::new(x, y, z), h, h),
            );
        }
    }
}

fn pedestal(b: &mut Builder, rng: &mut SeededRng, top: f32, reach: f32) {
    let r = rng.range(0.02, 0.045);
    let foot_h = rng.range(0.025, 0.05);
    let y0 = rng.range(0.03, 0.07);
    b.add(
        LEGS,
        ConvexSolid::frustum(
            Vec3::new(0.0, y0, 0.0),
            Vec3::new(0.0, top + 0.005, 0.0),
            r,
            r * rng.range(0.7, 1.0),
            12,
            1.0,
        ),
    );
    if rng.chance(0.6) {
        // Five-spoke swivel base with one spoke pointing forward, so it is mirror-symmetric.
        let spoke = reach * rng.range(1.0, 1.4);
        let w = rng.range(0.015, 0.03);
        for k in 0..5 {
            let angle = std::f32::consts::FRAC_PI_2 + std::f32::consts::TAU * k as f32 / 5.0;
            let dir = Vec3::new(angle.cos(), 0.0, angle.sin());
            let end = dir * spoke + Vec3::new(0.0, y0 - foot_h * 0.5, 0.0);
            b.add(
                LEGS,
                ConvexSolid::beam(Vec3::new(0.0, y0 - foot_h * 0.5, 0.0), end, w, foot_h * 0.5),
            );
            b.add(
                LEGS,
                ConvexSolid::ellipsoid(
                    Vec3::new(end.x, y0 * 0.5 - foot_h * 0.25, end.z),
                    Vec3::splat(y0 * 0.5),
                    Mat3::IDENTITY,
                    6,
                    8,
                ),
            );
        }
        b.style("swivel");
    } else {
        let base_r = reach * rng.range(0.7, 1.1);
        b.add(
            LEGS,
            ConvexSolid::frustum(
                Vec3::ZERO,
                Vec3::new(0.0, y0 + 0.01, 0.0),
                base_r,
                base_r * 0.8,
                20,
                1.0,
            ),
        );
    }
}

fn sled(b: &mut Builder, rng: &mut SeededRng, top: f32, half_w: f32, half_d: f32) {
    let t = rng.range(0.012, 0.025);
    let x = half_w - t - rng.range(0.0, 0.03);
    let reach = half_d * rng.range(1.0, 1.15);
    b.add_pair(
        LEGS,
        ConvexSolid::beam(Vec3::new(x, t, -reach), Vec3::new(x, t, reach), t, t),
    );
    let lean = rng.range(0.0, 0.06);
    for z in [-half_d + 2.0 * t, half_d - 2.0 * t] {
        let foot = Vec3::new(x, t, z + z.signum() * lean);
        b.add_pair(
            LEGS,
            ConvexSolid::beam(foot, Vec3::new(x, top + 0.005, z), t, t),
        );
    }
}

fn back(b: &mut Builder, rng: &mut SeededRng, seat_h: f32, half_w: f32, half_d: f32) {
    let height = rng.range(0.28, 0.6);
    let t = rng.range(0.02, 0.05);
    let tilt = rng.range(0.0, 0.28);
    let width = half_w * rng.range(0.85, 1.0);
    let pivot = Vec3::new(0.0, seat_h - 0.01, -half_d + t);
    let rot = Mat3::from_rotation_x(-tilt);
    // Parts are laid out upright with the pivot at the origin, then tilted backwards.
    let place = |lo: Vec3, hi: Vec3| {
        let c = (lo + hi) * 0.5;
        ConvexSolid::cuboid(pivot + rot * c, (hi - lo) * 0.5, rot)
    };
    let style = *rng.pick(&["panel", "panel", "slatted", "ladder"]);
    b.style(format!("{style} back"));
    match style {
        "panel" => b.add(
            BACK,
            place(Vec3::new(-width, 0.0, -t), Vec3::new(width, height, 0.0)),
        ),
        _ => {
            let post = rng.range(0.018, 0.03);
            let x = width - post;
            b.add_pair(
                BACK,
                place(
                    Vec3::new(x - post, 0.0, -t),
                    Vec3::new(x + post, height, 0.0),
                ),
            );
            let rail = rng.range(0.03, 0.07);
            b.add(
                BACK,
                place(
                    Vec3::new(-width, height - rail, -t),
                    Vec3::new(width, height, 0.0),
                ),
            );
            if style == "slatted" {
                let n = rng.int(2, 5);
                let slat = rng.range(0.01, 0.025);
                for i in 0..n {
                    let x = -width + 2.0 * width * (i + 1) as f32 / (n + 1) as f32;
                    b.add(
                        BACK,
                        place(
                            Vec3::new(x - slat, 0.0, -t * 0.8),
                            Vec3::new(x + slat, height - rail * 0.5, -t * 0.2),
                        ),
                    );
                }
            } else {
                let n = rng.int(1, 3);
                for i in 0..n {
                    let y = (height - rail) * (i + 1) as f32 / (n + 1) as f32;
                    b.add(
                        BACK,
                        place(
                            Vec3::new(-width, y - rail * 0.4, -t * 0.8),
                            Vec3::new(width, y + rail * 0.4, -t * 0.2),
                        ),
                    );
                }
            }
        }
    }
}
