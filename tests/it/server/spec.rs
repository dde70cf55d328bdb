//! `openapi.yaml` as a test oracle: every response the server tests see is checked
//! against the operation the spec declares for it (status, content type, headers,
//! JSON body schema). The schema checker implements the JSON Schema keywords the
//! spec uses and refuses any other, so the spec cannot rely on a keyword nothing
//! checks.

use std::sync::OnceLock;

use serde_json::Value;

/// The parsed spec.
pub struct Spec {
    doc: Value,
}

/// Keywords that only annotate and never constrain an instance.
const ANNOTATIONS: &[&str] = &[
    "description",
    "title",
    "default",
    "example",
    "examples",
    "format",
    "deprecated",
    "contentMediaType",
    "contentEncoding",
];

impl Spec {
    /// The repository's `openapi.yaml`, parsed once.
    pub fn get() -> &'static Spec {
        static SPEC: OnceLock<Spec> = OnceLock::new();
        SPEC.get_or_init(|| {
            let text = std::fs::read_to_string(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi.yaml"),
            )
            .expect("openapi.yaml is readable");
            Spec::parse(&text).expect("openapi.yaml parses")
        })
    }

    /// Parses a YAML or JSON OpenAPI document.
    pub fn parse(text: &str) -> Result<Spec, String> {
        let doc: Value = serde_yaml_ng::from_str(text).map_err(|e| e.to_string())?;
        Ok(Spec { doc })
    }

    /// The whole document.
    pub fn doc(&self) -> &Value {
        &self.doc
    }

    /// Every `(METHOD, path)` the spec declares.
    pub fn operations(&self) -> Vec<(String, String)> {
        let mut ops = Vec::new();
        for (path, item) in self.doc["paths"].as_object().into_iter().flatten() {
            for method in item.as_object().into_iter().flatten().map(|(m, _)| m) {
                ops.push((method.to_ascii_uppercase(), path.clone()));
            }
        }
        ops
    }

    /// The operation object for `method` and `path`.
    pub fn operation(&self, method: &str, path: &str) -> Option<&Value> {
        self.doc["paths"]
            .get(path)?
            .get(method.to_ascii_lowercase())
    }

    /// Follows a local `$ref` (`#/a/b/c`) if `v` is one.
    pub fn deref<'a>(&'a self, v: &'a Value) -> Result<&'a Value, String> {
        let Some(r) = v.get("$ref").and_then(Value::as_str) else {
            return Ok(v);
        };
        let pointer = r
            .strip_prefix('#')
            .ok_or_else(|| format!("non-local $ref {r}"))?;
        let target = self
            .doc
            .pointer(pointer)
            .ok_or_else(|| format!("dangling $ref {r}"))?;
        self.deref(target)
    }

    /// Checks one response against the spec: the operation exists, declares `status`,
    /// declares `content_type` for it, its headers hold, and a JSON body matches the schema.
    pub fn check_response(
        &self,
        method: &str,
        path: &str,
        status: u16,
        headers: &axum::http::HeaderMap,
        body: &[u8],
    ) -> Result<(), String> {
        let op = self
            .operation(method, path)
            .ok_or_else(|| format!("{method} {path} is not in the spec"))?;
        let response = op["responses"]
            .get(status.to_string())
            .ok_or_else(|| format!("{method} {path}: status {status} is not declared"))?;
        let response = self.deref(response)?;
        let content_type = headers
            .get(axum::http::header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .map(|v| v.split(';').next().unwrap_or("").trim().to_string());
        let content = response.get("content").and_then(Value::as_object);
        match (content, content_type) {
            (None, None) => {}
            (None, Some(ct)) => {
                return Err(format!(
                    "{method} {path} {status}: body of type {ct} where the spec declares none"
                ));
            }
            (Some(_), None) => {
                return Err(format!("{method} {path} {status}: no Content-Type"));
            }
            (Some(content), Some(ct)) => {
                let media = content.get(&ct).ok_or_else(|| {
                    format!("{method} {path} {status}: Content-Type {ct} is not declared")
                })?;
                if ct == "application/json" {
                    let value: Value = serde_json::from_slice(body)
                        .map_err(|e| format!("{method} {path} {status}: body is not JSON: {e}"))?;
                    self.validate(&media["schema"], &value, "$")
                        .map_err(|e| format!("{method} {path} {status}: {e}"))?;
                } else if ct == "application/yaml" {
                    // As a YAML client (schemathesis among them) reads it: parsed, then checked.
                    let text = std::str::from_utf8(body)
                        .map_err(|e| format!("{method} {path} {status}: body is not UTF-8: {e}"))?;
                    let value: Value = serde_yaml_ng::from_str(text)
                        .map_err(|e| format!("{method} {path} {status}: body is not YAML: {e}"))?;
                    self.validate(&media["schema"], &value, "$")
                        .map_err(|e| format!("{method} {path} {status}: {e}"))?;
                }
            }
        }
        for (name, header) in response
            .get("headers")
            .and_then(Value::as_object)
            .into_iter()
            .flatten()
        {
            if let Some(value) = headers.get(name.as_str()) {
                let text = value
                    .to_str()
                    .map_err(|_| format!("header {name} is not text"))?;
                let schema = self.deref(&header["schema"])?;
                let instance = if schema["type"] == "integer" {
                    text.parse::<i64>()
                        .map(Value::from)
                        .map_err(|_| format!("header {name}: {text:?} is not an integer"))?
                } else {
                    Value::from(text)
                };
                self.validate(schema, &instance, name)?;
            }
        }
        Ok(())
    }

    /// Validates `instance` against `schema` (the keywords the spec uses), naming the
    /// failing location as a JSON path starting at `at`.
    pub fn validate(&self, schema: &Value, instance: &Value, at: &str) -> Result<(), String> {
        let schema = self.deref(schema)?;
        let Some(map) = schema.as_object() else {
            return match schema {
                Value::Bool(true) => Ok(()),
                _ => Err(format!("{at}: schema {schema} is not an object")),
            };
        };
        for (key, arg) in map {
            match key.as_str() {
                "$ref" => {}
                k if ANNOTATIONS.contains(&k) => {}
                "type" => {
                    let types: Vec<&str> = match arg {
                        Value::String(s) => vec![s.as_str()],
                        Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
                        _ => return Err(format!("{at}: bad `type` {arg}")),
                    };
                    if !types.iter().any(|t| has_type(instance, t)) {
                        return Err(format!("{at}: {instance} is not of type {arg}"));
                    }
                }
                "enum" => {
                    let options = arg.as_array().ok_or("`enum` is not an array")?;
                    if !options.contains(instance) {
                        return Err(format!("{at}: {instance} is not one of {arg}"));
                    }
                }
                "const" => {
                    if instance != arg {
                        return Err(format!("{at}: {instance} is not {arg}"));
                    }
                }
                "properties" => {
                    if let Some(obj) = instance.as_object() {
                        for (name, sub) in arg.as_object().ok_or("bad `properties`")? {
                            if let Some(v) = obj.get(name) {
                                self.validate(sub, v, &format!("{at}.{name}"))?;
                            }
                        }
                    }
                }
                "required" => {
                    if let Some(obj) = instance.as_object() {
                        for name in arg.as_array().ok_or("bad `required`")? {
                            let name = name.as_str().ok_or("bad `required` entry")?;
                            if !obj.contains_key(name) {
                                return Err(format!("{at}: required property {name} is missing"));
                            }
                        }
                    }
                }
                "additionalProperties" => {
                    if let Some(obj) = instance.as_object() {
                        let known = map.get("properties").and_then(Value::as_object);
                        for (name, v) in obj {
                            if known.is_some_and(|k| k.contains_key(name)) {
                                continue;
                            }
                            match arg {
                                Value::Bool(false) => {
                                    return Err(format!(
                                        "{at}: property {name} is not in the spec"
                                    ));
                                }
                                Value::Bool(true) => {}
                                sub => self.validate(sub, v, &format!("{at}.{name}"))?,
                            }
                        }
                    }
                }
                "items" => {
                    if let Some(items) = instance.as_array() {
                        for (i, v) in items.iter().enumerate() {
                            self.validate(arg, v, &format!("{at}[{i}]"))?;
                        }
                    }
                }
                "minItems" | "maxItems" => {
                    if let Some(items) = instance.as_array() {
                        let n = arg.as_u64().ok_or("bad item count")? as usize;
                        let ok = if key == "minItems" {
                            items.len() >= n
                        } else {
                            items.len() <= n
                        };
                        if !ok {
                            return Err(format!("{at}: {} items violates {key} {n}", items.len()));
                        }
                    }
                }
                "minimum" | "maximum" | "exclusiveMinimum" | "exclusiveMaximum" => {
                    if let Some(x) = instance.as_f64() {
                        let bound = arg.as_f64().ok_or("bad bound")?;
                        let ok = match key.as_str() {
                            "minimum" => x >= bound,
                            "maximum" => x <= bound,
                            "exclusiveMinimum" => x > bound,
                            _ => x < bound,
                        };
                        if !ok {
                            return Err(format!("{at}: {x} violates {key} {bound}"));
                        }
                    }
                }
                "oneOf" | "anyOf" => {
                    let subs = arg.as_array().ok_or("bad `oneOf`/`anyOf`")?;
                    let matching = subs
                        .iter()
                        .filter(|s| self.validate(s, instance, at).is_ok())
                        .count();
                    let ok = if key == "oneOf" {
                        matching == 1
                    } else {
                        matching >= 1
                    };
                    if !ok {
                        return Err(format!("{at}: {matching} of the {key} schemas match"));
                    }
                }
                other => return Err(format!("{at}: unsupported schema keyword `{other}`")),
            }
        }
        Ok(())
    }
}

