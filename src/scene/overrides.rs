//! `--set key.path=value` overrides, applied to the TOML document before it is read, so
//! they are validated exactly like the file itself.

use toml_edit::{DocumentMut, Item, Table, Value};

/// Parse `key.path=value`. The value is read as a TOML value (number, bool, array,
/// quoted string); anything that is not valid TOML is taken as a bare string.
pub fn parse_override(spec: &str) -> Result<(Vec<String>, Value), String> {
    let (path, raw) = spec.split_once('=').ok_or_else(|| format!("--set {spec:?}: expected key.path=value"))?;
    let path: Vec<String> = path.trim().split('.').map(|s| s.trim().to_string()).collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(format!("--set {spec:?}: empty key in path"));
    }
    let raw = raw.trim();
    let value = raw.parse::<Value>().unwrap_or_else(|_| Value::from(raw.to_string()));
    Ok((path, value))
}

/// Set the value at `path`, creating tables on the way. An inline table given for a
/// table the file already has (`--set fluid={density=1.2}`) sets those keys in it and keeps
/// the others, as a `--set` of each key would: it never drops keys of the file.
pub fn apply(doc: &mut DocumentMut, path: &[String], value: Value) -> Result<(), String> {
    if let Value::InlineTable(given) = &value {
        if is_table(doc.as_table(), path) {
            for (key, v) in given.iter() {
                let mut sub = path.to_vec();
                sub.push(key.to_string());
                apply(doc, &sub, v.clone())?;
            }
            return Ok(());
        }
    }
    let mut table: &mut Table = doc.as_table_mut();
    for (k, key) in path.iter().enumerate() {
        if k + 1 == path.len() {
            table.insert(key, Item::Value(value));
            return Ok(());
        }
        let entry = table.entry(key).or_insert_with(|| Item::Table(Table::new()));
        if let Some(inline) = entry.as_inline_table().cloned() {
            *entry = Item::Table(inline.into_table());
        }
        table = entry
            .as_table_mut()
            .ok_or_else(|| format!("--set {}: `{}` is not a table", path.join("."), path[..=k].join(".")))?;
    }
    Ok(())
}

/// Whether `path` names a table (or an inline table) of the document.
fn is_table(root: &Table, path: &[String]) -> bool {
    let mut t: &dyn toml_edit::TableLike = root;
    for key in path {
        match t.get(key).and_then(|i| i.as_table_like()) {
            Some(next) => t = next,
            None => return false,
        }
    }
    true
}
