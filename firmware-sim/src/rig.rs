//! A test bench: the device application, a simulated line and a plant, with the host's end of
//! the protocol (sequence numbers, retransmission, basis upload) and budget statistics.
//!
//! It is `no_std`, so the host scenario tests and the QEMU binary drive the device the same way.

use crate::app::{App, TickReport};
use crate::flash::Flash;
use crate::frame::{self, Deframer};
use crate::hal::{Actuator, Clock, Reading, Recorded, Sensor};
use crate::link::Wire;
use crate::protocol::{
    NackReason, Reply, ReplyBody, Request, RequestBody, CHUNK_BYTES, MAX_FRAME_BYTES,
};
use heapless::Vec as HVec;

/// A clock that advances one tick per [`Rig::tick`].
#[derive(Clone, Copy, Debug, Default)]
pub struct TickClock(pub u32);

impl Clock for TickClock {
    fn now(&self) -> u32 {
        self.0
    }
}

/// What the bench has seen so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RigStats {
    /// Device ticks run.
    pub ticks: u64,
    /// Largest number of solver passes in one tick.
    pub max_passes: u32,
    /// Largest number of link bytes the device read in one tick.
    pub max_link_bytes: usize,
    /// Largest verification allowance used in one tick.
    pub max_verified_bytes: usize,
    /// Requests the host made (not counting retransmissions).
    pub requests: u64,
    /// Frames the host sent, retransmissions included.
    pub frames_sent: u64,
    /// Frames the line corrupted on the way to the device.
    pub corrupted_frames_sent: u64,
    /// Retransmissions.
    pub retransmissions: u64,
    /// Replies from the device that the host could not read (corrupted on the way back).
    pub unreadable_replies: u64,
}

/// Why an exchange with the device failed.
#[derive(Clone, Debug, PartialEq)]
pub enum RigError {
    /// No reply to `seq` after every attempt.
    NoReply {
        /// The request's sequence number.
        seq: u16,
    },
    /// The device refused the request.
    Nack(NackReason),
    /// The device answered with something the request does not expect.
    Unexpected(ReplyBody),
    /// The request does not fit a frame.
    Encode,
}

/// The device, its line and its plant, driven from the host's end.
pub struct Rig<F: Flash, P: Sensor + Actuator, const K: usize, const N: usize> {
    /// The device application.
    pub app: App<F, K>,
    /// The line between host and device.
    pub wire: Wire<N>,
    /// The plant the device senses and moves.
    pub plant: P,
    /// Ticks a request waits for its reply before it is sent again.
    pub reply_timeout: u32,
    /// Attempts per request before [`RigError::NoReply`].
    pub max_attempts: u32,
    clock: TickClock,
    seq: u16,
    replies: Deframer<MAX_FRAME_BYTES>,
    stats: RigStats,
}

impl<F: Flash, P: Sensor + Actuator, const K: usize, const N: usize> Rig<F, P, K, N> {
    /// A bench around a booted application (20-tick reply timeout, 100 attempts).
    pub fn new(app: App<F, K>, wire: Wire<N>, plant: P) -> Self {
        Rig {
            app,
            wire,
            plant,
            reply_timeout: 20,
            max_attempts: 100,
            clock: TickClock(0),
            seq: 0,
            replies: Deframer::new(),
            stats: RigStats::default(),
        }
    }

    /// The statistics so far.
    pub fn stats(&self) -> RigStats {
        self.stats
    }

    /// Runs one device tick and records its budget use.
    pub fn tick(&mut self) -> TickReport {
        // The plant is both sensor and actuator: read it, let the device act, then move it.
        let mut reading = Reading(self.plant.cell());
        let mut action = Recorded(None);
        let report = self
            .app
            .tick(&mut self.wire, &mut reading, &mut action, &self.clock);
        if let Some(a) = action.0 {
            self.plant.apply(a);
        }
        self.clock.0 = self.clock.0.wrapping_add(1);
        let s = &mut self.stats;
        s.ticks += 1;
        s.max_passes = s.max_passes.max(report.passes);
        s.max_link_bytes = s.max_link_bytes.max(report.link_bytes);
        s.max_verified_bytes = s.max_verified_bytes.max(report.verified_bytes);
        report
    }

