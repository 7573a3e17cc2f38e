//! The one error every config loader returns: which file, which key (dotted, `robot.start_q`, `limits.v_max[2]`),
//! what was found and what is allowed.
//!
//! Every loader (servo, mocap, planner, scene, tool description, episode) reads its file with [`read`], parses it
//! with [`parse_toml`] (the TOML parser's message and position are kept, sorted into [`ConfigErrorKind`]: syntax,
//! unknown key, missing key, wrong type) and reports a bad value with [`ConfigError::value`]. A crate with errors
//! of other kinds wraps this one (`#[from]`) in its own enum. [`Display`](core::fmt::Display) is one line naming the
//! file, the key and what is allowed.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Which of the ways a config can be unusable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ConfigErrorKind {
    /// The file cannot be read (missing, no permission, not UTF-8, larger than [`MAX_CONFIG_BYTES`]); `detail` is
    /// the OS error or what is wrong.
    Read,
    /// The text is not TOML; `detail` is the parser's message, `line`/`column` where.
    Syntax,
    /// A key the schema does not have; `found` is the key as written, `allowed` the keys allowed there.
    UnknownKey,
    /// A required key is absent.
    MissingKey,
    /// A value of the wrong type or shape (a string for a number, 7 numbers for 6, an unknown variant).
    WrongType,
    /// A value outside what is allowed (a range, a list of values, a count, a relation to another key).
    Value,
}

/// A config that cannot be used: file, key, what was found, what is allowed ([`Details`], read through
/// `Deref`: `e.file`, `e.key`, `e.allowed`). Boxed, so a `Result` carrying it stays one pointer wide.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError(Box<Details>);

/// What a [`ConfigError`] says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Details {
    /// The file, when known (a config built in memory has none).
    pub file: Option<PathBuf>,
    /// The key, dotted with indices (`obstacles[1].radius`), when known.
    pub key: Option<String>,
    /// What kind of problem.
    pub kind: ConfigErrorKind,
    /// The value (or key, for [`ConfigErrorKind::UnknownKey`]) that was found, as text.
    pub found: Option<String>,
    /// What is allowed there: a range (`1 to 500 Hz`, `[0, 1]`), the allowed values or keys, a count.
    pub allowed: Option<String>,
    /// 1-based line of the problem in the file, for errors the TOML parser found.
    pub line: Option<usize>,
    /// 1-based column, with `line`.
    pub column: Option<usize>,
    /// What the OS or the TOML parser said, verbatim (one line).
    pub detail: Option<String>,
}

impl std::ops::Deref for ConfigError {
    type Target = Details;
    fn deref(&self) -> &Details {
        &self.0
    }
}

impl std::ops::DerefMut for ConfigError {
    fn deref_mut(&mut self) -> &mut Details {
        &mut self.0
    }
}

impl ConfigError {
    /// A bad value at `key`: `found` is what the file has, `allowed` what it may have.
    pub fn value(
        key: impl Into<String>,
        found: impl fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        Self(Box::new(Details {
            file: None,
            key: Some(key.into()),
            kind: ConfigErrorKind::Value,
            found: Some(found.to_string()),
            allowed: Some(allowed.into()),
            line: None,
            column: None,
            detail: None,
        }))
    }

    /// A required key is absent (found after parsing, e.g. a key required only for one kind of shape).
    pub fn missing(key: impl Into<String>, allowed: impl Into<String>) -> Self {
        let mut e = Self::value(key, "", allowed);
        e.kind = ConfigErrorKind::MissingKey;
        e.found = None;
        e
    }

    /// The same error, naming `file` (the first file named wins: an error from an included file keeps its own).
    pub fn in_file(mut self, file: &Path) -> Self {
        if self.file.is_none() {
            self.file = Some(file.to_path_buf());
        }
        self
    }

    /// The same error with `prefix.` before its key (a section validated on its own, e.g. `planner.icem`).
    pub fn under(mut self, prefix: &str) -> Self {
        self.key = Some(match self.key.take() {
            Some(k) if !k.is_empty() => format!("{prefix}.{k}"),
            _ => prefix.to_string(),
        });
        self
    }

