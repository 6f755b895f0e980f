//! Errors that point into the scene file: file, line and column, key, value, and what is allowed.

use std::fmt;
use std::path::PathBuf;
use toml_edit::{ImDocument, Item, Table};

#[derive(Debug, Clone)]
pub struct SceneError {
    pub file: PathBuf,
    pub key: Option<String>,
    pub value: Option<String>,
    pub message: String,
    /// 1-based line and column
    pub location: Option<(usize, usize)>,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some((l, c)) = self.location {
            write!(f, ":{l}:{c}")?;
        }
        write!(f, ": ")?;
        match (&self.key, &self.value) {
            (Some(k), Some(v)) => write!(f, "`{k}` = {v}: ")?,
            (Some(k), None) => write!(f, "`{k}`: ")?,
            _ => {}
        }
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for SceneError {}

/// The scene text after overrides (what is read), and the file as written (where keys are
/// located for messages: an override inserted in the middle of a table shifts every later
/// line of the rendered text, so lines are only ever taken from the file itself).
pub struct Source {
    pub file: PathBuf,
    pub text: String,
    doc: Option<ImDocument<String>>,
    written: Option<(String, ImDocument<String>)>,
    /// keys set by `--set`: their line numbers would point at nothing the user wrote
    overridden: Vec<String>,
}

/// Longest value echoed back in a message (characters).
const MAX_SHOWN_VALUE: usize = 60;

/// A value as a message shows it: in full up to [`MAX_SHOWN_VALUE`] characters.
pub fn shown(value: &str) -> String {
    // a long number reads better in exponent form (1e308, not 309 digits)
    if value.len() > 15 {
        if let Ok(x) = value.parse::<f64>() {
            return format!("{x:e}");
        }
    }
    let n = value.chars().count();
    if n <= MAX_SHOWN_VALUE {
        value.to_string()
    } else {
        let head: String = value.chars().take(MAX_SHOWN_VALUE - 20).collect();
        let tail: String = value.chars().skip(n - 12).collect();
        format!("{head}...{tail} ({n} characters)")
    }
}

/// serde's type names as a scene's user reads them ("expected f64" is "expected a number").
fn plain_types(message: &str) -> String {
    message
        .replace("expected f64", "expected a number")
        .replace("expected i64", "expected an integer")
        .replace("expected u64", "expected a non-negative integer")
        .replace("expected a boolean", "expected true or false")
}

impl Source {
    pub fn new(file: PathBuf, text: String) -> Self {
        let doc = ImDocument::parse(text.clone()).ok();
        Self { file, text, doc, written: None, overridden: Vec::new() }
    }

    /// Overrides were applied: `keys` were set by `--set` on the file's text `written`.
    pub fn with_overrides(mut self, keys: Vec<String>, written: &str) -> Self {
        if !keys.is_empty() {
            self.written = ImDocument::parse(written.to_string()).ok().map(|d| (written.to_string(), d));
        }
        self.overridden = keys;
        self
    }

    /// Whether `key` was set by `--set`, itself or through a table that contains it.
    fn is_overridden(&self, key: &str) -> bool {
        self.overridden.iter().any(|k| k == key || key.strip_prefix(k.as_str()).is_some_and(|r| r.starts_with('.')))
    }

    fn line_col(&self, offset: usize) -> (usize, usize) {
        let text = self.written.as_ref().map(|w| &w.0).unwrap_or(&self.text);
        let before = &text[..offset.min(text.len())];
        let line = before.matches('\n').count() + 1;
        let col = before.len() - before.rfind('\n').map(|p| p + 1).unwrap_or(0) + 1;
        (line, col)
    }

    /// Line and column of the value at `key` (dotted path), or of the nearest table on it.
    pub fn locate(&self, key: &str) -> Option<(usize, usize)> {
        if self.is_overridden(key) {
            return None;
        }
        let doc = match &self.written {
            Some((_, d)) => d,
            None => self.doc.as_ref()?,
        };
        let mut table: &Table = doc.as_table();
        let mut best = None;
        for part in key.split('.') {
            let (k, item) = table.get_key_value(part)?;
            let span = item.span().or_else(|| k.span());
            if let Some(s) = span {
                best = Some(s.start);
            }
            match item {
                Item::Table(t) => table = t,
                _ => break,
            }
        }
        best.map(|o| self.line_col(o))
    }

    /// The dotted key whose key or value contains byte `offset` (deepest match).
    pub fn key_at(&self, offset: usize) -> Option<String> {
        fn walk(t: &Table, prefix: &str, offset: usize, out: &mut Option<String>) {
            for (k, item) in t.iter() {
                let path = if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
                let key_span = t.key(k).and_then(|key| key.span());
                let hit = |s: Option<std::ops::Range<usize>>| s.is_some_and(|s| s.contains(&offset));
                if hit(key_span) || (!item.is_table() && hit(item.span())) {
                    *out = Some(path.clone());
                }
                if let Item::Table(sub) = item {
                    if hit(sub.span()) && out.is_none() {
                        *out = Some(path.clone());
                    }
                    walk(sub, &path, offset, out);
                }
            }
        }
        let mut out = None;
        walk(self.doc.as_ref()?.as_table(), "", offset, &mut out);
        out
    }

    pub fn error(&self, key: &str, value: impl fmt::Display, message: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.clone(),
            key: Some(key.to_string()),
            value: Some(shown(&value.to_string())),
            location: self.locate(key),
            message: self.annotate(key, message.into()),
        }
    }

    fn annotate(&self, key: &str, message: String) -> String {
        if self.is_overridden(key) {
            format!("{message} (value given with --set)")
        } else {
            message
        }
    }

    pub fn error_key(&self, key: &str, message: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.clone(),
            key: Some(key.to_string()),
            value: None,
            location: self.locate(key),
            message: self.annotate(key, message.into()),
        }
    }

    /// A serde/TOML error, with the key found from its span.
    pub fn from_toml(&self, e: &toml::de::Error) -> SceneError {
        let span = e.span();
        let key = span.as_ref().and_then(|s| self.key_at(s.start));
        // the span is in the rendered text: locate the key in the file instead
        let location = match (&key, &self.written) {
            (Some(k), _) => self.locate(k),
            (None, None) => span.map(|s| self.line_col(s.start)),
            (None, Some(_)) => None,
        };
        SceneError {
            file: self.file.clone(),
            location,
            message: match &key {
                Some(k) => self.annotate(k, plain_types(e.message().trim())),
                None => plain_types(e.message().trim()),
            },
            key,
            value: None,
        }
    }
}
