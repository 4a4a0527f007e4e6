//! Natural-language texts generated from states: the change a step makes (for the
//! state-propagation examples and the simulated model) and one block's attributes (the
//! answer form of the per-block state question). [`read_change`] reads a change text
//! back, as a model reads its own description of a change in the second propagation
//! query.

use std::str::FromStr;

use step_world::{BlockId, BlockState, Location, Orientation, SpecificLocation, State, TopFace};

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

/// Where a block is, read back from the text [`describe_change`] writes for it.
fn read_where(text: &str) -> Option<BlockState> {
    let t = text.trim();
    if let Some(side) = t
        .strip_prefix("in the ")
        .and_then(|r| r.strip_suffix(" gripper"))
    {
        return Location::from_str(&format!("{side} gripper"))
            .ok()
            .and_then(|l| match l {
                Location::Gripper(s) => Some(BlockState::held(s)),
                _ => None,
            });
    }
    let rest = t.strip_prefix("on ")?;
    let mut parts = rest.split(", ");
    let place = parts.next()?;
    let orientation = match parts.next()? {
        "standing" => Orientation::Stand,
        "lying on its face" => Orientation::LieOnFace,
        "lying on its side" => Orientation::LieOnSide,
        _ => return None,
    };
    let top_face = TopFace::from_str(parts.next()?.strip_prefix("top face ")?).ok()?;
    if parts.next().is_some() {
        return None;
    }
    let (location, specific_location) = if place == "the table" {
        (Location::Table, SpecificLocation::Na)
    } else {
        let (loc, spot) = match place.split_once(" at its ") {
            Some((l, s)) => (l, SpecificLocation::from_str(s).ok()?),
            None => (place, SpecificLocation::Na),
        };
        (Location::from_str(loc).ok()?, spot)
    };
    Some(BlockState {
        location,
        orientation,
        top_face,
        specific_location,
    })
}

/// The blocks after the change `description` (a text of [`describe_change`]'s form)
/// makes to `before`; None if the text is not of that form. The arms are left as in
/// `before`.
pub fn read_change(before: &State, description: &str) -> Option<State> {
    let text = description.trim();
    let mut after = *before;
    if text == "No block changes; only the arms move." || text.ends_with("nothing changes.") {
        return Some(after);
    }
    let mut rest = text;
    let mut read = 0;
    while let Some(start) = rest.find("Block ") {
        let sentence = &rest[start + "Block ".len()..];
        let (number, tail) = sentence.split_once(" goes from ")?;
        let block = BlockId::from_str(number.trim()).ok()?;
        let (_, tail) = tail.split_once(" to ")?;
        let end = tail.find('.')?;
        *after.block_mut(block) = read_where(&tail[..end])?;
        read += 1;
        rest = &tail[end + 1..];
    }
    (read > 0).then_some(after)
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_world::{TaskSet, outcomes};

    #[test]
    fn every_change_on_a_build_reads_back() {
        let tasks = TaskSet::builtin().unwrap();
        for t in &tasks.tasks {
            let order = step_world::task::build_order(&t.goal).unwrap();
            let mut s = step_world::task::flat_start();
            for (step, _) in order {
                for (_, next) in outcomes(&s, &step) {
                    let text = describe_change(&s, &next);
                    assert_eq!(
                        read_change(&s, &text).map(|x| x.blocks),
                        Some(next.blocks),
                        "{text}"
                    );
                }
                s = outcomes(&s, &step)[0].1;
            }
            let same = describe_change(&s, &s);
            assert_eq!(read_change(&s, &same), Some(s));
        }
        let s = step_world::task::flat_start();
        assert_eq!(read_change(&s, "The blocks rearrange themselves."), None);
    }
}
