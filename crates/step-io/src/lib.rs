//! # Reading a file, the one way STEP-rs does it
//!
//! Every file the project reads — a state, a step list, a dataset's `dataset.json`,
//! `instances.jsonl` and images, `step.toml`, prompt templates, task and PDDL files — goes
//! through [`read_bytes`] / [`read_text`] (or their `_in` forms for files inside a
//! dataset directory), so that a hostile path cannot hang or exhaust the machine:
//!
//! * **Regular files only.** The path's metadata is checked first, and the opened handle's
//!   again (the path may change in between). A FIFO, a character device such as
//!   `/dev/zero`, a directory or a socket is refused at once, naming what it is. The file
//!   is opened with `O_NONBLOCK`, so even a FIFO swapped in between the two checks cannot
//!   block the open.
//! * **A size cap per [`Kind`]** of file ([`Kind::cap`]), checked against the metadata and
//!   enforced while reading (at most `cap + 1` bytes are ever read), so a file that lies
//!   about its size, or grows while it is read, cannot make the read unbounded.
//! * **Symlinks stay inside.** A file named by a dataset (an image path in
//!   `instances.jsonl`) is read only if its real location, symlinks resolved, is inside the
//!   dataset directory ([`read_bytes_in`]). A file the user names on the command line may
//!   be a symlink anywhere, but only to a regular file.
//! * **Text** is UTF-8 with an optional byte-order mark, which is stripped; invalid UTF-8
//!   is an error naming the file, the line and the byte of the line ([`text_from_bytes`]).
//! * **Images** are PNGs whose header is read first (each side at most
//!   [`MAX_IMAGE_SIDE`], at most [`MAX_IMAGE_PIXELS`] pixels) and which are then decoded
//!   completely, to the end chunk, before anything uses them ([`read_png`],
//!   [`decode_png`]): a truncated or corrupt image fails where it is read, before any model
//!   is asked about it.
//!
//! Every error is a [`ReadError`]: the file and one [`Reason`], one line.

use std::fmt;
use std::fs::{File, FileType, OpenOptions};
use std::io::{self, Read};
use std::path::{Path, PathBuf};

/// One KiB.
const KIB: u64 = 1024;
/// One MiB.
const MIB: u64 = 1024 * KIB;

/// The most bytes one line of `instances.jsonl` may have (4 MiB; a recorded instance of
/// 15 steps with poses is about 30 KiB).
pub const DATASET_LINE_CAP: usize = 4 * 1024 * 1024;

/// The longest side of an image, in pixels (the renderer's own limit).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// The most pixels an image may have (16 Mpx, e.g. 4096×4096; the dataset's are 640×480).
pub const MAX_IMAGE_PIXELS: u64 = 16 * 1024 * 1024;

/// What a file is, which sets how large it may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    /// A state as SPEC JSON (`--state`): 64 KiB.
    State,
    /// A step list, one step a line (`--actions`): 1 MiB.
    Actions,
    /// A dataset's `dataset.json`: 4 MiB.
    DatasetMeta,
    /// A dataset's `instances.jsonl`: 512 MiB (each line at most [`DATASET_LINE_CAP`]).
    DatasetLines,
    /// A PNG image (`--image`, a dataset's images): 32 MiB, and see [`MAX_IMAGE_SIDE`].
    Image,
    /// The model configuration, `step.toml`: 1 MiB.
    Config,
    /// A prompt template: 1 MiB.
    Template,
    /// A scenario's data file (task file, state view): 4 MiB.
    Scenario,
    /// A PDDL domain or problem: 16 MiB.
    Pddl,
}

impl Kind {
    /// Every kind, in the order of the documentation.
    pub const ALL: [Kind; 9] = [
        Kind::State,
        Kind::Actions,
        Kind::DatasetMeta,
        Kind::DatasetLines,
        Kind::Image,
        Kind::Config,
        Kind::Template,
        Kind::Scenario,
        Kind::Pddl,
    ];

    /// The most bytes a file of this kind may have.
    pub const fn cap(self) -> u64 {
        match self {
            Kind::State => 64 * KIB,
            Kind::Actions => MIB,
            Kind::DatasetMeta => 4 * MIB,
            Kind::DatasetLines => 512 * MIB,
            Kind::Image => 32 * MIB,
            Kind::Config => MIB,
            Kind::Template => MIB,
            Kind::Scenario => 4 * MIB,
            Kind::Pddl => 16 * MIB,
        }
    }

