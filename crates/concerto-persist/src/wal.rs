//! The write-ahead log: every accepted batch is appended before it is acknowledged, so a restart
//! loads the last checkpoint and re-ingests what was acknowledged since.
//!
//! Layout: `wal/wal-<n, 8 digits>.log`, one segment per checkpoint interval. A segment is
//! `CCWAL\0\0\x02` then records `len u32 | !len u32 | crc32(payload) u32 | payload`, little-endian.
//! The complemented length lets a reader tell a damaged length field from a record cut short,
//! before it trusts the length for anything. A segment that does not start with the magic (the
//! first format had none) is damage at byte 0: a learner shut down cleanly leaves only an empty
//! newest segment, which reads as a torn tail.
//!
//! Reading draws the line etcd and Redis draw: only the newest segment may end in a *torn tail* —
//! a record (or the segment's magic) cut short at the very end of the file, or a run of zero bytes
//! to the end (a power cut's unwritten blocks). That record was being written when the process
//! died and was never acknowledged; it is cut ([`cut`]) and logged. Anything else — a CRC or
//! length error with bytes after it, a short record in an older segment — is [`Damage`] naming
//! the segment and the byte offset, and nothing after it is read: the caller refuses to serve the
//! experiment until an operator repairs it ([`plan_repair`] says what a repair drops).
//!
//! When the log reaches the disk is the operator's [`Fsync`] choice.

use std::io::{BufReader, BufWriter, Read, Write};

use bytes::{Buf, BufMut};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::{Damage, Disk, Fsync, OsDisk, PersistError};

pub const MAGIC: &[u8; 8] = b"CCWAL\0\0\x02";
/// `len`, `!len`, CRC.
const HEAD: usize = 12;
/// No batch is larger than the learner's message limit (64 MiB); a length beyond this is damage.
pub const MAX_RECORD: u64 = 256 << 20;

pub fn segment_path(dir: &Path, n: u64) -> PathBuf {
    dir.join(format!("wal-{n:08}.log"))
}

/// Segments present in `dir`, ascending.
pub fn segments(dir: &Path) -> Result<Vec<u64>, PersistError> {
    let mut v = Vec::new();
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(v),
        Err(e) => return Err(PersistError::io("cannot list", dir)(e)),
    };
    for e in rd {
        let e = e.map_err(PersistError::io("cannot list", dir))?;
        let name = e.file_name().to_string_lossy().to_string();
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

/// A torn tail found at the end of the newest segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Torn {
    /// Where the torn record (or the segment's magic) starts; the file is cut here.
    pub offset: u64,
    /// Bytes from there to the end of the file.
    pub bytes: u64,
}

/// What reading one segment found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SegmentEnd {
    /// Whole records read.
    pub records: u64,
    /// Offset just after the last whole record.
    pub end: u64,
    pub torn: Option<Torn>,
}

enum Step {
    Record(u64, Vec<u8>),
    End,
    Torn(u64),
    Bad(u64, String),
}

struct Reader<R> {
    r: R,
    size: u64,
    pos: u64,
}

impl<R: Read> Reader<R> {
    fn fill(&mut self, buf: &mut [u8]) -> std::io::Result<()> {
        self.r.read_exact(buf)?;
        self.pos += buf.len() as u64;
        Ok(())
    }

    /// The next record, or how the segment ends. `rest_zero` says whether every byte from an
    /// offset to the end is zero (for the power-cut tail).
    fn step(&mut self, rest_zero: &mut dyn FnMut(u64) -> bool) -> std::io::Result<Step> {
        let at = self.pos;
        let left = self.size - at;
        if left == 0 {
            return Ok(Step::End);
        }
        if left < HEAD as u64 {
            return Ok(Step::Torn(at));
        }
        let mut h = [0u8; HEAD];
        self.fill(&mut h)?;
        let mut hb = &h[..];
        let len = u64::from(hb.get_u32_le());
        let (check, sum) = (hb.get_u32_le(), hb.get_u32_le());
        if check != !(len as u32) {
            return Ok(if rest_zero(at) {
                Step::Torn(at)
            } else {
                Step::Bad(at, "the record's length field is damaged".into())
            });
        }
        if len > MAX_RECORD {
            return Ok(Step::Bad(
                at,
                format!("a record of {len} bytes is beyond any batch ({MAX_RECORD} at most)"),
            ));
        }
        let body = left - HEAD as u64;
        if len > body {
            // The length is checked against what the file holds before anything is allocated.
            return Ok(Step::Torn(at));
        }
        let mut buf = vec![0u8; len as usize];
        self.fill(&mut buf)?;
        if crc32fast::hash(&buf) != sum {
            return Ok(if rest_zero(at) {
                Step::Torn(at)
            } else {
                Step::Bad(at, format!("CRC mismatch in the record of {len} bytes"))
            });
        }
        Ok(Step::Record(at, buf))
    }
}

