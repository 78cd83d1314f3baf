//! A test bench: the device application, a simulated line and a plant, with the host's end of
//! the protocol (sequence numbers, retransmission, basis upload) and budget statistics.
//!
//! The host end itself, [`HostEnd`] and [`upload_requests`], does not depend on the bench:
//! `psm device` drives a device over a serial port or a socket with them.
//!
//! It is `no_std`, so the host scenario tests and the QEMU binary drive the device the same way.

use crate::app::{App, TickReport};
use crate::flash::Flash;
use crate::frame::{self, Deframer};
use crate::hal::{Actuator, Clock, Link, Reading, Recorded, Sensor};
use crate::protocol::{
    NackReason, Reply, ReplyBody, Request, RequestBody, CHUNK_BYTES, MAX_FRAME_BYTES,
};
use crate::sim::wire::Wire;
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

/// Runs one tick of `app` on a plant that is both its sensor and its actuator: reads the
/// plant, ticks, then applies the tick's action to it.
pub fn tick_plant<F: Flash, const K: usize>(
    app: &mut App<F, K>,
    link: &mut impl Link,
    plant: &mut (impl Sensor + Actuator),
    clock: &impl Clock,
) -> TickReport {
    let mut reading = Reading(plant.cell());
    let mut action = Recorded(None);
    let report = app.tick(link, &mut reading, &mut action, clock);
    if let Some(a) = action.0 {
        plant.apply(a);
    }
    report
}

/// The host's end of the protocol, whatever carries the bytes: it numbers and frames requests
/// and picks the reply to the request in flight out of the device's byte stream.
pub struct HostEnd {
    seq: u16,
    replies: Deframer<MAX_FRAME_BYTES>,
}

/// What one byte from the device completed, as [`HostEnd::hear`] reports it.
#[derive(Clone, Debug, PartialEq)]
pub enum Heard {
    /// The reply to the request in flight (a busy nack is reported as [`Heard::Busy`]).
    Reply(ReplyBody),
    /// The device is still working on the request in flight (a commit's verification, say).
    Busy,
    /// The device could not read a frame; as ours is the only one in flight, it should be resent.
    Unreadable,
    /// A reply that could not be read (corrupted on the way back).
    Garbled,
    /// A reply to another request (a late answer to an earlier attempt).
    Stale,
}

impl HostEnd {
    /// A host end whose first request gets sequence number 1.
    pub const fn new() -> Self {
        HostEnd {
            seq: 0,
            replies: Deframer::new(),
        }
    }

    /// Numbers `body` with the next sequence number and frames it into `buf`; returns the
    /// number and the frame's bytes, to be sent (and resent) as they are.
    pub fn request<'b>(
        &mut self,
        body: RequestBody,
        buf: &'b mut [u8; MAX_FRAME_BYTES],
    ) -> Result<(u16, &'b [u8]), RigError> {
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        let len = frame::encode(&Request { seq, body }, buf).map_err(|_| RigError::Encode)?;
        Ok((seq, buf.get(..len).ok_or(RigError::Encode)?))
    }

    /// Takes the next byte from the device while request `seq` is in flight; `Some` when the
    /// byte completed a frame.
    pub fn hear(&mut self, seq: u16, byte: u8) -> Option<Heard> {
        let reply = match self.replies.push(byte)? {
            Err(_) => None,
            Ok(payload) => frame::decode::<Reply>(payload).ok(),
        };
        let Some(reply) = reply else {
            return Some(Heard::Garbled);
        };
        Some(match (reply.seq, reply.body) {
            (Some(s), ReplyBody::Nack(NackReason::Busy)) if s == seq => Heard::Busy,
            (Some(s), body) if s == seq => Heard::Reply(body),
            (None, _) => Heard::Unreadable,
            _ => Heard::Stale,
        })
    }

    /// Forgets a partly received reply, e.g. before a retransmission.
    pub fn reset(&mut self) {
        self.replies.reset();
    }
}

impl Default for HostEnd {
    fn default() -> Self {
        Self::new()
    }
}

