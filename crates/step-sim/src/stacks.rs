//! # Stacks: a generic renderer of labelled boxes stacked on a table
//!
//! The block world has its own camera ([`crate::render`]): planks in 3-D with poses. A
//! stacking domain written as data (the planning competitions' Blocksworld, a pallet
//! yard, a tower of discs) needs less: which boxes stand on the table, which stand on
//! which, and what each arm holds. This module draws exactly that, front on, in an image
//! of the block world's size (640×480 by default):
//!
//! * the table: a grey slab across the lower part of the image;
//! * the stacks: columns of square wooden boxes, bottom to top, side by side on the table
//!   in the order of their bottom boxes (the scenario's object order), each box with its
//!   label in the embedded font ([`crate::render`]'s DejaVu Sans Bold), as large as the box
//!   allows;
//! * the arms: grippers hanging from the top edge, spread evenly from left to right in the
//!   scenario's arm order, each with its held box between its jaws and, with two arms or
//!   more, its name beside it.
//!
//! The box size depends only on the number of boxes and the image size, never on the
//! state, so every image of a scenario shows boxes of one size, and a tower of all of them
//! fits under a held box. No clock, no randomness: the same scene gives the same bytes.
//!
//! ## From a view state to a scene: the `stacks` renderer object
//!
//! A scenario's manifest selects its renderer by name ([`Renderer::from_manifest`]):
//! `{"name": "blocks"}` is the block world's camera; `{"name": "stacks", ...}` is this
//! renderer, driven by five fields that say how to read the scenario's view JSON
//! (`{"block a": {"location": "block b"}, "block b": {"location": "table"}, ...}`):
//!
//! | field | meaning | Blocksworld |
//! | --- | --- | --- |
//! | `class` | the state view's class whose objects are the boxes; their JSON keys are the view's keys, their box labels the view's labels | `block` |
//! | `attribute` | the attribute that says where a box is | `location` |
//! | `table` | the value of a box standing on the table | `table` |
//! | `on` | the value of a box standing on another, `{}` standing for the support's label | `block {}` |
//! | `held` | the value of a held box; `{}` (if present) stands for the arm's name, compared without regard to case | `gripper` |
//!
//! With no `{}` in `held`, the scenario must have one arm (or none named: the gripper is
//! then drawn unnamed). Values are compared after trimming and without regard to case or
//! repeated spaces. Reading fails, with the key and the value, on a value none of the
//! three forms matches, a support that is no box (a missing support), two boxes on one,
//! an arm holding two boxes, an arm the scenario does not have, and a cycle (`a` on `b`
//! on `a`, or a box on itself). Keys of other classes (a hidden arm's mode) are ignored.

use ab_glyph::Font;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::render::{
    RenderError, RenderOptions, check_size, encode_png, fill_text, font, layout_text, paint,
};

/// The names [`Renderer::from_manifest`] knows.
pub const RENDERER_NAMES: [&str; 2] = ["blocks", "stacks"];

/// Why a scene could not be read or drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StacksError {
    /// The manifest's renderer object is wrong.
    #[error("{file}: field {field}: {message}")]
    Spec {
        /// The scenario file.
        file: String,
        /// The field (`renderer.name`, `renderer.on`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The state is not what the renderer reads.
    #[error("state: field {field}: {message}")]
    State {
        /// The key, or `key.attribute`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A cycle of supports.
    #[error("state: the boxes {} stand on each other in a cycle", .keys.join(" → "))]
    Cycle {
        /// The keys on the cycle, each standing on the next (the last on the first).
        keys: Vec<String>,
    },
    /// Drawing failed.
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// The `stacks` renderer object's fields (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StacksSpec {
    /// The view class whose objects are the boxes.
    pub class: String,
    /// The attribute that says where a box is.
    pub attribute: String,
    /// The value of a box on the table.
    pub table: String,
    /// The value of a box on another, `{}` for the support's label.
    pub on: String,
    /// The value of a held box, `{}` (optional) for the arm's name.
    pub held: String,
}

/// A renderer a scenario selects by name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Renderer {
    /// The block world's camera ([`crate::render`]); the state is the block world's JSON.
    Blocks,
    /// Labelled stacks on a table, read from the view JSON as the spec says.
    Stacks(StacksSpec),
}

