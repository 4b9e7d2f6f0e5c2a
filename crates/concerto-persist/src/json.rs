//! Small JSON records (an experiment's spec, its worker names): read with damage named, written
//! atomically.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::{Damage, PersistError, write_atomically};

/// `path` as a `T`; `Ok(None)` if there is no such file. Unparsable contents are [`Damage`] with
/// the byte offset where parsing stopped.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<Option<T>, PersistError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(PersistError::io("cannot read", path)(e)),
    };
    serde_json::from_slice(&bytes).map(Some).map_err(|e| {
        let offset = offset_of(&bytes, e.line(), e.column());
        Damage::new(
            path,
            Some(offset),
            format!("not the JSON this learner wrote ({e})"),
        )
        .into()
    })
}

/// `value` as pretty JSON in `path`, whole or not at all.
pub fn write<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), PersistError> {
    let bytes = serde_json::to_vec_pretty(value)
        .map_err(|e| PersistError::Invalid(format!("encoding {}: {e}", path.display())))?;
    write_atomically(path, &bytes)
}

/// The byte offset of serde_json's 1-based line and column.
fn offset_of(bytes: &[u8], line: usize, column: usize) -> u64 {
    let start: usize = bytes
        .split(|&b| b == b'\n')
        .take(line.saturating_sub(1))
        .map(|l| l.len() + 1)
        .sum();
    (start + column.saturating_sub(1)).min(bytes.len()) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_none_and_garbage_is_damage_at_its_offset() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.json");
        assert_eq!(read::<Vec<u32>>(&p).unwrap(), None);
        write(&p, &vec![1u32, 2]).unwrap();
        assert_eq!(read::<Vec<u32>>(&p).unwrap(), Some(vec![1, 2]));
        std::fs::write(&p, b"[\n  1,\n  x2\n]").unwrap();
        let e = read::<Vec<u32>>(&p).unwrap_err();
        let d = e.damage().expect("damage");
        assert_eq!(d.offset, Some(9), "{e}");
        assert!(e.to_string().contains("x.json is damaged at byte 9"), "{e}");
    }
}
