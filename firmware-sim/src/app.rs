//! The device application: the loop a deployed controller runs, generic over its hardware.
//!
//! Each [`App::tick`] does a bounded amount of every kind of work and then acts once:
//! 1. reads at most [`Budget::link_bytes`] bytes from the link and answers every complete
//!    frame (set task, basis upload, status);
//! 2. verifies at most [`Budget::verify_bytes`] bytes of a committed upload;
//! 3. runs at most [`Budget::passes`] solver passes on the current task;
//! 4. senses the cell and applies one action.
//!
//! Until a task is solved the controller acts on the previous task's policy, or emits
//! [`SAFE_ACTION`] when there is none. A frame that is corrupt, malformed or semantically
//! invalid is answered with a nack and changes nothing; a retransmitted request (same `seq` as
//! the last one answered) gets the same reply again and is not applied twice.
use crate::controller::{Controller, SolvePhase, SAFE_ACTION};
use crate::flash::Flash;
use crate::frame::{self, Deframer};
use crate::hal::{Actuator, Clock, Link, Sensor};
use crate::protocol::{
    DeviceStatus, NackReason, Reply, ReplyBody, Request, RequestBody, SolveState, MAX_FRAME_BYTES,
};
use crate::storage::{Storage, StorageError};
use psm_core::{Artifact, SolveError, SolverConfig};

/// How much of each kind of work one tick may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Budget {
    /// Most solver passes per tick, counted in row operations (one pass is one per basis row,
    /// see [`psm_core::Solver::step`]).
    pub passes: u32,
    /// Most link bytes read per tick.
    pub link_bytes: usize,
    /// Most bytes of a committed upload checked per tick.
    pub verify_bytes: usize,
    /// Ticks without a chunk after which an unfinished upload is abandoned.
    pub upload_timeout: u32,
}

impl Budget {
    /// The shipped budget: 50 passes (as the host demo), two full frames of link bytes and
    /// 16 KiB of verification per tick; an idle upload is dropped after 100,000 ticks.
    pub const DEFAULT: Budget = Budget {
        passes: 50,
        link_bytes: 2 * MAX_FRAME_BYTES,
        verify_bytes: 16 * 1024,
        upload_timeout: 100_000,
    };
}

impl Default for Budget {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What one tick did, for budget checks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TickReport {
    /// The action applied.
    pub action: usize,
    /// Solver passes run.
    pub passes: u32,
    /// Link bytes read.
    pub link_bytes: usize,
    /// Frames answered.
    pub frames: u32,
    /// Bytes of a committed upload the verification was allowed to check this tick (it
    /// checks at most this many; 0 when no verification ran).
    pub verified_bytes: usize,
    /// Whether the action came from the current task's solution.
    pub solved: bool,
}

/// The device application over flash `F`, for bases of dimension `K`.
pub struct App<F: Flash, const K: usize> {
    storage: Storage<F>,
    controller: Controller<K>,
    deframer: Deframer<MAX_FRAME_BYTES>,
    budget: Budget,
    /// The last request answered and its reply, to answer a retransmission identically.
    last: Option<(u16, ReplyBody)>,
    /// The seq of a commit whose verification is running; it is answered when it ends.
    committing: Option<u16>,
    task_id: Option<u32>,
    last_chunk_at: u32,
    /// Ticks run, the last sensed cell and the last action, for status replies.
    ticks: u32,
    cell: Option<(u16, u16)>,
    action: Option<u8>,
}

impl<F: Flash, const K: usize> App<F, K> {
    /// Boots on `flash`: picks the newest slot that verifies (a basis of another dimension
    /// than `K` counts as none) and starts with no task.
    // Inlined, its large locals share the caller's frame: when it was called out of line the
    // device tests' stack high-water grew by 428 B (`budget.toml`).
    #[inline]
    pub fn boot(flash: F, config: SolverConfig, budget: Budget) -> Self {
        App {
            storage: Storage::boot(flash),
            controller: Controller::new(config, budget.passes),
            deframer: Deframer::new(),
            budget,
            last: None,
            committing: None,
            task_id: None,
            last_chunk_at: 0,
            ticks: 0,
            cell: None,
            action: None,
        }
    }

