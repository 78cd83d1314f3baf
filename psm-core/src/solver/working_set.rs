//! The working set: at most `2K` rows of the basis, held by index with their multipliers and
//! a copy of each row in `f32` ([`HeldRow`]), which the restricted solve's sweeps read without
//! decoding the artifact or converting its bytes.
//!
//! Between passes the slots `..len` hold the rows of the restricted problem. A pass first
//! orders them ([`WorkingSet::prepare`]): rows with a positive multiplier take the slots
//! `..kept`, the others stay after them as replaceable. During the pass the multiplier word of
//! a replaceable row holds its replacement key instead (its multiplier is zero): the position
//! `t ∈ [0, 1]` at which the segment from `o` to `y` crosses a new row, or `1 + slack` for a
//! held row, so that violated rows crossed first replace the slackest held ones. The methods
//! called from one place carry `#[inline]`, for the reason given in `linalg.rs`.

use super::linalg::{add_scaled, dot_lanes, sqrtf};
use crate::artifact::Row;

/// A held row in `f32`: its coefficients (exact copies of its `i8`s), its scale and its offset.
/// Its dot product rounds as [`Row::dot`] does, so the solve is the same as on the artifact's
/// bytes, at half the instructions per multiply-add on the Cortex-M4F.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct HeldRow<const K: usize> {
    /// The quantized coefficients as `f32`.
    pub(super) q: [f32; K],
    /// Dequantization scale.
    pub(super) scale: f32,
    /// Offset `bᵢ`.
    pub(super) b: f32,
}

impl<const K: usize> HeldRow<K> {
    const EMPTY: Self = HeldRow {
        q: [0.0; K],
        scale: 0.0,
        b: 0.0,
    };

    /// The copy of `row`.
    pub(super) fn of(row: &Row<'_>) -> Self {
        let mut q = [0.0; K];
        for (x, &byte) in q.iter_mut().zip(row.q) {
            *x = f32::from(byte as i8);
        }
        HeldRow {
            q,
            scale: row.scale,
            b: row.b,
        }
    }

    /// Whether `other` is the same constraint: the same coefficients, scale and offset (bit
    /// for bit). Successor measures repeat rows (in a deterministic world every `(s, a)` that
    /// leads to the same cell has the same row), and the set keeps one copy of each.
    fn same_as(&self, other: &Self) -> bool {
        self.b.to_bits() == other.b.to_bits()
            && self.scale.to_bits() == other.scale.to_bits()
            && self.q == other.q
    }

    /// `φᵀx + b`, rounded as [`Row::value`].
    #[inline(never)]
    pub(super) fn value(&self, x: &[f32; K]) -> f32 {
        self.scale * dot_lanes(&self.q, x) + self.b
    }

    /// Adds `alpha · φ` to `acc`, rounded as [`Row::add_scaled_to`].
    #[inline(never)]
    pub(super) fn add_scaled_to(&self, alpha: f32, acc: &mut [f32; K]) {
        add_scaled(acc, &self.q, alpha * self.scale);
    }
}

/// One row of the working set: its index, its multiplier and `1/‖φᵢ‖` (in this order: the
/// key search of [`find_key`] reads the first word of each entry).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub(super) struct Entry {
    /// The row's index; its top bit ([`ACTIVE`]) marks a positive penalty term at `y`.
    pub(super) key: u32,
    /// The multiplier; during a pass, the replacement key of a row after `kept`.
    pub(super) lambda: f32,
    /// `1/‖φᵢ‖`, which normalizes the row.
    pub(super) inv_norm: f32,
}

/// The bit of [`Entry::key`] that marks a row whose penalty term is positive at `y`.
pub(super) const ACTIVE: u32 = 1 << 31;

/// Of the working set's slots, the share `1/OPEN_SHARE` stays open for new rows at each pass:
/// rows with the smallest multipliers step back to make room.
const OPEN_SHARE: usize = 4;

/// Replacement key of a held row with multiplier zero, plus its slack: above every crossing
/// position `t ≤ 1`, so that new rows replace held ones, the slackest first.
const HELD_KEY: f32 = 1.0;

impl Entry {
    const EMPTY: Entry = Entry {
        key: 0,
        lambda: 0.0,
        inv_norm: 0.0,
    };

    /// Whether the row's penalty term is positive at `y`.
    pub(super) fn active(&self) -> bool {
        self.key & ACTIVE != 0
    }

    /// Marks the row active or not.
    pub(super) fn set_active(&mut self, active: bool) {
        self.key = if active {
            self.key | ACTIVE
        } else {
            self.key & !ACTIVE
        };
    }
}