    /// `file` cannot be read.
    pub fn read(file: &Path, e: &std::io::Error) -> Self {
        Self(Box::new(Details {
            file: Some(file.to_path_buf()),
            key: None,
            kind: ConfigErrorKind::Read,
            found: None,
            allowed: None,
            line: None,
            column: None,
            detail: Some(e.to_string()),
        }))
    }

    /// The TOML parser's error on `text` (of `file`), sorted into a kind with the key it concerns.
    pub fn toml(file: Option<&Path>, text: &str, e: &toml::de::Error) -> Self {
        let message = e.message().trim().replace('\n', " ");
        let span = e.span();
        let (line, column) = match &span {
            Some(s) => {
                let (l, c) = position(text, s.start);
                (Some(l), Some(c))
            }
            None => (None, None),
        };
        let table = span
            .as_ref()
            .map(|s| table_at(text, s.start))
            .unwrap_or_default();
        // Text that is not even a TOML table is a syntax error; anything else the schema refused.
        let (kind, leaf, found, allowed) = if text.parse::<toml::Table>().is_err() {
            (ConfigErrorKind::Syntax, None, None, None)
        } else {
            classify(&message)
        };
        let key = match (kind, leaf) {
            // The parser names the field; the span gives the table it is in.
            (_, Some(leaf)) => Some(join(&table, &leaf)),
            (ConfigErrorKind::Syntax, None) => None,
            // The span points into the value; the key is the last `key =` before it.
            (_, None) => span
                .as_ref()
                .and_then(|s| key_before(text, s.start))
                .map(|k| join(&table, &k))
                .or_else(|| (!table.is_empty()).then_some(table)),
        };
        Self(Box::new(Details {
            file: file.map(Path::to_path_buf),
            key,
            kind,
            found,
            allowed,
            line,
            column,
            detail: Some(message),
        }))
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(file) = &self.file {
            write!(f, "{}: ", file.display())?;
        }
        if let (Some(l), Some(c)) = (self.line, self.column) {
            write!(f, "line {l}, column {c}: ")?;
        }
        match self.kind {
            ConfigErrorKind::Read => {
                return write!(f, "cannot read: {}", self.detail.as_deref().unwrap_or("?"));
            }
            ConfigErrorKind::Syntax => {
                return write!(
                    f,
                    "not valid TOML: {}",
                    self.detail.as_deref().unwrap_or("?")
                );
            }
            _ => {}
        }
        if let Some(k) = &self.key {
            write!(f, "key `{k}`: ")?;
        }
        match (self.kind, &self.detail) {
            // The parser's own words (they name the found value and what was expected).
            (_, Some(d)) => write!(f, "{d}"),
            (ConfigErrorKind::MissingKey, None) => write!(
                f,
                "missing; allowed {}",
                self.allowed.as_deref().unwrap_or("?")
            ),
            (_, None) => {
                if let Some(v) = &self.found {
                    write!(f, "got {v}; ")?;
                }
                write!(f, "allowed {}", self.allowed.as_deref().unwrap_or("?"))
            }
        }
    }
}

impl std::error::Error for ConfigError {}

/// Largest config file [`read`] accepts, bytes (1 MiB). The shipped scenes are a few kB; a file this large is a
/// mistake (or an attack), and reading it whole would cost its size in memory before the parser refuses it.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads `file` as text, or [`ConfigErrorKind::Read`]: missing, unreadable, not UTF-8, or larger than
/// [`MAX_CONFIG_BYTES`] (see [`read_text`]).
pub fn read(file: &Path) -> Result<String, ConfigError> {
    read_text(file, MAX_CONFIG_BYTES).map_err(|e| {
        let mut c = ConfigError::read(file, &e);
        if e.kind() == std::io::ErrorKind::FileTooLarge {
            c.allowed = Some(format!("at most {MAX_CONFIG_BYTES} bytes"));
        }
        c
    })
}