fn zero_from(path: &Path, at: u64) -> bool {
    let Ok(f) = std::fs::File::open(path) else {
        return false;
    };
    let mut r = BufReader::new(f);
    if std::io::copy(&mut (&mut r).take(at), &mut std::io::sink()).is_err() {
        return false;
    }
    let mut buf = [0u8; 8192];
    loop {
        match r.read(&mut buf) {
            Ok(0) => return true,
            Ok(n) if buf[..n].iter().all(|&b| b == 0) => {}
            _ => return false,
        }
    }
}

/// A reader past the magic; `None`: the file is shorter than the magic.
fn open_reader(path: &Path) -> Result<Option<Reader<BufReader<std::fs::File>>>, PersistError> {
    let f = std::fs::File::open(path).map_err(PersistError::io("cannot open", path))?;
    let size = f
        .metadata()
        .map_err(PersistError::io("cannot stat", path))?
        .len();
    let mut r = Reader {
        r: BufReader::with_capacity(1 << 20, f),
        size,
        pos: 0,
    };
    if size < MAGIC.len() as u64 {
        return Ok(None);
    }
    let mut m = [0u8; 8];
    r.fill(&mut m)
        .map_err(PersistError::io("cannot read", path))?;
    if &m != MAGIC {
        return Err(Damage::new(
            path,
            Some(0),
            "not a write-ahead-log segment of this format (no CCWAL magic; an older learner's log?)",
        )
        .into());
    }
    Ok(Some(r))
}

/// Read every whole record of one segment in order, handing each (with its offset) to `each`.
/// `newest`: this is the log's newest segment, the only one that may end in a torn tail. A
/// record `each` refuses stops the read with its error.
pub fn read_segment(
    path: &Path,
    newest: bool,
    mut each: impl FnMut(u64, &[u8]) -> Result<(), PersistError>,
) -> Result<SegmentEnd, PersistError> {
    let mut end = SegmentEnd::default();
    let size = std::fs::metadata(path)
        .map_err(PersistError::io("cannot stat", path))?
        .len();
    let Some(mut r) = open_reader(path)? else {
        // Shorter than the magic: a segment whose creation was cut short.
        return if newest {
            end.torn = Some(Torn {
                offset: 0,
                bytes: size,
            });
            Ok(end)
        } else {
            Err(Damage::new(path, Some(0), format!("{size} bytes: not a log segment")).into())
        };
    };
    end.end = r.pos;
    loop {
        let step = r
            .step(&mut |at| newest && zero_from(path, at))
            .map_err(PersistError::io("cannot read", path))?;
        match step {
            Step::Record(at, bytes) => {
                each(at, &bytes)?;
                end.records += 1;
                end.end = r.pos;
            }
            Step::End => return Ok(end),
            Step::Torn(at) if newest => {
                end.torn = Some(Torn {
                    offset: at,
                    bytes: size - at,
                });
                return Ok(end);
            }
            Step::Torn(at) => {
                return Err(Damage::new(
                    path,
                    Some(at),
                    format!(
                        "a record is cut short ({} bytes to the end) in a segment that is not the newest",
                        size - at
                    ),
                )
                .into());
            }
            Step::Bad(at, what) => return Err(Damage::new(path, Some(at), what).into()),
        }
    }
}

/// Cut a torn tail off: truncate the segment at `at` (or delete it if not even its magic is
/// whole), durably.
pub fn cut(path: &Path, at: u64) -> Result<(), PersistError> {
    if at < MAGIC.len() as u64 {
        std::fs::remove_file(path).map_err(PersistError::io("cannot delete", path))?;
    } else {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(PersistError::io("cannot open", path))?;
        f.set_len(at)
            .map_err(PersistError::io("cannot truncate", path))?;
        f.sync_all()
            .map_err(PersistError::io("cannot sync", path))?;
    }
    if let Some(d) = path.parent() {
        crate::sync_dir(d)?;
    }
    Ok(())
}

