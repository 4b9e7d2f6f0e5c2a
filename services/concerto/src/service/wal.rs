//! The learner's write-ahead log: every accepted batch is appended (as its protobuf encoding) before it
//! is acknowledged, so a kill -9 after an acknowledgement loses nothing: a restart loads the last
//! checkpoint and re-ingests the log written since. Records are `len u32 | crc32 u32 | bytes`; a torn
//! tail (the record being written when the process died, never acknowledged) is cut off on reading.
//!
//! Writes go to the page cache (no fsync per batch): they survive a process crash, not a power cut.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// Record header: length and CRC-32 of the payload, little-endian.
const HEAD: usize = 8;

pub struct Wal {
    dir: PathBuf,
    segment: u64,
    out: Option<BufWriter<File>>,
    enabled: bool,
}

pub fn segment_path(dir: &Path, n: u64) -> PathBuf {
    dir.join(format!("wal-{n:08}.log"))
}

/// Segments present in `dir`, ascending.
pub fn segments(dir: &Path) -> Result<Vec<u64>> {
    let mut v = Vec::new();
    if !dir.exists() {
        return Ok(v);
    }
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name().to_string_lossy().to_string();
        if let Some(n) = name
            .strip_prefix("wal-")
            .and_then(|s| s.strip_suffix(".log"))
            .and_then(|s| s.parse().ok())
        {
            v.push(n);
        }
    }
    v.sort_unstable();
    Ok(v)
}

/// Every whole record of one segment (a torn or corrupt tail ends the segment).
pub fn read_segment(path: &Path) -> Result<Vec<Vec<u8>>> {
    let mut r = BufReader::new(
        File::open(path).with_context(|| format!("cannot open {}", path.display()))?,
    );
    let mut out = Vec::new();
    loop {
        let mut head = [0u8; HEAD];
        if r.read_exact(&mut head).is_err() {
            break;
        }
        let len = u32::from_le_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let sum = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
        let mut buf = vec![0u8; len];
        if r.read_exact(&mut buf).is_err() || crc32fast::hash(&buf) != sum {
            tracing::warn!(path = %path.display(), "write-ahead log ends in a torn record (never acknowledged); ignoring it");
            break;
        }
        out.push(buf);
    }
    Ok(out)
}

impl Wal {
    /// Append to a new segment `segment` in `dir` (disabled: appends are no-ops).
    pub fn open(dir: &Path, segment: u64, enabled: bool) -> Result<Self> {
        std::fs::create_dir_all(dir)?;
        let mut w = Wal {
            dir: dir.to_path_buf(),
            segment,
            out: None,
            enabled,
        };
        if enabled {
            w.start(segment)?;
        }
        Ok(w)
    }

    fn start(&mut self, segment: u64) -> Result<()> {
        let p = segment_path(&self.dir, segment);
        let f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&p)
            .with_context(|| format!("cannot open {}", p.display()))?;
        self.out = Some(BufWriter::with_capacity(1 << 20, f));
        self.segment = segment;
        Ok(())
    }

    /// Append one record and hand it to the OS (before the batch is acknowledged).
    pub fn append(&mut self, bytes: &[u8]) -> Result<()> {
        let Some(out) = self.out.as_mut() else {
            return Ok(());
        };
        let len = u32::try_from(bytes.len()).context("write-ahead record over 4 GiB")?;
        out.write_all(&len.to_le_bytes())?;
        out.write_all(&crc32fast::hash(bytes).to_le_bytes())?;
        out.write_all(bytes)?;
        out.flush()?;
        Ok(())
    }

    /// Start segment `segment + 1`; returns the new segment number (records of older segments are
    /// covered by a checkpoint taken at this point and may be deleted once it is on disk).
    pub fn rotate(&mut self) -> Result<u64> {
        let next = self.segment + 1;
        if self.enabled {
            if let Some(mut o) = self.out.take() {
                o.flush()?;
            }
            self.start(next)?;
        } else {
            self.segment = next;
        }
        Ok(next)
    }

    /// Delete segments older than `keep_from`.
    pub fn prune(&self, keep_from: u64) -> Result<()> {
        for n in segments(&self.dir)? {
            if n < keep_from {
                std::fs::remove_file(segment_path(&self.dir, n))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_a_torn_tail_is_dropped() {
        let d = tempfile::tempdir().unwrap();
        let mut w = Wal::open(d.path(), 1, true).unwrap();
        w.append(b"one").unwrap();
        w.append(b"two").unwrap();
        drop(w);
        let p = segment_path(d.path(), 1);
        let mut f = OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(&[9, 0, 0, 0, 1, 2]).unwrap();
        assert_eq!(
            read_segment(&p).unwrap(),
            vec![b"one".to_vec(), b"two".to_vec()]
        );
        assert_eq!(segments(d.path()).unwrap(), vec![1]);
    }
}
