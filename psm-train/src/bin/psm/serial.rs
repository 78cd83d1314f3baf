//! `psm device`: the host end of the device application's framed protocol, over a serial port
//! or a TCP socket (QEMU's `-serial tcp:…`): basis upload, tasks, status and a live view.
//!
//! Framing, sequence numbers and reply matching are firmware-sim's own ([`HostEnd`]); this
//! module adds the port, wall-clock timeouts, retransmission and the commands' output.

use super::{artifact_world_map, decode, read_artifact, Failure};
use crate::progress;
use firmware_sim::protocol::{
    DeviceStatus, NackReason, ReplyBody, RequestBody, SolveState, MAX_FRAME_BYTES,
};
use firmware_sim::sim::rig::{upload_requests, Heard, HostEnd};
use psm_train::eval::task_spec;
use psm_train::world::grid::ACTION_NAMES;
use serde_json::json;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// `psm device`.
#[derive(clap::Args)]
pub struct DeviceArgs {
    #[command(subcommand)]
    command: DeviceCommand,
    #[command(flatten)]
    link: LinkArgs,
}

#[derive(clap::Subcommand)]
enum DeviceCommand {
    /// Upload a basis into the device's spare slot; the device verifies and activates it.
    Upload(UploadArgs),
    /// Send a task (a sparse reward over cells) for the device to solve and act on.
    Task(TaskArgs),
    /// Print the device's state: basis, task, solve, position and last action.
    Status(StatusArgs),
    /// Print the device's state and actions as they change.
    Watch(WatchArgs),
}

/// How to reach the device; these flags may be given before or after the command's name.
#[derive(clap::Args)]
struct LinkArgs {
    /// The serial port the device is on, e.g. /dev/ttyACM0.
    #[arg(long, global = true, value_name = "PATH", conflicts_with = "tcp")]
    port: Option<PathBuf>,
    /// A TCP address that carries the device's serial line, e.g. QEMU's
    /// `-serial tcp:127.0.0.1:4444,server=on,wait=off` as 127.0.0.1:4444.
    #[arg(long, global = true, value_name = "ADDR")]
    tcp: Option<String>,
    /// Baud rate of --port.
    #[arg(long, global = true, value_name = "BAUD", default_value_t = 115_200)]
    baud: u32,
    /// Milliseconds to wait for a reply before the request is sent again.
    #[arg(long, global = true, value_name = "MS", default_value_t = 1000)]
    timeout: u64,
    /// Attempts per request before the device counts as silent.
    #[arg(long, global = true, value_name = "N", default_value_t = 5)]
    attempts: u32,
    /// Read flags from a TOML file: keys are long flags (`tcp = "127.0.0.1:4444"`); flags
    /// given on the command line override it.
    #[arg(long, global = true, value_name = "FILE.toml")]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct UploadArgs {
    /// The basis artifact (a basis.psm written by `psm train` or `psm export`).
    basis: PathBuf,
    /// The id the device reports for the basis [default: the artifact's CRC-32].
    #[arg(long, value_name = "ID")]
    id: Option<u32>,
}

#[derive(clap::Args)]
struct TaskArgs {
    /// The task, e.g. 'goal=3,4' (syntax below).
    #[arg(long, value_name = "SPEC")]
    task: String,
    /// The basis the device runs: its cell table is the map the task's cells are read on.
    #[arg(long, value_name = "BASIS.psm")]
    basis: PathBuf,
    /// A map file to check the basis's world against.
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// The id the device reports for the task [default: one more than the current task's].
    #[arg(long, value_name = "ID")]
    id: Option<u32>,
}

#[derive(clap::Args)]
struct StatusArgs {
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct WatchArgs {
    /// Milliseconds between two status queries.
    #[arg(long, value_name = "MS", default_value_t = 200)]
    interval: u64,
    /// Stop after this many seconds [default: run until interrupted].
    #[arg(long, value_name = "SECONDS")]
    seconds: Option<f64>,
}

/// How long one read of the port waits, so that timeouts are checked this often.
const POLL: Duration = Duration::from_millis(20);

/// Busy replies (a commit still verifying) a request may get before the device counts as stuck.
const MAX_BUSY: u32 = 600;

/// Runs `psm device …`.
pub fn device(args: DeviceArgs) -> Result<ExitCode, Failure> {
    let mut device = Device::open(&args.link)?;
    match args.command {
        DeviceCommand::Upload(a) => upload(&mut device, a),
        DeviceCommand::Task(a) => task(&mut device, a),
        DeviceCommand::Status(a) => {
            let status = device.status()?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&status_json(&status))?);
            } else {
                println!("{}", status_text(&status));
            }
            Ok(ExitCode::SUCCESS)
        }
        DeviceCommand::Watch(a) => watch(&mut device, a),
    }
}