impl Renderer {
    /// The renderer a scenario's `renderer` object names; `file` is the scenario file it
    /// came from, for errors (`scenario.json: field renderer.name: unknown renderer ...`).
    pub fn from_manifest(value: &Value, file: &str) -> Result<Renderer, StacksError> {
        let bad = |field: &str, message: String| StacksError::Spec {
            file: file.to_string(),
            field: format!("renderer{}{field}", if field.is_empty() { "" } else { "." }),
            message,
        };
        let obj = value
            .as_object()
            .ok_or_else(|| bad("", "expected an object with a `name`".into()))?;
        let name = obj
            .get("name")
            .and_then(Value::as_str)
            .ok_or_else(|| bad("name", "missing (expected a string)".into()))?;
        match name {
            "blocks" => {
                if let Some(extra) = obj.keys().find(|k| *k != "name") {
                    return Err(bad(extra, "not a field of the `blocks` renderer".into()));
                }
                Ok(Renderer::Blocks)
            }
            "stacks" => {
                const FIELDS: [&str; 6] = ["name", "class", "attribute", "table", "on", "held"];
                if let Some(extra) = obj.keys().find(|k| !FIELDS.contains(&k.as_str())) {
                    return Err(bad(extra, "not a field of the `stacks` renderer".into()));
                }
                let need = |field: &str| {
                    obj.get(field)
                        .and_then(Value::as_str)
                        .map(str::to_string)
                        .ok_or_else(|| bad(field, "missing (expected a string)".into()))
                };
                let spec = StacksSpec {
                    class: need("class")?,
                    attribute: need("attribute")?,
                    table: need("table")?,
                    on: need("on")?,
                    held: need("held")?,
                };
                if spec.on.matches("{}").count() != 1 {
                    return Err(bad(
                        "on",
                        format!("`{}` must hold `{{}}` once (the support's label)", spec.on),
                    ));
                }
                if spec.held.matches("{}").count() > 1 {
                    return Err(bad(
                        "held",
                        format!("`{}` may hold `{{}}` once at most", spec.held),
                    ));
                }
                Ok(Renderer::Stacks(spec))
            }
            other => Err(bad(
                "name",
                format!(
                    "unknown renderer `{other}` (known: {})",
                    RENDERER_NAMES.join(", ")
                ),
            )),
        }
    }

    /// The renderer a loaded scenario's manifest selects ([`step_pddl::Renderer`]: its
    /// name and its own fields); `file` is the manifest, for errors.
    pub fn for_scenario(r: &step_pddl::Renderer, file: &str) -> Result<Renderer, StacksError> {
        let mut obj = r.fields.clone();
        obj.insert("name".into(), Value::String(r.name.clone()));
        Renderer::from_manifest(&Value::Object(obj), file)
    }

    /// The renderer's name.
    pub fn name(&self) -> &'static str {
        match self {
            Renderer::Blocks => "blocks",
            Renderer::Stacks(_) => "stacks",
        }
    }

    /// Draw a state given in the scenario's view JSON (visible keys; hidden ones are
    /// ignored) as a PNG. `boxes` and `arms` come from the scenario's state view
    /// ([`ViewBoxes::of_view`]); the block world's renderer ignores them.
    pub fn render_png(
        &self,
        state: &Value,
        boxes: &ViewBoxes,
        opts: &RenderOptions,
    ) -> Result<Vec<u8>, StacksError> {
        Ok(encode_png(&self.render_rgba(state, boxes, opts)?)?)
    }

    /// [`Self::render_png`]'s pixels (a storyboard's panel).
    pub fn render_rgba(
        &self,
        state: &Value,
        boxes: &ViewBoxes,
        opts: &RenderOptions,
    ) -> Result<Pixmap, StacksError> {
        match self {
            Renderer::Blocks => {
                let s = step_world::State::from_json(&state.to_string()).map_err(|e| {
                    StacksError::State {
                        field: "-".into(),
                        message: e.to_string(),
                    }
                })?;
                s.validate().map_err(|e| StacksError::State {
                    field: "-".into(),
                    message: e.to_string(),
                })?;
                let layout = crate::geometry::canonical_layout(&s).map_err(RenderError::from)?;
                Ok(crate::render::render_rgba(&layout, s.arms, opts)?)
            }
            Renderer::Stacks(spec) => {
                let scene = scene_of(state, spec, boxes)?;
                Ok(render_stacks_rgba(&scene, opts)?)
            }
        }
    }
}

/// A box of the scenario: its key in the view JSON and its label.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Labelled {
    /// The view JSON key (`block a`).
    pub key: String,
    /// The label drawn on it (`a`).
    pub label: String,
}

/// What the adapter needs from a scenario's state view: its boxes in object order and its
/// arms' names in step order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ViewBoxes {
    /// The objects of the renderer's class.
    pub boxes: Vec<Labelled>,
    /// The arms' names.
    pub arms: Vec<String>,
}

