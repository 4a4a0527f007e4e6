//! `GET /openapi.json`: the OpenAPI 3.1 document of the service.
//!
//! Written here, beside the routes, and checked against them: tests/openapi.rs asserts
//! that its paths and methods are exactly [`crate::ROUTES`], that every listed route
//! answers (no 404 or 405) and that the document passes `openapi-spec-validator`. The
//! state schema is the one `GET /v1/schema` serves: the served scenario's
//! ([`document_for`]; [`document`] is the block world's).

use serde_json::{Value, json};
use step_scenario::Scenario;

fn error_response(description: &str) -> Value {
    json!({
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}
    })
}

fn json_ok(description: &str, schema: Value) -> Value {
    json!({
        "description": description,
        "content": {"application/json": {"schema": schema}}
    })
}

/// The state's JSON Schema with its `$defs` moved among the components (a `$ref` inside
/// a component resolves against the whole document), and the component schemas.
fn state_components(schema: Value) -> serde_json::Map<String, Value> {
    fn rewrite(v: &mut Value) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get_mut("$ref")
                    && let Some(name) = r.strip_prefix("#/$defs/")
                {
                    *r = format!("#/components/schemas/{name}");
                }
                m.values_mut().for_each(rewrite);
            }
            Value::Array(a) => a.iter_mut().for_each(rewrite),
            _ => {}
        }
    }
    let mut state = schema;
    let mut out = serde_json::Map::new();
    if let Some(Value::Object(defs)) = state.as_object_mut().and_then(|o| o.remove("$defs")) {
        for (name, mut def) in defs {
            rewrite(&mut def);
            out.insert(name, def);
        }
    }
    rewrite(&mut state);
    out.insert("State".into(), state);
    out
}

/// The document of the block world's service.
pub fn document() -> Value {
    document_for(&step_scenario::Blocks::without_tasks())
}