/// Reads `file` as UTF-8 text of at most `limit` bytes, for loaders with an error type of their own (a missing
/// file keeps [`std::io::ErrorKind::NotFound`]). At most `limit` + 1 bytes are read whatever the file's size, so
/// a FIFO or a file still growing is refused as well as a large one: [`std::io::ErrorKind::FileTooLarge`], "file
/// is N bytes; config files are limited to 1 MiB". Text that is not UTF-8 is
/// [`std::io::ErrorKind::InvalidData`].
pub fn read_text(file: &Path, limit: u64) -> std::io::Result<String> {
    use std::io::Read as _;
    let mut bytes = Vec::new();
    std::fs::File::open(file)?
        .take(limit.saturating_add(1))
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        // The size is asked only of a file already known to be too large, for the message; a FIFO says 0.
        let size = std::fs::metadata(file)
            .ok()
            .map(|m| m.len())
            .filter(|n| *n > limit)
            .map_or(format!("more than {limit} bytes"), |n| format!("{n} bytes"));
        return Err(std::io::Error::new(
            std::io::ErrorKind::FileTooLarge,
            format!(
                "file is {size}; config files are limited to {}",
                bytes_text(limit)
            ),
        ));
    }
    String::from_utf8(bytes)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e.utf8_error()))
}

/// `limit` as people say it: 1 MiB, 64 KiB, else bytes.
fn bytes_text(limit: u64) -> String {
    if limit >= 1 << 20 && limit.is_multiple_of(1 << 20) {
        format!("{} MiB", limit >> 20)
    } else if limit >= 1 << 10 && limit.is_multiple_of(1 << 10) {
        format!("{} KiB", limit >> 10)
    } else {
        format!("{limit} bytes")
    }
}

/// Parses TOML `text` (of `file`, when known) into `T`; errors keep the parser's message and position and name
/// the key.
pub fn parse_toml<T: DeserializeOwned>(file: Option<&Path>, text: &str) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::toml(file, text, &e))
}