/// A serial port or socket: blocking reads that give up after [`POLL`].
trait Port: Read + Write {}

impl<T: Read + Write> Port for T {}

/// An open connection to a device.
struct Device {
    port: Box<dyn Port>,
    /// The port as errors name it ("serial port /dev/ttyACM0", "tcp 127.0.0.1:4444").
    name: String,
    host: HostEnd,
    timeout: Duration,
    attempts: u32,
}

impl Device {
    fn open(link: &LinkArgs) -> Result<Device, Failure> {
        let timeout = Duration::from_millis(link.timeout.max(1));
        let (port, name): (Box<dyn Port>, String) = match (&link.port, &link.tcp) {
            (Some(path), _) => {
                let name = format!("serial port {}", path.display());
                let port = serialport::new(path.to_string_lossy(), link.baud)
                    .timeout(POLL)
                    .open()
                    .map_err(|e| format!("cannot open {name}: {}", open_error(&e)))?;
                (Box::new(port), name)
            }
            (None, Some(addr)) => {
                let name = format!("tcp {addr}");
                let stream = connect(addr, timeout).map_err(|e| format!("{name}: {e}"))?;
                (Box::new(stream), name)
            }
            (None, None) => {
                return Err("name the device with --port PATH or --tcp ADDR".into());
            }
        };
        let mut device = Device {
            port,
            name,
            host: HostEnd::new(),
            timeout,
            attempts: link.attempts.max(1),
        };
        // The device answers a request with the seq it answered last from its memory, and
        // every session numbers from 1: a first status request brings its memory to seq 1
        // (or finds it there), so the session's later requests are all new to it.
        device.status()?;
        Ok(device)
    }

    /// Sends `body` and waits for its reply, resending it after a timeout or when the device
    /// could not read it; a busy device gets more time.
    fn exchange(&mut self, body: RequestBody) -> Result<ReplyBody, Failure> {
        let mut buf = [0u8; MAX_FRAME_BYTES];
        let (seq, frame) = self
            .host
            .request(body, &mut buf)
            .map_err(|e| format!("the request does not fit a frame: {e:?}"))?;
        let (mut attempts, mut busy) = (0, 0);
        while attempts < self.attempts {
            // A lone delimiter first ends any partial frame the device holds.
            self.send(&[0])?;
            self.send(frame)?;
            match self.await_reply(seq)? {
                Some(Heard::Reply(body)) => return Ok(body),
                Some(Heard::Busy) if busy < MAX_BUSY => busy += 1,
                _ => attempts += 1,
            }
        }
        Err(format!(
            "no reply from the device on {} after {} attempts {} ms apart (is it running, and on this port?)",
            self.name,
            self.attempts,
            self.timeout.as_millis()
        )
        .into())
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), Failure> {
        self.port
            .write_all(bytes)
            .and_then(|()| self.port.flush())
            .map_err(|e| format!("cannot write to {}: {e}", self.name).into())
    }

    /// Reads until the reply to `seq`, a sign to resend (`None`: nothing usable came, or the
    /// device could not read the frame) or the timeout (`Some(Busy)` if the device said so).
    fn await_reply(&mut self, seq: u16) -> Result<Option<Heard>, Failure> {
        let deadline = Instant::now() + self.timeout;
        let mut busy = false;
        let mut buf = [0u8; 512];
        while Instant::now() < deadline {
            let n = match self.port.read(&mut buf) {
                Ok(0) => return Err(format!("{} closed the connection", self.name).into()),
                Ok(n) => n,
                Err(e) if is_timeout(&e) => continue,
                Err(e) => return Err(format!("cannot read from {}: {e}", self.name).into()),
            };
            for &byte in buf.iter().take(n) {
                match self.host.hear(seq, byte) {
                    Some(Heard::Reply(body)) => return Ok(Some(Heard::Reply(body))),
                    Some(Heard::Busy) => busy = true,
                    Some(Heard::Unreadable) => {
                        self.host.reset();
                        return Ok(None);
                    }
                    Some(Heard::Garbled | Heard::Stale) | None => {}
                }
            }
        }
        Ok(busy.then_some(Heard::Busy))
    }

