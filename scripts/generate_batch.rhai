// Sample new chairs from the model's fitted latent distribution and export each.
//
// Parameters: count (8), seed (0), resolution (256).
let n = param("count", 8);
let shapes = generate(n, param("seed", 0));
for (shape, i) in shapes {
    progress(i.to_float() / n.to_float(), shape.name);
    export_mesh(shape, shape.name, #{ resolution: param("resolution", 256) });
}
