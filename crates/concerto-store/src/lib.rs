//! The policy store: published policy versions (flat f32 weights + a JSON metadata record) in an
//! embedded sled database on disk.
//!
//! sled 0.34 is unmaintained; everything goes through [`PolicyStore`]'s small API so another embedded
//! store (redb) can replace it without touching callers.
//!
//! Invariants: policy versions only grow (a put of a version ≤ the latest is refused); the weights and
//! metadata of a version are written in one transaction, so a version either exists whole or not at all.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use sled::Transactional;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("policy store at {path}: {source}")]
    Open { path: String, source: sled::Error },
    #[error("policy store: {0}")]
    Sled(#[from] sled::Error),
    #[error("policy store record is corrupt: {0}")]
    Corrupt(String),
    #[error("policy versions only grow: refusing version {version} (latest is {latest})")]
    NotNewer { version: u64, latest: u64 },
    #[error("policy store: cannot encode metadata: {0}")]
    Encode(#[from] serde_json::Error),
}

/// Versioned policies on disk.
#[derive(Debug, Clone)]
pub struct PolicyStore {
    db: sled::Db,
    meta: sled::Tree,
    weights: sled::Tree,
    info: sled::Tree,
}

/// sled 0.34 writes a snapshot as `snap.LSN.generating`, fsyncs it and renames it to `snap.LSN`,
/// but at open it reads the newest file starting with `snap.`, `.generating` ones included. A
/// process killed while writing one (seen: a learner killed right after creating an experiment)
/// leaves a store that sled calls corrupt although nothing in it is. An unfinished snapshot is
/// never needed: the one it would have replaced stays until the rename, and the log holds the rest,
/// so it is removed before sled opens the store.
fn remove_unfinished_snapshots(dir: &Path) -> std::io::Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        if let Some(n) = name
            && n.starts_with("snap.")
            && n.ends_with(".generating")
        {
            tracing::warn!(file = %path.display(), "removing an unfinished sled snapshot (its writer was stopped)");
            std::fs::remove_file(&path)?;
        }
    }
    Ok(())
}

fn key(v: u64) -> [u8; 8] {
    v.to_be_bytes()
}

fn f32s_to_bytes(w: &[f32]) -> Vec<u8> {
    use bytes::BufMut;
    let mut out = Vec::with_capacity(4 * w.len());
    for &v in w {
        out.put_f32_le(v);
    }
    out
}

fn bytes_to_f32s(b: &[u8]) -> Result<Vec<f32>, StoreError> {
    if !b.len().is_multiple_of(4) {
        return Err(StoreError::Corrupt(format!(
            "weight blob of {} bytes is not whole f32s",
            b.len()
        )));
    }
    use bytes::Buf;
    let mut r = b;
    Ok((0..b.len() / 4).map(|_| r.get_f32_le()).collect())
}

impl StoreError {
    /// Another process has the store open (sled locks its directory): not damage, and not to be
    /// touched until that process is gone.
    pub fn is_locked(&self) -> bool {
        match self {
            StoreError::Open { source, .. } | StoreError::Sled(source) => {
                source.to_string().contains("could not acquire lock")
            }
            _ => false,
        }
    }
}