/// The slot of the entry in `held` for row `key`: the same key but for the [`ACTIVE`] bit. On
/// Armv7E-M a loop of six instructions per entry (the portable search counts in three
/// registers).
#[allow(unsafe_code)]
fn find_key(held: &[Entry], key: u32) -> Option<usize> {
    #[cfg(psm_dsp)]
    {
        let n = held.len();
        if n == 0 {
            return None;
        }
        let mut left = n;
        // SAFETY: reads the first word (`key`, `repr(C)`) of each of the `n ≥ 1` entries of
        // `held`, stepping by the size of an entry, and stops after the last; it writes no
        // memory and declares the flags clobbered (no `preserves_flags`).
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {t}, [{p}], #{stride}",
                "eors {t}, {t}, {key}",
                "lsls {t}, {t}, #1",
                "beq 3f",
                "subs {left}, {left}, #1",
                "bne 2b",
                "3:",
                p = inout(reg) held.as_ptr() => _,
                left = inout(reg) left,
                key = in(reg) key,
                t = out(reg) _,
                stride = const core::mem::size_of::<Entry>(),
                options(nostack, readonly, pure),
            );
        }
        (left > 0).then(|| n - left)
    }
    #[cfg(not(psm_dsp))]
    held.iter().position(|e| (e.key ^ key) << 1 == 0)
}

/// Swaps `slots[a]` and `slots[b]` for `a ≤ b` (through disjoint borrows: a copy through
/// indices would be compiled to `memmove`, a kilobyte and a half of flash).
fn swap_in<T>(slots: &mut [T], a: usize, b: usize) {
    if let Some((low, high)) = slots.split_at_mut_checked(b) {
        if let (Some(x), Some(y)) = (low.get_mut(a), high.first_mut()) {
            core::mem::swap(x, y);
        }
    }
}

/// The working set's `2K` slots and where a pass stands in them.
#[derive(Clone, Debug)]
pub(super) struct WorkingSet<const K: usize> {
    /// The slots, of which the first `len` are in use.
    entries: [[Entry; K]; 2],
    /// The rows of the slots, in the same order.
    copies: [[HeldRow<K>; K]; 2],
    /// Slots in use.
    pub(super) len: usize,
    /// During a pass: the slots `..kept` hold rows with a positive multiplier.
    kept: usize,
    /// During a pass: the replaceable slot with the largest key.
    worst: usize,
    /// The active slots whose part the Newton matrix keeps (`None`: nothing kept); any change
    /// of the slots clears it.
    pub(super) gram: Option<u64>,
}

/// What [`WorkingSet::offer`] did with a row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Offered {
    /// The row took a slot.
    Added,
    /// The row was held or not wanted (or only its key was lowered).
    Unchanged,
}

impl<const K: usize> WorkingSet<K> {
    /// Slots the set holds at most.
    pub(super) const CAPACITY: usize = 2 * K;

    /// The empty set.
    pub(super) const EMPTY: Self = WorkingSet {
        entries: [[Entry::EMPTY; K]; 2],
        copies: [[HeldRow::EMPTY; K]; 2],
        len: 0,
        kept: 0,
        worst: 0,
        gram: None,
    };

    /// Empties the set.
    pub(super) fn clear(&mut self) {
        self.len = 0;
        self.gram = None;
    }

    /// The entries in use.
    pub(super) fn held(&self) -> &[Entry] {
        self.entries.as_flattened().get(..self.len).unwrap_or(&[])
    }

    /// The entries in use with their rows.
    pub(super) fn rows(&self) -> impl Iterator<Item = (&Entry, &HeldRow<K>)> {
        self.held().iter().zip(self.copies.as_flattened())
    }

    /// The entries in use, mutably, with their rows.
    pub(super) fn rows_mut(&mut self) -> impl Iterator<Item = (&mut Entry, &HeldRow<K>)> {
        let len = self.len;
        let entries = self.entries.as_flattened_mut().get_mut(..len);
        entries
            .unwrap_or(&mut [])
            .iter_mut()
            .zip(self.copies.as_flattened())
    }

    /// The slots whose rows are active at `y`, as a bit mask (`None` beyond 64 slots, where
    /// the active part of the Newton matrix is not kept).
    pub(super) fn active_mask(&self) -> Option<u64> {
        let entries = self.entries.as_flattened().iter().take(self.len);
        (self.len <= 64).then(|| {
            entries
                .enumerate()
                .filter(|(_, e)| e.active())
                .fold(0u64, |m, (j, _)| m | 1 << j)
        })
    }

