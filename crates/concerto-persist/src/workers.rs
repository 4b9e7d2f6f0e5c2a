//! An experiment's worker identities on disk: `workers.json` (the names table: name → worker id)
//! and `lease.key` (the 32 bytes leases are minted under). The rules that use them are
//! concerto-farm's; this is only their files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{Damage, PersistError, json, write_atomically};

const NAMES_FILE: &str = "workers.json";
const KEY_FILE: &str = "lease.key";

#[derive(Debug, Default, Serialize, Deserialize)]
struct NamesFile {
    names: BTreeMap<String, u32>,
}

/// The names file of the experiment in `dir`.
pub fn names_path(dir: &Path) -> PathBuf {
    dir.join(NAMES_FILE)
}

/// Write the empty names file and `key` for a new experiment in `dir` (also how repair resets
/// an unreadable names file: the key is kept if it reads).
pub fn create(dir: &Path, key: &[u8; 32]) -> Result<(), PersistError> {
    write_atomically(&dir.join(KEY_FILE), key)?;
    save_names(&names_path(dir), &BTreeMap::new())
}

/// Replace the names table at `path`, whole or not at all.
pub fn save_names(path: &Path, names: &BTreeMap<String, u32>) -> Result<(), PersistError> {
    json::write(
        path,
        &NamesFile {
            names: names.clone(),
        },
    )
}

/// The names table of the experiment in `dir`. It is written when the experiment is created, so a
/// missing or unreadable one is damage.
pub fn read_names(dir: &Path) -> Result<BTreeMap<String, u32>, PersistError> {
    let p = names_path(dir);
    match json::read::<NamesFile>(&p)? {
        Some(f) => Ok(f.names),
        None => Err(Damage::new(&p, None, "the worker names file is missing").into()),
    }
}

/// The experiment's lease key; `fresh` is written if an experiment from before leases were minted
/// lacks one (its old leases are then refused and its workers register again).
pub fn read_key(dir: &Path, fresh: impl FnOnce() -> [u8; 32]) -> Result<[u8; 32], PersistError> {
    let p = dir.join(KEY_FILE);
    match std::fs::read(&p) {
        Ok(b) => b.try_into().map_err(|b: Vec<u8>| {
            Damage::new(&p, None, format!("{} bytes, not a 32-byte key", b.len())).into()
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let k = fresh();
            write_atomically(&p, &k)?;
            Ok(k)
        }
        Err(e) => Err(PersistError::io("cannot read", &p)(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_key_read_back_and_a_missing_or_bad_file_is_damage() {
        let d = tempfile::tempdir().unwrap();
        assert!(read_names(d.path()).unwrap_err().damage().is_some());
        create(d.path(), &[7; 32]).unwrap();
        assert!(read_names(d.path()).unwrap().is_empty());
        let names = BTreeMap::from([("a".to_string(), 1), ("b".to_string(), 2)]);
        save_names(&names_path(d.path()), &names).unwrap();
        assert_eq!(read_names(d.path()).unwrap(), names);
        assert_eq!(read_key(d.path(), || [0; 32]).unwrap(), [7; 32]);
        std::fs::write(d.path().join(KEY_FILE), [1; 5]).unwrap();
        assert!(
            read_key(d.path(), || [0; 32])
                .unwrap_err()
                .damage()
                .is_some()
        );
        std::fs::write(names_path(d.path()), b"{\"names\": 3}").unwrap();
        assert!(read_names(d.path()).unwrap_err().damage().is_some());
    }

    #[test]
    fn a_missing_key_is_made_once() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(read_key(d.path(), || [9; 32]).unwrap(), [9; 32]);
        assert_eq!(read_key(d.path(), || [1; 32]).unwrap(), [9; 32]);
    }
}