    /// The basis in use, if a valid one of dimension `K` is active.
    pub fn artifact(&self) -> Option<Artifact<'_>> {
        active_artifact::<F, K>(&self.storage)
    }

    /// The flash storage (for inspection by tests and tools).
    pub fn storage(&self) -> &Storage<F> {
        &self.storage
    }

    /// Gives the flash back, e.g. to simulate a reboot.
    pub fn into_flash(self) -> F {
        self.storage.into_flash()
    }

    /// The id and reward list of the task being solved or in use, if any.
    pub fn task(&self) -> Option<(u32, &[(u16, f32)])> {
        self.task_id.map(|id| (id, self.controller.task()))
    }

    /// The controller (weights, solve phase).
    pub fn controller(&self) -> &Controller<K> {
        &self.controller
    }

    /// What a status query would report now.
    pub fn status(&self) -> DeviceStatus {
        let solve = match self.controller.phase() {
            SolvePhase::Idle => SolveState::Idle,
            SolvePhase::Solving { passes } => SolveState::Solving { passes },
            SolvePhase::Solved { passes, status } => SolveState::Solved {
                passes,
                converged: status != psm_core::SolveStatus::Repaired,
            },
        };
        DeviceStatus {
            basis_id: self
                .artifact()
                .and(self.storage.active())
                .map(|slot| slot.basis_id),
            task_id: self.task_id,
            solve,
            upload_offset: self.storage.upload_offset(),
            ticks: self.ticks,
            cell: self.cell,
            action: self.action,
        }
    }

    /// One control tick: bounded link, verification and solver work, then one action.
    pub fn tick(
        &mut self,
        link: &mut impl Link,
        sensor: &mut impl Sensor,
        actuator: &mut impl Actuator,
        clock: &impl Clock,
    ) -> TickReport {
        let mut report = TickReport::default();
        let now = clock.now();
        while report.link_bytes < self.budget.link_bytes {
            let Some(byte) = link.read_byte() else {
                break;
            };
            report.link_bytes += 1;
            let reply = match self.deframer.push(byte) {
                None => continue,
                Some(Err(e)) => Some(nack(None, NackReason::from(e))),
                Some(Ok(payload)) => match frame::decode::<Request>(payload) {
                    Ok(request) => self.handle(request, now),
                    Err(e) => Some(nack(None, NackReason::from(e))),
                },
            };
            report.frames += 1;
            if let Some(reply) = reply {
                send(link, &reply);
            }
        }
        if self.storage.upload_offset().is_some()
            && self.committing.is_none()
            && now.wrapping_sub(self.last_chunk_at) > self.budget.upload_timeout
        {
            self.storage.abort_upload();
        }
        if let Some(seq) = self.committing {
            if let Some(result) = self.storage.poll_commit(self.budget.verify_bytes) {
                report.verified_bytes = self.budget.verify_bytes;
                self.committing = None;
                let body = match result {
                    Ok(_) => {
                        if let Some(artifact) = active_artifact::<F, K>(&self.storage) {
                            self.controller.basis_changed(&artifact);
                        }
                        ReplyBody::Ack
                    }
                    Err(e) => ReplyBody::Nack(storage_reason(e)),
                };
                self.last = Some((seq, body.clone()));
                send(
                    link,
                    &Reply {
                        seq: Some(seq),
                        body,
                    },
                );
            } else {
                report.verified_bytes = self.budget.verify_bytes;
            }
        }
        self.cell = sensor.cell();
        let (action, passes, solved) = match active_artifact::<F, K>(&self.storage) {
            Some(artifact) => {
                let cell = self.cell.unwrap_or((u16::MAX, u16::MAX));
                let tick = self.controller.tick(&artifact, cell);
                (tick.action, tick.passes, tick.solved)
            }
            None => (SAFE_ACTION, 0, false),
        };
        actuator.apply(action);
        self.ticks = self.ticks.wrapping_add(1);
        self.action = u8::try_from(action).ok();
        report.action = action;
        report.passes = passes;
        report.solved = solved;
        report
    }

