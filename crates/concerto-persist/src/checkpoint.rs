//! Incremental learner checkpoints: `DIR/experiments/ID/checkpoint/`.
//!
//! A checkpoint used to copy the whole replay ring (hundreds of MB) and write it out every time,
//! changed or not, while ingestion waited. The replay only ever grows at its head, so it is stored as
//! an append-only sequence of segments instead, and each checkpoint writes only what is new:
//!
//! - `state.bin` — everything but the replay rows, small (the networks and optimiser moments):
//!   `CCKSTATE` | u32 version (1) | u64 length | JSON [`Header`] (learner counters, worker ledger,
//!   first write-ahead-log segment not covered, best average reward, shapes, the replay ring's
//!   [`ReplayMark`] — capacity, rows ever pushed, length, write head — and the list of live
//!   segments with their row ranges and CRCs) | u64 length | SAC state bytes
//!   ([`concerto_sac::Sac::state_bytes`]: actor, critics, targets, optimiser states, log α,
//!   counters; the random streams derive from those counters) | u32 CRC-32 of everything before.
//!   Written with [`write_atomically`]: a crash mid-write leaves the previous `state.bin`.
//! - `replay-<first row, 20 digits>.seg` — rows `first .. first + rows` in push order (row `r` sits
//!   in ring slot `r % capacity`): `CCKRSEG\0` | u32 version (1) | u32 obs_dim | u32 act_dim |
//!   u32 0 | u64 first | u64 rows | per row `obs, action, reward, next_obs, done` as little-endian
//!   f32 | trailer: u64 length of everything before the trailer | u32 CRC-32 of everything before
//!   it (the length included). A checkpoint writes one segment holding only the rows pushed since
//!   the previous checkpoint (if more than `capacity` were, only the last `capacity`), or none if
//!   no row was pushed.
//!
//! Order of writes, so that the previous checkpoint stays valid wherever the process dies: the new
//! segment (`.seg.tmp`, fsync, rename, directory fsync) — its name is above every row the previous
//! `state.bin` lists, so it replaces nothing that one needs — then `state.bin`, then deletion of
//! every segment the new `state.bin` does not list (those whose rows the ring has all overwritten,
//! and leftovers of a checkpoint that died before its `state.bin`). Restore reads only the segments
//! `state.bin` lists, so segments beyond its row count are ignored.
//!
//! Every failure to read what was written is [`Damage`] naming the file (and the byte offset where
//! one applies); a missing `state.bin` or segment is damage too, because an experiment is
//! checkpointed when it is created.
//!
//! Restore rebuilds the ring exactly — each row in the slot it had, same write head, same length —
//! so sampling after a restore is what the uninterrupted ring would have drawn. A CRC mismatch, a
//! truncated, oversized or missing segment, or a segment list that does not cover the live rows is
//! an error naming the file; lengths are checked against the header's shapes and the file's size
//! before anything is allocated, and a segment is streamed in bounded chunks.
//!
//! Nothing is written when nothing changed since the last checkpoint this writer wrote or restored
//! (same header up to the write-ahead-log position, same SAC state bytes, no new rows):
//! [`Written::written`] says which, so the caller's duration metric counts real writes only.
//!
//! The single-file `checkpoint.bin` of earlier versions (magic `CCKPT001`) is not read: an
//! experiment directory holding one and no `checkpoint/state.bin` is refused with a message saying
//! so ([`Checkpointer::exists`]), rather than silently restarting it from nothing.
//!
//! Live segments are never merged: an experiment that gets a few rows per checkpoint interval for a
//! long time accumulates up to `capacity / rows-per-checkpoint` small segment files until the ring
//! wraps over them.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use bytes::Buf;
use concerto_experiment::WorkerReport;
use concerto_learner::{Learner, LearnerCheckpoint, LearnerConfig, LearnerCounters, Ledger};
use concerto_sac::{ObsLayout, ReplayBuffer, ReplayMark, ReplayRestore, SacConfig};
use serde::{Deserialize, Serialize};

use crate::atomic::write_atomically_with;
use crate::{Damage, PersistError, sync_dir, write_atomically};

/// The checkpoint folder inside an experiment directory.
pub const DIR: &str = "checkpoint";
const STATE: &str = "state.bin";
const LEGACY: &str = "checkpoint.bin";
const STATE_MAGIC: &[u8; 8] = b"CCKSTATE";
const SEG_MAGIC: &[u8; 8] = b"CCKRSEG\0";
const VERSION: u32 = 1;
/// magic, version, obs_dim, act_dim, reserved, first, rows.
const SEG_HEAD: u64 = 8 + 4 + 4 + 4 + 4 + 8 + 8;
/// u64 length + u32 CRC.
const SEG_TRAILER: u64 = 12;
/// Rows encoded or decoded at a time (bounds the buffers whatever a segment holds).
const CHUNK_ROWS: usize = 4096;
/// A `state.bin` is networks and counters; anything larger is not one of ours.
const MAX_STATE_BYTES: u64 = 1 << 30;

/// The state of a checkpoint besides the SAC bytes; JSON in `state.bin`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub counters: LearnerCounters,
    pub ledger: Ledger,
    /// First write-ahead-log segment not covered by this checkpoint.
    pub wal_from: u64,
    /// What each bench last reported (the experiment's figures survive a restart).
    #[serde(default)]
    pub reports: BTreeMap<u32, WorkerReport>,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Where the replay ring stood.
    pub replay: ReplayMark,
    /// The segments holding the ring's live rows, oldest first, contiguous.
    pub segments: Vec<Segment>,
}

