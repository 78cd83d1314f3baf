//! Any serial port of the embedded ecosystem as the device's [`Link`].
//!
//! [`IoLink`] drives a port that implements [`embedded_io`]'s [`Read`], [`ReadReady`],
//! [`Write`] and [`WriteReady`]. It only calls `read` and `write` when the port says they will
//! not block, so the [`Link`] contract (neither call blocks) holds for any port that implements
//! the readiness traits truthfully. A HAL that splits its UART into a receiver and a
//! transmitter is joined into one port by [`Duplex`].
//!
//! Bytes move on every [`Link`] call and on [`IoLink::poll`], which the main loop calls while
//! it waits for the next tick: received bytes go into a queue of `N` bytes, so a port with a
//! small receive buffer does not overflow between ticks, and outgoing bytes wait in another
//! queue of `N` and leave as fast as the transmitter takes them. Outgoing bytes that find their
//! queue full are dropped and counted; received ones stay in the port until there is room. The
//! framed protocol's host side retransmits a request whose reply it did not get. A port error
//! is counted and the call returns as if the port were not ready.
use crate::hal::Link;
use embedded_io::{Error, ErrorKind, ErrorType, Read, ReadReady, Write, WriteReady};
use heapless::Deque;

/// A serial port as a non-blocking [`Link`], with `N`-byte receive and transmit queues.
#[derive(Debug)]
pub struct IoLink<P, const N: usize> {
    port: P,
    received: Deque<u8, N>,
    /// Zero bytes in `received`: frame delimiters, each ending a frame that is waiting.
    delimiters: usize,
    queue: Deque<u8, N>,
    dropped: u64,
    errors: u64,
}

impl<P, const N: usize> IoLink<P, N>
where
    P: Read + ReadReady + Write + WriteReady,
{
    /// A link over `port`, with empty queues.
    pub fn new(port: P) -> Self {
        IoLink {
            port,
            received: Deque::new(),
            delimiters: 0,
            queue: Deque::new(),
            dropped: 0,
            errors: 0,
        }
    }

    /// Moves received bytes into the receive queue while the port has some and the queue has
    /// room, then hands queued bytes to the port while it is ready; returns how many it took.
    pub fn poll(&mut self) -> usize {
        while !self.received.is_full() {
            match self.read_port() {
                Some(byte) => {
                    // Cannot fail: the queue is not full.
                    let _ = self.received.push_back(byte);
                    self.delimiters += usize::from(byte == 0);
                }
                None => break,
            }
        }
        let mut sent = 0;
        loop {
            if self.queue.is_empty() || !self.ready(|port| port.write_ready()) {
                return sent;
            }
            let (front, _) = self.queue.as_slices();
            let taken = match self.port.write(front) {
                Ok(n) => n.min(front.len()),
                Err(_) => {
                    self.errors += 1;
                    return sent;
                }
            };
            if taken == 0 {
                return sent;
            }
            for _ in 0..taken {
                self.queue.pop_front();
            }
            sent += taken;
        }
    }

    /// Bytes dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Errors the port reported.
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// Bytes queued and not yet taken by the port.
    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// Bytes received and not yet read.
    pub fn received(&self) -> usize {
        self.received.len()
    }

    /// Zero bytes received and not yet read: with the framed protocol, the frames that are
    /// complete, so a main loop can tick as soon as one is.
    pub fn delimiters(&self) -> usize {
        self.delimiters
    }

    /// Gives the port back (queued and received bytes are lost).
    pub fn into_port(self) -> P {
        self.port
    }

    /// The next byte from the port, if it has one ready.
    fn read_port(&mut self) -> Option<u8> {
        if !self.ready(|port| port.read_ready()) {
            return None;
        }
        let mut byte = [0u8; 1];
        match self.port.read(&mut byte) {
            Ok(1) => {
                let [b] = byte;
                Some(b)
            }
            Ok(_) => None,
            Err(_) => {
                self.errors += 1;
                None
            }
        }
    }

    /// Whether a readiness query says yes; an error counts and reads as no.
    fn ready(&mut self, query: impl FnOnce(&mut P) -> Result<bool, P::Error>) -> bool {
        match query(&mut self.port) {
            Ok(ready) => ready,
            Err(_) => {
                self.errors += 1;
                false
            }
        }
    }
}