impl ViewBoxes {
    /// The objects of class `class` of `view` and its arms.
    pub fn of_view(view: &step_pddl::StateView, class: &str) -> Result<ViewBoxes, StacksError> {
        let ci = view
            .classes
            .iter()
            .position(|c| c.name == class)
            .ok_or_else(|| StacksError::Spec {
                file: view.file.clone(),
                field: "renderer.class".into(),
                message: format!(
                    "`{class}` is no class of the state view (its classes: {})",
                    view.classes
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        Ok(ViewBoxes {
            boxes: view
                .slots
                .iter()
                .filter(|s| s.class == ci)
                .map(|s| Labelled {
                    key: s.key.clone(),
                    label: view.label(s.object),
                })
                .collect(),
            arms: view.arms.iter().map(|a| a.name.clone()).collect(),
        })
    }
}

/// An arm and what it holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArmHold {
    /// Its name (empty: unnamed).
    pub name: String,
    /// The label of the box it holds.
    pub holds: Option<String>,
}

/// What the renderer draws: a neutral description of a stacking scene.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StacksScene {
    /// The stacks on the table, left to right, each bottom → top, as box labels.
    pub stacks: Vec<Vec<String>>,
    /// The arms, left to right.
    pub arms: Vec<ArmHold>,
}

impl StacksScene {
    /// The number of boxes, stacked or held.
    pub fn box_count(&self) -> usize {
        self.stacks.iter().map(Vec::len).sum::<usize>()
            + self.arms.iter().filter(|a| a.holds.is_some()).count()
    }
}

fn norm(s: &str) -> String {
    s.split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .to_lowercase()
}

/// If `value` has the form `template` (one `{}`), the text in place of `{}`, both
/// compared as [`norm`] makes them.
fn capture(template: &str, value: &str) -> Option<String> {
    let t = norm(template);
    let (pre, post) = t.split_once("{}")?;
    let v = norm(value);
    let rest = v.strip_prefix(pre)?.strip_suffix(post)?.trim();
    (!rest.is_empty()).then(|| rest.to_string())
}

/// Where one box is.
enum Place {
    Table,
    On(usize),
    Held(usize),
}

/// Read a view state into a scene, as `spec` says (see the module docs).
pub fn scene_of(
    state: &Value,
    spec: &StacksSpec,
    view: &ViewBoxes,
) -> Result<StacksScene, StacksError> {
    let bad = |field: String, message: String| StacksError::State { field, message };
    let obj = state.as_object().ok_or_else(|| {
        bad(
            "-".into(),
            "expected a JSON object keyed by the objects".into(),
        )
    })?;
    let find = |key: &str| {
        obj.get(key).or_else(|| {
            let k = norm(key);
            obj.iter().find(|(x, _)| norm(x) == k).map(|(_, v)| v)
        })
    };
    let labels: Vec<String> = view.boxes.iter().map(|b| norm(&b.label)).collect();
    let arm_names: Vec<String> = if view.arms.is_empty() {
        vec![String::new()]
    } else {
        view.arms.clone()
    };
    let held_named = spec.held.contains("{}");
    if !held_named && arm_names.len() > 1 {
        return Err(bad(
            "renderer.held".into(),
            format!(
                "`{}` names no arm but the scenario has {} arms (write `{{}}` for the arm's name)",
                spec.held,
                arm_names.len()
            ),
        ));
    }
    let mut places = Vec::with_capacity(view.boxes.len());
    for b in &view.boxes {
        let field = format!("{}.{}", b.key, spec.attribute);
        let entry = find(&b.key).ok_or_else(|| bad(b.key.clone(), "missing".into()))?;
        let value = entry
            .get(&spec.attribute)
            .ok_or_else(|| bad(field.clone(), "missing".into()))?
            .as_str()
            .ok_or_else(|| bad(field.clone(), "expected a string".into()))?;
        let place = if norm(value) == norm(&spec.table) {
            Place::Table
        } else if let Some(label) = capture(&spec.on, value) {
            let i = labels.iter().position(|l| *l == label).ok_or_else(|| {
                bad(
                    field.clone(),
                    format!("`{value}`: the support `{label}` is no box of the scene"),
                )
            })?;
            Place::On(i)
        } else if !held_named && norm(value) == norm(&spec.held) {
            Place::Held(0)
        } else if let Some(arm) = held_named.then(|| capture(&spec.held, value)).flatten() {
            let i = arm_names
                .iter()
                .position(|a| norm(a) == arm)
                .ok_or_else(|| {
                    bad(
                        field.clone(),
                        format!(
                            "`{value}`: no arm `{arm}` (the arms: {})",
                            arm_names.join(", ")
                        ),
                    )
                })?;
            Place::Held(i)
        } else {
            let held = if held_named {
                spec.held.replace("{}", "<arm>")
            } else {
                spec.held.clone()
            };
            return Err(bad(
                field,
                format!(
                    "`{value}` is none of `{}`, `{}`, `{held}`",
                    spec.table,
                    spec.on.replace("{}", "<box>")
                ),
            ));
        };
        places.push(place);
    }
    // Who stands on whom, and what each arm holds.
    let n = places.len();
    let mut above: Vec<Option<usize>> = vec![None; n];
    let mut holds: Vec<Option<usize>> = vec![None; arm_names.len()];
    for (i, p) in places.iter().enumerate() {
        let key = |j: usize| view.boxes.get(j).map(|b| b.key.clone()).unwrap_or_default();
        match *p {
            Place::On(j) => {
                let slot = above
                    .get_mut(j)
                    .ok_or_else(|| bad(key(i), "no box".into()))?;
                if let Some(other) = *slot {
                    return Err(bad(
                        key(i),
                        format!("{} and {} both stand on {}", key(other), key(i), key(j)),
                    ));
                }
                *slot = Some(i);
            }
            Place::Held(a) => {
                let slot = holds
                    .get_mut(a)
                    .ok_or_else(|| bad(key(i), "no arm".into()))?;
                if let Some(other) = *slot {
                    let arm = arm_names.get(a).cloned().unwrap_or_default();
                    return Err(bad(
                        key(i),
                        format!("the arm {arm} holds both {} and {}", key(other), key(i)),
                    ));
                }
                *slot = Some(i);
            }
            Place::Table => {}
        }
    }
    // Every box must reach the table or an arm by its supports; otherwise there is a cycle.
    let support = |i: usize| match places.get(i) {
        Some(Place::On(j)) => Some(*j),
        _ => None,
    };
    for start in 0..n {
        let mut path = vec![start];
        let mut at = start;
        while let Some(j) = support(at) {
            if let Some(pos) = path.iter().position(|&p| p == j) {
                let keys = path
                    .get(pos..)
                    .unwrap_or(&[])
                    .iter()
                    .filter_map(|&p| view.boxes.get(p).map(|b| b.key.clone()))
                    .collect();
                return Err(StacksError::Cycle { keys });
            }
            path.push(j);
            at = j;
        }
    }
    let label = |i: usize| {
        view.boxes
            .get(i)
            .map(|b| b.label.clone())
            .unwrap_or_default()
    };
    let column = |bottom: usize| {
        let mut col = vec![label(bottom)];
        let mut at = bottom;
        while let Some(Some(j)) = above.get(at) {
            col.push(label(*j));
            at = *j;
        }
        col
    };
    let mut stacks = Vec::new();
    let mut arms: Vec<ArmHold> = arm_names
        .iter()
        .map(|a| ArmHold {
            name: a.clone(),
            holds: None,
        })
        .collect();
    for (i, p) in places.iter().enumerate() {
        if let Place::Table = p {
            stacks.push(column(i));
        }
    }
    for (arm, h) in arms.iter_mut().zip(&holds) {
        if let Some(i) = h {
            let col = column(*i);
            if col.len() > 1 {
                return Err(bad(
                    view.boxes
                        .get(*i)
                        .map(|b| b.key.clone())
                        .unwrap_or_default(),
                    format!(
                        "held by {}, yet {} stand on it",
                        if arm.name.is_empty() {
                            "the arm"
                        } else {
                            &arm.name
                        },
                        col.len() - 1
                    ),
                ));
            }
            arm.holds = Some(label(*i));
        }
    }
    Ok(StacksScene { stacks, arms })
}

/// A drawn box, in pixels (`x`, `y`: top-left corner).
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedBox {
    /// Its label.
    pub label: String,
    /// Left edge.
    pub x: f32,
    /// Top edge.
    pub y: f32,
    /// The arm holding it.
    pub held_by: Option<usize>,
}

/// A drawn gripper: its centre line and the bottom of its palm, in pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperAt {
    /// The arm's name.
    pub name: String,
    /// The centre line.
    pub x: f32,
    /// The palm's underside: a held box's top edge.
    pub palm: f32,
}