    /// The kind in words, as messages name it (`the 64 KiB cap of a state file`).
    pub const fn name(self) -> &'static str {
        match self {
            Kind::State => "a state file",
            Kind::Actions => "an actions file",
            Kind::DatasetMeta => "dataset.json",
            Kind::DatasetLines => "instances.jsonl",
            Kind::Image => "an image",
            Kind::Config => "a config file",
            Kind::Template => "a prompt template",
            Kind::Scenario => "a scenario file",
            Kind::Pddl => "a PDDL file",
        }
    }
}

/// A size in bytes as a person reads it: `64 KiB`, `1 MiB`, `1500 bytes`.
pub fn human_size(bytes: u64) -> String {
    if bytes >= MIB && bytes.is_multiple_of(MIB) {
        format!("{} MiB", bytes / MIB)
    } else if bytes >= KIB && bytes.is_multiple_of(KIB) {
        format!("{} KiB", bytes / KIB)
    } else {
        format!("{bytes} bytes")
    }
}

/// Why a file could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reason {
    /// Nothing at the path.
    Missing,
    /// Something that is not a regular file: `a directory`, `a FIFO (named pipe)`,
    /// `a character device`, `a block device`, `a socket`.
    NotRegular {
        /// What it is, in words.
        what: &'static str,
    },
    /// Larger than its kind's cap.
    TooLarge {
        /// The kind.
        kind: Kind,
        /// The cap in bytes.
        cap: u64,
    },
    /// A symlink (or a path) whose target lies outside the directory it must stay in.
    Outside {
        /// Where it really is.
        target: String,
        /// The directory.
        dir: String,
    },
    /// Not valid UTF-8.
    NotUtf8 {
        /// One-based line of the first invalid byte.
        line: usize,
        /// One-based byte of that line.
        byte: usize,
    },
    /// An image whose header gives more pixels than the caps allow.
    ImageTooLarge {
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
    },
    /// An image that is not a complete, valid PNG.
    BadImage {
        /// What the decoder said.
        message: String,
    },
    /// Any other error of the operating system.
    Io {
        /// Its message.
        message: String,
    },
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::Missing => write!(f, "no such file"),
            Reason::NotRegular { what } => write!(f, "{what}, not a regular file"),
            Reason::TooLarge { kind, cap } => write!(
                f,
                "larger than the {} cap of {}",
                human_size(*cap),
                kind.name()
            ),
            Reason::Outside { target, dir } => {
                write!(f, "resolves to {target}, outside the directory {dir}")
            }
            Reason::NotUtf8 { line, byte } => {
                write!(
                    f,
                    "line {line}: not UTF-8 (invalid byte at byte {byte} of the line)"
                )
            }
            Reason::ImageTooLarge { width, height } => write!(
                f,
                "the image is {width}×{height}; the cap is {MAX_IMAGE_SIDE} pixels a side and {} pixels in all",
                MAX_IMAGE_PIXELS
            ),
            Reason::BadImage { message } => write!(f, "{message}"),
            Reason::Io { message } => write!(f, "{message}"),
        }
    }
}

/// A file that could not be read: `FILE: REASON`, one line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {reason}")]
pub struct ReadError {
    /// The file as it was named.
    pub file: String,
    /// Why.
    pub reason: Reason,
}

impl ReadError {
    fn new(path: &Path, reason: Reason) -> Self {
        ReadError {
            file: path.display().to_string(),
            reason,
        }
    }

    fn io(path: &Path, e: &io::Error) -> Self {
        let reason = match e.kind() {
            io::ErrorKind::NotFound => Reason::Missing,
            _ => Reason::Io {
                message: e.to_string(),
            },
        };
        Self::new(path, reason)
    }
}

/// What a file type is, in words, if it is not a regular file.
fn irregular(ft: FileType) -> Option<&'static str> {
    if ft.is_file() {
        return None;
    }
    if ft.is_dir() {
        return Some("a directory");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return Some("a FIFO (named pipe)");
        }
        if ft.is_char_device() {
            return Some("a character device");
        }
        if ft.is_block_device() {
            return Some("a block device");
        }
        if ft.is_socket() {
            return Some("a socket");
        }
    }
    Some("not a file")
}