impl<P, const N: usize> Link for IoLink<P, N>
where
    P: Read + ReadReady + Write + WriteReady,
{
    fn read_byte(&mut self) -> Option<u8> {
        self.poll();
        let byte = self.received.pop_front();
        self.delimiters = self.delimiters.saturating_sub(usize::from(byte == Some(0)));
        byte
    }

    fn write(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            if self.queue.push_back(byte).is_err() {
                self.dropped += 1;
            }
        }
        self.poll();
    }
}

/// A receiver and a transmitter as one port: reads and read readiness go to `rx`, writes and
/// write readiness to `tx`. Errors keep only their [`ErrorKind`].
#[derive(Debug)]
pub struct Duplex<R, W> {
    /// The receiving half.
    pub rx: R,
    /// The transmitting half.
    pub tx: W,
}

impl<R, W> ErrorType for Duplex<R, W> {
    type Error = ErrorKind;
}

impl<R: Read, W> Read for Duplex<R, W> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, ErrorKind> {
        self.rx.read(buf).map_err(|e| e.kind())
    }
}

impl<R: ReadReady, W> ReadReady for Duplex<R, W> {
    fn read_ready(&mut self) -> Result<bool, ErrorKind> {
        self.rx.read_ready().map_err(|e| e.kind())
    }
}

impl<R, W: Write> Write for Duplex<R, W> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, ErrorKind> {
        self.tx.write(buf).map_err(|e| e.kind())
    }

    fn flush(&mut self) -> Result<(), ErrorKind> {
        self.tx.flush().map_err(|e| e.kind())
    }
}

