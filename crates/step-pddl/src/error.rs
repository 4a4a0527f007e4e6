//! The engine's one error type: every variant names where the problem is.

use thiserror::Error;

/// Longest echo of user text inside a message.
const ECHO: usize = 60;

/// `text` cut to a readable length for a message.
pub(crate) fn short(text: &str) -> String {
    if text.chars().count() <= ECHO {
        text.to_string()
    } else {
        let cut: String = text.chars().take(ECHO).collect();
        format!("{cut}…")
    }
}

/// Everything that can go wrong reading a domain, a problem or a state view, or reading a
/// step or a state through a view.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PddlError {
    /// A place in a PDDL text: `domain.pddl:12:5: expected ...`.
    #[error("{file}:{line}:{column}: {message}")]
    At {
        /// The file.
        file: String,
        /// One-based line.
        line: u32,
        /// One-based column.
        column: u32,
        /// What was expected and what was found.
        message: String,
    },
    /// A file that cannot be read.
    #[error("{file}: {message}")]
    Io {
        /// The file.
        file: String,
        /// What happened.
        message: String,
    },
    /// A field of a state-view file: `state_view.json: objects[0].cases[2].when[1]: ...`.
    #[error("{file}: {field}: {message}")]
    View {
        /// The file.
        file: String,
        /// The field, with indices.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A step text that names no action of the view.
    #[error("step `{}`: {message}", short(.text))]
    BadStep {
        /// The text.
        text: String,
        /// What is wrong.
        message: String,
    },
    /// A state (attribute values) that the view cannot turn into atoms, or atoms it cannot
    /// show as attribute values.
    #[error("state: {field}: {message}")]
    BadState {
        /// The object and attribute: `block 2.location`.
        field: String,
        /// What is wrong.
        message: String,
    },
}

impl PddlError {
    /// Read a file, naming it in the error.
    pub fn read(path: &std::path::Path) -> Result<String, PddlError> {
        step_io::read_text(path, step_io::Kind::Pddl).map_err(|e| PddlError::Io {
            file: e.file,
            message: e.reason.to_string(),
        })
    }
}
