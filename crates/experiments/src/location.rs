//! Source positions inside a config file, so every error can name `file:line:column`.

use std::collections::BTreeMap;
use std::ops::Range;

use toml::de::{DeTable, DeValue};

/// 1-based line and column of a byte offset; researchers jump to it from their editor.
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

/// Byte spans of every key path in a TOML document (`decoder[1].params.delta`,
/// `sweep.pbs.delta[2]`), so semantic checks made after typed parsing can still point at the
/// offending value.
#[derive(Debug, Default, Clone)]
pub struct SpanIndex {
    spans: BTreeMap<String, Range<usize>>,
}

impl SpanIndex {
    /// Indexes `text`; a document that fails to parse gives an empty index (the typed parse
    /// reports that error with its own span).
    pub fn build(text: &str) -> Self {
        let mut index = SpanIndex::default();
        if let Ok(root) = DeTable::parse(text) {
            index.spans.insert(String::new(), root.span());
            index.walk_table("", root.get_ref());
        }
        index
    }

    fn walk_table(&mut self, prefix: &str, table: &DeTable<'_>) {
        for (key, value) in table {
            let path = if prefix.is_empty() {
                key.get_ref().to_string()
            } else {
                format!("{prefix}.{}", key.get_ref())
            };
            self.spans.insert(path.clone(), value.span());
            self.walk_value(&path, value.get_ref());
        }
    }

    fn walk_value(&mut self, path: &str, value: &DeValue<'_>) {
        match value {
            DeValue::Table(table) => self.walk_table(path, table),
            DeValue::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    let item_path = format!("{path}[{i}]");
                    self.spans.insert(item_path.clone(), item.span());
                    self.walk_value(&item_path, item.get_ref());
                }
            }
            _ => {}
        }
    }

    /// The span of `path`, else of its longest indexed ancestor (a missing key is reported
    /// at the table that should have held it).
    pub fn find(&self, path: &str) -> Range<usize> {
        let mut p = path.to_string();
        loop {
            if let Some(span) = self.spans.get(&p) {
                return span.clone();
            }
            match p.rfind(['.', '[']) {
                Some(i) => p.truncate(i),
                None => return self.spans.get("").cloned().unwrap_or(0..0),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_column_counts_from_one() {
        let text = "a = 1\nbb = 2\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(line_column(text, 6), (2, 1));
        assert_eq!(line_column(text, 11), (2, 6));
    }

    #[test]
    fn span_index_finds_nested_and_array_paths() {
        let text = "[[decoder]]\nname = \"a\"\n[[decoder]]\nname = \"b\"\nparams = { delta = 0.5 }\n[sweep]\nb.delta = [1, 2]\n";
        let idx = SpanIndex::build(text);
        let span = idx.find("decoder[1].params.delta");
        assert_eq!(&text[span], "0.5");
        let span = idx.find("sweep.b.delta[1]");
        assert_eq!(&text[span], "2");
        // A missing key falls back to its parent.
        let span = idx.find("decoder[1].params.missing");
        assert_eq!(&text[span], "{ delta = 0.5 }");
    }
}