    /// Orders the slots for a pass at `y`: rows with a positive multiplier first (at most
    /// three quarters of the capacity, the largest multipliers), then the others, keyed by
    /// [`HELD_KEY`] plus their normalized slack at `y`. Returns the row operations used.
    #[inline]
    pub(super) fn prepare(&mut self, y: &[f32; K]) -> u64 {
        let capacity = Self::CAPACITY;
        let mut kept = 0;
        for j in 0..self.len {
            if self
                .entries
                .as_flattened()
                .get(j)
                .is_some_and(|e| e.lambda > 0.0)
            {
                self.swap(j, kept);
                kept += 1;
            }
        }
        while kept > capacity - capacity / OPEN_SHARE {
            let smallest = self
                .entries
                .as_flattened()
                .iter()
                .take(kept)
                .enumerate()
                .fold((0, f32::INFINITY), |m, (j, e)| {
                    if e.lambda < m.1 {
                        (j, e.lambda)
                    } else {
                        m
                    }
                })
                .0;
            kept -= 1;
            self.swap(smallest, kept);
        }
        self.kept = kept;
        let len = self.len;
        let entries = self.entries.as_flattened_mut().get_mut(kept..len);
        let rows = self.copies.as_flattened().get(kept..len);
        for (e, row) in entries
            .unwrap_or(&mut [])
            .iter_mut()
            .zip(rows.unwrap_or(&[]))
        {
            let s = row.value(y) * e.inv_norm;
            e.lambda = HELD_KEY + s.max(0.0);
        }
        self.find_worst();
        (self.len - kept.min(self.len)) as u64
    }

    /// Ends a pass: the replaceable rows get their multiplier (zero) back.
    #[inline]
    pub(super) fn end_pass(&mut self) {
        self.replaceable().for_each(|e| e.lambda = 0.0);
    }

    /// The replaceable entries, after `kept`.
    #[inline(always)]
    fn replaceable(&mut self) -> impl Iterator<Item = &mut Entry> {
        let (kept, len) = (self.kept, self.len);
        let entries = self.entries.as_flattened_mut().get_mut(kept..len);
        entries.unwrap_or(&mut []).iter_mut()
    }

    /// Swaps slots `a` and `b`.
    fn swap(&mut self, a: usize, b: usize) {
        self.gram = None;
        let (a, b) = (a.min(b), a.max(b));
        swap_in(self.entries.as_flattened_mut(), a, b);
        swap_in(self.copies.as_flattened_mut(), a, b);
    }

    /// Finds the replaceable row with the largest key.
    fn find_worst(&mut self) {
        let from = self.kept;
        let held = self.entries.as_flattened().get(..self.len).unwrap_or(&[]);
        let mut worst = (from, f32::NEG_INFINITY);
        for (j, e) in held.get(from..).unwrap_or(&[]).iter().enumerate() {
            if e.lambda > worst.1 {
                worst = (from + j, e.lambda);
            }
        }
        self.worst = worst.0;
    }

    /// The key a row's crossing must be below to change the set during a pass: the worst
    /// replaceable key once the set is full, `None` while it has room for any violated row.
    #[inline]
    pub(super) fn bar(&self) -> Option<f32> {
        let full = self.len >= Self::CAPACITY;
        full.then(|| self.entries.as_flattened().get(self.worst))
            .flatten()
            .map(|e| e.lambda)
    }

    /// Offers violated row `index`, which the segment from `o` to `y` crosses at `t`: it
    /// replaces the row with the largest key if its key `t` is smaller.
    #[inline]
    pub(super) fn offer(&mut self, index: usize, t: f32, row: &Row<'_>) -> Offered {
        let Some(key) = u32::try_from(index).ok().filter(|k| k & ACTIVE == 0) else {
            return Offered::Unchanged;
        };
        let (kept, len) = (self.kept, self.len);
        // A full set whose worst key `t` does not beat changes in no way: a held copy of the row
        // past `kept` has a key at most the worst, so it would not be lowered either.
        let capacity = Self::CAPACITY;
        let slot = if len < capacity {
            len
        } else if self
            .entries
            .as_flattened()
            .get(self.worst)
            .is_some_and(|w| t < w.lambda)
        {
            self.worst
        } else {
            return Offered::Unchanged;
        };
        let held = self.entries.as_flattened().get(..len).unwrap_or(&[]);
        if let Some(j) = find_key(held, key) {
            if let Some(e) = self.entries.as_flattened_mut().get_mut(j) {
                if j >= kept && t < e.lambda {
                    e.lambda = t;
                    self.find_worst();
                }
            }
            return Offered::Unchanged;
        }
        let norm2 = row.norm_squared();
        if !(norm2 > 0.0 && norm2.is_finite()) {
            return Offered::Unchanged;
        }
        let entry = Entry {
            key,
            lambda: t,
            inv_norm: 1.0 / sqrtf(norm2),
        };
        // A copy of a row already held adds no constraint. Only rows of the same norm are
        // compared entry for entry.
        let copy = HeldRow::of(row);
        let same = |(e, held): (&Entry, &HeldRow<K>)| {
            e.inv_norm.to_bits() == entry.inv_norm.to_bits() && held.same_as(&copy)
        };
        if self.rows().any(same) {
            return Offered::Unchanged;
        }
        if slot == len {
            self.len += 1;
        }
        if let (Some(e), Some(held)) = (
            self.entries.as_flattened_mut().get_mut(slot),
            self.copies.as_flattened_mut().get_mut(slot),
        ) {
            *e = entry;
            *held = copy;
        }
        self.gram = None;
        if self.len == capacity {
            self.find_worst();
        }
        Offered::Added
    }
}
