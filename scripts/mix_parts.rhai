// Mix two training chairs: the base keeps everything above `below`; the parts of the donor
// centred below it (the legs) replace the base's own.
//
// Parameters: base (training index, 0), donor (training index, 3), below (height, -0.2),
//             resolution (256).
let base = training_shape(param("base", 0));
let donor = training_shape(param("donor", 3));
let y = param("below", -0.2);

let own = base.parts_below(y);
let taken = donor.parts_below(y);
log(`replacing ${own.len()} parts of ${base.name} by ${taken.len()} of ${donor.name}`);
let mixed = base.replace(own, donor, taken);

export_mesh(mixed, "mixed", #{ resolution: param("resolution", 256), colors: "edited" });