    /// Answers one decoded request; `None` when the answer comes later (a commit).
    fn handle(&mut self, request: Request, now: u32) -> Option<Reply> {
        let seq = request.seq;
        if let Some((last_seq, body)) = &self.last {
            if *last_seq == seq {
                return Some(Reply {
                    seq: Some(seq),
                    body: body.clone(),
                });
            }
        }
        if self.committing == Some(seq) {
            return Some(nack(Some(seq), NackReason::Busy));
        }
        let body = match request.body {
            RequestBody::Status => ReplyBody::Status(self.status()),
            RequestBody::SetTask { task_id, rewards } => {
                match active_artifact::<F, K>(&self.storage) {
                    None => ReplyBody::Nack(NackReason::NoBasis),
                    Some(artifact) => match self.controller.set_task(&artifact, &rewards) {
                        Ok(()) => {
                            self.task_id = Some(task_id);
                            ReplyBody::Ack
                        }
                        Err(SolveError::DimensionMismatch { .. }) => {
                            ReplyBody::Nack(NackReason::WrongDimension)
                        }
                        Err(_) => ReplyBody::Nack(NackReason::BadTask),
                    },
                }
            }
            RequestBody::BeginUpload { basis_id, len, crc } if self.committing.is_none() => {
                self.last_chunk_at = now;
                match self.storage.begin_upload(basis_id, len, crc) {
                    Ok(()) => ReplyBody::Ack,
                    Err(e) => ReplyBody::Nack(storage_reason(e)),
                }
            }
            RequestBody::Chunk { offset, data } if self.committing.is_none() => {
                self.last_chunk_at = now;
                match self.check_chunk_header(offset, &data) {
                    Err(reason) => ReplyBody::Nack(reason),
                    Ok(()) => match self.storage.write_chunk(offset, &data) {
                        Ok(()) => ReplyBody::Ack,
                        Err(e) => ReplyBody::Nack(storage_reason(e)),
                    },
                }
            }
            RequestBody::Commit if self.committing.is_none() => match self.storage.commit() {
                Ok(()) => {
                    self.committing = Some(seq);
                    return None;
                }
                Err(e) => ReplyBody::Nack(storage_reason(e)),
            },
            RequestBody::BeginUpload { .. } | RequestBody::Chunk { .. } | RequestBody::Commit => {
                ReplyBody::Nack(NackReason::Busy)
            }
        };
        self.last = Some((seq, body.clone()));
        Some(Reply {
            seq: Some(seq),
            body,
        })
    }

    /// Rejects an upload of another dimension at its first chunk, before anything is written.
    fn check_chunk_header(&mut self, offset: u32, data: &[u8]) -> Result<(), NackReason> {
        if offset != 0 {
            return Ok(());
        }
        match psm_core::Header::read(data) {
            Ok(header) if usize::from(header.k) != K => {
                self.storage.abort_upload();
                Err(NackReason::WrongDimension)
            }
            _ => Ok(()),
        }
    }
}

/// The active slot's basis, if it has dimension `K`. The storage verified the slot fully
/// (CRC and every value) when it activated it, so re-opening it each tick is constant time.
fn active_artifact<F: Flash, const K: usize>(storage: &Storage<F>) -> Option<Artifact<'_>> {
    let bytes = storage.active_bytes()?;
    Artifact::reopen(bytes)
        .ok()
        .filter(|artifact| artifact.k() == K)
}

fn nack(seq: Option<u16>, reason: NackReason) -> Reply {
    Reply {
        seq,
        body: ReplyBody::Nack(reason),
    }
}

fn storage_reason(error: StorageError) -> NackReason {
    match error {
        StorageError::NoUpload => NackReason::NoUpload,
        StorageError::TooLarge => NackReason::TooLarge,
        StorageError::OutOfOrder { expected }
        | StorageError::Incomplete {
            written: expected, ..
        } => NackReason::OutOfOrder { expected },
        StorageError::Flash(_) => NackReason::Flash,
        StorageError::NotCommitted | StorageError::Verifying => NackReason::Busy,
        StorageError::CrcMismatch { .. }
        | StorageError::Invalid(_)
        | StorageError::SequenceExhausted
        | StorageError::ReadBack => NackReason::VerifyFailed,
    }
}

fn send(link: &mut impl Link, reply: &Reply) {
    let mut buf = [0u8; MAX_FRAME_BYTES];
    if let Ok(n) = frame::encode(reply, &mut buf) {
        link.write(buf.get(..n).unwrap_or(&[]));
    }
}
