// The main job: bring two chairs the model has never seen in by inversion, give the second the
// first's legs, stretch them, interpolate the two chairs, sample a new one, and export each
// step as GLB + PNG (+ part set).
//
// Parameters: resolution (256), latent_steps (100), part_steps (1000), seed (1).
let res = param("resolution", 256);
let chairs = invert_all(["chairs/chair_00000.ply", "chairs/chair_00002.ply"], #{
    seed: param("seed", 1),
    latent_steps: param("latent_steps", 100),
    part_steps: param("part_steps", 1000),
});
let a = chairs[0];
let b = chairs[1];
progress(0.4, "inverted");
export_mesh(a, "inverted_a", #{ resolution: res });
export_mesh(b, "inverted_b", #{ resolution: res });

let y = -0.2;
let mixed = b.replace(b.parts_below(y), a, a.parts_below(y));
let tall = mixed.scale(mixed.parts_below(y), [1.0, 1.3, 1.0], #{ about: [0.0, y, 0.0] });
save_shape(tall, "demo-mixed-tall");
export_mesh(tall, "mixed_tall", #{ resolution: res, colors: "edited" });
progress(0.7, "mixed");

export_mesh(interpolate(a, b, 0.5), "interpolated", #{ resolution: res });
export_mesh(generate(param("seed", 1)), "generated", #{ resolution: res });
log("demo done");