/// What truncating the log at its first damage would drop.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RepairPlan {
    pub damage: Damage,
    /// Segment truncated at `damage.offset`.
    pub segment: u64,
    /// Later segments deleted.
    pub later_segments: Vec<u64>,
    /// Records (acknowledged batches) dropped: the damaged one, those found intact after it in
    /// its segment, and every record of the later segments.
    pub batches: u64,
    /// Transitions of the dropped records that could still be decoded.
    pub transitions: u64,
    /// Dropped records whose transitions could not be counted (the damaged one at least).
    pub uncounted: u64,
}

/// Scan segments `from..` of `dir` for the first damage and say what truncating there drops.
/// `transitions` counts a record's transitions (`None`: it does not decode). `Ok(None)`: no
/// damage.
pub fn plan_repair(
    dir: &Path,
    from: u64,
    transitions: &dyn Fn(&[u8]) -> Option<u64>,
) -> Result<Option<RepairPlan>, PersistError> {
    let segs: Vec<u64> = segments(dir)?.into_iter().filter(|&n| n >= from).collect();
    let Some(&newest) = segs.last() else {
        return Ok(None);
    };
    for (i, &n) in segs.iter().enumerate() {
        let path = segment_path(dir, n);
        let damage = match read_segment(&path, n == newest, |_, _| Ok(())) {
            Ok(_) => continue,
            Err(PersistError::Damage(d)) => d,
            Err(e) => return Err(e),
        };
        let mut plan = RepairPlan {
            segment: n,
            later_segments: segs[i + 1..].to_vec(),
            batches: 1,
            transitions: 0,
            uncounted: 1,
            damage,
        };
        // After the damage: whatever still reads as a record (a resynchronising scan).
        let bytes = std::fs::read(&path).map_err(PersistError::io("cannot read", &path))?;
        let start = plan.damage.offset.unwrap_or(0) as usize + 1;
        for rec in resync(&bytes, start) {
            plan.batches += 1;
            match transitions(rec) {
                Some(t) => plan.transitions += t,
                None => plan.uncounted += 1,
            }
        }
        for &m in &plan.later_segments {
            let p = segment_path(dir, m);
            let r = read_segment(&p, m == newest, |_, rec| {
                plan.batches += 1;
                match transitions(rec) {
                    Some(t) => plan.transitions += t,
                    None => plan.uncounted += 1,
                }
                Ok(())
            });
            if let Err(PersistError::Damage(_)) = r {
                plan.uncounted += 1;
            } else {
                r?;
            }
        }
        return Ok(Some(plan));
    }
    Ok(None)
}

/// Records (current format) found in `bytes[start..]` by trying every offset.
fn resync(bytes: &[u8], start: usize) -> Vec<&[u8]> {
    let word = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let mut out = Vec::new();
    let mut at = start;
    while at + HEAD <= bytes.len() {
        let len = word(at) as usize;
        if word(at + 4) == !(len as u32) && len <= bytes.len() - at - HEAD {
            let body = &bytes[at + HEAD..at + HEAD + len];
            if crc32fast::hash(body) == word(at + 8) {
                out.push(body);
                at += HEAD + len;
                continue;
            }
        }
        at += 1;
    }
    out
}

/// Apply a [`RepairPlan`]: truncate the damaged segment at the damage, delete the later ones.
pub fn repair(dir: &Path, plan: &RepairPlan) -> Result<(), PersistError> {
    let path = segment_path(dir, plan.segment);
    cut(&path, plan.damage.offset.unwrap_or(0))?;
    for &m in &plan.later_segments {
        let p = segment_path(dir, m);
        std::fs::remove_file(&p).map_err(PersistError::io("cannot delete", &p))?;
    }
    crate::sync_dir(dir)
}

/// `--fsync interval`'s background fsync: one thread per log, one fsync at a time; a request
/// while one runs is dropped (the log stays dirty, the next tick asks again).
struct Background {
    tx: std::sync::mpsc::SyncSender<Box<dyn FnMut() -> std::io::Result<()> + Send>>,
}

impl Background {
    fn start(dir: &Path) -> Option<Background> {
        let (tx, rx) =
            std::sync::mpsc::sync_channel::<Box<dyn FnMut() -> std::io::Result<()> + Send>>(0);
        let dir = dir.display().to_string();
        std::thread::Builder::new()
            .name("wal-fsync".into())
            .spawn(move || {
                for mut sync in rx {
                    if let Err(e) = sync() {
                        tracing::error!(wal = %dir, "write-ahead log fsync failed: {e}");
                    }
                }
            })
            .ok()?;
        Some(Background { tx })
    }
}

