//! The learner's files on disk, and nothing else: the write-ahead log ([`wal`]), the incremental
//! checkpoints ([`checkpoint`]), small JSON records (experiment specs: [`json`]), worker names and
//! lease keys ([`workers`]), and
//! the one way any of them is replaced ([`atomic::write_atomically`]: write, fsync the file,
//! rename, fsync the directory).
//!
//! Damage is named, never swallowed: a file that cannot be what this crate wrote is a
//! [`Damage`] (file, byte offset, what is wrong), distinct from an I/O failure. The one exception
//! is a record cut short at the very end of the newest log segment — the record being written when
//! the process died, never acknowledged — which is a torn tail: cut and logged
//! ([`wal::read_segment`]).
//!
//! All I/O of the log goes through [`Disk`], so a test can put a layer underneath that forgets
//! everything not fsynced (a power cut).

pub mod atomic;
pub mod checkpoint;
mod disk;
mod error;
mod fsync;
pub mod json;
pub mod wal;
pub mod workers;

pub use atomic::{sync_dir, write_atomically};
pub use disk::{Disk, OsDisk};
pub use error::{Damage, PersistError, damage_in};
pub use fsync::Fsync;

#[cfg(target_endian = "big")]
compile_error!("the on-disk formats are little-endian and written with bytemuck casts");
