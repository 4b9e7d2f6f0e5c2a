//! The file operations the write-ahead log needs, behind a trait so that a test can put a layer
//! underneath that forgets whatever was not fsynced when the "power" goes.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::Path;

pub trait Disk {
    type File: Write;
    /// Open `path` for appending, creating it if absent.
    fn append(&self, path: &Path) -> io::Result<Self::File>;
    /// Force what was written to `f` to the disk (fdatasync).
    fn sync(&self, f: &mut Self::File) -> io::Result<()>;
    /// Force `dir`'s entries (a created file) to the disk.
    fn sync_dir(&self, dir: &Path) -> io::Result<()>;
    /// Something that fsyncs `f` from another thread (`--fsync interval` does that in the
    /// background); `None`: this disk cannot, the caller fsyncs in place.
    fn background_sync(&self, f: &Self::File) -> Option<Box<dyn FnMut() -> io::Result<()> + Send>>;
}

/// The operating system's files.
#[derive(Debug, Clone, Copy, Default)]
pub struct OsDisk;

impl Disk for OsDisk {
    type File = File;
    fn append(&self, path: &Path) -> io::Result<File> {
        OpenOptions::new().create(true).append(true).open(path)
    }
    fn sync(&self, f: &mut File) -> io::Result<()> {
        f.sync_data()
    }
    fn sync_dir(&self, dir: &Path) -> io::Result<()> {
        File::open(dir)?.sync_all()
    }
    fn background_sync(&self, f: &File) -> Option<Box<dyn FnMut() -> io::Result<()> + Send>> {
        let f = f.try_clone().ok()?;
        Some(Box::new(move || f.sync_data()))
    }
}
