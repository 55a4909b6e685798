//! The latency harness pairs every release the FSM decided with the bytes
//! that reached the far end of the pty, and measures from the sample that
//! completed the evidence. (Its figures are the benchmark's business, not a
//! test's: only their shape is checked here.)

use handover::config::{parse, LoadedConfig, DEFAULT_CONFIG_TOML};
use handover::latency::{run, LatencyOptions};

#[test]
fn the_harness_measures_each_release_from_its_sample_to_the_tty() {
    let loaded = LoadedConfig {
        config: parse(DEFAULT_CONFIG_TOML, "default").unwrap(),
        base_dir: env!("CARGO_MANIFEST_DIR").into(),
        source_name: "default".into(),
    };
    // Three receiving trials at 20x: about 1.3 s.
    let r = run(&loaded, &LatencyOptions { cycles: 1_050, speedup: 20.0, realtime_cycles: 40 }).unwrap();
    let a = &r.accelerated;
    assert!(a.run.releases >= 2, "{a:?}");
    assert_eq!(a.release_latency.count as u64 + a.releases_completed_by_vision, a.run.releases, "{a:?}");
    let l = &a.release_latency;
    assert!(l.p50_us > 0.0 && l.p50_us <= l.p99_us && l.p99_us <= l.max_us, "{l:?}");
    assert_eq!(a.cycle_lateness.count, 1_050);
    let rt = r.realtime.as_ref().expect("the real-time phase ran");
    assert_eq!((rt.cycles, rt.cycle_jitter.count), (40, 39));
}
