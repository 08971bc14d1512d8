//! Script values into Rust values: numbers, vectors, part indices, paths and option maps, each
//! checked (finite, in range, known keys) with an error that names the function and the
//! argument; and the stops that end a run without being the script's fault.

use super::host::HostError;
use crate::edit::WorkerError;
use glam::Vec3;
use rhai::{Array, Dynamic, EvalAltResult, INT, Map};
use serde::de::DeserializeOwned;
use serde_json::Value;
use std::path::Path;

/// A script error (what every registered function returns on failure).
pub(super) type Fail = Box<EvalAltResult>;
/// A registered function's result.
pub(super) type Res<T> = Result<T, Fail>;

/// A runtime error of the script, with `message` as what the user reads.
pub(super) fn fail(message: impl std::fmt::Display) -> Fail {
    message.to_string().into()
}

/// Why a run was ended from outside the script: carried in rhai's `ErrorTerminated`, so that
/// [`super::run`] tells a cancel, a time limit, a lost lease and a failed store apart from the
/// script's own errors.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) enum Stop {
    /// The job was cancelled.
    Cancelled,
    /// The run exceeded its wall-clock limit.
    TimedOut,
    /// The attempt lost its lease.
    LeaseLost,
    /// The store failed to record a report.
    Store(String),
}

/// Ends the run for `why`.
pub(super) fn stop(why: Stop) -> Fail {
    EvalAltResult::ErrorTerminated(Dynamic::from(why), rhai::Position::NONE).into()
}

/// A host's refusal: the script's failure for its limits and names, a stop otherwise.
pub(super) fn host<T>(r: Result<T, HostError>) -> Res<T> {
    r.map_err(|e| match e {
        HostError::LeaseLost => stop(Stop::LeaseLost),
        HostError::Store(message) => stop(Stop::Store(message)),
        refused @ (HostError::Limit(_) | HostError::NoSuchShape(_)) => fail(refused),
    })
}

/// A model worker's refusal: a cancel stops the run, anything else is the call's failure.
pub(super) fn worker<T>(r: Result<T, WorkerError>) -> Res<T> {
    r.map_err(|e| match e {
        WorkerError::Cancelled => stop(Stop::Cancelled),
        other => fail(other),
    })
}

/// A finite number (NaN and infinities are refused: they would spread through every part).
pub(super) fn number(d: &Dynamic, what: &str) -> Res<f64> {
    if let Some(i) = d.clone().try_cast::<INT>() {
        return Ok(i as f64);
    }
    let x = d
        .clone()
        .try_cast::<f64>()
        .ok_or_else(|| fail(format!("{what}: expected a number, got {}", d.type_name())))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(fail(format!("{what}: expected a finite number, got {x}")))
    }
}

/// Largest coordinate a vector argument may have: shapes live in `[-1, 1]^3`, so anything
/// beyond this is a mistake, and squares of it must stay finite in `f32`.
pub(super) const MAX_COORDINATE: f64 = 1e3;

pub(super) fn vec3(d: &Dynamic, what: &str) -> Res<Vec3> {
    let a = d
        .clone()
        .try_cast::<Array>()
        .ok_or_else(|| fail(format!("{what}: expected [x, y, z], got {}", d.type_name())))?;
    if a.len() != 3 {
        return Err(fail(format!("{what}: expected 3 numbers, got {}", a.len())));
    }
    let mut v = [0.0f32; 3];
    for (x, d) in v.iter_mut().zip(a.iter()) {
        let n = number(d, what)?;
        if n.abs() > MAX_COORDINATE {
            return Err(fail(format!(
                "{what}: {n} is out of range (at most {MAX_COORDINATE} in size)"
            )));
        }
        *x = n as f32;
    }
    Ok(Vec3::from_array(v))
}

pub(super) fn indices(a: &Array, what: &str) -> Res<Vec<usize>> {
    a.iter()
        .map(|d| {
            d.as_int()
                .ok()
                .and_then(|i| usize::try_from(i).ok())
                .ok_or_else(|| fail(format!("{what}: part indices must be integers >= 0")))
        })
        .collect()
}

pub(super) fn index_array(v: &[usize]) -> Array {
    v.iter().map(|&i| Dynamic::from(i as INT)).collect()
}

/// A script value as JSON, refusing what JSON (and every option) cannot hold: NaN,
/// infinities, shapes, functions.
fn to_json(d: &Dynamic, what: &str) -> Res<Value> {
    if d.is_unit() {
        return Ok(Value::Null);
    }
    if let Some(b) = d.clone().try_cast::<bool>() {
        return Ok(Value::Bool(b));
    }
    if let Some(i) = d.clone().try_cast::<INT>() {
        return Ok(Value::from(i));
    }
    if d.is_float() {
        return Ok(Value::from(number(d, what)?));
    }
    if let Some(s) = d.clone().try_cast::<rhai::ImmutableString>() {
        return Ok(Value::String(s.to_string()));
    }
    if let Some(a) = d.clone().try_cast::<Array>() {
        return a.iter().map(|x| to_json(x, what)).collect();
    }
    if let Some(m) = d.clone().try_cast::<Map>() {
        return m
            .iter()
            .map(|(k, v)| Ok((k.to_string(), to_json(v, &format!("{what}.{k}"))?)))
            .collect::<Res<serde_json::Map<_, _>>>()
            .map(Value::Object);
    }
    Err(fail(format!(
        "{what}: expected a number, string, boolean, array or map, got {}",
        d.type_name()
    )))
}

