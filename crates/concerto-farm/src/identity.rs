//! Who a worker is. A worker registers with a **name** (default: its host name, so every compose or
//! swarm replica differs) and the learner gives the name a worker id, durably (the [`SaveNames`]
//! the caller gave — the learner's `workers.json` — is written before the answer); or it registers a **fixed id**
//! (`--worker-id`, for benches that want a number). Either way it gets a **lease** on the id: a
//! token that its batches carry. The lease is held while a push stream carrying it is open, and
//! for `ttl` after the last unary push carrying it; a stream's end (the process died, the
//! connection dropped, keep-alive gave up on the peer) frees it at once. A registration alone
//! holds nothing, so a process that registered and died before pushing blocks no one.
//!
//! A lease is minted by the learner: a random nonce and a MAC of (worker id, nonce) under the
//! experiment's key (32 random bytes made at creation: [`Identities::new_key`]), so a batch's lease is
//! checked without any state — also after a learner restart, when the lease table is empty — and
//! a made-up lease, or one minted for another id, is refused (FAILED_PRECONDITION). A batch
//! without a lease (0: a sender that never registered) is taken only while nobody holds the id.
//! A batch's lease is recorded only once the batch is stored: a refused batch takes no lease.
//!
//! Names are durable, but a name that never delivered a batch is reclaimed when the table is full
//! and it was registered more than a lease period ago (or before the learner's restart): many
//! registrations that never push cannot lock an experiment's names for good.
//!
//! Why: two live processes on one id would have each other's batches acknowledged as duplicates and
//! thrown away unseen. With leases the second one is refused at registration (ALREADY_EXISTS) and a
//! batch carrying a lost lease is refused (FAILED_PRECONDITION), so nothing is dropped silently; a
//! restarted worker with the same name gets the same id, hence its ledger entry, and resumes its
//! sequence.
//!
//! Time is passed in (`now`), so the rules are unit-tested without sleeping.

use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

/// Names one experiment keeps: a bound on what registering clients can make it store.
pub const MAX_NAMES: usize = 4096;
/// Leases one experiment tracks at once (stale ones are dropped first): the same kind of bound.
pub const MAX_LEASES: usize = 4096;
/// Longest worker name (a host name is at most 253).
pub const MAX_NAME_LEN: usize = 253;
/// The bytes of an experiment's lease key.
pub const LEASE_KEY_BYTES: usize = 32;

/// Worker names and the ids they were given: what is made durable.
pub type Names = BTreeMap<String, u32>;

/// Where a changed names table goes before the registration that changed it is answered (the
/// learner: its `workers.json`); an error refuses the registration and undoes the change.
pub type SaveNames = Box<dyn FnMut(&Names) -> Result<(), String> + Send>;

/// How a worker asks to be known.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Who<'a> {
    Fixed(u32),
    Named(&'a str),
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IdentityError {
    #[error("worker_name: {0}")]
    BadName(String),
    #[error("this experiment has {MAX_NAMES} worker names already; no more can be registered")]
    TooManyNames,
    #[error("{MAX_LEASES} workers hold leases on this experiment now; no more can")]
    TooManyLeases,
    #[error(
        "worker id {id}{} is held by a live worker (a push stream is open, or it was seen {seen_secs:.0} s ago; the lease lapses {ttl_secs} s after its last push): \
         two processes on one id would lose each other's batches; give this one another name or --worker-id",
        name.as_ref().map(|n| format!(" (worker name `{n}`)")).unwrap_or_default()
    )]
    Held {
        id: u32,
        name: Option<String>,
        seen_secs: f64,
        ttl_secs: u64,
    },
    #[error(
        "worker id {id} belongs to the named worker `{name}`; register with that name or another id"
    )]
    IdOfName { id: u32, name: String },
    #[error(
        "the lease on worker id {id} is not this sender's (another process registered the id since): register again"
    )]
    LeaseLost { id: u32 },
    #[error(
        "the lease on worker id {id} was not issued by this learner for that id: register to get one"
    )]
    NotIssued { id: u32 },
    #[error(
        "worker id {id} is held by a live worker: a batch without its lease is refused (register, and push with the lease)"
    )]
    HeldWithoutLease { id: u32 },
    #[error("recording the worker name: {0}")]
    Io(String),
}

#[derive(Debug, Clone)]
struct Lease {
    token: u64,
    streams: u32,
    /// The last unary push carrying the token.
    last_push: Option<Instant>,
}

/// The names and leases of one experiment.
pub struct Identities {
    names: BTreeMap<String, u32>,
    /// When each name was registered by this process (names read from disk have none: they
    /// count as registered long ago).
    registered: HashMap<String, Instant>,
    leases: HashMap<u32, Lease>,
    save: Option<SaveNames>,
    ttl: Duration,
    key: ring::hmac::Key,
}

impl std::fmt::Debug for Identities {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Identities")
            .field("names", &self.names.len())
            .field("leases", &self.leases.len())
            .finish_non_exhaustive()
    }
}

/// Bits of a lease that are its nonce; the rest are the MAC's.
const NONCE_BITS: u32 = 24;