impl Header {
    /// The caller's part of a header; [`Checkpointer::write`] fills in the counters, shapes, replay
    /// mark and segments from the learner's checkpoint.
    pub fn new(
        counters: LearnerCounters,
        ledger: Ledger,
        wal_from: u64,
        reports: BTreeMap<u32, WorkerReport>,
    ) -> Header {
        Header {
            counters,
            ledger,
            wal_from,
            reports,
            obs_dim: 0,
            act_dim: 0,
            replay: ReplayMark::default(),
            segments: Vec::new(),
        }
    }

    fn take_learner(&mut self, ck: &LearnerCheckpoint) {
        self.counters = ck.counters.clone();
        self.obs_dim = ck.replay.obs_dim as usize;
        self.act_dim = ck.replay.act_dim as usize;
        self.replay = ck.replay;
    }
}

/// One replay segment as `state.bin` lists it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// Index of its first row (push order).
    pub first: u64,
    /// Rows it holds.
    pub rows: u64,
    /// CRC-32 of the file up to its CRC (the value in its trailer).
    pub crc: u32,
}

/// What one [`Checkpointer::write`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Written {
    /// False: nothing changed since the last checkpoint, nothing was written.
    pub written: bool,
    /// Replay rows written (in the new segment).
    pub rows: u64,
    /// Bytes written (segment and `state.bin`).
    pub bytes: u64,
    /// Segment files deleted (overwritten in the ring, or leftovers).
    pub deleted: usize,
}

/// Writes an experiment's checkpoints and remembers the last one, so that the next writes only
/// what is new.
#[derive(Debug)]
pub struct Checkpointer {
    dir: PathBuf,
    /// Header and SAC state bytes of the checkpoint on disk (written or restored by this writer).
    last: Option<(Header, Vec<u8>)>,
}

pub fn segment_path(dir: &Path, first: u64) -> PathBuf {
    dir.join(format!("replay-{first:020}.seg"))
}

fn parse_segment_name(name: &str) -> Option<u64> {
    name.strip_prefix("replay-")?
        .strip_suffix(".seg")?
        .parse()
        .ok()
}

type Result<T, E = PersistError> = std::result::Result<T, E>;

fn damaged(path: &Path, offset: Option<u64>, what: impl Into<String>) -> PersistError {
    Damage::new(path, offset, what).into()
}

/// `Err(damage)` unless `cond`.
fn check(
    cond: bool,
    path: &Path,
    offset: Option<u64>,
    what: impl FnOnce() -> String,
) -> Result<()> {
    if cond {
        Ok(())
    } else {
        Err(damaged(path, offset, what()))
    }
}

fn row_bytes(od: u64, ad: u64) -> Option<u64> {
    (2 * od).checked_add(ad)?.checked_add(2)?.checked_mul(4)
}

impl Checkpointer {
    /// A writer for an experiment without a checkpoint yet (the first write writes every live row).
    pub fn new(experiment_dir: &Path) -> Checkpointer {
        Checkpointer {
            dir: experiment_dir.join(DIR),
            last: None,
        }
    }

    /// Whether `experiment_dir` holds a checkpoint to restore. A legacy `checkpoint.bin` without a
    /// `checkpoint/state.bin` is an error: starting afresh would replay the write-ahead log onto an
    /// empty learner.
    pub fn exists(experiment_dir: &Path) -> Result<bool> {
        if experiment_dir.join(DIR).join(STATE).exists() {
            return Ok(true);
        }
        let legacy = experiment_dir.join(LEGACY);
        if legacy.exists() {
            return Err(PersistError::Invalid(format!(
                "{} is a checkpoint in the old single-file format (CCKPT001), which this learner \
                 does not read; move it and the wal/ folder next to it away to restart the \
                 experiment from nothing",
                legacy.display()
            )));
        }
        Ok(false)
    }

    /// Check the checkpoint in `experiment_dir` whole — `state.bin` and every replay segment it
    /// lists, CRCs included — without building a learner (`learner repair`); returns its header.
    pub fn verify(experiment_dir: &Path) -> Result<Header> {
        let dir = experiment_dir.join(DIR);
        let state = dir.join(STATE);
        let (header, _) = read_state(&state)?;
        check_segment_list(&header, &state)?;
        let dims = (header.obs_dim, header.act_dim);
        for s in &header.segments {
            read_segment(&segment_path(&dir, s.first), s, dims, None)?;
        }
        Ok(header)
    }

    /// Restore the learner of `experiment_dir` (built from the same configuration as the one that
    /// was checkpointed): `state.bin`, then every listed segment's rows into the slots they had.
    /// Returns the header and a writer that continues from this checkpoint.
    pub fn restore(
        experiment_dir: &Path,
        cfg: LearnerConfig,
        sac_cfg: &SacConfig,
        layout: ObsLayout,
    ) -> Result<(Learner, Header, Checkpointer)> {
        let dir = experiment_dir.join(DIR);
        let state = dir.join(STATE);
        let (header, sac_state) = read_state(&state)?;
        check_segment_list(&header, &state)?;
        let ck = LearnerCheckpoint {
            counters: header.counters.clone(),
            sac_state,
            replay: header.replay,
        };
        let learner = Learner::restore(cfg, sac_cfg, layout, &ck, |r| {
            let dims = (r.obs_dim(), r.act_dim());
            for s in &header.segments {
                read_segment(&segment_path(&dir, s.first), s, dims, Some(&mut *r))?;
            }
            Ok::<(), PersistError>(())
        })?;
        let w = Checkpointer {
            dir,
            last: Some((header.clone(), ck.sac_state)),
        };
        Ok((learner, header, w))
    }