    /// Sends `body` and expects an ack; a nack is an error naming `what` and the reason.
    fn expect_ack(&mut self, body: RequestBody, what: &str) -> Result<(), Failure> {
        match self.exchange(body)? {
            ReplyBody::Ack => Ok(()),
            ReplyBody::Nack(reason) => {
                Err(format!("the device refused {what}: {}", nack_text(reason)).into())
            }
            ReplyBody::Status(_) => {
                Err(format!("the device answered {what} with a status instead of an ack").into())
            }
        }
    }

    fn status(&mut self) -> Result<DeviceStatus, Failure> {
        match self.exchange(RequestBody::Status)? {
            ReplyBody::Status(status) => Ok(status),
            ReplyBody::Nack(reason) => Err(format!(
                "the device refused the status request: {}",
                nack_text(reason)
            )
            .into()),
            ReplyBody::Ack => Err("the device answered the status request with an ack".into()),
        }
    }
}

/// Connects to `addr` within `timeout`, with reads that give up after [`POLL`].
fn connect(addr: &str, timeout: Duration) -> Result<TcpStream, String> {
    let mut last = format!("'{addr}' is not HOST:PORT");
    for sock in addr.to_socket_addrs().map_err(|e| format!("{e}"))? {
        match TcpStream::connect_timeout(&sock, timeout) {
            Ok(stream) => {
                stream
                    .set_read_timeout(Some(POLL))
                    .and_then(|()| stream.set_nodelay(true))
                    .map_err(|e| format!("{e}"))?;
                return Ok(stream);
            }
            Err(e) => last = format!("cannot connect: {e}"),
        }
    }
    Err(last)
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
    )
}

/// Why a serial port did not open, with a hint for the usual causes.
fn open_error(e: &serialport::Error) -> String {
    let busy = ["busy", "lock"].iter().any(|w| e.description.contains(w));
    let hint = match e.kind() {
        _ if busy => " (another program has it open)",
        serialport::ErrorKind::NoDevice => " (is the board plugged in?)",
        serialport::ErrorKind::Io(ErrorKind::NotFound) => " (no such port)",
        _ => "",
    };
    format!("{}{hint}", e.description)
}

/// A nack reason as the device gave it, and what it means.
fn nack_text(reason: NackReason) -> String {
    let meaning = match reason {
        NackReason::Corrupt => "the frame arrived corrupted",
        NackReason::Malformed => "the frame held no valid request (another protocol version?)",
        NackReason::BadTask => "the task's rewards are invalid for this basis",
        NackReason::NoUpload => "no upload is in progress",
        NackReason::OutOfOrder { .. } => "a chunk did not start where the previous one ended",
        NackReason::TooLarge => "the basis does not fit the device's flash slot",
        NackReason::VerifyFailed => "the uploaded basis failed its CRC or decoding check",
        NackReason::WrongDimension => "the basis's k is not the one the device was built for",
        NackReason::Flash => "a flash erase or write failed",
        NackReason::Busy => "the device is busy",
        NackReason::NoBasis => "the device has no basis yet: upload one first",
    };
    format!("{reason:?} ({meaning})")
}

fn upload(device: &mut Device, args: UploadArgs) -> Result<ExitCode, Failure> {
    let bytes = read_artifact(&args.basis)?;
    let artifact = decode(&bytes, &args.basis)?;
    let basis_id = args.id.unwrap_or_else(|| psm_core::crc32(&bytes));
    let what = format!(
        "the upload of {} (k = {})",
        args.basis.display(),
        artifact.k()
    );
    let requests = upload_requests(basis_id, &bytes)
        .map_err(|_| format!("{} is too large to upload", args.basis.display()))?;
    let bar = progress::bytes_bar(bytes.len() as u64, "upload");
    let started = Instant::now();
    for body in requests {
        let sent = match &body {
            RequestBody::Chunk { data, .. } => data.len() as u64,
            _ => 0,
        };
        device
            .expect_ack(body, &what)
            .inspect_err(|_| bar.abandon())?;
        bar.inc(sent);
    }
    let seconds = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let status = device.status()?;
    if status.basis_id != Some(basis_id) {
        return Err(format!(
            "the device acknowledged {what} but reports basis {} as active",
            id_text(status.basis_id)
        )
        .into());
    }
    println!(
        "uploaded {} ({} bytes, k = {}) in {seconds:.1} s ({:.0} bytes/s); verified and active as basis {basis_id:#010x}",
        args.basis.display(),
        bytes.len(),
        artifact.k(),
        bytes.len() as f64 / seconds.max(1e-9)
    );
    Ok(ExitCode::SUCCESS)
}

