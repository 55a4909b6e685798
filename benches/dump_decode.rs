//! How fast a dump decodes, without inference: a 10-minute session (40 Hz
//! torques, 30 fps 300x300 rgb8 colour and 16UC1 depth, camera frames as
//! noise, which lz4 cannot shrink) is written once, then read back with
//! every message decoded and every image validated, as `replay` does.
//! Prints the figure as a multiple of real time (target: at least 20x).
//!
//! Run: `cargo bench --bench dump_decode` (HANDOVER_DUMP_SECONDS to change
//! the length; the file is about 8 GB for 10 minutes and is deleted after).

use std::time::Instant;

use handover::config::{parse, DEFAULT_CONFIG_TOML};
use handover::dump::file::DumpReader;
use handover::dump::record::{write_scripted_dump, Frames};
use handover::msgs::ros2::{Image, JointState, RosMessage, StringMsg};

fn main() {
    // `cargo test --benches` runs bench binaries with no arguments... and
    // `cargo bench` passes `--bench`: only measure in the latter.
    if !std::env::args().any(|a| a == "--bench") {
        println!("dump_decode: skipped (run with `cargo bench --bench dump_decode`)");
        return;
    }
    let seconds: f64 =
        std::env::var("HANDOVER_DUMP_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(600.0);
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let dir = tempfile::tempdir_in(std::env::var("HANDOVER_BENCH_DIR").unwrap_or_else(|_| "target".into()))
        .unwrap();
    let path = dir.path().join("session.mcap");
    let t0 = Instant::now();
    let s = write_scripted_dump(&config, &path, seconds, 1_700_000_000_000_000_000, Frames::Noise).unwrap();
    let size = std::fs::metadata(&path).unwrap().len();
    println!(
        "dump_decode: wrote {seconds:.0} s ({} joint states, {} frames x 2 images, {:.2} GB) in {:.1} s",
        s.joint_states,
        s.vision,
        size as f64 / 1e9,
        t0.elapsed().as_secs_f64()
    );
    let mut runs = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        let reader = DumpReader::open(&path).unwrap();
        let (mut torques, mut images, mut bytes) = (0u64, 0u64, 0u64);
        for m in reader.messages().unwrap() {
            let m = m.unwrap();
            bytes += m.data.len() as u64;
            match m.topic() {
                "/joint_states" => {
                    let js = JointState::decode(&m.data).unwrap();
                    std::hint::black_box(js.joints_by_name(&config.torque.joint_names).unwrap());
                    torques += 1;
                }
                "/camera/color/image_raw" | "/camera/depth/image_raw" => {
                    let img = Image::decode(&m.data).unwrap();
                    img.validate().unwrap();
                    std::hint::black_box(img.data.len());
                    images += 1;
                }
                _ => {
                    std::hint::black_box(StringMsg::decode(&m.data).unwrap());
                }
            }
        }
        let secs = t.elapsed().as_secs_f64();
        assert_eq!((torques, images), (s.joint_states, 2 * s.vision));
        runs.push(secs);
        println!(
            "dump_decode: read {:.2} GB of messages in {secs:.2} s = {:.1}x real time",
            bytes as f64 / 1e9,
            seconds / secs
        );
    }
    runs.sort_by(|a, b| a.total_cmp(b));
    let median = runs[runs.len() / 2];
    println!(
        "dump_decode: median {median:.2} s for {seconds:.0} s of data = {:.1}x real time (target >= 20x)",
        seconds / median
    );
}