/// Opens without blocking: a FIFO opened for reading with `O_NONBLOCK` returns at once.
fn open_nonblocking(path: &Path) -> io::Result<File> {
    let mut options = OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY);
    }
    options.open(path)
}

/// The bytes of the regular file at `path`, at most `kind.cap()` of them. Symlinks are
/// followed (to a regular file only); for a file named by a dataset use
/// [`read_bytes_in`].
pub fn read_bytes(path: &Path, kind: Kind) -> Result<Vec<u8>, ReadError> {
    let cap = kind.cap();
    let meta = std::fs::metadata(path).map_err(|e| ReadError::io(path, &e))?;
    if let Some(what) = irregular(meta.file_type()) {
        return Err(ReadError::new(path, Reason::NotRegular { what }));
    }
    if meta.len() > cap {
        return Err(ReadError::new(path, Reason::TooLarge { kind, cap }));
    }
    let file = open_nonblocking(path).map_err(|e| ReadError::io(path, &e))?;
    // The path may have been replaced between the two looks: trust the handle.
    let meta = file.metadata().map_err(|e| ReadError::io(path, &e))?;
    if let Some(what) = irregular(meta.file_type()) {
        return Err(ReadError::new(path, Reason::NotRegular { what }));
    }
    let expected = usize::try_from(meta.len().min(cap)).unwrap_or(0);
    let mut bytes = Vec::with_capacity(expected.saturating_add(1));
    file.take(cap.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| ReadError::io(path, &e))?;
    if bytes.len() as u64 > cap {
        return Err(ReadError::new(path, Reason::TooLarge { kind, cap }));
    }
    Ok(bytes)
}

/// [`read_bytes`] as text: a leading byte-order mark is dropped, and invalid UTF-8 is an
/// error naming the line.
pub fn read_text(path: &Path, kind: Kind) -> Result<String, ReadError> {
    let bytes = read_bytes(path, kind)?;
    text_from_bytes(bytes, path)
}

/// `path` if its real location (every symlink resolved) is inside `dir`'s; else the
/// error. `path` may be relative to the working directory, like `dir`.
pub fn confine(dir: &Path, path: &Path) -> Result<PathBuf, ReadError> {
    let real_dir = std::fs::canonicalize(dir).map_err(|e| ReadError::io(dir, &e))?;
    let real = std::fs::canonicalize(path).map_err(|e| ReadError::io(path, &e))?;
    if real.starts_with(&real_dir) {
        Ok(real)
    } else {
        Err(ReadError::new(
            path,
            Reason::Outside {
                target: real.display().to_string(),
                dir: dir.display().to_string(),
            },
        ))
    }
}

/// [`read_bytes`] for a file that must lie inside `dir` (a dataset's file): a symlink is
/// followed only when its target is inside `dir` too. Errors name `path` as given.
pub fn read_bytes_in(dir: &Path, path: &Path, kind: Kind) -> Result<Vec<u8>, ReadError> {
    let real = confine(dir, path)?;
    read_bytes(&real, kind).map_err(|e| ReadError::new(path, e.reason))
}

/// [`read_text`] for a file that must lie inside `dir`.
pub fn read_text_in(dir: &Path, path: &Path, kind: Kind) -> Result<String, ReadError> {
    let bytes = read_bytes_in(dir, path, kind)?;
    text_from_bytes(bytes, path)
}

/// The UTF-8 byte-order mark.
pub const BOM: &str = "\u{feff}";

/// `text` without a leading byte-order mark.
pub fn strip_bom(text: &str) -> &str {
    text.strip_prefix(BOM).unwrap_or(text)
}

/// Bytes as text, without a leading byte-order mark; invalid UTF-8 is
/// [`Reason::NotUtf8`] with the line and byte of the first bad byte, naming `path`.
pub fn text_from_bytes(bytes: Vec<u8>, path: &Path) -> Result<String, ReadError> {
    let mut bytes = bytes;
    if bytes.starts_with(BOM.as_bytes()) {
        bytes.drain(..BOM.len());
    }
    String::from_utf8(bytes).map_err(|e| {
        let (line, byte) = position(e.as_bytes(), e.utf8_error().valid_up_to());
        ReadError::new(path, Reason::NotUtf8 { line, byte })
    })
}