/// An options map as the struct `T` (whose serde attributes refuse unknown keys), with the
/// function's name before serde's message.
pub(super) fn options<T: DeserializeOwned>(options: &Map, what: &str) -> Res<T> {
    let json = to_json(&Dynamic::from(options.clone()), what)?;
    serde_json::from_value(json).map_err(|e| fail(format!("{what}: {e}")))
}

pub(super) fn from_json(v: &Value) -> Dynamic {
    match v {
        Value::Null => Dynamic::UNIT,
        Value::Bool(b) => Dynamic::from(*b),
        Value::Number(n) => n.as_i64().map_or_else(
            || Dynamic::from(n.as_f64().unwrap_or(f64::NAN)),
            Dynamic::from,
        ),
        Value::String(s) => Dynamic::from(s.clone()),
        Value::Array(a) => Dynamic::from(a.iter().map(from_json).collect::<Array>()),
        Value::Object(m) => Dynamic::from(
            m.iter()
                .map(|(k, v)| (k.as_str().into(), from_json(v)))
                .collect::<Map>(),
        ),
    }
}

/// The `params` constant scripts see.
pub(super) fn params_map(params: &serde_json::Map<String, Value>) -> Map {
    params
        .iter()
        .map(|(k, v)| (k.as_str().into(), from_json(v)))
        .collect()
}

/// A progress fraction: a finite number in `[0, 1]`.
pub(super) fn fraction_of(d: &Dynamic) -> Res<f64> {
    let f = number(d, "progress")?;
    if (0.0..=1.0).contains(&f) {
        Ok(f)
    } else {
        Err(fail(format!("progress: fraction {f} must lie in [0, 1]")))
    }
}

pub(super) fn stem(path: &str) -> String {
    Path::new(path)
        .file_stem()
        .map_or_else(|| path.to_string(), |s| s.to_string_lossy().into_owned())
}

pub(super) fn strings(a: &Array, what: &str) -> Res<Vec<String>> {
    a.iter()
        .map(|d| {
            d.clone()
                .into_string()
                .map_err(|_| fail(format!("{what}: expected an array of paths")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Any value a script can pass: numbers of both kinds (NaN and infinities among them),
    /// strings, booleans, unit, and arrays of those, nested.
    fn value() -> impl Strategy<Value = Dynamic> {
        let leaf = prop_oneof![
            any::<i64>().prop_map(Dynamic::from),
            any::<f64>().prop_map(Dynamic::from),
            prop_oneof![
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(f64::NEG_INFINITY),
                Just(1e30),
                Just(-1e300),
            ]
            .prop_map(Dynamic::from),
            any::<String>().prop_map(Dynamic::from),
            any::<bool>().prop_map(Dynamic::from),
            Just(Dynamic::UNIT),
        ];
        leaf.prop_recursive(3, 24, 4, |inner| {
            prop::collection::vec(inner, 0..5)
                .prop_map(|v| Dynamic::from(v.into_iter().collect::<Array>()))
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1024))]

        /// Coercion accepts only what the operations can use, and says so otherwise.
        #[test]
        fn arguments_coerce_to_usable_values_or_a_clear_error(d in value()) {
            match number(&d, "arg") {
                Ok(x) => prop_assert!(x.is_finite()),
                Err(e) => prop_assert!(e.to_string().contains("arg: expected")),
            }
            match vec3(&d, "arg") {
                Ok(v) => prop_assert!(v.is_finite() && v.abs().max_element() <= MAX_COORDINATE as f32),
                Err(e) => prop_assert!(e.to_string().contains("arg: ")),
            }
            match fraction_of(&d) {
                Ok(f) => prop_assert!((0.0..=1.0).contains(&f)),
                Err(e) => prop_assert!(e.to_string().contains("progress: ")),
            }
            if let Some(a) = d.clone().try_cast::<Array>() {
                match indices(&a, "arg") {
                    Ok(ix) => prop_assert_eq!(ix.len(), a.len()),
                    Err(e) => prop_assert!(e.to_string().contains("part indices")),
                }
                if let Err(e) = strings(&a, "arg") {
                    prop_assert!(e.to_string().contains("array of paths"));
                }
            }
        }

        /// JSON parameters become script values and never panic, whatever their nesting.
        #[test]
        fn parameters_of_any_shape_become_script_values(text in "[\\[\\]{}0-9,.:\"a-z -]{0,40}") {
            if let Ok(Value::Object(m)) = serde_json::from_str::<Value>(&text) {
                prop_assert_eq!(params_map(&m).len(), m.len());
            }
        }
    }
}
