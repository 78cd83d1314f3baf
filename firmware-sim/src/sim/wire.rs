//! A simulated serial line between the host and the device, with seeded byte corruption.
//!
//! It is `no_std` (two bounded byte queues), so the host tests and the QEMU binary script the
//! device's link the same way. The device end implements [`Link`]; the host end is
//! [`Wire::host_send`] / [`Wire::host_read`].

use crate::hal::Link;
use heapless::Deque;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A duplex line buffering up to `N` bytes each way; bytes beyond that are dropped.
pub struct Wire<const N: usize> {
    to_device: Deque<u8, N>,
    to_host: Deque<u8, N>,
    corruption_ppm: u32,
    rng: ChaCha8Rng,
    corrupted: u64,
    dropped: u64,
}

impl<const N: usize> Wire<N> {
    /// A clean line.
    pub fn new() -> Self {
        Self::noisy(0, 0)
    }

    /// A line that corrupts each byte, in either direction, with probability
    /// `corruption_ppm / 1_000_000` (XOR with a random nonzero byte), from a seeded stream.
    pub fn noisy(corruption_ppm: u32, seed: u64) -> Self {
        Wire {
            to_device: Deque::new(),
            to_host: Deque::new(),
            corruption_ppm,
            rng: ChaCha8Rng::seed_from_u64(seed),
            corrupted: 0,
            dropped: 0,
        }
    }

    /// Bytes corrupted so far (both directions).
    pub fn corrupted(&self) -> u64 {
        self.corrupted
    }

    /// Bytes dropped because a queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Whether the host has bytes the device has not read yet.
    pub fn pending_to_device(&self) -> usize {
        self.to_device.len()
    }

    /// Sends bytes from the host to the device; returns how many of them were corrupted.
    pub fn host_send(&mut self, bytes: &[u8]) -> usize {
        let mut hits = 0;
        for &byte in bytes {
            let (byte, hit) = self.maybe_corrupt(byte);
            hits += usize::from(hit);
            if self.to_device.push_back(byte).is_err() {
                self.dropped += 1;
            }
        }
        hits
    }

    /// The next byte the device sent, if any.
    pub fn host_read(&mut self) -> Option<u8> {
        self.to_host.pop_front()
    }

    fn maybe_corrupt(&mut self, byte: u8) -> (u8, bool) {
        if self.corruption_ppm == 0 || self.rng.random_range(0..1_000_000) >= self.corruption_ppm {
            return (byte, false);
        }
        self.corrupted += 1;
        (byte ^ self.rng.random_range(1..=255u8), true)
    }
}

impl<const N: usize> Default for Wire<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Link for Wire<N> {
    fn read_byte(&mut self) -> Option<u8> {
        self.to_device.pop_front()
    }

    fn write(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            let (byte, _) = self.maybe_corrupt(byte);
            if self.to_host.push_back(byte).is_err() {
                self.dropped += 1;
            }
        }
    }
}