    /// True if writing `ck` with `header` would write nothing new: the checkpoint on disk has the
    /// same header (apart from its write-ahead-log position, which only matters for records taken
    /// after it — there are none if nothing changed), the same SAC state and the same rows.
    pub fn is_current(&self, ck: &LearnerCheckpoint, header: &Header) -> bool {
        let Some((last, sac)) = &self.last else {
            return false;
        };
        let mut h = header.clone();
        h.take_learner(ck);
        h.wal_from = last.wal_from;
        h.segments.clone_from(&last.segments);
        h == *last && *sac == ck.sac_state
    }

    /// Write a checkpoint of `ck` (taken from the learner that owns `replay`, with nothing pushed in
    /// between) unless it [`Checkpointer::is_current`]: the rows pushed since the previous
    /// checkpoint as one new segment, then `state.bin`, then deletion of the segments no longer
    /// listed. On error the previous checkpoint stays the valid one and the next call retries.
    pub fn write(
        &mut self,
        ck: &LearnerCheckpoint,
        replay: &ReplayBuffer,
        mut header: Header,
    ) -> Result<Written> {
        if self.is_current(ck, &header) {
            return Ok(Written::default());
        }
        let mark = ck.replay;
        if replay.mark() != mark {
            return Err(PersistError::Invalid(
                "the replay ring moved between the learner checkpoint and its write".into(),
            ));
        }
        header.take_learner(ck);
        let (prev_total, prev_segments) = match &self.last {
            Some((h, _)) => (h.replay.total, h.segments.clone()),
            None => (0, Vec::new()),
        };
        if mark.total < prev_total {
            return Err(PersistError::Invalid(format!(
                "replay went back from {prev_total} to {} rows since the last checkpoint",
                mark.total
            )));
        }
        std::fs::create_dir_all(&self.dir).map_err(PersistError::io("cannot create", &self.dir))?;
        let oldest = mark.oldest();
        let mut out = Written {
            written: true,
            ..Written::default()
        };
        header.segments = prev_segments
            .into_iter()
            .filter(|s| s.first + s.rows > oldest)
            .collect();
        let from = prev_total.max(oldest);
        if from < mark.total {
            let (seg, bytes) = write_segment(&self.dir, replay, from)?;
            out.rows = seg.rows;
            out.bytes += bytes;
            header.segments.push(seg);
        }
        out.bytes += write_state(&self.dir, &header, &ck.sac_state)?;
        let keep: Vec<u64> = header.segments.iter().map(|s| s.first).collect();
        self.last = Some((header, ck.sac_state.clone()));
        // The new checkpoint is in place; what follows only frees space, and whatever is left over
        // is deleted by the next checkpoint.
        match self.sweep(&keep) {
            Ok(n) => out.deleted = n,
            Err(e) => {
                tracing::warn!(dir = %self.dir.display(), "deleting old replay segments: {e}")
            }
        }
        Ok(out)
    }

    /// Delete every segment (and temporary file) not in `keep`.
    fn sweep(&self, keep: &[u64]) -> Result<usize> {
        let mut n = 0;
        let rd =
            std::fs::read_dir(&self.dir).map_err(PersistError::io("cannot list", &self.dir))?;
        for e in rd {
            let e = e.map_err(PersistError::io("cannot list", &self.dir))?;
            let name = e.file_name().to_string_lossy().to_string();
            let stale = match parse_segment_name(&name) {
                Some(first) => !keep.contains(&first),
                None => name.ends_with(".seg.tmp"),
            };
            if stale {
                std::fs::remove_file(e.path())
                    .map_err(PersistError::io("cannot delete", &e.path()))?;
                n += 1;
            }
        }
        if n > 0 {
            sync_dir(&self.dir)?;
        }
        Ok(n)
    }
}

/// Write rows `from .. total` of `replay` as a segment (atomically, as every file here is,
/// streamed in chunks of `CHUNK_ROWS`); returns its listing and size.
fn write_segment(dir: &Path, replay: &ReplayBuffer, from: u64) -> Result<(Segment, u64)> {
    let mark = replay.mark();
    let (od, ad) = (mark.obs_dim as usize, mark.act_dim as usize);
    let rows = mark.total - from;
    let path = segment_path(dir, from);
    let dim =
        |n: usize| u32::try_from(n).map_err(|_| PersistError::Invalid(format!("dimension {n}")));
    let (od32, ad32) = (dim(od)?, dim(ad)?);
    write_atomically_with(&path, |f| {
        let mut crc = crc32fast::Hasher::new();
        let mut len = 0u64;
        let mut put = |f: &mut BufWriter<File>, b: &[u8]| -> Result<()> {
            crc.update(b);
            len += b.len() as u64;
            f.write_all(b)
                .map_err(PersistError::io("cannot write", &path))
        };
        let mut head = Vec::with_capacity(SEG_HEAD as usize);
        head.extend_from_slice(SEG_MAGIC);
        head.extend_from_slice(&VERSION.to_le_bytes());
        head.extend_from_slice(&od32.to_le_bytes());
        head.extend_from_slice(&ad32.to_le_bytes());
        head.extend_from_slice(&0u32.to_le_bytes());
        head.extend_from_slice(&from.to_le_bytes());
        head.extend_from_slice(&rows.to_le_bytes());
        put(f, &head)?;
        let mut buf: Vec<f32> = Vec::with_capacity(CHUNK_ROWS * (2 * od + ad + 2));
        let mut written = 0u64;
        for run in replay.rows_since(from) {
            for start in (0..run.len()).step_by(CHUNK_ROWS) {
                buf.clear();
                for k in start..(start + CHUNK_ROWS).min(run.len()) {
                    buf.extend_from_slice(&run.obs[k * od..(k + 1) * od]);
                    buf.extend_from_slice(&run.act[k * ad..(k + 1) * ad]);
                    buf.push(run.rew[k]);
                    buf.extend_from_slice(&run.next_obs[k * od..(k + 1) * od]);
                    buf.push(run.done[k]);
                    written += 1;
                }
                put(f, bytemuck::cast_slice(&buf))?;
            }
        }
        if written != rows {
            return Err(PersistError::Invalid(format!(
                "replay lent {written} rows, expected {rows}"
            )));
        }
        let body = len;
        crc.update(&body.to_le_bytes());
        let sum = crc.finalize();
        let mut trailer = body.to_le_bytes().to_vec();
        trailer.extend_from_slice(&sum.to_le_bytes());
        f.write_all(&trailer)
            .map_err(PersistError::io("cannot write", &path))?;
        let seg = Segment {
            first: from,
            rows,
            crc: sum,
        };
        Ok((seg, body + SEG_TRAILER))
    })
}

