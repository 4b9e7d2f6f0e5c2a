//! The identity rules, driven with a clock passed in: names and ids across a restart, leases
//! taken, lapsed and refused, names reclaimed.

use std::sync::{Arc, Mutex};

use super::*;

const TTL: Duration = Duration::from_secs(30);

fn none(_: u32) -> bool {
    false
}

/// The durable part of an experiment's identities, as a learner keeps it: the names table last
/// saved and the lease key. `open` is a learner (re)starting on it.
#[derive(Clone)]
struct Durable {
    names: Arc<Mutex<Names>>,
    key: [u8; LEASE_KEY_BYTES],
}

impl Durable {
    fn new() -> Self {
        Durable {
            names: Arc::default(),
            key: Identities::new_key(),
        }
    }

    fn open(&self) -> Identities {
        let names = self.names.lock().unwrap().clone();
        let into = self.names.clone();
        let save: SaveNames = Box::new(move |n: &Names| {
            *into.lock().unwrap() = n.clone();
            Ok(())
        });
        Identities::new(names, self.key, TTL, Some(save))
    }
}

fn in_memory() -> Identities {
    Identities::new(Names::new(), Identities::new_key(), TTL, None)
}

#[test]
fn names_get_the_lowest_free_ids_and_keep_them_across_a_restart() {
    let d = Durable::new();
    let t = Instant::now();
    let mut ids = d.open();
    // Id 0 is in the ledger (a fixed-id worker sent batches): names start above it.
    let a = ids.register(Who::Named("a"), 0, |i| i == 0, t).unwrap();
    let b = ids.register(Who::Named("b"), 0, |i| i == 0, t).unwrap();
    assert_eq!((a.worker_id, b.worker_id), (1, 2));
    drop(ids);
    let mut again = d.open();
    let b2 = again.register(Who::Named("b"), 0, |i| i <= 2, t).unwrap();
    assert_eq!(
        b2.worker_id, 2,
        "a restarted learner gives a name its id again"
    );
    assert_eq!(again.name_of(1), Some("a"));
}

#[test]
fn a_second_live_process_is_refused_and_a_freed_lease_is_taken() {
    let mut ids = in_memory();
    let t = Instant::now();
    let g = ids.register(Who::Named("h"), 0, none, t).unwrap();
    ids.stream_opened(g.worker_id, g.lease);
    // Even long after its last push, an open stream holds the lease.
    let later = t + TTL * 3;
    let e = ids.register(Who::Named("h"), 0, none, later).unwrap_err();
    assert!(matches!(e, IdentityError::Held { id: 0, .. }), "{e}");
    assert!(e.to_string().contains("`h`"));
    // The holder reconnecting with its token keeps the lease and its token.
    let again = ids.register(Who::Named("h"), g.lease, none, later).unwrap();
    assert_eq!(again, g);
    // Its stream ends (the process died): the lease is free at once for a restarted process.
    ids.stream_closed(g.worker_id, g.lease);
    let restarted = ids.register(Who::Named("h"), 0, none, later).unwrap();
    assert_eq!(restarted.worker_id, 0);
    assert_ne!(restarted.lease, g.lease);
    ids.touch(0, restarted.lease, later).unwrap();
    // The old process's batches now carry a lost lease.
    assert_eq!(
        ids.check(0, g.lease, later),
        Err(IdentityError::LeaseLost { id: 0 })
    );
    assert_eq!(ids.check(0, restarted.lease, later), Ok(()));
}

#[test]
fn a_unary_lease_lapses_after_the_ttl_and_a_registration_alone_holds_nothing() {
    let mut ids = in_memory();
    let t = Instant::now();
    let first = ids.register(Who::Fixed(3), 0, none, t).unwrap();
    // Registered but silent (it may have died): another process may take the id.
    let g = ids.register(Who::Fixed(3), 0, none, t).unwrap();
    ids.touch(3, g.lease, t).unwrap();
    assert_eq!(
        ids.check(3, first.lease, t),
        Err(IdentityError::LeaseLost { id: 3 })
    );
    assert!(ids.admit(3, g.lease, t + TTL / 2).is_ok());
    assert!(matches!(
        ids.register(Who::Fixed(3), 0, none, t + TTL),
        Err(IdentityError::Held { .. })
    ));
    // While it is held, a batch without a lease is refused; after the ttl it is taken.
    assert_eq!(
        ids.check(3, 0, t + TTL),
        Err(IdentityError::HeldWithoutLease { id: 3 })
    );
    assert_eq!(ids.check(3, 0, t + TTL * 2), Ok(()));
    ids.register(Who::Fixed(3), 0, none, t + TTL * 2).unwrap();
}

