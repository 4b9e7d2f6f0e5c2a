//! Uniform replay ring over flat `f32` storage: one `Vec<f32>` per field, allocated once at
//! full capacity, no per-transition allocation. A full buffer overwrites the oldest transition.
//!
//! Rows are numbered by push order (row `r` is the `r`-th transition ever pushed, from 0) and row
//! `r` always lives in slot `r % capacity`, so the ring is fully described by [`ReplayMark`] (its
//! total-pushed counter) plus the live rows. That is what makes incremental checkpoints possible
//! without copying the ring: [`ReplayBuffer::rows_since`] lends the rows pushed after a mark as
//! slices of the ring itself, and [`ReplayBuffer::restore`] puts rows back into exactly the slots
//! they came from (same write head, same length), so sampling after a restore draws what an
//! uninterrupted ring would.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::SacError;
use crate::error::check_slice;

/// Ring buffer of `(obs, action, reward, next_obs, done)`.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    /// Rows ever stored (including overwritten ones); `next == total % capacity`.
    total: u64,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    done: Vec<f32>,
}

/// A sampled minibatch, row-major `[batch, dim]` per field.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Observations `[B, obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions `[B, act_dim]`.
    pub act: Vec<f32>,
    /// Stored (scaled, penalised) rewards `[B]`.
    pub rew: Vec<f32>,
    /// Next observations `[B, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// 1.0 for terminal transitions, else 0.0, `[B]`.
    pub done: Vec<f32>,
}

/// Plain-vector export of a buffer's contents, oldest transition first (what a learner
/// checkpoints). `serde` derives make it storable in any format the caller likes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReplayExport {
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Observations, `len · obs_dim`.
    pub obs: Vec<f32>,
    /// Actions, `len · act_dim`.
    pub act: Vec<f32>,
    /// Rewards, `len`.
    pub rew: Vec<f32>,
    /// Next observations, `len · obs_dim`.
    pub next_obs: Vec<f32>,
    /// Done flags (0/1), `len`.
    pub done: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty ring holding at most `capacity` transitions (memory: `capacity · (2·obs_dim +
    /// act_dim + 2) · 4` bytes, reserved up front).
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self, SacError> {
        if capacity == 0 || obs_dim == 0 || act_dim == 0 {
            return Err(SacError::Config(
                "replay capacity, obs_dim and act_dim must be >= 1".into(),
            ));
        }
        Ok(Self {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            next: 0,
            total: 0,
            obs: vec![0.0; capacity * obs_dim],
            act: vec![0.0; capacity * act_dim],
            rew: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            done: vec![0.0; capacity],
        })
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum number of transitions.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Stores one transition (validated first: nothing is written on error).
    pub fn push(
        &mut self,
        obs: &[f32],
        act: &[f32],
        reward: f32,
        next_obs: &[f32],
        done: bool,
    ) -> Result<(), SacError> {
        check_slice("obs", obs, self.obs_dim)?;
        check_slice("action", act, self.act_dim)?;
        check_slice("reward", &[reward], 1)?;
        check_slice("next_obs", next_obs, self.obs_dim)?;
        let (i, od, ad) = (self.next, self.obs_dim, self.act_dim);
        self.obs[i * od..(i + 1) * od].copy_from_slice(obs);
        self.act[i * ad..(i + 1) * ad].copy_from_slice(act);
        self.rew[i] = reward;
        self.next_obs[i * od..(i + 1) * od].copy_from_slice(next_obs);
        self.done[i] = if done { 1.0 } else { 0.0 };
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.total += 1;
        Ok(())
    }

    /// `batch` transitions drawn uniformly with replacement, written into `out` (its vectors
    /// are reused). Requires a non-empty buffer.
    pub fn sample_into(&self, batch: usize, rng: &mut impl Rng, out: &mut Batch) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        out.obs.clear();
        out.act.clear();
        out.rew.clear();
        out.next_obs.clear();
        out.done.clear();
        for _ in 0..batch {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            out.act.extend_from_slice(&self.act[i * ad..(i + 1) * ad]);
            out.rew.push(self.rew[i]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            out.done.push(self.done[i]);
        }
    }

    /// Storage slot of the `k`-th oldest transition.
    fn slot(&self, k: usize) -> usize {
        if self.len < self.capacity {
            k
        } else {
            (self.next + k) % self.capacity
        }
    }

    /// Copies the contents out, oldest first.
    pub fn export(&self) -> ReplayExport {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let mut e = ReplayExport {
            obs_dim: od,
            act_dim: ad,
            ..Default::default()
        };
        for k in 0..self.len {
            let i = self.slot(k);
            e.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            e.act.extend_from_slice(&self.act[i * ad..(i + 1) * ad]);
            e.rew.push(self.rew[i]);
            e.next_obs
                .extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            e.done.push(self.done[i]);
        }
        e
    }

    /// Replaces the contents by `e` (validated whole first). If `e` holds more transitions than
    /// the capacity, only the newest `capacity` are kept.
    pub fn import(&mut self, e: &ReplayExport) -> Result<(), SacError> {
        let n = e.rew.len();
        let bad = |m: String| Err(SacError::Checkpoint(m));
        if e.obs_dim != self.obs_dim || e.act_dim != self.act_dim {
            return bad(format!(
                "replay dims {}/{} do not match buffer {}/{}",
                e.obs_dim, e.act_dim, self.obs_dim, self.act_dim
            ));
        }
        if e.obs.len() != n * self.obs_dim
            || e.next_obs.len() != n * self.obs_dim
            || e.act.len() != n * self.act_dim
            || e.done.len() != n
        {
            return bad("replay export fields have inconsistent lengths".into());
        }
        let all = [&e.obs, &e.act, &e.rew, &e.next_obs, &e.done];
        if all.iter().any(|v| v.iter().any(|x| !x.is_finite())) {
            return bad("replay export holds non-finite values".into());
        }
        self.len = 0;
        self.next = 0;
        self.total = 0;
        let (od, ad) = (self.obs_dim, self.act_dim);
        for k in n.saturating_sub(self.capacity)..n {
            self.push(
                &e.obs[k * od..(k + 1) * od],
                &e.act[k * ad..(k + 1) * ad],
                e.rew[k],
                &e.next_obs[k * od..(k + 1) * od],
                e.done[k] != 0.0,
            )?;
        }
        Ok(())
    }
}