/// Where everything of a scene goes in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct StacksLayout {
    /// The side of every box.
    pub size: f32,
    /// The table's top edge.
    pub table_top: f32,
    /// The boxes, stacks left to right and bottom to top, then the held ones.
    pub boxes: Vec<PlacedBox>,
    /// The grippers, left to right.
    pub grippers: Vec<GripperAt>,
}

/// Lay `scene` out in an image of `opts`' size. The box side depends only on the box
/// count and the image: a tower of every box but one fits under a held one, and a tower
/// of every box under an empty gripper's jaws, each with a gap.
pub fn layout(scene: &StacksScene, opts: &RenderOptions) -> StacksLayout {
    let (w, h) = (opts.width as f32, opts.height as f32);
    let u = (w / 640.0).min(h / 480.0);
    let table_top = (h * 0.84).round();
    let palm = (h * 0.2).round();
    let n = scene.box_count().max(1) as f32;
    let columns = (scene.stacks.len().max(scene.box_count())).max(1) as f32;
    // Room for a tower of every box under an empty gripper's jaws, or of all but one
    // under a held box, with a clear gap either way.
    let room = table_top - palm - 20.0 * u;
    let size = (72.0 * u)
        .min(room / (n + JAW))
        .min(w * 0.9 / (columns * 1.4))
        .floor()
        .max(4.0);
    let pitch = (size * 1.4).floor();
    let count = scene.stacks.len() as f32;
    let left = ((w - pitch * count) / 2.0 + (pitch - size) / 2.0).round();
    let mut boxes = Vec::new();
    for (c, stack) in scene.stacks.iter().enumerate() {
        let x = left + pitch * c as f32;
        for (k, label) in stack.iter().enumerate() {
            boxes.push(PlacedBox {
                label: label.clone(),
                x,
                y: table_top - size * (k as f32 + 1.0),
                held_by: None,
            });
        }
    }
    let m = scene.arms.len() as f32;
    let mut grippers = Vec::new();
    for (a, arm) in scene.arms.iter().enumerate() {
        let x = (w * (a as f32 + 1.0) / (m + 1.0)).round();
        if let Some(label) = &arm.holds {
            boxes.push(PlacedBox {
                label: label.clone(),
                x: (x - size / 2.0).round(),
                y: palm,
                held_by: Some(a),
            });
        }
        grippers.push(GripperAt {
            name: arm.name.clone(),
            x,
            palm,
        });
    }
    StacksLayout {
        size,
        table_top,
        boxes,
        grippers,
    }
}

/// How far a gripper's jaws reach below its palm, in box sides.
pub const JAW: f32 = 0.6;

const BACKGROUND: [u8; 3] = [228, 231, 236];
const TABLE: [u8; 3] = [150, 158, 150];
const BOX: [u8; 3] = [226, 180, 120];
const EDGE: [u8; 3] = [50, 32, 16];
const STEEL: [u8; 3] = [90, 92, 98];
const ARM: [u8; 3] = [232, 120, 40];

