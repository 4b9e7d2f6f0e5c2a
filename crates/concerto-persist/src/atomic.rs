//! The one way a file is replaced: whole or not at all, and durable once this returns.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::PersistError;

/// Make renames, creations and deletions in `dir` durable.
pub fn sync_dir(dir: &Path) -> Result<(), PersistError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(PersistError::io("cannot sync directory", dir))
}

/// Replace `path` by `bytes`: written to `path.tmp`, fsynced, renamed over `path`, its directory
/// fsynced. A crash at any point leaves either the old file or the new one.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), PersistError> {
    write_atomically_with(path, |w| {
        w.write_all(bytes)
            .map_err(PersistError::io("cannot write", path))
    })
}

/// [`write_atomically`] of whatever `fill` writes (streamed through a buffer: a file of any
/// size); `fill`'s value is returned once the file is in place.
pub fn write_atomically_with<T>(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> Result<T, PersistError>,
) -> Result<T, PersistError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let f = File::create(&tmp).map_err(PersistError::io("cannot create", &tmp))?;
    let mut w = BufWriter::with_capacity(1 << 20, f);
    let value = fill(&mut w)?;
    let f = w
        .into_inner()
        .map_err(|e| PersistError::io("cannot write", &tmp)(e.into_error()))?;
    f.sync_all()
        .map_err(PersistError::io("cannot sync", &tmp))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(PersistError::io("cannot rename into place", path))?;
    sync_dir(
        path.parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new(".")),
    )?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_is_replaced_whole_and_no_temporary_is_left() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.json");
        write_atomically(&p, b"one").unwrap();
        write_atomically(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.json")]);
    }
}