/// What a registration gets.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Granted {
    pub worker_id: u32,
    pub lease: u64,
}

/// A host name or a name like one: 1..=253 of `[A-Za-z0-9._:@-]`. The message never echoes it.
pub fn check_name(name: &str) -> Result<(), IdentityError> {
    if name.is_empty() || name.len() > MAX_NAME_LEN {
        return Err(IdentityError::BadName(format!(
            "must be 1 to {MAX_NAME_LEN} bytes long (got {})",
            name.len()
        )));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || "._:@-".contains(*c)))
    {
        return Err(IdentityError::BadName(format!(
            "may hold only letters, digits and . _ : @ - (found {c:?})"
        )));
    }
    Ok(())
}

impl Identities {
    /// The identities of an experiment whose durable part is `names` and `key`; `save`, if any,
    /// receives the names table whenever it changes (`None`: kept in memory only).
    pub fn new(
        names: Names,
        key: [u8; LEASE_KEY_BYTES],
        ttl: Duration,
        save: Option<SaveNames>,
    ) -> Self {
        Self {
            names,
            registered: HashMap::new(),
            leases: HashMap::new(),
            save,
            ttl,
            key: ring::hmac::Key::new(ring::hmac::HMAC_SHA256, &key),
        }
    }

    /// A fresh random lease key, for a new experiment.
    pub fn new_key() -> [u8; LEASE_KEY_BYTES] {
        rand::random()
    }

    /// The names table as it is now (what `save` was last given).
    pub fn names(&self) -> &Names {
        &self.names
    }

    /// A new lease on `id`: a random nonce and the MAC of (id, nonce).
    fn mint(&self, id: u32) -> u64 {
        let nonce = (rand::random::<u64>() >> (64 - NONCE_BITS)).max(1);
        (nonce << (64 - NONCE_BITS)) | self.tag(id, nonce)
    }

    fn tag(&self, id: u32, nonce: u64) -> u64 {
        let mut msg = [0u8; 12];
        msg[..4].copy_from_slice(&id.to_le_bytes());
        msg[4..].copy_from_slice(&nonce.to_le_bytes());
        let t = ring::hmac::sign(&self.key, &msg);
        let mut b = [0u8; 8];
        b.copy_from_slice(&t.as_ref()[..8]);
        u64::from_le_bytes(b) >> NONCE_BITS
    }

    /// Whether `lease` was minted by this experiment for `id`.
    pub fn issued(&self, id: u32, lease: u64) -> bool {
        let nonce = lease >> (64 - NONCE_BITS);
        nonce != 0 && lease & ((1 << (64 - NONCE_BITS)) - 1) == self.tag(id, nonce)
    }

    /// The name a worker id was given, if it was given one.
    pub fn name_of(&self, id: u32) -> Option<&str> {
        self.names
            .iter()
            .find(|(_, v)| **v == id)
            .map(|(k, _)| k.as_str())
    }

    /// Whether someone holds the lease on `id` at `now`.
    pub fn live(&self, id: u32, now: Instant) -> bool {
        self.leases.get(&id).is_some_and(|l| self.holds(l, now))
    }

    fn holds(&self, l: &Lease, now: Instant) -> bool {
        l.streams > 0
            || l.last_push
                .is_some_and(|t| now.saturating_duration_since(t) < self.ttl)
    }

