//! Natural-language texts generated from states: the change a step makes (for the
//! state-propagation examples and the simulated model) and one block's attributes (the
//! answer form of the per-block state question).

use step_world::{BlockId, BlockState, Location, Orientation, SpecificLocation, State};

/// One block's four attributes in the four-line form the block question asks for.
pub fn block_lines(bs: &BlockState) -> String {
    format!(
        "location: {}\norientation: {}\ntop_face: {}\nspecific_location: {}",
        bs.location, bs.orientation, bs.top_face, bs.specific_location
    )
}

fn where_text(bs: &BlockState) -> String {
    match bs.location {
        Location::Gripper(side) => format!("in the {side} gripper"),
        Location::Table => format!(
            "on the table, {}, top face {}",
            orientation_text(bs.orientation),
            bs.top_face
        ),
        loc @ Location::On(_) => {
            let spot = match bs.specific_location {
                SpecificLocation::Na => String::new(),
                s => format!(" at its {s}"),
            };
            format!(
                "on {loc}{spot}, {}, top face {}",
                orientation_text(bs.orientation),
                bs.top_face
            )
        }
    }
}

fn orientation_text(o: Orientation) -> &'static str {
    match o {
        Orientation::Stand => "standing",
        Orientation::LieOnFace => "lying on its face",
        Orientation::LieOnSide => "lying on its side",
        Orientation::Na => "held",
    }
}

/// What changes between two states, one sentence per block that changed.
pub fn describe_change(before: &State, after: &State) -> String {
    let mut out = Vec::new();
    for b in BlockId::ALL {
        let (x, y) = (before.block(b), after.block(b));
        if x != y {
            out.push(format!(
                "Block {b} goes from {} to {}.",
                where_text(x),
                where_text(y)
            ));
        }
    }
    if out.is_empty() {
        "No block changes; only the arms move.".to_string()
    } else {
        out.join(" ")
    }
}