/// One-based line and byte-of-line of offset `at` in `bytes`.
pub fn position(bytes: &[u8], at: usize) -> (usize, usize) {
    let before = bytes.get(..at).unwrap_or(bytes);
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let line_start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    (line, before.len() - line_start + 1)
}

/// A PNG read and decoded completely: its bytes (as they are sent to a model) and size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Png {
    /// The file's bytes.
    pub bytes: Vec<u8>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// The PNG signature.
const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Width and height from a PNG's header (its first chunk, `IHDR`), without decoding;
/// over the caps is [`Reason::ImageTooLarge`].
pub fn png_size(bytes: &[u8]) -> Result<(u32, u32), Reason> {
    let bad = |message: &str| Reason::BadImage {
        message: message.to_string(),
    };
    if bytes.get(..8) != Some(&SIGNATURE[..]) {
        return Err(bad("not a PNG (no PNG signature)"));
    }
    if bytes.get(12..16) != Some(&b"IHDR"[..]) {
        return Err(bad("not a PNG (no IHDR header chunk)"));
    }
    let word = |at: usize| -> Option<u32> {
        let b = bytes.get(at..at + 4)?;
        Some(u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    };
    let (Some(width), Some(height)) = (word(16), word(20)) else {
        return Err(bad("truncated PNG (the header is cut short)"));
    };
    if width == 0 || height == 0 {
        return Err(bad(&format!("the PNG header says {width}×{height}")));
    }
    if width > MAX_IMAGE_SIDE
        || height > MAX_IMAGE_SIDE
        || u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS
    {
        return Err(Reason::ImageTooLarge { width, height });
    }
    Ok((width, height))
}

/// Checks `bytes` are one complete PNG within the caps: the header first, then every
/// pixel and every chunk to `IEND`. Returns its size.
pub fn decode_png(bytes: &[u8]) -> Result<(u32, u32), Reason> {
    let (width, height) = png_size(bytes)?;
    // 16-bit RGBA is the widest pixel: 8 bytes; plus the decoder's own buffers.
    let limit = usize::try_from(MAX_IMAGE_PIXELS * 8 + 64 * MIB).unwrap_or(usize::MAX);
    let decoder =
        png::Decoder::new_with_limits(io::Cursor::new(bytes), png::Limits { bytes: limit });
    let bad = |what: &str, e: png::DecodingError| Reason::BadImage {
        message: format!("{what}: {e}"),
    };
    let mut reader = decoder.read_info().map_err(|e| bad("not a PNG", e))?;
    let len = reader
        .output_buffer_size()
        .ok_or(Reason::ImageTooLarge { width, height })?;
    let mut buf = vec![0u8; len];
    reader
        .next_frame(&mut buf)
        .map_err(|e| bad("corrupt or truncated PNG", e))?;
    reader
        .finish()
        .map_err(|e| bad("corrupt or truncated PNG", e))?;
    Ok((width, height))
}

/// Reads the PNG at `path` ([`Kind::Image`]), inside `dir` when given, and decodes it
/// completely ([`decode_png`]).
pub fn read_png(path: &Path, dir: Option<&Path>) -> Result<Png, ReadError> {
    let bytes = match dir {
        Some(d) => read_bytes_in(d, path, Kind::Image)?,
        None => read_bytes(path, Kind::Image)?,
    };
    let (width, height) = decode_png(&bytes).map_err(|r| ReadError::new(path, r))?;
    Ok(Png {
        bytes,
        width,
        height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_are_one_based_lines_and_bytes() {
        assert_eq!(position(b"abc", 0), (1, 1));
        assert_eq!(position(b"ab\ncd", 4), (2, 2));
        assert_eq!(position(b"\n\n\nx", 3), (4, 1));
    }

    #[test]
    fn sizes_read_as_people_write_them() {
        assert_eq!(human_size(64 * 1024), "64 KiB");
        assert_eq!(human_size(512 * 1024 * 1024), "512 MiB");
        assert_eq!(human_size(1500), "1500 bytes");
    }

    #[test]
    fn every_kind_has_a_cap_under_a_gib() {
        for k in Kind::ALL {
            assert!(k.cap() > 0 && k.cap() <= 1024 * MIB, "{k:?}");
        }
    }
}