    /// Register `who`; `previous` is the lease token the sender held before (0: none), so a worker
    /// that reconnects keeps its id. `used` are the ids the ledger knows, which a new name must not
    /// take. A new name is written to disk before it is granted.
    pub fn register(
        &mut self,
        who: Who<'_>,
        previous: u64,
        used: impl Fn(u32) -> bool,
        now: Instant,
    ) -> Result<Granted, IdentityError> {
        let (id, new_name) = match who {
            Who::Fixed(id) => {
                if let Some(name) = self.name_of(id) {
                    return Err(IdentityError::IdOfName {
                        id,
                        name: name.to_string(),
                    });
                }
                (id, None)
            }
            Who::Named(name) => {
                check_name(name)?;
                match self.names.get(name) {
                    Some(&id) => (id, None),
                    None => {
                        if self.names.len() >= MAX_NAMES {
                            self.reclaim_names(&used, now)?;
                        }
                        let taken: std::collections::HashSet<u32> =
                            self.names.values().copied().collect();
                        let id = (0..=u32::MAX)
                            .find(|&i| {
                                !taken.contains(&i) && !used(i) && !self.leases.contains_key(&i)
                            })
                            .ok_or(IdentityError::TooManyNames)?;
                        (id, Some(name))
                    }
                }
            }
        };
        // A previous lease counts only if this learner minted it for this id.
        let previous = if self.issued(id, previous) {
            previous
        } else {
            0
        };
        if let Some(l) = self.leases.get(&id)
            && self.holds(l, now)
            && (previous == 0 || previous != l.token)
        {
            return Err(IdentityError::Held {
                id,
                name: self.name_of(id).map(str::to_string),
                seen_secs: l
                    .last_push
                    .map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64()),
                ttl_secs: self.ttl.as_secs(),
            });
        }
        if let Some(name) = new_name {
            self.names.insert(name.to_string(), id);
            if let Err(e) = self.save() {
                self.names.remove(name);
                return Err(e);
            }
            self.registered.insert(name.to_string(), now);
        }
        // A reconnecting holder keeps its token, so the batches it still has to resend stay
        // valid, also after a learner restart (leases are not durable); its open streams count on.
        let lease = match self.leases.get(&id) {
            Some(l) if previous != 0 && l.token == previous => l.clone(),
            _ => Lease {
                token: if previous != 0 {
                    previous
                } else {
                    self.mint(id)
                },
                streams: 0,
                last_push: None,
            },
        };
        let granted = Granted {
            worker_id: id,
            lease: lease.token,
        };
        self.insert(id, lease, now)?;
        Ok(granted)
    }

    /// May a batch of worker `id` carrying `lease` (0: a sender without one) be taken at `now`?
    /// Changes nothing: a batch's lease is recorded by [`Identities::touch`] once it is stored.
    pub fn check(&self, id: u32, lease: u64, now: Instant) -> Result<(), IdentityError> {
        if lease == 0 {
            return match self.live(id, now) {
                true => Err(IdentityError::HeldWithoutLease { id }),
                false => Ok(()),
            };
        }
        if !self.issued(id, lease) {
            return Err(IdentityError::NotIssued { id });
        }
        match self.leases.get(&id) {
            Some(l) if l.token != lease && self.holds(l, now) => {
                Err(IdentityError::LeaseLost { id })
            }
            _ => Ok(()),
        }
    }

    /// Record that a batch of `id` carrying `lease` was taken at `now` (after
    /// [`Identities::check`]): it holds the lease for the ttl. After a learner restart (leases
    /// are not durable) or after its stream ended, a batch's issued lease is taken as given.
    pub fn touch(&mut self, id: u32, lease: u64, now: Instant) -> Result<(), IdentityError> {
        if lease == 0 {
            return Ok(());
        }
        match self.leases.get_mut(&id) {
            Some(l) if l.token == lease => {
                l.last_push = Some(now);
                Ok(())
            }
            _ => self.insert(
                id,
                Lease {
                    token: lease,
                    streams: 0,
                    last_push: Some(now),
                },
                now,
            ),
        }
    }

    /// [`Identities::check`] then [`Identities::touch`]: what a push stream does (a refused batch
    /// ends the stream, and its end frees the lease).
    pub fn admit(&mut self, id: u32, lease: u64, now: Instant) -> Result<(), IdentityError> {
        self.check(id, lease, now)?;
        self.touch(id, lease, now)
    }

    /// The names table is full: forget names that never delivered a batch (`used` does not know
    /// their id), are not held, and were registered more than a ttl ago or before this process.
    fn reclaim_names(
        &mut self,
        used: &impl Fn(u32) -> bool,
        now: Instant,
    ) -> Result<(), IdentityError> {
        let ttl = self.ttl;
        let stale: Vec<String> = self
            .names
            .iter()
            .filter(|(name, id)| {
                !used(**id)
                    && !self.live(**id, now)
                    && self
                        .registered
                        .get(*name)
                        .is_none_or(|t| now.saturating_duration_since(*t) >= ttl)
            })
            .map(|(n, _)| n.clone())
            .collect();
        if stale.is_empty() {
            return Err(IdentityError::TooManyNames);
        }
        for n in &stale {
            self.names.remove(n);
            self.registered.remove(n);
        }
        self.save()?;
        tracing::info!(
            reclaimed = stale.len(),
            "worker names that never delivered a batch reclaimed"
        );
        Ok(())
    }

    /// Keep `lease` for `id`, dropping leases nobody holds any more when the table is full.
    fn insert(&mut self, id: u32, lease: Lease, now: Instant) -> Result<(), IdentityError> {
        if !self.leases.contains_key(&id) && self.leases.len() >= MAX_LEASES {
            let ttl = self.ttl;
            self.leases.retain(|_, l| {
                l.streams > 0
                    || l.last_push
                        .is_some_and(|t| now.saturating_duration_since(t) < ttl)
            });
            if self.leases.len() >= MAX_LEASES {
                return Err(IdentityError::TooManyLeases);
            }
        }
        self.leases.insert(id, lease);
        Ok(())
    }

    /// A push stream carrying `lease` for `id` has started.
    pub fn stream_opened(&mut self, id: u32, lease: u64) {
        if let Some(l) = self.leases.get_mut(&id)
            && l.token == lease
        {
            l.streams += 1;
        }
    }

    /// That stream has ended: when it was the lease's last, the lease is freed at once (the
    /// holder re-registers with its token if it reconnects).
    pub fn stream_closed(&mut self, id: u32, lease: u64) {
        if let Some(l) = self.leases.get_mut(&id)
            && l.token == lease
        {
            l.streams = l.streams.saturating_sub(1);
            if l.streams == 0 {
                self.leases.remove(&id);
            }
        }
    }

    fn save(&mut self) -> Result<(), IdentityError> {
        match &mut self.save {
            Some(save) => save(&self.names).map_err(IdentityError::Io),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests;
