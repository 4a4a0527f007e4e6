//! The JSON Schema of a view's state, in the subset OpenAI's strict structured outputs
//! accept (like `step_world::schema` for the block world): every property required,
//! `additionalProperties: false`, string `enum`s, one `$defs` entry per visible class, no
//! `format`, `default`, `$schema` or `oneOf`.
//!
//! The properties are the view's visible keys ([`StateView::keys`]); an object's
//! attributes are strings whose `enum` is every value the attribute can show
//! ([`StateView::attribute_values`]). The schema is a shape, not the rules: a value
//! allowed by its `enum` may still be illegal together with the others (a block on
//! itself), which reading the state back through the view refuses.

use serde_json::{Map, Value, json};

use crate::error::PddlError;
use crate::view::StateView;
use crate::world::World;

/// A JSON pointer's escaping of one reference token (RFC 6901).
fn pointer_token(s: &str) -> String {
    s.replace('~', "~0").replace('/', "~1")
}

/// The strict schema of one class's attributes.
pub fn class_schema(world: &World, view: &StateView, class: usize) -> Result<Value, PddlError> {
    let c = view.classes.get(class).ok_or_else(|| PddlError::BadState {
        field: format!("class {class}"),
        message: "no such class".into(),
    })?;
    let mut props = Map::new();
    for a in &c.attributes {
        props.insert(
            a.clone(),
            json!({
                "type": "string",
                "enum": view.attribute_values(world, class, a)?,
            }),
        );
    }
    Ok(json!({
        "type": "object",
        "properties": props,
        "required": c.attributes,
        "additionalProperties": false,
    }))
}

/// The strict schema of a whole state as the model reads and writes it: one required
/// property per visible object.
pub fn state_schema(world: &World, view: &StateView) -> Result<Value, PddlError> {
    let mut defs = Map::new();
    let mut props = Map::new();
    let mut required = Vec::new();
    for (ci, c) in view.classes.iter().enumerate() {
        if c.hidden {
            continue;
        }
        defs.insert(c.name.clone(), class_schema(world, view, ci)?);
    }
    for slot in &view.slots {
        let Some(c) = view.classes.get(slot.class) else {
            continue;
        };
        if c.hidden {
            continue;
        }
        props.insert(
            slot.key.clone(),
            json!({ "$ref": format!("#/$defs/{}", pointer_token(&c.name)) }),
        );
        required.push(slot.key.clone());
    }
    Ok(json!({
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false,
        "$defs": defs,
    }))
}
