//! JSON Schemas that Foxglove and Lichtblick can read, and the JSON they describe.
//!
//! Their schema reader (for message paths, plots and autocompletion) takes a narrow subset of
//! JSON Schema: every definition inline (no `$ref`), every property with one `type` (no type
//! arrays such as `["integer", "null"]`), and `oneOf` only for numeric constants. A schema it
//! cannot read makes it refuse the whole channel. So the schemas of the recordings and the live
//! view are schemars' draft-07 output with definitions inlined, then rewritten:
//! - `type: [T, "null"]` becomes `type: T`, and the JSON leaves absent what is None
//!   ([`strip_nulls`]; schemars does not list `Option` fields as required);
//! - an enum of strings (`oneOf` of string constants) becomes `{"type": "string", "enum": [...]}`;
//! - an enum with data (`oneOf` of objects, externally tagged) becomes one object with every
//!   variant as an optional property; its unit variants are written as `{"<variant>": {}}`
//!   ([`unit_variants_as_objects`]).
//!
//! The result still validates the JSON it describes (the recording tests check every message
//! with Python's `jsonschema`).

use schemars::generate::SchemaSettings;
use schemars::JsonSchema;
use serde_json::{Map, Value};

/// The viewer-readable JSON Schema of `T`, as bytes.
pub fn schema_of<T: JsonSchema>() -> Vec<u8> {
    let settings = SchemaSettings::draft07().with(|s| s.inline_subschemas = true);
    let schema = settings.into_generator().into_root_schema_for::<T>();
    let mut value = serde_json::to_value(&schema).unwrap_or(Value::Null);
    simplify(&mut value);
    serde_json::to_vec(&value).unwrap_or_default()
}

/// The JSON Schema of every message and request of the protocol, by its type's name, in the
/// order `docs/protocol.md` lists them: what `pantograph schema` prints, and (for the streams)
/// what recordings carry.
pub fn every_message() -> Vec<(&'static str, Vec<u8>)> {
    use panto_protocol::*;
    fn named<M: Message + JsonSchema>() -> (&'static str, Vec<u8>) {
        (M::NAME, schema_of::<M>())
    }
    vec![
        named::<Sensors>(),
        named::<Truth>(),
        named::<Command>(),
        named::<Estimate>(),
        named::<ControllerEvent>(),
        named::<TrajectoryRequest>(),
        named::<PathRequest>(),
        named::<Ack>(),
        named::<ConfigRequest>(),
        named::<ConfigReply>(),
        named::<ControllerStatus>(),
        named::<ResetRequest>(),
        named::<NodeStats>(),
        named::<AgentLaunch>(),
        named::<AgentStop>(),
        named::<AgentReply>(),
        named::<LogsRequest>(),
        named::<LogsReply>(),
    ]
}

/// The string constants of an enum alternative: `{"const": "a"}` or `{"enum": ["a", "b"]}`.
fn string_values(alternative: &Value) -> Option<Vec<Value>> {
    if let Some(c) = alternative.get("const").filter(|c| c.is_string()) {
        return Some(vec![c.clone()]);
    }
    let values = alternative.get("enum")?.as_array()?;
    values.iter().all(Value::is_string).then(|| values.clone())
}

fn is_null_type(alternative: &Value) -> bool {
    alternative.get("type").and_then(Value::as_str) == Some("null")
}

/// Rewrites one schema node (and everything under it) into the subset viewers read.
fn simplify(node: &mut Value) {
    let Some(object) = node.as_object_mut() else {
        if let Some(items) = node.as_array_mut() {
            items.iter_mut().for_each(simplify);
        }
        return;
    };
    if let Some(Value::Array(types)) = object.get("type") {
        let kept: Vec<Value> = types
            .iter()
            .filter(|t| t.as_str() != Some("null"))
            .cloned()
            .collect();
        if let [only] = kept.as_slice() {
            object.insert("type".into(), only.clone());
        }
    }
    // Until none is left: an `Option` of an enum is an `anyOf` holding a `oneOf`.
    while let Some(Value::Array(alternatives)) =
        object.remove("oneOf").or_else(|| object.remove("anyOf"))
    {
        let alternatives: Vec<Value> = alternatives
            .into_iter()
            .filter(|a| !is_null_type(a))
            .collect();
        let merged = match alternatives.as_slice() {
            [only] => only.clone(),
            _ => match alternatives
                .iter()
                .map(string_values)
                .collect::<Option<Vec<_>>>()
            {
                Some(values) => {
                    let values: Vec<Value> = values.into_iter().flatten().collect();
                    serde_json::json!({"type": "string", "enum": values})
                }
                None => one_object(&alternatives),
            },
        };
        if let Value::Object(m) = merged {
            for (k, v) in m {
                object.entry(k).or_insert(v);
            }
        }
    }
    for value in object.values_mut() {
        simplify(value);
    }
}

/// An externally tagged enum as one object: every variant an optional property; a unit
/// variant an empty object.
fn one_object(alternatives: &[Value]) -> Value {
    let mut properties = Map::new();
    for alternative in alternatives {
        if let Some(values) = string_values(alternative) {
            for v in values.iter().filter_map(Value::as_str) {
                properties.insert(
                    v.to_string(),
                    serde_json::json!({"type": "object", "properties": {}}),
                );
            }
        } else if let Some(Value::Object(p)) = alternative.get("properties") {
            for (k, v) in p {
                properties.insert(k.clone(), v.clone());
            }
        }
    }
    serde_json::json!({"type": "object", "properties": properties})
}

/// Removes every object member whose value is null (an `Option` that is None), everywhere.
pub fn strip_nulls(value: &mut Value) {
    match value {
        Value::Object(m) => {
            m.retain(|_, v| !v.is_null());
            m.values_mut().for_each(strip_nulls);
        }
        Value::Array(items) => items.iter_mut().for_each(strip_nulls),
        _ => {}
    }
}