    /// Sends one request and ticks the device until its reply arrives, retransmitting (same
    /// sequence number) after a timeout, a corrupt-frame nack or a busy nack.
    pub fn exchange(&mut self, body: RequestBody) -> Result<ReplyBody, RigError> {
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        let mut buf = [0u8; MAX_FRAME_BYTES];
        let len = frame::encode(&Request { seq, body }, &mut buf).map_err(|_| RigError::Encode)?;
        let frame = buf.get(..len).ok_or(RigError::Encode)?;
        self.stats.requests += 1;
        for attempt in 0..self.max_attempts {
            if attempt > 0 {
                self.stats.retransmissions += 1;
            }
            self.stats.frames_sent += 1;
            if self.wire.host_send(frame) > 0 {
                self.stats.corrupted_frames_sent += 1;
            }
            if let Some(reply) = self.await_reply(seq) {
                return Ok(reply);
            }
        }
        Err(RigError::NoReply { seq })
    }

    /// Ticks until the reply to `seq` (not a busy nack), or `None` when it is time to resend.
    fn await_reply(&mut self, seq: u16) -> Option<ReplyBody> {
        for _ in 0..self.reply_timeout {
            self.tick();
            while let Some(byte) = self.wire.host_read() {
                let reply = match self.replies.push(byte) {
                    None => continue,
                    Some(Err(_)) => None,
                    Some(Ok(payload)) => frame::decode::<Reply>(payload).ok(),
                };
                let Some(reply) = reply else {
                    self.stats.unreadable_replies += 1;
                    continue;
                };
                match (reply.seq, reply.body) {
                    (Some(s), ReplyBody::Nack(NackReason::Busy)) if s == seq => {}
                    (Some(s), body) if s == seq => return Some(body),
                    // The device could not read a frame; ours is the only one in flight.
                    (None, _) => {
                        self.drain();
                        return None;
                    }
                    _ => {}
                }
            }
        }
        None
    }

    /// Drops what is left of the device's replies, so a retransmission starts clean.
    fn drain(&mut self) {
        while self.wire.host_read().is_some() {}
    }

    /// Sends `body` and expects an ack.
    fn expect_ack(&mut self, body: RequestBody) -> Result<(), RigError> {
        match self.exchange(body)? {
            ReplyBody::Ack => Ok(()),
            ReplyBody::Nack(reason) => Err(RigError::Nack(reason)),
            other => Err(RigError::Unexpected(other)),
        }
    }

    /// Uploads a basis (begin, chunks, commit) and waits until the device has activated it.
    pub fn upload(&mut self, basis_id: u32, bytes: &[u8]) -> Result<(), RigError> {
        let len = u32::try_from(bytes.len()).map_err(|_| RigError::Encode)?;
        let crc = psm_core::crc32(bytes);
        self.expect_ack(RequestBody::BeginUpload { basis_id, len, crc })?;
        for (i, chunk) in bytes.chunks(CHUNK_BYTES).enumerate() {
            let offset = u32::try_from(i * CHUNK_BYTES).map_err(|_| RigError::Encode)?;
            let data = HVec::from_slice(chunk).map_err(|_| RigError::Encode)?;
            self.expect_ack(RequestBody::Chunk { offset, data })?;
        }
        self.expect_ack(RequestBody::Commit)
    }

    /// Sends a task and expects an ack.
    pub fn set_task(&mut self, task_id: u32, rewards: &[(u16, f32)]) -> Result<(), RigError> {
        let rewards = HVec::from_slice(rewards).map_err(|_| RigError::Encode)?;
        self.expect_ack(RequestBody::SetTask { task_id, rewards })
    }

    /// Ticks until the current task is solved, at most `max_ticks` ticks; whether it is.
    pub fn wait_solved(&mut self, max_ticks: u32) -> bool {
        for _ in 0..max_ticks {
            if self.app.controller().is_solved() {
                return true;
            }
            self.tick();
        }
        self.app.controller().is_solved()
    }
}
