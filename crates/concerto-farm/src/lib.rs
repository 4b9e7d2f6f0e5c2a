//! The farm's rules, on values and a clock passed in: who a worker is and whether it may push
//! ([`Identities`]: names → ids, leases, their bounds), and which experiment a `worker --farm`
//! process flies next ([`choose`], with the [`Holds`] that spread workers starting together), and
//! what `experiment apply` creates ([`plan_apply`]: new ids, and the learner's bound checked first).
//!
//! No files, no clock, no gRPC: what must be made durable (a changed names table) goes to the
//! [`SaveNames`] the caller gave, before the answer that depends on it; errors are typed
//! ([`IdentityError`]) and the server makes statuses of them.

mod apply;
mod assign;
mod identity;

pub use apply::{ApplyPlan, TooMany, plan_apply};
pub use assign::{ASSIGNMENT_HOLD, Candidate, Holds, choose};
pub use identity::{
    Granted, Identities, IdentityError, LEASE_KEY_BYTES, MAX_LEASES, MAX_NAME_LEN, MAX_NAMES,
    Names, SaveNames, Who, check_name,
};
