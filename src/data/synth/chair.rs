//! Chairs: seat (0), back (1), legs (2), arms (3).

use super::{Builder, ConvexSolid, Style};
use crate::geometry::SeededRng;
use glam::{Mat3, Vec3};
use std::f32::consts::{FRAC_PI_2, TAU};

pub(super) const STYLES: &[Style] = &[
    Style {
        name: "classic",
        about: "slab or cushion seat; four, pedestal, sled or braced legs; panel, slatted or ladder back; arms or none",
        weight: 4,
        build: classic,
        crossover: Some(classic_crossover),
    },
    Style {
        name: "armchair",
        about: "upholstered: thick cushions on a plinth or stubby feet, padded arms; wide ones are sofas",
        weight: 1,
        build: armchair,
        crossover: None,
    },
    Style {
        name: "shell",
        about: "a moulded plastic shell bent from seat to back, on splayed rods or a pedestal",
        weight: 1,
        build: shell,
        crossover: None,
    },
    Style {
        name: "office",
        about: "five-star base on casters, gas column, cushioned seat and back on a post, arms or none",
        weight: 1,
        build: office,
        crossover: None,
    },
    Style {
        name: "cantilever",
        about: "a tubular frame running along the floor and bending up under the seat, no back legs",
        weight: 1,
        build: cantilever,
        crossover: None,
    },
    Style {
        name: "stool",
        about: "a round or square seat on three or four splayed legs with a foot ring, no back",
        weight: 1,
        build: stool,
        crossover: None,
    },
    Style {
        name: "spindle",
        about: "round legs, a curved top rail on thin spindles",
        weight: 1,
        build: spindle,
        crossover: None,
    },
];

const SEAT: u16 = 0;
const BACK: u16 = 1;
const LEGS: u16 = 2;
const ARMS: u16 = 3;

fn classic(b: &mut Builder, rng: &mut SeededRng) {
    let seat = classic_seat(b, rng);
    classic_legs(b, rng, &seat);
    classic_top(b, rng, &seat);
}

/// The crossover of two classic chairs: the `base`'s seat, back and arms on the `donor`'s
/// legs, drawn from the donor's stream where its own chair draws them (so they are its kind
/// of legs, with its thickness, splay and taper) but built to the base's seat, so that they
/// meet it. A chair crossed with itself is itself.
fn classic_crossover(b: &mut Builder, base: &mut SeededRng, donor: &mut SeededRng) {
    let seat = classic_seat(b, base);
    classic_seat(&mut Builder::default(), donor);
    classic_legs(b, donor, &seat);
    // The base's own legs are drawn and dropped, so its back and arms are its own.
    classic_legs(&mut Builder::default(), base, &seat);
    classic_top(b, base, &seat);
}

/// What a classic chair's legs, back and arms are built to.
struct Seat {
    half_w: f32,
    half_d: f32,
    /// Height of the seat's top.
    top: f32,
    /// Height of its underside.
    bottom: f32,
}

fn classic_seat(b: &mut Builder, rng: &mut SeededRng) -> Seat {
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
    Seat {
        half_w,
        half_d,
        top: seat_h,
        bottom: seat_bottom,
    }
}

fn classic_legs(b: &mut Builder, rng: &mut SeededRng, seat: &Seat) {
    let &Seat {
        half_w,
        half_d,
        bottom: seat_bottom,
        ..
    } = seat;
    let legs = *rng.pick(&["four", "four", "pedestal", "sled", "stretchers"]);
    b.style(format!("{legs} legs"));
    match legs {
        "pedestal" => pedestal(b, rng, seat_bottom, half_w.min(half_d)),
        "sled" => sled(b, rng, seat_bottom, half_w, half_d),
        style => four_legs(b, rng, seat_bottom, half_w, half_d, style == "stretchers"),
    }
}

