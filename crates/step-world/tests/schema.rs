//! The state's JSON Schema: its exact form (snapshot), OpenAI strict-mode rules, and that it
//! accepts real states and rejects broken ones (checked with a JSON-Schema validator).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use step_world::TaskSet;
use step_world::schema::state_schema;
use step_world::task::flat_start;

#[test]
fn schema_snapshot() {
    insta::assert_json_snapshot!("state_schema", state_schema());
}

/// OpenAI strict structured outputs: every object lists all its properties as required and
/// forbids others; no keywords strict mode rejects.
fn check_strict(v: &Value, path: &str) {
    match v {
        Value::Object(m) => {
            for bad in [
                "format",
                "default",
                "$schema",
                "oneOf",
                "const",
                "minLength",
                "pattern",
            ] {
                assert!(
                    !m.contains_key(bad),
                    "{path}: `{bad}` is not allowed in strict mode"
                );
            }
            if m.get("type") == Some(&Value::from("object")) {
                let props = m["properties"].as_object().expect("properties");
                let req: Vec<&str> = m["required"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_str().unwrap())
                    .collect();
                let mut keys: Vec<&str> = props.keys().map(String::as_str).collect();
                let mut req_sorted = req.clone();
                keys.sort();
                req_sorted.sort();
                assert_eq!(keys, req_sorted, "{path}: every property must be required");
                assert_eq!(m["additionalProperties"], Value::Bool(false), "{path}");
            }
            for (k, x) in m {
                check_strict(x, &format!("{path}/{k}"));
            }
        }
        Value::Array(a) => a.iter().for_each(|x| check_strict(x, path)),
        _ => {}
    }
}

#[test]
fn schema_follows_openai_strict_rules() {
    check_strict(&state_schema(), "#");
}

#[test]
fn real_states_validate_and_broken_ones_do_not() {
    let schema = state_schema();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let set = TaskSet::builtin().unwrap();
    let mut states: Vec<Value> = set
        .tasks
        .iter()
        .map(|t| serde_json::to_value(t.goal).unwrap())
        .collect();
    states.push(serde_json::to_value(flat_start()).unwrap());
    for s in &states {
        assert!(validator.is_valid(s), "{s}");
    }
    let mut missing = states[0].clone();
    missing.as_object_mut().unwrap().remove("block 3");
    let mut extra = states[0].clone();
    extra["block 6"] = extra["block 1"].clone();
    let mut bad_enum = states[0].clone();
    bad_enum["block 2"]["orientation"] = "upright".into();
    let mut bad_block = states[0].clone();
    bad_block["block 2"]["location"] = "block 7".into();
    let mut no_field = states[0].clone();
    no_field["block 4"]
        .as_object_mut()
        .unwrap()
        .remove("top_face");
    for broken in [missing, extra, bad_enum, bad_block, no_field] {
        assert!(!validator.is_valid(&broken), "{broken}");
    }
}
