// Interpolate only the backs of two chairs (I-Attention on the parts centred above `above`),
// at several alphas; alpha 0 is the first chair, 1 has the second chair's back.
//
// Parameters: a (training index, 0), b (training index, 5), above (height, 0.15),
//             alphas ([0.0, 0.5, 1.0]), resolution (256).
let a = training_shape(param("a", 0));
let b = training_shape(param("b", 5));
let backs = a.parts_above(param("above", 0.15));
log(`interpolating ${backs.len()} back parts of ${a.name} towards ${b.name}`);

let alphas = param("alphas", [0.0, 0.5, 1.0]);
for (alpha, i) in alphas {
    progress(i.to_float() / alphas.len().to_float(), `alpha ${alpha}`);
    let blend = interpolate(a, b, alpha, backs);
    export_mesh(blend, `back_${i}`, #{ resolution: param("resolution", 256) });
}
