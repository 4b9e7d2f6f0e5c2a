//! An experiment's worker identities: concerto-farm's rules over concerto-persist's files
//! (`workers.json`, `lease.key`). A changed names table is written before the registration that
//! changed it is answered.

use std::path::Path;
use std::time::Duration;

use concerto_farm::{Identities, Names, SaveNames};
use concerto_persist::{PersistError, workers};

/// The identities of the experiment in `dir`, as they were left; a missing or unreadable names
/// file or key is damage.
pub fn open(dir: &Path, ttl: Duration) -> Result<Identities, PersistError> {
    let names = workers::read_names(dir)?;
    let key = workers::read_key(dir, Identities::new_key)?;
    let path = workers::names_path(dir);
    let save: SaveNames =
        Box::new(move |n: &Names| workers::save_names(&path, n).map_err(|e| e.to_string()));
    Ok(Identities::new(names, key, ttl, Some(save)))
}

/// The empty names table and a fresh lease key of a new experiment in `dir`.
pub fn create(dir: &Path) -> Result<(), PersistError> {
    workers::create(dir, &Identities::new_key())
}
