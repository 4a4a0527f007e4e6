//! The JSON Schema of the state (SPEC §2.1), in the subset OpenAI's strict structured
//! outputs accept: every property required, `additionalProperties: false`, string enums,
//! no `format`, `default`, `$schema` or `oneOf`.

use serde_json::{Value, json};

use crate::block::{BlockId, Location, Orientation, SpecificLocation, TopFace};

fn texts<T: std::fmt::Display>(values: impl IntoIterator<Item = T>) -> Vec<String> {
    values.into_iter().map(|v| v.to_string()).collect()
}

/// The schema of one block's four attributes.
pub fn block_state_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "location": {
                "type": "string",
                "description": "table, block N (rests on block N), blocks N,M (spans two blocks), left gripper or right gripper",
                "enum": texts(Location::all()),
            },
            "orientation": {
                "type": "string",
                "description": "stand: long axis vertical; lie on face: largest face down; lie on side: long narrow face down; NA when held",
                "enum": texts(Orientation::ALL.iter()),
            },
            "top_face": {
                "type": "string",
                "description": "long side of the top face relative to the camera's image plane; NA when held",
                "enum": texts(TopFace::ALL.iter()),
            },
            "specific_location": {
                "type": "string",
                "description": "where on the block below: left, right or center; NA when not on a block",
                "enum": texts(SpecificLocation::ALL.iter()),
            },
        },
        "required": ["location", "orientation", "top_face", "specific_location"],
        "additionalProperties": false,
    })
}

/// The schema of the whole state: `"block 1"` … `"block 5"`, all required.
pub fn state_schema() -> Value {
    let mut props = serde_json::Map::new();
    for b in BlockId::ALL {
        props.insert(
            format!("block {b}"),
            json!({ "$ref": "#/$defs/block_state" }),
        );
    }
    let required: Vec<String> = BlockId::ALL.iter().map(|b| format!("block {b}")).collect();
    json!({
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false,
        "$defs": { "block_state": block_state_schema() },
    })
}