/// Write `state.bin` (through the one atomic write); returns its size.
fn write_state(dir: &Path, header: &Header, sac_state: &[u8]) -> Result<u64> {
    let h = serde_json::to_vec(header)
        .map_err(|e| PersistError::Invalid(format!("encoding the checkpoint header: {e}")))?;
    let mut b = Vec::with_capacity(8 + 4 + 8 + h.len() + 8 + sac_state.len() + 4);
    b.extend_from_slice(STATE_MAGIC);
    b.extend_from_slice(&VERSION.to_le_bytes());
    b.extend_from_slice(&(h.len() as u64).to_le_bytes());
    b.extend_from_slice(&h);
    b.extend_from_slice(&(sac_state.len() as u64).to_le_bytes());
    b.extend_from_slice(sac_state);
    let sum = crc32fast::hash(&b);
    b.extend_from_slice(&sum.to_le_bytes());
    write_atomically(&dir.join(STATE), &b)?;
    Ok(b.len() as u64)
}

fn read_state(path: &Path) -> Result<(Header, Vec<u8>)> {
    let size = match std::fs::metadata(path) {
        Ok(m) => m.len(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(damaged(path, None, "the learner state is missing"));
        }
        Err(e) => return Err(PersistError::io("cannot open", path)(e)),
    };
    check(size <= MAX_STATE_BYTES, path, None, || {
        format!("{size} bytes is too large for a learner state")
    })?;
    let b = std::fs::read(path).map_err(PersistError::io("cannot read", path))?;
    check(b.len() >= 8 + 4 + 4, path, Some(b.len() as u64), || {
        "truncated".into()
    })?;
    let (body, tail) = b.split_at(b.len() - 4);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let mut c = Cursor::new(body);
    check(
        c.take(8) == Some(STATE_MAGIC.as_slice()),
        path,
        Some(0),
        || "not a concerto learner state".into(),
    )?;
    check(crc32fast::hash(body) == stored, path, None, || {
        "CRC mismatch (the file is damaged)".into()
    })?;
    let version = c.u32();
    check(version == Some(VERSION), path, Some(8), || {
        format!("version {version:?}, this learner reads {VERSION}")
    })?;
    let at = |c: &Cursor<'_>| Some(c.pos() as u64);
    let hl = c.u64().ok_or_else(|| damaged(path, at(&c), "truncated"))?;
    let h = c
        .take(hl)
        .ok_or_else(|| damaged(path, at(&c), format!("header length {hl} beyond the file")))?;
    let header: Header =
        serde_json::from_slice(h).map_err(|e| damaged(path, Some(20), format!("header: {e}")))?;
    let sl = c.u64().ok_or_else(|| damaged(path, at(&c), "truncated"))?;
    let sac = c
        .take(sl)
        .ok_or_else(|| {
            damaged(
                path,
                at(&c),
                format!("SAC state length {sl} beyond the file"),
            )
        })?
        .to_vec();
    check(c.pos() == body.len(), path, at(&c), || {
        "trailing bytes after the SAC state".into()
    })?;
    Ok((header, sac))
}

/// The header's segment list must cover the ring's live rows exactly, contiguously.
fn check_segment_list(h: &Header, state: &Path) -> Result<()> {
    let m = &h.replay;
    check(
        m.obs_dim as usize == h.obs_dim && m.act_dim as usize == h.act_dim,
        state,
        None,
        || {
            format!(
                "shapes {}/{} differ from the replay's {}/{}",
                h.obs_dim, h.act_dim, m.obs_dim, m.act_dim
            )
        },
    )?;
    check(m.len <= m.total && m.len <= m.capacity, state, None, || {
        format!("inconsistent replay mark {m:?}")
    })?;
    let (lo, hi) = (m.oldest(), m.total);
    let mut at: Option<u64> = None;
    for s in &h.segments {
        let end = s.first.checked_add(s.rows);
        check(
            s.rows >= 1 && s.rows <= m.capacity && end.is_some_and(|e| e <= hi),
            state,
            None,
            || {
                format!(
                    "replay segment {} ({} rows) lies outside rows 0..{hi}",
                    s.first, s.rows
                )
            },
        )?;
        match at {
            None => check(s.first <= lo && lo < s.first + s.rows, state, None, || {
                format!(
                    "the first replay segment starts at row {}, the oldest live row is {lo}",
                    s.first
                )
            })?,
            Some(a) => check(s.first == a, state, None, || {
                format!(
                    "replay segment {} does not follow the previous one (ends at {a})",
                    s.first
                )
            })?,
        }
        at = Some(s.first + s.rows);
    }
    let covered = at.unwrap_or(lo);
    check(covered == hi, state, None, || {
        format!("replay segments cover rows {lo}..{covered}, the ring holds {lo}..{hi}")
    })
}