/// 1-based (line, column) of byte `offset`.
fn position(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..floor_char(text, offset)];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn floor_char(text: &str, mut i: usize) -> usize {
    while i > 0 && !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn join(table: &str, leaf: &str) -> String {
    if table.is_empty() {
        leaf.to_string()
    } else {
        format!("{table}.{leaf}")
    }
}

/// (kind, field the message names, found, allowed) from serde's and toml's message wording.
fn classify(
    m: &str,
) -> (
    ConfigErrorKind,
    Option<String>,
    Option<String>,
    Option<String>,
) {
    let tick = |s: &str| -> Option<String> {
        let a = s.find('`')?;
        let b = s[a + 1..].find('`')?;
        Some(s[a + 1..a + 1 + b].to_string())
    };
    let expected = |s: &str| {
        s.split_once(", expected ")
            .map(|(_, e)| e.trim_start_matches("one of ").to_string())
    };
    if let Some(rest) = m.strip_prefix("unknown field ") {
        let field = tick(rest);
        let allowed = expected(rest).or_else(|| Some("no keys here".into()));
        return (ConfigErrorKind::UnknownKey, field.clone(), field, allowed);
    }
    if let Some(rest) = m.strip_prefix("missing field ") {
        return (
            ConfigErrorKind::MissingKey,
            tick(rest),
            None,
            Some("required".into()),
        );
    }
    if let Some(rest) = m.strip_prefix("duplicate field ") {
        return (
            ConfigErrorKind::WrongType,
            tick(rest),
            None,
            Some("the key once".into()),
        );
    }
    for p in [
        "invalid type: ",
        "invalid length ",
        "invalid value: ",
        "unknown variant ",
    ] {
        if let Some(rest) = m.strip_prefix(p) {
            let found = rest.split_once(", expected ").map_or(rest, |(f, _)| f);
            return (
                ConfigErrorKind::WrongType,
                None,
                Some(found.to_string()),
                expected(rest),
            );
        }
    }
    // A custom message from a deserializer (or a syntax error: the caller tells them apart).
    (ConfigErrorKind::WrongType, None, None, None)
}

/// The dotted table path (`obstacles[2].motion`) that byte `offset` lies in: the last `[header]` or
/// `[[header]]` on or before its line, with the index of each array-of-tables element.
fn table_at(text: &str, offset: usize) -> String {
    let mut counts: Vec<(String, usize)> = Vec::new();
    let mut path = String::new();
    let mut start = 0;
    for line in text.split_inclusive('\n') {
        if start > offset {
            break;
        }
        start += line.len();
        let t = line.trim();
        let (array, inner) = if let Some(i) = t.strip_prefix("[[") {
            (true, i.split("]]").next().unwrap_or(""))
        } else if let Some(i) = t.strip_prefix('[') {
            (false, i.split(']').next().unwrap_or(""))
        } else {
            continue;
        };
        let segments: Vec<&str> = inner
            .split('.')
            .map(|s| s.trim().trim_matches('"'))
            .collect();
        let name = segments.join(".");
        if array {
            match counts.iter_mut().find(|(n, _)| *n == name) {
                Some((_, c)) => *c += 1,
                None => counts.push((name.clone(), 1)),
            }
        }
        // Each prefix that is an array of tables gets the index of its latest element.
        let mut p = String::new();
        let mut shown = String::new();
        for s in &segments {
            if !p.is_empty() {
                p.push('.');
                shown.push('.');
            }
            p.push_str(s);
            shown.push_str(s);
            if let Some((_, c)) = counts.iter().find(|(n, _)| *n == p) {
                shown.push_str(&format!("[{}]", c - 1));
            }
        }
        path = shown;
    }
    path
}

/// The key of the last `key = ` assignment that starts on or before byte `offset` (after the last header).
fn key_before(text: &str, offset: usize) -> Option<String> {
    let head = &text[..floor_char(text, offset.min(text.len()))];
    // The line the offset is on counts too: take it whole.
    let end = text[head.len()..]
        .find('\n')
        .map_or(text.len(), |i| head.len() + i);
    for line in text[..end].lines().rev() {
        let t = line.trim_start();
        if t.starts_with('[') && !t.contains('=') {
            return None;
        }
        if let Some((k, _)) = t.split_once('=') {
            let k = k.trim();
            if !k.is_empty()
                && k.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "_-.\"".contains(c))
            {
                return Some(k.replace('"', ""));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct File {
        robot: Robot,
        #[serde(default)]
        obstacles: Vec<Obstacle>,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Robot {
        host: String,
        #[serde(default, deserialize_with = "crate::exact::option_array")]
        start_q: Option<[f64; 6]>,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Obstacle {
        radius: f64,
    }

    fn parse(text: &str) -> ConfigError {
        parse_toml::<File>(Some(Path::new("x.toml")), text).unwrap_err()
    }

    #[test]
    fn an_unknown_key_names_its_table_and_the_allowed_keys() {
        let e = parse("[robot]\nhost = \"h\"\nhots = 1\n");
        assert_eq!(e.kind, ConfigErrorKind::UnknownKey);
        assert_eq!(e.file.as_deref(), Some(Path::new("x.toml")));
        assert_eq!(e.key.as_deref(), Some("robot.hots"));
        assert_eq!(e.found.as_deref(), Some("hots"));
        assert!(e.allowed.as_deref().unwrap().contains("`host`"), "{e:?}");
        assert_eq!((e.line, e.column), (Some(3), Some(1)));
        let s = e.to_string();
        assert!(
            s.starts_with("x.toml: line 3, column 1: key `robot.hots`: unknown field"),
            "{s}"
        );
        assert!(!s.contains('\n'), "{s}");
    }

    #[test]
    fn a_wrong_type_in_an_array_of_tables_names_the_element() {
        let text =
            "[robot]\nhost = \"h\"\n[[obstacles]]\nradius = 1\n[[obstacles]]\nradius = \"big\"\n";
        let e = parse(text);
        assert_eq!(e.kind, ConfigErrorKind::WrongType);
        assert_eq!(e.key.as_deref(), Some("obstacles[1].radius"));
        assert!(e.found.as_deref().unwrap().contains("big"), "{e:?}");
        assert!(e.allowed.is_some(), "{e:?}");
        assert_eq!(e.line, Some(6));
    }

    #[test]
    fn a_wrong_length_names_the_key_and_the_count() {
        let e = parse("[robot]\nhost = \"h\"\nstart_q = [1, 2, 3]\n");
        assert_eq!(e.kind, ConfigErrorKind::WrongType);
        assert_eq!(e.key.as_deref(), Some("robot.start_q"));
        assert!(e.allowed.as_deref().unwrap().contains("exactly 6"), "{e:?}");
        assert!(e.to_string().contains("invalid length 3"), "{e}");
    }

    #[test]
    fn a_missing_key_and_a_syntax_error_and_a_missing_file() {
        let e = parse("[robot]\n");
        assert_eq!(e.kind, ConfigErrorKind::MissingKey);
        assert_eq!(e.key.as_deref(), Some("robot.host"));
        let e = parse("[robot\nhost = 1\n");
        assert_eq!(e.kind, ConfigErrorKind::Syntax);
        assert_eq!(e.line, Some(1));
        assert!(e.to_string().starts_with("x.toml: line 1, column "), "{e}");
        let e = read(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Read);
        assert!(
            e.to_string()
                .starts_with("/nonexistent/x.toml: cannot read: "),
            "{e}"
        );
    }

    #[test]
    fn a_bad_value_says_file_key_found_and_allowed() {
        let e = ConfigError::value("limits.v_max[2]", -1.0, "0.001 to 4 rad/s")
            .in_file(Path::new("servo.toml"));
        assert_eq!(
            e.to_string(),
            "servo.toml: key `limits.v_max[2]`: got -1; allowed 0.001 to 4 rad/s"
        );
        let e = ConfigError::value("beta", 9, "[0, 5]").under("planner.icem");
        assert_eq!(e.key.as_deref(), Some("planner.icem.beta"));
        assert_eq!(
            e.to_string(),
            "key `planner.icem.beta`: got 9; allowed [0, 5]"
        );
        let e = ConfigError::missing("obstacles[0].radius", "a number > 0 (m)");
        assert_eq!(e.kind, ConfigErrorKind::MissingKey);
        assert!(
            e.to_string().ends_with("missing; allowed a number > 0 (m)"),
            "{e}"
        );
    }

    fn temp(tag: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("urcem-config-read-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_50_mb_valid_toml_file_is_refused_naming_the_file_and_the_limit() {
        let dir = temp("big");
        let big = dir.join("big.toml");
        // Valid TOML (one key, then comments) of 50 MB.
        let mut text = String::from("name = \"big\"\n");
        let line = format!("# {}\n", "x".repeat(97));
        while text.len() < 50 << 20 {
            text.push_str(&line);
        }
        std::fs::write(&big, &text).unwrap();
        let e = read(&big).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Read);
        assert_eq!(e.file.as_deref(), Some(big.as_path()));
        assert_eq!(
            e.to_string(),
            format!(
                "{}: cannot read: file is {} bytes; config files are limited to 1 MiB",
                big.display(),
                text.len()
            )
        );
        assert_eq!(e.allowed.as_deref(), Some("at most 1048576 bytes"));
        // One byte under, at and over the limit.
        let mut edge = String::from("name = \"edge\"\n");
        edge.push_str(&"#".repeat(MAX_CONFIG_BYTES as usize - edge.len() - 1));
        edge.push('\n');
        assert_eq!(edge.len() as u64, MAX_CONFIG_BYTES);
        let at = dir.join("at.toml");
        std::fs::write(&at, &edge).unwrap();
        assert_eq!(read(&at).unwrap(), edge);
        std::fs::write(&at, format!("{edge}\n")).unwrap();
        assert!(
            read(&at)
                .unwrap_err()
                .to_string()
                .contains("file is 1048577 bytes"),
            "one byte over"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_config_that_never_ends_is_read_only_up_to_the_limit() {
        // A FIFO has no size to check first: the reader must stop at the limit, not read until the writer stops.
        let dir = temp("fifo");
        let fifo = dir.join("endless.toml");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: `c` is a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let writer = {
            let fifo = fifo.clone();
            std::thread::spawn(move || {
                use std::io::Write as _;
                let mut f = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
                let line = [b'#'; 1024];
                let mut written = 0u64;
                // 8 MiB unless the reader hangs up first.
                while written < 8 << 20 && f.write_all(&line).is_ok() {
                    written += line.len() as u64;
                }
                written
            })
        };
        let e = read(&fifo).unwrap_err();
        let written = writer.join().unwrap();
        assert_eq!(e.kind, ConfigErrorKind::Read);
        assert!(
            e.to_string()
                .ends_with("file is more than 1048576 bytes; config files are limited to 1 MiB"),
            "{e}"
        );
        assert!(
            written < 8 << 20,
            "the reader read {written} bytes: all of them"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_config_that_is_not_utf8_is_a_read_error() {
        let dir = temp("utf8");
        let f = dir.join("latin1.toml");
        std::fs::write(&f, b"name = \"caf\xe9\"\n").unwrap();
        let e = read(&f).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Read);
        assert!(e.to_string().contains("invalid utf-8"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