/// The log's writer.
pub struct Wal<D: Disk = OsDisk> {
    disk: D,
    dir: PathBuf,
    segment: u64,
    out: Option<BufWriter<D::File>>,
    enabled: bool,
    fsync: Fsync,
    /// Appended since the last fsync.
    dirty: bool,
    last_sync: Instant,
    background: Option<Background>,
}

impl Wal<OsDisk> {
    /// Append to a new segment `segment` in `dir` (disabled: appends are no-ops).
    pub fn open(
        dir: &Path,
        segment: u64,
        enabled: bool,
        fsync: Fsync,
    ) -> Result<Self, PersistError> {
        Wal::open_on(OsDisk, dir, segment, enabled, fsync)
    }
}

impl<D: Disk> Wal<D> {
    pub fn open_on(
        disk: D,
        dir: &Path,
        segment: u64,
        enabled: bool,
        fsync: Fsync,
    ) -> Result<Self, PersistError> {
        std::fs::create_dir_all(dir).map_err(PersistError::io("cannot create", dir))?;
        let mut w = Wal {
            disk,
            dir: dir.to_path_buf(),
            segment,
            out: None,
            enabled,
            fsync,
            dirty: false,
            last_sync: Instant::now(),
            background: None,
        };
        if enabled && fsync == Fsync::Interval {
            w.background = Background::start(dir);
        }
        if enabled {
            w.start(segment)?;
        }
        Ok(w)
    }

    fn start(&mut self, segment: u64) -> Result<(), PersistError> {
        let p = segment_path(&self.dir, segment);
        let f = self
            .disk
            .append(&p)
            .map_err(PersistError::io("cannot open", &p))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        out.write_all(MAGIC)
            .and_then(|()| out.flush())
            .map_err(PersistError::io("cannot write", &p))?;
        self.out = Some(out);
        self.segment = segment;
        if self.fsync != Fsync::Never {
            self.sync()?;
            self.disk
                .sync_dir(&self.dir)
                .map_err(PersistError::io("cannot sync directory", &self.dir))?;
        }
        Ok(())
    }

    fn sync(&mut self) -> Result<(), PersistError> {
        if let Some(out) = self.out.as_mut() {
            self.disk.sync(out.get_mut()).map_err(PersistError::io(
                "cannot sync",
                &segment_path(&self.dir, self.segment),
            ))?;
        }
        self.dirty = false;
        self.last_sync = Instant::now();
        Ok(())
    }

    /// Append one record and hand it to the OS — and, with [`Fsync::Always`], to the disk —
    /// before the batch is acknowledged.
    pub fn append(&mut self, bytes: &[u8]) -> Result<(), PersistError> {
        let Some(out) = self.out.as_mut() else {
            return Ok(());
        };
        let p = || segment_path(&self.dir, self.segment);
        let len = u32::try_from(bytes.len())
            .ok()
            .filter(|&l| u64::from(l) <= MAX_RECORD)
            .ok_or_else(|| {
                PersistError::Invalid(format!("a write-ahead record of {} bytes", bytes.len()))
            })?;
        let mut head = [0u8; HEAD];
        let mut hb = &mut head[..];
        hb.put_u32_le(len);
        hb.put_u32_le(!len);
        hb.put_u32_le(crc32fast::hash(bytes));
        out.write_all(&head)
            .and_then(|()| out.write_all(bytes))
            .and_then(|()| out.flush())
            .map_err(|e| PersistError::io("cannot append to", &p())(e))?;
        self.dirty = true;
        match self.fsync {
            Fsync::Always => self.sync()?,
            Fsync::Interval if self.last_sync.elapsed() >= Fsync::INTERVAL => {
                self.sync_pending()?
            }
            _ => {}
        }
        Ok(())
    }

    /// [`Fsync::Interval`]: fsync what was appended since the last fsync — on the background
    /// thread where the disk allows it, so ingestion does not wait for the disk — (called about
    /// once an interval, so an idle log is on disk within it too).
    pub fn sync_pending(&mut self) -> Result<(), PersistError> {
        if self.fsync != Fsync::Interval || !self.dirty {
            return Ok(());
        }
        let job = match (&self.background, self.out.as_ref()) {
            (Some(_), Some(out)) => self.disk.background_sync(out.get_ref()),
            _ => None,
        };
        match (job, &self.background) {
            (Some(job), Some(bg)) => {
                // The bytes are the OS's already (every append flushes): a sync from here on
                // covers them. Busy: the next tick asks again.
                if bg.tx.try_send(job).is_ok() {
                    self.dirty = false;
                    self.last_sync = Instant::now();
                }
                Ok(())
            }
            _ => self.sync(),
        }
    }

