// The main job: bring three chairs the model has never seen in by inversion, give the swivel
// chair the legs of the second, stretch them, interpolate the first and the swivel chair,
// sample a new one, and export each step as GLB + PNG (+ part set).
//
// Parameters: resolution (256), latent_steps (50), part_steps (500), code_steps (500), seed (1).
let res = param("resolution", 256);
let chairs = invert_all(["chairs/chair_00000.ply", "chairs/chair_00001.ply", "chairs/chair_00002.ply"], #{
    seed: param("seed", 1),
    latent_steps: param("latent_steps", 50),
    part_steps: param("part_steps", 500),
    code_steps: param("code_steps", 500),
});
let a = chairs[0];
let b = chairs[1];
let swivel = chairs[2];
progress(0.4, "inverted");
export_mesh(a, "inverted_a", #{ resolution: res });
export_mesh(b, "inverted_b", #{ resolution: res });
export_mesh(swivel, "inverted_swivel", #{ resolution: res });

// Legs are chosen by their ground-truth label (the example meshes have part records), not by
// height: seats sit at different heights, and one threshold for both chairs cuts a chair with
// a high seat's legs in two (docs/experiments.md, "Editing").
let legs = swivel.parts_labelled("legs");
let mixed = swivel.replace(legs, b, b.parts_labelled("legs"));
let y = -0.2;
let tall = mixed.scale(mixed.parts_labelled("legs"), [1.0, 1.3, 1.0], #{ about: [0.0, y, 0.0] });
save_shape(tall, "demo-mixed-tall");
export_mesh(tall, "mixed_tall", #{ resolution: res, colors: "edited" });
progress(0.7, "mixed");

export_mesh(interpolate(a, swivel, 0.5), "interpolated", #{ resolution: res });
export_mesh(generate(param("seed", 1)), "generated", #{ resolution: res });
log("demo done");