/// The document of a service of `scenario`: its state schema, its step texts.
pub fn document_for<S: Scenario>(scenario: &S) -> Value {
    let step_form = match scenario.idle_step() {
        Some(idle) => format!(
            "the steps so far, in the scenario's step texts (`{}`; see GET /v1/options)",
            scenario.step_text(&idle)
        ),
        None => "the steps so far, in the scenario's step texts (see GET /v1/options)".to_string(),
    };
    let errors = |codes: &[(&str, &str)]| -> Value {
        let mut m = serde_json::Map::new();
        for (code, what) in codes {
            m.insert((*code).to_string(), error_response(what));
        }
        m.insert(
            "401".into(),
            error_response("a token is required and missing or wrong"),
        );
        Value::Object(m)
    };
    let with = |mut base: Value, extra: Value| -> Value {
        if let (Some(b), Some(e)) = (base.as_object_mut(), extra.as_object()) {
            for (k, v) in e {
                b.insert(k.clone(), v.clone());
            }
        }
        base
    };
    let plan_errors = errors(&[
        ("400", "a bad request: the message names the field"),
        ("404", "no such dataset instance"),
        (
            "413",
            "the body, the image or the step list is over its cap",
        ),
        (
            "415",
            "the body is neither application/json nor multipart/form-data",
        ),
        (
            "503",
            "busy (the concurrent-plan limit) or shutting down; see Retry-After",
        ),
        ("504", "the plan took longer than the server's timeout"),
    ]);
    let mut plan_responses = with(
        json!({
            "200": {
                "description": "the plan: exactly the JSON of `step plan --json`; with `stream=true`, server-sent events `task_estimated`, `state_estimated`, `rollout`, `step` (each step as soon as it is final), then `done` (data: the same JSON) or `error` (data: an Error)",
                "content": {
                    "application/json": {"schema": {"$ref": "#/components/schemas/PlanResponse"}},
                    "text/event-stream": {"schema": {"type": "string"}}
                }
            }
        }),
        plan_errors,
    );
    let multipart = json!({"schema": {"type": "object", "description": "the fields of PlanRequest as text parts; the image as a file part `image`, the steps as text (one per line)", "properties": {
        "image": {"type": "string", "contentMediaType": "image/png"},
        "steps": {"type": "string"}, "instance": {"type": "string"}, "completion": {"type": "integer"},
        "method": {"type": "string"}, "model": {"type": "string"}, "rollouts": {"type": "integer"},
        "schedule": {"type": "string"}, "propagation": {"type": "string"}, "state_text": {"type": "string"}, "state_estimation": {"type": "string"}, "seed": {"type": "integer"}
    }}});
    if let Some(o) = plan_responses.as_object_mut() {
        o.insert(
            "503".into(),
            json!({
                "description": "busy (the concurrent-plan limit) or shutting down",
                "headers": {"Retry-After": {"description": "seconds", "schema": {"type": "integer"}}},
                "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}
            }),
        );
    }
    let mut doc = json!({
        "openapi": "3.1.0",
        "info": {
            "title": "STEP service",
            "version": env!("CARGO_PKG_VERSION"),
            "description": format!("STEP (State-aware Task Estimation and Planning) for a robot cell: plan a hand-over from the steps so far and one workstation image. Scenario `{}`. Run offline with `step serve --model sim --scenes DS`.", scenario.name()),
            "license": {"name": "MIT OR Apache-2.0", "identifier": "MIT OR Apache-2.0"}
        },
        "servers": [{"url": "http://127.0.0.1:8780"}],
        "security": [{}, {"bearer": []}],
        "paths": {
            "/": {"get": {
                "operationId": "page", "summary": "The operator page",
                "responses": with(json!({"200": {"description": "HTML", "content": {"text/html": {"schema": {"type": "string"}}}}}), errors(&[]))
            }},
            "/healthz": {"get": {
                "operationId": "health", "summary": "Liveness (no token needed)", "security": [{}],
                "responses": {"200": json_ok("ok or draining", json!({"type": "object", "properties": {"status": {"type": "string", "enum": ["ok", "draining"]}, "plans_in_flight": {"type": "integer"}}, "required": ["status", "plans_in_flight"]}))}
            }},
            "/metrics": {"get": {
                "operationId": "metrics", "summary": "Prometheus text format: requests, latency, plans, model calls, tokens, cost, errors",
                "responses": with(json!({"200": {"description": "metrics", "content": {"text/plain": {"schema": {"type": "string"}}}}}), errors(&[]))
            }},
            "/openapi.json": {"get": {
                "operationId": "openapi", "summary": "This document",
                "responses": with(json!({"200": json_ok("OpenAPI 3.1", json!({"type": "object"}))}), errors(&[]))
            }},
            "/v1/tasks": {"get": {
                "operationId": "tasks", "summary": "The tasks, as `step domain tasks --json`",
                "responses": with(json!({"200": json_ok("tasks", json!({"type": "array", "items": {"$ref": "#/components/schemas/Task"}}))}), errors(&[]))
            }},
            "/v1/schema": {"get": {
                "operationId": "schema", "summary": "The JSON Schema of a state (OpenAI strict form)",
                "responses": with(json!({"200": json_ok("JSON Schema", json!({"type": "object"}))}), errors(&[]))
            }},
            "/v1/options": {"get": {
                "operationId": "options", "summary": "Methods, models, schedules, modes and limits a request may use",
                "responses": with(json!({"200": json_ok("options", json!({"$ref": "#/components/schemas/Options"}))}), errors(&[]))
            }},
            "/v1/instances": {"get": {
                "operationId": "instances", "summary": "The served dataset's evaluated instances",
                "responses": with(json!({"200": json_ok("instances", json!({"type": "array", "items": {"type": "object", "properties": {"id": {"type": "string"}, "operator": {"type": "string"}, "steps": {"type": "integer"}}, "required": ["id", "operator", "steps"]}}))}), errors(&[("404", "no dataset is served")]))
            }},
            "/v1/instances/{id}": {"get": {
                "operationId": "instance", "summary": "One instance's hand-over at a completion: its steps so far and its image",
                "parameters": [
                    {"name": "id", "in": "path", "required": true, "schema": {"type": "string"}},
                    {"name": "completion", "in": "query", "required": false, "schema": {"type": "integer", "minimum": 1, "maximum": 99, "default": 50}}
                ],
                "responses": with(json!({"200": json_ok("a hand-over", json!({"$ref": "#/components/schemas/InstanceHandOver"}))}), errors(&[("400", "a bad completion"), ("404", "no dataset, or no such instance")]))
            }},
            "/v1/plan": {
                "post": {
                    "operationId": "plan", "summary": "Plan one hand-over",
                    "parameters": [{"name": "stream", "in": "query", "required": false, "schema": {"type": "boolean", "default": false}, "description": "server-sent events as the plan forms"}],
                    "requestBody": {"required": true, "content": {
                        "application/json": {"schema": {"$ref": "#/components/schemas/PlanRequest"}},
                        "multipart/form-data": multipart
                    }},
                    "responses": plan_responses
                },
                "options": {
                    "operationId": "planPreflight", "summary": "CORS preflight (only with --cors ORIGIN)", "security": [{}],
                    "responses": {"204": {"description": "allowed"}, "403": error_response("CORS is not enabled")}
                }
            },
            "/v1/render": {"post": {
                "operationId": "render", "summary": "The camera's view of a state",
                "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "properties": {"state": {"$ref": "#/components/schemas/State"}, "width": {"type": "integer", "default": 320}, "height": {"type": "integer", "default": 240}}, "required": ["state"], "additionalProperties": false}}}},
                "responses": with(json!({"200": {"description": "PNG", "content": {"image/png": {"schema": {"type": "string", "contentMediaType": "image/png"}}}}}), errors(&[("400", "not a legal state"), ("413", "the body is over the cap")]))
            }}
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer", "description": "required on every route but /healthz when the server was started with --token"}},
            "schemas": {
                "Error": {"type": "object", "properties": {"error": {"type": "object", "properties": {"status": {"type": "integer"}, "code": {"type": "string"}, "message": {"type": "string"}}, "required": ["status", "code", "message"]}}, "required": ["error"]},
                "Task": {"type": "object", "properties": {"name": {"type": "string"}, "description": {"type": "string"}, "goal": {"$ref": "#/components/schemas/State"}}, "required": ["name", "description", "goal"]},
                "Options": {"type": "object", "properties": {
                    "scenario": {"type": "object", "description": "the served scenario", "properties": {
                        "name": {"type": "string"},
                        "renderer": {"type": "string"},
                        "arms": {"type": "array", "items": {"type": "string"}},
                        "objects": {"type": "array", "items": {"type": "string"}},
                        "tasks": {"type": "array", "items": {"type": "string"}},
                        "step_example": {"type": ["string", "null"]}
                    }, "required": ["name", "renderer", "arms", "objects", "tasks", "step_example"]},
                    "methods": {"type": "array", "items": {"type": "string"}},
                    "models": {"type": "array", "items": {"type": "string"}},
                    "default_model": {"type": "string"},
                    "simulated_profiles": {"type": "array", "items": {"type": "string"}},
                    "schedules": {"type": "array", "items": {"type": "string"}},
                    "propagations": {"type": "array", "items": {"type": "string"}},
                    "state_texts": {"type": "array", "items": {"type": "string"}},
                    "state_estimations": {"type": "array", "items": {"type": "string"}},
                    "dataset": {"type": ["string", "null"]},
                    "sim_latency": {"type": ["number", "null"]},
                    "limits": {"type": "object"}
                }, "required": ["scenario", "methods", "models", "default_model", "schedules", "propagations", "state_texts", "state_estimations", "limits"]},
                "InstanceHandOver": {"type": "object", "properties": {"id": {"type": "string"}, "completion": {"type": "integer"}, "k": {"type": "integer"}, "n": {"type": "integer"}, "steps": {"type": "array", "items": {"type": "string"}}, "image_png_base64": {"type": "string", "contentEncoding": "base64"}}, "required": ["id", "completion", "k", "n", "steps", "image_png_base64"]},
                "PlanRequest": {
                    "type": "object", "additionalProperties": false,
                    "description": "a hand-over: `steps` and `image_png_base64`, or a dataset `instance` (and `completion`); the method, the model and the options of `step plan`",
                    "properties": {
                        "steps": {"description": step_form, "oneOf": [{"type": "array", "items": {"type": "string"}}, {"type": "string", "description": "one step per line"}]},
                        "image_png_base64": {"type": "string", "contentEncoding": "base64", "description": "the workstation image (PNG)"},
                        "instance": {"type": "string"},
                        "completion": {"type": "integer", "minimum": 1, "maximum": 99, "default": 50},
                        "method": {"type": "string", "default": "step", "description": "see GET /v1/options"},
                        "model": {"type": "string", "description": "sim, oracle or a profile (default: the server's --model)"},
                        "rollouts": {"type": "integer", "minimum": 1, "maximum": 20, "default": 3},
                        "schedule": {"type": "string", "default": "concurrent"},
                        "propagation": {"type": "string", "default": "two-step"},
                        "state_text": {"type": "string", "default": "json"},
                        "state_estimation": {"type": "string", "default": "chain"},
                        "seed": {"type": "integer", "minimum": 0, "default": 0}
                    }
                },
                "PlanResponse": {
                    "type": "object",
                    "properties": {
                        "result": {"type": "object", "description": "the PlanResult: method, task, state, steps, states, params, flags, d_t, rollouts, failures, options, label", "properties": {
                            "method": {"type": "string"},
                            "task": {"type": ["string", "null"]},
                            "state": {"oneOf": [{"$ref": "#/components/schemas/State"}, {"type": "null"}]},
                            "steps": {"type": "array", "items": {"type": "string"}},
                            "states": {"type": "array", "items": {"$ref": "#/components/schemas/State"}},
                            "params": {"type": "array", "items": {"description": "the step's assistance parameters as the scenario writes them (the block world: an object per arm; a PDDL scenario: the ground action per arm), null when none", "type": ["object", "array", "null"]}},
                            "flags": {"type": "array", "items": {"type": "integer"}},
                            "d_t": {"type": "array", "items": {"type": "integer"}},
                            "rollouts": {"type": "array", "items": {"type": "object"}},
                            "failures": {"type": "array", "items": {"type": "object"}},
                            "options": {"type": "object", "additionalProperties": {"type": "string"}},
                            "label": {"type": "string"}
                        }, "required": ["method", "steps", "states", "params", "flags", "d_t", "rollouts", "failures", "options", "label"]},
                        "calls": {"type": "object", "properties": {
                            "calls": {"type": "integer"}, "cache_hits": {"type": "integer"}, "errors": {"type": "integer"},
                            "tokens_in": {"type": "integer"}, "tokens_out": {"type": "integer"}, "cost_usd": {"type": "number"},
                            "critical_path_ms": {"type": "integer"}, "total_latency_ms": {"type": "integer"}
                        }},
                        "wall_ms": {"type": "integer"}
                    },
                    "required": ["result", "calls", "wall_ms"]
                }
            }
        }
    });
    if let Some(schemas) = doc
        .pointer_mut("/components/schemas")
        .and_then(Value::as_object_mut)
    {
        schemas.extend(state_components(scenario.state_schema()));
    }
    doc
}