fn classic_top(b: &mut Builder, rng: &mut SeededRng, seat: &Seat) {
    let &Seat {
        half_w,
        half_d,
        top: seat_h,
        ..
    } = seat;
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

/// Four legs as round rods from the seat's underside corners, splayed outwards by `splay`.
fn rods(b: &mut Builder, top: f32, x: f32, z: f32, r: f32, splay: f32) {
    for z_sign in [-1.0f32, 1.0] {
        b.add_pair(
            LEGS,
            ConvexSolid::frustum(
                Vec3::new(x + splay, 0.0, z_sign * (z + splay)),
                Vec3::new(x, top + 0.005, z_sign * z),
                r * 0.8,
                r,
                10,
                1.0,
            ),
        );
    }
}

fn armchair(b: &mut Builder, rng: &mut SeededRng) {
    let sofa = rng.chance(0.3);
    let half_w = if sofa {
        b.style("sofa");
        rng.range(0.5, 0.8)
    } else {
        rng.range(0.3, 0.4)
    };
    let half_d = rng.range(0.28, 0.36);
    let base_bottom = rng.range(0.03, 0.12);
    let base_top = rng.range(0.25, 0.33);
    let cushion = rng.range(0.06, 0.11);
    let arm_w = rng.range(0.05, 0.1);
    let arm_h = base_top + cushion + rng.range(0.12, 0.22);
    let back_t = rng.range(0.08, 0.15);
    let back_h = arm_h + rng.range(0.12, 0.35);
    let soft = rng.range(0.3, 0.7);
    // The plinth carries the seat cushion; the arms run down to the plinth's bottom.
    b.add(
        SEAT,
        ConvexSolid::cushion(
            Vec3::new(0.0, (base_bottom + base_top) * 0.5, 0.0),
            Vec3::new(half_w, (base_top - base_bottom) * 0.5, half_d),
            Mat3::IDENTITY,
            0.2,
            0.05,
        ),
    );
    b.add(
        SEAT,
        ConvexSolid::cushion(
            Vec3::new(0.0, base_top + cushion * 0.5, back_t * 0.5),
            Vec3::new(half_w - arm_w, cushion * 0.5 + 0.01, half_d - back_t * 0.5),
            Mat3::IDENTITY,
            0.4,
            soft,
        ),
    );
    let tilt = rng.range(0.0, 0.2);
    b.add(
        BACK,
        ConvexSolid::cushion(
            Vec3::new(0.0, (base_top + back_h) * 0.5, -half_d + back_t * 0.5),
            Vec3::new(half_w, (back_h - base_top) * 0.5, back_t * 0.5),
            Mat3::from_rotation_x(-tilt * 0.3),
            0.5,
            soft * 0.5,
        ),
    );
    b.add_pair(
        ARMS,
        ConvexSolid::cushion(
            Vec3::new(half_w - arm_w * 0.5, (base_bottom + arm_h) * 0.5, 0.0),
            Vec3::new(arm_w * 0.5 + 0.005, (arm_h - base_bottom) * 0.5, half_d),
            Mat3::IDENTITY,
            0.6,
            rng.range(0.05, 0.3),
        ),
    );
    if base_bottom > 0.05 {
        b.style("feet");
        let r = rng.range(0.015, 0.03);
        rods(b, base_bottom, half_w - 0.05, half_d - 0.05, r, 0.0);
    } else {
        b.style("plinth");
        b.add(
            LEGS,
            ConvexSolid::aabb(
                Vec3::new(-half_w + 0.03, 0.0, -half_d + 0.03),
                Vec3::new(half_w - 0.03, base_bottom + 0.01, half_d - 0.03),
            ),
        );
    }
}

fn shell(b: &mut Builder, rng: &mut SeededRng) {
    let half_w = rng.range(0.2, 0.27);
    let seat_h = rng.range(0.4, 0.47);
    let depth = rng.range(0.36, 0.46);
    let t = rng.range(0.012, 0.025);
    let dip = rng.range(0.01, 0.04);
    let back_h = rng.range(0.3, 0.45);
    let lean = rng.range(0.05, 0.15);
    let front = depth * 0.5;
    // Seat: a lip at the front, a dip in the middle, rising into the back.
    let seat: Vec<Vec3> = [
        (front, seat_h - 0.03),
        (front * 0.8, seat_h),
        (0.0, seat_h - dip),
        (-front * 0.8, seat_h),
    ]
    .map(|(z, y)| Vec3::new(0.0, y, z))
    .to_vec();
    let back: Vec<Vec3> = (0..5)
        .map(|k| {
            let u = k as f32 / 4.0;
            let a = u * FRAC_PI_2;
            Vec3::new(
                0.0,
                seat_h + back_h * a.sin(),
                -front * 0.8 - lean * (1.0 - a.cos()) - 0.04 * a.sin(),
            )
        })
        .collect();
    for s in ConvexSolid::bent_plate(&seat, half_w, t) {
        b.add(SEAT, s);
    }
    for s in ConvexSolid::bent_plate(&back, half_w * rng.range(0.9, 1.05), t) {
        b.add(BACK, s);
    }
    if rng.chance(0.35) {
        b.style("pedestal");
        let r = rng.range(0.02, 0.035);
        b.add(
            LEGS,
            ConvexSolid::frustum(
                Vec3::new(0.0, 0.02, 0.0),
                Vec3::new(0.0, seat_h - dip, 0.0),
                r,
                r,
                12,
                1.0,
            ),
        );
        b.add(
            LEGS,
            ConvexSolid::cushion(
                Vec3::new(0.0, 0.015, 0.0),
                Vec3::new(half_w, 0.015, half_w),
                Mat3::IDENTITY,
                1.0,
                0.3,
            ),
        );
    } else {
        b.style("rods");
        let r = rng.range(0.01, 0.018);
        rods(
            b,
            seat_h - dip - 0.01,
            half_w * 0.7,
            front * 0.6,
            r,
            rng.range(0.02, 0.08),
        );
    }
}

fn office(b: &mut Builder, rng: &mut SeededRng) {
    let half_w = rng.range(0.22, 0.3);
    let half_d = rng.range(0.22, 0.28);
    let seat_h = rng.range(0.42, 0.52);
    let cushion = rng.range(0.05, 0.09);
    let caster = rng.range(0.025, 0.04);
    let spoke = rng.range(0.26, 0.34);
    let hub_y = 2.0 * caster + 0.02;
    let column = rng.range(0.02, 0.035);
    // Five spokes, one pointing forward and two mirror pairs, a caster under each.
    for k in 0..3 {
        let angle = FRAC_PI_2 + TAU * k as f32 / 5.0;
        let dir = Vec3::new(angle.cos(), 0.0, angle.sin());
        let end = dir * spoke + Vec3::new(0.0, hub_y - 0.01, 0.0);
        let spoke = ConvexSolid::beam(Vec3::new(0.0, hub_y, 0.0), end, 0.02, 0.015);
        let wheel = ConvexSolid::ellipsoid(
            Vec3::new(end.x, caster, end.z),
            Vec3::new(caster * 0.6, caster, caster),
            Mat3::from_rotation_y(-angle),
            6,
            10,
        );
        if k == 0 {
            b.add(LEGS, spoke);
            b.add(LEGS, wheel);
        } else {
            b.add_pair(LEGS, spoke);
            b.add_pair(LEGS, wheel);
        }
    }
    b.add(
        LEGS,
        ConvexSolid::frustum(
            Vec3::new(0.0, hub_y - 0.02, 0.0),
            Vec3::new(0.0, seat_h - cushion, 0.0),
            column * 1.3,
            column,
            12,
            1.0,
        ),
    );
    b.add(
        SEAT,
        ConvexSolid::cushion(
            Vec3::new(0.0, seat_h - cushion * 0.5, 0.0),
            Vec3::new(half_w, cushion * 0.5, half_d),
            Mat3::IDENTITY,
            0.5,
            rng.range(0.2, 0.5),
        ),
    );
    let back_low = seat_h + rng.range(0.05, 0.12);
    let back_h = rng.range(0.3, 0.55);
    let back_t = rng.range(0.04, 0.07);
    let tilt = rng.range(0.05, 0.25);
    let pivot = Vec3::new(0.0, seat_h, -half_d - 0.01);
    let rot = Mat3::from_rotation_x(-tilt);
    b.add(
        BACK,
        ConvexSolid::beam(
            pivot - Vec3::new(0.0, cushion * 0.5, 0.0),
            pivot + rot * Vec3::new(0.0, back_low - seat_h + 0.05, -back_t * 0.5),
            0.03,
            0.012,
        ),
    );
    b.add(
        BACK,
        ConvexSolid::cushion(
            pivot + rot * Vec3::new(0.0, back_low - seat_h + back_h * 0.5, -back_t * 0.5),
            Vec3::new(half_w * rng.range(0.8, 1.0), back_h * 0.5, back_t * 0.5),
            rot,
            0.6,
            rng.range(0.1, 0.4),
        ),
    );
    if rng.chance(0.6) {
        b.style("arms");
        let arm_h = seat_h + rng.range(0.15, 0.22);
        let x = half_w + 0.01;
        b.add_pair(
            ARMS,
            ConvexSolid::beam(
                Vec3::new(x, seat_h - cushion * 0.5, -half_d * 0.3),
                Vec3::new(x, arm_h, -half_d * 0.3),
                0.015,
                0.02,
            ),
        );
        b.add_pair(
            ARMS,
            ConvexSolid::cushion(
                Vec3::new(x, arm_h + 0.012, -half_d * 0.2),
                Vec3::new(0.03, 0.015, half_d * 0.6),
                Mat3::IDENTITY,
                0.8,
                0.3,
            ),
        );
    }
}

fn cantilever(b: &mut Builder, rng: &mut SeededRng) {
    let half_w = rng.range(0.21, 0.27);
    let half_d = rng.range(0.2, 0.26);
    let seat_h = rng.range(0.42, 0.48);
    let r = rng.range(0.01, 0.016);
    let seat_t = rng.range(0.03, 0.06);
    let x = half_w - r;
    let front = half_d + rng.range(0.0, 0.05);
    let bend = rng.range(0.04, 0.08);
    let under = seat_h - seat_t - r;
    // Each side: floor runner, the front upright bending back under the seat.
    let frame = [
        Vec3::new(x, r, -half_d),
        Vec3::new(x, r, front - bend),
        Vec3::new(x, r + bend * 0.4, front),
        Vec3::new(x, under - bend, front),
        Vec3::new(x, under, front - bend),
        Vec3::new(x, under, -half_d + bend),
    ];
    for s in ConvexSolid::tube(&frame, r) {
        b.add_pair(LEGS, s);
    }
    b.add(
        LEGS,
        ConvexSolid::frustum(
            Vec3::new(-x, r, -half_d),
            Vec3::new(x, r, -half_d),
            r,
            r,
            12,
            1.0,
        ),
    );
    let bulge = rng.range(0.0, 0.3);
    b.style(if bulge > 0.15 {
        "cushion seat"
    } else {
        "flat seat"
    });
    b.add(
        SEAT,
        ConvexSolid::cushion(
            Vec3::new(0.0, seat_h - seat_t * 0.5, 0.0),
            Vec3::new(half_w, seat_t * 0.5, half_d),
            Mat3::IDENTITY,
            0.3,
            bulge,
        ),
    );
    // The back: the frame's tubes rising from behind the seat, a panel between them.
    let tilt = rng.range(0.05, 0.25);
    let back_h = rng.range(0.32, 0.45);
    let top = Vec3::new(x, seat_h + back_h, -half_d - back_h * tilt);
    for s in ConvexSolid::tube(
        &[
            Vec3::new(x, under, -half_d + bend),
            Vec3::new(x, under + bend * 0.5, -half_d),
            top,
        ],
        r,
    ) {
        b.add_pair(BACK, s);
    }
    let panel_lo = seat_h + back_h * 0.35;
    let panel_z = |y: f32| -half_d - (y - seat_h) * tilt;
    for s in ConvexSolid::bent_plate(
        &[
            Vec3::new(0.0, panel_lo, panel_z(panel_lo)),
            Vec3::new(0.0, seat_h + back_h, panel_z(seat_h + back_h)),
        ],
        x,
        rng.range(0.015, 0.03),
    ) {
        b.add(BACK, s);
    }
}

fn stool(b: &mut Builder, rng: &mut SeededRng) {
    let seat_h = rng.range(0.45, 0.75);
    let seat_t = rng.range(0.03, 0.06);
    let radius = rng.range(0.16, 0.22);
    let round = rng.chance(0.7);
    let seat = if round {
        b.style("round seat");
        ConvexSolid::frustum(
            Vec3::new(0.0, seat_h - seat_t, 0.0),
            Vec3::new(0.0, seat_h, 0.0),
            radius,
            radius * 0.97,
            24,
            1.0,
        )
    } else {
        b.style("square seat");
        ConvexSolid::cushion(
            Vec3::new(0.0, seat_h - seat_t * 0.5, 0.0),
            Vec3::new(radius, seat_t * 0.5, radius),
            Mat3::IDENTITY,
            0.3,
            0.2,
        )
    };
    b.add(SEAT, seat);
    let legs = *rng.pick(&[3u32, 4]);
    b.style(format!("{legs} legs"));
    let r = rng.range(0.012, 0.022);
    let splay = rng.range(0.03, 0.1);
    let inset = radius * 0.75;
    let ring_y = seat_h * rng.range(0.25, 0.4);
    // Legs on a circle, mirror-symmetric: three with one forward, or four at the diagonals.
    let angles: Vec<f32> = if legs == 3 {
        vec![FRAC_PI_2, FRAC_PI_2 - TAU / 3.0]
    } else {
        vec![std::f32::consts::FRAC_PI_4, -std::f32::consts::FRAC_PI_4]
    };
    let leg = |angle: f32| {
        let dir = Vec3::new(angle.cos(), 0.0, angle.sin());
        (
            dir * (inset + splay),
            dir * inset + Vec3::new(0.0, seat_h - seat_t + 0.005, 0.0),
        )
    };
    let at_ring = |angle: f32| {
        let (foot, top) = leg(angle);
        foot + (top - foot) * (ring_y / (seat_h - seat_t))
    };
    for &angle in &angles {
        let (foot, top) = leg(angle);
        let rod = ConvexSolid::frustum(foot, top, r * 0.85, r, 10, 1.0);
        if angle == FRAC_PI_2 {
            b.add(LEGS, rod);
        } else {
            b.add_pair(LEGS, rod);
        }
    }
    let ring =
        |a: f32, c: f32| ConvexSolid::frustum(at_ring(a), at_ring(c), r * 0.6, r * 0.6, 8, 1.0);
    let mirrored = |a: f32| std::f32::consts::PI - a;
    if legs == 3 {
        // Front to right (mirrored to front to left), and right to left across the back.
        b.add_pair(LEGS, ring(angles[0], angles[1]));
        b.add(LEGS, ring(angles[1], mirrored(angles[1])));
    } else {
        b.add_pair(LEGS, ring(angles[0], angles[1]));
        for &a in &angles {
            b.add(LEGS, ring(a, mirrored(a)));
        }
    }
}

fn spindle(b: &mut Builder, rng: &mut SeededRng) {
    let half_w = rng.range(0.2, 0.27);
    let half_d = rng.range(0.19, 0.25);
    let seat_h = rng.range(0.4, 0.47);
    let seat_t = rng.range(0.03, 0.05);
    b.add(
        SEAT,
        ConvexSolid::cushion(
            Vec3::new(0.0, seat_h - seat_t * 0.5, 0.0),
            Vec3::new(half_w, seat_t * 0.5, half_d),
            Mat3::IDENTITY,
            rng.range(0.3, 1.0),
            0.15,
        ),
    );
    let r = rng.range(0.014, 0.022);
    rods(
        b,
        seat_h - seat_t,
        half_w * 0.75,
        half_d * 0.75,
        r,
        rng.range(0.02, 0.06),
    );
    if rng.chance(0.5) {
        b.style("stretchers");
        let y = rng.range(0.12, 0.2);
        let x = half_w * 0.75 + 0.02;
        b.add_pair(
            LEGS,
            ConvexSolid::frustum(
                Vec3::new(x, y, -half_d * 0.8),
                Vec3::new(x, y, half_d * 0.8),
                r * 0.6,
                r * 0.6,
                8,
                1.0,
            ),
        );
    }
    // A top rail curving around the back, on spindles fanning out from the seat.
    let back_h = rng.range(0.3, 0.45);
    let lean = rng.range(0.03, 0.1);
    let spindles = rng.int(3, 7);
    let rail_y = seat_h + back_h;
    let curve = |x: f32| -half_d - lean + 0.06 * (x / half_w).powi(2);
    // The rail's right half, mirrored.
    let rail: Vec<Vec3> = (0..=3)
        .map(|k| {
            let x = half_w * k as f32 / 3.0;
            Vec3::new(x, rail_y, curve(x))
        })
        .collect();
    let rail_r = rng.range(0.018, 0.03);
    for s in ConvexSolid::tube(&rail, rail_r) {
        b.add_pair(BACK, s);
    }
    for i in 0..spindles {
        let x = if 2 * i + 1 == spindles {
            0.0
        } else {
            -half_w * 0.9 + 1.8 * half_w * (i as f32 + 0.5) / spindles as f32
        };
        let rod = ConvexSolid::frustum(
            Vec3::new(x * 0.9, seat_h - 0.01, -half_d + 0.03),
            Vec3::new(x, rail_y, curve(x)),
            0.009,
            0.007,
            8,
            1.0,
        );
        if 2 * i + 1 == spindles {
            b.add(BACK, rod);
        } else if x > 0.0 {
            b.add_pair(BACK, rod);
        }
    }
}