    /// Start segment `segment + 1`; returns the new segment number (records of older segments are
    /// covered by a checkpoint taken at this point and may be deleted once it is on disk).
    pub fn rotate(&mut self) -> Result<u64, PersistError> {
        let next = self.segment + 1;
        if self.enabled {
            if self.fsync != Fsync::Never && self.dirty {
                self.sync()?;
            }
            self.out = None;
            self.start(next)?;
        } else {
            self.segment = next;
        }
        Ok(next)
    }

    /// Delete segments older than `keep_from`.
    pub fn prune(&self, keep_from: u64) -> Result<(), PersistError> {
        for n in segments(&self.dir)? {
            if n < keep_from {
                let p = segment_path(&self.dir, n);
                std::fs::remove_file(&p).map_err(PersistError::io("cannot delete", &p))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, seg: u64, recs: &[&[u8]]) -> PathBuf {
        let mut w = Wal::open(dir, seg, true, Fsync::Never).unwrap();
        for r in recs {
            w.append(r).unwrap();
        }
        segment_path(dir, seg)
    }

    fn read(p: &Path, newest: bool) -> Result<(Vec<Vec<u8>>, SegmentEnd), PersistError> {
        let mut v = Vec::new();
        let end = read_segment(p, newest, |_, b| {
            v.push(b.to_vec());
            Ok(())
        })?;
        Ok((v, end))
    }

    const RECS: [&[u8]; 3] = [b"first record", b"second", b"the third and last"];

    #[test]
    fn records_round_trip() {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), 1, &RECS);
        let (v, end) = read(&p, true).unwrap();
        assert_eq!(v, RECS.map(<[u8]>::to_vec));
        assert_eq!(end.torn, None);
        assert_eq!(end.end, std::fs::metadata(&p).unwrap().len());
        assert_eq!(segments(d.path()).unwrap(), vec![1]);
    }