impl PolicyStore {
    /// Open (or create) the store in directory `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let open_error = |source| StoreError::Open {
            path: path.display().to_string(),
            source,
        };
        remove_unfinished_snapshots(path).map_err(|e| open_error(sled::Error::Io(e)))?;
        let db = sled::open(path).map_err(open_error)?;
        Ok(PolicyStore {
            meta: db.open_tree("meta")?,
            weights: db.open_tree("weights")?,
            info: db.open_tree("info")?,
            db,
        })
    }

    /// The latest stored version.
    pub fn latest(&self) -> Result<Option<u64>, StoreError> {
        match self.meta.last()? {
            Some((k, _)) => {
                let b: [u8; 8] = k
                    .as_ref()
                    .try_into()
                    .map_err(|_| StoreError::Corrupt("version key is not 8 bytes".into()))?;
                Ok(Some(u64::from_be_bytes(b)))
            }
            None => Ok(None),
        }
    }

    /// Store one version atomically; `version` must be newer than every stored one.
    pub fn put<M: Serialize>(
        &self,
        version: u64,
        meta: &M,
        weights: &[f32],
    ) -> Result<(), StoreError> {
        if let Some(latest) = self.latest()?
            && version <= latest
        {
            return Err(StoreError::NotNewer { version, latest });
        }
        let m = serde_json::to_vec(meta)?;
        let w = f32s_to_bytes(weights);
        (&self.meta, &self.weights)
            .transaction(|(mt, wt)| {
                mt.insert(&key(version), m.as_slice())?;
                wt.insert(&key(version), w.as_slice())?;
                Ok::<(), sled::transaction::ConflictableTransactionError<()>>(())
            })
            .map_err(|e| match e {
                sled::transaction::TransactionError::Storage(s) => StoreError::Sled(s),
                sled::transaction::TransactionError::Abort(()) => {
                    StoreError::Corrupt("transaction aborted".into())
                }
            })?;
        Ok(())
    }

    /// Metadata of one version.
    pub fn meta<M: DeserializeOwned>(&self, version: u64) -> Result<Option<M>, StoreError> {
        match self.meta.get(key(version))? {
            Some(b) => Ok(Some(
                serde_json::from_slice(&b).map_err(|e| StoreError::Corrupt(e.to_string()))?,
            )),
            None => Ok(None),
        }
    }

    /// Weights of one version.
    pub fn weights(&self, version: u64) -> Result<Option<Vec<f32>>, StoreError> {
        match self.weights.get(key(version))? {
            Some(b) => Ok(Some(bytes_to_f32s(&b)?)),
            None => Ok(None),
        }
    }

    /// Every version's metadata, oldest first.
    pub fn list<M: DeserializeOwned>(&self) -> Result<Vec<M>, StoreError> {
        self.meta
            .iter()
            .map(|r| {
                let (_, v) = r?;
                serde_json::from_slice(&v).map_err(|e| StoreError::Corrupt(e.to_string()))
            })
            .collect()
    }

    /// Run-level record (e.g. the actor spec every version shares), by name.
    pub fn set_info<M: Serialize>(&self, name: &str, value: &M) -> Result<(), StoreError> {
        self.info
            .insert(name.as_bytes(), serde_json::to_vec(value)?)?;
        Ok(())
    }

    pub fn info<M: DeserializeOwned>(&self, name: &str) -> Result<Option<M>, StoreError> {
        match self.info.get(name.as_bytes())? {
            Some(b) => Ok(Some(
                serde_json::from_slice(&b).map_err(|e| StoreError::Corrupt(e.to_string()))?,
            )),
            None => Ok(None),
        }
    }

    /// Make everything written so far durable.
    pub fn flush(&self) -> Result<(), StoreError> {
        self.db.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_cut_short_by_a_kill_does_not_make_the_store_unreadable() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = PolicyStore::open(dir.path()).unwrap();
            s.put(1, &serde_json::json!({"branch": "init"}), &[1.0, -2.5])
                .unwrap();
            s.flush().unwrap();
        }
        // What a process killed inside sled's write_snapshot leaves: a partial file that sorts
        // after every finished snapshot.
        let partial = dir.path().join("snap.FFFFFFFFFFFFFFFF.generating");
        std::fs::write(&partial, [7u8; 40]).unwrap();
        let s = PolicyStore::open(dir.path()).unwrap();
        assert_eq!(s.latest().unwrap(), Some(1));
        assert!(!partial.exists());
    }

    #[test]
    fn versions_round_trip_and_only_grow() {
        let dir = tempfile::tempdir().unwrap();
        let s = PolicyStore::open(dir.path()).unwrap();
        assert_eq!(s.latest().unwrap(), None);
        s.put(1, &serde_json::json!({"branch": "init"}), &[1.0, -2.5])
            .unwrap();
        s.put(2, &serde_json::json!({"branch": "sac"}), &[3.0])
            .unwrap();
        assert!(matches!(
            s.put(2, &serde_json::json!({}), &[0.0]),
            Err(StoreError::NotNewer {
                version: 2,
                latest: 2
            })
        ));
        assert_eq!(s.latest().unwrap(), Some(2));
        assert_eq!(s.weights(1).unwrap().unwrap(), vec![1.0, -2.5]);
        let all: Vec<serde_json::Value> = s.list().unwrap();
        assert_eq!(all.len(), 2);
        drop(s);
        let s = PolicyStore::open(dir.path()).unwrap();
        assert_eq!(s.latest().unwrap(), Some(2), "survives reopening");
        assert_eq!(s.weights(2).unwrap().unwrap(), vec![3.0]);
    }
}