fn task(device: &mut Device, args: TaskArgs) -> Result<ExitCode, Failure> {
    let bytes = read_artifact(&args.basis)?;
    let artifact = decode(&bytes, &args.basis)?;
    let map = artifact_world_map(&artifact, args.map.as_deref())?;
    let task = task_spec::parse(&args.task, &map).map_err(|e| format!("--task: {e}"))?;
    let status = device.status()?;
    let basis_id = psm_core::crc32(&bytes);
    if status.basis_id.is_some_and(|id| id != basis_id) {
        return Err(format!(
            "the device runs basis {}, not {} ({basis_id:#010x}): upload it, or name the basis the device runs",
            id_text(status.basis_id),
            args.basis.display()
        )
        .into());
    }
    let task_id = args
        .id
        .unwrap_or_else(|| status.task_id.map_or(1, |id| id.wrapping_add(1)));
    let rewards = heapless::Vec::from_slice(&task.device_reward())
        .map_err(|_| "--task: too many rewarded cells for the device")?;
    device.expect_ack(
        RequestBody::SetTask { task_id, rewards },
        &format!("task {task_id}"),
    )?;
    println!(
        "task {task_id} ({}) sent; the device is solving it",
        task_spec::format(&task, &map)
    );
    Ok(ExitCode::SUCCESS)
}

fn watch(device: &mut Device, args: WatchArgs) -> Result<ExitCode, Failure> {
    let started = Instant::now();
    let until = args.seconds.map(|s| Duration::from_secs_f64(s.max(0.0)));
    let mut last = None;
    loop {
        let status = device.status()?;
        // Ticks advance on every query; a line is printed when anything else changes.
        let seen = DeviceStatus {
            ticks: 0,
            ..status.clone()
        };
        if last.as_ref() != Some(&seen) {
            println!(
                "{:>8.2} s  {}",
                started.elapsed().as_secs_f64(),
                status_text(&status)
            );
            last = Some(seen);
        }
        if until.is_some_and(|u| started.elapsed() >= u) {
            return Ok(ExitCode::SUCCESS);
        }
        std::thread::sleep(Duration::from_millis(args.interval));
    }
}

fn id_text(id: Option<u32>) -> String {
    id.map_or_else(|| "none".into(), |id| format!("{id:#010x}"))
}

fn action_name(action: Option<u8>) -> &'static str {
    action
        .and_then(|a| ACTION_NAMES.get(usize::from(a)))
        .copied()
        .unwrap_or("none")
}

fn solve_text(solve: SolveState) -> String {
    match solve {
        SolveState::Idle => "idle".into(),
        SolveState::Solving { passes } => format!("solving ({passes} passes)"),
        SolveState::Solved { passes, converged } => format!(
            "solved in {passes} passes{}",
            if converged { "" } else { " (not converged)" }
        ),
    }
}

/// One line of the device's state.
fn status_text(status: &DeviceStatus) -> String {
    let cell = status
        .cell
        .map_or_else(|| "none".into(), |(r, c)| format!("{r},{c}"));
    let upload = status
        .upload_offset
        .map(|o| format!("; upload at byte {o}"))
        .unwrap_or_default();
    format!(
        "basis {}; task {}: {}; cell {cell}, action {}; tick {}{upload}",
        id_text(status.basis_id),
        status
            .task_id
            .map_or_else(|| "none".into(), |id| id.to_string()),
        solve_text(status.solve),
        action_name(status.action),
        status.ticks
    )
}

fn status_json(status: &DeviceStatus) -> serde_json::Value {
    let solve = match status.solve {
        SolveState::Idle => json!({"state": "idle"}),
        SolveState::Solving { passes } => json!({"state": "solving", "passes": passes}),
        SolveState::Solved { passes, converged } => {
            json!({"state": "solved", "passes": passes, "converged": converged})
        }
    };
    json!({
        "basis_id": status.basis_id,
        "task_id": status.task_id,
        "solve": solve,
        "upload_offset": status.upload_offset,
        "ticks": status.ticks,
        "cell": status.cell.map(|(r, c)| [r, c]),
        "action": status.action.map(|_| action_name(status.action)),
    })
}
