//! From a recipe and its parameters to a [`NewJob`]: syntax checked, input files hashed, the
//! content fingerprint computed.

use super::{JobId, NewJob};
use crate::recipe::sandbox::resolve_input;
use crate::recipe::{Recipe, RecipeError, validate};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use std::path::PathBuf;

/// What a client asks to run.
#[derive(Clone, Debug, PartialEq)]
pub struct JobRequest {
    /// The recipe.
    pub recipe: Recipe,
    /// Named parameters.
    pub params: serde_json::Map<String, Value>,
    /// The model's identifier.
    pub model_id: String,
    /// Folders the recipe may read.
    pub input_roots: Vec<PathBuf>,
    /// Output folder (default: one per job in the data folder).
    pub output_dir: Option<PathBuf>,
    /// Client idempotency key.
    pub idempotency_key: Option<String>,
    /// Priority (higher first).
    pub priority: i64,
    /// Most attempts.
    pub max_attempts: i64,
    /// Enqueuing pipeline.
    pub pipeline: Option<String>,
    /// Replayed job.
    pub replay_of: Option<JobId>,
}

impl JobRequest {
    /// A request with defaults: no key, priority 0, 3 attempts.
    pub fn new(recipe: Recipe, model_id: &str, input_roots: Vec<PathBuf>) -> Self {
        Self {
            recipe,
            params: serde_json::Map::new(),
            model_id: model_id.into(),
            input_roots,
            output_dir: None,
            idempotency_key: None,
            priority: 0,
            max_attempts: 3,
            pipeline: None,
            replay_of: None,
        }
    }
}

/// Checks the recipe parses, hashes every parameter that names a file under the input roots,
/// and fingerprints recipe text, parameters, those hashes and the model.
pub fn prepare_job(request: JobRequest) -> Result<NewJob, RecipeError> {
    validate(&request.recipe)?;
    let roots: Vec<PathBuf> = request
        .input_roots
        .iter()
        .filter_map(|r| r.canonicalize().ok())
        .collect();
    let mut inputs = Vec::new();
    let mut strings = Vec::new();
    collect_strings(&Value::Object(request.params.clone()), &mut strings);
    for s in strings {
        if let Ok(path) = resolve_input(&roots, &s)
            && path.is_file()
            && let Ok(bytes) = crate::mesh_io::read_regular_file(&path)
        {
            inputs.push((s, hex::encode(Sha256::digest(&bytes))));
        }
    }
    inputs.sort();
    inputs.dedup();
    let fingerprint = hex::encode(Sha256::digest(
        json!({
            "recipe": request.recipe.text,
            "params": request.params,
            "inputs": inputs,
            "model": request.model_id,
        })
        .to_string()
        .as_bytes(),
    ));
    Ok(NewJob {
        recipe_name: request.recipe.name,
        recipe_text: request.recipe.text,
        params: request.params,
        model_id: request.model_id,
        input_roots: roots,
        output_dir: request.output_dir,
        fingerprint,
        inputs,
        idempotency_key: request.idempotency_key,
        priority: request.priority,
        max_attempts: request.max_attempts,
        pipeline: request.pipeline,
        replay_of: request.replay_of,
    })
}

fn collect_strings(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::String(s) => out.push(s.clone()),
        Value::Array(a) => a.iter().for_each(|x| collect_strings(x, out)),
        Value::Object(m) => m.values().for_each(|x| collect_strings(x, out)),
        _ => {}
    }
}

/// Parses `key=value` command-line parameters: integers, finite floats (NaN and infinities are
/// refused), `true`/`false`, JSON arrays and objects, anything else a string.
pub fn parse_param(arg: &str) -> Result<(String, Value), String> {
    let (k, v) = arg
        .split_once('=')
        .ok_or_else(|| format!("parameter '{arg}': expected key=value"))?;
    if k.is_empty() || !k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err(format!(
            "parameter '{arg}': keys are letters, digits and '_'"
        ));
    }
    let value = if let Ok(i) = v.parse::<i64>() {
        json!(i)
    } else if let Ok(f) = v.parse::<f64>() {
        if !f.is_finite() {
            return Err(format!("parameter '{k}': {v} is not a finite number"));
        }
        json!(f)
    } else if v == "true" || v == "false" {
        json!(v == "true")
    } else if v.starts_with('[') || v.starts_with('{') {
        serde_json::from_str(v).map_err(|e| format!("parameter '{k}': {e}"))?
    } else {
        json!(v)
    };
    Ok((k.into(), value))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_parse_by_shape() {
        assert_eq!(parse_param("n=3").unwrap(), ("n".into(), json!(3)));
        assert_eq!(parse_param("y=-0.25").unwrap(), ("y".into(), json!(-0.25)));
        assert_eq!(parse_param("on=true").unwrap(), ("on".into(), json!(true)));
        assert_eq!(parse_param("v=[1,2]").unwrap(), ("v".into(), json!([1, 2])));
        assert_eq!(
            parse_param("s=chair.obj").unwrap(),
            ("s".into(), json!("chair.obj"))
        );
        assert!(parse_param("novalue").is_err());
        assert!(parse_param("bad key=1").is_err());
        assert!(parse_param("v=[1,").is_err());
        for bad in ["x=NaN", "x=inf", "x=-infinity"] {
            assert!(parse_param(bad).unwrap_err().contains("finite"), "{bad}");
        }
    }

    proptest::proptest! {
        /// Any argument parses to a value (numbers finite) or a message naming it.
        #[test]
        fn any_argument_parses_or_is_named(arg in "\\PC{0,30}") {
            match parse_param(&arg) {
                Ok((key, value)) => {
                    proptest::prop_assert!(!key.is_empty());
                    if let Some(x) = value.as_f64() {
                        proptest::prop_assert!(x.is_finite());
                    }
                }
                Err(e) => proptest::prop_assert!(e.starts_with("parameter '")),
            }
        }
    }
}