fn has_type(v: &Value, t: &str) -> bool {
    match t {
        "null" => v.is_null(),
        "boolean" => v.is_boolean(),
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64() || v.as_f64().is_some_and(|x| x.fract() == 0.0),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn spec() -> Spec {
        Spec::parse(
            r##"
components:
  schemas:
    P:
      type: object
      additionalProperties: false
      required: [a]
      properties:
        a: {type: integer, minimum: 0}
        b: {type: [number, 'null']}
        c: {type: array, items: {type: string}, minItems: 1, maxItems: 2}
        d: {enum: [x, y]}
        e: {oneOf: [{const: 1}, {type: string}]}
    Q:
      unknownKeyword: 3
"##,
        )
        .unwrap()
    }

    fn check(instance: Value) -> Result<(), String> {
        let s = spec();
        let schema = json!({"$ref": "#/components/schemas/P"});
        s.validate(&schema, &instance, "$")
    }

    #[test]
    fn the_checker_accepts_what_it_should() {
        for ok in [
            json!({"a": 0}),
            json!({"a": 3, "b": null}),
            json!({"a": 3, "b": 1.5, "c": ["p"], "d": "y", "e": 1}),
            json!({"a": 3, "e": "s"}),
        ] {
            assert_eq!(check(ok.clone()), Ok(()), "{ok}");
        }
    }

    #[test]
    fn the_checker_refuses_what_it_should() {
        for bad in [
            json!({}),
            json!({"a": -1}),
            json!({"a": 1.5}),
            json!({"a": 1, "z": 0}),
            json!({"a": 1, "b": "s"}),
            json!({"a": 1, "c": []}),
            json!({"a": 1, "c": ["1", "2", "3"]}),
            json!({"a": 1, "c": [1]}),
            json!({"a": 1, "d": "z"}),
            json!({"a": 1, "e": 2}),
            json!([1]),
        ] {
            assert!(check(bad.clone()).is_err(), "{bad}");
        }
        let s = spec();
        let q = json!({"$ref": "#/components/schemas/Q"});
        assert!(s.validate(&q, &json!(1), "$").is_err());
        let dangling = json!({"$ref": "#/components/schemas/Nope"});
        assert!(s.validate(&dangling, &json!(1), "$").is_err());
    }
}