/// Writes a unit variant found at `path` (object keys from the root), e.g. a trajectory
/// `"stop"`, as `{"stop": {}}`, the form [`schema_of`] describes.
pub fn unit_variants_as_objects(value: &mut Value, path: &[&str]) {
    let mut at = value;
    for key in path {
        match at.get_mut(*key) {
            Some(next) => at = next,
            None => return,
        }
    }
    if let Value::String(s) = at {
        let mut m = Map::new();
        m.insert(std::mem::take(s), Value::Object(Map::new()));
        *at = Value::Object(m);
    }
}

/// The viewer-readable JSON of a message: nulls left out, and the unit variants at `paths`
/// as objects.
pub fn viewer_json(value: &mut Value, paths: &[&[&str]]) -> Vec<u8> {
    strip_nulls(value);
    for path in paths {
        unit_variants_as_objects(value, path);
    }
    serde_json::to_vec(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every message the protocol document shows has a schema, under the same name, whose
    /// properties are the example's fields.
    #[test]
    fn every_message_has_a_schema_naming_its_fields() {
        let schemas = every_message();
        let examples = panto_protocol::golden::examples();
        let names: Vec<&str> = schemas.iter().map(|(n, _)| *n).collect();
        let documented: Vec<&str> = examples.iter().map(|e| e.name).collect();
        assert_eq!(names, documented);
        for ((name, schema), example) in schemas.iter().zip(&examples) {
            let schema: Value = serde_json::from_slice(schema).unwrap();
            let json: Value = serde_json::from_str(&example.json).unwrap();
            let mut properties: Vec<&String> =
                schema["properties"].as_object().unwrap().keys().collect();
            let mut fields: Vec<&String> = json.as_object().unwrap().keys().collect();
            properties.sort();
            fields.sort();
            assert_eq!(properties, fields, "{name}");
        }
    }
    use panto_protocol::{
        CircleParams, Command, ControllerChange, ControllerEvent, ControllerStatus, Header,
        Measurement, MotionState, TrajectoryCommand,
    };

    /// The subset Lichtblick's reader takes (packages/mcap-support/src/parseJsonSchema.ts):
    /// every property has one string `type`, no `$ref`, `oneOf` only of numeric constants.
    fn assert_viewer_readable(schema: &Value, path: &str) {
        let object = schema
            .as_object()
            .unwrap_or_else(|| panic!("{path}: not an object"));
        assert!(!object.contains_key("$ref"), "{path}: $ref");
        assert!(!object.contains_key("anyOf"), "{path}: anyOf");
        assert!(!object.contains_key("oneOf"), "{path}: oneOf");
        let t = object
            .get("type")
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("{path}: no single type in {schema}"));
        if t == "object" {
            for (k, v) in object
                .get("properties")
                .and_then(Value::as_object)
                .into_iter()
                .flatten()
            {
                assert_viewer_readable(v, &format!("{path}.{k}"));
            }
        }
        if t == "array" {
            assert_viewer_readable(&object["items"], &format!("{path}[]"));
        }
    }

    fn schema<T: JsonSchema>() -> Value {
        serde_json::from_slice(&schema_of::<T>()).unwrap()
    }

    #[test]
    fn the_streams_schemas_are_in_the_subset_viewers_read() {
        assert_viewer_readable(&schema::<Command>(), "Command");
        assert_viewer_readable(&schema::<ControllerEvent>(), "ControllerEvent");
        assert_viewer_readable(&schema::<ControllerStatus>(), "ControllerStatus");
        let event = schema::<ControllerEvent>();
        let change = &event["properties"]["change"]["properties"];
        assert!(
            change["fresh"]["properties"]["kp_per_s2"].is_object(),
            "{event}"
        );
        assert!(
            change["trajectory"]["properties"]["stop"].is_object(),
            "{event}"
        );
        let motion = schema::<ControllerStatus>()["properties"]["motion"]["enum"].clone();
        for m in ["stopped", "holding", "moving", "done"] {
            assert!(motion.as_array().unwrap().contains(&m.into()), "{motion}");
        }
    }

    #[test]
    fn options_left_out_and_unit_variants_as_objects() {
        let c = Command {
            header: Header::new(1, 2),
            current_a: [0.0; 2],
            estimate_seq: None,
        };
        let mut v = serde_json::to_value(c).unwrap();
        let json: Value = serde_json::from_slice(&viewer_json(&mut v, &[])).unwrap();
        assert!(json.get("estimate_seq").is_none(), "{json}");
        let e = ControllerEvent {
            header: Header::new(0, 0),
            change: ControllerChange::Trajectory(TrajectoryCommand::Stop),
        };
        let mut v = serde_json::to_value(&e).unwrap();
        let json: Value =
            serde_json::from_slice(&viewer_json(&mut v, &[&["change", "trajectory"]])).unwrap();
        assert_eq!(
            json["change"]["trajectory"],
            serde_json::json!({"stop": {}})
        );
        // A circle stays as it is.
        let e = ControllerEvent {
            header: Header::new(0, 0),
            change: ControllerChange::Trajectory(TrajectoryCommand::Circle(CircleParams {
                center_m: [0.0; 2],
                radius_m: 1.0,
                period_s: 1.0,
                turns: 1.0,
                ramp_s: 0.0,
            })),
        };
        let mut v = serde_json::to_value(&e).unwrap();
        let json: Value =
            serde_json::from_slice(&viewer_json(&mut v, &[&["change", "trajectory"]])).unwrap();
        assert_eq!(json["change"]["trajectory"]["circle"]["radius_m"], 1.0);
        let _ = (Measurement::Task, MotionState::Done);
    }
}
