//! Registration: every function recipes can call (documented for users in `docs/recipes.md`),
//! bound to one run's [`RecipeContext`]; the argument checks are in `coerce`, the work in
//! `ops`.

use super::RecipeContext;
use super::coerce::{Res, fail, fraction_of, from_json, host, index_array, number, strings, vec3};
use super::ops::{Api, MIN_SCALE, Shape, ShapeValue, TWIN_TOLERANCE, shapes_array};
use crate::edit::{self, Affine};
use glam::Vec3;
use rhai::{Array, Dynamic, Engine, FnPtr, INT, Map, NativeCallContext};
use serde_json::json;
use std::sync::Arc;

/// Registers every recipe function on `engine`, bound to `ctx`.
pub(super) fn register(engine: &mut Engine, ctx: &RecipeContext) {
    let api = Arc::new(Api {
        worker: ctx.worker.clone(),
        sandbox: ctx.sandbox.clone(),
        host: ctx.host.clone(),
        cancel: ctx.cancel.clone(),
        budget: ctx.limits.budget,
    });
    let params = ctx.params.clone();

    engine
        .register_type_with_name::<Shape>("Shape")
        .register_get("name", |s: &mut Shape| s.name.clone())
        .register_get("hash", |s: &mut Shape| s.hash.clone())
        .register_get("part_count", |s: &mut Shape| match &s.value {
            ShapeValue::Parts(p) => p.len() as INT,
            ShapeValue::Blend { base, .. } => base.len() as INT,
        })
        .register_fn("to_string", |s: &mut Shape| format!("Shape({})", s.name))
        .register_fn("to_debug", |s: &mut Shape| {
            format!("Shape({}, {})", s.name, &s.hash[..12])
        });

    // Parameters.
    let p = params.clone();
    engine.register_fn("param", move |name: &str| -> Res<Dynamic> {
        p.get(name)
            .map(from_json)
            .ok_or_else(|| fail(format!("param: no parameter '{name}' was given")))
    });
    engine.register_fn("param", move |name: &str, default: Dynamic| -> Dynamic {
        params.get(name).map_or(default, from_json)
    });

    // Sources.
    let a = api.clone();
    engine.register_fn("training_shape", move |i: INT| a.training_shape(i));
    let a = api.clone();
    engine.register_fn("load_shape", move |name: &str| a.load_shape(name));
    let a = api.clone();
    engine.register_fn("read_part_set", move |path: &str| a.read_part_set(path));
    let a = api.clone();
    engine.register_fn("invert", move |path: &str| -> Res<Shape> {
        Ok(a.invert(&[path.to_string()], &Map::new())?.remove(0))
    });
    let a = api.clone();
    engine.register_fn("invert", move |path: &str, o: Map| -> Res<Shape> {
        Ok(a.invert(&[path.to_string()], &o)?.remove(0))
    });
    let a = api.clone();
    engine.register_fn("invert_all", move |paths: Array| -> Res<Array> {
        Ok(shapes_array(
            a.invert(&strings(&paths, "invert_all")?, &Map::new())?,
        ))
    });
    let a = api.clone();
    engine.register_fn("invert_all", move |paths: Array, o: Map| -> Res<Array> {
        Ok(shapes_array(a.invert(&strings(&paths, "invert_all")?, &o)?))
    });
    let a = api.clone();
    engine.register_fn("generate", move |seed: INT| -> Res<Shape> {
        Ok(a.generate(1, seed)?.remove(0))
    });
    let a = api.clone();
    engine.register_fn("generate", move |n: INT, seed: INT| -> Res<Array> {
        Ok(shapes_array(a.generate(n, seed)?))
    });

    // Selections.
    engine.register_fn("all_parts", |s: &mut Shape| -> Res<Array> {
        Ok(index_array(
            &(0..s.set("all_parts")?.len()).collect::<Vec<_>>(),
        ))
    });
    engine.register_fn("parts_below", |s: &mut Shape, y: Dynamic| -> Res<Array> {
        let y = number(&y, "parts_below")?;
        let set = s.set("parts_below")?;
        Ok(index_array(&edit::select_where(set, |g| {
            f64::from(g.mu[1]) < y
        })))
    });
    engine.register_fn("parts_above", |s: &mut Shape, y: Dynamic| -> Res<Array> {
        let y = number(&y, "parts_above")?;
        let set = s.set("parts_above")?;
        Ok(index_array(&edit::select_where(set, |g| {
            f64::from(g.mu[1]) > y
        })))
    });
    engine.register_fn(
        "parts_labelled",
        |s: &mut Shape, label: &str| -> Res<Array> {
            let set = s.set("parts_labelled")?;
            if set.parts.iter().all(|p| p.origin.label.is_none()) {
                return Err(fail(format!(
                    "parts_labelled: '{}' has no ground-truth labels (only shapes inverted from \
                 labelled meshes and the training shapes of labelled models have them)",
                    s.name
                )));
            }
            Ok(index_array(&edit::select_labelled(set, label)))
        },
    );
    let a = api.clone();
    engine.register_fn(
        "parts_where",
        move |ctx: NativeCallContext, s: &mut Shape, f: FnPtr| a.parts_where(&ctx, s, &f),
    );
    let a = api.clone();
    engine.register_fn("part", move |s: &mut Shape, i: INT| -> Res<Map> {
        let set = s.set("part")?;
        let i = usize::try_from(i)
            .ok()
            .filter(|&i| i < set.len())
            .ok_or_else(|| {
                fail(format!(
                    "part: index {i} is out of range (there are {})",
                    set.len()
                ))
            })?;
        Ok(a.part_info(set, i))
    });
    engine.register_fn("twin", |s: &mut Shape, i: INT| -> Res<INT> {
        let set = s.set("twin")?;
        let i = usize::try_from(i).map_err(|_| fail("twin: index must be >= 0"))?;
        if i >= set.len() {
            return Err(fail(format!(
                "twin: index {i} is out of range (there are {})",
                set.len()
            )));
        }
        Ok(edit::twin(set, i, TWIN_TOLERANCE).map_or(-1, |t| t as INT))
    });

    // Transforms.
    for with_options in [false, true] {
        let a = api.clone();
        let f = move |s: &mut Shape, parts: Array, v: Array, o: Map| -> Res<Shape> {
            let t = vec3(&Dynamic::from(v), "translate")?;
            a.transform(
                "translate",
                s,
                &parts,
                |_| Affine::translate(t),
                &o,
                json!({ "by": t.to_array() }),
            )
        };
        if with_options {
            engine.register_fn("translate", f);
        } else {
            engine.register_fn("translate", move |s: &mut Shape, parts: Array, v: Array| {
                f(s, parts, v, Map::new())
            });
        }
        let a = api.clone();
        let f = move |s: &mut Shape,
                      parts: Array,
                      axis: Array,
                      degrees: Dynamic,
                      o: Map|
              -> Res<Shape> {
            let axis = vec3(&Dynamic::from(axis), "rotate")?;
            if axis.length() < 1e-6 {
                return Err(fail("rotate: the axis must not be zero"));
            }
            let deg = number(&degrees, "rotate")?;
            a.transform(
                "rotate",
                s,
                &parts,
                |p| Affine::rotate(axis, deg.to_radians() as f32, p),
                &o,
                json!({ "axis": axis.to_array(), "degrees": deg }),
            )
        };
        if with_options {
            engine.register_fn("rotate", f);
        } else {
            engine.register_fn(
                "rotate",
                move |s: &mut Shape, parts: Array, axis: Array, d: Dynamic| {
                    f(s, parts, axis, d, Map::new())
                },
            );
        }
        let a = api.clone();
        let f = move |s: &mut Shape, parts: Array, factor: Dynamic, o: Map| -> Res<Shape> {
            let k = if factor.is_array() {
                vec3(&factor, "scale")?
            } else {
                Vec3::splat(number(&factor, "scale")? as f32)
            };
            if k.min_element() < MIN_SCALE || k.max_element() > 1.0 / MIN_SCALE {
                return Err(fail(format!(
                    "scale: factors must lie in [{MIN_SCALE}, {}], got {:?}",
                    1.0 / MIN_SCALE,
                    k.to_array()
                )));
            }
            a.transform(
                "scale",
                s,
                &parts,
                |p| Affine::scale(k, p),
                &o,
                json!({ "factors": k.to_array() }),
            )
        };
        if with_options {
            engine.register_fn("scale", f);
        } else {
            engine.register_fn("scale", move |s: &mut Shape, parts: Array, k: Dynamic| {
                f(s, parts, k, Map::new())
            });
        }
    }

    // Mixing.
    let a = api.clone();
    engine.register_fn(
        "replace",
        move |s: &mut Shape, own: Array, donor: Shape, taken: Array| {
            a.replace(s, (&own, &donor, &taken), &Map::new())
        },
    );
    let a = api.clone();
    engine.register_fn(
        "replace",
        move |s: &mut Shape, own: Array, donor: Shape, taken: Array, o: Map| {
            a.replace(s, (&own, &donor, &taken), &o)
        },
    );
    let a = api.clone();
    engine.register_fn("add", move |s: &mut Shape, donor: Shape, taken: Array| {
        a.add(s, &donor, &taken)
    });
    let a = api.clone();
    engine.register_fn("remove", move |s: &mut Shape, parts: Array| {
        a.remove(s, &parts)
    });

    // Interpolation.
    let a = api.clone();
    engine.register_fn(
        "interpolate",
        move |x: Shape, y: Shape, alpha: Dynamic| -> Res<Shape> {
            a.interpolate(&x, &y, number(&alpha, "interpolate")?, None)
        },
    );
    let a = api.clone();
    engine.register_fn(
        "interpolate",
        move |x: Shape, y: Shape, alpha: Dynamic, parts: Array| -> Res<Shape> {
            a.interpolate(&x, &y, number(&alpha, "interpolate")?, Some(&parts))
        },
    );

    // Storing and exporting.
    let a = api.clone();
    engine.register_fn("save_shape", move |s: &mut Shape, name: &str| {
        a.save_shape(s, name)
    });
    let a = api.clone();
    engine.register_fn("export_mesh", move |s: &mut Shape, name: &str| {
        a.export(s, name, &Map::new())
    });
    let a = api.clone();
    engine.register_fn("export_mesh", move |s: &mut Shape, name: &str, o: Map| {
        a.export(s, name, &o)
    });

    // Reporting.
    let a = api.clone();
    engine.register_fn("log", move |message: &str| host(a.host.log(message)));
    let a = api.clone();
    engine.register_fn("progress", move |fraction: Dynamic| -> Res<()> {
        let f = fraction_of(&fraction)?;
        host(a.host.progress(f, ""))
    });
    let a = api;
    engine.register_fn(
        "progress",
        move |fraction: Dynamic, message: &str| -> Res<()> {
            let f = fraction_of(&fraction)?;
            host(a.host.progress(f, message))
        },
    );
}