/// Where a ring stands: enough, with the live rows, to rebuild it slot for slot. Plain value
/// (serde) so that a checkpoint header can carry it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayMark {
    /// Slots in the ring.
    pub capacity: u64,
    /// Rows ever pushed (the next row's index).
    pub total: u64,
    /// Rows held: `min(total, capacity)`.
    pub len: u64,
    /// Slot the next row goes to: `total % capacity`.
    pub head: u64,
    /// Observation length.
    pub obs_dim: u64,
    /// Action length.
    pub act_dim: u64,
}

impl ReplayMark {
    /// Index of the oldest row still held (`total − len`).
    pub fn oldest(&self) -> u64 {
        self.total - self.len.min(self.total)
    }

    /// `f32` values per row: obs, action, reward, next obs, done.
    pub fn row_floats(&self) -> u64 {
        2 * self.obs_dim + self.act_dim + 2
    }
}

/// A run of consecutive rows, borrowed from the ring: rows `first .. first + len()` as one slice
/// per field (row-major `[len, dim]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rows<'a> {
    /// Index (push order) of the run's first row.
    pub first: u64,
    /// Observations, `len · obs_dim`.
    pub obs: &'a [f32],
    /// Actions, `len · act_dim`.
    pub act: &'a [f32],
    /// Stored rewards, `len`.
    pub rew: &'a [f32],
    /// Next observations, `len · obs_dim`.
    pub next_obs: &'a [f32],
    /// Done flags (0/1), `len`.
    pub done: &'a [f32],
}

impl Rows<'_> {
    /// Rows in the run.
    pub fn len(&self) -> usize {
        self.rew.len()
    }

    /// True for an empty run.
    pub fn is_empty(&self) -> bool {
        self.rew.is_empty()
    }
}

/// The live rows from a mark on, as at most two runs (the ring wraps once at most); see
/// [`ReplayBuffer::rows_since`].
#[derive(Debug, Clone)]
pub struct RowsSince<'a> {
    ring: &'a ReplayBuffer,
    next: u64,
    end: u64,
}

impl<'a> Iterator for RowsSince<'a> {
    type Item = Rows<'a>;

    fn next(&mut self) -> Option<Rows<'a>> {
        if self.next >= self.end {
            return None;
        }
        let cap = self.ring.capacity as u64;
        let slot = (self.next % cap) as usize;
        // A run ends at the row count or at the physical end of the storage, whichever is first.
        let n = (self.end - self.next).min(cap - slot as u64) as usize;
        let rows = self.ring.slots(self.next, slot, n);
        self.next += n as u64;
        Some(rows)
    }
}

