//! A simulated power cut: the write-ahead log written through a disk that forgets, at the moment
//! the power goes, every byte and every new file that was not fsynced (it may keep any prefix of
//! the unsynced bytes, as a real disk may). With `--fsync always`, every acknowledged record —
//! one whose `append` returned — is there after recovery; with `never`, some are not (which is
//! what makes the test able to fail).

use std::cell::RefCell;
use std::collections::HashMap;
use std::io;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use concerto_persist::wal::{self, Wal};
use concerto_persist::{Disk, Fsync};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

#[derive(Default)]
struct File {
    data: Vec<u8>,
    synced: usize,
    /// Its directory entry survives a power cut (its directory was fsynced after creation).
    entry_synced: bool,
}

#[derive(Default)]
struct Power {
    files: HashMap<PathBuf, File>,
    /// Bytes that may still be written before the power goes (`None`: it stays on).
    budget: Option<usize>,
}

#[derive(Clone, Default)]
struct SimDisk(Rc<RefCell<Power>>);

struct SimFile {
    path: PathBuf,
    power: Rc<RefCell<Power>>,
}

fn off() -> io::Error {
    io::Error::other("the power is off")
}

impl io::Write for SimFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut p = self.power.borrow_mut();
        let n = match p.budget {
            Some(0) => return Err(off()),
            Some(b) => buf.len().min(b),
            None => buf.len(),
        };
        if let Some(b) = p.budget.as_mut() {
            *b -= n;
        }
        p.files
            .get_mut(&self.path)
            .expect("open file")
            .data
            .extend_from_slice(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Disk for SimDisk {
    type File = SimFile;
    fn append(&self, path: &Path) -> io::Result<SimFile> {
        let mut p = self.0.borrow_mut();
        if p.budget == Some(0) {
            return Err(off());
        }
        p.files.entry(path.to_path_buf()).or_default();
        Ok(SimFile {
            path: path.to_path_buf(),
            power: self.0.clone(),
        })
    }
    fn sync(&self, f: &mut SimFile) -> io::Result<()> {
        let mut p = self.0.borrow_mut();
        if p.budget == Some(0) {
            return Err(off());
        }
        let file = p.files.get_mut(&f.path).expect("open file");
        file.synced = file.data.len();
        Ok(())
    }
    fn sync_dir(&self, dir: &Path) -> io::Result<()> {
        let mut p = self.0.borrow_mut();
        if p.budget == Some(0) {
            return Err(off());
        }
        for (path, f) in p.files.iter_mut() {
            if path.parent() == Some(dir) {
                f.entry_synced = true;
            }
        }
        Ok(())
    }
    fn background_sync(&self, _: &SimFile) -> Option<Box<dyn FnMut() -> io::Result<()> + Send>> {
        None
    }
}

impl SimDisk {
    /// What the disk holds after the power cut, written out as real files in `dir`.
    fn after_the_cut(&self, dir: &Path, rng: &mut StdRng) {
        for (path, f) in self.0.borrow().files.iter() {
            if !f.entry_synced {
                continue;
            }
            let kept = rng.random_range(f.synced..=f.data.len());
            std::fs::write(dir.join(path.file_name().unwrap()), &f.data[..kept]).unwrap();
        }
    }
}

/// Every record of the log in `dir`, as recovery reads it (torn tail cut).
fn recover(dir: &Path) -> Vec<Vec<u8>> {
    let segs = wal::segments(dir).unwrap();
    let mut out = Vec::new();
    for (i, n) in segs.iter().enumerate() {
        let p = wal::segment_path(dir, *n);
        let end = wal::read_segment(&p, i + 1 == segs.len(), |_, r| {
            out.push(r.to_vec());
            Ok(())
        })
        .unwrap_or_else(|e| panic!("recovery must not find damage: {e}"));
        if let Some(t) = end.torn {
            wal::cut(&p, t.offset).unwrap();
        }
    }
    out
}

type Records = Vec<Vec<u8>>;

/// One run: appends (and rotations) until the power goes after a random number of bytes.
/// Returns (acknowledged records, the record being written when the power went, recovered).
fn run(fsync: Fsync, seed: u64) -> (Records, Option<Vec<u8>>, Records) {
    let mut rng = StdRng::seed_from_u64(seed);
    let written = tempfile::tempdir().unwrap();
    let disk = SimDisk::default();
    disk.0.borrow_mut().budget = Some(rng.random_range(0..60_000));
    let mut acked = Vec::new();
    let mut pending = None;
    if let Ok(mut w) = Wal::open_on(disk.clone(), written.path(), 1, true, fsync) {
        for i in 0u32.. {
            let len = rng.random_range(1..3000);
            let mut rec: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            rec[..4.min(len)].copy_from_slice(&i.to_le_bytes()[..4.min(len)]);
            if w.append(&rec).is_err() {
                pending = Some(rec);
                break;
            }
            acked.push(rec);
            if rng.random_bool(0.05) && w.rotate().is_err() {
                break;
            }
        }
    }
    let after = tempfile::tempdir().unwrap();
    disk.after_the_cut(after.path(), &mut rng);
    (acked, pending, recover(after.path()))
}

#[test]
fn with_fsync_always_every_acknowledged_record_survives_a_power_cut() {
    for seed in 0..200 {
        let (acked, pending, got) = run(Fsync::Always, seed);
        let mut with_pending = acked.clone();
        with_pending.extend(pending);
        assert!(
            got == acked || got == with_pending,
            "seed {seed}: {} acknowledged, {} recovered",
            acked.len(),
            got.len()
        );
    }
}

#[test]
fn with_fsync_never_a_power_cut_loses_acknowledged_records() {
    let lost = (0..50)
        .filter(|&seed| {
            let (acked, _, got) = run(Fsync::Never, seed);
            // Without a single fsync not even the segment's directory entry survives the cut
            // here (the worst a disk may do): what survives is at most a prefix, never damage.
            assert!(
                acked.starts_with(&got) || got.len() == acked.len() + 1,
                "seed {seed}"
            );
            got.len() < acked.len()
        })
        .count();
    assert!(
        lost > 25,
        "only {lost} of 50 power cuts lost an acknowledged record"
    );
}