fn rgb(c: [u8; 3]) -> Color {
    Color::from_rgba8(c[0], c[1], c[2], 255)
}

fn fill_rect(p: &mut Pixmap, x: f32, y: f32, w: f32, h: f32, c: [u8; 3]) {
    if let Some(r) = Rect::from_xywh(x, y, w, h) {
        let mut paint: Paint<'static> = paint(rgb(c));
        paint.anti_alias = false;
        p.fill_rect(r, &paint, Transform::identity(), None);
    }
}

fn stroke_rect(p: &mut Pixmap, x: f32, y: f32, w: f32, h: f32, c: [u8; 3], width: f32) {
    if let Some(r) = Rect::from_xywh(x, y, w, h) {
        let path = PathBuilder::from_rect(r);
        let stroke = Stroke {
            width,
            ..Stroke::default()
        };
        p.stroke_path(&path, &paint(rgb(c)), &stroke, Transform::identity(), None);
    }
}

/// Draw `text` centred on `(cx, cy)`, its cap height `cap` pixels at most and its width
/// `max_w` at most.
/// The scale of `text` with cap height `cap` and width `max_w` at most.
fn text_scale(text: &crate::render::Text, cap: f32, max_w: f32) -> Result<f32, RenderError> {
    let f = font()?;
    let (tw, th) = (text.bbox[2] - text.bbox[0], text.bbox[3] - text.bbox[1]);
    let capital = f.ascent_unscaled().max(1.0) * 0.78;
    Ok((cap / capital.max(th * 0.5)).min(max_w / tw.max(1.0)))
}

/// The width in pixels `text` is drawn with by [`centred_text`].
fn text_width(text: &str, cap: f32, max_w: f32) -> Result<f32, RenderError> {
    let t = layout_text(text)?;
    Ok((t.bbox[2] - t.bbox[0]) * text_scale(&t, cap, max_w)?)
}

fn centred_text(
    p: &mut Pixmap,
    text: &str,
    cx: f32,
    cy: f32,
    cap: f32,
    max_w: f32,
    c: [u8; 3],
) -> Result<(), RenderError> {
    let t = layout_text(text)?;
    let px = text_scale(&t, cap, max_w)?;
    let (gx, gy) = ((t.bbox[0] + t.bbox[2]) / 2.0, (t.bbox[1] + t.bbox[3]) / 2.0);
    fill_text(p, &t, rgb(c), |[x, y]| {
        Some((cx + (x - gx) * px, cy - (y - gy) * px))
    });
    Ok(())
}

fn draw_box(p: &mut Pixmap, b: &PlacedBox, size: f32, line: f32) -> Result<(), RenderError> {
    fill_rect(p, b.x, b.y, size, size, BOX);
    // The edge inside the box, so a column is exactly `size` pixels per box.
    stroke_rect(
        p,
        b.x + line / 2.0,
        b.y + line / 2.0,
        size - line,
        size - line,
        EDGE,
        line,
    );
    centred_text(
        p,
        &b.label,
        b.x + size / 2.0,
        b.y + size / 2.0,
        size * 0.5,
        size * 0.78,
        EDGE,
    )
}

/// Draw a scene as an opaque pixmap.
pub fn render_stacks_rgba(
    scene: &StacksScene,
    opts: &RenderOptions,
) -> Result<Pixmap, RenderError> {
    check_size(opts)?;
    let mut p = Pixmap::new(opts.width, opts.height).ok_or(RenderError::BadSize {
        width: opts.width,
        height: opts.height,
    })?;
    p.fill(rgb(BACKGROUND));
    let l = layout(scene, opts);
    let (w, h) = (opts.width as f32, opts.height as f32);
    let u = (w / 640.0).min(h / 480.0);
    let line = (2.0 * u).max(1.0).round();
    // The table: a slab with an edge, on two legs.
    let slab = (h * 0.05).round();
    for x in [w * 0.1, w * 0.86] {
        fill_rect(
            &mut p,
            x,
            l.table_top + slab,
            w * 0.04,
            h - l.table_top - slab,
            STEEL,
        );
    }
    fill_rect(&mut p, w * 0.03, l.table_top, w * 0.94, slab, TABLE);
    stroke_rect(&mut p, w * 0.03, l.table_top, w * 0.94, slab, EDGE, line);
    for b in &l.boxes {
        draw_box(&mut p, b, l.size, line)?;
    }
    // The grippers: a rod from the top edge, a palm, two jaws beside the held box.
    let jaw = (6.0 * u).max(2.0).round();
    let palm_h = (8.0 * u).max(2.0).round();
    let rod = (10.0 * u).max(2.0).round();
    for g in &l.grippers {
        let half = l.size / 2.0 + jaw + 2.0 * u;
        fill_rect(&mut p, g.x - rod / 2.0, 0.0, rod, g.palm - palm_h, ARM);
        fill_rect(
            &mut p,
            g.x - half,
            g.palm - palm_h,
            2.0 * half,
            palm_h,
            STEEL,
        );
        fill_rect(&mut p, g.x - half, g.palm, jaw, l.size * JAW, STEEL);
        fill_rect(&mut p, g.x + half - jaw, g.palm, jaw, l.size * JAW, STEEL);
        if l.grippers.len() > 1 && !g.name.is_empty() {
            // The name beside the rod, left-aligned, within the gap to the next arm.
            let cap = (14.0 * u).max(6.0);
            let room = (w / (l.grippers.len() as f32 + 1.0) - rod - 16.0 * u).max(cap);
            let width = text_width(&g.name, cap, room)?;
            centred_text(
                &mut p,
                &g.name,
                g.x + rod / 2.0 + 6.0 * u + width / 2.0,
                g.palm - palm_h - cap,
                cap,
                room,
                EDGE,
            )?;
        }
    }
    Ok(p)
}