/// Puts checkpointed rows back into a ring; see [`ReplayBuffer::restore`]. Rows must come in
/// order, from [`ReplayRestore::next_row`] up to the mark's total; [`ReplayRestore::finish`] makes
/// them visible. Until then (and if it is never called) the ring is empty.
#[derive(Debug)]
pub struct ReplayRestore<'a> {
    ring: &'a mut ReplayBuffer,
    mark: ReplayMark,
    next: u64,
}

impl ReplayRestore<'_> {
    /// The mark being restored.
    pub fn mark(&self) -> &ReplayMark {
        &self.mark
    }

    /// Index of the row the next [`ReplayRestore::put_row`] must carry.
    pub fn next_row(&self) -> u64 {
        self.next
    }

    /// Observation length of the ring.
    pub fn obs_dim(&self) -> usize {
        self.ring.obs_dim
    }

    /// Action length of the ring.
    pub fn act_dim(&self) -> usize {
        self.ring.act_dim
    }

    /// Stores row [`ReplayRestore::next_row`] in the slot it had. Lengths and finiteness are
    /// checked (a damaged checkpoint must not poison training); nothing is written on error.
    pub fn put_row(
        &mut self,
        obs: &[f32],
        act: &[f32],
        reward: f32,
        next_obs: &[f32],
        done: f32,
    ) -> Result<(), SacError> {
        if self.next >= self.mark.total {
            return Err(SacError::Checkpoint(format!(
                "row {} is beyond the checkpointed {} rows",
                self.next, self.mark.total
            )));
        }
        check_slice("obs", obs, self.ring.obs_dim)?;
        check_slice("action", act, self.ring.act_dim)?;
        check_slice("reward", &[reward], 1)?;
        check_slice("next_obs", next_obs, self.ring.obs_dim)?;
        if done != 0.0 && done != 1.0 {
            return Err(SacError::Checkpoint(format!(
                "row {}: done flag {done} is neither 0 nor 1",
                self.next
            )));
        }
        let r = &mut *self.ring;
        let (i, od, ad) = (
            (self.next % r.capacity as u64) as usize,
            r.obs_dim,
            r.act_dim,
        );
        r.obs[i * od..(i + 1) * od].copy_from_slice(obs);
        r.act[i * ad..(i + 1) * ad].copy_from_slice(act);
        r.rew[i] = reward;
        r.next_obs[i * od..(i + 1) * od].copy_from_slice(next_obs);
        r.done[i] = done;
        self.next += 1;
        Ok(())
    }

    /// Makes the restored rows the ring's contents; an error if rows are missing.
    pub fn finish(self) -> Result<(), SacError> {
        if self.next != self.mark.total {
            return Err(SacError::Checkpoint(format!(
                "replay restore stopped at row {} of {}",
                self.next, self.mark.total
            )));
        }
        let r = self.ring;
        r.total = self.mark.total;
        r.len = self.mark.len as usize;
        r.next = self.mark.head as usize;
        Ok(())
    }
}

impl ReplayBuffer {
    /// Rows ever pushed, overwritten ones included (the index the next row gets).
    pub fn total_pushed(&self) -> u64 {
        self.total
    }

    /// Where the ring stands (see [`ReplayMark`]).
    pub fn mark(&self) -> ReplayMark {
        ReplayMark {
            capacity: self.capacity as u64,
            total: self.total,
            len: self.len as u64,
            head: self.next as u64,
            obs_dim: self.obs_dim as u64,
            act_dim: self.act_dim as u64,
        }
    }