/// Stream one listed segment of `(obs, action)` dimensions `dims` into the ring `r` (its rows below
/// the ring's oldest live row are read for the CRC only; without a ring, all are). Errors name
/// the file.
fn read_segment(
    path: &Path,
    s: &Segment,
    (od, ad): (usize, usize),
    mut r: Option<&mut ReplayRestore<'_>>,
) -> Result<()> {
    let overflow = || damaged(path, None, "size overflow");
    let rb = row_bytes(od as u64, ad as u64).ok_or_else(overflow)?;
    let body = s
        .rows
        .checked_mul(rb)
        .and_then(|d| d.checked_add(SEG_HEAD))
        .ok_or_else(overflow)?;
    let expected = body + SEG_TRAILER;
    let f = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(damaged(path, None, "replay segment is missing"));
        }
        Err(e) => return Err(PersistError::io("cannot open", path)(e)),
    };
    let size = f
        .metadata()
        .map_err(PersistError::io("cannot stat", path))?
        .len();
    check(size >= expected, path, Some(size), || {
        format!("replay segment is truncated: {size} bytes, expected {expected}")
    })?;
    check(size == expected, path, Some(expected), || {
        format!("replay segment has {size} bytes, expected {expected}")
    })?;
    let read_err = PersistError::io("cannot read", path);
    let mut f = BufReader::with_capacity(1 << 20, f);
    let mut crc = crc32fast::Hasher::new();
    let mut head = [0u8; SEG_HEAD as usize];
    if let Err(e) = f.read_exact(&mut head) {
        return Err(read_err(e));
    }
    crc.update(&head);
    let mut c = Cursor::new(&head);
    let fields = (
        c.take(8),
        c.u32(),
        c.u32(),
        c.u32(),
        c.u32(),
        c.u64(),
        c.u64(),
    );
    check(
        fields
            == (
                Some(SEG_MAGIC.as_slice()),
                Some(VERSION),
                Some(od as u32),
                Some(ad as u32),
                Some(0),
                Some(s.first),
                Some(s.rows),
            ),
        path,
        Some(0),
        || {
            format!(
                "the replay segment does not hold rows {}..{} of {od}/{ad}-dimensional transitions",
                s.first,
                s.first + s.rows
            )
        },
    )?;
    let width = 2 * od + ad + 2;
    let mut vals: Vec<f32> = vec![0.0; CHUNK_ROWS * width];
    // A bad row is reported only if the CRC holds (a damaged file is the likelier story).
    let mut bad_row: Option<(u64, String)> = None;
    let mut row = s.first;
    let end = s.first + s.rows;
    while row < end {
        let n = (end - row).min(CHUNK_ROWS as u64) as usize;
        let chunk = &mut vals[..n * width];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(chunk);
        if let Err(e) = f.read_exact(bytes) {
            return Err(PersistError::io("cannot read", path)(e));
        }
        crc.update(bytes);
        for v in chunk.chunks_exact(width) {
            if let Some(r) = r
                .as_mut()
                .filter(|r| bad_row.is_none() && row >= r.next_row())
            {
                let (obs, rest) = v.split_at(od);
                let (act, rest) = rest.split_at(ad);
                let (reward, rest) = (rest[0], &rest[1..]);
                let (next_obs, done) = rest.split_at(od);
                if let Err(e) = r.put_row(obs, act, reward, next_obs, done[0]) {
                    bad_row = Some((row, e.to_string()));
                }
            }
            row += 1;
        }
    }
    let mut trailer = [0u8; SEG_TRAILER as usize];
    if let Err(e) = f.read_exact(&mut trailer) {
        return Err(PersistError::io("cannot read", path)(e));
    }
    crc.update(&trailer[..8]);
    let computed = crc.finalize();
    let mut c = Cursor::new(&trailer);
    let (len, sum) = (c.u64(), c.u32());
    check(
        sum == Some(computed) && computed == s.crc && len == Some(body),
        path,
        None,
        || "replay segment: CRC mismatch (the file is damaged)".into(),
    )?;
    if let Some((row, e)) = bad_row {
        return Err(damaged(path, None, format!("row {row}: {e}")));
    }
    Ok(())
}

/// Little-endian reads over a byte slice with `bytes::Buf` (every length checked against what is
/// left), keeping the offset for the damage reports.
struct Cursor<'a> {
    b: &'a [u8],
    len: usize,
}