#[test]
fn a_made_up_lease_or_one_minted_for_another_id_is_refused_and_checking_records_nothing() {
    let mut ids = in_memory();
    let t = Instant::now();
    let g = ids.register(Who::Fixed(1), 0, none, t).unwrap();
    for forged in [1, 42, u64::MAX, g.lease ^ 1] {
        assert_eq!(
            ids.check(1, forged, t),
            Err(IdentityError::NotIssued { id: 1 }),
            "{forged}"
        );
    }
    assert_eq!(
        ids.check(2, g.lease, t),
        Err(IdentityError::NotIssued { id: 2 })
    );
    // A forged previous lease buys nothing at registration either.
    ids.touch(1, g.lease, t).unwrap();
    assert!(matches!(
        ids.register(Who::Fixed(1), 77, none, t),
        Err(IdentityError::Held { .. })
    ));
    // check is read-only: a thousand checked (then refused) batches take no lease.
    for id in 100..1100 {
        let l = ids.register(Who::Fixed(id), 0, none, t).unwrap().lease;
        ids.check(id, l, t).unwrap();
    }
    assert!(!ids.live(100, t));
}

#[test]
fn fixed_ids_of_names_and_bad_names_are_refused() {
    let mut ids = in_memory();
    let t = Instant::now();
    ids.register(Who::Named("bench-a"), 0, none, t).unwrap();
    assert!(matches!(
        ids.register(Who::Fixed(0), 0, none, t + TTL * 2),
        Err(IdentityError::IdOfName { id: 0, .. })
    ));
    let long = "x".repeat(MAX_NAME_LEN + 1);
    for bad in ["", "a b", "naïve", long.as_str()] {
        let e = ids.register(Who::Named(bad), 0, none, t).unwrap_err();
        assert!(matches!(e, IdentityError::BadName(_)), "{bad:?}: {e}");
        assert!(bad.len() < 2 || !e.to_string().contains(bad), "no echo");
    }
}

#[test]
fn the_number_of_names_is_bounded_and_names_that_never_delivered_are_reclaimed() {
    let d = Durable::new();
    let mut ids = d.open();
    let t = Instant::now();
    for i in 0..MAX_NAMES {
        ids.register(Who::Named(&format!("w{i}")), 0, none, t)
            .unwrap();
    }
    // Within a lease period of their registration, names are kept.
    assert_eq!(
        ids.register(Who::Named("one-more"), 0, none, t),
        Err(IdentityError::TooManyNames)
    );
    // Names whose worker delivered (here: ids below 10 are in the ledger) are never taken.
    let delivered = |i: u32| i < 10;
    let g = ids
        .register(Who::Named("one-more"), 0, delivered, t + TTL)
        .unwrap();
    assert!(g.worker_id >= 10, "{g:?}");
    assert_eq!(ids.name_of(3), Some("w3"));
    // After a restart (registration times are not kept) room is made at once.
    drop(ids);
    let mut fresh = d.open();
    fresh
        .register(Who::Named("after-restart"), 0, delivered, t)
        .unwrap();
    assert_eq!(fresh.name_of(3), Some("w3"));
}

#[test]
fn the_number_of_leases_is_bounded_and_stale_ones_make_room() {
    let mut ids = in_memory();
    let t = Instant::now();
    let lease = |ids: &mut Identities, id| ids.register(Who::Fixed(id), 0, none, t).unwrap().lease;
    for i in 0..MAX_LEASES as u32 {
        let l = lease(&mut ids, i);
        ids.touch(i, l, t).unwrap();
    }
    let l = ids.mint(9999);
    assert_eq!(ids.admit(9999, l, t), Err(IdentityError::TooManyLeases));
    // After the TTL nobody holds them: a new one takes a place.
    assert_eq!(ids.admit(9999, l, t + TTL), Ok(()));
    assert!(ids.live(9999, t + TTL));
}

#[test]
fn an_issued_lease_after_a_learner_restart_is_taken_as_given() {
    let d = Durable::new();
    let t = Instant::now();
    let g = d.open().register(Who::Named("w"), 0, none, t).unwrap();
    // A new process (the learner restarted): the table is empty, the key is the same.
    let mut fresh = d.open();
    assert_eq!(fresh.admit(g.worker_id, g.lease, t), Ok(()));
    assert!(fresh.live(g.worker_id, t));
    // A worker re-registering after the restart keeps the token its unsent batches carry.
    let mut other = d.open();
    let again = other.register(Who::Named("w"), g.lease, none, t).unwrap();
    assert_eq!(again, g);
    // Senders that never registered (no lease) are taken while nobody holds the id.
    assert_eq!(fresh.check(5, 0, t), Ok(()));
}

#[test]
fn a_names_table_that_cannot_be_saved_refuses_the_registration_and_keeps_nothing() {
    let save: SaveNames = Box::new(|_: &Names| Err("disk full".to_string()));
    let mut ids = Identities::new(Names::new(), Identities::new_key(), TTL, Some(save));
    let t = Instant::now();
    assert_eq!(
        ids.register(Who::Named("w"), 0, none, t),
        Err(IdentityError::Io("disk full".to_string()))
    );
    assert!(ids.names().is_empty());
    assert!(!ids.live(0, t));
    // A fixed id changes no name: it needs no save.
    assert!(ids.register(Who::Fixed(7), 0, none, t).is_ok());
}