    fn slots(&self, first: u64, slot: usize, n: usize) -> Rows<'_> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        Rows {
            first,
            obs: &self.obs[slot * od..(slot + n) * od],
            act: &self.act[slot * ad..(slot + n) * ad],
            rew: &self.rew[slot..slot + n],
            next_obs: &self.next_obs[slot * od..(slot + n) * od],
            done: &self.done[slot..slot + n],
        }
    }

    /// The rows pushed since `mark` (a [`ReplayBuffer::total_pushed`] value) that the ring still
    /// holds, oldest first, borrowed in place (no copy): if more than `capacity` rows were pushed
    /// since, only the last `capacity`. At most two runs, because the ring wraps at most once.
    /// A `mark` beyond the total gives nothing.
    pub fn rows_since(&self, mark: u64) -> RowsSince<'_> {
        let oldest = self.total - self.len as u64;
        RowsSince {
            ring: self,
            next: mark.clamp(oldest, self.total),
            end: self.total,
        }
    }

    /// Every slot of the storage in physical order, held or not (rows of slot `i` labelled as if
    /// `first` were 0): for checks that a restore put each row back where it was.
    pub fn storage(&self) -> Rows<'_> {
        self.slots(0, 0, self.capacity)
    }

    /// Starts rebuilding the ring as `mark` describes it. The mark must fit this ring (same
    /// capacity and shapes, `len`/`head` consistent with `total`); the ring is emptied, and
    /// the rows `mark.oldest() .. mark.total` are then put back with
    /// [`ReplayRestore::put_row`], each into slot `row % capacity`.
    pub fn restore(&mut self, mark: &ReplayMark) -> Result<ReplayRestore<'_>, SacError> {
        let cap = self.capacity as u64;
        if mark.capacity != cap
            || mark.obs_dim != self.obs_dim as u64
            || mark.act_dim != self.act_dim as u64
        {
            return Err(SacError::Checkpoint(format!(
                "replay checkpoint is for capacity {} and dims {}/{}, this ring has {cap} and {}/{}",
                mark.capacity, mark.obs_dim, mark.act_dim, self.obs_dim, self.act_dim
            )));
        }
        if mark.len != mark.total.min(cap) || mark.head != mark.total % cap {
            return Err(SacError::Checkpoint(format!(
                "inconsistent replay mark: total {}, len {}, head {} for capacity {cap}",
                mark.total, mark.len, mark.head
            )));
        }
        self.len = 0;
        self.next = 0;
        self.total = 0;
        Ok(ReplayRestore {
            next: mark.oldest(),
            mark: *mark,
            ring: self,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn ring_wraps_and_exports_oldest_first() {
        let mut rb = ReplayBuffer::new(3, 2, 1).unwrap();
        for t in 0..5 {
            let x = t as f32;
            rb.push(&[x, x], &[x], x, &[x + 1.0, x + 1.0], t == 4)
                .unwrap();
        }
        assert_eq!(rb.len(), 3);
        let e = rb.export();
        assert_eq!(e.rew, vec![2.0, 3.0, 4.0]);
        assert_eq!(e.obs, vec![2.0, 2.0, 3.0, 3.0, 4.0, 4.0]);
        assert_eq!(e.done, vec![0.0, 0.0, 1.0]);
        let mut rb2 = ReplayBuffer::new(3, 2, 1).unwrap();
        rb2.import(&e).unwrap();
        assert_eq!(rb2.export(), e);
        let mut small = ReplayBuffer::new(2, 2, 1).unwrap();
        small.import(&e).unwrap();
        assert_eq!(small.export().rew, vec![3.0, 4.0]);
    }

    #[test]
    fn push_validates_and_stores_nothing_on_error() {
        let mut rb = ReplayBuffer::new(4, 2, 1).unwrap();
        assert!(matches!(
            rb.push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false),
            Err(SacError::Length { what: "obs", .. })
        ));
        assert!(matches!(
            rb.push(&[0.0, f32::NAN], &[0.0], 0.0, &[0.0, 0.0], false),
            Err(SacError::NonFinite {
                what: "obs",
                index: 1
            })
        ));
        assert!(
            rb.push(&[0.0, 0.0], &[0.0], f32::INFINITY, &[0.0, 0.0], false)
                .is_err()
        );
        assert_eq!(rb.len(), 0);
    }

    #[test]
    fn sampling_is_seeded_and_in_range() {
        let mut rb = ReplayBuffer::new(10, 1, 1).unwrap();
        for t in 0..7 {
            rb.push(&[t as f32], &[0.0], t as f32, &[0.0], false)
                .unwrap();
        }
        let mut a = Batch::default();
        let mut b = Batch::default();
        rb.sample_into(64, &mut StdRng::seed_from_u64(5), &mut a);
        rb.sample_into(64, &mut StdRng::seed_from_u64(5), &mut b);
        assert_eq!(a, b);
        assert!(a.rew.iter().all(|&r| (0.0..7.0).contains(&r)));
        assert_eq!(a.obs, a.rew);
    }

    fn pushed(cap: usize, n: usize) -> ReplayBuffer {
        let mut rb = ReplayBuffer::new(cap, 2, 1).unwrap();
        for t in 0..n {
            let x = t as f32;
            rb.push(&[x, -x], &[x / 100.0], x, &[x + 0.5, 1.0], t % 3 == 0)
                .unwrap();
        }
        rb
    }

    fn rewards(rb: &ReplayBuffer, mark: u64) -> Vec<(u64, Vec<f32>)> {
        rb.rows_since(mark)
            .map(|r| (r.first, r.rew.to_vec()))
            .collect()
    }

    #[test]
    fn rows_since_lends_the_new_rows_in_at_most_two_runs() {
        let rb = pushed(4, 3);
        assert_eq!(rb.total_pushed(), 3);
        assert_eq!(rewards(&rb, 0), vec![(0, vec![0.0, 1.0, 2.0])]);
        assert_eq!(rewards(&rb, 2), vec![(2, vec![2.0])]);
        assert!(rewards(&rb, 3).is_empty());
        assert!(rewards(&rb, 9).is_empty());
        // 6 pushed into 4 slots: rows 2..6 live, slots hold [4, 5, 2, 3], head 2.
        let rb = pushed(4, 6);
        let m = rb.mark();
        assert_eq!((m.total, m.len, m.head, m.oldest()), (6, 4, 2, 2));
        assert_eq!(
            rewards(&rb, 0),
            vec![(2, vec![2.0, 3.0]), (4, vec![4.0, 5.0])]
        );
        assert_eq!(rewards(&rb, 5), vec![(5, vec![5.0])]);
        let runs: Vec<_> = rb.rows_since(3).collect();
        assert_eq!(runs[0].obs, &[3.0, -3.0]);
        assert_eq!(runs[1].next_obs, &[4.5, 1.0, 5.5, 1.0]);
        assert_eq!(runs[1].done, &[0.0, 0.0]);
    }

    fn copy_into(from: &ReplayBuffer, to: &mut ReplayBuffer) -> Result<(), SacError> {
        let mark = from.mark();
        let mut r = to.restore(&mark)?;
        for run in from.rows_since(0) {
            let (od, ad) = (from.obs_dim, from.act_dim);
            for k in 0..run.len() {
                r.put_row(
                    &run.obs[k * od..(k + 1) * od],
                    &run.act[k * ad..(k + 1) * ad],
                    run.rew[k],
                    &run.next_obs[k * od..(k + 1) * od],
                    run.done[k],
                )?;
            }
        }
        r.finish()
    }

    #[test]
    fn restore_puts_every_row_back_in_its_slot() {
        for n in [0, 3, 4, 6, 11] {
            let a = pushed(4, n);
            let mut b = ReplayBuffer::new(4, 2, 1).unwrap();
            copy_into(&a, &mut b).unwrap();
            assert_eq!(b.mark(), a.mark(), "n = {n}");
            assert_eq!(b.storage(), a.storage(), "n = {n}");
            let (mut x, mut y) = (Batch::default(), Batch::default());
            if n > 0 {
                a.sample_into(16, &mut StdRng::seed_from_u64(1), &mut x);
                b.sample_into(16, &mut StdRng::seed_from_u64(1), &mut y);
                assert_eq!(x, y);
            }
            // Both go on identically.
            let (mut a, mut b) = (a, b);
            for rb in [&mut a, &mut b] {
                rb.push(&[9.0, 9.0], &[0.5], 9.0, &[9.0, 9.0], true)
                    .unwrap();
            }
            assert_eq!(b.storage(), a.storage());
            assert_eq!(b.mark(), a.mark());
        }
    }

    #[test]
    fn restore_refuses_foreign_marks_and_missing_or_bad_rows() {
        let a = pushed(4, 6);
        let mut other = ReplayBuffer::new(5, 2, 1).unwrap();
        assert!(copy_into(&a, &mut other).is_err());
        let mut b = ReplayBuffer::new(4, 2, 1).unwrap();
        let mut bad = a.mark();
        bad.head = 0;
        assert!(b.restore(&bad).is_err());
        // Missing rows: finish errors and the ring stays empty.
        let r = b.restore(&a.mark()).unwrap();
        assert_eq!(r.next_row(), 2);
        assert!(r.finish().is_err());
        assert!(b.is_empty());
        let mut r = b.restore(&a.mark()).unwrap();
        assert!(
            r.put_row(&[f32::NAN, 0.0], &[0.0], 0.0, &[0.0, 0.0], 0.0)
                .is_err()
        );
        assert!(
            r.put_row(&[0.0, 0.0], &[0.0], 0.0, &[0.0, 0.0], 0.5)
                .is_err()
        );
        assert!(r.put_row(&[0.0], &[0.0], 0.0, &[0.0, 0.0], 0.0).is_err());
        assert_eq!(r.next_row(), 2, "nothing taken from a bad row");
        for _ in 0..4 {
            r.put_row(&[0.0, 0.0], &[0.0], 0.0, &[0.0, 0.0], 0.0)
                .unwrap();
        }
        assert!(
            r.put_row(&[0.0, 0.0], &[0.0], 0.0, &[0.0, 0.0], 0.0)
                .is_err()
        );
        r.finish().unwrap();
        assert_eq!(b.mark(), a.mark());
    }
}
