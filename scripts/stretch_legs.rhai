// Stretch a chair's legs: scale the parts centred below `below` vertically about that plane,
// so the seat rises and the legs grow; their mirror twins move with them.
//
// Parameters: shape (training index, 0), factor (1.4), below (height, -0.2), resolution (256).
let chair = training_shape(param("shape", 0));
let y = param("below", -0.2);
let legs = chair.parts_below(y);
if legs.is_empty() {
    throw `${chair.name} has no parts below ${y}`;
}
let k = param("factor", 1.4);
let tall = chair.scale(legs, [1.0, k, 1.0], #{ about: [0.0, y, 0.0] });

export_mesh(chair, "original", #{ resolution: param("resolution", 256) });
export_mesh(tall, "stretched", #{ resolution: param("resolution", 256), colors: "edited" });