/// The requests of a basis upload in order: `BeginUpload`, one `Chunk` per [`CHUNK_BYTES`] of
/// `bytes`, then `Commit`. Each is to be acknowledged before the next is sent.
pub fn upload_requests(
    basis_id: u32,
    bytes: &[u8],
) -> Result<impl Iterator<Item = RequestBody> + '_, RigError> {
    let len = u32::try_from(bytes.len()).map_err(|_| RigError::Encode)?;
    let crc = psm_core::crc32(bytes);
    let chunks = bytes.len().div_ceil(CHUNK_BYTES);
    // Made one at a time: a request body is some 530 bytes, too many to hold a few of on a
    // device's stack.
    Ok((0..chunks + 2).map(move |i| match i {
        0 => RequestBody::BeginUpload { basis_id, len, crc },
        i if i <= chunks => {
            let start = (i - 1) * CHUNK_BYTES;
            let chunk = bytes.get(start..).unwrap_or_default();
            let chunk = chunk.get(..CHUNK_BYTES).unwrap_or(chunk);
            RequestBody::Chunk {
                // Fits: every offset is below `len`, which fits a u32.
                offset: start as u32,
                data: HVec::from_slice(chunk).unwrap_or_default(),
            }
        }
        _ => RequestBody::Commit,
    }))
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
    host: HostEnd,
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
            host: HostEnd::new(),
            stats: RigStats::default(),
        }
    }

    /// The statistics so far.
    pub fn stats(&self) -> RigStats {
        self.stats
    }

    /// Runs one device tick and records its budget use.
    pub fn tick(&mut self) -> TickReport {
        let report = tick_plant(&mut self.app, &mut self.wire, &mut self.plant, &self.clock);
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
        let mut buf = [0u8; MAX_FRAME_BYTES];
        let (seq, frame) = self.host.request(body, &mut buf)?;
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
                match self.host.hear(seq, byte) {
                    Some(Heard::Reply(body)) => return Some(body),
                    Some(Heard::Garbled) => self.stats.unreadable_replies += 1,
                    Some(Heard::Unreadable) => {
                        self.drain();
                        return None;
                    }
                    Some(Heard::Busy | Heard::Stale) | None => {}
                }
            }
        }
        None
    }

    /// Drops what is left of the device's replies, so a retransmission starts clean.
    fn drain(&mut self) {
        while self.wire.host_read().is_some() {}
        self.host.reset();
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
        for body in upload_requests(basis_id, bytes)? {
            self.expect_ack(body)?;
        }
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_upload_is_begin_then_chunks_in_order_then_commit() {
        let bytes: std::vec::Vec<u8> = (0..300u32).map(|i| i as u8).collect();
        let requests: std::vec::Vec<RequestBody> = upload_requests(7, &bytes).unwrap().collect();
        assert_eq!(requests.len(), 5);
        assert_eq!(
            requests[0],
            RequestBody::BeginUpload {
                basis_id: 7,
                len: 300,
                crc: psm_core::crc32(&bytes)
            }
        );
        let mut joined = std::vec::Vec::new();
        for (i, request) in requests[1..4].iter().enumerate() {
            let RequestBody::Chunk { offset, data } = request else {
                panic!("{request:?}");
            };
            assert_eq!(*offset as usize, i * CHUNK_BYTES);
            joined.extend_from_slice(data);
        }
        assert_eq!(joined, bytes);
        assert_eq!(requests[4], RequestBody::Commit);
        let empty: std::vec::Vec<RequestBody> = upload_requests(1, &[]).unwrap().collect();
        assert_eq!(empty.len(), 2);
        assert_eq!(empty[1], RequestBody::Commit);
    }

    #[test]
    fn the_host_end_matches_replies_to_the_request_in_flight() {
        let mut host = HostEnd::new();
        let mut buf = [0u8; MAX_FRAME_BYTES];
        let (seq, _) = host.request(RequestBody::Status, &mut buf).unwrap();
        assert_eq!(seq, 1);
        let mut heard = |reply: &Reply| {
            let mut out = [0u8; MAX_FRAME_BYTES];
            let n = frame::encode(reply, &mut out).unwrap();
            out[..n].iter().filter_map(|&b| host.hear(seq, b)).last()
        };
        let reply = |seq, body| Reply { seq, body };
        assert_eq!(
            heard(&reply(Some(1), ReplyBody::Ack)),
            Some(Heard::Reply(ReplyBody::Ack))
        );
        assert_eq!(
            heard(&reply(Some(1), ReplyBody::Nack(NackReason::Busy))),
            Some(Heard::Busy)
        );
        assert_eq!(
            heard(&reply(None, ReplyBody::Nack(NackReason::Corrupt))),
            Some(Heard::Unreadable)
        );
        assert_eq!(heard(&reply(Some(9), ReplyBody::Ack)), Some(Heard::Stale));
    }
}
