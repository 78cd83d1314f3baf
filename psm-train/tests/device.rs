//! `psm device` against devices on loopback TCP: the device application itself (firmware-sim's
//! `App` on a simulated flash and plant, served in a thread by `standalone::serve`), a silent
//! listener, and a missing serial port. Each failure prints one line and exits non-zero.

use firmware_sim::standalone::serve;
use serde_json::Value;
use std::io::Read;
use std::net::{SocketAddr, TcpListener};
use std::process::{Command, Output};
use std::time::Duration;

/// The fourrooms basis the device tests ship (k = 32).
const BASIS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware-sim/device/basis.psm"
);

fn psm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_psm"))
        .args(args)
        .output()
        .expect("the psm binary runs")
}

/// Asserts that `out` failed with exit code 1 and exactly one stderr line holding `needles`.
fn fails_with_one_line(out: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "{needle:?} not in {stderr}");
    }
}

/// Serves the device application for bases of dimension `K` on a loopback port, in a
/// thread, on empty flash (firmware-sim's host device); returns the address.
fn device<const K: usize>() -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::spawn(move || serve::<K>(&listener));
    addr
}

#[test]
fn a_missing_serial_port_is_one_line() {
    let out = psm(&["device", "status", "--port", "/dev/psm-no-such-port"]);
    fails_with_one_line(
        &out,
        &["cannot open serial port /dev/psm-no-such-port", "No such"],
    );
}

#[test]
fn a_busy_serial_port_is_one_line() {
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes the two descriptors; no name, settings or size are passed.
    let opened = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(opened, 0, "openpty");
    let name = std::fs::read_link(format!("/proc/self/fd/{slave}")).unwrap();
    let name = name.to_str().unwrap();
    // The first psm holds the port (nothing answers on it); the second finds it taken.
    let first = Command::new(env!("CARGO_BIN_EXE_psm"))
        .args(["device", "watch", "--port", name, "--timeout", "3000"])
        .args(["--attempts", "1"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let second = psm(&["device", "status", "--port", name]);
    fails_with_one_line(
        &second,
        &[
            &format!("cannot open serial port {name}"),
            "another program has it open",
        ],
    );
    let first = first.wait_with_output().unwrap();
    fails_with_one_line(&first, &["no reply from the device on serial port"]);
    // SAFETY: the descriptors openpty returned, closed once.
    unsafe {
        libc::close(master);
        libc::close(slave);
    }
}

#[test]
fn a_device_named_by_neither_flag_is_one_line() {
    let out = psm(&["device", "status"]);
    fails_with_one_line(&out, &["--port PATH or --tcp ADDR"]);
}

#[test]
fn a_closed_tcp_port_is_one_line() {
    // A port that was free a moment ago: nothing listens there.
    let addr = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .to_string();
    let out = psm(&["device", "status", "--tcp", &addr]);
    fails_with_one_line(&out, &[&format!("tcp {addr}"), "cannot connect"]);
}

#[test]
fn a_silent_device_times_out_in_one_line() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    // Accepts the connection and reads what comes, never answering.
    std::thread::spawn(move || {
        let (mut stream, _) = listener.accept().unwrap();
        let mut sink = Vec::new();
        let _ = stream.read_to_end(&mut sink);
    });
    let started = std::time::Instant::now();
    let out = psm(&[
        "device",
        "upload",
        BASIS,
        "--tcp",
        &addr,
        "--timeout",
        "100",
        "--attempts",
        "3",
    ]);
    fails_with_one_line(
        &out,
        &[
            &format!("no reply from the device on tcp {addr}"),
            "3 attempts 100 ms apart",
        ],
    );
    assert!(started.elapsed() < Duration::from_secs(10));
}

#[test]
fn a_device_of_another_k_refuses_the_basis_with_its_own_reason() {
    let addr = device::<16>().to_string();
    let out = psm(&["device", "upload", BASIS, "--tcp", &addr]);
    fails_with_one_line(
        &out,
        &[
            "the device refused the upload",
            "(k = 32)",
            "WrongDimension",
        ],
    );
    // Nothing was stored, so a task is refused too.
    let out = psm(&[
        "device", "task", "--task", "goal=1,1", "--basis", BASIS, "--tcp", &addr,
    ]);
    fails_with_one_line(&out, &["the device refused task 1", "NoBasis"]);
}

fn status(addr: &str) -> Value {
    let out = psm(&["device", "status", "--json", "--tcp", addr]);
    assert!(out.status.success(), "{out:?}");
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn upload_then_tasks_drive_the_device_to_each_goal() {
    let addr = device::<32>().to_string();
    let empty = status(&addr);
    assert_eq!(empty["basis_id"], Value::Null);
    assert_eq!(empty["solve"]["state"], "idle");
    let out = psm(&["device", "upload", BASIS, "--tcp", &addr]);
    assert!(out.status.success(), "{out:?}");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("verified and active") && said.contains("bytes/s"),
        "{said}"
    );
    let bytes = std::fs::read(BASIS).unwrap();
    assert_eq!(
        status(&addr)["basis_id"],
        u64::from(psm_core::crc32(&bytes))
    );
    for (id, goal) in [(1, [9u64, 9]), (2, [1, 1])] {
        let spec = format!("goal={},{}", goal[0], goal[1]);
        let out = psm(&[
            "device", "task", "--task", &spec, "--basis", BASIS, "--tcp", &addr,
        ]);
        assert!(out.status.success(), "{out:?}");
        let mut last = Value::Null;
        for _ in 0..100 {
            last = status(&addr);
            if last["task_id"] == id && last["cell"] == serde_json::json!(goal) {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(last["task_id"], id, "{last}");
        assert_eq!(last["solve"]["state"], "solved", "{last}");
        assert_eq!(last["cell"], serde_json::json!(goal), "{last}");
    }
    let out = psm(&["device", "watch", "--seconds", "0.3", "--tcp", &addr]);
    assert!(out.status.success(), "{out:?}");
    let watched = String::from_utf8_lossy(&out.stdout);
    assert!(
        watched.contains("task 2: solved") && watched.contains("cell 1,1"),
        "{watched}"
    );
}

#[test]
fn a_config_file_names_the_device() {
    let addr = device::<32>().to_string();
    let dir = std::env::temp_dir().join(format!("psm-device-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("device.toml");
    std::fs::write(
        &config,
        format!("[device]\ntcp = \"{addr}\"\ntimeout = 500\n"),
    )
    .unwrap();
    let config = config.to_str().unwrap();
    let out = psm(&["device", "status", "--config", config]);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(out.status.success(), "{out:?}");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.starts_with("basis none; task none: idle"), "{said}");
}