impl<R, W: WriteReady> WriteReady for Duplex<R, W> {
    fn write_ready(&mut self) -> Result<bool, ErrorKind> {
        self.tx.write_ready().map_err(|e| e.kind())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A scripted port that fails the test if it is read or written while it says it is not
    /// ready (that call would block on a real port).
    #[derive(Debug, Default)]
    struct Port {
        incoming: VecDeque<u8>,
        /// Whether a received byte may be read (when one is waiting).
        rx_ready: bool,
        /// Bytes the transmitter takes per `write` while ready; 0 means not ready.
        tx_room: usize,
        /// Transmitter readiness queries left before `tx_room` drops to 0.
        tx_ready_for: usize,
        sent: Vec<u8>,
        /// The method whose next call fails.
        fail: Option<&'static str>,
    }

    impl Port {
        fn fail(&mut self, method: &'static str) -> Result<(), ErrorKind> {
            if self.fail == Some(method) {
                self.fail = None;
                Err(ErrorKind::Other)
            } else {
                Ok(())
            }
        }
    }

    impl ErrorType for Port {
        type Error = ErrorKind;
    }

    impl ReadReady for Port {
        fn read_ready(&mut self) -> Result<bool, ErrorKind> {
            self.fail("read_ready")?;
            Ok(self.rx_ready && !self.incoming.is_empty())
        }
    }

    impl Read for Port {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, ErrorKind> {
            assert!(
                self.rx_ready && !self.incoming.is_empty(),
                "read would block"
            );
            self.fail("read")?;
            let n = buf.len().min(self.incoming.len());
            for slot in &mut buf[..n] {
                *slot = self.incoming.pop_front().unwrap();
            }
            Ok(n)
        }
    }

    impl WriteReady for Port {
        fn write_ready(&mut self) -> Result<bool, ErrorKind> {
            self.fail("write_ready")?;
            if self.tx_ready_for == 0 {
                self.tx_room = 0;
            } else {
                self.tx_ready_for -= 1;
            }
            Ok(self.tx_room > 0)
        }
    }

    impl Write for Port {
        fn write(&mut self, buf: &[u8]) -> Result<usize, ErrorKind> {
            assert!(self.tx_room > 0, "write would block");
            self.fail("write")?;
            let n = buf.len().min(self.tx_room);
            self.sent.extend_from_slice(&buf[..n]);
            Ok(n)
        }

        fn flush(&mut self) -> Result<(), ErrorKind> {
            Ok(())
        }
    }

    #[test]
    fn io_link_never_calls_a_port_that_is_not_ready() {
        let mut link = IoLink::<_, 16>::new(Port {
            incoming: VecDeque::from([1, 2]),
            ..Port::default()
        });
        // Nothing is ready: no read, no write reaches the port, the bytes wait in the queue.
        assert_eq!(link.read_byte(), None);
        link.write(&[7, 8, 9]);
        assert_eq!(link.poll(), 0);
        assert_eq!((link.queued(), link.port.sent.len()), (3, 0));
        // Once ready, the waiting byte is read and the queue drains.
        link.port.rx_ready = true;
        link.port.tx_room = 8;
        link.port.tx_ready_for = 10;
        assert_eq!(link.read_byte(), Some(1));
        assert_eq!(
            (link.queued(), link.port.sent.as_slice()),
            (0, &[7, 8, 9][..])
        );
        assert_eq!(link.read_byte(), Some(2));
        assert_eq!(link.read_byte(), None);
        assert_eq!((link.dropped(), link.errors()), (0, 0));
    }

    #[test]
    fn io_link_counts_the_frames_waiting_by_their_delimiters() {
        let mut link = IoLink::<_, 16>::new(Port {
            incoming: VecDeque::from([5, 0, 6, 7, 0, 8]),
            rx_ready: true,
            ..Port::default()
        });
        assert_eq!(link.poll(), 0);
        assert_eq!((link.received(), link.delimiters()), (6, 2));
        assert_eq!(link.read_byte(), Some(5));
        assert_eq!(link.delimiters(), 2);
        assert_eq!(link.read_byte(), Some(0));
        assert_eq!(link.delimiters(), 1);
        while link.read_byte().is_some() {}
        assert_eq!((link.received(), link.delimiters()), (0, 0));
    }

    #[test]
    fn io_link_partial_writes_keep_the_order_and_a_full_queue_drops() {
        let mut link = IoLink::<_, 8>::new(Port {
            tx_room: 3,
            tx_ready_for: 2,
            ..Port::default()
        });
        // The port takes 3 bytes per write and is ready for two writes: 6 of 10 leave, the
        // queue of 8 keeps 2 more and drops the last 2.
        link.write(&[0, 1, 2, 3, 4, 5, 6, 7, 8, 9]);
        assert_eq!(link.port.sent, [0, 1, 2, 3, 4, 5]);
        assert_eq!((link.queued(), link.dropped()), (2, 2));
        // The rest leaves on later polls, one byte per write, wrapping the queue around.
        link.port.tx_room = 1;
        link.port.tx_ready_for = 1;
        assert_eq!(link.poll(), 1);
        link.write(&[10, 11]);
        link.port.tx_room = 1;
        link.port.tx_ready_for = 100;
        assert_eq!(link.poll(), 3);
        assert_eq!(link.port.sent, [0, 1, 2, 3, 4, 5, 6, 7, 10, 11]);
        assert_eq!((link.queued(), link.dropped()), (0, 2));
    }

    #[test]
    fn io_link_buffers_received_bytes_until_they_are_read() {
        let mut link = IoLink::<_, 4>::new(Port {
            incoming: VecDeque::from([1, 2, 3, 4, 5, 6]),
            rx_ready: true,
            ..Port::default()
        });
        // A poll between ticks takes what the queue holds; the rest waits in the port.
        link.poll();
        assert_eq!((link.received(), link.port.incoming.len()), (4, 2));
        let read: Vec<_> = std::iter::from_fn(|| link.read_byte()).collect();
        assert_eq!(read, [1, 2, 3, 4, 5, 6]);
        assert_eq!((link.received(), link.errors()), (0, 0));
    }

    #[test]
    fn io_link_counts_port_errors_as_not_ready() {
        let mut link = IoLink::<_, 8>::new(Port {
            incoming: VecDeque::from([5, 6]),
            rx_ready: true,
            fail: Some("read_ready"),
            ..Port::default()
        });
        // The receiver's readiness query fails, then a read.
        assert_eq!(link.read_byte(), None);
        link.port.fail = Some("read");
        assert_eq!(link.read_byte(), None);
        assert_eq!(link.errors(), 2);
        assert_eq!((link.read_byte(), link.read_byte()), (Some(5), Some(6)));
        // The transmitter's readiness query fails, then a write: the bytes stay queued.
        link.port.tx_room = 4;
        link.port.tx_ready_for = 100;
        link.port.fail = Some("write_ready");
        link.write(&[1, 2]);
        assert_eq!((link.errors(), link.queued()), (3, 2));
        link.port.fail = Some("write");
        assert_eq!(link.poll(), 0);
        assert_eq!((link.errors(), link.queued()), (4, 2));
        assert_eq!(link.poll(), 2);
        assert_eq!(link.into_port().sent, [1, 2]);
    }

    #[test]
    fn duplex_joins_a_split_port_and_keeps_error_kinds() {
        let rx = Port {
            incoming: VecDeque::from([42]),
            rx_ready: true,
            ..Port::default()
        };
        let tx = Port {
            tx_room: 4,
            tx_ready_for: 100,
            fail: Some("write_ready"),
            ..Port::default()
        };
        let mut link = IoLink::<_, 8>::new(Duplex { rx, tx });
        assert_eq!(link.read_byte(), Some(42));
        link.write(&[1, 2, 3]);
        assert_eq!(link.errors(), 1, "the transmitter's failed readiness query");
        assert_eq!(link.poll(), 3);
        let Duplex { rx, tx } = link.into_port();
        assert_eq!((rx.incoming.len(), tx.sent.as_slice()), (0, &[1, 2, 3][..]));
        let mut failing = Duplex {
            rx: Port {
                fail: Some("read_ready"),
                ..Port::default()
            },
            tx: Port::default(),
        };
        assert_eq!(failing.read_ready(), Err(ErrorKind::Other));
        assert_eq!(failing.write_ready(), Ok(false));
    }

    #[test]
    fn io_link_carries_the_apps_exchanges_over_a_slow_port() {
        use crate::app::{App, Budget};
        use crate::flash::SimFlash;
        use crate::frame::{self, Deframer};
        use crate::hal::{Reading, Recorded};
        use crate::protocol::{Reply, ReplyBody, Request, RequestBody, MAX_FRAME_BYTES};
        use crate::sim::rig::TickClock;

        let mut buf = [0u8; MAX_FRAME_BYTES];
        let request = Request {
            seq: 3,
            body: RequestBody::Status,
        };
        let len = frame::encode(&request, &mut buf).unwrap();
        // The port takes 2 bytes per write, and is ready for 3 writes per tick.
        let mut link = IoLink::<_, 64>::new(Port {
            incoming: buf[..len].iter().copied().collect(),
            rx_ready: true,
            ..Port::default()
        });
        let flash = SimFlash::new(256, 8).unwrap();
        let mut app = App::<_, 4>::boot(flash, psm_core::SolverConfig::DEFAULT, Budget::DEFAULT);
        let mut replies = Deframer::<MAX_FRAME_BYTES>::new();
        let mut reply = None;
        for tick in 0..100 {
            link.port.tx_room = 2;
            link.port.tx_ready_for = 3;
            app.tick(
                &mut link,
                &mut Reading(None),
                &mut Recorded(None),
                &TickClock(tick),
            );
            for byte in link.port.sent.drain(..) {
                if let Some(Ok(payload)) = replies.push(byte) {
                    reply = Some((tick, frame::decode::<Reply>(payload).unwrap()));
                }
            }
            if reply.is_some() {
                break;
            }
        }
        let (tick, reply) = reply.expect("the status reply arrives");
        assert!(tick > 0, "in pieces, over several ticks");
        assert_eq!(reply.seq, Some(3));
        assert!(matches!(reply.body, ReplyBody::Status(s) if s.basis_id.is_none()));
        assert_eq!((link.dropped(), link.errors()), (0, 0));
    }
}
