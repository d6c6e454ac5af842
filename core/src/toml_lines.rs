//! Line numbers inside TOML text, so a config error names its line (serde's spans give
//! byte offsets; validation after parsing knows only the key).

/// 1-based line of a byte offset.
pub fn line_of_offset(text: &str, offset: usize) -> u64 {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count() as u64
        + 1
}

/// 1-based line of `key = …` for a dotted `table.key` (top level without a dot), or of
/// the `[table.key]` header when the key names a table.
pub fn line_of_key(text: &str, full_key: &str) -> Option<u64> {
    let (table, key) = full_key.rsplit_once('.').unwrap_or(("", full_key));
    let mut current = String::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = name.trim().to_owned();
            if current == full_key {
                return Some(i as u64 + 1);
            }
        } else if current == table {
            if let Some((k, _)) = line.split_once('=') {
                if k.trim() == key {
                    return Some(i as u64 + 1);
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_keys_tables_and_offsets() {
        let t = "a = 1\n[imu]\n# c\ngyro_arw = 2 # deg\n[pipe]\nx = 3\n";
        assert_eq!(line_of_key(t, "a"), Some(1));
        assert_eq!(line_of_key(t, "imu.gyro_arw"), Some(4));
        assert_eq!(line_of_key(t, "pipe"), Some(5));
        assert_eq!(line_of_key(t, "pipe.y"), None);
        assert_eq!(line_of_offset(t, t.find("x =").unwrap()), 6);
    }
}