    /// The last record cut at every byte of its length: every earlier record is read, the rest is
    /// a torn tail in the newest segment and damage in an older one.
    #[test]
    fn a_tail_cut_at_every_byte_is_torn_and_every_earlier_record_reads() {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), 1, &RECS);
        let whole = std::fs::read(&p).unwrap();
        let last_at = whole.len() - HEAD - RECS[2].len();
        for cut_at in last_at..whole.len() {
            std::fs::write(&p, &whole[..cut_at]).unwrap();
            let (v, end) = read(&p, true).unwrap();
            assert_eq!(
                v,
                RECS[..2].iter().map(|r| r.to_vec()).collect::<Vec<_>>(),
                "cut at {cut_at}"
            );
            let torn = (cut_at > last_at).then_some(Torn {
                offset: last_at as u64,
                bytes: (cut_at - last_at) as u64,
            });
            assert_eq!(end.torn, torn, "cut at {cut_at}");
            if cut_at > last_at {
                let e = read(&p, false).unwrap_err();
                assert_eq!(e.damage().unwrap().offset, Some(last_at as u64), "{e}");
            }
            cut(&p, last_at as u64).unwrap();
            assert_eq!(read(&p, false).unwrap().0.len(), 2);
        }
        // Not even the magic: the whole segment is torn, and cutting deletes it.
        std::fs::write(&p, &whole[..5]).unwrap();
        assert_eq!(
            read(&p, true).unwrap().1.torn,
            Some(Torn {
                offset: 0,
                bytes: 5
            })
        );
        cut(&p, 0).unwrap();
        assert!(!p.exists());
    }

    #[test]
    fn a_flipped_byte_anywhere_but_the_tail_is_damage_at_its_record() {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), 1, &RECS);
        let whole = std::fs::read(&p).unwrap();
        let second_at = (MAGIC.len() + HEAD + RECS[0].len()) as u64;
        let third_at = second_at as usize + HEAD + RECS[1].len();
        // Every byte of the second record: its length, its check, its CRC, its payload.
        for i in second_at as usize..third_at {
            let mut b = whole.clone();
            b[i] ^= 0x40;
            std::fs::write(&p, &b).unwrap();
            for newest in [true, false] {
                let e = read(&p, newest).unwrap_err();
                let dm = e.damage().unwrap_or_else(|| panic!("byte {i}: {e}"));
                assert_eq!(dm.offset, Some(second_at), "byte {i}: {e}");
                assert!(
                    e.to_string()
                        .contains("wal-00000001.log is damaged at byte"),
                    "{e}"
                );
            }
        }
        // The magic.
        let mut b = whole.clone();
        b[2] ^= 1;
        std::fs::write(&p, &b).unwrap();
        assert!(read(&p, true).is_err());
    }

    #[test]
    fn a_zero_filled_tail_is_torn_but_zeros_before_data_are_damage() {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), 1, &RECS);
        let mut b = std::fs::read(&p).unwrap();
        let n = b.len();
        b.extend_from_slice(&[0u8; 4096]);
        std::fs::write(&p, &b).unwrap();
        let (v, end) = read(&p, true).unwrap();
        assert_eq!(v.len(), 3);
        assert_eq!(end.torn.unwrap().offset, n as u64);
        b.extend_from_slice(b"x");
        std::fs::write(&p, &b).unwrap();
        assert!(read(&p, true).unwrap_err().damage().is_some());
    }

    #[test]
    fn a_huge_length_is_refused_before_allocating() {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), 1, &RECS);
        let mut b = std::fs::read(&p).unwrap();
        let at = MAGIC.len();
        let len = u32::MAX - 1;
        b[at..at + 4].copy_from_slice(&len.to_le_bytes());
        b[at + 4..at + 8].copy_from_slice(&(!len).to_le_bytes());
        std::fs::write(&p, &b).unwrap();
        let e = read(&p, true).unwrap_err();
        assert!(e.to_string().contains("beyond any batch"), "{e}");
    }

    #[test]
    fn a_segment_of_the_first_format_is_named_and_its_empty_newest_segment_is_torn() {
        let d = tempfile::tempdir().unwrap();
        let p = segment_path(d.path(), 3);
        let mut b = Vec::new();
        for r in RECS {
            b.extend_from_slice(&(r.len() as u32).to_le_bytes());
            b.extend_from_slice(&crc32fast::hash(r).to_le_bytes());
            b.extend_from_slice(r);
        }
        std::fs::write(&p, &b).unwrap();
        let e = read(&p, true).unwrap_err();
        assert!(e.to_string().contains("older learner"), "{e}");
        std::fs::write(&p, b"").unwrap();
        assert_eq!(
            read(&p, true).unwrap().1.torn,
            Some(Torn {
                offset: 0,
                bytes: 0
            })
        );
    }

    #[test]
    fn a_repair_plan_counts_what_it_drops_and_repair_leaves_a_readable_log() {
        let d = tempfile::tempdir().unwrap();
        let recs: Vec<Vec<u8>> = (0..10u8).map(|i| vec![i; 10 + i as usize]).collect();
        let refs: Vec<&[u8]> = recs.iter().map(Vec::as_slice).collect();
        write(d.path(), 1, &refs[..6]);
        write(d.path(), 2, &refs[6..]);
        let p1 = segment_path(d.path(), 1);
        let mut b = std::fs::read(&p1).unwrap();
        // Damage the payload of record 2 (0-based) of segment 1.
        let at2 = MAGIC.len() + 2 * HEAD + 10 + 11;
        b[at2 + HEAD + 3] ^= 0xff;
        std::fs::write(&p1, &b).unwrap();
        let count = |r: &[u8]| Some(r.len() as u64);
        let plan = plan_repair(d.path(), 1, &count)
            .unwrap()
            .expect("damage found");
        assert_eq!(plan.segment, 1);
        assert_eq!(plan.damage.offset, Some(at2 as u64));
        assert_eq!(plan.later_segments, vec![2]);
        // Records 2..10 are dropped: the damaged one (uncounted) and 3..10 (counted).
        assert_eq!(plan.batches, 8);
        assert_eq!(plan.uncounted, 1);
        assert_eq!(plan.transitions, (13..20).sum::<u64>());
        repair(d.path(), &plan).unwrap();
        assert_eq!(plan_repair(d.path(), 1, &count).unwrap(), None);
        assert_eq!(read(&p1, true).unwrap().0, recs[..2].to_vec());
        assert_eq!(segments(d.path()).unwrap(), vec![1]);
    }
}
