//! ConcertoRL's rule-based policy composer (Algorithm 2, §3.3) over flat actor weight vectors.
//!
//! Every period the learner hands the composer the recent window of per-step **costs** (lower is
//! better, eq 98) and the actor weights SAC has just produced; the composer fits a line to the window
//! and decides whether to publish the new weights, roll back, or blend ([`Branch`]). Pure: no I/O,
//! no clock, no async, no tensor library. The reading of the printed pseudocode is documented in
//! `docs/composer.md`.
//!
//! ```
//! use concerto_composer::{Branch, Composer, ComposerConfig};
//! let mut c = Composer::new(ComposerConfig::default());
//! let d = c.compose(&[0.3, 0.2, 0.1], &[1.0, 2.0]).unwrap();
//! assert_eq!(d.branch, Branch::NewBest);
//! assert_eq!(d.weights, vec![1.0, 2.0]);
//! ```

mod branch;
mod composer;
mod config;
mod error;
pub mod fit;
mod window;

pub use branch::Branch;
pub use composer::{Composer, ComposerState, Decision, blend};
pub use config::{ComposerConfig, ComposerMode};
pub use error::ComposerError;
pub use fit::LineFit;
pub use window::RewardWindow;
