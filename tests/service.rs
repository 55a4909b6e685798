//! As a systemd `Type=notify` service: `handover run` says READY=1 once its
//! sensors are live, pings the watchdog while it runs and says STOPPING=1
//! at the end; the unit file in deploy/ verifies where systemd-analyze is
//! installed.

mod common;

use std::os::unix::net::UnixDatagram;
use std::process::Command;
use std::time::Duration;

#[test]
fn run_notifies_ready_pings_the_watchdog_and_says_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let sock = dir.path().join("notify");
    let server = UnixDatagram::bind(&sock).unwrap();
    // Read as systemd does, while the run goes on: a datagram socket's
    // queue is short.
    server.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
    let reader = std::thread::spawn(move || {
        let mut messages = Vec::new();
        let mut buf = [0u8; 512];
        let mut idle = 0;
        while idle < 20 {
            match server.recv(&mut buf) {
                Ok(n) => {
                    messages.push(String::from_utf8_lossy(&buf[..n]).into_owned());
                    idle = 0;
                }
                Err(_) => idle += 1,
            }
            if messages.last().is_some_and(|m| m == "STOPPING=1") {
                break;
            }
        }
        messages
    });
    let config = common::scripted_config(dir.path());
    let out = Command::new(env!("CARGO_BIN_EXE_handover"))
        .args(["run", "--duration", "3", "--config"])
        .arg(&config)
        .arg("--log")
        .arg(dir.path().join("d.mcap"))
        .env("RUST_LOG", "warn")
        .env("NOTIFY_SOCKET", &sock)
        .env("WATCHDOG_USEC", "400000")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", common::text(&out.stderr));
    let messages = reader.join().unwrap();
    let ready = messages.iter().position(|m| m.starts_with("READY=1")).expect("READY=1 sent");
    let pings = messages.iter().filter(|m| *m == "WATCHDOG=1").count();
    // 3 s at one ping per 200 ms, the first ~1 s waiting for the sensors.
    assert!(pings >= 5, "{pings} pings: {messages:?}");
    assert!(messages[..ready].iter().all(|m| m != "WATCHDOG=1"), "no ping before READY: {messages:?}");
    assert_eq!(messages.last().map(String::as_str), Some("STOPPING=1"), "{messages:?}");
}

#[test]
fn the_unit_file_verifies() {
    let Ok(v) = Command::new("systemd-analyze").arg("--version").output() else {
        common::skip("systemd-analyze is not installed");
        return;
    };
    assert!(v.status.success());
    // verify checks that ExecStart's binary exists: point it at the one built here.
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(common::root().join("deploy/handover.service")).unwrap();
    let unit = shipped.replace("/usr/bin/handover", env!("CARGO_BIN_EXE_handover"));
    assert_ne!(unit, shipped, "the unit no longer runs /usr/bin/handover, the .deb's binary");
    let path = dir.path().join("handover.service");
    std::fs::write(&path, unit).unwrap();
    // Documentation=man:handover(1): verify runs `man` on it, so the page
    // the .deb ships is generated where MANPATH points.
    let man1 = dir.path().join("man/man1");
    std::fs::create_dir_all(&man1).unwrap();
    let made = common::handover(&["man", "--out", man1.to_str().unwrap()]);
    assert!(made.status.success(), "{}", common::text(&made.stderr));
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .env("MANPATH", dir.path().join("man"))
        .output()
        .unwrap();
    let stderr = common::text(&out.stderr);
    assert!(out.status.success(), "systemd-analyze verify: {stderr}");
    // verify passes some mistakes with a warning only.
    let ours: Vec<&str> = stderr.lines().filter(|l| l.contains("handover.service")).collect();
    assert!(ours.is_empty(), "{ours:?}");
}
