//! Prompt templates: one minijinja file per query, in `scenarios/blocks/prompts/`.
//!
//! The built-in files are embedded at compile time; [`Prompts::load_dir`] reads the same
//! file names from another directory (a new scenario or a prompt ablation is new
//! templates, not new code). Every template keeps its static instructions first and the
//! variable content last, so an endpoint's prompt cache can reuse the prefix. A template
//! places an image with a line marker `<<IMAGE name>>`; [`Prompts::render`] turns the
//! text into a user message whose parts interleave text and the named PNG images.

use std::collections::BTreeMap;
use std::path::Path;

use minijinja::Environment;
use minijinja::syntax::SyntaxConfig;
use sha2::{Digest, Sha256};
use step_llm::{Message, Part, Role};

use crate::error::PlannerError;

/// The template files, by name.
pub const TEMPLATE_NAMES: [&str; 13] = [
    "workstation.j2",
    "task_estimation.j2",
    "block_regions.j2",
    "block_question.j2",
    "state_format.j2",
    "action_prediction.j2",
    "propagation_describe.j2",
    "propagation_state.j2",
    "propagation_fused.j2",
    "propagation_batched.j2",
    "propagation_choice.j2",
    "action_correction.j2",
    "state_direct.j2",
];

/// A loaded set of prompt templates.
#[derive(Debug)]
pub struct Prompts {
    env: Environment<'static>,
    digest: String,
}

impl Prompts {
    /// The built-in block-assembly templates.
    pub fn builtin() -> Result<Self, PlannerError> {
        Self::from_sources(
            step_scenario::blocks::PROMPTS
                .iter()
                .map(|(n, s)| ((*n).to_string(), (*s).to_string()))
                .collect(),
        )
    }

    /// The templates of `scenario`; every file of [`TEMPLATE_NAMES`] must be there.
    pub fn of_scenario<S: step_scenario::Scenario>(scenario: &S) -> Result<Self, PlannerError> {
        let sources = scenario.prompt_sources();
        for name in TEMPLATE_NAMES {
            if !sources.iter().any(|(n, _)| n == name) {
                return Err(PlannerError::Template {
                    name: name.to_string(),
                    message: format!("scenario {} has no such template", scenario.name()),
                });
            }
        }
        Self::from_sources(sources)
    }

    /// Reads every file of [`TEMPLATE_NAMES`] from `dir`; a missing file is an error
    /// that names it.
    pub fn load_dir(dir: &Path) -> Result<Self, PlannerError> {
        let mut sources = Vec::new();
        for name in TEMPLATE_NAMES {
            let path = dir.join(name);
            let text = step_io::read_text(&path, step_io::Kind::Template).map_err(|e| {
                PlannerError::Template {
                    name: e.file,
                    message: e.reason.to_string(),
                }
            })?;
            sources.push((name.to_string(), text));
        }
        Self::from_sources(sources)
    }

    fn from_sources(sources: Vec<(String, String)>) -> Result<Self, PlannerError> {
        let mut env = Environment::new();
        let syntax = SyntaxConfig::builder()
            .trim_blocks(true)
            .lstrip_blocks(true)
            .build()
            .map_err(|e| PlannerError::Template {
                name: "<syntax>".into(),
                message: e.to_string(),
            })?;
        env.set_syntax(syntax);
        env.set_undefined_behavior(minijinja::UndefinedBehavior::Strict);
        let mut h = Sha256::new();
        for (name, text) in sources {
            h.update(name.as_bytes());
            h.update(b"\0");
            h.update(text.as_bytes());
            h.update(b"\0");
            env.add_template_owned(name.clone(), text)
                .map_err(|e| PlannerError::Template {
                    name,
                    message: e.to_string(),
                })?;
        }
        let digest = hex::encode(h.finalize());
        Ok(Self { env, digest })
    }

    /// A short hash of every template (an option that changes outputs).
    pub fn digest(&self) -> &str {
        self.digest.get(..12).unwrap_or(&self.digest)
    }

    /// Renders `name` with `ctx` to text (image markers left in).
    pub fn render_text(&self, name: &str, ctx: &serde_json::Value) -> Result<String, PlannerError> {
        let err = |e: minijinja::Error| PlannerError::Template {
            name: name.to_string(),
            message: format!("{e:#}"),
        };
        let tmpl = self.env.get_template(name).map_err(err)?;
        tmpl.render(to_value(ctx)).map_err(err)
    }

    /// Renders `name` with `ctx` into one user message, replacing each `<<IMAGE x>>`
    /// marker with the PNG `images[x]` (an unknown name is an error).
    pub fn render(
        &self,
        name: &str,
        ctx: &serde_json::Value,
        images: &BTreeMap<String, Vec<u8>>,
    ) -> Result<Message, PlannerError> {
        let text = self.render_text(name, ctx)?;
        let mut parts = Vec::new();
        let mut rest = text.as_str();
        while let Some(start) = rest.find("<<IMAGE ") {
            let after = &rest[start + 8..];
            let Some(end) = after.find(">>") else { break };
            let key = after[..end].trim();
            let png = images.get(key).ok_or_else(|| PlannerError::Template {
                name: name.to_string(),
                message: format!(
                    "the template asks for image `{key}`, which this query does not have"
                ),
            })?;
            let before = &rest[..start];
            if !before.is_empty() {
                parts.push(Part::Text {
                    text: before.to_string(),
                });
            }
            parts.push(Part::Image { png: png.clone() });
            rest = &after[end + 2..];
        }
        if !rest.is_empty() {
            parts.push(Part::Text {
                text: rest.to_string(),
            });
        }
        Ok(Message {
            role: Role::User,
            parts,
        })
    }
}

/// serde_json → minijinja (minijinja 3 without its `serde` feature).
fn to_value(v: &serde_json::Value) -> minijinja::Value {
    use serde_json::Value as J;
    match v {
        J::Null => minijinja::Value::from(()),
        J::Bool(b) => minijinja::Value::from(*b),
        J::Number(n) => match n.as_i64() {
            Some(i) => minijinja::Value::from(i),
            None => minijinja::Value::from(n.as_f64().unwrap_or(0.0)),
        },
        J::String(s) => minijinja::Value::from(s.as_str()),
        J::Array(a) => a.iter().map(to_value).collect(),
        J::Object(m) => minijinja::Value::from(
            m.iter()
                .map(|(k, v)| (k.clone(), to_value(v)))
                .collect::<BTreeMap<String, minijinja::Value>>(),
        ),
    }
}

/// A message's text with each image shown as `<image: N bytes>` (for snapshots).
pub fn message_preview(m: &Message) -> String {
    m.parts
        .iter()
        .map(|p| match p {
            Part::Text { text } => text.clone(),
            Part::Image { png } => format!("<image: {} bytes>", png.len()),
        })
        .collect::<Vec<_>>()
        .join("")
}
