//! Run metrics (eq 99's 2000-step running average, its best, the first and last 500 steps'
//! tracking error, terminations, damage events, per-row errors): concerto-policy's, so that the
//! embedded run, the gRPC worker and a bench host score a run with the same code. (Its window
//! lengths are `concerto_policy::{AVG_WINDOW, EDGE_STEPS}`; nothing here uses them.)

pub use concerto_policy::RunMetrics;
