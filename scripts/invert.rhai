// Bring one mesh in by inversion, save it in the store under its file name, and export it.
//
// Parameters: mesh (path under the input roots; required), seed (0), latent_steps (50),
//             part_steps (500), code_steps (500), resolution (256).
let path = param("mesh");
let shape = invert(path, #{
    seed: param("seed", 0),
    latent_steps: param("latent_steps", 50),
    part_steps: param("part_steps", 500),
    code_steps: param("code_steps", 500),
});
save_shape(shape, shape.name);
export_mesh(shape, shape.name, #{ resolution: param("resolution", 256) });