impl<'a> Cursor<'a> {
    fn new(b: &'a [u8]) -> Self {
        Cursor { b, len: b.len() }
    }
    fn pos(&self) -> usize {
        self.len - self.b.remaining()
    }
    fn take(&mut self, n: u64) -> Option<&'a [u8]> {
        let n = usize::try_from(n)
            .ok()
            .filter(|&n| n <= self.b.remaining())?;
        let (head, rest) = self.b.split_at(n);
        self.b = rest;
        Some(head)
    }
    fn u32(&mut self) -> Option<u32> {
        self.b.try_get_u32_le().ok()
    }
    fn u64(&mut self) -> Option<u64> {
        self.b.try_get_u64_le().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use concerto_learner::FlatBatch;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    const ROWS: usize = 20;

    fn configs(capacity: usize) -> (LearnerConfig, SacConfig, ObsLayout) {
        let sac = SacConfig {
            batch_size: 16,
            learning_starts: 32,
            replay_capacity: capacity,
            critic_hidden: vec![16, 16],
            concerto_hidden: 8,
            seed: 11,
            ..SacConfig::default()
        };
        (LearnerConfig::default(), sac, ObsLayout::new(2, 2))
    }

    fn learner(capacity: usize) -> Learner {
        let (l, s, layout) = configs(capacity);
        Learner::new(l, &s, layout).unwrap()
    }

    fn restore(dir: &Path, capacity: usize) -> Result<(Learner, Header, Checkpointer)> {
        let (l, s, layout) = configs(capacity);
        Checkpointer::restore(dir, l, &s, layout)
    }

    /// Batch `i` of the test stream (what a worker would send; the same for every learner).
    struct Owned {
        obs: Vec<f32>,
        act: Vec<f32>,
        rew: Vec<f32>,
        next: Vec<f32>,
        done: Vec<bool>,
    }

    fn batch(i: u64, od: usize) -> Owned {
        let mut r = StdRng::seed_from_u64(1000 + i);
        let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| r.random_range(-1.0..1.0)).collect() };
        let (obs, act, next) = (v(ROWS * od), v(ROWS * 4), v(ROWS * od));
        let rew = v(ROWS).iter().map(|x| -x.abs()).collect();
        let done = (0..ROWS)
            .map(|k| (k as u64 + i).is_multiple_of(17))
            .collect();
        Owned {
            obs,
            act,
            rew,
            next,
            done,
        }
    }

    /// Ingest batches `range` with the updates and publications owed after each (as the service
    /// and its write-ahead-log replay do).
    fn feed(l: &mut Learner, range: std::ops::Range<u64>, train: bool) {
        let od = l.obs_dim();
        for i in range {
            let b = batch(i, od);
            l.ingest_flat(&FlatBatch {
                count: ROWS,
                obs: &b.obs,
                action: &b.act,
                reward: &b.rew,
                next_obs: &b.next,
                done: &b.done,
            })
            .unwrap();
            if train {
                l.train().unwrap();
                while l.maybe_publish().unwrap().is_some() {}
            }
        }
    }

    fn bits(r: concerto_sac::Rows<'_>) -> Vec<u32> {
        [r.obs, r.act, r.rew, r.next_obs, r.done]
            .iter()
            .flat_map(|v| v.iter().map(|x| x.to_bits()))
            .collect()
    }

    fn assert_same(a: &Learner, b: &Learner, what: &str) {
        let (ca, cb) = (a.checkpoint(), b.checkpoint());
        assert_eq!(ca.counters, cb.counters, "{what}: counters");
        assert!(
            ca.sac_state == cb.sac_state,
            "{what}: SAC state bytes differ"
        );
        assert_eq!(ca.replay, cb.replay, "{what}: replay mark");
        assert!(
            bits(a.replay().storage()) == bits(b.replay().storage()),
            "{what}: replay slots differ"
        );
        assert_eq!(a.sac().num_updates(), b.sac().num_updates(), "{what}");
        assert_eq!(a.version(), b.version(), "{what}");
    }

    fn header(l: &Learner) -> Header {
        Header::new(
            l.checkpoint().counters,
            Ledger::default(),
            1,
            BTreeMap::new(),
        )
    }

    fn write(w: &mut Checkpointer, l: &Learner) -> Written {
        w.write(&l.checkpoint(), l.replay(), header(l)).unwrap()
    }

    fn files(dir: &Path) -> Vec<(String, u64, std::time::SystemTime)> {
        let mut v: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                let m = e.metadata().unwrap();
                (
                    e.file_name().to_string_lossy().to_string(),
                    m.len(),
                    m.modified().unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    }

    fn names(dir: &Path) -> Vec<String> {
        files(dir).into_iter().map(|f| f.0).collect()
    }

    /// (replay capacity, batches fed, checkpoints after batch k: (k, drop and restore?)).
    type Case = (usize, u64, &'static [(u64, bool)]);

    /// Learner A runs N batches uninterrupted; B is checkpointed after some of them (then either
    /// dropped and restored from disk, or kept with the same writer) and fed the rest, as the
    /// write-ahead-log replay would. Both must agree bit for bit.
    #[test]
    fn checkpoint_and_log_restore_equals_an_uninterrupted_run() {
        // (capacity, batches, checkpoints after batch k: (k, drop and restore?)).
        let cases: [Case; 3] = [
            // No wrap-around.
            (1000, 8, &[(5, true)]),
            // 20 rows a batch into 50 slots: 80 rows between the checkpoints (> capacity).
            (50, 12, &[(4, true), (8, true)]),
            // 64 slots: 40 rows since the first checkpoint (partial overwrite), then 80; the
            // second checkpoint by the same writer, the third by a restored one.
            (64, 12, &[(3, true), (5, false), (9, true)]),
        ];
        for (cap, n, cks) in cases {
            let what = format!("capacity {cap}, checkpoints {cks:?}");
            let mut a = learner(cap);
            feed(&mut a, 0..n, true);
            let d = tempfile::tempdir().unwrap();
            let mut b = learner(cap);
            let mut w = Checkpointer::new(d.path());
            let mut done = 0;
            for &(k, reopen) in cks {
                feed(&mut b, done..k, true);
                done = k;
                let out = write(&mut w, &b);
                assert!(out.written, "{what}");
                if reopen {
                    drop((b, w));
                    let (l, h, w2) = restore(d.path(), cap).unwrap();
                    assert_eq!(h.replay.total, k * ROWS as u64);
                    (b, w) = (l, w2);
                }
            }
            feed(&mut b, done..n, true);
            assert!(a.sac().num_updates() > 0, "{what}: training happened");
            assert_same(&a, &b, &what);
        }
    }

    #[test]
    fn a_checkpoint_with_nothing_new_writes_nothing() {
        let d = tempfile::tempdir().unwrap();
        let mut l = learner(100);
        feed(&mut l, 0..3, false);
        let mut w = Checkpointer::new(d.path());
        let first = write(&mut w, &l);
        assert!(first.written);
        assert_eq!(first.rows, 60);
        let dir = d.path().join(DIR);
        let before = files(&dir);
        assert_eq!(before.len(), 2, "{before:?}");
        std::thread::sleep(std::time::Duration::from_millis(20));
        assert!(w.is_current(&l.checkpoint(), &header(&l)));
        let again = write(&mut w, &l);
        assert_eq!(again, Written::default());
        assert_eq!(files(&dir), before, "nothing touched");
        // A restored writer knows what is on disk too.
        let (r, _, mut w2) = restore(d.path(), 100).unwrap();
        assert!(!write(&mut w2, &r).written);
        assert_eq!(files(&dir), before);
        // A new batch: only its rows are written.
        feed(&mut l, 3..4, false);
        let next = write(&mut w, &l);
        assert!(next.written);
        assert_eq!(next.rows, ROWS as u64);
        // Only the ledger changed: state.bin is rewritten, no segment.
        let mut h = header(&l);
        h.ledger.record(7, 1, 0);
        let ck = l.checkpoint();
        assert!(!w.is_current(&ck, &h));
        let out = w.write(&ck, l.replay(), h).unwrap();
        assert!(out.written);
        assert_eq!(out.rows, 0);
        assert_eq!(
            restore(d.path(), 100)
                .unwrap()
                .1
                .ledger
                .entry(7)
                .last_sequence,
            1
        );
    }

    /// A checkpoint with two segments (rows 0..60 and 60..100) in a fresh directory.
    fn two_segments() -> (tempfile::TempDir, Learner) {
        let d = tempfile::tempdir().unwrap();
        let mut l = learner(1000);
        let mut w = Checkpointer::new(d.path());
        feed(&mut l, 0..3, false);
        write(&mut w, &l);
        feed(&mut l, 3..5, false);
        write(&mut w, &l);
        (d, l)
    }

    fn restore_err(d: &Path) -> String {
        format!("{:#}", restore(d, 1000).err().expect("restore must fail"))
    }

    fn flip(p: &Path, at: usize) {
        let mut b = std::fs::read(p).unwrap();
        b[at] ^= 0x10;
        std::fs::write(p, b).unwrap();
    }

    #[test]
    fn damaged_or_missing_files_are_errors_naming_the_file() {
        let (d, l) = two_segments();
        let (r, _, _) = restore(d.path(), 1000).unwrap();
        assert_same(&l, &r, "intact");
        let dir = d.path().join(DIR);
        let seg = segment_path(&dir, 60);
        let seg_name = "replay-00000000000000000060.seg";
        assert!(seg.exists());

        // A flipped byte in state.bin.
        let (d, _) = two_segments();
        let state = d.path().join(DIR).join(STATE);
        flip(&state, 40);
        let e = restore_err(d.path());
        assert!(e.contains("state.bin") && e.contains("CRC"), "{e}");

        // A header length pointing far beyond the file, with a CRC that matches: refused before
        // anything that size is allocated.
        let (d, _) = two_segments();
        let state = d.path().join(DIR).join(STATE);
        let mut b = std::fs::read(&state).unwrap();
        b[12..20].copy_from_slice(&u64::MAX.to_le_bytes());
        let n = b.len() - 4;
        let sum = crc32fast::hash(&b[..n]);
        b[n..].copy_from_slice(&sum.to_le_bytes());
        std::fs::write(&state, b).unwrap();
        let e = restore_err(d.path());
        assert!(
            e.contains("state.bin") && e.contains("beyond the file"),
            "{e}"
        );

        // A flipped byte in a segment's rows, and in its header.
        for at in [SEG_HEAD as usize + 100, 30] {
            let (d, _) = two_segments();
            flip(&segment_path(&d.path().join(DIR), 60), at);
            let e = restore_err(d.path());
            assert!(e.contains(seg_name), "{e}");
        }
        let (d, _) = two_segments();
        flip(
            &segment_path(&d.path().join(DIR), 60),
            SEG_HEAD as usize + 100,
        );
        assert!(restore_err(d.path()).contains("CRC mismatch"));

        // A truncated segment.
        let (d, _) = two_segments();
        let p = segment_path(&d.path().join(DIR), 0);
        let len = std::fs::metadata(&p).unwrap().len();
        File::options()
            .write(true)
            .open(&p)
            .unwrap()
            .set_len(len - 7)
            .unwrap();
        let e = restore_err(d.path());
        assert!(
            e.contains("replay-00000000000000000000.seg") && e.contains("truncated"),
            "{e}"
        );

        // A missing segment.
        let (d, _) = two_segments();
        std::fs::remove_file(segment_path(&d.path().join(DIR), 60)).unwrap();
        let e = restore_err(d.path());
        assert!(e.contains(seg_name) && e.contains("missing"), "{e}");
    }

    #[test]
    fn overwritten_and_stray_segments_are_deleted_and_ignored() {
        let d = tempfile::tempdir().unwrap();
        let mut l = learner(50);
        let mut w = Checkpointer::new(d.path());
        let dir = d.path().join(DIR);
        let seg = |first: u64| format!("replay-{first:020}.seg");
        // Checkpoints at 20, 40, 60 rows: rows 10..60 live, all three segments needed.
        for k in 1..=3 {
            feed(&mut l, k - 1..k, false);
            write(&mut w, &l);
        }
        assert_eq!(
            names(&dir),
            vec![seg(0), seg(20), seg(40), "state.bin".to_string()]
        );
        // A segment beyond state.bin's rows (a checkpoint that died before its state.bin) and a
        // torn temporary file: restore ignores them.
        std::fs::write(dir.join(seg(60)), b"garbage").unwrap();
        std::fs::write(dir.join("replay-00000000000000000050.seg.tmp"), b"x").unwrap();
        let (r, _, _) = restore(d.path(), 50).unwrap();
        assert_same(&l, &r, "with strays");
        // 80 rows: rows 0..20 are all overwritten; its segment goes, and so does the torn
        // temporary file; the stray of row 60 is replaced by the real segment 60.. (renamed over it).
        feed(&mut l, 3..4, false);
        let out = write(&mut w, &l);
        assert_eq!(out.deleted, 2);
        assert_eq!(
            names(&dir),
            vec![seg(20), seg(40), seg(60), "state.bin".to_string()]
        );
        // 180 rows, 100 since the last checkpoint: one segment of the last 50 replaces them all.
        feed(&mut l, 4..9, false);
        let out = write(&mut w, &l);
        assert_eq!((out.rows, out.deleted), (50, 3));
        assert_eq!(names(&dir), vec![seg(130), "state.bin".to_string()]);
        let (r, h, _) = restore(d.path(), 50).unwrap();
        assert_eq!(h.segments.len(), 1);
        assert_same(&l, &r, "after wrap-around");
    }

    #[test]
    fn a_legacy_checkpoint_is_refused_with_a_reason() {
        let d = tempfile::tempdir().unwrap();
        assert!(!Checkpointer::exists(d.path()).unwrap());
        std::fs::write(d.path().join(LEGACY), b"CCKPT001").unwrap();
        let e = format!("{:#}", Checkpointer::exists(d.path()).unwrap_err());
        assert!(e.contains("checkpoint.bin") && e.contains("old"), "{e}");
    }

    /// Before/after figure for the docs (not a check): one checkpoint of a full default-size ring
    /// (1,000,000 rows of the default 36-float observations) with the single-file format this one
    /// replaced (`export_replay` copy + `checkpoint.bin`, reproduced here as it was), then with
    /// this one: the first checkpoint, one after 10,000 new rows, one with nothing new.
    /// `cargo test --release -p concerto checkpoint_timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn checkpoint_timing() {
        use std::time::Instant;
        let layout = concerto_rollout::RolloutConfig::default().layout();
        let sac = SacConfig {
            learning_starts: usize::MAX / 2,
            ..SacConfig::default()
        };
        let mut l = Learner::new(LearnerConfig::default(), &sac, layout).unwrap();
        let od = l.obs_dim();
        let rows = |l: &mut Learner, n: usize, seed: u64| {
            let b = batch(seed, od);
            for _ in 0..n / ROWS {
                l.ingest_flat(&FlatBatch {
                    count: ROWS,
                    obs: &b.obs,
                    action: &b.act,
                    reward: &b.rew,
                    next_obs: &b.next,
                    done: &b.done,
                })
                .unwrap();
            }
        };
        rows(&mut l, sac.replay_capacity, 0);
        let d = tempfile::tempdir().unwrap();

        // Before: the whole ring copied, then all of it written (legacy layout), fsync, rename.
        let t = Instant::now();
        let (state, e) = (l.sac().state_bytes(), l.sac().export_replay());
        let copied = t.elapsed();
        let tmp = d.path().join("checkpoint.tmp");
        {
            let mut w = std::io::BufWriter::with_capacity(1 << 20, File::create(&tmp).unwrap());
            w.write_all(b"CCKPT001").unwrap();
            let h = serde_json::to_vec(&header(&l)).unwrap();
            w.write_all(&(h.len() as u64).to_le_bytes()).unwrap();
            w.write_all(&h).unwrap();
            w.write_all(&(state.len() as u64).to_le_bytes()).unwrap();
            w.write_all(&state).unwrap();
            for v in [&e.obs, &e.act, &e.rew, &e.next_obs, &e.done] {
                for chunk in v.chunks(1 << 16) {
                    let bytes: Vec<u8> = chunk.iter().flat_map(|x| x.to_le_bytes()).collect();
                    w.write_all(&bytes).unwrap();
                }
            }
            w.into_inner().unwrap().sync_all().unwrap();
        }
        std::fs::rename(&tmp, d.path().join("checkpoint.bin")).unwrap();
        let old = t.elapsed();
        let old_size = std::fs::metadata(d.path().join("checkpoint.bin"))
            .unwrap()
            .len();
        drop(e);

        let mut w = Checkpointer::new(d.path());
        let t = Instant::now();
        let first = write(&mut w, &l);
        let first_t = t.elapsed();
        rows(&mut l, 10_000, 1);
        let t = Instant::now();
        let inc = write(&mut w, &l);
        let inc_t = t.elapsed();
        let t = Instant::now();
        let none = write(&mut w, &l);
        let none_t = t.elapsed();
        let t = Instant::now();
        let _ = restore_timing(d.path(), &sac, layout);
        let restore_t = t.elapsed();
        eprintln!(
            "old checkpoint.bin, full ring: {:.3} s ({:.3} s of it the export copy), {} bytes\n\
             new, first checkpoint: {:.3} s, {} rows, {} bytes\n\
             new, after 10,000 new rows: {:.4} s, {} rows, {} bytes\n\
             new, nothing new: {:.6} s, written = {}\n\
             restore of the new checkpoint: {:.3} s",
            old.as_secs_f64(),
            copied.as_secs_f64(),
            old_size,
            first_t.as_secs_f64(),
            first.rows,
            first.bytes,
            inc_t.as_secs_f64(),
            inc.rows,
            inc.bytes,
            none_t.as_secs_f64(),
            none.written,
            restore_t.as_secs_f64(),
        );
    }

    fn restore_timing(d: &Path, sac: &SacConfig, layout: ObsLayout) -> Learner {
        Checkpointer::restore(d, LearnerConfig::default(), sac, layout)
            .unwrap()
            .0
    }
}