/// Draw a scene as a PNG (the block world's PNG settings: RGB 8-bit, fixed filter).
pub fn render_stacks_png(
    scene: &StacksScene,
    opts: &RenderOptions,
) -> Result<Vec<u8>, RenderError> {
    encode_png(&render_stacks_rgba(scene, opts)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn spec() -> StacksSpec {
        let v = json!({"name": "stacks", "class": "block", "attribute": "location",
            "table": "table", "on": "block {}", "held": "gripper"});
        match Renderer::from_manifest(&v, "scenario.json").unwrap() {
            Renderer::Stacks(s) => s,
            other => panic!("{other:?}"),
        }
    }

    fn boxes(labels: &[&str], arms: &[&str]) -> ViewBoxes {
        ViewBoxes {
            boxes: labels
                .iter()
                .map(|l| Labelled {
                    key: format!("block {l}"),
                    label: l.to_string(),
                })
                .collect(),
            arms: arms.iter().map(|a| a.to_string()).collect(),
        }
    }

    fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
        let dec = png::Decoder::new(std::io::Cursor::new(png));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    fn px(img: &(u32, u32, Vec<u8>), x: f32, y: f32) -> [u8; 3] {
        let i = ((y as u32 * img.0 + x as u32) * 3) as usize;
        [img.2[i], img.2[i + 1], img.2[i + 2]]
    }

    #[test]
    fn the_adapter_reads_stacks_and_the_held_box() {
        let s = json!({
            "block a": {"location": "block b"},
            "block b": {"location": "table"},
            "block c": {"location": "gripper"},
            "block d": {"location": "Block  A"},
            "block e": {"location": "table"},
            "arm": {"mode": "ignored: another class"}
        });
        let scene = scene_of(&s, &spec(), &boxes(&["a", "b", "c", "d", "e"], &["Arm"])).unwrap();
        assert_eq!(
            scene.stacks,
            vec![vec!["b", "a", "d"], vec!["e"]]
                .into_iter()
                .map(|c| c.into_iter().map(String::from).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        );
        assert_eq!(scene.arms.len(), 1);
        assert_eq!(scene.arms[0].holds.as_deref(), Some("c"));
        assert_eq!(scene.box_count(), 5);
    }

    #[test]
    fn the_adapter_names_what_is_wrong() {
        let v = boxes(&["a", "b", "c"], &["Arm"]);
        let err = |s: Value| scene_of(&s, &spec(), &v).unwrap_err().to_string();
        let e = err(
            json!({"block a": {"location": "block b"}, "block b": {"location": "block a"},
            "block c": {"location": "table"}}),
        );
        assert!(
            e.contains("cycle") && e.contains("block a") && e.contains("block b"),
            "{e}"
        );
        let e = err(
            json!({"block a": {"location": "block a"}, "block b": {"location": "table"},
            "block c": {"location": "table"}}),
        );
        assert!(e.contains("cycle") && e.contains("block a"), "{e}");
        let e = err(
            json!({"block a": {"location": "block z"}, "block b": {"location": "table"},
            "block c": {"location": "table"}}),
        );
        assert!(
            e.contains("block a.location") && e.contains("support `z`"),
            "{e}"
        );
        let e = err(
            json!({"block a": {"location": "block c"}, "block b": {"location": "block c"},
            "block c": {"location": "table"}}),
        );
        assert!(
            e.contains("block a and block b both stand on block c"),
            "{e}"
        );
        let e = err(
            json!({"block a": {"location": "gripper"}, "block b": {"location": "gripper"},
            "block c": {"location": "table"}}),
        );
        assert!(e.contains("holds both block a and block b"), "{e}");
        let e = err(json!({"block a": {"location": "under the table"},
            "block b": {"location": "table"}, "block c": {"location": "table"}}));
        assert!(
            e.contains("block a.location") && e.contains("none of"),
            "{e}"
        );
        let e = err(json!({"block a": {"location": "table"}, "block b": {"location": "table"}}));
        assert!(e.contains("block c") && e.contains("missing"), "{e}");
        let e = err(
            json!({"block a": {"location": 3}, "block b": {"location": "table"},
            "block c": {"location": "table"}}),
        );
        assert!(e.contains("expected a string"), "{e}");
        // A held box with something on it.
        let e = err(
            json!({"block a": {"location": "gripper"}, "block b": {"location": "block a"},
            "block c": {"location": "table"}}),
        );
        assert!(e.contains("held by Arm"), "{e}");
    }

    #[test]
    fn named_arms_are_read_from_the_held_template() {
        let mut sp = spec();
        sp.held = "{} gripper".into();
        let v = boxes(&["1", "2"], &["Left", "Right"]);
        let s = json!({"block 1": {"location": "right gripper"}, "block 2": {"location": "table"}});
        let scene = scene_of(&s, &sp, &v).unwrap();
        assert_eq!(scene.arms[0].holds, None);
        assert_eq!(scene.arms[1].holds.as_deref(), Some("2").map(|_| "1"));
        let s =
            json!({"block 1": {"location": "middle gripper"}, "block 2": {"location": "table"}});
        let e = scene_of(&s, &sp, &v).unwrap_err().to_string();
        assert!(e.contains("no arm `middle`"), "{e}");
        // Without `{}`, two arms cannot be told apart.
        let e = scene_of(&s, &spec(), &v).unwrap_err().to_string();
        assert!(e.contains("2 arms"), "{e}");
    }

    #[test]
    fn renderers_are_selected_by_name() {
        let e = Renderer::from_manifest(&json!({"name": "voxels"}), "scenarios/x/scenario.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scenarios/x/scenario.json")
                && e.contains("renderer.name")
                && e.contains("voxels")
                && e.contains("blocks, stacks"),
            "{e}"
        );
        assert_eq!(
            Renderer::from_manifest(&json!({"name": "blocks"}), "f").unwrap(),
            Renderer::Blocks
        );
        let e = Renderer::from_manifest(&json!({"name": "stacks", "class": "block"}), "f")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("renderer.attribute") && e.contains("missing"),
            "{e}"
        );
        let e = Renderer::from_manifest(
            &json!({"name": "stacks", "class": "b", "attribute": "l", "table": "t", "on": "on",
                "held": "h"}),
            "f",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("renderer.on"), "{e}");
        let e = Renderer::from_manifest(&json!({"name": "blocks", "colour": "red"}), "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("renderer.colour"), "{e}");
    }

    fn tower_scene() -> StacksScene {
        StacksScene {
            stacks: vec![vec!["b".into(), "a".into(), "d".into()], vec!["e".into()]],
            arms: vec![ArmHold {
                name: "Arm".into(),
                holds: Some("c".into()),
            }],
        }
    }

    #[test]
    fn images_have_the_block_worlds_size_and_are_deterministic() {
        let opts = RenderOptions::default();
        let a = render_stacks_png(&tower_scene(), &opts).unwrap();
        let b = render_stacks_png(&tower_scene(), &opts).unwrap();
        assert_eq!(a, b);
        let img = decode(&a);
        assert_eq!((img.0, img.1), (640, 480));
        let mut other = tower_scene();
        other.stacks[0].swap(1, 2);
        assert_ne!(render_stacks_png(&other, &opts).unwrap(), a);
        let small = RenderOptions {
            width: 8,
            height: 8,
        };
        assert!(render_stacks_png(&tower_scene(), &small).is_err());
    }

    #[test]
    fn the_image_shows_the_columns_and_the_held_box() {
        let opts = RenderOptions::default();
        let scene = tower_scene();
        let l = layout(&scene, &opts);
        let img = decode(&render_stacks_png(&scene, &opts).unwrap());
        // Scanning up the first column from the table: exactly three boxes of pixels, then
        // background.
        let first = &l.boxes[0];
        let x = first.x + 3.0;
        let mut height = 0;
        let mut y = l.table_top - 1.0;
        while y > 0.0 && px(&img, x, y) != BACKGROUND {
            height += 1;
            y -= 1.0;
        }
        assert_eq!(height as f32, 3.0 * l.size, "column height");
        // The second column: one box.
        let second = l.boxes.iter().find(|b| b.label == "e").unwrap();
        let mut height = 0;
        let mut y = l.table_top - 1.0;
        while px(&img, second.x + 3.0, y) != BACKGROUND {
            height += 1;
            y -= 1.0;
        }
        assert_eq!(height as f32, l.size);
        // The held box hangs under the gripper: centred on it, its top at the palm, box
        // coloured inside, background below it.
        let held = l.boxes.iter().find(|b| b.held_by == Some(0)).unwrap();
        let g = &l.grippers[0];
        assert!((held.x + l.size / 2.0 - g.x).abs() <= 1.0);
        assert_eq!(held.y, g.palm);
        assert_eq!(px(&img, held.x + 4.0, held.y + l.size / 2.0), BOX);
        assert_eq!(px(&img, held.x + 4.0, held.y + l.size + 3.0), BACKGROUND);
        // The gripper's rod is above it.
        assert_eq!(px(&img, g.x, 5.0), ARM);
        // The label is drawn: dark pixels in the middle of a box.
        let dark = (0..l.size as u32)
            .filter(|dx| {
                let c = px(&img, first.x + *dx as f32, first.y + l.size / 2.0);
                c[0] < 120
            })
            .count();
        assert!(dark > 4, "label strokes across the middle of box b: {dark}");
    }

    #[test]
    fn a_two_arm_view_gives_the_boxes_and_named_arms() {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        let world = step_pddl::World::load(
            &data.join("hands-domain.pddl"),
            &data.join("hands-problem.pddl"),
        )
        .unwrap();
        let view = step_pddl::StateView::load(&data.join("hands-view.json"), &world).unwrap();
        let vb = ViewBoxes::of_view(&view, "block").unwrap();
        assert_eq!(vb.arms, ["Left", "Right"]);
        assert_eq!(vb.boxes.len(), 4);
        assert_eq!(vb.boxes[0].key, "block a");
        assert_eq!(vb.boxes[0].label, "a");
        let e = ViewBoxes::of_view(&view, "plank").unwrap_err().to_string();
        assert!(e.contains("renderer.class") && e.contains("block"), "{e}");
        let mut sp = spec();
        sp.held = "{} gripper".into();
        let s = json!({"block a": {"location": "right gripper"}, "block b": {"location": "table"},
            "block c": {"location": "block b"}, "block d": {"location": "left gripper"}});
        let scene = scene_of(&s, &sp, &vb).unwrap();
        assert_eq!(scene.arms[0].holds.as_deref(), Some("d"));
        assert_eq!(scene.arms[1].holds.as_deref(), Some("a"));
        assert_eq!(scene.stacks, vec![vec!["b".to_string(), "c".to_string()]]);
        let png = Renderer::Stacks(sp)
            .render_png(&s, &vb, &RenderOptions::default())
            .unwrap();
        assert_eq!(decode(&png).0, 640);
    }

    proptest::proptest! {
        /// Any scene of stacks and a held box, written as a view state, reads back as
        /// itself, and draws an image of the requested size.
        #[test]
        fn scenes_read_back_from_their_view_json(
            order in proptest::sample::subsequence((0..6usize).collect::<Vec<_>>(), 1..=6),
            cuts in proptest::collection::vec(proptest::bool::ANY, 6),
            held in proptest::bool::ANY,
        ) {
            let labels: Vec<String> = (0..6).map(|i| ((b'a' + i as u8) as char).to_string()).collect();
            let mut objs: Vec<usize> = order.clone();
            let held_box = if held { objs.pop() } else { None };
            // Split the rest into stacks at the cuts.
            let mut stacks: Vec<Vec<usize>> = Vec::new();
            for (k, o) in objs.iter().enumerate() {
                match stacks.last_mut() {
                    Some(col) if !cuts[k] => col.push(*o),
                    _ => stacks.push(vec![*o]),
                }
            }
            let mut json = serde_json::Map::new();
            for col in &stacks {
                for (k, o) in col.iter().enumerate() {
                    let loc = if k == 0 { "table".to_string() } else { format!("block {}", labels[col[k - 1]]) };
                    json.insert(format!("block {}", labels[*o]), json!({"location": loc}));
                }
            }
            if let Some(h) = held_box {
                json.insert(format!("block {}", labels[h]), json!({"location": "gripper"}));
            }
            let present: Vec<&str> = order.iter().map(|o| labels[*o].as_str()).collect();
            let mut sorted = present.clone();
            sorted.sort();
            let view = boxes(&sorted, &["Arm"]);
            let scene = scene_of(&Value::Object(json), &spec(), &view).unwrap();
            // Stacks come in the order of their bottom boxes in the view.
            let mut want: Vec<Vec<String>> = stacks
                .iter()
                .map(|c| c.iter().map(|o| labels[*o].clone()).collect())
                .collect();
            want.sort_by_key(|c| c[0].clone());
            proptest::prop_assert_eq!(&scene.stacks, &want);
            proptest::prop_assert_eq!(scene.arms[0].holds.clone(), held_box.map(|h| labels[h].clone()));
            let opts = RenderOptions { width: 160, height: 120 };
            let img = decode(&render_stacks_png(&scene, &opts).unwrap());
            proptest::prop_assert_eq!((img.0, img.1), (160, 120));
        }
    }

    #[test]
    fn the_box_size_depends_on_the_count_not_the_state() {
        let opts = RenderOptions::default();
        let flat = StacksScene {
            stacks: (0..5).map(|i| vec![i.to_string()]).collect(),
            arms: vec![ArmHold {
                name: String::new(),
                holds: None,
            }],
        };
        let tall = StacksScene {
            stacks: vec![(0..4).map(|i| i.to_string()).collect()],
            arms: vec![ArmHold {
                name: String::new(),
                holds: Some("4".into()),
            }],
        };
        let (a, b) = (layout(&flat, &opts), layout(&tall, &opts));
        assert_eq!(a.size, b.size);
        // The tower's top stays under the held box, with a gap.
        let palm = b.grippers[0].palm;
        let top = b
            .boxes
            .iter()
            .filter(|x| x.held_by.is_none())
            .map(|x| x.y)
            .fold(f32::MAX, f32::min);
        assert!(top > palm + b.size + 4.0, "{top}");
        // A tower of all five under an empty gripper stays clear of its jaws.
        let five = StacksScene {
            stacks: vec![(0..5).map(|i| i.to_string()).collect()],
            arms: vec![ArmHold {
                name: String::new(),
                holds: None,
            }],
        };
        let c = layout(&five, &opts);
        assert_eq!(c.size, a.size);
        let top = c.boxes.iter().map(|x| x.y).fold(f32::MAX, f32::min);
        assert!(top > c.grippers[0].palm + c.size * JAW + 4.0, "{top}");
    }
}
