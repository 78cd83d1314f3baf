//! The device on QEMU's mps2-an386 over its UART: `psm device` uploads the `fourrooms` basis
//! through a TCP socket that QEMU joins to UART0, sends two goals, and reads through `psm device
//! status --json` that the robot reached each.
//!
//! It builds nothing: it runs only when `PSM_UART_IMAGE` names the `serial-device` image
//! (`cargo build --profile firmware -p firmware-sim --bin serial-device --target thumbv7em-none-eabihf`)
//! and otherwise says so and passes. `psm` is the binary beside this test's (as `cargo test`
//! builds it), or the one `PSM_BIN` names.

use serde_json::Value;
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The fourrooms basis the device tests ship (k = 32, 933 961 bytes).
const BASIS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware-sim/device/basis.psm"
);

/// Longest wait for the upload (measured at about 65 s on a loaded 2-core machine).
const UPLOAD_LIMIT: Duration = Duration::from_secs(600);

/// Longest wait for the robot to reach a goal once its task is sent.
const GOAL_LIMIT: Duration = Duration::from_secs(60);

/// QEMU, killed when dropped (also when the test fails).
struct Qemu(Child);

impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn psm_bin() -> PathBuf {
    if let Some(bin) = std::env::var_os("PSM_BIN") {
        return PathBuf::from(bin);
    }
    let exe = std::env::current_exe().expect("the test knows its path");
    // target/<profile>/deps/integration-… → target/<profile>/psm
    let bin = exe
        .parent()
        .and_then(|deps| deps.parent())
        .map(|profile| profile.join("psm"))
        .expect("the test runs from target/<profile>/deps");
    assert!(
        bin.exists(),
        "{} does not exist: build it (cargo build -p psm-train --bin psm) or set PSM_BIN",
        bin.display()
    );
    bin
}

/// Runs `psm` with `args`, killing it after `limit`.
fn psm(args: &[&str], limit: Duration) -> Output {
    let mut child = Command::new(psm_bin())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("psm starts");
    let started = Instant::now();
    while child.try_wait().expect("psm can be waited for").is_none() {
        if started.elapsed() > limit {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().expect("psm's output is readable")
}

fn status(addr: &str) -> Value {
    let out = psm(
        &["device", "status", "--json", "--tcp", addr],
        Duration::from_secs(30),
    );
    assert!(out.status.success(), "{out:?}");
    serde_json::from_slice(&out.stdout).expect("status --json prints JSON")
}

#[test]
fn qemu_uart_device_takes_the_basis_and_reaches_two_goals() {
    let Some(image) = std::env::var_os("PSM_UART_IMAGE") else {
        eprintln!(
            "uart_device: skipped; set PSM_UART_IMAGE to the serial-device image (cargo build --profile firmware -p firmware-sim --bin serial-device --target thumbv7em-none-eabihf)"
        );
        return;
    };
    let port = TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port();
    let addr = format!("127.0.0.1:{port}");
    // nodelay: without it QEMU holds back each reply byte behind the previous one's ACK,
    // which makes the upload six times slower.
    let _qemu = Qemu(
        Command::new("qemu-system-arm")
            .args(["-machine", "mps2-an386", "-cpu", "cortex-m4", "-nographic"])
            .args(["-monitor", "none"])
            .args(["-semihosting-config", "enable=on,target=native"])
            .args([
                "-serial",
                &format!("tcp:{addr},server=on,wait=off,nodelay=on"),
            ])
            .arg("-kernel")
            .arg(&image)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("qemu-system-arm starts"),
    );
    // The device boots on empty slots: no basis, no task.
    let started = Instant::now();
    let booted = loop {
        let out = psm(
            &["device", "status", "--json", "--tcp", &addr],
            Duration::from_secs(30),
        );
        if out.status.success() {
            break serde_json::from_slice::<Value>(&out.stdout).expect("JSON");
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the device did not answer: {out:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(booted["basis_id"], Value::Null, "{booted}");
    assert_eq!(booted["task_id"], Value::Null, "{booted}");

    let out = psm(&["device", "upload", BASIS, "--tcp", &addr], UPLOAD_LIMIT);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{out:?}");
    eprintln!("uart_device: {}", said.trim());
    assert!(said.contains("verified and active"), "{said}");
    let bytes = std::fs::read(BASIS).expect("the basis is readable");
    assert_eq!(
        status(&addr)["basis_id"],
        u64::from(psm_core::crc32(&bytes))
    );

    for (id, goal) in [(1u64, [9u64, 9]), (2, [1, 1])] {
        let spec = format!("goal={},{}", goal[0], goal[1]);
        let out = psm(
            &[
                "device", "task", "--task", &spec, "--basis", BASIS, "--tcp", &addr,
            ],
            Duration::from_secs(60),
        );
        assert!(out.status.success(), "{out:?}");
        let sent = Instant::now();
        let reached = loop {
            let now = status(&addr);
            if now["task_id"] == id && now["cell"] == serde_json::json!(goal) {
                break now;
            }
            assert!(
                sent.elapsed() < GOAL_LIMIT,
                "goal {spec} not reached: {now}"
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        assert_eq!(reached["solve"]["state"], "solved", "{reached}");
        eprintln!(
            "uart_device: task {id} ({spec}) reached in {:.1} s, solved in {} passes",
            sent.elapsed().as_secs_f64(),
            reached["solve"]["passes"]
        );
    }
}
